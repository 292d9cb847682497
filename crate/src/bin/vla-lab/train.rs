//! `vla-lab train ...`: supervised fine-tuning, DeepThinkVLA's RL stage (GRPO), and the
//! reasoner's world model, value and KDE prior. Each writes its files and the command that made
//! them; a rerun of the same command resumes from its checkpoint.

use crate::args::{Progress, backend, command_line, task_filter, threads};
use vla_lab::{Error, Result};

#[derive(Debug, clap::Subcommand)]
pub enum Train {
    /// supervised fine-tuning on a demonstration dataset; writes DIR/weights.bin, DIR/config.json,
    /// DIR/train_log.csv and a checkpoint each epoch and every STEPS steps within one (a rerun of
    /// the same command resumes, mid-epoch too)
    Sft(SftArgs),
    /// DeepThinkVLA's RL stage: GRPO rollouts in the simulator from demonstration initial states,
    /// reward success + format, group-standardised advantages, clipped token-level surrogate;
    /// writes DIR/weights.bin, DIR/config.json, DIR/train_log.csv, DIR/grpo_log.jsonl and a
    /// checkpoint each update (a rerun resumes)
    Grpo(GrpoArgs),
    /// the reasoner's learned world model (all episodes, failure rollouts included) and its KDE
    /// action prior; writes DIR/world_model.bin and DIR/kde.bin
    WorldModel(ReasonerTrainArgs),
    /// the reasoner's value (image head and token head) over the hybrid policy's frozen patch
    /// encoder, on linear progress (successes), Monte-Carlo returns or the outcome (successes and
    /// failures); writes DIR/value.bin
    Value(ValueArgs),
    /// the reasoner's KDE action prior from the nominal demonstrations' clean labels, P chunks per
    /// task with each point's task id (for --kde-scope task); writes DIR/kde.bin
    Kde(KdeArgs),
}

pub fn run(t: &Train) -> Result<()> {
    match t {
        Train::Sft(a) => sft(a),
        Train::Grpo(a) => grpo(a),
        Train::WorldModel(a) => reasoner(a, None),
        Train::Value(a) => reasoner(&a.common, Some(a)),
        Train::Kde(a) => kde(a),
    }
}

/// A training command's dataset and output directory (`--data`, `--out`).
#[derive(Debug, clap::Args)]
pub struct Dirs {
    /// the dataset directory (`vla-lab demos --out DIR`)
    #[arg(long, value_name = "DIR")]
    data: Option<String>,
    /// the output directory (default: assets/reasoner for the reasoner's parts; required for sft)
    #[arg(long, value_name = "DIR")]
    out: Option<String>,
}

impl Dirs {
    /// `--data` (checked to hold a dataset) and `--out` (created; `default` where it may be left out).
    fn checked<'a>(&'a self, default_out: Option<&'a str>) -> Result<(&'a str, &'a str)> {
        let data = self.data.as_deref().ok_or_else(|| Error::invalid("--data", "", "missing: the dataset directory (vla-lab demos --out DIR)"))?;
        let out = self.out.as_deref().or(default_out).ok_or_else(|| Error::invalid("--out", "", "missing: the output directory, e.g. assets/policy/hybrid"))?;
        if !std::path::Path::new(data).join("dataset.json").exists() {
            return Err(Error::invalid("--data", data, "no dataset.json there (make one with `vla-lab demos --out DIR`)"));
        }
        std::fs::create_dir_all(out).map_err(|e| Error::invalid("--out", out, format!("cannot create: {e}")))?;
        Ok((data, out))
    }
}

