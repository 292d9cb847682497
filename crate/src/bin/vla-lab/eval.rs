//! `vla-lab eval`, `sweep`, `merge` and `episode`: policies (alone or inside the reasoner) on the
//! benchmark's held-out initial states, and the reports they write.

use crate::args::{DecodeArgs, PerturbArgs, PolicyArgs, Progress, ReasonerArgs, check_writable, task_filter, threads, write_out};
use vla_lab::{Error, Result};

/// The episodes of an evaluation and the policy stack that plays them (`eval` and `sweep` alike).
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    #[command(flatten)]
    decode: DecodeArgs,
    /// spatial, object, goal, long or all (default), comma-separated
    #[arg(long, value_name = "S")]
    suite: Option<String>,
    /// task indices within each suite, comma-separated (default: every task)
    #[arg(long, value_name = "I,J")]
    task: Option<String>,
    /// initial states per task, 1 to 50 (default 50)
    #[arg(long, value_name = "K")]
    episodes_per_task: Option<usize>,
    /// the evaluation seed: which initial states are taken and each episode's seed
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// worker threads (default: every core); the results do not depend on it
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// evaluation (the 50 held-out states, the default) or demonstration (the states the default
    /// dataset records: the training fit)
    #[arg(long, value_name = "WHICH")]
    initial_states: Option<String>,
    #[command(flatten)]
    perturb: PerturbArgs,
    /// write the JSON report here
    #[arg(long, value_name = "OUT")]
    json: Option<String>,
}

impl RunArgs {
    /// The evaluation the flags ask for: the policy, the episodes, the perturbation.
    fn run(&self, shard: Option<&str>) -> Result<vla_lab::run::Run> {
        let (choice, execute, ensemble) = self.decode.apply(self.policy.choice(None)?)?;
        let suites = vla_lab::tasks::parse_suites(self.suite.as_deref().unwrap_or("all"))?;
        let task_filter = task_filter(self.task.as_deref())?;
        let k = self.episodes_per_task.unwrap_or(vla_lab::tasks::INIT_STATES);
        if k == 0 || k > vla_lab::tasks::INIT_STATES {
            return Err(Error::invalid("--episodes-per-task", k, format!("expected 1–{}", vla_lab::tasks::INIT_STATES)));
        }
        let threads = threads(self.threads)?;
        let perturbation = self.perturb.perturbation()?;
        let mut plan = vla_lab::eval::plan(&suites, task_filter.as_deref(), k, self.seed);
        if on_demonstration_states(self.initial_states.as_deref())? {
            plan = vla_lab::eval::on_demonstration_states(&plan, self.seed);
        }
        let shard = shard.map(vla_lab::eval::report::Shard::parse).transpose()?;
        if let Some(s) = shard {
            plan = s.take_checked(&plan, "--shard")?;
        }
        if let Some(out) = &self.json {
            check_writable(out, "--json")?;
        }
        Ok(vla_lab::run::Run { choice, execute, ensemble, suites, plan, k, seed: self.seed, threads, perturbation, shard })
    }
}

/// `--initial-states`: whether it asks for the demonstration states instead of the held-out ones.
fn on_demonstration_states(v: Option<&str>) -> Result<bool> {
    match v.unwrap_or("evaluation") {
        "evaluation" => Ok(false),
        "demonstration" => Ok(true),
        other => Err(Error::invalid("--initial-states", other, "expected evaluation (the 50 held-out states, the default) or demonstration (the states the default dataset records)")),
    }
}

/// `vla-lab eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    run: RunArgs,
    /// wrap the trained decoder in VLA-Reasoner's search: on or off (default)
    #[arg(long, value_name = "on|off")]
    reasoner: Option<String>,
    #[command(flatten)]
    search: ReasonerArgs,
    /// write the first episodes' frames as PNG files under DIR
    #[arg(long, value_name = "DIR")]
    video: Option<String>,
    /// how many episodes --video records (default 1)
    #[arg(long, value_name = "N")]
    video_episodes: Option<usize>,
    /// run only shard I of N (counted from 0) of the episode list, for sharded runs
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// also say how each failed episode failed, by suite (wrong object grasped, object never
    /// reached, reached not grasped, …); the episodes and the report are the same
    #[arg(long)]
    failures: bool,
}

