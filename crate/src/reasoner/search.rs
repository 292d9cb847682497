//! The search of VLA-Reasoner (Section III-B, Algorithm 1), factored like mctx: [`search`] loops
//! expand → simulate → backpropagate → select to the maximum depth; [`ucb`] (Eq. 5) and [`backup`]
//! (Eq. 4) are plain functions; the world model and the value are traits; the tree is parallel
//! arrays preallocated to the node budget `1 + depth · k`, indexed from [`ROOT`], with
//! [`NO_PARENT`] as the root's parent.
//!
//! Choices where the paper gives no number (each a [`Config`] field, exposed on the CLI and in the
//! page):
//! - **Visit-count prior** `N(a) ∝ p(a)` (Section III-C): the k children of an expansion share `k`
//!   visits in proportion to `p(a)^(1/D)` (a softmax of the KDE log-density over `D`, the chunk's
//!   dimensions). The D-th root keeps the prior's order while stopping a 56-D density, which spans
//!   hundreds of nats between neighbours, from giving one child every visit. So `N(o_i) = Σ N(a)`
//!   of Eq. 4 is `k` for every expanded node, and an unexpanded child's count is its prior.
//! - **Noise expansion** (Fig. 6's ablation): N Gaussian samples around the node's action with the
//!   KDE's bandwidth as the standard deviation; the same k nearest are kept and the same prior used.
//! - **Injection** (Eq. 1): `α·a_vla + (1−α)·a_reasoner` on every continuous dimension. The gripper
//!   command is binary (the scene closes for ≥ 0), so averaging magnitudes is meaningless; its
//!   sign is an α-weighted vote between the two. When the vote agrees with the policy, the policy's
//!   own value is kept, so α = 1 returns the policy's action bit for bit.

use crate::eval::policy::ActionDistribution;
use super::kde::Kde;
use super::state::{Bodies, WorldState};
use super::world::WorldModel;
use crate::rng::Rng;
use crate::scene::{ACTION_DIM, Scene};
use crate::{Error, Result};

/// The root's index.
pub const ROOT: usize = 0;
/// The most simulations one iterated search may run (`--sims`).
pub const MAX_SIMS: usize = 64;
/// The whole-number settings' bounds, inclusive, as [`Config::check`] enforces them (the page's
/// copies are tested against them through `golden::settings_file`): the depth in chunks,
/// children per expansion, samples per expansion (also at least `k`), ticks between searches.
pub const DEPTH: [usize; 2] = [1, 6];
/// See [`DEPTH`].
pub const K: [usize; 2] = [1, 16];
/// See [`DEPTH`].
pub const N: [usize; 2] = [1, 4096];
/// See [`DEPTH`].
pub const EVERY: [u32; 2] = [1, 400];
/// The root's parent.
pub const NO_PARENT: usize = usize::MAX;

/// How children's actions are proposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Expansion {
    /// N samples of the KDE prior, the k nearest kept (Eq. 2).
    Kde,
    /// N residuals around the node's action: the node's action plus one draw of the KDE's
    /// kernel noise per chunk (the same offset on every tick), the k nearest kept and scored by
    /// the KDE's density (issue 13, part 3: candidates near the proposal).
    Residual,
    /// N Gaussian perturbations of the node's action, independent per tick, the k nearest kept
    /// (the ablation).
    Noise,
    /// At the root, N chunks sampled from the policy's own distribution (every action token's bin
    /// drawn from its probabilities at temperature 1, the bin's centre taken: the hybrid decodes
    /// the chunk's tokens in one pass, so they are independent given the observation), the k
    /// nearest the proposal kept; below the root, where the policy was never asked, the residual
    /// expansion (issue 13, part 3's further ablation row).
    Policy,
}

impl Expansion {
    /// Every expansion, in the order the flag's help names them.
    pub const ALL: [Self; 4] = [Self::Kde, Self::Residual, Self::Noise, Self::Policy];
    /// `kde`, `residual`, `noise` or `policy`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Kde => "kde",
            Self::Residual => "residual",
            Self::Noise => "noise",
            Self::Policy => "policy",
        }
    }
    /// Parses `--expansion`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "kde" => Ok(Self::Kde),
            "residual" => Ok(Self::Residual),
            "noise" => Ok(Self::Noise),
            "policy" => Ok(Self::Policy),
            _ => Err(Error::invalid("--expansion", s, "expected kde, residual, noise or policy")),
        }
    }
}

/// What the executed gripper command is (issue 13, part 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Gripper {
    /// Eq. 1's α-weighted vote between the policy's and the reasoner's signs (see the module doc).
    Vote,
    /// The policy's own command, always: the search moves the hand, never opens or closes it.
    Policy,
}

impl Gripper {
    /// Both gripper rules.
    pub const ALL: [Self; 2] = [Self::Vote, Self::Policy];
    /// `vote` or `policy`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Vote => "vote",
            Self::Policy => "policy",
        }
    }
    /// Parses `--gripper`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "vote" => Ok(Self::Vote),
            "policy" => Ok(Self::Policy),
            _ => Err(Error::invalid("--gripper", s, "expected vote or policy")),
        }
    }
}

/// Which demonstration chunks the KDE prior is fitted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum KdeScope {
    /// The chunks of the episode's own task (the file stores a task id per point).
    Task,
    /// Every task's chunks pooled (the paper's prior as the lab first had it; the ablation).
    All,
}

impl KdeScope {
    /// Both scopes.
    pub const ALL: [Self; 2] = [Self::Task, Self::All];
    /// `task` or `all`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Task => "task",
            Self::All => "all",
        }
    }
    /// Parses `--kde-scope`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "task" => Ok(Self::Task),
            "all" => Ok(Self::All),
            _ => Err(Error::invalid("--kde-scope", s, "expected task or all")),
        }
    }
}

/// The search's settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Config {
    /// Eq. 1's injection strength: 1 executes the policy's action, 0 the reasoner's. Default 0.6,
    /// the paper's best in Fig. 5.
    pub alpha: f32,
    /// Maximum depth (Algorithm 1's `MaxDepth`), in chunks. Default 1 (measured: README, *Around
    /// the all-suite contrast default*); [`Config::RESIDUAL`]'s 2: two chunks (16 ticks, 0.8 s)
    /// ahead, as far as a one-step-trained world model stays useful.
    pub depth: usize,
    /// Children per expansion (Eq. 2's k). Default 4.
    pub k: usize,
    /// Samples per expansion (Eq. 2's N). Default 4, every sample of the policy kept;
    /// [`Config::RESIDUAL`]'s 64: k is "relatively small compared to N".
    pub n: usize,
    /// Search every this many control ticks (sparse, as the paper runs it); between searches the
    /// policy's chunks run alone. Default 8: once per policy chunk.
    pub every: u32,
    /// Eq. 5's exploration constant. Default 1/√2 (the paper's example).
    pub c: f32,
    /// How children are proposed. Default `policy` (the measured best around the default policy:
    /// README, *Around the all-suite contrast default*, +19.2 paired over `residual` there);
    /// [`Config::RESIDUAL`]'s `residual` was the best before (README, "Results: task-aware
    /// candidates"); `kde` is the paper's.
    pub expansion: Expansion,
    /// Which chunks the KDE is fitted on. Default `task`.
    pub scope: KdeScope,
    /// Multiplier on the KDE's Scott bandwidth. Default 0.3 (measured with the residual
    /// expansion; the paper's KDE at Scott's own width is `--bandwidth 1`).
    pub bandwidth: f32,
    /// The executed gripper command. Default `vote`.
    pub gripper: Gripper,
    /// The gate (`--gate D`): `None` is Algorithm 1 as the paper runs it (the root's children
    /// are KDE candidates only, the best always injected). `Some(D)`: the policy's proposal is
    /// a child of the root like any candidate, every root child is simulated as what would
    /// execute (Eq. 1's blend of the proposal and its action), and the blend is executed only
    /// when the best child's Q beats the proposal child's by more than D; D = ∞ is the policy
    /// alone. Default `Some(0)`; [`Config::RESIDUAL`]'s `None`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gate: Option<f32>,
    /// `--sims S` (issue 13, part 5): `None` is Algorithm 1's one pass (`depth` expansions down
    /// the UCB path, the paper's search and the default). `Some(S)`: S simulations, each a
    /// selection by Eq. 5 from the root, one expansion of the leaf it reaches (if it is above the
    /// maximum depth), and a backup by Eq. 4 along its path, with visit counts that grow by one
    /// per simulation (see [`search`]); with enough simulations every root child is expanded
    /// to the same depth, so the Q values compared are alike.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sims: Option<usize>,
}