/// `vla-lab train sft`.
#[derive(Debug, clap::Args)]
pub struct SftArgs {
    #[command(flatten)]
    dirs: Dirs,
    /// hybrid (default), ar or ar-cot
    #[arg(long, value_name = "D", default_value = "hybrid")]
    decoder: String,
    /// tiny, default, long, film, aux, aux-long, wide or wide-film
    #[arg(long, value_name = "P", default_value = "default")]
    preset: String,
    /// passes over the samples, 1 to 1000 (default: the preset's)
    #[arg(long, value_name = "E")]
    epochs: Option<usize>,
    /// AdamW's peak learning rate, after the warm-up and before the cosine decay to a tenth of it
    /// (default: the preset's; a lower one for a last epoch from --init anneals instead of restarting)
    #[arg(long, value_name = "LR", value_parser = crate::args::finite)]
    lr: Option<f32>,
    /// weight of the chain of thought's location tags (`red cube (left-front)`: the words in
    /// the brackets) in its loss, the other words 1; 1 to 100 (default 1)
    #[arg(long, value_name = "W", value_parser = crate::args::finite)]
    tag_weight: Option<f32>,
    /// weight of the keypoint loss, 0 to 100 (default 0): the first agent-view keypoints pulled
    /// onto the image positions of the red, green and blue cubes, the yellow and white cans, the
    /// bowl, the plate and the basket
    #[arg(long, value_name = "W", value_parser = crate::args::finite)]
    keypoint_weight: Option<f32>,
    /// extra copies per epoch of each demonstration's first frame, 0 to 50 (default 0): the frame
    /// where only the instruction and the image say which object is meant
    #[arg(long, value_name = "K")]
    initial_oversample: Option<usize>,
    /// whose first frames --initial-oversample copies: recorded (every episode's first
    /// recorded frame, a takeover's too, which is wherever its roll-in left the arm; the
    /// default) or scene (only episodes recorded from the task's initial scene)
    #[arg(long, value_name = "WHICH")]
    initial_frames: Option<String>,
    /// weights to start from instead of a fresh initialisation
    #[arg(long, value_name = "WEIGHTS")]
    init: Option<String>,
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// worker threads (default: every core)
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// a checkpoint every STEPS steps inside an epoch too (0: per epoch only)
    #[arg(long, value_name = "STEPS", default_value_t = 500)]
    checkpoint_every: usize,
    /// the episodes learned from: expert (the demonstrations, default), all (with the
    /// episodes of `data rollouts`, labelled by the expert: DAgger) or policy (those alone)
    #[arg(long, value_name = "SET")]
    episodes: Option<String>,
    /// cpu (burn's flex backend, default) or wgpu (burn's wgpu backend on the adapter wgpu picks:
    /// a GPU through Vulkan, Metal or DX12; Mesa's lavapipe on a machine without one)
    #[arg(long, value_name = "B", default_value = "cpu")]
    backend: String,
}