/// Runs `run` on its threads with a progress bar labelled `label`; episodes that stopped early
/// are listed on stderr.
fn run_eval(run: &vla_lab::run::Run, reasoner: Option<&vla_lab::run::ReasonerStack>, label: &'static str) -> Result<vla_lab::eval::Report> {
    Ok(run_eval_diagnosed(run, reasoner, label, false)?.0)
}

/// [`run_eval`], and with `diagnose` each failure's class counted by suite
/// ([`vla_lab::eval::failure`]; the tracker watches without changing an episode).
fn run_eval_diagnosed(
    run: &vla_lab::run::Run,
    reasoner: Option<&vla_lab::run::ReasonerStack>,
    label: &'static str,
    diagnose: bool,
) -> Result<(vla_lab::eval::Report, Vec<vla_lab::eval::failure::SuiteFailures>)> {
    use vla_lab::eval::{self, failure};
    let probe = run.make(reasoner)?;
    let bar = Progress::new(label, run.plan.len());
    let t0 = std::time::Instant::now();
    let make = || run.make(reasoner);
    let observed = eval::run_all_observed(&run.plan, &make, run.perturbation, run.threads, &|n| bar.set(n), &|i| diagnose.then(|| failure::Tracker::new(i)))?;
    bar.finish();
    let diagnosed: Vec<failure::Diagnosed> = observed.into_iter().map(|(r, f)| (r, f.flatten())).collect();
    let failures = if diagnose { failure::by_suite(&diagnosed) } else { Vec::new() };
    let results = diagnosed.into_iter().map(|(r, _)| r).collect();
    let report = eval::Report::new(results, run.settings(probe.as_ref(), reasoner.map(|(s, _)| s)), t0.elapsed().as_secs_f64());
    for e in report.per_episode.iter().filter(|e| e.error.is_some()) {
        eprintln!("episode {} task {} init {}: {}", e.suite.name(), e.task, e.init, e.error.as_deref().unwrap_or(""));
    }
    Ok((report, failures))
}

/// The report as JSON in the file `--json` names, and the line saying so.
fn write_report(report: &impl serde::Serialize, out: &str) -> Result<()> {
    write_out(out, "--json", &serde_json::to_string_pretty(report).expect("the report serialises"))?;
    println!("report: {out}");
    Ok(())
}

pub fn eval(a: &EvalArgs) -> Result<()> {
    let plan = a.run.run(a.shard.as_deref())?;
    let on = match a.reasoner.as_deref() {
        None | Some("off") => false,
        Some("on") => true,
        Some(v) => return Err(Error::invalid("--reasoner", v, "expected on or off")),
    };
    let reasoner = if on {
        Some(a.search.settings()?)
    } else {
        if let Some((flag, v)) = a.search.first_given() {
            return Err(Error::invalid(flag, v, "needs --reasoner on"));
        }
        None
    };
    plan.make(reasoner.as_ref())?;
    let video_episodes = a.video_episodes.unwrap_or(1);
    if a.video_episodes.is_some() && a.video.is_none() {
        return Err(Error::invalid("--video-episodes", video_episodes, "needs --video DIR"));
    }
    if video_episodes == 0 {
        return Err(Error::invalid("--video-episodes", 0, "must be at least 1"));
    }
    let (mut report, failures) = run_eval_diagnosed(&plan, reasoner.as_ref(), "eval", a.failures)?;
    // The reasoner's part files, where not the committed ones, so a report says what it searched with.
    if on {
        for (key, file) in [("world_weights", &a.search.world_weights), ("value_weights", &a.search.value_weights), ("kde_file", &a.search.kde)] {
            if let Some(f) = file {
                report.settings.extra.insert(key.into(), serde_json::Value::String(f.clone()));
            }
        }
    }
    if let Some(dir) = &a.video {
        let n = vla_lab::video::write_report_videos(&report, &|| plan.make(reasoner.as_ref()), plan.perturbation, video_episodes, std::path::Path::new(dir))?;
        eprintln!("video: {n} episodes as PNG frames under {dir}");
    }
    print!("{}", report.table());
    for row in &failures {
        println!("{}", vla_lab::eval::failure::line(row));
    }
    if let Some(out) = &a.run.json {
        write_report(&report, out)?;
    }
    Ok(())
}