impl Default for Config {
    /// [`Config::POLICY_SAMPLES`].
    fn default() -> Self {
        Self::POLICY_SAMPLES
    }
}

impl Config {
    /// The default since the thirteenth session (2026-12-23), the search measured to help around the default policy
    /// (README, *Around the all-suite contrast default*): k = 4 of N = 4 samples of the policy's
    /// own action distribution, one chunk deep, the proposal scored beside them and the blend
    /// injected only when a sample beats it (the gate at 0), α 0.6 (Eq. 1, the paper's).
    pub const POLICY_SAMPLES: Self = Self { depth: 1, n: 4, expansion: Expansion::Policy, gate: Some(0.0), ..Self::RESIDUAL };
    /// The default before (2026-12-17 to the twelfth session of 12-23; the README's commands of
    /// that time that leave these flags out ran it): residuals ×0.3 of the task's KDE bandwidth
    /// around the proposal, depth 2, k 4 of N 64, no gate, α 0.6.
    pub const RESIDUAL: Self = Self { alpha: 0.6, depth: 2, k: 4, n: 64, every: 8, c: std::f32::consts::FRAC_1_SQRT_2, expansion: Expansion::Residual, scope: KdeScope::Task, bandwidth: 0.3, gripper: Gripper::Vote, gate: None, sims: None };

    /// Checks every field, naming the one at fault.
    pub fn check(&self) -> Result<()> {
        if !(self.alpha.is_finite() && (0.0..=1.0).contains(&self.alpha)) {
            return Err(Error::invalid("alpha", self.alpha, "must be in [0, 1] (Eq. 1's injection strength)"));
        }
        let [lo, hi] = DEPTH;
        if !(lo..=hi).contains(&self.depth) {
            return Err(Error::invalid("depth", self.depth, format!("must be {lo} to {hi}")));
        }
        let [lo, hi] = K;
        if !(lo..=hi).contains(&self.k) {
            return Err(Error::invalid("k", self.k, format!("must be {lo} to {hi}")));
        }
        if self.n < self.k.max(N[0]) || self.n > N[1] {
            return Err(Error::invalid("n", self.n, format!("must be at least k ({}) and at most {}", self.k, N[1])));
        }
        let [lo, hi] = EVERY;
        if !(lo..=hi).contains(&self.every) {
            return Err(Error::invalid("every", self.every, format!("must be {lo} to {hi} control ticks")));
        }
        if !(self.c.is_finite() && self.c >= 0.0) {
            return Err(Error::invalid("c", self.c, "must be a non-negative number (Eq. 5)"));
        }
        if !(self.bandwidth.is_finite() && self.bandwidth > 0.0 && self.bandwidth <= 10.0) {
            return Err(Error::invalid("bandwidth", self.bandwidth, "must be in (0, 10]"));
        }
        if let Some(g) = self.gate
            && (g.is_nan() || g < 0.0)
        {
            return Err(Error::invalid("gate", g, "must be a margin ≥ 0 (inf: the policy alone), or off"));
        }
        if let Some(n) = self.sims
            && !(1..=MAX_SIMS).contains(&n)
        {
            return Err(Error::invalid("sims", n, format!("must be 1 to {MAX_SIMS} simulations per search")));
        }
        Ok(())
    }

    /// Parses `--gate`: `off`, `inf`, or a margin ≥ 0.
    pub fn parse_gate(s: &str) -> Result<Option<f32>> {
        match s {
            "off" => Ok(None),
            "inf" => Ok(Some(f32::INFINITY)),
            _ => match s.parse::<f32>() {
                Ok(g) if g >= 0.0 => Ok(Some(g)),
                _ => Err(Error::invalid("gate", s, "expected off, inf, or a margin ≥ 0")),
            },
        }
    }

    /// Parses `--sims`: `off` (one pass) or a count of simulations.
    pub fn parse_sims(s: &str) -> Result<Option<usize>> {
        match s {
            "off" => Ok(None),
            _ => match s.parse::<usize>() {
                Ok(n) if (1..=MAX_SIMS).contains(&n) => Ok(Some(n)),
                _ => Err(Error::invalid("sims", s, format!("expected off (one pass) or 1 to {MAX_SIMS} simulations"))),
            },
        }
    }

    /// The gate as `--gate` spells it.
    pub fn gate_name(&self) -> String {
        match self.gate {
            None => "off".into(),
            Some(g) if g.is_infinite() => "inf".into(),
            Some(g) => g.to_string(),
        }
    }

    /// Eq. 1 on one chunk with these settings' α and gripper rule.
    pub fn inject(&self, policy: &[f32], reasoner: &[f32]) -> Vec<f32> {
        let mut a = inject(self.alpha, policy, reasoner);
        if self.gripper == Gripper::Policy {
            for (o, p) in a.chunks_exact_mut(ACTION_DIM).zip(policy.chunks_exact(ACTION_DIM)) {
                o[ACTION_DIM - 1] = p[ACTION_DIM - 1];
            }
        }
        a
    }

    /// The node budget: the root and k children per expansion (and the proposal's child with
    /// the gate); an expansion per level in one pass, at most one per simulation when iterated.
    pub fn nodes(&self) -> usize {
        1 + self.sims.unwrap_or(self.depth) * self.k + usize::from(self.gate.is_some())
    }

    /// `--sims` as the report spells it: `off` (one pass) or the count.
    pub fn sims_name(&self) -> String {
        self.sims.map_or_else(|| "off".into(), |n| n.to_string())
    }
}

/// Scores states: the value estimate, batched.
pub trait Evaluator: Send {
    /// Values in [0, 1] of `states` of the scene `scene` for `instruction`, in one call.
    fn evaluate(&mut self, scene: &Scene, bodies: &Bodies, instruction: &str, states: &[&WorldState]) -> Result<Vec<f32>>;
    /// The learned image value, where this is one: its head can run elsewhere (the page's
    /// WebGPU kernels, [`Leaves`]) after [`super::ImageValue::encode`].
    fn as_image(&mut self) -> Option<&mut super::ImageValue> {
        None
    }
}