fn sft(a: &SftArgs) -> Result<()> {
    use vla_lab::policy::{layout::Decoder, train};
    let decoder = Decoder::parse(&a.decoder).ok_or_else(|| Error::invalid("--decoder", &a.decoder, "expected hybrid, ar or ar-cot"))?;
    let mut preset = train::Preset::named(&a.preset)?;
    if let Some(epochs) = a.epochs {
        if !(1..=1000).contains(&epochs) {
            return Err(Error::invalid("--epochs", epochs, "expected 1 to 1000 passes over the samples"));
        }
        preset.epochs = epochs;
    }
    if let Some(lr) = a.lr {
        if !(lr > 0.0 && lr <= 1.0) {
            return Err(Error::invalid("--lr", lr, "expected a peak learning rate above 0 and at most 1"));
        }
        preset.lr = f64::from(lr);
    }
    if let Some(w) = a.tag_weight {
        if !(1.0..=100.0).contains(&w) {
            return Err(Error::invalid("--tag-weight", w, "expected a weight from 1 to 100 for the location tags' words (1: as every other word)"));
        }
        preset.tag_weight = w;
    }
    if let Some(w) = a.keypoint_weight {
        if !(0.0..=100.0).contains(&w) {
            return Err(Error::invalid("--keypoint-weight", w, "expected a weight from 0 to 100 for the keypoint loss (0: none)"));
        }
        let tracked = vla_lab::policy::train::KEYPOINT_OBJECTS.len();
        if w > 0.0 && preset.keypoints < tracked {
            return Err(Error::invalid("--keypoint-weight", w, format!("preset `{}` has {} keypoints per view, fewer than the {tracked} objects the loss tracks", preset.name, preset.keypoints)));
        }
        preset.keypoint_weight = w;
    }
    if let Some(k) = a.initial_oversample {
        if k > 50 {
            return Err(Error::invalid("--initial-oversample", k, "expected 0 to 50 extra copies of each first frame per epoch"));
        }
        preset.initial_oversample = k;
    }
    if let Some(w) = a.initial_frames.as_deref() {
        preset.initial_frames = train::InitialFrames::parse(w).ok_or_else(|| Error::invalid("--initial-frames", w, "expected recorded (every episode's first recorded frame) or scene (only episodes recorded from the task's initial scene)"))?;
    }
    if let Some(e) = a.episodes.as_deref() {
        preset.episodes = vla_lab::dataset::EpisodeSet::parse(e)?;
    }
    let threads = threads(a.threads)?;
    let backend = backend(&a.backend)?;
    let (data, out) = a.dirs.checked(None)?;
    let command = command_line();
    let t0 = std::time::Instant::now();
    let mut bar: Option<Progress> = None;
    let mut last_print = std::time::Instant::now();
    // Mid-epoch checkpoints (default every 500 steps: 6–12 minutes of two cores), so a run on a
    // shared machine keeps its progress when a session ends inside an epoch.
    let job = train::Job {
        data: std::path::Path::new(data),
        out: std::path::Path::new(out),
        decoder,
        preset: &preset,
        seed: a.seed,
        threads,
        command: &command,
        init: a.init.as_deref().map(std::path::Path::new),
        checkpoint_every: a.checkpoint_every,
        backend,
    };
    let trained = train::train(&job, &mut |s| {
        let b = bar.get_or_insert_with(|| Progress::new("train", s.total));
        b.set_with(s.step, &format!("loss {:.3} (cot {:.3}, action {:.3}) epoch {}", s.loss, s.cot, s.act, s.epoch + 1));
        if !b.on && last_print.elapsed().as_secs() >= 30 {
            eprintln!("step {}/{} epoch {} loss {:.4} (cot {:.4}, action {:.4})", s.step, s.total, s.epoch + 1, s.loss, s.cot, s.act);
            last_print = std::time::Instant::now();
        }
    })?;
    if let Some(b) = bar {
        b.finish();
    }
    println!(
        "trained {} ({} parameters, {} samples per epoch, {} steps run) in {:.0} s: epoch loss {:.4} -> {:.4}",
        decoder.name(),
        trained.weights.parameters(),
        trained.samples,
        trained.steps_run,
        t0.elapsed().as_secs_f64(),
        trained.first_epoch_loss,
        trained.last_epoch_loss
    );
    println!("weights: {out}/weights.bin");
    Ok(())
}

