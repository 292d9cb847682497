//! The evaluation report: one JSON shape for every run, close to LeRobot's `eval_info.json`:
//! `per_episode`, `per_task`, `per_suite`, `aggregated` (success in percent with a 95 % Wilson
//! interval) and the `settings` that produced it.

use crate::scene::Perturbation;
use crate::tasks::{self, Suite};

/// One episode's outcome.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeResult {
    /// Suite.
    pub suite: Suite,
    /// Task index.
    pub task: usize,
    /// Initial state.
    pub init: usize,
    /// Episode seed.
    pub seed: u64,
    /// Whether all goals held before the step limit.
    pub success: bool,
    /// Ticks run.
    pub steps: u32,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Trajectory hash at the end (determinism checks).
    pub hash: String,
    /// Why the episode stopped early (physics diverged, bad policy output), if it did.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub error: Option<String>,
}

/// Everything that produced a report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Settings {
    /// Policy name.
    pub policy: String,
    /// Whether the policy read privileged state (the expert).
    pub privileged: bool,
    /// Suites run.
    pub suites: Vec<Suite>,
    /// Initial states per task.
    pub episodes_per_task: usize,
    /// Evaluation seed (chooses initial states and seeds every episode).
    pub seed: u64,
    /// Perturbations.
    pub perturbation: Perturbation,
    /// Worker threads (results do not depend on it).
    pub threads: usize,
    /// Crate version.
    pub version: String,
    /// Further policy settings (CoT mode, reasoner, weights), as later issues add them.
    #[serde(default)]
    pub extra: serde_json::Map<String, serde_json::Value>,
    /// The slice of the episode list this report holds (`vla-lab eval --shard`); absent for a
    /// whole evaluation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
}

/// Shard `index` of `count`: the episodes at plan positions `index, index + count, …` (so every
/// shard holds a share of every suite).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Shard {
    /// Which shard, from 0.
    pub index: usize,
    /// How many shards.
    pub count: usize,
}

impl Shard {
    /// Parses `i/n` (0 ≤ i < n).
    pub fn parse(v: &str) -> crate::Result<Self> {
        let bad = |why: &str| crate::Error::invalid("--shard", v, why);
        let (i, n) = v.split_once('/').ok_or_else(|| bad("expected i/n, e.g. 0/4 (shard i of n, counted from 0)"))?;
        let (index, count) = (i.trim().parse::<usize>().map_err(|_| bad("i is not a whole number"))?, n.trim().parse::<usize>().map_err(|_| bad("n is not a whole number"))?);
        let s = Self { index, count };
        if !s.in_range() {
            return Err(bad("expected 0 ≤ i < n"));
        }
        Ok(s)
    }

    /// Whether 0 ≤ index < count: what `--shard` and a shard read from a report are held to.
    pub fn in_range(&self) -> bool {
        self.index < self.count
    }

    /// This shard's episodes of `plan`.
    pub fn take<T: Clone>(&self, plan: &[T]) -> Vec<T> {
        plan.iter().skip(self.index).step_by(self.count).cloned().collect()
    }

    /// [`Self::take`], refusing more shards than `plan` has episodes (`what` names the setting).
    pub fn take_checked<T: Clone>(&self, plan: &[T], what: &str) -> crate::Result<Vec<T>> {
        if self.count > plan.len() {
            return Err(crate::Error::invalid(what, format!("{}/{}", self.index, self.count), format!("more shards than the {} episodes", plan.len())));
        }
        Ok(self.take(plan))
    }
}

/// Success of one task.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TaskRow {
    /// Suite.
    pub suite: Suite,
    /// Task index.
    pub task: usize,
    /// Instruction.
    pub instruction: String,
    /// Success, percent.
    pub pc_success: f64,
    /// Episodes.
    pub n_episodes: usize,
    /// Mean ticks of the successful episodes.
    pub mean_steps_success: Option<f64>,
}

/// Success of one suite.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SuiteRow {
    /// Suite.
    pub suite: Suite,
    /// Success, percent.
    pub pc_success: f64,
    /// Episodes.
    pub n_episodes: usize,
}

