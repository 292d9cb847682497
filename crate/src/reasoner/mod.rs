//! VLA-Reasoner (`../shared/papers/000_36326ba8fc0c1d8b.txt`): test-time Monte Carlo tree search
//! around the policy's proposal, and the injection `a = α·a_vla + (1−α)·a_reasoner` (Eq. 1).
//!
//! - [`kde`]: the action prior (Eq. 6), over demonstration chunks;
//! - [`state`]: the state a world model predicts and the renderer draws;
//! - [`world`]: the learned world model and the simulator oracle behind one trait (Eq. 3);
//! - [`value`]: the progress value from an image, and the token-head ablation (Eq. 7);
//! - [`search`]: expansion (Eq. 2), backpropagation (Eq. 4), UCB selection (Eq. 5), injection;
//! - [`file`]: the small tensor files under `assets/reasoner/`;
//! - [`ReasonerPolicy`]: any [`Policy`] with the reasoner around it, for the harness and the page.
//!
//! The root of a search is the simulator's present state (object and arm poses): this lab has no
//! state estimator, so the reasoner reads the state a perception stack would estimate. Reports mark
//! reasoner runs privileged for that reason; the policy itself still sees only the image.

pub mod bench;
pub mod file;
#[cfg(target_arch = "wasm32")]
pub mod gpu;
pub mod kde;
pub mod search;
pub mod state;
pub mod value;
pub mod world;

#[cfg(not(target_arch = "wasm32"))]
pub mod train;

use crate::eval::policy::{Chunk, Observation, Policy};
use crate::observe::Renderer;
use crate::rng::Rng;
use crate::scene::{ACTION_DIM, Scene};
use crate::tasks::Instance;
use crate::{Error, Result};
use kde::Kde;
use search::{Config, Evaluator, Present, Timing, Tree};
use state::{Bodies, WorldState};
use std::sync::Arc;
use value::{ValueHead, ValueModel};
use world::{LearnedWorld, OracleWorld, WorldModel};

/// The file kind of the KDE prior's points.
pub const KDE_KIND: &str = "kde";

/// Where the committed reasoner files are, relative to the repository root.
pub const WORLD_MODEL_PATH: &str = "assets/reasoner/world_model.bin";
/// See [`WORLD_MODEL_PATH`].
pub const VALUE_PATH: &str = "assets/reasoner/value.bin";
/// See [`WORLD_MODEL_PATH`].
pub const KDE_PATH: &str = "assets/reasoner/kde.bin";

/// Which world model the search imagines with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldKind {
    /// The learned model.
    Learned,
    /// The simulator itself.
    Oracle,
}

impl WorldKind {
    /// Both world models.
    pub const ALL: [Self; 2] = [Self::Learned, Self::Oracle];
    /// `learned` or `oracle`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Learned => "learned",
            Self::Oracle => "oracle",
        }
    }
    /// Parses `--world-model`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "learned" => Ok(Self::Learned),
            "oracle" => Ok(Self::Oracle),
            _ => Err(Error::invalid("--world-model", s, "expected learned or oracle")),
        }
    }
}

/// Everything a reasoner can be tuned by, live.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Settings {
    /// The search.
    pub search: Config,
    /// The world model.
    pub world: WorldKind,
    /// The learned value's head (read when [`Settings::judge`] is [`Judge::Learned`]).
    pub value: ValueHead,
    /// What scores a leaf.
    pub judge: Judge,
}

/// What scores a leaf of the search (`--value`: a learned head's name, `oracle` or `random`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Judge {
    /// The learned value ([`ImageValue`], its head [`Settings::value`]).
    Learned,
    /// `--value oracle`: the privileged value from the task's goals ([`value::OracleValue`];
    /// issue 13's ceiling).
    Oracle,
    /// `--value random`: a value that knows nothing ([`value::RandomValue`], a hash of the
    /// imagined state): the ablation that separates what a value judges from what the rest of
    /// the search (the proposal scored beside its samples, the blend) does.
    Random,
}

impl Judge {
    /// The judges that are not a learned head, which `--value` names directly.
    pub const FIXED: [Self; 2] = [Self::Oracle, Self::Random];
    /// `oracle` or `random`; `None` for [`Judge::Learned`], which its head names.
    pub fn name(self) -> Option<&'static str> {
        match self {
            Self::Learned => None,
            Self::Oracle => Some("oracle"),
            Self::Random => Some("random"),
        }
    }
    /// Every name `--value` takes: the learned heads', then the fixed judges'.
    pub fn names() -> Vec<&'static str> {
        ValueHead::ALL.map(ValueHead::name).into_iter().chain(Self::FIXED.into_iter().filter_map(Self::name)).collect()
    }
    /// Parses `--value`: a fixed judge, or [`Judge::Learned`] with the head named.
    pub fn parse(s: &str) -> Result<(Self, Option<ValueHead>)> {
        if let Some(j) = Self::FIXED.into_iter().find(|j| j.name() == Some(s)) {
            return Ok((j, None));
        }
        ValueHead::parse(s).map(|h| (Self::Learned, Some(h))).map_err(|_| {
            let names = Self::names();
            let (last, rest) = names.split_last().expect("there are judges");
            Error::invalid("value", s, format!("expected {} or {last}", rest.join(", ")))
        })
    }
}