/// The search tree: parallel arrays, one entry per node.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Tree {
    /// Actions per chunk.
    pub chunk: usize,
    /// Parent index ([`NO_PARENT`] for the root).
    pub parent: Vec<usize>,
    /// Depth (0 for the root).
    pub depth: Vec<u32>,
    /// The action chunk into the node, `[nodes][chunk × 7]` (the root's is the policy's proposal).
    pub action: Vec<f32>,
    /// The (predicted) state.
    pub state: Vec<WorldState>,
    /// The value estimate `v_i`.
    pub value: Vec<f32>,
    /// `Q(o_i)` of Eq. 4.
    pub q: Vec<f32>,
    /// `N(o_i)` of Eq. 4.
    pub visits: Vec<f32>,
    /// The prior count `N(a_i)` of the action into the node.
    pub prior: Vec<f32>,
    /// Iterated search only: the simulations that went through the node (its visits are its
    /// prior plus these); empty after a one-pass search.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub sims: Vec<u32>,
    /// First child's index, where expanded (children are contiguous).
    pub first_child: Vec<Option<usize>>,
    /// Children per expanded node.
    pub children: Vec<usize>,
    /// The nodes the selection went through, from the root.
    pub path: Vec<usize>,
    /// The root child chosen (highest Q).
    pub chosen: Option<usize>,
    /// With the gate: the root's child whose action is the policy's proposal.
    pub proposal_child: Option<usize>,
    /// With the gate, after [`super::Reasoner::decide`]: whether the blend was executed (the
    /// best child beat the proposal by more than the margin) or the proposal.
    pub injected: Option<bool>,
    /// How near the search came to going otherwise: the smallest lead, over every comparison
    /// that decided it (each selection by Eq. 5, the choice by Q, the gate), of the winner over
    /// the best sibling with another action (∞ without one). Leaves evaluated elsewhere with
    /// rounding of their own (the page's WebGPU kernels) give the CPU's search where this lead
    /// exceeds their rounding ([`super::SEARCH_GUARD`]).
    #[serde(skip)]
    pub margin: f32,
}

impl Tree {
    /// An empty tree with room for `nodes` nodes of `chunk`-action chunks.
    pub fn with_capacity(nodes: usize, chunk: usize) -> Self {
        let mut t = Self { chunk, ..Self::default() };
        t.parent.reserve(nodes);
        t.depth.reserve(nodes);
        t.action.reserve(nodes * chunk * ACTION_DIM);
        t.state.reserve(nodes);
        t.value.reserve(nodes);
        t.q.reserve(nodes);
        t.visits.reserve(nodes);
        t.prior.reserve(nodes);
        t.first_child.reserve(nodes);
        t
    }

    /// A hash of every node's every figure, bit for bit (the cross-platform determinism check).
    pub fn digest(&self) -> u64 {
        let mut h = crate::scene::hash::TrajectoryHash::new();
        for v in self.action.iter().chain(&self.value).chain(&self.q).chain(&self.visits).chain(&self.prior).chain(self.state.iter().flat_map(|s| s.poses.iter().flatten())) {
            h.add_bytes(&v.to_le_bytes());
        }
        for &p in &self.parent {
            // `NO_PARENT` is `usize::MAX`, whose width differs natively and in wasm.
            h.add_bytes(&(if p == NO_PARENT { u64::MAX } else { p as u64 }).to_le_bytes());
        }
        h.add_bytes(&(self.chosen.map_or(u64::MAX, |c| c as u64)).to_le_bytes());
        if let Some(p) = self.proposal_child {
            // Only with the gate, so that the ungated trees' digests stay those of the goldens.
            h.add_bytes(&(p as u64).to_le_bytes());
        }
        h.value()
    }

    /// Nodes.
    pub fn len(&self) -> usize {
        self.parent.len()
    }

    /// Whether the tree has no node.
    pub fn is_empty(&self) -> bool {
        self.parent.is_empty()
    }

    /// Node `i`'s action chunk.
    pub fn action_of(&self, i: usize) -> &[f32] {
        let a = self.chunk * ACTION_DIM;
        &self.action[i * a..(i + 1) * a]
    }

    /// The indices of node `i`'s children.
    pub fn children_of(&self, i: usize) -> std::ops::Range<usize> {
        self.first_child[i].map_or(0..0, |f| f..f + self.children[i])
    }

    fn clear(&mut self, chunk: usize) {
        self.chunk = chunk;
        self.parent.clear();
        self.depth.clear();
        self.action.clear();
        self.state.clear();
        self.value.clear();
        self.q.clear();
        self.visits.clear();
        self.prior.clear();
        self.sims.clear();
        self.first_child.clear();
        self.children.clear();
        self.path.clear();
        self.chosen = None;
        self.proposal_child = None;
        self.injected = None;
        self.margin = f32::INFINITY;
    }

    /// The child of `node` with the highest `score` (ties to the lower index), its lead over the
    /// best sibling with another action folded into [`Tree::margin`].
    fn best_child(&mut self, node: usize, score: impl Fn(&Self, usize) -> f32) -> Option<usize> {
        let best = self.children_of(node).max_by(|&a, &b| score(self, a).total_cmp(&score(self, b)).then(b.cmp(&a)))?;
        let top = score(self, best);
        let rival = self.children_of(node).filter(|&c| self.action_of(c) != self.action_of(best)).map(|c| score(self, c)).fold(f32::NEG_INFINITY, f32::max);
        self.margin = self.margin.min(top - rival);
        Some(best)
    }

    fn push(&mut self, parent: usize, depth: u32, action: &[f32], prior: f32) -> usize {
        self.parent.push(parent);
        self.depth.push(depth);
        self.action.extend_from_slice(action);
        self.state.push(WorldState::default());
        self.value.push(0.0);
        self.q.push(0.0);
        self.visits.push(prior);
        self.prior.push(prior);
        self.first_child.push(None);
        self.children.push(0);
        self.len() - 1
    }
}

/// Eq. 4: `Q(o_i) = (N(o_i)·v_i + Σ_j N(o_j)·Q(o_j)) / (N(o_i) + Σ_j N(o_j))` over the children
/// `(N(o_j), Q(o_j))`.
pub fn backup(visits: f32, value: f32, children: &[(f32, f32)]) -> f32 {
    let (mut num, mut den) = (visits * value, visits);
    for &(n, q) in children {
        num += n * q;
        den += n;
    }
    if den > 0.0 { num / den } else { value }
}

/// Eq. 5's score of a child: `Q(o_i) + c·√(ln N(ô_i) / (1 + N(o_i)))`. The log is of at least one
/// visit, so a parent with fewer than one (prior) visit explores nothing rather than gives NaN.
pub fn ucb(q: f32, visits: f32, parent_visits: f32, c: f32) -> f32 {
    q + c * (crate::mathx::ln(parent_visits.max(1.0)) / (1.0 + visits)).sqrt()
}

/// The indices of the `k` points of `candidates` (`[n][dim]`) nearest to `centre` in units of
/// `scale` per dimension (the data's σ: standardised, so the gripper's ±1 counts as much as a
/// motion's), nearest first (ties to the lower index).
pub fn nearest(candidates: &[f32], dim: usize, centre: &[f32], k: usize, scale: &[f32]) -> Vec<usize> {
    let mut d: Vec<(f32, usize)> = candidates.chunks_exact(dim).enumerate().map(|(i, c)| (c.iter().zip(centre).zip(scale).map(|((a, b), s)| ((a - b) / s).powi(2)).sum(), i)).collect();
    d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    d.into_iter().take(k).map(|(_, i)| i).collect()
}

