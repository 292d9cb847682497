//! The flag groups several commands share (the policy stack, the episodes, the perturbation, the
//! reasoner's search) and the helpers every command uses. A value clap can type (a count, a seed,
//! a number) is typed here; a name the lab defines (a policy, a suite, a gate) is read by the
//! lab's own parser, whose message names the flag.

use vla_lab::policy::vla::{ActionDecode, PolicyChoice};
use vla_lab::{Error, Result};

/// A finite `f32` (clap's own `f32` parser accepts `NaN` and `inf`).
pub fn finite(s: &str) -> std::result::Result<f32, String> {
    s.parse::<f32>().ok().filter(|x| x.is_finite()).ok_or_else(|| "expected a finite number".to_string())
}

/// The policy and its weights.
#[derive(Debug, Clone, clap::Args)]
pub struct PolicyArgs {
    /// the policy: a reference one (expert, random, noop) or a trained decoder (hybrid, ar, ar-cot)
    #[arg(long, value_name = "P")]
    pub policy: Option<String>,
    /// the chain-of-thought mode of a decoder that writes one: full, mask or random
    #[arg(long, value_name = "C")]
    pub cot: Option<String>,
    /// the decoder's weights file (default: the committed ones under assets/policy)
    #[arg(long, value_name = "FILE")]
    pub weights: Option<String>,
}

impl PolicyArgs {
    /// The policy stack the flags name, `default` where `--policy` is left out (`None`: required).
    pub fn choice(&self, default: Option<&str>) -> Result<PolicyChoice> {
        let policy = self.policy.as_deref().or(default).ok_or_else(|| Error::invalid("--policy", "", "missing; expected one of: expert, random, noop, hybrid, ar, ar-cot"))?;
        PolicyChoice::parse(policy, self.cot.as_deref(), self.weights.as_deref())
    }
}

/// How a trained decoder's chunk is decoded and executed.
#[derive(Debug, Clone, clap::Args)]
pub struct DecodeArgs {
    /// actions executed per decision of a trained decoder, 1 to its chunk length (default 8)
    #[arg(long, value_name = "M")]
    pub execute: Option<usize>,
    /// ACT's temporal ensembling: every chunk covering a tick votes on its action, the i-th oldest
    /// with weight exp(-K·i), K from 0 to 10 (needs --execute below the chunk; default off)
    #[arg(long, value_name = "K")]
    pub ensemble: Option<f32>,
    /// how an action token becomes a value: argmax (default), mean (of its distribution), local (the mean within 16 bins of the argmax) or mean-bin (the centre of the bin holding the mean: the page's default)
    #[arg(long, value_name = "D")]
    pub action_decode: Option<String>,
    /// sample the chain of thought and the action tokens at temperature T from the episode's own stream (0, the default: greedy, the paper's inference; GRPO's rollouts sample at 1), 0 to 10
    #[arg(long, value_name = "T", value_parser = finite)]
    pub temperature: Option<f32>,
    /// other trainings of the same hybrid model (weights files, comma-separated) whose action distributions, given the policy's chain of thought, are averaged with the policy's before decoding: an ensemble (default: none)
    #[arg(long, value_name = "FILE[,FILE]", value_delimiter = ',')]
    pub mix: Vec<String>,
}

impl DecodeArgs {
    /// `choice` with the flags' decoding, the `--execute` it runs under (`None` for the
    /// reference policies, which the flag does not apply to: refused, as given, if it is named)
    /// and the `--ensemble` (checked against that execution).
    pub fn apply(&self, choice: PolicyChoice) -> Result<(PolicyChoice, Option<usize>, Option<f32>)> {
        let decode = self.action_decode.as_deref().map_or(Ok(ActionDecode::Argmax), ActionDecode::parse)?;
        let choice = choice.with_decode(decode)?;
        let choice = self.mix.iter().try_fold(choice, |c, path| c.with_mix(path))?;
        let choice = choice.with_temperature(self.temperature.unwrap_or(0.0))?;
        if let (None, Some(m)) = (choice.engine(), self.execute) {
            return Err(Error::invalid("--execute", m, "applies to the trained decoders (hybrid, ar, ar-cot), which predict action chunks"));
        }
        let execute = vla_lab::run::Run::execute_for(&choice, self.execute)?;
        let ensemble = vla_lab::run::Run::ensemble_for(&choice, execute, self.ensemble)?;
        Ok((choice, execute, ensemble))
    }
}

