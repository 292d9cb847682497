//! The interface every controller of the arm implements, and the reference policies: the scripted
//! expert (the ceiling; it alone reads privileged state), uniform random actions and no-ops (the
//! floors). Learned policies and the reasoner plug in behind the same trait.

use crate::expert::{Expert, Mode};
use crate::observe::{Image, Proprio};
use crate::rng::Rng;
use crate::scene::{ACTION_DIM, Scene};
use crate::tasks::Instance;
use crate::{Error, Result};

/// What a policy sees at a decision: never privileged state.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// The agent-view image (`None` for policies whose [`Policy::needs_image`] is false).
    pub image: Option<&'a Image>,
    /// The wrist-camera image ([`crate::observe::WRIST_SIZE`]; `None` as for `image`).
    pub wrist: Option<&'a Image>,
    /// Proprioception.
    pub proprio: Proprio,
    /// The task's language instruction.
    pub instruction: &'a str,
    /// Control ticks since the episode started.
    pub tick: u32,
}

/// A distribution over quantised actions: for each step of the chunk and each action dimension,
/// probabilities over `bins` equal-width bins spanning `[low[d], high[d]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionDistribution {
    /// Bins per dimension.
    pub bins: usize,
    /// Lower edge of the bins, per dimension.
    pub low: Vec<f32>,
    /// Upper edge of the bins, per dimension.
    pub high: Vec<f32>,
    /// Probabilities, `[steps][ACTION_DIM][bins]` flattened.
    pub probs: Vec<f32>,
}

/// A policy's decision: the actions to execute open-loop, and where it has one, the distribution
/// they were drawn from.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Chunk {
    /// Actions, executed in order before the policy is asked again (at least one).
    pub actions: Vec<[f32; ACTION_DIM]>,
    /// The distribution over each action of the chunk, if the policy has one.
    pub dist: Option<ActionDistribution>,
}

/// A controller of the arm: observation + instruction → action chunk.
pub trait Policy: Send {
    /// The name reports carry (`expert`, `random`, `hybrid`, ...).
    fn name(&self) -> String;
    /// Whether this policy reads privileged state (only the scripted expert does); the harness
    /// hands it the scene only then, and reports say so.
    fn privileged(&self) -> bool {
        false
    }
    /// Whether [`Policy::act`] needs the rendered image (rendering is skipped otherwise).
    fn needs_image(&self) -> bool {
        true
    }
    /// Starts an episode. Non-privileged policies must read only `instance.instruction`.
    fn reset(&mut self, instance: &Instance, rng: Rng);
    /// The next chunk. `scene` is `Some` only for privileged policies.
    fn act(&mut self, obs: &Observation<'_>, scene: Option<&Scene>) -> Chunk;
    /// The chain of thought behind the last decision, if the policy writes one.
    fn cot(&self) -> Option<String> {
        None
    }
}

/// The scripted expert as a policy (nominal mode, seeded noise).
#[derive(Debug, Default)]
pub struct ExpertPolicy {
    expert: Option<Expert>,
    cot: Option<String>,
    /// The mode episodes run in.
    pub mode: Option<Mode>,
}

impl Policy for ExpertPolicy {
    fn name(&self) -> String {
        "expert".into()
    }
    fn privileged(&self) -> bool {
        true
    }
    fn needs_image(&self) -> bool {
        false
    }
    fn reset(&mut self, instance: &Instance, rng: Rng) {
        self.expert = Some(Expert::new(instance, self.mode.unwrap_or(Mode::Nominal), rng));
        self.cot = None;
    }
    fn act(&mut self, _obs: &Observation<'_>, scene: Option<&Scene>) -> Chunk {
        let (Some(e), Some(scene)) = (self.expert.as_mut(), scene) else {
            return Chunk { actions: vec![[0.0; ACTION_DIM]], dist: None };
        };
        let a = e.act(scene);
        self.cot = Some(e.cot(scene));
        Chunk { actions: vec![a], dist: None }
    }
    fn cot(&self) -> Option<String> {
        self.cot.clone()
    }
}

/// Uniform random actions in [-1, 1], gripper open or closed at random each tick (a floor).
#[derive(Debug)]
pub struct RandomPolicy {
    rng: Rng,
}

impl Policy for RandomPolicy {
    fn name(&self) -> String {
        "random".into()
    }
    fn needs_image(&self) -> bool {
        false
    }
    fn reset(&mut self, _instance: &Instance, rng: Rng) {
        self.rng = rng;
    }
    fn act(&mut self, _obs: &Observation<'_>, _scene: Option<&Scene>) -> Chunk {
        let mut a = [0.0; ACTION_DIM];
        for v in &mut a {
            *v = self.rng.range(-1.0, 1.0);
        }
        Chunk { actions: vec![a], dist: None }
    }
}

/// Zero actions: the arm holds still (the other floor).
#[derive(Debug)]
pub struct NoopPolicy;

impl Policy for NoopPolicy {
    fn name(&self) -> String {
        "noop".into()
    }
    fn needs_image(&self) -> bool {
        false
    }
    fn reset(&mut self, _instance: &Instance, _rng: Rng) {}
    fn act(&mut self, _obs: &Observation<'_>, _scene: Option<&Scene>) -> Chunk {
        Chunk { actions: vec![[0.0; ACTION_DIM]], dist: None }
    }
}

/// Receding-horizon execution (`--execute M`): runs only the first `m` actions of each chunk the
/// inner policy proposes, then asks it again from the new observation (ACT and Diffusion Policy
/// execute a prefix of every predicted chunk; closing the loop sooner corrects drift sooner, at
/// the cost of more decisions). `m` at least the chunk length is open-loop execution.
pub struct Execute {
    inner: Box<dyn Policy>,
    m: usize,
}

impl std::fmt::Debug for Execute {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Execute").field("inner", &self.inner.name()).field("m", &self.m).finish()
    }
}

impl Execute {
    /// `inner`, executing at most `m` (≥ 1) actions per decision.
    pub fn new(inner: Box<dyn Policy>, m: usize) -> Result<Self> {
        if m == 0 {
            return Err(Error::invalid("--execute", 0, "must be at least 1"));
        }
        Ok(Self { inner, m })
    }
}

impl Policy for Execute {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn privileged(&self) -> bool {
        self.inner.privileged()
    }
    fn needs_image(&self) -> bool {
        self.inner.needs_image()
    }
    fn reset(&mut self, instance: &Instance, rng: Rng) {
        self.inner.reset(instance, rng);
    }
    fn act(&mut self, obs: &Observation<'_>, scene: Option<&Scene>) -> Chunk {
        let mut c = self.inner.act(obs, scene);
        if c.actions.len() > self.m {
            c.actions.truncate(self.m);
            if let Some(d) = c.dist.as_mut() {
                d.probs.truncate(self.m * ACTION_DIM * d.bins);
            }
        }
        c
    }
    fn cot(&self) -> Option<String> {
        self.inner.cot()
    }
}

/// Policy names `--policy` accepts.
pub const POLICIES: [&str; 3] = ["expert", "random", "noop"];

/// A fresh policy by name.
pub fn make_policy(name: &str) -> Result<Box<dyn Policy>> {
    match name {
        "expert" => Ok(Box::new(ExpertPolicy::default())),
        "random" => Ok(Box::new(RandomPolicy { rng: Rng::new(0) })),
        "noop" => Ok(Box::new(NoopPolicy)),
        other => Err(Error::invalid("--policy", other, format!("expected one of: {}", POLICIES.join(", ")))),
    }
}