/// Eq. 1 on one chunk (see the module doc for the gripper).
pub fn inject(alpha: f32, policy: &[f32], reasoner: &[f32]) -> Vec<f32> {
    policy
        .chunks_exact(ACTION_DIM)
        .zip(reasoner.chunks_exact(ACTION_DIM))
        .flat_map(|(p, r)| {
            let mut a = [0.0f32; ACTION_DIM];
            for d in 0..ACTION_DIM - 1 {
                a[d] = alpha * p[d] + (1.0 - alpha) * r[d];
            }
            let g = ACTION_DIM - 1;
            let sign = |v: f32| if v >= 0.0 { 1.0 } else { -1.0 };
            let vote = alpha * sign(p[g]) + (1.0 - alpha) * sign(r[g]);
            a[g] = if sign(vote) == sign(p[g]) { p[g] } else { r[g] };
            a
        })
        .collect()
}

/// Wall time of one search, by stage, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Timing {
    /// World-model calls.
    pub world_ms: f64,
    /// Value calls (rendering the states included).
    pub value_ms: f64,
    /// Everything else: sampling, the KDE prior, backpropagation, selection.
    pub search_ms: f64,
    /// World-model calls made.
    pub world_calls: u32,
    /// Value calls made.
    pub value_calls: u32,
    /// States simulated.
    pub simulations: u32,
}

/// What a search needs to know of the present.
#[derive(Debug, Clone, Copy)]
pub struct Present<'a> {
    /// The real scene (its state is the root's; its geometry draws imagined states).
    pub scene: &'a Scene,
    /// Its stored bodies.
    pub bodies: &'a Bodies,
    /// The task's instruction (the value reads it).
    pub instruction: &'a str,
    /// The policy's proposal (one chunk, flattened): the root's action.
    pub proposal: &'a [f32],
    /// The distribution the proposal was decoded from, where the policy has one (the `policy`
    /// expansion samples it).
    pub dist: Option<&'a ActionDistribution>,
}

/// Fills `out` (one chunk, flattened) with a sample of `dist`: each action token's bin drawn from
/// its probabilities, its centre taken. `dist` must hold one distribution per value of `out`.
pub fn sample_policy(dist: &ActionDistribution, rng: &mut Rng, out: &mut [f32]) {
    for (i, (o, p)) in out.iter_mut().zip(dist.probs.chunks_exact(dist.bins)).enumerate() {
        let total: f32 = p.iter().sum();
        let mut u = rng.unit() * total;
        let mut b = p.len() - 1;
        for (j, &q) in p.iter().enumerate() {
            if u < q {
                b = j;
                break;
            }
            u -= q;
        }
        *o = dist.centre(i % ACTION_DIM, b);
    }
}

/// Algorithm 1: builds `tree` around the policy's proposal `now.proposal` (one chunk) and returns
/// the stage timings. The reasoner's action is `tree.action_of(tree.chosen)`.
///
/// One pass (`cfg.sims` `None`, the paper's): `depth` times, expand the node, back up to the root
/// (a node's `N(o_i)` is the sum of its children's prior counts), select its child by Eq. 5.
///
/// Iterated (`Some(S)`): the first simulation expands the root; each further one descends from
/// the root by Eq. 5 (the parent's visits are the sum of its children's) to a node without
/// children, expands it if it is above the maximum depth, and backs up along its path. A node's
/// visits are its prior count plus the simulations through it, and its own value counts once in
/// Eq. 4 (`Q = (v + Σ N(o_j)·Q(o_j)) / (1 + Σ N(o_j))`), so a subtree's Q is the visit-weighted
/// mean of what was imagined in it.
pub fn search(cfg: &Config, kde: &Kde, world: &mut dyn WorldModel, value: &mut dyn Evaluator, now: &Present<'_>, rng: &mut Rng, tree: &mut Tree) -> Result<Timing> {
    crate::par::ready(search_on(cfg, kde, world, value, &mut OnCpu, now, rng, tree))
}

/// Where a search's leaf evaluations run: each expansion's one world-model call over its children
/// and one value call over their states. [`OnCpu`] calls the models; in the page the learned
/// models' MLPs run batched on the WebGPU kernels (`reasoner::gpu`, issue 13 part 7), which is
/// why these are `async`: a GPU call awaits its read-back.
#[allow(async_fn_in_trait)]
pub trait Leaves {
    /// [`WorldModel::predict`] of `world`, or its equivalent.
    async fn predict(&mut self, world: &mut dyn WorldModel, parent: usize, from: &WorldState, children: &[usize], actions: &[f32], out: &mut Vec<WorldState>) -> Result<()>;
    /// [`Evaluator::evaluate`] of `value`, or its equivalent.
    async fn evaluate(&mut self, value: &mut dyn Evaluator, now: &Present<'_>, states: &[&WorldState]) -> Result<Vec<f32>>;
}

/// The models' own calls, on the CPU: [`search`]'s leaves (never waits).
#[derive(Debug, Clone, Copy, Default)]
pub struct OnCpu;

impl Leaves for OnCpu {
    async fn predict(&mut self, world: &mut dyn WorldModel, parent: usize, from: &WorldState, children: &[usize], actions: &[f32], out: &mut Vec<WorldState>) -> Result<()> {
        world.predict(parent, from, children, actions, out)
    }
    async fn evaluate(&mut self, value: &mut dyn Evaluator, now: &Present<'_>, states: &[&WorldState]) -> Result<Vec<f32>> {
        value.evaluate(now.scene, now.bodies, now.instruction, states)
    }
}

/// One of the reasoner's MLPs: the world model's, or a value head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Net {
    /// The learned world model's per-body MLP.
    World,
    /// A value head.
    Value(super::value::ValueHead),
}

/// Where the learned models' MLPs run: [`ModelsOnCpu`], or the page's WebGPU kernels
/// (`reasoner::gpu::GpuMlps`). Every `Heads` is a search's [`Leaves`]: the learned world model's
/// rows and the value's rendered, encoded states are made on the CPU, their MLPs run here, one
/// call per expansion each; an oracle or a random judge runs as it does on the CPU.
#[allow(async_fn_in_trait)]
pub trait Heads {
    /// `net`'s outputs for the `n` rows of `x`.
    async fn forward(&mut self, net: Net, x: &[f32], n: usize) -> Result<Vec<f32>>;
}

/// The learned models' MLPs on the CPU (the benchmark's side of the comparison with the GPU's).
#[derive(Debug, Clone)]
pub struct ModelsOnCpu {
    /// The world model.
    pub world: std::sync::Arc<super::world::LearnedWorld>,
    /// The value model.
    pub value: std::sync::Arc<super::value::ValueModel>,
}

impl Heads for ModelsOnCpu {
    async fn forward(&mut self, net: Net, x: &[f32], n: usize) -> Result<Vec<f32>> {
        Ok(match net {
            Net::World => self.world.mlp.forward(x, n),
            Net::Value(h) => self.value.head(h).forward(x, n),
        })
    }
}

/// The learned world model's next states of `from`'s pairs with `actions`, its MLP on `heads`.
pub async fn predict_on<H: Heads>(heads: &mut H, world: &mut super::world::LearnedWorld, bodies: &Bodies, from: &[&WorldState], actions: &[f32]) -> Result<Vec<WorldState>> {
    let n = world.rows(bodies, from, actions);
    let y = heads.forward(Net::World, world.input(), n).await?;
    if y.len() != n * 7 {
        return Err(Error::invalid("world model", format!("{} outputs", y.len()), format!("{n} rows of 7 pose changes expected")));
    }
    Ok(world.states(bodies, from, y))
}

