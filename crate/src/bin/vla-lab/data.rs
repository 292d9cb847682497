//! `vla-lab demos` and `vla-lab data ...`: the demonstration dataset, its check, the open-loop
//! probe of a decoder on it, and the takeover (DAgger) episodes.

use crate::args::{PolicyArgs, Progress, at_least_one, command_line, threads};
use vla_lab::{Error, Result};

/// `vla-lab demos`.
#[derive(Debug, clap::Args)]
pub struct DemosArgs {
    /// spatial, object, goal, long or all (default), comma-separated
    #[arg(long, value_name = "S")]
    suite: Option<String>,
    /// demonstrations per task (default 50), on the demonstration initial states
    #[arg(long, value_name = "K")]
    per_task: Option<usize>,
    /// failure rollouts per task (perturbed, early release, ...)
    #[arg(long, value_name = "F", default_value_t = 6)]
    failures_per_task: usize,
    /// σ of the noise added to the executed actions (DART), action units, 0 to 1
    #[arg(long, value_name = "σ", value_parser = crate::args::finite)]
    noise: Option<f32>,
    /// the directory to write the dataset to (refused if it already holds one)
    #[arg(long, value_name = "DIR", required = true)]
    out: String,
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// worker threads (default: every core); the dataset does not depend on it
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
}