/// `vla-lab train grpo`: every hyperparameter defaults to the preset's.
#[derive(Debug, clap::Args)]
pub struct GrpoArgs {
    /// the SFT weights to start from, e.g. assets/policy/hybrid/weights.bin
    #[arg(long, value_name = "WEIGHTS", required = true)]
    init: String,
    /// the output directory, e.g. assets/policy/hybrid-grpo
    #[arg(long, value_name = "DIR", required = true)]
    out: String,
    /// tiny or default
    #[arg(long, value_name = "P", default_value = "default")]
    preset: String,
    /// spatial, object, goal, long or all (default), comma-separated
    #[arg(long, value_name = "S")]
    suite: Option<String>,
    /// task indices within each suite, comma-separated (default: every task)
    #[arg(long, value_name = "I,J")]
    task: Option<String>,
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// worker threads (default: every core); the run does not depend on it
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// policy updates
    #[arg(long, value_name = "U")]
    updates: Option<usize>,
    /// groups (task, initial state) per update
    #[arg(long, value_name = "K")]
    groups: Option<usize>,
    /// trajectories per group
    #[arg(long, value_name = "G")]
    group: Option<usize>,
    /// decisions trained on per update, drawn from the kept trajectories (0: every one)
    #[arg(long, value_name = "D")]
    decisions: Option<usize>,
    /// samples per gradient step
    #[arg(long, value_name = "M")]
    minibatch: Option<usize>,
    /// passes over each update's samples
    #[arg(long, value_name = "E")]
    ppo_epochs: Option<usize>,
    /// the chain of thought's sampling temperature
    #[arg(long, value_name = "T", value_parser = crate::args::finite)]
    cot_temp: Option<f32>,
    /// the action tokens' sampling temperature
    #[arg(long, value_name = "T", value_parser = crate::args::finite)]
    action_temp: Option<f32>,
    /// the KL penalty to the SFT reference (0: off)
    #[arg(long, value_name = "B", value_parser = crate::args::finite)]
    beta: Option<f32>,
    /// AdamW's learning rate
    #[arg(long, value_name = "LR", value_parser = crate::args::finite)]
    lr: Option<f32>,
    /// ε_low of the clipped surrogate
    #[arg(long, value_name = "E", value_parser = crate::args::finite)]
    clip_low: Option<f32>,
    /// ε_high of the clipped surrogate
    #[arg(long, value_name = "E", value_parser = crate::args::finite)]
    clip_high: Option<f32>,
    /// the success reward's weight α_s
    #[arg(long, value_name = "A", value_parser = crate::args::finite)]
    alpha_s: Option<f32>,
    /// the format reward's weight α_f
    #[arg(long, value_name = "A", value_parser = crate::args::finite)]
    alpha_f: Option<f32>,
    /// drop groups whose reward (or success) does not vary: reward or success
    #[arg(long, value_name = "F")]
    filter: Option<String>,
    /// keep a task while its group success is above this share (default 0.1)
    #[arg(long, value_name = "P", value_parser = crate::args::finite)]
    pool_low: Option<f32>,
    /// ... and below this one (default 0.9)
    #[arg(long, value_name = "P", value_parser = crate::args::finite)]
    pool_high: Option<f32>,
    /// share of the groups rolled out with the chain of thought masked (0: every group in Full CoT)
    #[arg(long, value_name = "P", value_parser = crate::args::finite)]
    mask_share: Option<f32>,
}