impl Default for Settings {
    fn default() -> Self {
        Self { search: Config::default(), world: WorldKind::Learned, value: ValueHead::Image, judge: Judge::Learned }
    }
}

impl Settings {
    /// `--value`'s name of these settings' leaf score: the learned head's, `oracle` or `random`.
    pub fn value_name(&self) -> &'static str {
        self.judge.name().unwrap_or(self.value.name())
    }
}

impl Settings {
    /// `(key, value)` pairs for a report's `settings.extra`.
    pub fn report(&self) -> Vec<(String, String)> {
        let s = &self.search;
        let mut out: Vec<(String, String)> = vec![
            ("reasoner".into(), "on".into()),
            ("alpha".into(), s.alpha.to_string()),
            ("depth".into(), s.depth.to_string()),
            ("k".into(), s.k.to_string()),
            ("n".into(), s.n.to_string()),
            ("every".into(), s.every.to_string()),
            ("c".into(), format!("{:.4}", s.c)),
            ("expansion".into(), s.expansion.name().into()),
            ("kde_scope".into(), s.scope.name().into()),
            ("bandwidth".into(), s.bandwidth.to_string()),
            ("gripper".into(), s.gripper.name().into()),
            ("gate".into(), s.gate_name()),
            ("world_model".into(), self.world.name().into()),
            ("value".into(), self.value_name().into()),
            ("root_state".into(), "simulator (no state estimator)".into()),
        ];
        if s.sims.is_some() {
            // Only when iterated, so that one-pass reports stay as they were.
            out.insert(12, ("sims".into(), s.sims_name()));
        }
        out
    }
}

/// The stream the reasoner's search draws from, split off an episode's policy stream (so the
/// policy's own draws are the same with the reasoner on as off).
pub const RNG_STREAM: u64 = 0x5EA2_C4ED;

/// Live changes from the page: any subset of the fields, each checked and named on error.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Changes {
    /// Reasoner on or off.
    pub on: Option<bool>,
    /// Eq. 1's α.
    pub alpha: Option<f32>,
    /// Maximum depth.
    pub depth: Option<usize>,
    /// Children per expansion.
    pub k: Option<usize>,
    /// Samples per expansion.
    pub n: Option<usize>,
    /// Ticks between searches.
    pub every: Option<u32>,
    /// Eq. 5's c.
    pub c: Option<f32>,
    /// `learned` or `oracle`.
    pub world: Option<String>,
    /// `kde`, `residual` or `noise`.
    pub expansion: Option<String>,
    /// `task` or `all`.
    pub kde_scope: Option<String>,
    /// `vote` or `policy`.
    pub gripper: Option<String>,
    /// `image`, `token`, `oracle` or `random`.
    pub value: Option<String>,
    /// KDE bandwidth multiplier.
    pub bandwidth: Option<f32>,
    /// The gate: `"off"`, `"inf"` or a margin as a string or a number.
    pub gate: Option<serde_json::Value>,
    /// Simulations per search: `"off"` (one pass) or a count, as a string or a number.
    pub sims: Option<serde_json::Value>,
}

impl Settings {
    /// These settings with `json`'s changes (a [`Changes`] object), checked: an unknown field, a
    /// wrong type or an out-of-range value is an error naming it, and nothing changes.
    pub fn with_changes(&self, json: &str) -> Result<(Self, Option<bool>)> {
        let c: Changes = serde_json::from_str(json).map_err(|e| Error::invalid("reasoner settings", json, e.to_string()))?;
        Ok((self.with(&c)?, c.on))
    }