/// The image value's scores of `states`, rendered and encoded on the CPU, its head on `heads`.
pub async fn score_on<H: Heads>(heads: &mut H, value: &mut super::ImageValue, now: &Present<'_>, states: &[&WorldState]) -> Result<Vec<f32>> {
    let x = value.encode(now.scene, now.bodies, now.instruction, states);
    let head = value.head;
    let y = heads.forward(Net::Value(head), &x, states.len()).await?;
    Ok(super::value::ValueModel::squash(head, &y))
}

impl<H: Heads> Leaves for H {
    async fn predict(&mut self, world: &mut dyn WorldModel, parent: usize, from: &WorldState, children: &[usize], actions: &[f32], out: &mut Vec<WorldState>) -> Result<()> {
        let Some(learned) = world.as_learned() else { return world.predict(parent, from, children, actions, out) };
        let bodies = learned.bodies()?;
        *out = predict_on(self, learned, &bodies, &vec![from; children.len()], actions).await?;
        Ok(())
    }
    async fn evaluate(&mut self, value: &mut dyn Evaluator, now: &Present<'_>, states: &[&WorldState]) -> Result<Vec<f32>> {
        match value.as_image() {
            Some(image) => score_on(self, image, now, states).await,
            None => value.evaluate(now.scene, now.bodies, now.instruction, states),
        }
    }
}

/// [`search`] with its leaf evaluations on `leaves`: the same tree, node for node, up to the
/// rounding by which `leaves` differ from the CPU's models.
#[allow(clippy::too_many_arguments)]
pub async fn search_on<L: Leaves>(cfg: &Config, kde: &Kde, world: &mut dyn WorldModel, value: &mut dyn Evaluator, leaves: &mut L, now: &Present<'_>, rng: &mut Rng, tree: &mut Tree) -> Result<Timing> {
    cfg.check()?;
    let proposal = now.proposal;
    let dim = kde.dim();
    if proposal.len() != dim {
        return Err(Error::invalid("policy chunk", format!("{} values", proposal.len()), format!("the KDE prior's chunks have {dim} ({} actions of 7)", dim / ACTION_DIM)));
    }
    let t_start = crate::clock::now_ms();
    let mut timing = Timing::default();
    tree.clear(dim / ACTION_DIM);
    world.begin(now.scene, now.bodies)?;
    let root = tree.push(NO_PARENT, 0, proposal, 0.0);
    tree.state[root] = WorldState::of(now.scene, now.bodies);
    tree.path.push(root);
    let mut x = Expander { cfg, kde, world, value, leaves, now, samples: vec![0.0f32; cfg.n * dim], predicted: Vec::new(), timing: &mut timing };
    match cfg.sims {
        None => {
            let mut node = root;
            for level in 0..cfg.depth {
                x.expand(tree, node, rng).await?;
                // Backpropagation (Eq. 4), from the expanded node up to the root.
                let mut up = node;
                while up != NO_PARENT {
                    let kids = tree.children_of(up);
                    tree.visits[up] = kids.clone().map(|c| tree.prior[c]).sum();
                    let pairs: Vec<(f32, f32)> = kids.map(|c| (tree.visits[c], tree.q[c])).collect();
                    tree.q[up] = backup(tree.visits[up], tree.value[up], &pairs);
                    up = tree.parent[up];
                }
                // Selection (Eq. 5); after the last expansion it only draws the path (the choice
                // is by Q), so it decides nothing.
                let parent_visits = tree.visits[node];
                node = select(tree, node, parent_visits, cfg.c, level + 1 < cfg.depth);
                tree.path.push(node);
            }
        }
        Some(sims) => {
            tree.sims.push(0);
            for _ in 0..sims {
                tree.path.clear();
                tree.path.push(root);
                let mut node = root;
                while tree.first_child[node].is_some() {
                    let parent_visits: f32 = tree.children_of(node).map(|c| tree.visits[c]).sum();
                    node = select(tree, node, parent_visits, cfg.c, true);
                    tree.path.push(node);
                }
                if (tree.depth[node] as usize) < cfg.depth {
                    x.expand(tree, node, rng).await?;
                    tree.sims.resize(tree.len(), 0);
                }
                for &i in tree.path.iter().rev() {
                    tree.sims[i] += 1;
                    tree.visits[i] = tree.prior[i] + tree.sims[i] as f32;
                    let pairs: Vec<(f32, f32)> = tree.children_of(i).map(|c| (tree.visits[c], tree.q[c])).collect();
                    tree.q[i] = backup(1.0, tree.value[i], &pairs);
                }
            }
        }
    }
    // The reasoner's action: the root's child of highest Q (ties to the lower index).
    tree.chosen = tree.best_child(root, |t, i| t.q[i]);
    timing.search_ms = (crate::clock::now_ms() - t_start - timing.world_ms - timing.value_ms).max(0.0);
    Ok(timing)
}

/// Eq. 5: the child of `node` with the highest UCB score (ties to the lower index); its lead
/// counts in [`Tree::margin`] where the selection is `decisive`.
fn select(tree: &mut Tree, node: usize, parent_visits: f32, c: f32, decisive: bool) -> usize {
    let margin = tree.margin;
    let best = tree.best_child(node, |t, i| ucb(t.q[i], t.visits[i], parent_visits, c)).expect("an expanded node has k ≥ 1 children");
    if !decisive {
        tree.margin = margin;
    }
    best
}

/// One expansion of a search: candidates, their prior, their simulation and their values.
struct Expander<'a, 'b, L> {
    cfg: &'a Config,
    kde: &'a Kde,
    world: &'a mut dyn WorldModel,
    value: &'a mut dyn Evaluator,
    leaves: &'a mut L,
    now: &'a Present<'b>,
    samples: Vec<f32>,
    predicted: Vec<WorldState>,
    timing: &'a mut Timing,
}