/// Over all episodes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Aggregated {
    /// Success, percent.
    pub pc_success: f64,
    /// 95 % Wilson score interval of the success rate, percent `[low, high]`.
    pub ci95: [f64; 2],
    /// Episodes.
    pub n_episodes: usize,
    /// Wall time of the whole evaluation, seconds.
    pub eval_s: f64,
    /// Episodes per second of wall time.
    pub episodes_per_s: f64,
}

/// The report.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Report {
    /// Every episode, in plan order.
    pub per_episode: Vec<EpisodeResult>,
    /// Per task.
    pub per_task: Vec<TaskRow>,
    /// Per suite.
    pub per_suite: Vec<SuiteRow>,
    /// Overall.
    pub aggregated: Aggregated,
    /// What produced it.
    pub settings: Settings,
}

/// 95 % Wilson score interval for `k` successes of `n`, percent.
pub fn wilson95(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 100.0];
    }
    let z = 1.959_964f64;
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    [100.0 * (centre - half).max(0.0), 100.0 * (centre + half).min(1.0)]
}

/// The paired difference `b − a` of two success lists over the same episodes, percentage points,
/// with a 95 % normal-approximation interval of the mean of the per-episode differences.
pub fn paired_diff95(a: &[bool], b: &[bool]) -> (f64, [f64; 2]) {
    let d: Vec<f64> = a.iter().zip(b).map(|(&x, &y)| f64::from(u8::from(y)) - f64::from(u8::from(x))).collect();
    mean95(&d)
}