    /// These settings with `c`'s changes, checked: the one reading of the reasoner's settings for
    /// the page, its worker and the CLI (whose flags fill a [`Changes`]). An error names the field
    /// as [`Changes`] spells it ([`flag_of`] gives the CLI's flag), and nothing changes.
    pub fn with(&self, c: &Changes) -> Result<Self> {
        let mut s = *self;
        if let Some(v) = c.alpha {
            s.search.alpha = v;
        }
        if let Some(v) = c.depth {
            s.search.depth = v;
        }
        if let Some(v) = c.k {
            s.search.k = v;
        }
        if let Some(v) = c.n {
            s.search.n = v;
        }
        if let Some(v) = c.every {
            s.search.every = v;
        }
        if let Some(v) = c.c {
            s.search.c = v;
        }
        if let Some(v) = c.bandwidth {
            s.search.bandwidth = v;
        }
        if let Some(v) = &c.gate {
            let text = v.as_str().map_or_else(|| v.to_string(), str::to_string);
            s.search.gate = search::Config::parse_gate(&text)?;
        }
        if let Some(v) = &c.sims {
            let text = v.as_str().map_or_else(|| v.to_string(), str::to_string);
            s.search.sims = search::Config::parse_sims(&text)?;
        }
        if let Some(v) = &c.world {
            s.world = WorldKind::parse(v).map_err(|e| e.renamed(|_| "world".into()))?;
        }
        if let Some(v) = &c.expansion {
            s.search.expansion = search::Expansion::parse(v).map_err(|e| e.renamed(|_| "expansion".into()))?;
        }
        if let Some(v) = &c.gripper {
            s.search.gripper = search::Gripper::parse(v).map_err(|e| e.renamed(|_| "gripper".into()))?;
        }
        if let Some(v) = &c.kde_scope {
            s.search.scope = search::KdeScope::parse(v).map_err(|e| e.renamed(|_| "kde_scope".into()))?;
        }
        if let Some(v) = &c.value {
            let (judge, head) = Judge::parse(v)?;
            s.judge = judge;
            s.value = head.unwrap_or(s.value);
        }
        s.search.check()?;
        Ok(s)
    }
}

/// A setting's field as the CLI flag that sets it: `kde_scope` → `--kde-scope`, `camera_shift` →
/// `--camera-shift`, and the one exception, the reasoner's `world` → `--world-model`.
pub fn flag_of(field: &str) -> String {
    match field {
        "world" => "--world-model".into(),
        f => format!("--{}", f.replace('_', "-")),
    }
}

/// The trained parts, loaded once and shared (by evaluation threads, or the page's decoders).
#[derive(Debug, Clone)]
pub struct Parts {
    /// The KDE's points, `[n][chunk × 7]`.
    pub kde_points: Arc<Vec<f32>>,
    /// Each point's task ([`crate::tasks::Suite::task_id`]), where the file stores them (older
    /// files do not: they serve `--kde-scope all` only).
    pub kde_tasks: Option<Arc<Vec<u16>>>,
    /// Actions per chunk.
    pub chunk: usize,
    /// The learned world model.
    pub world: Arc<LearnedWorld>,
    /// The value model.
    pub value: Arc<ValueModel>,
}

impl Parts {
    /// From the three files' bytes (`names` name them in errors).
    pub fn from_bytes(world: &[u8], value: &[u8], kde: &[u8], names: [&str; 3]) -> Result<Self> {
        let w = LearnedWorld::from_bytes(world, names[0])?;
        let v = ValueModel::from_bytes(value, names[1])?;
        let k = file::TensorFile::from_bytes(kde, KDE_KIND, names[2])?;
        let chunk: usize = k.meta_field("chunk", names[2])?;
        let t = k.tensors.iter().find(|t| t.name == "points").ok_or_else(|| Error::Data { file: names[2].into(), reason: "no tensor `points`".into() })?;
        if t.shape[1] != chunk * ACTION_DIM || t.shape[0] < 2 {
            return Err(Error::Data { file: names[2].into(), reason: format!("points of shape {:?}, expected [n ≥ 2, {}]", t.shape, chunk * ACTION_DIM) });
        }
        if chunk != w.chunk {
            return Err(Error::Data { file: names[0].into(), reason: format!("predicts {}-action chunks, the KDE prior holds {chunk}-action chunks", w.chunk) });
        }
        let n = t.shape[0];
        let tasks = match k.tensors.iter().find(|t| t.name == "task") {
            None => None,
            Some(tt) if tt.shape == [n, 1] && tt.data.iter().all(|&v| v >= 0.0 && v.fract() == 0.0 && (v as usize) < crate::tasks::TASKS) => Some(Arc::new(tt.data.iter().map(|&v| v as u16).collect())),
            Some(tt) => return Err(Error::Data { file: names[2].into(), reason: format!("tensor `task` of shape {:?}: expected [{n}, 1] whole task ids below {}", tt.shape, crate::tasks::TASKS) }),
        };
        Ok(Self { kde_points: Arc::new(t.data.clone()), kde_tasks: tasks, chunk, world: Arc::new(w), value: Arc::new(v) })
    }

    /// The committed files (found from the repository root or from this crate's directory), or
    /// the given paths.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load(world: Option<&str>, value: Option<&str>, kde: Option<&str>) -> Result<Self> {
        let find = |given: Option<&str>, rel: &str| given.map_or_else(|| crate::policy::vla::asset_path(rel), std::path::PathBuf::from);
        let paths = [find(world, WORLD_MODEL_PATH), find(value, VALUE_PATH), find(kde, KDE_PATH)];
        let read = |p: &std::path::Path| std::fs::read(p).map_err(|e| Error::Data { file: p.display().to_string(), reason: e.to_string() });
        let names = paths.clone().map(|p| p.display().to_string());
        Self::from_bytes(&read(&paths[0])?, &read(&paths[1])?, &read(&paths[2])?, [&names[0], &names[1], &names[2]])
    }
}