impl<L: Leaves> Expander<'_, '_, L> {
    /// Expands `node`: k children (and with the gate, at the root, the proposal's), each
    /// simulated and valued (the root valued too, on its first expansion); each child's Q is its
    /// value and its visits its prior.
    async fn expand(&mut self, tree: &mut Tree, node: usize, rng: &mut Rng) -> Result<()> {
        let (cfg, kde, proposal) = (self.cfg, self.kde, self.now.proposal);
        let dim = kde.dim();
        let d = tree.depth[node] as usize;
        // Expansion (Eq. 2): N candidates, the k nearest the node's action.
        let centre = tree.action_of(node).to_vec();
        let dist = match (cfg.expansion, d) {
            (Expansion::Policy, 0) => {
                let dist = self.now.dist.ok_or_else(|| Error::invalid("expansion", "policy", "needs the policy's action distribution, and this policy gave none"))?;
                if dist.probs.len() != dim * dist.bins || dist.low.len() != ACTION_DIM || dist.high.len() != ACTION_DIM {
                    return Err(Error::invalid("expansion", "policy", format!("the policy's distribution holds {} values for a {dim}-value chunk", dist.probs.len() / dist.bins.max(1))));
                }
                Some(dist)
            }
            _ => None,
        };
        for s in self.samples.chunks_exact_mut(dim) {
            match cfg.expansion {
                Expansion::Kde => kde.sample(rng, s),
                Expansion::Policy => match dist {
                    Some(dist) => sample_policy(dist, rng, s),
                    None => kde.offset(rng, &centre, s),
                },
                Expansion::Residual => kde.offset(rng, &centre, s),
                Expansion::Noise => {
                    for ((o, c), h) in s.iter_mut().zip(&centre).zip(kde.bandwidth()) {
                        *o = c + h * rng.normal();
                    }
                }
            }
            s.iter_mut().for_each(|v| *v = v.clamp(-1.0, 1.0));
        }
        let samples = &self.samples;
        let keep = nearest(samples, dim, &centre, cfg.k, kde.sigma());
        // The prior N(a) ∝ p(a)^(1/D), k visits shared among the k children.
        let logp: Vec<f32> = keep.iter().map(|&i| (kde.log_density(&samples[i * dim..(i + 1) * dim]) / dim as f64) as f32).collect();
        let top = logp.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let w: Vec<f32> = logp.iter().map(|l| crate::mathx::exp(l - top)).collect();
        let total: f32 = w.iter().sum();
        let first = tree.len();
        let gated = cfg.gate.is_some() && d == 0;
        // With the gate the proposal competes as a child of its own, with the prior its density
        // gives it: k + 1 visits shared, the candidates' weights rescaled to the new maximum.
        let (mut shared, mut scale, mut total) = (cfg.k as f32, 1.0f32, total);
        if gated {
            let lp = (kde.log_density(proposal) / dim as f64) as f32;
            let top_all = top.max(lp);
            let wp = crate::mathx::exp(lp - top_all);
            scale = crate::mathx::exp(top - top_all);
            total = total * scale + wp;
            shared = (cfg.k + 1) as f32;
            tree.proposal_child = Some(tree.push(node, 1, proposal, shared * wp / total));
        }
        for (j, &i) in keep.iter().enumerate() {
            let a = samples[i * dim..(i + 1) * dim].to_vec();
            tree.push(node, d as u32 + 1, &a, shared * w[j] * scale / total);
        }
        tree.first_child[node] = Some(first);
        tree.children[node] = tree.len() - first;
        let kids: Vec<usize> = (first..tree.len()).collect();

        // Simulation (Eq. 3): every child in one world-model call. With the gate the root's
        // children are simulated as what would execute: Eq. 1's blend with the proposal.
        let t0 = crate::clock::now_ms();
        let acts: Vec<f32> = if gated {
            kids.iter().flat_map(|&c| cfg.inject(proposal, tree.action_of(c))).collect()
        } else {
            kids.iter().flat_map(|&c| tree.action_of(c).to_vec()).collect()
        };
        let from = tree.state[node].clone();
        self.leaves.predict(&mut *self.world, node, &from, &kids, &acts, &mut self.predicted).await?;
        if self.predicted.len() != kids.len() {
            return Err(Error::invalid("world model", self.world.name(), format!("returned {} states for {} children", self.predicted.len(), kids.len())));
        }
        for (&c, s) in kids.iter().zip(self.predicted.drain(..)) {
            tree.state[c] = s;
        }
        self.timing.world_ms += crate::clock::now_ms() - t0;
        self.timing.world_calls += 1;
        self.timing.simulations += kids.len() as u32;

        // Evaluation: every child (and at the root's expansion the root) in one value call.
        let t0 = crate::clock::now_ms();
        let scored: Vec<usize> = if node == ROOT { std::iter::once(ROOT).chain(kids.iter().copied()).collect() } else { kids.clone() };
        let states: Vec<&WorldState> = scored.iter().map(|&i| &tree.state[i]).collect();
        let v = self.leaves.evaluate(&mut *self.value, self.now, &states).await?;
        if v.len() != scored.len() || v.iter().any(|x| !x.is_finite()) {
            return Err(Error::invalid("value estimate", format!("{v:?}"), format!("expected {} finite values", scored.len())));
        }
        for (&i, &x) in scored.iter().zip(&v) {
            tree.value[i] = x;
            tree.q[i] = x;
        }
        self.timing.value_ms += crate::clock::now_ms() - t0;
        self.timing.value_calls += 1;
        Ok(())
    }
}

/// Deterministic stand-ins for the world model and the value, and the golden tree they give: the
/// native tests and the wasm tests check the same figures (mctx's test style).
pub mod fake {
    use super::*;
    use crate::tasks::{Suite, find};