/// The perturbations of the scene (Table 3's out-of-distribution tests).
#[derive(Debug, Clone, clap::Args)]
pub struct PerturbArgs {
    /// the share of each joint's range kept around the rest pose (1: the Panda's limits)
    #[arg(long, value_name = "F", value_parser = finite)]
    pub joint_limit_scale: Option<f32>,
    /// every movable object's mass scaled by F
    #[arg(long, value_name = "F", value_parser = finite)]
    pub mass_scale: Option<f32>,
    /// every object's friction coefficient scaled by F
    #[arg(long, value_name = "F", value_parser = finite)]
    pub friction_scale: Option<f32>,
    /// σ of Gaussian noise added to each action element, action units
    #[arg(long, value_name = "F", value_parser = finite)]
    pub action_noise: Option<f32>,
    /// the agent-view camera moved sideways by M metres
    #[arg(long, value_name = "M", value_parser = finite)]
    pub camera_shift: Option<f32>,
}

impl PerturbArgs {
    pub fn perturbation(&self) -> Result<vla_lab::scene::Perturbation> {
        let d = vla_lab::scene::Perturbation::default();
        let p = vla_lab::scene::Perturbation {
            joint_limit_scale: self.joint_limit_scale.unwrap_or(d.joint_limit_scale),
            mass_scale: self.mass_scale.unwrap_or(d.mass_scale),
            friction_scale: self.friction_scale.unwrap_or(d.friction_scale),
            action_noise: self.action_noise.unwrap_or(d.action_noise),
            camera_shift: self.camera_shift.unwrap_or(d.camera_shift),
        };
        p.check().map_err(|e| e.renamed(vla_lab::reasoner::flag_of))?;
        Ok(p)
    }
}

/// The reasoner's search (VLA-Reasoner's MCTS around the policy's proposal).
#[derive(Debug, Clone, clap::Args)]
pub struct SearchArgs {
    /// the injection a = α·a_vla + (1−α)·a_reasoner (default 0.6)
    #[arg(long, value_name = "A", value_parser = finite)]
    pub alpha: Option<f32>,
    /// tree depth, chunks imagined ahead (default 1)
    #[arg(long, value_name = "D")]
    pub depth: Option<usize>,
    /// children kept per expansion (default 4)
    #[arg(long, value_name = "K")]
    pub k: Option<usize>,
    /// candidates sampled per expansion (default 4)
    #[arg(long, value_name = "N")]
    pub n: Option<usize>,
    /// a search every M ticks (default 8: once per chunk)
    #[arg(long, value_name = "M")]
    pub every: Option<u32>,
    /// the UCB exploration constant (default 1/√2)
    #[arg(long, value_name = "C", value_parser = finite)]
    pub c: Option<f32>,
    /// the candidates' kernel width, a multiple of the KDE's bandwidth (default 0.3)
    #[arg(long, value_name = "B", value_parser = finite)]
    pub bandwidth: Option<f32>,
    /// inject only when the best child beats the proposal by D: off (Algorithm 1: always), inf
    /// or D ≥ 0 (default 0)
    #[arg(long, value_name = "D")]
    pub gate: Option<String>,
    /// simulations per search: off (Algorithm 1's one pass, the default) or 1 to 64, each a
    /// selection from the root, an expansion and a backup
    #[arg(long, value_name = "S")]
    pub sims: Option<String>,
    /// candidates: kde (samples of the prior), residual (the proposal plus kernel offsets), noise,
    /// or policy (at the root, samples of the policy's own action distribution, the default)
    #[arg(long, value_name = "E")]
    pub expansion: Option<String>,
    /// the KDE over the current task's chunks (task, the default) or all tasks' (all)
    #[arg(long, value_name = "S")]
    pub kde_scope: Option<String>,
    /// the executed gripper command: the blend's sign (vote, the default) or the policy's
    #[arg(long, value_name = "G")]
    pub gripper: Option<String>,
}