/// The image value as a search [`Evaluator`]: renders each state, encodes and scores them in one call.
#[derive(Debug)]
pub struct ImageValue {
    model: Arc<ValueModel>,
    /// The head that scores.
    pub head: ValueHead,
    renderer: Renderer,
    features: Vec<f32>,
}

impl ImageValue {
    /// Over `model`.
    pub fn new(model: Arc<ValueModel>, head: ValueHead) -> Self {
        let size = model.meta.image as u32;
        Self { model, head, renderer: Renderer::new(size, size), features: Vec::new() }
    }
}

impl ImageValue {
    /// Renders and encodes `states`: the heads' input rows, standardised, one per state.
    pub fn encode(&mut self, scene: &Scene, bodies: &Bodies, instruction: &str, states: &[&WorldState]) -> Vec<f32> {
        self.features.clear();
        let base = crate::observe::Camera::agent_view().eye.y;
        self.renderer.camera_mut().eye.y = base + scene.perturbation().camera_shift;
        for s in states {
            let img = state::render(&mut self.renderer, scene, bodies, s);
            self.model.features(&img.rgb, instruction, &mut self.features);
        }
        self.model.normalized(&self.features)
    }

    /// The model it scores with.
    pub fn model(&self) -> &Arc<value::ValueModel> {
        &self.model
    }
}

impl Evaluator for ImageValue {
    fn evaluate(&mut self, scene: &Scene, bodies: &Bodies, instruction: &str, states: &[&WorldState]) -> Result<Vec<f32>> {
        let x = self.encode(scene, bodies, instruction, states);
        Ok(value::ValueModel::squash(self.head, &self.model.head(self.head).forward(&x, states.len())))
    }
    fn as_image(&mut self) -> Option<&mut ImageValue> {
        Some(self)
    }
}

/// A reasoner ready to search: the parts, the live settings and the scratch state of a search.
pub struct Reasoner {
    parts: Parts,
    settings: Settings,
    /// The pooled KDE (`--kde-scope all`).
    kde: Kde,
    /// The current task's id and KDE (`--kde-scope task`), set by [`Reasoner::set_task`].
    task_kde: Option<(usize, Kde)>,
    world: Box<dyn WorldModel>,
    value: ImageValue,
    oracle: value::OracleValue,
    /// The last search's tree.
    pub tree: Tree,
    /// The last search's timings.
    pub timing: Timing,
}

impl std::fmt::Debug for Reasoner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reasoner").field("settings", &self.settings).field("world", &self.world.name()).finish()
    }
}

impl Reasoner {
    /// A reasoner over `parts` with `settings`.
    pub fn new(parts: Parts, settings: Settings) -> Result<Self> {
        settings.search.check()?;
        let kde = fit_kde(&parts, None, settings.search.bandwidth)?;
        let world = make_world(&parts, settings.world);
        let value = ImageValue::new(parts.value.clone(), settings.value);
        Ok(Self { tree: Tree::with_capacity(settings.search.nodes(), parts.chunk), parts, settings, kde, task_kde: None, world, value, oracle: value::OracleValue::default(), timing: Timing::default() })
    }

    /// The episode's task (its [`crate::tasks::Suite::task_id`]): `--kde-scope task` fits the
    /// KDE on that task's points. An error names a file without task ids, or a task it has no
    /// points of; the pooled KDE is unaffected.
    pub fn set_task(&mut self, task: usize) -> Result<()> {
        if self.task_kde.as_ref().is_some_and(|(t, _)| *t == task) {
            return Ok(());
        }
        self.task_kde = None;
        self.task_kde = Some((task, fit_kde(&self.parts, Some(task), self.settings.search.bandwidth)?));
        Ok(())
    }

    /// The task's goals, for the oracle value (a new episode: its scales are set afresh).
    pub fn set_goals(&mut self, goals: Vec<crate::tasks::predicate::Goal>) {
        self.oracle = value::OracleValue::new(goals);
    }

    /// Points the reasoner at `instance`: its goals ([`Reasoner::set_goals`]) and its task
    /// ([`Reasoner::set_task`], whose error it returns: a file without task ids serves pooled
    /// searches only).
    pub fn set_instance(&mut self, instance: &Instance) -> Result<()> {
        self.set_goals(instance.goals.clone());
        self.set_task(instance.suite.task_id(instance.task))
    }

    /// The files it searches with.
    pub fn parts(&self) -> &Parts {
        &self.parts
    }

    /// The live settings.
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// Actions per chunk the reasoner works in.
    pub fn chunk(&self) -> usize {
        self.parts.chunk
    }