/// `vla-lab merge REPORT... [--json OUT]`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// one report per shard (`eval --shard I/N --json ...`)
    #[arg(value_name = "REPORT", required = true)]
    files: Vec<String>,
    /// write the merged report here
    #[arg(long, value_name = "OUT")]
    json: Option<String>,
}

pub fn merge(a: &MergeArgs) -> Result<()> {
    if let Some(o) = &a.json {
        check_writable(o, "--json")?;
    }
    let reports = a.files.iter().map(|f| read_report(f)).collect::<Result<Vec<_>>>()?;
    let report = vla_lab::eval::Report::merge(&reports, &a.files)?;
    print!("{}", report.table());
    if let Some(o) = &a.json {
        write_report(&report, o)?;
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// the baseline report
    #[arg(value_name = "BASE")]
    base: String,
    /// the report compared with it, over the same episodes (suite, task, initial state and seed)
    #[arg(value_name = "OTHER")]
    other: String,
    /// a difference in differences: subtract this pair's paired difference (its OTHER2 − BASE2)
    /// episode by episode; RL's drop under a perturbation minus SFT's is `compare RL RL_PERTURBED
    /// --minus SFT SFT_PERTURBED`
    #[arg(long, num_args = 2, value_names = ["BASE2", "OTHER2"])]
    minus: Vec<String>,
    /// also compare within the episodes this report succeeded in and within those it failed (the
    /// scripted expert's report under the same perturbation: the episodes that stay feasible)
    #[arg(long, value_name = "REPORT")]
    split: Option<String>,
    /// pair on the episodes every report holds (the 500 spatial episodes of an all-suite report
    /// against a spatial-only one); without it, reports of other episodes are refused
    #[arg(long)]
    shared: bool,
    /// another pair pooled with BASE OTHER, repeatable (`--and BASE2 OTHER2 --and BASE3 OTHER3`):
    /// each pair's paired difference, then the pairs pooled episode by episode (each episode's
    /// OTHER − BASE averaged over the pairs) and across them (each pair's difference one draw of
    /// the recipe run again: Student's t interval over the pairs); every report over the same
    /// episodes
    #[arg(long = "and", num_args = 2, value_names = ["BASE2", "OTHER2"], conflicts_with_all = ["minus", "split"])]
    pairs: Vec<String>,
}

/// 1 for a success, 0 for a failure.
fn one(b: bool) -> f64 {
    f64::from(u8::from(b))
}

/// The named reports' outcomes episode by episode (`paired_outcomes`), with the `--shared` line.
fn paired_rows(names: &[String], shared: bool) -> Result<Vec<(vla_lab::eval::report::EpisodeKey, Vec<bool>)>> {
    let reports = names.iter().map(|f| read_report(f)).collect::<Result<Vec<_>>>()?;
    let rows = vla_lab::eval::report::paired_outcomes(&reports.iter().collect::<Vec<_>>(), names, shared)?;
    if shared {
        let left: Vec<String> = names.iter().zip(&reports).map(|(f, r)| format!("{} of {f}'s {}", r.per_episode.len() - rows.len(), r.per_episode.len())).collect();
        println!("shared episodes: {}; left out {}", rows.len(), left.join(", "));
    }
    Ok(rows)
}

/// `vla-lab compare BASE OTHER --and BASE2 OTHER2 …`: every pair's paired difference, then the
/// pairs pooled. Per episode, the mean over the pairs of OTHER − BASE, with the normal interval
/// over the episodes (these runs, the episodes a draw); across the pairs, each pair's difference
/// one draw of its recipe, with Student's t interval over the pairs (the run-to-run scatter,
/// which a single pair's interval does not hold). The two means are the same number.
fn compare_pooled(a: &CompareArgs) -> Result<()> {
    use statrs::distribution::{ChiSquared, ContinuousCDF, StudentsT};
    use vla_lab::eval::report::{mean95, wilson95};
    let mut names = vec![a.base.clone(), a.other.clone()];
    names.extend(a.pairs.iter().cloned());
    let rows = paired_rows(&names, a.shared)?;
    let k = names.len() / 2;
    let n = rows.len();
    let ci = |(m, [lo, hi]): (f64, [f64; 2])| format!("{m:+5.1} ({lo:+.1}…{hi:+.1})");
    let rate = |i: usize| {
        let s = rows.iter().filter(|(_, o)| o[i]).count();
        let [lo, hi] = wilson95(s, n);
        format!("{:5.1} ({lo:4.1}–{hi:5.1})", 100.0 * s as f64 / n.max(1) as f64)
    };
    println!("{k} pairs (OTHER − BASE), each paired over the same {n} episodes (suite, task, initial state, seed)");
    println!("{:>4}  {:<19} {:<19} {:<21} {:<11} pair", "pair", "base (95 % CI)", "other (95 % CI)", "Δ paired (95 % CI)", "won / lost");
    let (mut deltas, mut ses) = (Vec::with_capacity(k), Vec::with_capacity(k));
    for p in 0..k {
        let d: Vec<f64> = rows.iter().map(|(_, o)| one(o[2 * p + 1]) - one(o[2 * p])).collect();
        let m = mean95(&d);
        deltas.push(m.0);
        ses.push((m.1[1] - m.1[0]) / (2.0 * 1.959_964));
        let (won, lost) = (d.iter().filter(|&&v| v > 0.0).count(), d.iter().filter(|&&v| v < 0.0).count());
        println!("{:>4}  {} {} {:<21} {:<11} {} − {}", p + 1, rate(2 * p), rate(2 * p + 1), ci(m), format!("{won} / {lost}"), names[2 * p + 1], names[2 * p]);
    }
    let pooled = |o: &[bool]| (0..k).map(|p| one(o[2 * p + 1]) - one(o[2 * p])).sum::<f64>() / k as f64;
    let mut suites: Vec<vla_lab::tasks::Suite> = rows.iter().map(|(key, _)| key.0).collect();
    suites.sort();
    suites.dedup();
    println!("pooled per episode (the mean over the {k} pairs of each episode's difference):");
    for suite in suites.iter().copied().map(Some).chain(std::iter::once(None)) {
        let d: Vec<f64> = rows.iter().filter(|(key, _)| suite.is_none_or(|s| key.0 == s)).map(|(_, o)| pooled(o)).collect();
        println!("  {:<8} {:>4}  {}", suite.map_or("all", |s| s.name()), d.len(), ci(mean95(&d)));
    }
    // k ≥ 2: `--and` gives at least one pair beside BASE OTHER.
    let mean = deltas.iter().sum::<f64>() / k as f64;
    let sd = (deltas.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (k - 1) as f64).sqrt();
    let t = StudentsT::new(0.0, 1.0, (k - 1) as f64).map_err(|e| Error::invalid("--and", k, e.to_string()))?.inverse_cdf(0.975);
    let half = t * sd / (k as f64).sqrt();
    println!("across the pairs (each pair's Δ one draw): mean {mean:+.1}, sd {sd:.1}, t({}) interval {:+.1}…{:+.1}", k - 1, mean - half, mean + half);
    println!("across={mean:+.1} lo={:+.1} hi={:+.1} sd={sd:.1} pairs={k}", mean - half, mean + half);
    // Cochran's Q: do the pairs scatter more than their own standard errors allow? Pairs over the
    // same episodes are positively correlated, which makes the test conservative.
    let w: Vec<f64> = ses.iter().map(|s| if *s > 0.0 { 1.0 / (s * s) } else { 0.0 }).collect();
    if w.iter().all(|&v| v > 0.0) {
        let fixed = deltas.iter().zip(&w).map(|(d, w)| d * w).sum::<f64>() / w.iter().sum::<f64>();
        let q = deltas.iter().zip(&w).map(|(d, w)| w * (d - fixed).powi(2)).sum::<f64>();
        let chi = ChiSquared::new((k - 1) as f64).map_err(|e| Error::invalid("--and", k, e.to_string()))?;
        println!("heterogeneity: Cochran's Q {q:.1} on {} degrees of freedom, p {:.3} (the pairs' standard errors {:.2}…{:.2})", k - 1, chi.sf(q), ses.iter().copied().fold(f64::INFINITY, f64::min), ses.iter().copied().fold(0.0, f64::max));
    }
    let (m, [lo, hi]) = mean95(&rows.iter().map(|(_, o)| pooled(o)).collect::<Vec<_>>());
    println!("delta={m:+.1} lo={lo:+.1} hi={hi:+.1} n={n} pairs={k}");
    Ok(())
}

fn read_report(f: &str) -> Result<vla_lab::eval::Report> {
    let text = std::fs::read_to_string(f).map_err(|e| Error::Data { file: f.to_string(), reason: format!("cannot read: {e}") })?;
    serde_json::from_str(&text).map_err(|e| Error::Data { file: f.to_string(), reason: format!("not an evaluation report: {e}") })
}

/// `vla-lab compare`: the paired difference of reports over the same episodes, by suite and over
/// all, each report's rate with its Wilson interval, and the episodes won and lost.
pub fn compare(a: &CompareArgs) -> Result<()> {
    use vla_lab::eval::report::{mean95, wilson95};
    if !a.pairs.is_empty() {
        return compare_pooled(a);
    }
    let mut names = vec![a.base.clone(), a.other.clone()];
    names.extend(a.minus.iter().cloned());
    names.extend(a.split.iter().cloned());
    let rows = paired_rows(&names, a.shared)?;
    let minus = !a.minus.is_empty();
    let delta = |o: &[bool]| one(o[1]) - one(o[0]);
    let delta2 = |o: &[bool]| one(o[3]) - one(o[2]);
    let diff = |o: &[bool]| if minus { delta(o) - delta2(o) } else { delta(o) };
    println!("{} − {}{}, paired over {} episodes (suite, task, initial state, seed)", a.other, a.base, if minus { format!(", minus {} − {}", a.minus[1], a.minus[0]) } else { String::new() }, rows.len());
    let rate = |sel: &[&Vec<bool>], i: usize| {
        let k = sel.iter().filter(|o| o[i]).count();
        let [lo, hi] = wilson95(k, sel.len());
        format!("{:5.1} ({lo:4.1}–{hi:5.1})", 100.0 * k as f64 / sel.len().max(1) as f64)
    };
    let ci = |(m, [lo, hi]): (f64, [f64; 2])| format!("{m:+5.1} ({lo:+.1}…{hi:+.1})");
    let groups: Vec<(String, Option<bool>)> = match &a.split {
        Some(f) => vec![("all".into(), None), (format!("where {f} succeeded"), Some(true)), (format!("where {f} failed"), Some(false))],
        None => vec![("all".into(), None)],
    };
    let w = groups.iter().map(|g| g.0.chars().count()).max().unwrap_or(0).max("episodes".len());
    println!("{:<w$} {:<8} {:>4}  {:<19} {:<19} {:<21}{}", "episodes", "suite", "n", "base (95 % CI)", "other (95 % CI)", "Δ paired (95 % CI)", if minus { format!(" {:<21} {:<21}", "Δ2 (BASE2 → OTHER2)", "Δ − Δ2 (95 % CI)") } else { String::new() } + " won / lost (OTHER against BASE)");
    // The split report, when given, is the last of the paired outcomes.
    for (label, keep) in &groups {
        let in_group: Vec<&(vla_lab::eval::report::EpisodeKey, Vec<bool>)> = rows.iter().filter(|(_, o)| keep.is_none_or(|k| o[names.len() - 1] == k)).collect();
        let mut suites: Vec<vla_lab::tasks::Suite> = in_group.iter().map(|(k, _)| k.0).collect();
        suites.sort();
        suites.dedup();
        let all: Vec<Option<vla_lab::tasks::Suite>> = suites.iter().copied().map(Some).chain(std::iter::once(None)).collect();
        for suite in all {
            let sel: Vec<&Vec<bool>> = in_group.iter().filter(|(k, _)| suite.is_none_or(|s| k.0 == s)).map(|(_, o)| o).collect();
            if sel.is_empty() {
                continue;
            }
            let mean_of = |f: &dyn Fn(&[bool]) -> f64| ci(mean95(&sel.iter().map(|o| f(o)).collect::<Vec<_>>()));
            let (won, lost) = (sel.iter().filter(|o| o[1] && !o[0]).count(), sel.iter().filter(|o| o[0] && !o[1]).count());
            let extra = if minus { format!("{:<21} {:<21} {:<21} ", mean_of(&delta), mean_of(&delta2), mean_of(&diff)) } else { format!("{:<21} ", mean_of(&diff)) };
            println!("{label:<w$} {:<8} {:>4}  {} {} {extra}{won} / {lost}", suite.map_or("all", |s| s.name()), sel.len(), rate(&sel, 0), rate(&sel, 1));
        }
    }
    let (m, [lo, hi]) = mean95(&rows.iter().map(|(_, o)| diff(o)).collect::<Vec<_>>());
    println!("delta={m:+.1} lo={lo:+.1} hi={hi:+.1} n={}", rows.len());
    Ok(())
}

#[derive(Debug, clap::Subcommand)]
pub enum Sweep {
    /// the policy alone and the reasoner at each α on the same episodes (Fig. 5): a table per suite
    Alpha {
        /// the α values, comma-separated
        #[arg(long, value_name = "A,B", default_value = "1.0,0.8,0.6,0.4,0.2")]
        values: String,
        #[command(flatten)]
        args: SweepArgs,
    },
    /// the policy alone, the reasoner, and the reasoner with the other expansion (the paper's KDE
    /// at bandwidth 1; noise when the base is KDE), the token value head, the oracle world model
    /// (Fig. 6) on the same episodes
    Ablation {
        #[command(flatten)]
        args: SweepArgs,
    },
}

/// A sweep's episodes and its base reasoner.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    search: ReasonerArgs,
}