    /// A deterministic fake world: every body moves by the mean of the chunk's first three
    /// dimensions, in metres ÷ 10.
    #[derive(Debug)]
    pub struct FakeWorld;
    impl WorldModel for FakeWorld {
        fn name(&self) -> &'static str {
            "fake"
        }
        fn begin(&mut self, _scene: &Scene, _bodies: &Bodies) -> Result<()> {
            Ok(())
        }
        fn predict(&mut self, _parent: usize, from: &WorldState, children: &[usize], actions: &[f32], out: &mut Vec<WorldState>) -> Result<()> {
            let per = actions.len() / children.len();
            out.clear();
            for a in actions.chunks_exact(per) {
                let mut m = [0.0f32; 3];
                for t in a.chunks_exact(ACTION_DIM) {
                    for i in 0..3 {
                        m[i] += t[i] / (per / ACTION_DIM) as f32 / 10.0;
                    }
                }
                out.push(WorldState { poses: from.poses.iter().map(|p| [p[0] + m[0], p[1] + m[1], p[2] + m[2], p[3], p[4], p[5], p[6]]).collect() });
            }
            Ok(())
        }
    }

    /// A fake value: higher the nearer the first body is to (0.5, 0, 0.5).
    #[derive(Debug)]
    pub struct FakeValue;
    impl Evaluator for FakeValue {
        fn evaluate(&mut self, _scene: &Scene, _bodies: &Bodies, _instruction: &str, states: &[&WorldState]) -> Result<Vec<f32>> {
            Ok(states.iter().map(|s| {
                let p = s.poses[0];
                crate::mathx::exp(-((p[0] - 0.5).powi(2) + p[1].powi(2) + (p[2] - 0.5).powi(2)))
            }).collect())
        }
    }

    pub fn small_kde() -> Kde {
        let mut r = Rng::new(5);
        let pts: Vec<f32> = (0..200 * 56).map(|i| if i % 7 == 6 { if r.unit() < 0.5 { -1.0 } else { 1.0 } } else { r.range(-0.6, 0.6) }).collect();
        Kde::fit(pts, 56, 1.0).unwrap().with_block(ACTION_DIM).unwrap()
    }

    /// The search with the fakes on task 1 of the object suite, initial state 2, around a fixed
    /// proposal: the golden tree the native and wasm tests check node for node.
    pub fn run(seed: u64, cfg: &Config) -> Tree {
        let inst = find(Suite::Object, 1).expect("the golden search runs").instance(2).expect("the golden search runs");
        let scene = Scene::with_layout(inst.layout.clone());
        let bodies = Bodies::of(&scene);
        let proposal: Vec<f32> = (0..56).map(|i| ((i * 13 % 7) as f32 - 3.0) / 5.0).collect();
        let now = Present { scene: &scene, bodies: &bodies, instruction: &inst.instruction, proposal: &proposal, dist: None };
        let mut tree = Tree::with_capacity(cfg.nodes(), 8);
        search(cfg, &small_kde(), &mut FakeWorld, &mut FakeValue, &now, &mut Rng::new(seed), &mut tree).expect("the golden search runs");
        tree
    }

    /// The golden tree's Q per node, 4 decimals, space-separated (seed 7, the residual search's
    /// settings, [`Config::RESIDUAL`]: the fakes give no policy distribution to sample).
    pub fn golden_q() -> String {
        run(7, &Config::RESIDUAL).q.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>().join(" ")
    }

    /// The iterated search's settings in its golden tree: 10 simulations, depth 3, with the gate.
    pub fn iterated_config() -> Config {
        Config { sims: Some(10), depth: 3, gate: Some(0.0), ..Config::RESIDUAL }
    }

    /// The iterated golden tree (seed 7, [`iterated_config`]): each node's Q (4 decimals) and
    /// simulation count, `q/sims`, space-separated.
    pub fn golden_iterated() -> String {
        let t = run(7, &iterated_config());
        t.q.iter().zip(&t.sims).map(|(q, n)| format!("{q:.4}/{n}")).collect::<Vec<_>>().join(" ")
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::fake::run;
    use super::*;

    #[test]
    fn the_policy_expansion_samples_the_policys_own_distribution_at_the_root_only() {
        use super::fake::{FakeValue, FakeWorld, small_kde};
        use crate::tasks::{Suite, find};
        // A distribution over 4 bins on [-1, 1] (centres −0.75, −0.25, 0.25, 0.75): tokens of
        // even index certain of bin 2, odd ones split 30 / 70 between bins 0 and 3.
        let (bins, dim) = (4usize, 56usize);
        let probs: Vec<f32> = (0..dim).flat_map(|i| if i % 2 == 0 { [0.0, 0.0, 1.0, 0.0] } else { [0.3, 0.0, 0.0, 0.7] }).collect();
        let dist = ActionDistribution { bins, low: vec![-1.0; ACTION_DIM], high: vec![1.0; ACTION_DIM], probs };
        let mut out = vec![0.0f32; dim];
        let (mut high, mut odd) = (0usize, 0usize);
        let mut rng = Rng::new(3);
        for _ in 0..2000 {
            sample_policy(&dist, &mut rng, &mut out);
            for (i, &v) in out.iter().enumerate() {
                if i % 2 == 0 {
                    assert_eq!(v, 0.25, "a certain token drew another bin");
                } else {
                    assert!(v == -0.75 || v == 0.75, "token {i} drew {v}: a bin of probability 0");
                    odd += 1;
                    high += usize::from(v == 0.75);
                }
            }
        }
        let share = high as f64 / odd as f64;
        assert!((share - 0.7).abs() < 0.01, "bin 3 drawn {share} of the time, its probability 0.7");

        // In a search: the root's children are samples of it; the grandchildren are the residual
        // expansion's (off the bin centres); without a distribution the search refuses by name.
        let inst = find(Suite::Object, 1).unwrap().instance(2).unwrap();
        let scene = Scene::with_layout(inst.layout.clone());
        let bodies = Bodies::of(&scene);
        let proposal = vec![0.25f32; dim];
        let cfg = Config { expansion: Expansion::Policy, ..Config::RESIDUAL };
        let mut tree = Tree::with_capacity(cfg.nodes(), 8);
        let now = Present { scene: &scene, bodies: &bodies, instruction: &inst.instruction, proposal: &proposal, dist: Some(&dist) };
        search(&cfg, &small_kde(), &mut FakeWorld, &mut FakeValue, &now, &mut Rng::new(7), &mut tree).unwrap();
        let centres = [-0.75f32, -0.25, 0.25, 0.75];
        for c in tree.children_of(ROOT) {
            assert!(tree.action_of(c).iter().all(|v| centres.contains(v)), "a root child is not a sample of the distribution");
        }
        let deeper: Vec<usize> = (0..tree.len()).filter(|&i| tree.depth[i] == 2).collect();
        assert!(!deeper.is_empty());
        assert!(deeper.iter().all(|&i| tree.action_of(i).iter().any(|v| !centres.contains(v))), "below the root the residual expansion runs");
        let e = search(&cfg, &small_kde(), &mut FakeWorld, &mut FakeValue, &Present { dist: None, ..now }, &mut Rng::new(7), &mut tree).unwrap_err().to_string();
        assert!(e.contains("policy") && e.contains("distribution"), "{e}");
        assert_eq!(Expansion::parse("policy").unwrap(), Expansion::Policy);
    }

    #[test]
    fn eq4_and_eq5_on_hand_computed_cases() {
        // A node with v = 0.5 and N = 4 (its children's priors 1, 3) whose children are leaves with
        // Q = v = 0.2 and 0.8: Q = (4·0.5 + 1·0.2 + 3·0.8) / (4 + 1 + 3) = 4.6 / 8.
        assert!((backup(4.0, 0.5, &[(1.0, 0.2), (3.0, 0.8)]) - 0.575).abs() < 1e-6);
        // No visits at all: the node's own value.
        assert_eq!(backup(0.0, 0.3, &[]), 0.3);
        // UCB: Q + c √(ln N̂ / (1 + N)); ln 4 = 1.3863, with N = 1 and c = 1/√2: 0.2 + 0.5887.
        let u = ucb(0.2, 1.0, 4.0, std::f32::consts::FRAC_1_SQRT_2);
        assert!((u - (0.2 + std::f32::consts::FRAC_1_SQRT_2 * (4f32.ln() / 2.0).sqrt())).abs() < 1e-6 && (u - 0.78871).abs() < 1e-4, "{u}");
        // A less visited child wins at equal Q; c = 0 is pure exploitation.
        assert!(ucb(0.5, 0.5, 4.0, 0.7) > ucb(0.5, 3.0, 4.0, 0.7));
        assert_eq!(ucb(0.5, 0.5, 4.0, 0.0), 0.5);
        assert!(ucb(0.5, 0.5, 0.2, 0.7).is_finite());
    }

    #[test]
    fn injection_at_alpha_one_is_the_policy_and_the_gripper_votes() {
        let p: Vec<f32> = (0..56).map(|i| (i as f32 * 0.31).sin()).collect();
        let r: Vec<f32> = (0..56).map(|i| (i as f32 * 0.77).cos()).collect();
        assert_eq!(inject(1.0, &p, &r), p);
        // α = 0: the reasoner's continuous values, and its gripper's sign.
        let z = inject(0.0, &p, &r);
        for (i, (a, b)) in z.iter().zip(&r).enumerate() {
            if i % 7 == 6 {
                assert_eq!(a.signum(), b.signum(), "gripper {i}");
            } else {
                assert_eq!(a, b, "dimension {i}");
            }
        }
        let p1 = [0.2, 0.0, 0.0, 0.0, 0.0, 0.0, -0.3];
        let r1 = [0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.9];
        let a = inject(0.6, &p1, &r1);
        assert!((a[0] - 0.36).abs() < 1e-6);
        assert_eq!(a[6], -0.3, "α = 0.6 > 0.5: the policy's gripper command");
        assert_eq!(inject(0.4, &p1, &r1)[6], 0.9, "α = 0.4: the reasoner's");
        // `--gripper policy`: the policy's command whatever α, the other dimensions blended.
        let keep = Config { alpha: 0.0, gripper: Gripper::Policy, ..Config::RESIDUAL };
        let k = keep.inject(&p1, &r1);
        assert_eq!((k[0], k[6]), (0.6, -0.3));
        assert_eq!(Config { alpha: 0.4, ..Config::RESIDUAL }.inject(&p1, &r1), inject(0.4, &p1, &r1), "vote: Eq. 1 as it was");
        assert!(Gripper::parse("sometimes").unwrap_err().to_string().contains("vote or policy"));
    }

    #[test]
    fn the_same_seed_gives_the_same_tree_node_for_node() {
        let cfg = Config::RESIDUAL;
        let a = run(7, &cfg);
        assert_eq!(a, run(7, &cfg));
        assert_ne!(a.action, run(8, &cfg).action);
        // The shape Algorithm 1 gives: the root, k children, then k children of the selected one.
        assert_eq!(a.len(), cfg.nodes());
        assert_eq!(a.children_of(ROOT), 1..5);
        assert_eq!(a.path.len(), cfg.depth + 1);
        assert_eq!(a.children_of(a.path[1]), 5..9);
        assert_eq!(a.parent[5], a.path[1]);
        assert!(a.depth[5..].iter().all(|&d| d == 2));
        // Eq. 4 holds at every expanded node; the prior shares k visits; the chosen child has the
        // root's highest Q; the selected child has the highest UCB.
        for i in [ROOT, a.path[1]] {
            let kids = a.children_of(i);
            assert!((a.visits[i] - cfg.k as f32).abs() < 1e-4);
            let pairs: Vec<(f32, f32)> = kids.clone().map(|c| (a.visits[c], a.q[c])).collect();
            assert!((a.q[i] - backup(a.visits[i], a.value[i], &pairs)).abs() < 1e-6);
        }
        let best = a.children_of(ROOT).map(|c| a.q[c]).fold(f32::NEG_INFINITY, f32::max);
        assert_eq!(a.q[a.chosen.unwrap()], best);
        // The last selection (its values final: nothing is backed up after it) took the highest UCB.
        let u = |c: usize| ucb(a.q[c], a.visits[c], a.visits[a.path[1]], cfg.c);
        assert!(a.children_of(a.path[1]).all(|c| u(c) <= u(a.path[2])));
        // The fake world moved the states by the chunks.
        assert_ne!(a.state[1], a.state[0]);
        // Golden Q per node (the fake world and value; print `golden` to regenerate if the search
        // changes on purpose). The wasm tests check the same figures.
        assert_eq!(super::fake::golden_q(), "0.6004 0.5896 0.5992 0.5801 0.6077 0.5950 0.5814 0.5755 0.6048");
        assert!(a.q.iter().all(|q| (0.0..=1.0).contains(q)));
    }

    #[test]
    fn the_iterated_search_selects_from_the_root_each_time_and_backs_up_by_eq4() {
        let cfg = super::fake::iterated_config();
        let t = run(7, &cfg);
        assert_eq!(t, run(7, &cfg), "deterministic");
        let sims = cfg.sims.unwrap();
        // Every simulation went through the root; the root's children share them, one each at
        // least (the first simulation expanded the root only).
        assert_eq!(t.sims[ROOT], sims as u32);
        let kids = t.children_of(ROOT);
        assert_eq!(kids.len(), cfg.k + 1, "k candidates and the proposal's child (the gate)");
        assert_eq!(kids.clone().map(|c| t.sims[c]).sum::<u32>(), sims as u32 - 1);
        // At most one expansion per simulation, never below the maximum depth.
        assert!(t.len() <= cfg.nodes());
        assert!(t.depth.iter().all(|&d| d as usize <= cfg.depth));
        assert!((0..t.len()).filter(|&i| t.first_child[i].is_some()).all(|i| (t.depth[i] as usize) < cfg.depth));
        for i in 0..t.len() {
            // Visits are the prior plus the simulations through the node, and a node's
            // simulations are its own expansion's (1 if it has children) plus its children's.
            assert!((t.visits[i] - (t.prior[i] + t.sims[i] as f32)).abs() < 1e-6, "node {i}");
            let through: u32 = t.children_of(i).map(|c| t.sims[c]).sum();
            assert_eq!(t.sims[i], through + u32::from(t.first_child[i].is_some()), "node {i}");
            // Eq. 4 with the node's own value counted once.
            let pairs: Vec<(f32, f32)> = t.children_of(i).map(|c| (t.visits[c], t.q[c])).collect();
            assert!((t.q[i] - backup(1.0, t.value[i], &pairs)).abs() < 1e-6, "node {i}");
        }
        // More than one root child got a second level (the one-pass search gives one exactly),
        // and the last path starts at the root.
        assert!(kids.clone().filter(|&c| t.first_child[c].is_some()).count() >= 2, "{:?}", t.sims);
        assert_eq!(t.path[0], ROOT);
        let best = kids.map(|c| t.q[c]).fold(f32::NEG_INFINITY, f32::max);
        assert_eq!(t.q[t.chosen.unwrap()], best);
        // One simulation is the root's expansion alone; the one-pass tree is unchanged by the
        // new field, and its digest by the empty counts.
        let one = run(7, &Config { sims: Some(1), ..Config::RESIDUAL });
        assert_eq!((one.len(), one.sims[ROOT]), (1 + Config::RESIDUAL.k, 1));
        assert!(run(7, &Config::RESIDUAL).sims.is_empty());
        // Golden q/sims per node; the wasm tests check the same figures.
        assert_eq!(super::fake::golden_iterated(), GOLDEN_ITERATED);
        let e = Config { sims: Some(0), ..Config::RESIDUAL }.check().unwrap_err().to_string();
        assert!(e.contains("invalid sims `0`"), "{e}");
        assert!(Config { sims: Some(MAX_SIMS + 1), ..Config::RESIDUAL }.check().is_err());
    }

    /// `fake::golden_iterated()` as committed (regenerate by printing it, if the search changes on purpose).
    pub const GOLDEN_ITERATED: &str = "0.5709/10 0.5607/2 0.5569/2 0.5777/2 0.5435/1 0.5920/2 0.5425/0 0.5323/0 0.5308/0 0.5243/0 0.5788/0 0.5669/1 0.5746/0 0.5805/0 0.5541/0 0.5492/0 0.5703/0 0.5504/1 0.5689/0 0.5486/0 0.5150/1 0.5897/0 0.5948/0 0.5942/0 0.5690/0 0.5995/1 0.5590/0 0.5482/0 0.5759/0 0.5662/0 0.6034/0 0.5936/0 0.5958/0 0.6038/0 0.5397/0 0.5357/0 0.5533/0 0.5507/0 0.5147/0 0.4957/0 0.5116/0 0.4948/0";

    #[test]
    fn noise_expansion_stays_near_the_proposal_and_bad_settings_are_named() {
        let cfg = Config { expansion: Expansion::Noise, ..Config::RESIDUAL };
        let t = run(3, &cfg);
        let kde_t = run(3, &Config { expansion: Expansion::Kde, bandwidth: 1.0, ..Config::RESIDUAL });
        let dist = |tr: &Tree, c: usize| tr.action_of(c).iter().zip(tr.action_of(ROOT)).map(|(a, b)| (a - b).powi(2)).sum::<f32>();
        let noise_d: f32 = t.children_of(ROOT).map(|c| dist(&t, c)).sum();
        let kde_d: f32 = kde_t.children_of(ROOT).map(|c| dist(&kde_t, c)).sum();
        assert!(noise_d < kde_d, "noise children {noise_d} vs KDE children {kde_d}");
        for (bad, name) in [(Config { alpha: 1.5, ..Config::RESIDUAL }, "alpha"), (Config { n: 2, ..Config::RESIDUAL }, "n"), (Config { depth: 0, ..Config::RESIDUAL }, "depth")] {
            let e = bad.check().unwrap_err().to_string();
            assert!(e.contains(&format!("invalid {name}")), "{e}");
        }
    }
}