    /// Changes the settings (live: the next search uses them). Checked first; nothing changes on
    /// an error.
    pub fn set(&mut self, settings: Settings) -> Result<()> {
        settings.search.check()?;
        if settings.search.bandwidth != self.settings.search.bandwidth {
            let task = self.task_kde.as_ref().map(|(t, _)| *t);
            let task_kde = task.map(|t| fit_kde(&self.parts, Some(t), settings.search.bandwidth).map(|k| (t, k))).transpose()?;
            self.kde = fit_kde(&self.parts, None, settings.search.bandwidth)?;
            self.task_kde = task_kde;
        }
        if settings.world != self.settings.world {
            self.world = make_world(&self.parts, settings.world);
        }
        self.value.head = settings.value;
        self.settings = settings;
        Ok(())
    }

    /// Searches around `proposal` (one chunk, flattened; decoded from `dist` where the policy has
    /// one) in `scene` and returns the executed chunk (Eq. 1). The tree and timings stay in
    /// [`Reasoner::tree`] and [`Reasoner::timing`].
    pub fn decide(&mut self, scene: &Scene, instruction: &str, proposal: &[f32], dist: Option<&crate::eval::policy::ActionDistribution>, rng: &mut Rng) -> Result<Vec<f32>> {
        crate::par::ready(self.decide_on(&mut search::OnCpu, scene, instruction, proposal, dist, rng))
    }

    /// [`Reasoner::decide`] with the search's leaf evaluations on `leaves` (the page's WebGPU
    /// kernels: `reasoner::gpu`).
    pub async fn decide_on<L: search::Leaves>(&mut self, leaves: &mut L, scene: &Scene, instruction: &str, proposal: &[f32], dist: Option<&crate::eval::policy::ActionDistribution>, rng: &mut Rng) -> Result<Vec<f32>> {
        let bodies = Bodies::of(scene);
        let now = Present { scene, bodies: &bodies, instruction, proposal, dist };
        let kde = match (self.settings.search.scope, &self.task_kde, &self.parts.kde_tasks) {
            (search::KdeScope::All, _, _) => &self.kde,
            (search::KdeScope::Task, _, None) => return Err(no_task_ids()),
            (search::KdeScope::Task, None, _) => return Err(Error::invalid("kde scope", "task", "no task set for this search (Reasoner::set_task)")),
            (search::KdeScope::Task, Some((_, k)), _) => k,
        };
        let mut random = value::RandomValue;
        let value: &mut dyn search::Evaluator = match self.settings.judge {
            Judge::Learned => &mut self.value,
            Judge::Oracle => &mut self.oracle,
            Judge::Random => &mut random,
        };
        self.timing = search::search_on(&self.settings.search, kde, self.world.as_mut(), value, leaves, &now, rng, &mut self.tree).await?;
        let chosen = self.tree.chosen.ok_or_else(|| Error::invalid("search", "tree", "no child of the root was expanded"))?;
        if let (Some(gate), Some(p)) = (self.settings.search.gate, self.tree.proposal_child) {
            // The gate: the blend runs only when its child beats the proposal's by the margin.
            let inject = chosen != p && self.tree.q[chosen] > self.tree.q[p] + gate;
            if chosen != p && self.tree.action_of(chosen) != self.tree.action_of(p) {
                self.tree.margin = self.tree.margin.min((self.tree.q[chosen] - self.tree.q[p] - gate).abs());
            }
            self.tree.injected = Some(inject);
            if !inject {
                return Ok(proposal.to_vec());
            }
        }
        Ok(self.settings.search.inject(proposal, self.tree.action_of(chosen)))
    }

    /// The imagined state of node `i` of the last tree, drawn (the page's ghost overlay).
    pub fn render_node(&self, scene: &Scene, i: usize, renderer: &mut Renderer) -> Option<crate::observe::Image> {
        let s = self.tree.state.get(i)?;
        Some(state::render(renderer, scene, &Bodies::of(scene), s))
    }
}

fn no_task_ids() -> Error {
    Error::invalid("kde scope", "task", "the KDE file stores no task ids (an older file): retrain it with `vla-lab train kde`, or use --kde-scope all")
}

/// The KDE over `parts`' points of `task` (all points for `None`), one noise offset per chunk.
fn fit_kde(parts: &Parts, task: Option<usize>, bandwidth: f32) -> Result<Kde> {
    let dim = parts.chunk * ACTION_DIM;
    let points = match (task, &parts.kde_tasks) {
        (None, _) => parts.kde_points.as_ref().clone(),
        (Some(_), None) => return Err(no_task_ids()),
        (Some(t), Some(ids)) => {
            let p: Vec<f32> = ids.iter().zip(parts.kde_points.chunks_exact(dim)).filter(|(id, _)| usize::from(**id) == t).flat_map(|(_, c)| c.iter().copied()).collect();
            if p.len() < 2 * dim {
                return Err(Error::invalid("kde scope", "task", format!("the KDE file holds {} chunks of task {t}; at least 2 are needed", p.len() / dim)));
            }
            p
        }
    };
    Kde::fit(points, dim, bandwidth)?.with_block(ACTION_DIM)
}