/// The policy alone and reasoner variants on the same episodes (same initial states, same
/// episode seeds), so the differences are paired.
pub fn sweep(s: &Sweep) -> Result<()> {
    use vla_lab::eval::report::{paired_diff95, wilson95};
    use vla_lab::reasoner::{WorldKind, search::Expansion, value::ValueHead};
    let (a, values) = match s {
        Sweep::Alpha { values, args } => (args, Some(values.as_str())),
        Sweep::Ablation { args } => (args, None),
    };
    let alpha = values.is_some();
    let plan = a.run.run(None)?;
    let (base, parts) = a.search.settings()?;
    plan.make(Some(&(base, parts.clone())))?;
    let mut variants: Vec<(String, vla_lab::reasoner::Settings)> = Vec::new();
    if let Some(values) = values {
        if let Some(given) = a.search.search.alpha {
            return Err(Error::invalid("--alpha", given, "sweep alpha takes --values instead"));
        }
        for v in values.split(',') {
            let x = v.trim().parse::<f32>().ok().filter(|x| (0.0..=1.0).contains(x)).ok_or_else(|| Error::invalid("--values", values, "expected α values in [0, 1], comma-separated"))?;
            let mut s = base;
            s.search.alpha = x;
            variants.push((format!("α={x}"), s));
        }
    } else {
        variants.push(("reasoner".into(), base));
        let mut s = base;
        // Fig. 6's expansion row: the paper's KDE (at Scott's own width) against the base's
        // candidates, or noise against a KDE base.
        if base.search.expansion == Expansion::Kde {
            s.search.expansion = Expansion::Noise;
        } else {
            s.search.expansion = Expansion::Kde;
            s.search.bandwidth = 1.0;
        }
        variants.push((format!("expansion={}", s.search.expansion.name()), s));
        let mut s = base;
        s.value = if base.value == ValueHead::Image { ValueHead::Token } else { ValueHead::Image };
        variants.push((format!("value={}", s.value.name()), s));
        let mut s = base;
        s.world = if base.world == WorldKind::Learned { WorldKind::Oracle } else { WorldKind::Learned };
        variants.push((format!("world={}", s.world.name()), s));
    }
    eprintln!("sweep: {} episodes per run, {} runs", plan.plan.len(), variants.len() + 1);
    let alone = run_eval(&plan, None, "policy")?;
    let mut runs = vec![("policy".to_string(), None, alone)];
    for (name, s) in variants {
        let r = run_eval(&plan, Some(&(s, parts.clone())), "reasoner")?;
        runs.push((name, Some(s), r));
    }
    let wins = |r: &vla_lab::eval::Report| r.per_episode.iter().map(|e| e.success).collect::<Vec<bool>>();
    let base_wins = wins(&runs[0].2);
    let mut table = format!("{:<10}", "suite");
    for (name, _, _) in &runs {
        table.push_str(&format!(" {name:>16}"));
    }
    table.push('\n');
    for (i, suite) in plan.suites.iter().enumerate() {
        table.push_str(&format!("{:<10}", suite.name()));
        for (_, _, r) in &runs {
            table.push_str(&format!(" {:>15.1}%", r.per_suite.get(i).map_or(0.0, |s| s.pc_success)));
        }
        table.push('\n');
    }
    table.push_str(&format!("{:<10}", "average"));
    for (_, _, r) in &runs {
        let a = &r.aggregated;
        table.push_str(&format!(" {:>16}", format!("{:.1} ({:.1}–{:.1})", a.pc_success, a.ci95[0], a.ci95[1])));
    }
    table.push('\n');
    table.push_str(&format!("{:<10}", "Δ paired"));
    let mut json_runs = Vec::new();
    for (name, s, r) in &runs {
        let (d, ci) = paired_diff95(&base_wins, &wins(r));
        table.push_str(&format!(" {:>16}", if s.is_none() { "-".to_string() } else { format!("{d:+.1} ({:+.1}–{:+.1})", ci[0], ci[1]) }));
        let k = r.per_episode.iter().filter(|e| e.success).count();
        json_runs.push(serde_json::json!({
            "name": name,
            "settings": s,
            "per_suite": r.per_suite,
            "aggregated": r.aggregated,
            "ci95": wilson95(k, r.per_episode.len()),
            "paired_diff_pp": d,
            "paired_diff_ci95": ci,
            "successes": wins(r),
            "hashes": r.per_episode.iter().map(|e| e.hash.clone()).collect::<Vec<_>>(),
            "episode_errors": r.per_episode.iter().filter(|e| e.error.is_some()).count(),
        }));
    }
    table.push('\n');
    let kind = if alpha { "alpha" } else { "ablation" };
    println!("sweep {kind} on {} ({} episodes per run, seed {}; Δ is each run minus the policy alone on the same episodes, percentage points, 95% CI)", plan.choice.make()?.name(), plan.plan.len(), plan.seed);
    print!("{table}");
    if let Some(out) = &a.run.json {
        let doc = serde_json::json!({ "sweep": kind, "policy": plan.choice.make()?.name(), "episodes": plan.plan.len(), "seed": plan.seed, "episodes_per_task": plan.k, "runs": json_runs });
        write_report(&doc, out)?;
    }
    Ok(())
}