/// The mean of per-episode differences of outcomes (each a success's 1 minus another's, or a
/// difference of two such differences), percentage points, with a 95 % normal-approximation
/// interval; no episodes give 0 within ±100.
pub fn mean95(d: &[f64]) -> (f64, [f64; 2]) {
    let n = d.len();
    if n == 0 {
        return (0.0, [-100.0, 100.0]);
    }
    let mean = d.iter().sum::<f64>() / n as f64;
    let var = if n > 1 { d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
    let half = 1.959_964 * (var / n as f64).sqrt();
    (100.0 * mean, [100.0 * (mean - half), 100.0 * (mean + half)])
}

/// An episode's identity across reports: suite, task, initial state and episode seed.
pub type EpisodeKey = (Suite, usize, usize, u64);

impl EpisodeResult {
    /// The episode's identity across reports.
    pub fn key(&self) -> EpisodeKey {
        (self.suite, self.task, self.init, self.seed)
    }
}

/// The reports' outcomes episode by episode, in the first report's order (`vla-lab compare`):
/// every report must hold the same episodes, each once; otherwise the error names the report
/// (`names[i]` names `reports[i]`) and the first episode it lacks, holds twice or holds extra.
/// With `shared`, the episodes every report holds (the 500 spatial ones of an all-suite run, say);
/// none shared is refused.
pub fn paired_outcomes(reports: &[&Report], names: &[String], shared: bool) -> crate::Result<Vec<(EpisodeKey, Vec<bool>)>> {
    let name = |i: usize| names.get(i).cloned().unwrap_or_else(|| format!("report {i}"));
    let show = |k: &EpisodeKey| format!("{} task {} initial state {} seed {}", k.0.name(), k.1, k.2, k.3);
    let mut maps = Vec::with_capacity(reports.len());
    for (i, r) in reports.iter().enumerate() {
        let mut m = std::collections::HashMap::with_capacity(r.per_episode.len());
        for e in &r.per_episode {
            if m.insert(e.key(), e.success).is_some() {
                return Err(crate::Error::Data { file: name(i), reason: format!("holds the episode {} twice", show(&e.key())) });
            }
        }
        maps.push(m);
    }
    let first = reports.first().ok_or_else(|| crate::Error::invalid("compare", "", "no report given"))?;
    let mut out = Vec::with_capacity(first.per_episode.len());
    for e in &first.per_episode {
        let k = e.key();
        if shared && !maps.iter().all(|m| m.contains_key(&k)) {
            continue;
        }
        let row = maps.iter().enumerate().map(|(i, m)| m.get(&k).copied().ok_or_else(|| crate::Error::Data { file: name(i), reason: format!("lacks the episode {} that {} holds: the reports are not of the same episodes", show(&k), name(0)) })).collect::<crate::Result<Vec<bool>>>()?;
        out.push((k, row));
    }
    if shared && out.is_empty() {
        return Err(crate::Error::invalid("compare", names.join(" "), "the reports share no episode"));
    }
    if let Some((i, m)) = maps.iter().enumerate().find(|(_, m)| !shared && m.len() != out.len()) {
        let extra = reports[i].per_episode.iter().map(EpisodeResult::key).find(|k| !maps[0].contains_key(k)).map_or_else(String::new, |k| show(&k));
        return Err(crate::Error::Data { file: name(i), reason: format!("holds {} episodes, {} holds {} (first extra: {extra})", m.len(), name(0), out.len()) });
    }
    Ok(out)
}

fn pc(k: usize, n: usize) -> f64 {
    if n == 0 { 0.0 } else { 100.0 * k as f64 / n as f64 }
}

impl Report {
    /// Builds the report from episodes in plan order.
    pub fn new(per_episode: Vec<EpisodeResult>, settings: Settings, eval_s: f64) -> Self {
        let mut per_task = Vec::new();
        let mut per_suite = Vec::new();
        for &suite in &settings.suites {
            let in_suite: Vec<&EpisodeResult> = per_episode.iter().filter(|e| e.suite == suite).collect();
            if in_suite.is_empty() {
                continue;
            }
            for t in tasks::suite_tasks(suite) {
                let eps: Vec<&&EpisodeResult> = in_suite.iter().filter(|e| e.task == t.index).collect();
                if eps.is_empty() {
                    continue;
                }
                let ok: Vec<&&&EpisodeResult> = eps.iter().filter(|e| e.success).collect();
                let mean_steps_success = (!ok.is_empty()).then(|| ok.iter().map(|e| f64::from(e.steps)).sum::<f64>() / ok.len() as f64);
                per_task.push(TaskRow {
                    suite,
                    task: t.index,
                    instruction: t.instruction.clone(),
                    pc_success: pc(ok.len(), eps.len()),
                    n_episodes: eps.len(),
                    mean_steps_success,
                });
            }
            let k = in_suite.iter().filter(|e| e.success).count();
            per_suite.push(SuiteRow { suite, pc_success: pc(k, in_suite.len()), n_episodes: in_suite.len() });
        }
        let k = per_episode.iter().filter(|e| e.success).count();
        let n = per_episode.len();
        let aggregated = Aggregated {
            pc_success: pc(k, n),
            ci95: wilson95(k, n),
            n_episodes: n,
            eval_s,
            episodes_per_s: if eval_s > 0.0 { n as f64 / eval_s } else { 0.0 },
        };
        Self { per_episode, per_task, per_suite, aggregated, settings }
    }

    /// Joins the reports of the shards of one evaluation (`vla-lab merge`) into the report the
    /// unsharded run writes: the same episodes in plan order, so the same tables. Refuses reports
    /// that are not shards, shards of different settings (everything but the shard and the
    /// threads must agree), a shard twice, or a missing shard, naming the file (`names[i]` is
    /// report `i`'s). Wall time is the slowest shard's (they run side by side); threads add up.
    pub fn merge(parts: &[Report], names: &[String]) -> crate::Result<Report> {
        let name = |i: usize| names.get(i).cloned().unwrap_or_else(|| format!("report {i}"));
        let bad = |i: usize, why: String| crate::Error::Data { file: name(i), reason: why };
        let first = parts.first().ok_or_else(|| crate::Error::invalid("merge", "", "no report given"))?;
        let shard_of = |i: usize, r: &Report| match r.settings.shard {
            None => Err(bad(i, "is not a shard (its settings have no `shard`)".into())),
            Some(s) if !s.in_range() => Err(bad(i, format!("has shard {}/{}: expected 0 ≤ i < n", s.index, s.count))),
            Some(s) => Ok(s),
        };
        let count = shard_of(0, first)?.count;
        let common = |r: &Report| Settings { shard: None, threads: 0, ..r.settings.clone() };
        let mut by_index: Vec<Option<usize>> = vec![None; count];
        for (i, r) in parts.iter().enumerate() {
            let s = shard_of(i, r)?;
            if s.count != count {
                return Err(bad(i, format!("is shard {}/{}, the others are of {count}", s.index, s.count)));
            }
            if common(r) != common(first) {
                return Err(bad(i, format!("was run with other settings than {}", name(0))));
            }
            if let Some(j) = by_index[s.index].replace(i) {
                return Err(bad(i, format!("is shard {}/{count} again (also {})", s.index, name(j))));
            }
        }
        let missing: Vec<String> = (0..count).filter(|&k| by_index[k].is_none()).map(|k| format!("{k}/{count}")).collect();
        if !missing.is_empty() {
            return Err(crate::Error::invalid("merge", names.join(" "), format!("shard {} missing", missing.join(", "))));
        }
        let shards: Vec<&Report> = by_index.iter().map(|i| &parts[i.expect("checked")]).collect();
        let total: usize = shards.iter().map(|r| r.per_episode.len()).sum();
        for (k, r) in shards.iter().enumerate() {
            let expect = (total + count - 1 - k) / count;
            if r.per_episode.len() != expect {
                return Err(bad(by_index[k].unwrap_or(0), format!("holds {} episodes; shard {k}/{count} of {total} holds {expect}", r.per_episode.len())));
            }
        }
        let per_episode = (0..total).map(|j| shards[j % count].per_episode[j / count].clone()).collect();
        let eval_s = shards.iter().map(|r| r.aggregated.eval_s).fold(0.0, f64::max);
        let threads = shards.iter().map(|r| r.settings.threads).sum();
        Ok(Report::new(per_episode, Settings { threads, ..common(first) }, eval_s))
    }

    /// The per-task table, then one line per suite and the average, as printed by `vla-lab eval`.
    pub fn table(&self) -> String {
        let mut out = format!("{:<8} {:>4} {:>8} {:>5} {:>7}  instruction\n", "suite", "task", "success", "n", "steps");
        for r in &self.per_task {
            let steps = r.mean_steps_success.map_or("-".to_string(), |s| format!("{s:.0}"));
            out.push_str(&format!("{:<8} {:>4} {:>7.1}% {:>5} {:>7}  {}\n", r.suite.name(), r.task, r.pc_success, r.n_episodes, steps, r.instruction));
        }
        for s in &self.per_suite {
            out.push_str(&format!("suite {:<8} {:>6.1}% of {}\n", s.suite.name(), s.pc_success, s.n_episodes));
        }
        let a = &self.aggregated;
        out.push_str(&format!(
            "average {:.1}% (95% CI {:.1}–{:.1}) over {} episodes in {:.1} s ({:.2} episodes/s)\n",
            a.pc_success, a.ci95[0], a.ci95[1], a.n_episodes, a.eval_s, a.episodes_per_s
        ));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_reference_values() {
        // 8/10: Wilson 95 % is [49.0, 94.3] (e.g. statsmodels proportion_confint method="wilson").
        let [lo, hi] = wilson95(8, 10);
        assert!((lo - 49.02).abs() < 0.05 && (hi - 94.33).abs() < 0.05, "{lo} {hi}");
        let [lo, hi] = wilson95(0, 20);
        assert!(lo == 0.0 && (hi - 16.11).abs() < 0.05, "{lo} {hi}");
        // Paired: 3 wins and 1 loss over 10 episodes: +20 pp; sd of (1,1,1,-1,0×6) is 0.6325, so
        // the half-width is 1.96 · 0.6325 / √10 = 0.392.
        let a = [false, false, false, true, false, false, false, false, false, false];
        let b = [true, true, true, false, false, false, false, false, false, false];
        let (d, ci) = paired_diff95(&a, &b);
        assert!((d - 20.0).abs() < 1e-9 && (ci[0] - (20.0 - 39.2)).abs() < 0.1 && (ci[1] - 59.2).abs() < 0.1, "{d} {ci:?}");
        assert_eq!(paired_diff95(&a, &a).0, 0.0);
        // A difference in differences: (1, 0, −1, 0) has mean 0 and sd √(2/3), half-width
        // 1.96 · 0.8165 / 2 = 0.800.
        let (m, [lo, hi]) = mean95(&[1.0, 0.0, -1.0, 0.0]);
        assert!(m == 0.0 && (lo + 80.0).abs() < 0.05 && (hi - 80.0).abs() < 0.05, "{m} {lo} {hi}");
        assert_eq!(mean95(&[]), (0.0, [-100.0, 100.0]));
    }

    fn report(episodes: &[(Suite, usize, usize, u64, bool)]) -> Report {
        let per_episode = episodes
            .iter()
            .map(|&(suite, task, init, seed, success)| EpisodeResult { suite, task, init, seed, success, steps: 1, seconds: 0.0, hash: String::new(), error: None })
            .collect();
        let settings = Settings { policy: "test".into(), privileged: false, suites: vec![Suite::Spatial, Suite::Goal], episodes_per_task: 1, seed: 0, perturbation: Perturbation::default(), threads: 1, version: String::new(), extra: Default::default(), shard: None };
        Report::new(per_episode, settings, 1.0)
    }

    #[test]
    fn reports_pair_episode_by_episode_and_other_episodes_are_named() {
        use Suite::{Goal, Spatial};
        let a = report(&[(Spatial, 0, 0, 7, true), (Spatial, 0, 1, 8, false), (Goal, 2, 0, 9, false)]);
        // The same episodes in another order pair by identity, not by position.
        let b = report(&[(Goal, 2, 0, 9, true), (Spatial, 0, 1, 8, true), (Spatial, 0, 0, 7, false)]);
        let names = ["a.json".to_string(), "b.json".to_string()];
        let rows = paired_outcomes(&[&a, &b], &names, false).unwrap();
        assert_eq!(rows, vec![((Spatial, 0, 0, 7), vec![true, false]), ((Spatial, 0, 1, 8), vec![false, true]), ((Goal, 2, 0, 9), vec![false, true])]);
        // Another seed is another episode; a missing, a repeated and an extra episode are refused
        // by the report's name and the episode.
        let other_seed = report(&[(Goal, 2, 0, 9, true), (Spatial, 0, 1, 8, true), (Spatial, 0, 0, 6, false)]);
        let e = paired_outcomes(&[&a, &other_seed], &names, false).unwrap_err().to_string();
        assert!(e.contains("b.json") && e.contains("lacks the episode spatial task 0 initial state 0 seed 7"), "{e}");
        let twice = report(&[(Goal, 2, 0, 9, true), (Goal, 2, 0, 9, true), (Spatial, 0, 1, 8, true), (Spatial, 0, 0, 7, false)]);
        let e = paired_outcomes(&[&a, &twice], &names, false).unwrap_err().to_string();
        assert!(e.contains("b.json") && e.contains("holds the episode goal task 2 initial state 0 seed 9 twice"), "{e}");
        let extra = report(&[(Goal, 2, 0, 9, true), (Spatial, 0, 1, 8, true), (Spatial, 0, 0, 7, false), (Goal, 3, 0, 1, true)]);
        let e = paired_outcomes(&[&a, &extra], &names, false).unwrap_err().to_string();
        assert!(e.contains("b.json") && e.contains("holds 4 episodes") && e.contains("first extra: goal task 3 initial state 0 seed 1"), "{e}");
        // Shared: the episodes both hold, in the first report's order; none shared is refused.
        let rows = paired_outcomes(&[&extra, &other_seed], &names, true).unwrap();
        assert_eq!(rows, vec![((Goal, 2, 0, 9), vec![true, true]), ((Spatial, 0, 1, 8), vec![true, true])]);
        let apart = report(&[(Goal, 5, 0, 9, true)]);
        let e = paired_outcomes(&[&a, &apart], &names, true).unwrap_err().to_string();
        assert!(e.contains("share no episode"), "{e}");
    }
}