fn make_world(parts: &Parts, kind: WorldKind) -> Box<dyn WorldModel> {
    match kind {
        WorldKind::Learned => Box::new(parts.world.as_ref().clone()),
        WorldKind::Oracle => Box::new(OracleWorld::default()),
    }
}

/// Per-decision latency, milliseconds, split by stage (the page shows it; the benchmark sums it).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Latency {
    /// The policy's decision.
    pub policy_ms: f64,
    /// The search's stages (zero on a tick without a search).
    pub search: Timing,
}

/// When the reasoner searches around a policy's chunks, and what it last did: a search at an
/// episode's first decision, then at the first decision at least `every` ticks after the last
/// search, its executed chunk (Eq. 1's blend) replacing the proposal. [`ReasonerPolicy`] (the CLI
/// and the page's worker) and the page's live loop both decide through it, so the searches fall
/// on the same ticks with the same draws in either.
#[derive(Debug, Clone)]
pub struct Schedule {
    /// The search's stream, split off the episode's policy stream by [`RNG_STREAM`].
    pub rng: Rng,
    /// The tick of this episode's last search.
    pub last_search: Option<u64>,
    /// The last decision's latency.
    pub latency: Latency,
    /// Searches this episode.
    pub searches: u32,
    /// The last search's error (the policy's chunk ran instead); a search that works clears it.
    pub error: Option<String>,
}

/// The policy's chunk as the search reads it: its actions, flattened.
fn flat(chunk: &Chunk) -> Vec<f32> {
    chunk.actions.iter().flatten().copied().collect()
}

impl Schedule {
    /// An episode's schedule, its stream split off the episode's policy stream `policy_rng`.
    pub fn new(policy_rng: &Rng) -> Self {
        Self { rng: policy_rng.split(RNG_STREAM), last_search: None, latency: Latency::default(), searches: 0, error: None }
    }

    /// Whether a decision at `tick` is searched around.
    pub fn due(&self, reasoner: &Reasoner, tick: u64) -> bool {
        self.last_search.is_none_or(|t| tick.saturating_sub(t) >= u64::from(reasoner.settings.search.every))
    }

    /// The decision at `tick` (the policy's proposal `chunk`, flattened only when a search is
    /// due, decided in `policy_ms`), in `scene` (`None`: no privileged state, no search): the
    /// executed chunk when a search was due and ran, else `None` (the proposal runs; a
    /// wrong-sized proposal or a failed search is kept in [`Schedule::error`]).
    pub fn decide(&mut self, reasoner: &mut Reasoner, scene: Option<&Scene>, instruction: &str, tick: u64, chunk: &Chunk, policy_ms: f64) -> Option<Vec<f32>> {
        self.latency = Latency { policy_ms, search: Timing::default() };
        let scene = scene.filter(|_| self.due(reasoner, tick))?;
        let proposal = flat(chunk);
        let dist = chunk.dist.as_ref();
        if proposal.len() != reasoner.chunk() * ACTION_DIM {
            self.error = Some(format!("the policy proposed {} actions; the reasoner works on {}-action chunks", proposal.len() / ACTION_DIM, reasoner.chunk()));
            return None;
        }
        match reasoner.decide(scene, instruction, &proposal, dist, &mut self.rng) {
            Ok(a) => {
                self.latency.search = reasoner.timing;
                self.last_search = Some(tick);
                self.searches += 1;
                self.error = None;
                Some(a)
            }
            Err(e) => {
                self.error = Some(e.to_string());
                None
            }
        }
    }

    /// [`Schedule::decide`] around `chunk`, the policy's proposal: when a search ran, Eq. 1's
    /// blend is written over its actions. [`ReasonerPolicy`] and the page's live stack
    /// ([`crate::eval::live::LiveStack`]) both reason through it.
    pub fn around(&mut self, reasoner: &mut Reasoner, scene: Option<&Scene>, instruction: &str, tick: u64, chunk: &mut Chunk, policy_ms: f64) {
        if let Some(a) = self.decide(reasoner, scene, instruction, tick, chunk, policy_ms) {
            for (dst, src) in chunk.actions.iter_mut().zip(a.chunks_exact(ACTION_DIM)) {
                dst.copy_from_slice(src);
            }
        }
    }
}