pub fn demos(a: &DemosArgs) -> Result<()> {
    let suites = vla_lab::tasks::parse_suites(a.suite.as_deref().unwrap_or("all"))?;
    let per_task = a.per_task.unwrap_or(vla_lab::tasks::INIT_STATES);
    if per_task > vla_lab::tasks::DEMO_STATES {
        return Err(Error::invalid("--per-task", per_task, format!("at most {} (the demonstration initial states)", vla_lab::tasks::DEMO_STATES)));
    }
    let noise = noise(a.noise)?;
    if per_task + a.failures_per_task == 0 {
        return Err(Error::invalid("--per-task", 0, "nothing to record (and --failures-per-task is 0)"));
    }
    let dir = fresh_dataset_dir(&a.out)?;
    let threads = threads(a.threads)?;
    let jobs = vla_lab::dataset::plan(&suites, per_task, a.failures_per_task, a.seed, noise);
    let bar = Progress::new("demos", jobs.len());
    let t0 = std::time::Instant::now();
    let generator = format!("{} ({})", command_line(), env!("CARGO_PKG_VERSION"));
    let meta = vla_lab::dataset::write(dir, &jobs, threads, &generator, &|n| bar.set(n))?;
    bar.finish();
    let ok = meta.episodes.iter().filter(|e| e.success).count();
    let nominal = meta.episodes.iter().filter(|e| e.mode == vla_lab::expert::Mode::Nominal).count();
    let nominal_ok = meta.episodes.iter().filter(|e| e.mode == vla_lab::expert::Mode::Nominal && e.success).count();
    let ticks: usize = meta.episodes.iter().map(|e| e.ticks).sum();
    let bytes = dir_bytes(dir);
    println!(
        "demos: {} episodes ({nominal_ok}/{nominal} demonstrations succeeded, {} failure rollouts), {ticks} frames, {:.1} MB, {:.0} s",
        meta.episodes.len(),
        meta.episodes.len() - nominal,
        bytes as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
    for e in meta.episodes.iter().filter(|e| e.error.is_some()) {
        eprintln!("episode {} ({} task {} init {}, {}): {}", e.file, e.suite.name(), e.task, e.init, e.mode.name(), e.error.as_deref().unwrap_or(""));
    }
    println!("dataset: {} ({ok} successful episodes)", a.out);
    Ok(())
}

/// `--noise`: σ of the executed actions' noise, action units, 0 to 1.
fn noise(given: Option<f32>) -> Result<f32> {
    let noise = given.unwrap_or(vla_lab::dataset::DEFAULT_NOISE);
    if !(0.0..=1.0).contains(&noise) {
        return Err(Error::invalid("--noise", noise, "expected a σ in action units from 0 to 1"));
    }
    Ok(noise)
}

/// `--per-task K --first-state F`: K ≥ 1 demonstration initial states from the F-th, all of them
/// among the demonstration states.
fn demonstration_states(per_task: usize, first_state: usize) -> Result<()> {
    let n = vla_lab::tasks::DEMO_STATES;
    if !(1..=n).contains(&per_task) {
        return Err(Error::invalid("--per-task", per_task, format!("expected 1 to {n} (the demonstration initial states)")));
    }
    if first_state + per_task > n {
        return Err(Error::invalid("--first-state", first_state, format!("with --per-task {per_task} it runs past the {n} demonstration initial states")));
    }
    Ok(())
}

/// `--out` of a command that writes a dataset: refused if it already holds one.
fn fresh_dataset_dir(out: &str) -> Result<&std::path::Path> {
    let dir = std::path::Path::new(out);
    if dir.join("dataset.json").exists() {
        return Err(Error::invalid("--out", out, "already holds a dataset (dataset.json); choose an empty directory"));
    }
    Ok(dir)
}

fn dir_bytes(dir: &std::path::Path) -> u64 {
    let mut n = std::fs::metadata(dir.join("dataset.json")).map(|m| m.len()).unwrap_or(0);
    if let Ok(rd) = std::fs::read_dir(dir.join("episodes")) {
        for e in rd.flatten() {
            n += e.metadata().map(|m| m.len()).unwrap_or(0);
        }
    }
    n
}

#[derive(Debug, clap::Subcommand)]
pub enum Data {
    /// validate a dataset (every file, checksum and CoT schema) and print its counts
    Check {
        /// the dataset directory
        dir: String,
    },
    /// a trained decoder open loop on the dataset's frames: per phase (subtask verb), how often
    /// its first action has the clean label's sign, its mean error, the gripper's agreement
    Probe(ProbeArgs),
    /// the base dataset plus takeover episodes (a policy drives, the expert takes over and is
    /// recorded), for DAgger-style training on the states the policy drifts into
    Takeover(TakeoverArgs),
    /// the base dataset plus episodes a learned policy drives from start to end, recorded tick by
    /// tick (its successes and failures, labelled by the expert), for the reasoner's value and
    /// world model to learn the policy's own states
    Rollouts(RolloutArgs),
}

pub fn run(d: &Data) -> Result<()> {
    match d {
        Data::Check { dir } => check(dir),
        Data::Probe(a) => probe(a),
        Data::Takeover(a) => takeover(a),
        Data::Rollouts(a) => rollouts(a),
    }
}

fn check(dir: &str) -> Result<()> {
    let ds = vla_lab::dataset::Dataset::open(std::path::Path::new(dir))?;
    let bar = Progress::new("check", ds.meta.episodes.len());
    let c = ds.check()?;
    bar.finish();
    println!("dataset {dir}: format {} v{}, {}x{} images", ds.meta.format, ds.meta.version, ds.meta.image[0], ds.meta.image[1]);
    for suite in vla_lab::tasks::Suite::ALL {
        let eps: Vec<_> = ds.meta.episodes.iter().filter(|e| e.suite == suite).collect();
        if !eps.is_empty() {
            let ok = eps.iter().filter(|e| e.success).count();
            println!("  {:<8} {} episodes, {ok} successful", suite.name(), eps.len());
        }
    }
    println!(
        "episodes={} successes={} failures={} failure_rollouts={} frames={} keyframes={} bytes={} policy_episodes={}",
        c.episodes, c.successes, c.failures, c.failure_rollouts, c.ticks, c.keyframes, c.bytes, c.policy_episodes
    );
    Ok(())
}

/// `vla-lab data probe`.
#[derive(Debug, clap::Args)]
pub struct ProbeArgs {
    /// the trained decoder: hybrid (default), ar or ar-cot
    #[arg(long, value_name = "P", default_value = "hybrid")]
    policy: String,
    /// its weights file (default: the committed ones)
    #[arg(long, value_name = "FILE")]
    weights: Option<String>,
    /// the dataset directory
    #[arg(long, value_name = "DIR", required_unless_present = "first_frames")]
    data: Option<String>,
    /// instead of a dataset's frames: the first decision's location tags on the initial scenes of
    /// the evaluation's states or the demonstration states (`--states` of every task), against
    /// the expert's
    #[arg(long, value_name = "WHICH")]
    first_frames: Option<String>,
    /// initial states per task for --first-frames, 1 to 50
    #[arg(long, value_name = "K", default_value_t = 10)]
    states: usize,
    /// the first initial state for --first-frames (demonstration states 500 and up: the layouts a
    /// suite's tasks share, which `data takeover --first-state 500` records)
    #[arg(long, value_name = "K", default_value_t = 0)]
    first_state: usize,
    /// with --first-frames: instead of the tags, which object each agent-view keypoint lies on
    /// over the object suite's initial scenes (does the encoder see the objects apart?)
    #[arg(long, requires = "first_frames")]
    keypoints: bool,
    /// demonstrations probed
    #[arg(long, value_name = "N", default_value_t = 40)]
    episodes: usize,
    /// every STRIDE-th frame
    #[arg(long, value_name = "STRIDE", default_value_t = 4)]
    stride: usize,
}

fn probe(a: &ProbeArgs) -> Result<()> {
    use vla_lab::policy::layout::Decoder;
    let decoder = Decoder::parse(&a.policy).ok_or_else(|| Error::invalid("--policy", &a.policy, "expected a trained decoder: hybrid, ar or ar-cot"))?;
    let (episodes, stride) = (at_least_one("--episodes", a.episodes)?, at_least_one("--stride", a.stride)?);
    let first_frames = match a.first_frames.as_deref() {
        None => None,
        Some("evaluation") => Some(false),
        Some("demonstration") => Some(true),
        Some(other) => return Err(Error::invalid("--first-frames", other, "expected evaluation (the held-out states) or demonstration (the states the default dataset records)")),
    };
    if !(1..=vla_lab::tasks::INIT_STATES).contains(&a.states) {
        return Err(Error::invalid("--states", a.states, format!("expected 1–{} initial states per task", vla_lab::tasks::INIT_STATES)));
    }
    let (which, limit) = if first_frames == Some(true) { ("demonstration", vla_lab::tasks::DEMO_STATES) } else { ("evaluation", vla_lab::tasks::INIT_STATES) };
    let (first, last) = (a.first_state, a.first_state + a.states - 1);
    if last >= limit {
        return Err(Error::invalid("--first-state", first, format!("states {first}–{last} are past the last of the {limit} {which} states")));
    }
    let w = vla_lab::policy::vla::load_weights(decoder, a.weights.as_deref())?;
    let engine = vla_lab::policy::infer::Engine::new(w);
    if let Some(demonstration) = first_frames {
        if a.keypoints {
            println!("agent-view keypoints on the initial scenes of the object suite's {which} states {first}–{last}: the object each lies nearest to on average");
            for r in vla_lab::policy::probe::keypoint_tracking(&engine, first, a.states, demonstration)? {
                println!("{}", vla_lab::policy::probe::keypoint_line(&r));
            }
            return Ok(());
        }
        let rows = vla_lab::policy::probe::first_frames(&engine, &vla_lab::tasks::Suite::ALL, first, a.states, demonstration)?;
        println!("first decisions on the initial scenes of {which} states {first}–{last} of every task: the generated CoT's location tags against the expert's");
        for r in &rows {
            println!("{}", vla_lab::policy::probe::first_line(r));
        }
        println!("{}", vla_lab::policy::probe::swap_line(&vla_lab::policy::probe::instruction_swap(&engine, first, a.states, demonstration)?));
        return Ok(());
    }
    let data = a.data.as_deref().unwrap_or_default();
    let ds = vla_lab::dataset::Dataset::open(std::path::Path::new(data))?;
    let probe = vla_lab::policy::probe::open_loop(&engine, &ds, episodes, stride)?;
    println!("open loop on {data}: {episodes} demonstrations, every {stride}th frame; first action vs the clean label (sign where |label| > {})", vla_lab::policy::probe::SIGN_MIN);
    for r in &probe.phases {
        println!("{}", vla_lab::policy::probe::line(r));
    }
    println!("location tags (the generated CoT's against the label's), by suite and tick: 0–7 (the first chunk), 8–39, 40 and later");
    for r in &probe.tags {
        println!("{}", vla_lab::policy::probe::tag_line(r));
    }
    Ok(())
}

/// The flags of a command that adds episodes a policy drives to a dataset (`data takeover`, `data
/// rollouts`).
#[derive(Debug, clap::Args)]
pub struct AddedArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// the dataset the episodes are added to
    #[arg(long, value_name = "DIR", required = true)]
    data: String,
    /// the directory to write the aggregate dataset to
    #[arg(long, value_name = "DIR", required = true)]
    out: String,
    /// spatial, object, goal, long or all (default), comma-separated
    #[arg(long, value_name = "S")]
    suite: Option<String>,
    /// episodes per task, on its demonstration initial states
    #[arg(long, value_name = "K", default_value_t = 25)]
    per_task: usize,
    /// the first demonstration initial state taken (0: the states the default dataset records;
    /// 50 with --per-task 50: fifty layouts per task that it does not; 500 and up: layouts shared
    /// by a suite's tasks, one scene under each of its instructions)
    #[arg(long, value_name = "K", default_value_t = 0)]
    first_state: usize,
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// worker threads (default: every core); the dataset does not depend on it
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
}