impl SearchArgs {
    /// The flags given, as the page's live changes spell them.
    fn changes(&self) -> vla_lab::reasoner::Changes {
        let text = |v: &Option<String>| v.clone().map(serde_json::Value::String);
        vla_lab::reasoner::Changes {
            alpha: self.alpha,
            depth: self.depth,
            k: self.k,
            n: self.n,
            every: self.every,
            c: self.c,
            bandwidth: self.bandwidth,
            gate: text(&self.gate),
            sims: text(&self.sims),
            expansion: self.expansion.clone(),
            kde_scope: self.kde_scope.clone(),
            gripper: self.gripper.clone(),
            ..Default::default()
        }
    }

    /// The search's settings from whichever flags were given (defaults elsewhere), checked by the
    /// reasoner's own reading ([`vla_lab::reasoner::Settings::with`]), a bad value named by its flag.
    pub fn config(&self) -> Result<vla_lab::reasoner::search::Config> {
        Ok(vla_lab::reasoner::Settings::default().with(&self.changes()).map_err(|e| e.renamed(vla_lab::reasoner::flag_of))?.search)
    }
}

/// The reasoner's parts and their files, beside its search.
#[derive(Debug, Clone, clap::Args)]
pub struct ReasonerArgs {
    #[command(flatten)]
    pub search: SearchArgs,
    /// the world model the search imagines with: learned (default) or oracle (the simulator)
    #[arg(long, value_name = "W")]
    pub world_model: Option<String>,
    /// the value of a leaf: image (default), token, oracle (the task's predicate) or random (a hash of the imagined state: the ablation of the judge)
    #[arg(long, value_name = "V")]
    pub value: Option<String>,
    /// the world model's file (default assets/reasoner/world_model.bin)
    #[arg(long, value_name = "FILE")]
    pub world_weights: Option<String>,
    /// the value's file (default assets/reasoner/value.bin)
    #[arg(long, value_name = "FILE")]
    pub value_weights: Option<String>,
    /// the KDE prior's file (default assets/reasoner/kde.bin)
    #[arg(long, value_name = "FILE")]
    pub kde: Option<String>,
}

impl ReasonerArgs {
    /// The first reasoner flag given, as `(flag, value)` (for "needs --reasoner on").
    pub fn first_given(&self) -> Option<(&'static str, String)> {
        let s = &self.search;
        let num = |x: Option<usize>| x.map(|v| v.to_string());
        let float = |x: Option<f32>| x.map(|v| v.to_string());
        [
            ("--alpha", float(s.alpha)),
            ("--depth", num(s.depth)),
            ("--k", num(s.k)),
            ("--n", num(s.n)),
            ("--every", s.every.map(|v| v.to_string())),
            ("--c", float(s.c)),
            ("--world-model", self.world_model.clone()),
            ("--expansion", s.expansion.clone()),
            ("--kde-scope", s.kde_scope.clone()),
            ("--gripper", s.gripper.clone()),
            ("--value", self.value.clone()),
            ("--bandwidth", float(s.bandwidth)),
            ("--gate", s.gate.clone()),
            ("--sims", s.sims.clone()),
            ("--world-weights", self.world_weights.clone()),
            ("--value-weights", self.value_weights.clone()),
            ("--kde", self.kde.clone()),
        ]
        .into_iter()
        .find_map(|(f, v)| v.map(|v| (f, v)))
    }