fn grpo(a: &GrpoArgs) -> Result<()> {
    use vla_lab::policy::grpo;
    let mut p = grpo::Preset::named(&a.preset)?;
    p.updates = a.updates.unwrap_or(p.updates);
    p.groups = a.groups.unwrap_or(p.groups);
    p.group = a.group.unwrap_or(p.group);
    p.decisions = a.decisions.unwrap_or(p.decisions);
    p.minibatch = a.minibatch.unwrap_or(p.minibatch);
    p.ppo_epochs = a.ppo_epochs.unwrap_or(p.ppo_epochs);
    p.cot_temp = a.cot_temp.unwrap_or(p.cot_temp);
    p.action_temp = a.action_temp.unwrap_or(p.action_temp);
    p.beta = a.beta.unwrap_or(p.beta);
    p.lr = a.lr.map_or(p.lr, f64::from);
    p.clip_low = a.clip_low.unwrap_or(p.clip_low);
    p.clip_high = a.clip_high.unwrap_or(p.clip_high);
    p.alpha_s = a.alpha_s.unwrap_or(p.alpha_s);
    p.alpha_f = a.alpha_f.unwrap_or(p.alpha_f);
    p.pool_low = a.pool_low.unwrap_or(p.pool_low);
    p.pool_high = a.pool_high.unwrap_or(p.pool_high);
    p.mask_share = a.mask_share.unwrap_or(p.mask_share);
    if let Some(f) = &a.filter {
        p.filter = f.clone();
    }
    p.check()?;
    let suites = vla_lab::tasks::parse_suites(a.suite.as_deref().unwrap_or("all"))?;
    let filter = task_filter(a.task.as_deref())?;
    let tasks: Vec<(vla_lab::tasks::Suite, usize)> =
        suites.iter().flat_map(|&s| (0..vla_lab::tasks::TASKS_PER_SUITE).filter(|i| filter.as_ref().is_none_or(|f| f.contains(i))).map(move |i| (s, i))).collect();
    let threads = threads(a.threads)?;
    let (init, out) = (a.init.as_str(), a.out.as_str());
    // The weights are read (and refused by name) before anything is written.
    let w = vla_lab::policy::weights::Weights::load(std::path::Path::new(init))?;
    if !w.config.arch.decoder.has_cot() {
        eprintln!("note: the {} decoder writes no chain of thought: the format reward is 0 for every rollout", w.config.arch.decoder.name());
    }
    std::fs::create_dir_all(out).map_err(|e| Error::invalid("--out", out, format!("cannot create: {e}")))?;
    let command = command_line();
    let t0 = std::time::Instant::now();
    let job = grpo::Job { init: std::path::Path::new(init), out: std::path::Path::new(out), preset: &p, tasks: &tasks, seed: a.seed, threads, command: &command };
    let trained = grpo::train(&job, &mut |s| {
        println!(
            "update {}/{} reward {:.3} success {:.3} format {:.3} groups kept {} dropped {} decisions {} loss {:.4} clip {:.3} kl {:.4} entropy {:.3} rollouts {:.0} s train {:.0} s pool {}",
            s.update, p.updates, s.reward, s.success, s.format, s.kept, s.dropped, s.decisions, s.loss, s.clip_frac, s.kl, s.entropy, s.rollout_s, s.train_s, s.pool
        );
    })?;
    let h = &trained.history;
    let rollouts: usize = h.len() * p.groups * p.group;
    let (kept, dropped): (usize, usize) = h.iter().fold((0, 0), |(k, d), s| (k + s.kept, d + s.dropped));
    println!(
        "trained grpo ({} updates run, {} in all, {rollouts} rollouts, groups kept {kept} dropped {dropped}) in {:.0} s",
        trained.updates_run,
        h.len(),
        t0.elapsed().as_secs_f64()
    );
    println!("weights: {out}/weights.bin");
    Ok(())
}

/// `vla-lab train world-model` (and the flags `train value` shares).
#[derive(Debug, clap::Args)]
pub struct ReasonerTrainArgs {
    #[command(flatten)]
    dirs: Dirs,
    /// tiny or default
    #[arg(long, value_name = "P", default_value = "default")]
    preset: String,
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// worker threads (default: every core)
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// the episodes learned from: all (default), policy (those of `data rollouts`) or expert
    #[arg(long, value_name = "E")]
    episodes: Option<String>,
}

/// `vla-lab train value`.
#[derive(Debug, clap::Args)]
pub struct ValueArgs {
    #[command(flatten)]
    common: ReasonerTrainArgs,
    /// the frozen patch encoder's weights (default: the committed hybrid's)
    #[arg(long, value_name = "FILE")]
    encoder: Option<String>,
    /// progress (the paper's t/T on successes, the default), return, outcome or oracle (distilled
    /// from the privileged oracle value: an ablation)
    #[arg(long, value_name = "L")]
    value_labels: Option<String>,
}