/// `vla-lab episode`.
#[derive(Debug, clap::Args)]
pub struct EpisodeArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    #[command(flatten)]
    decode: DecodeArgs,
    /// spatial, object, goal or long
    #[arg(long, value_name = "S", required = true)]
    suite: String,
    /// the task's index in its suite, 0–9
    #[arg(long, value_name = "I", default_value_t = 0)]
    task: usize,
    /// the held-out initial state, 0–49 (with --initial-states demonstration: demonstration
    /// state J, the index 50 + J that `eval --initial-states demonstration` plays)
    #[arg(long, value_name = "J", default_value_t = 0)]
    init: usize,
    /// evaluation (the held-out states, the default) or demonstration (the states the default
    /// dataset records)
    #[arg(long, value_name = "WHICH")]
    initial_states: Option<String>,
    /// the evaluation seed (the episode's own seed is derived from it as `eval` derives it)
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// print every tick: command, hand, action, gripper, contacts, objects, goals, subtask (and the think part at each decision)
    #[arg(long)]
    trace: bool,
}

pub fn episode(a: &EpisodeArgs) -> Result<()> {
    use vla_lab::eval;
    let (choice, execute, ensemble) = a.decode.apply(a.policy.choice(Some("expert"))?)?;
    let mut p = choice.make()?;
    if let Some(m) = execute {
        let e = eval::Execute::new(p, m)?;
        p = Box::new(match ensemble {
            Some(k) => e.ensembled(k)?,
            None => e,
        });
    }
    let suite = vla_lab::tasks::Suite::parse(&a.suite)?;
    let task = vla_lab::tasks::find(suite, a.task)?;
    let (instance, index) = match on_demonstration_states(a.initial_states.as_deref())? {
        false => (task.instance(a.init)?, a.init),
        true => (task.demo_instance(a.init)?, vla_lab::tasks::INIT_STATES + a.init),
    };
    let seed = eval::episode_seed(a.seed, suite, task.index, index);
    println!("{} / task {} / init {}: {}", suite.name(), task.index, index, instance.instruction);
    let mut last_think = String::new();
    let r = eval::run_episode(&instance, p.as_mut(), Default::default(), seed, &mut |v| {
        if a.trace {
            // The think part only when it changes (once per decision), before its tick's line.
            if let Some(think) = v.cot.and_then(|c| c.split("</think>").next())
                && think != last_think
            {
                println!("     think: {}", think.trim_start_matches("<think>"));
                last_think = think.to_string();
            }
            trace(v, &instance);
        }
    });
    if let Some(e) = &r.error {
        println!("error: {e}");
    }
    println!("success={} steps={} hash={}", r.success, r.steps, r.hash);
    Ok(())
}