/// How far apart two choices of a search must be for leaves evaluated elsewhere (the page's
/// WebGPU kernels) to be trusted with it: a search handed over whose [`Tree::margin`] is smaller
/// is set aside and run on the CPU, so the episode stays the CLI's. The kernels' MLP outputs
/// differ from the CPU's by about 2e-6 and their Q values by less (the browser test prints
/// both); an imagined state the kernels move by rounding is drawn with the same pixels unless an
/// edge passes within that rounding of a pixel's centre, so the guard is 1e-5: the leads of the
/// default search are often smaller (the policy's own samples score alike), and those searches
/// run on the CPU.
pub const SEARCH_GUARD: f32 = 1e-5;

/// A search due at a tick, copied out to run elsewhere ([`search_elsewhere`]; the page runs it
/// with its leaves on the WebGPU kernels while the episode waits): everything
/// [`Schedule::decide`] would search with.
#[derive(Debug, Clone)]
pub struct SearchRequest {
    /// The episode tick it is for.
    pub tick: u64,
    layout: crate::scene::layout::Layout,
    perturbation: crate::scene::Perturbation,
    snapshot: crate::scene::Snapshot,
    instruction: String,
    task: usize,
    proposal: Vec<f32>,
    dist: Option<crate::eval::policy::ActionDistribution>,
    rng: Rng,
    settings: Settings,
}

/// A search made elsewhere, for [`Schedule`] to take as its own at its tick.
#[derive(Debug, Clone)]
pub struct SearchResult {
    /// The episode tick it is for.
    pub tick: u64,
    /// The executed chunk (Eq. 1's blend, or the proposal where the gate kept it).
    pub action: Vec<f32>,
    /// The tree.
    pub tree: Tree,
    /// The stage timings.
    pub timing: Timing,
    rng: Rng,
    proposal: Vec<f32>,
    settings: Settings,
}

impl Settings {
    /// Whether a search with these settings has leaves to run elsewhere: a learned world model
    /// or a learned value. The oracle value never does: its scales are the episode's first
    /// searched state, which only the live reasoner holds.
    pub fn has_learned_leaves(&self) -> bool {
        self.judge != Judge::Oracle && (self.world == WorldKind::Learned || self.judge == Judge::Learned)
    }
}

impl Schedule {
    /// The search [`Schedule::decide`] would run at `tick` around `chunk` in `scene` (the
    /// episode's `instance`), copied out; `None` when none is due, the chunk is not the
    /// reasoner's size, or the settings have no learned leaves.
    pub fn request(&self, reasoner: &Reasoner, scene: &Scene, instance: &Instance, tick: u64, chunk: &Chunk) -> Option<SearchRequest> {
        let proposal = flat(chunk);
        if !self.due(reasoner, tick) || !reasoner.settings.has_learned_leaves() || proposal.len() != reasoner.chunk() * ACTION_DIM {
            return None;
        }
        Some(SearchRequest {
            tick,
            layout: scene.layout().clone(),
            perturbation: *scene.perturbation(),
            snapshot: scene.snapshot(),
            instruction: instance.instruction.clone(),
            task: instance.suite.task_id(instance.task),
            proposal,
            dist: chunk.dist.clone(),
            rng: self.rng.clone(),
            settings: reasoner.settings,
        })
    }

    /// Takes `result`, a search made elsewhere on [`Schedule::request`]'s copy, as the decision
    /// at `tick` around `chunk` (decided in `policy_ms`), leaving what [`Schedule::around`] would
    /// have: the blend over the chunk, the stream, the counts and the tree. `false` (nothing
    /// changed: the caller searches here) for a result of another tick, proposal or settings,
    /// or one whose choices came within [`SEARCH_GUARD`] of going otherwise.
    pub fn take(&mut self, reasoner: &mut Reasoner, result: SearchResult, tick: u64, chunk: &mut Chunk, policy_ms: f64) -> bool {
        let proposal = flat(chunk);
        if result.tick != tick || result.proposal != proposal || result.settings != reasoner.settings || !self.due(reasoner, tick) || result.tree.margin < SEARCH_GUARD || result.action.len() != proposal.len() {
            return false;
        }
        self.latency = Latency { policy_ms, search: result.timing };
        self.rng = result.rng;
        self.last_search = Some(tick);
        self.searches += 1;
        self.error = None;
        for (dst, src) in chunk.actions.iter_mut().zip(result.action.chunks_exact(ACTION_DIM)) {
            dst.copy_from_slice(src);
        }
        reasoner.tree = result.tree;
        reasoner.timing = result.timing;
        true
    }
}