    /// The reasoner's settings (defaults where a flag is absent) and its loaded parts.
    pub fn settings(&self) -> Result<(vla_lab::reasoner::Settings, vla_lab::reasoner::Parts)> {
        let changes = vla_lab::reasoner::Changes { world: self.world_model.clone(), value: self.value.clone(), ..self.search.changes() };
        let s = vla_lab::reasoner::Settings::default().with(&changes).map_err(|e| e.renamed(vla_lab::reasoner::flag_of))?;
        let parts = vla_lab::reasoner::Parts::load(self.world_weights.as_deref(), self.value_weights.as_deref(), self.kde.as_deref())?;
        Ok((s, parts))
    }
}

/// `--threads N`: worker threads, at least 1 (default: every core).
pub fn threads(n: Option<usize>) -> Result<usize> {
    let n = n.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if n == 0 {
        return Err(Error::invalid("--threads", 0, "must be at least 1"));
    }
    Ok(n)
}

/// `--backend B`: the burn backend a training command computes on.
pub fn backend(name: &str) -> Result<vla_lab::policy::train::Backend> {
    use vla_lab::policy::train::Backend;
    Backend::parse(name).ok_or_else(|| Error::invalid("--backend", name, format!("expected {}", Backend::NAMES)))
}

/// `--task I,J`: task indices within each suite, or `None` for all.
pub fn task_filter(v: Option<&str>) -> Result<Option<Vec<usize>>> {
    let Some(v) = v else { return Ok(None) };
    v.split(',')
        .map(|t| t.trim().parse::<usize>().ok().filter(|&i| i < vla_lab::tasks::TASKS_PER_SUITE).ok_or_else(|| Error::invalid("--task", v, "expected task indices 0–9, comma-separated")))
        .collect::<Result<Vec<usize>>>()
        .map(Some)
}

/// A count flag that must be at least 1.
pub fn at_least_one(flag: &str, n: usize) -> Result<usize> {
    if n == 0 {
        return Err(Error::invalid(flag, 0, "must be at least 1"));
    }
    Ok(n)
}

/// An output file's directory exists (checked before minutes are spent computing what goes in it).
pub fn check_writable(path: &str, flag: &str) -> Result<()> {
    let p = std::path::Path::new(path);
    let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    if !dir.is_dir() {
        return Err(Error::invalid(flag, path, format!("directory `{}` does not exist", dir.display())));
    }
    Ok(())
}

/// `text` written to the file a flag names.
pub fn write_out(path: &str, flag: &str, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| Error::invalid(flag, path, format!("cannot write: {e}")))
}

/// The command line as typed, for the files a command writes (`vla-lab train sft ...`).
pub fn command_line() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!("vla-lab {}", args.join(" "))
}

/// A one-line progress bar on stderr (only when stderr is a terminal or `VLA_PROGRESS=1`).
#[derive(Debug)]
pub struct Progress {
    label: &'static str,
    total: usize,
    t0: std::time::Instant,
    pub on: bool,
}

impl Progress {
    pub fn new(label: &'static str, total: usize) -> Self {
        use std::io::IsTerminal;
        let on = std::io::stderr().is_terminal() || std::env::var_os("VLA_PROGRESS").is_some();
        Self { label, total, t0: std::time::Instant::now(), on }
    }

    pub fn set(&self, n: usize) {
        self.set_with(n, "");
    }

    pub fn set_with(&self, n: usize, note: &str) {
        if !self.on {
            return;
        }
        let frac = n as f64 / self.total.max(1) as f64;
        let width = 30;
        let filled = (frac * width as f64) as usize;
        let el = self.t0.elapsed().as_secs_f64();
        let eta = if n > 0 { el / n as f64 * (self.total - n) as f64 } else { 0.0 };
        eprint!("\r{} [{}{}] {n}/{} {:.0}s elapsed, ~{:.0}s left {note} ", self.label, "#".repeat(filled), ".".repeat(width - filled), self.total, el, eta);
    }

    pub fn finish(&self) {
        if self.on {
            eprintln!();
        }
    }
}