fn reasoner(a: &ReasonerTrainArgs, value: Option<&ValueArgs>) -> Result<()> {
    use vla_lab::reasoner::train;
    let mut recipe = if value.is_none() { train::Recipe::world(&a.preset)? } else { train::Recipe::value(&a.preset)? };
    if let Some(v) = value.and_then(|v| v.value_labels.as_deref()) {
        recipe.labels = train::ValueLabels::parse(v)?;
    }
    if let Some(e) = a.episodes.as_deref() {
        recipe.episodes = train::EpisodeSet::parse(e)?;
    }
    let threads = threads(a.threads)?;
    let (data, out) = a.dirs.checked(Some("assets/reasoner"))?;
    let command = command_line();
    let t0 = std::time::Instant::now();
    let mut on_epoch = |e: usize, l: f32| eprintln!("epoch {} of {}: loss {l:.5} ({:.0} s)", e + 1, recipe.epochs, t0.elapsed().as_secs_f64());
    let (dp, op) = (std::path::Path::new(data), std::path::Path::new(out));
    let job = train::Run { data: dp, out: op, recipe: &recipe, seed: a.seed, threads, command: &command };
    let t = match value {
        None => train::train_world(&job, 8, &mut on_epoch)?,
        Some(v) => {
            let w = vla_lab::policy::vla::load_weights(vla_lab::policy::layout::Decoder::Hybrid, v.encoder.as_deref())?;
            train::train_value(&job, &w, &mut on_epoch)?
        }
    };
    for (name, f) in &t.fits {
        println!("{name} head: loss {:.5} -> {:.5} over {} epochs", f.initial, f.last, f.epochs.len());
    }
    if value.is_none() {
        println!("held out: hand position error after one chunk {:.4} m (no-motion baseline {:.4} m)", t.held_out, t.baseline);
        println!("trained world model ({} parameters) on {} episodes, {} rows, in {:.0} s: {out}/world_model.bin, {out}/kde.bin", t.parameters, t.episodes, t.rows, t0.elapsed().as_secs_f64());
    } else {
        println!("held out: mean absolute error {:.4} against its {:?} labels (constant-0.5 baseline {:.4})", t.held_out, recipe.labels, t.baseline);
        match t.auc {
            Some((auc, pairs)) => println!("held out: success-vs-failure AUC at equal t {auc:.3} over {pairs} frame pairs"),
            None => println!("held out: no success and failure frames at the same tick to compare"),
        }
        println!("trained value ({} values, frozen encoder included) on {} episodes, {} frames, in {:.0} s: {out}/value.bin", t.parameters, t.episodes, t.rows, t0.elapsed().as_secs_f64());
    }
    Ok(())
}

/// `vla-lab train kde`.
#[derive(Debug, clap::Args)]
pub struct KdeArgs {
    #[command(flatten)]
    dirs: Dirs,
    /// chunks kept per task, 1 to 1000
    #[arg(long, value_name = "P", default_value_t = 51)]
    per_task: usize,
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// worker threads (default: every core)
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
}