/// Runs `req` with `reasoner` (built over the live reasoner's files; its settings and task are
/// set from the request) and the leaves on `heads`; `scratch` keeps the scene rebuilt from the
/// request's layout between requests, restored to its snapshot each time.
pub async fn search_elsewhere<H: search::Heads>(reasoner: &mut Reasoner, scratch: &mut Option<Scene>, heads: &mut H, req: &SearchRequest) -> Result<SearchResult> {
    if *reasoner.settings() != req.settings {
        reasoner.set(req.settings)?;
    }
    reasoner.set_task(req.task)?;
    let same = scratch.as_ref().is_some_and(|s| s.layout() == &req.layout && *s.perturbation() == req.perturbation);
    if !same {
        *scratch = Some(Scene::with_perturbation(req.layout.clone(), req.perturbation));
    }
    let scene = scratch.as_mut().expect("just made");
    scene.restore(&req.snapshot);
    let mut rng = req.rng.clone();
    let action = reasoner.decide_on(heads, scene, &req.instruction, &req.proposal, req.dist.as_ref(), &mut rng).await?;
    Ok(SearchResult { tick: req.tick, action, tree: reasoner.tree.clone(), timing: reasoner.timing, rng, proposal: req.proposal.clone(), settings: req.settings })
}

/// A policy with the reasoner around it: the policy proposes a chunk; every `every` ticks the
/// search runs around it and the executed chunk is Eq. 1's blend; between searches the policy's
/// chunks run alone ([`Schedule`]).
pub struct ReasonerPolicy {
    base: Box<dyn Policy>,
    /// The reasoner.
    pub reasoner: Reasoner,
    instruction: String,
    /// When it searched, its latency and its last error.
    pub schedule: Schedule,
}

impl std::fmt::Debug for ReasonerPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReasonerPolicy").field("base", &self.base.name()).field("reasoner", &self.reasoner).finish()
    }
}

impl ReasonerPolicy {
    /// `base` with a reasoner over `parts` and `settings`.
    pub fn new(base: Box<dyn Policy>, parts: Parts, settings: Settings) -> Result<Self> {
        Ok(Self { base, reasoner: Reasoner::new(parts, settings)?, instruction: String::new(), schedule: Schedule::new(&Rng::new(0)) })
    }
}

impl Policy for ReasonerPolicy {
    fn name(&self) -> String {
        format!("{}+reasoner", self.base.name())
    }
    fn privileged(&self) -> bool {
        // The search's root is the simulator's state (see the module doc).
        true
    }
    fn reset(&mut self, instance: &Instance, rng: Rng) {
        self.schedule = Schedule::new(&rng);
        self.base.reset(instance, rng);
        self.instruction = instance.instruction.clone();
        if let Err(e) = self.reasoner.set_instance(instance) {
            // Task-scoped searches then fail with this message and the policy's chunks run
            // alone; pooled ones are unaffected.
            if self.reasoner.settings.search.scope == search::KdeScope::Task {
                self.schedule.error = Some(e.to_string());
            }
        }
    }
    fn act(&mut self, obs: &Observation<'_>, scene: Option<&Scene>) -> Chunk {
        let t0 = crate::clock::now_ms();
        let mut chunk = self.base.act(obs, None);
        let policy_ms = crate::clock::now_ms() - t0;
        self.schedule.around(&mut self.reasoner, scene, &self.instruction, u64::from(obs.tick), &mut chunk, policy_ms);
        chunk
    }
    fn cot(&self) -> Option<String> {
        self.base.cot()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_changes_apply_and_bad_ones_are_named_and_change_nothing() {
        let s = Settings::default();
        let (t, on) = s.with_changes(r#"{"alpha": 0.4, "depth": 3, "world": "oracle", "on": true}"#).unwrap();
        assert_eq!((t.search.alpha, t.search.depth, t.world, on), (0.4, 3, WorldKind::Oracle, Some(true)));
        // `sims` as the page sends it (a string) or as a number; `off` is the one pass.
        assert_eq!(s.with_changes(r#"{"sims": "16"}"#).unwrap().0.search.sims, Some(16));
        assert_eq!(s.with_changes(r#"{"sims": 8}"#).unwrap().0.search.sims, Some(8));
        assert_eq!(t.with_changes(r#"{"sims": "off"}"#).unwrap().0.search.sims, None);
        let iterated = s.with_changes(r#"{"sims": 8}"#).unwrap().0.report();
        assert!(iterated.contains(&("sims".into(), "8".into())) && !s.report().iter().any(|(k, _)| k == "sims"), "the one pass's report is as it was");
        assert_eq!(t.search.k, s.search.k);
        for (json, says) in [
            (r#"{"alpha": 1.5}"#, "invalid alpha `1.5`"),
            (r#"{"k": 0}"#, "invalid k `0`"),
            (r#"{"n": 2}"#, "invalid n `2`"),
            (r#"{"world": "dream"}"#, "invalid world `dream`"),
            (r#"{"sims": 0}"#, "invalid sims `0`"),
            (r#"{"sims": "many"}"#, "invalid sims `many`"),
            (r#"{"depth": "deep"}"#, "reasoner settings"),
            (r#"{"temperature": 1}"#, "unknown field `temperature`"),
        ] {
            let e = s.with_changes(json).unwrap_err().to_string();
            assert!(e.contains(says), "{json}: {e}");
        }
    }
}