/// What [`AddedArgs`] resolve to, checked, before any episode runs.
struct Added<'a> {
    dir: &'a std::path::Path,
    suites: Vec<vla_lab::tasks::Suite>,
    threads: usize,
    choice: vla_lab::policy::vla::PolicyChoice,
    base: vla_lab::dataset::Dataset,
    generator: String,
}

impl AddedArgs {
    fn open(&self) -> Result<Added<'_>> {
        let dir = fresh_dataset_dir(&self.out)?;
        let suites = vla_lab::tasks::parse_suites(self.suite.as_deref().unwrap_or("all"))?;
        demonstration_states(self.per_task, self.first_state)?;
        let threads = threads(self.threads)?;
        let choice = self.policy.choice(Some("hybrid"))?;
        let base = vla_lab::dataset::Dataset::open(std::path::Path::new(&self.data))?;
        let generator = format!("{} ({}); the episodes of {} first", command_line(), env!("CARGO_PKG_VERSION"), self.data);
        Ok(Added { dir, suites, threads, choice, base, generator })
    }
}

/// Errors of the episodes `new` on stderr, one line each.
fn report_errors(new: &[vla_lab::dataset::EpisodeMeta]) {
    for e in new.iter().filter(|e| e.error.is_some()) {
        eprintln!("episode {} ({} task {} init {}): {}", e.file, e.suite.name(), e.task, e.init, e.error.as_deref().unwrap_or(""));
    }
}