fn kde(a: &KdeArgs) -> Result<()> {
    let (data, out) = a.dirs.checked(Some("assets/reasoner"))?;
    if !(1..=1000).contains(&a.per_task) {
        return Err(Error::invalid("--per-task", a.per_task, "must be 1 to 1000 chunks per task"));
    }
    let threads = threads(a.threads)?;
    let t0 = std::time::Instant::now();
    let command = command_line();
    let (points, episodes) = vla_lab::reasoner::train::train_kde(std::path::Path::new(data), std::path::Path::new(out), 8, a.per_task, a.seed, threads, &command)?;
    println!("KDE prior: {points} chunks (at most {} per task, with task ids) from {episodes} demonstrations' clean labels, in {:.0} s: {out}/kde.bin", a.per_task, t0.elapsed().as_secs_f64());
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct GrpoTrendArgs {
    /// GRPO runs: their output folders (`train grpo --out DIR`) or their `grpo_log.jsonl` files
    #[arg(value_name = "RUN", required = true)]
    runs: Vec<String>,
}

/// One line of `grpo_log.jsonl`, the fields the trend reads.
#[derive(serde::Deserialize)]
struct LogLine {
    update: usize,
    groups: Vec<LogGroup>,
}

#[derive(serde::Deserialize)]
struct LogGroup {
    suite: String,
    task: usize,
    success: Vec<bool>,
}

/// A task's groups in one half of a run: their success rates and rollouts.
#[derive(Default)]
struct Half {
    rates: Vec<f64>,
    rollouts: usize,
}

impl Half {
    fn rate(&self) -> f64 {
        self.rates.iter().sum::<f64>() / self.rates.len().max(1) as f64
    }

    /// The variance of the rate, with the group as the unit (its rollouts share an initial state):
    /// the groups' sample variance over their count; one group alone, the binomial's.
    fn variance(&self) -> f64 {
        let (m, p) = (self.rates.len(), self.rate());
        if m > 1 {
            self.rates.iter().map(|r| (r - p).powi(2)).sum::<f64>() / ((m - 1) * m) as f64
        } else {
            p * (1.0 - p) / self.rollouts.max(1) as f64
        }
    }
}

/// `vla-lab grpo-trend`: did a GRPO run raise the success of the rollouts it trained on? The
/// rollouts' success by quarter of the updates mixes the tasks drawn, so the trend is taken task by
/// task: the second half's success minus the first's on each task drawn in both, weighted by
/// n₁n₂/(n₁+n₂), with a normal interval whose unit is the group.
pub fn grpo_trend(a: &GrpoTrendArgs) -> Result<()> {
    for run in &a.runs {
        let path = if std::path::Path::new(run).is_dir() { format!("{}/grpo_log.jsonl", run.trim_end_matches('/')) } else { run.clone() };
        let text = std::fs::read_to_string(&path).map_err(|e| Error::Data { file: path.clone(), reason: format!("cannot read: {e}") })?;
        let read = |(i, l): (usize, &str)| {
            let bad = |reason: String| Error::Data { file: path.clone(), reason: format!("line {} is not a GRPO log line: {reason}", i + 1) };
            let line = serde_json::from_str::<LogLine>(l).map_err(|e| bad(e.to_string()))?;
            if line.update == 0 { Err(bad("its update is 0 (updates count from 1)".into())) } else { Ok(line) }
        };
        let lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()).map(read).collect::<Result<Vec<_>>>()?;
        let updates = lines.iter().map(|l| l.update).max().ok_or_else(|| Error::Data { file: path.clone(), reason: "holds no update".into() })?;
        if updates < 2 {
            return Err(Error::Data { file: path, reason: "holds one update: a trend needs two".into() });
        }
        let mut quarters = [(0usize, 0usize); 4];
        let mut tasks: std::collections::BTreeMap<(String, usize), [Half; 2]> = std::collections::BTreeMap::new();
        let (mut rollouts, mut groups) = (0, 0);
        for l in &lines {
            for g in &l.groups {
                let (k, n) = (g.success.iter().filter(|&&s| s).count(), g.success.len());
                if n == 0 {
                    continue;
                }
                let q = &mut quarters[((l.update - 1) * 4 / updates).min(3)];
                (q.0, q.1) = (q.0 + k, q.1 + n);
                let half = &mut tasks.entry((g.suite.clone(), g.task)).or_default()[usize::from(l.update > updates / 2)];
                half.rates.push(k as f64 / n as f64);
                half.rollouts += n;
                (rollouts, groups) = (rollouts + n, groups + 1);
            }
        }
        let quarter: Vec<String> = quarters.iter().map(|&(k, n)| if n == 0 { "–".into() } else { format!("{:.1}", 100.0 * k as f64 / n as f64) }).collect();
        println!("{run}: {updates} updates, {rollouts} rollouts in {groups} groups; their success by quarter of the updates {} % (the tasks drawn differ)", quarter.join(", "));
        let (mut sum_w, mut sum_wd, mut sum_w2v, mut both) = (0.0, 0.0, 0.0, 0);
        for [h1, h2] in tasks.values() {
            if h1.rates.is_empty() || h2.rates.is_empty() {
                continue;
            }
            let (n1, n2) = (h1.rollouts as f64, h2.rollouts as f64);
            let w = n1 * n2 / (n1 + n2);
            sum_w += w;
            sum_wd += w * (h2.rate() - h1.rate());
            sum_w2v += w * w * (h1.variance() + h2.variance());
            both += 1;
        }
        if both == 0 {
            return Err(Error::Data { file: path, reason: "no task was drawn in both halves of the run".into() });
        }
        let d = 100.0 * sum_wd / sum_w;
        let half = 100.0 * 1.959_964 * sum_w2v.sqrt() / sum_w;
        println!("  per task, the second half's success minus the first's ({both} of {} tasks drawn in both halves): {d:+.1} ({:+.1}…{:+.1}) points", tasks.len(), d - half, d + half);
        println!("trend={d:+.1} lo={:+.1} hi={:+.1} tasks={both}", d - half, d + half);
    }
    Ok(())
}