/// One tick of `episode --trace`.
fn trace(v: &vla_lab::eval::TickView<'_>, instance: &vla_lab::tasks::Instance) {
    let t = v.scene.tcp_pose().translation;
    let a = v.action;
    let named = v.scene.named_bodies();
    let mut touching = Vec::new();
    for x in named.iter().filter(|b| b.name.starts_with("link") || b.name.starts_with("finger")) {
        for y in named.iter().filter(|b| b.kind.is_some() || b.name == "table") {
            if v.scene.touching(x.handle, y.handle) {
                touching.push(format!("{}-{}", x.name, y.name));
            }
        }
    }
    if !touching.is_empty() {
        println!("     contacts: {}", touching.join(" "));
    }
    let objs: Vec<String> = named
        .iter()
        .filter(|b| matches!(b.kind, Some(vla_lab::scene::layout::ObjectKind::Cube | vla_lab::scene::layout::ObjectKind::Can)))
        .map(|b| {
            let p = v.scene.bodies()[b.handle].translation();
            format!("{}=({:.3},{:.3},{:.3})", b.name, p.x, p.y, p.z)
        })
        .collect();
    println!("     objects: {}", objs.join(" "));
    let goals: Vec<String> = instance.goals.iter().map(|g| format!("{}={}", g.describe(), g.holds(v.scene))).collect();
    println!("     goals: {}", goals.join(", "));
    let cmd = v.scene.commanded_tcp().translation;
    println!(
        "{:>4} cmd=({:.3},{:.3},{:.3}) tcp=({:.3},{:.3},{:.3}) a=({:+.2},{:+.2},{:+.2},{:+.0}) w={:.3} drawer={:.3} button={:.4} ok={} {}",
        v.scene.tick(),
        cmd.x,
        cmd.y,
        cmd.z,
        t.x,
        t.y,
        t.z,
        a[0],
        a[1],
        a[2],
        a[6],
        v.scene.finger_positions().iter().sum::<f32>(),
        vla_lab::tasks::predicate::drawer_extension(v.scene),
        vla_lab::tasks::predicate::button_depth(v.scene),
        v.success,
        v.cot.and_then(|c| c.split("<subtask>").nth(1)).unwrap_or("")
    );
}