/// `vla-lab data takeover`.
#[derive(Debug, clap::Args)]
pub struct TakeoverArgs {
    #[command(flatten)]
    added: AddedArgs,
    /// the longest roll-in, as a share of the task's step limit (0: plain demonstrations, the control)
    #[arg(long, value_name = "F", default_value_t = 0.5, value_parser = crate::args::finite)]
    max_rollin: f32,
    /// σ of the noise added to the expert's executed actions (DART)
    #[arg(long, value_name = "σ", value_parser = crate::args::finite)]
    noise: Option<f32>,
}

fn takeover(t: &TakeoverArgs) -> Result<()> {
    let a = &t.added;
    if !(0.0..=1.0).contains(&t.max_rollin) {
        return Err(Error::invalid("--max-rollin", t.max_rollin, "expected the longest roll-in as a share of the task's step limit, 0 to 1"));
    }
    let noise = noise(t.noise)?;
    let Added { dir, suites, threads, choice, base, generator } = a.open()?;
    let data = &a.data;
    let jobs = vla_lab::dataset::takeover_plan(&suites, (a.first_state, a.per_task), a.seed, noise, t.max_rollin)?;
    let bar = Progress::new("takeover", jobs.len());
    let t0 = std::time::Instant::now();
    let meta = vla_lab::dataset::write_takeover(dir, &base, &jobs, &|| choice.make(), threads, &generator, &|n| bar.set(n))?;
    bar.finish();
    let new = &meta.episodes[base.meta.episodes.len()..];
    let ok = new.iter().filter(|e| e.success).count();
    let by_policy = new.iter().filter(|e| e.success && e.ticks <= 1).count();
    let ticks: usize = new.iter().map(|e| e.ticks).sum();
    let rollin: u64 = new.iter().map(|e| u64::from(e.rollin)).sum();
    println!(
        "takeover: {} episodes ({ok} succeeded, {by_policy} of them already done by the policy), {rollin} policy ticks unrecorded, {ticks} expert frames recorded, {:.0} s",
        new.len(),
        t0.elapsed().as_secs_f64()
    );
    report_errors(new);
    let what = if rollin == 0 { "plain demonstrations (no roll-in: the control)" } else { "takeovers" };
    println!("dataset: {} ({} episodes: {} from {data}, {} {what})", a.out, meta.episodes.len(), base.meta.episodes.len(), new.len());
    Ok(())
}

/// `vla-lab data rollouts`.
#[derive(Debug, clap::Args)]
pub struct RolloutArgs {
    #[command(flatten)]
    added: AddedArgs,
    /// ticks of the expert's plan stored per frame (the resumed expert driven on a copy of the
    /// scene from the frame's state; a chunk of the policy learns from it); 0 stores none, and
    /// a chunk then learns from the labels along the policy's own path
    #[arg(long, default_value_t = 8, value_name = "TICKS")]
    plan: usize,
}

fn rollouts(r: &RolloutArgs) -> Result<()> {
    let a = &r.added;
    let Added { dir, suites, threads, choice, base, generator } = a.open()?;
    let data = &a.data;
    let jobs = vla_lab::dataset::rollout_plan(&suites, (a.first_state, a.per_task), a.seed);
    let bar = Progress::new("rollouts", jobs.len());
    let t0 = std::time::Instant::now();
    let meta = vla_lab::dataset::write_rollouts(dir, &base, (&jobs, r.plan), &|| choice.make(), threads, &generator, &|n| bar.set(n))?;
    bar.finish();
    let new = &meta.episodes[base.meta.episodes.len()..];
    let ok = new.iter().filter(|e| e.success).count();
    let ticks: usize = new.iter().map(|e| e.ticks).sum();
    println!("rollouts: {} policy episodes ({ok} succeeded), {ticks} frames recorded, {:.0} s", new.len(), t0.elapsed().as_secs_f64());
    report_errors(new);
    println!("dataset: {} ({} episodes: {} from {data}, {} policy episodes)", a.out, meta.episodes.len(), base.meta.episodes.len(), new.len());
    Ok(())
}
