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

impl ActionDistribution {
    /// The distribution `probs` (`[steps][ACTION_DIM][bins]`) over the bins of `bins`.
    pub fn of(bins: &crate::policy::tokens::ActionBins, probs: Vec<f32>) -> Self {
        Self { bins: bins.bins, low: bins.low.clone(), high: bins.high.clone(), probs }
    }

    /// The centre of bin `b` of dimension `d` (as [`crate::policy::tokens::ActionBins::value`]).
    pub fn centre(&self, d: usize, b: usize) -> f32 {
        let (l, h) = (self.low[d], self.high[d]);
        l + (b.min(self.bins - 1) as f32 + 0.5) * (h - l) / self.bins as f32
    }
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
///
/// With [`Execute::ensembled`] (`--ensemble K`), ACT's temporal ensembling (Zhao et al. 2023,
/// *Learning fine-grained bimanual manipulation with low-cost hardware*, §3.3): every chunk
/// predicted so far that covers a tick votes on that tick's action, the i-th oldest of them with
/// weight `exp(−K·i)` (K = 0: a plain mean; larger K: the newest prediction counts less), so
/// consecutive decisions blend into one smooth command instead of the hand hesitating between
/// them. The gripper's command is averaged too (the scene acts on its sign).
pub struct Execute {
    inner: Box<dyn Policy>,
    m: usize,
    ensemble: Option<TemporalEnsemble>,
}

/// ACT's temporal ensemble of action chunks (see [`Execute`]): the chunks still covering a tick,
/// and the weight exponent. The page's live play keeps one as [`Execute`] does.
#[derive(Debug, Clone, PartialEq)]
pub struct TemporalEnsemble {
    k: f32,
    /// (the tick a chunk was predicted at, its actions), oldest first.
    history: std::collections::VecDeque<(u32, Vec<[f32; ACTION_DIM]>)>,
}

impl TemporalEnsemble {
    /// An empty ensemble of weight exponent `k` ([`check_ensemble`]).
    pub fn new(k: f32) -> Result<Self> {
        Ok(Self { k: check_ensemble(k)?, history: Default::default() })
    }

    /// The weight exponent.
    pub fn k(&self) -> f32 {
        self.k
    }

    /// Forgets every chunk (a new episode).
    pub fn clear(&mut self) {
        self.history.clear();
    }

    /// Adds the chunk predicted at tick `t` (dropping those that end before it) and returns the
    /// `n` actions from `t` on, each the weighted mean of the kept chunks covering its tick.
    pub fn add(&mut self, t: u32, actions: Vec<[f32; ACTION_DIM]>, n: usize) -> Vec<[f32; ACTION_DIM]> {
        self.history.retain(|(start, a)| start + a.len() as u32 > t);
        let n = n.min(actions.len());
        self.history.push_back((t, actions));
        (0..n as u32)
            .map(|j| {
                let tau = t + j;
                let (mut sum, mut weights, mut i) = ([0.0f32; ACTION_DIM], 0.0f32, 0.0f32);
                for (start, actions) in &self.history {
                    let Some(a) = tau.checked_sub(*start).and_then(|o| actions.get(o as usize)) else { continue };
                    let w = crate::mathx::exp(-self.k * i);
                    i += 1.0;
                    weights += w;
                    for (s, v) in sum.iter_mut().zip(a) {
                        *s += w * v;
                    }
                }
                sum.map(|s| s / weights)
            })
            .collect()
    }
}

impl std::fmt::Debug for Execute {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Execute").field("inner", &self.inner.name()).field("m", &self.m).field("ensemble", &self.ensemble.as_ref().map(TemporalEnsemble::k)).finish()
    }
}

impl Execute {
    /// `inner`, executing at most `m` (≥ 1) actions per decision.
    pub fn new(inner: Box<dyn Policy>, m: usize) -> Result<Self> {
        if m == 0 {
            return Err(Error::invalid("--execute", 0, "must be at least 1"));
        }
        Ok(Self { inner, m, ensemble: None })
    }

    /// This execution with temporal ensembling of weight exponent `k` (0 to [`MAX_ENSEMBLE`]).
    pub fn ensembled(mut self, k: f32) -> Result<Self> {
        self.ensemble = Some(TemporalEnsemble::new(k)?);
        Ok(self)
    }
}

/// What [`Execute`] runs of chunk `c`, decided at tick `tick`: with `ensemble`, the ensemble's
/// blend of the `m` actions from `tick` on; without, the chunk's first `m` actions. The page's
/// live stack ([`super::live::LiveStack`]) executes through the same.
pub fn execute_prefix(ensemble: Option<&mut TemporalEnsemble>, m: usize, tick: u32, mut c: Chunk) -> Chunk {
    if let Some(e) = ensemble {
        // The executed actions are no one decision's: no distribution goes with them.
        return Chunk { actions: e.add(tick, c.actions, m), dist: None };
    }
    if c.actions.len() > m {
        c.actions.truncate(m);
        if let Some(d) = c.dist.as_mut() {
            d.probs.truncate(m * ACTION_DIM * d.bins);
        }
    }
    c
}

/// The largest `--ensemble` weight exponent (at 10 the newest prediction weighs e⁻¹⁰ of the oldest).
pub const MAX_ENSEMBLE: f32 = 10.0;

/// `k` if it is a temporal ensemble's weight exponent (0 to [`MAX_ENSEMBLE`]); `Err` names `--ensemble`.
pub fn check_ensemble(k: f32) -> Result<f32> {
    if !(k.is_finite() && (0.0..=MAX_ENSEMBLE).contains(&k)) {
        return Err(Error::invalid("--ensemble", k, format!("must be a number from 0 to {MAX_ENSEMBLE} (the i-th oldest prediction weighs exp(-K·i))")));
    }
    Ok(k)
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
        if let Some(e) = self.ensemble.as_mut() {
            e.clear();
        }
        self.inner.reset(instance, rng);
    }
    fn act(&mut self, obs: &Observation<'_>, scene: Option<&Scene>) -> Chunk {
        let c = self.inner.act(obs, scene);
        execute_prefix(self.ensemble.as_mut(), self.m, obs.tick, c)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observe::Proprio;

    /// A chunked policy whose action at tick τ predicted at tick t is `[τ, t, 0, …, −1]`: which
    /// prediction voted for which tick can be read off the blend.
    struct Ramp(usize);

    impl Policy for Ramp {
        fn name(&self) -> String {
            "ramp".into()
        }
        fn needs_image(&self) -> bool {
            false
        }
        fn reset(&mut self, _instance: &Instance, _rng: Rng) {}
        fn act(&mut self, obs: &Observation<'_>, _scene: Option<&Scene>) -> Chunk {
            let t = obs.tick as f32;
            Chunk { actions: (0..self.0).map(|j| [t + j as f32, t, 0.0, 0.0, 0.0, 0.0, -1.0]).collect(), dist: None }
        }
    }

    fn at(tick: u32) -> Observation<'static> {
        let proprio = Proprio { ee_pos: [0.0; 3], ee_quat: [0.0, 0.0, 0.0, 1.0], gripper_width: 0.0 };
        Observation { image: None, wrist: None, proprio, instruction: "", tick }
    }

    #[test]
    fn temporal_ensembling_averages_every_chunk_covering_a_tick_oldest_first() {
        let instance = crate::tasks::find(crate::tasks::Suite::Goal, 0).unwrap().instance(0).unwrap();
        // K = 0, one action per decision, chunks of 4: tick τ's action is the mean over the
        // decisions at τ−3 … τ that exist; its time part is τ whoever predicted it.
        let mut e = Execute::new(Box::new(Ramp(4)), 1).unwrap().ensembled(0.0).unwrap();
        e.reset(&instance, Rng::new(0));
        for tick in 0..8u32 {
            let c = e.act(&at(tick), None);
            assert_eq!(c.actions.len(), 1);
            let a = c.actions[0];
            let first = tick.saturating_sub(3);
            let mean_t = (first..=tick).map(|t| t as f32).sum::<f32>() / (tick - first + 1) as f32;
            assert_eq!(a[0], tick as f32, "tick {tick}");
            assert!((a[1] - mean_t).abs() < 1e-5, "tick {tick}: the predictions of ticks {first}..={tick} vote equally, got {}", a[1]);
            assert_eq!(a[6], -1.0);
            assert!(c.dist.is_none());
        }
        // A large K: the oldest prediction covering the tick decides.
        let mut e = Execute::new(Box::new(Ramp(4)), 2).unwrap().ensembled(MAX_ENSEMBLE).unwrap();
        e.reset(&instance, Rng::new(0));
        let _ = e.act(&at(0), None);
        let c = e.act(&at(2), None);
        assert_eq!(c.actions.len(), 2);
        assert!((c.actions[0][1] - 0.0).abs() < 1e-3 && (c.actions[1][1] - 0.0).abs() < 1e-3, "ticks 2 and 3: tick 0's prediction, {:?}", c.actions);
        // A reset forgets the last episode's chunks.
        e.reset(&instance, Rng::new(0));
        assert_eq!(e.act(&at(5), None).actions[0][1], 5.0);
        // Without ensembling, the prefix of the newest chunk, as before.
        let mut e = Execute::new(Box::new(Ramp(4)), 2).unwrap();
        let _ = e.act(&at(0), None);
        assert_eq!(e.act(&at(2), None).actions.iter().map(|a| a[1]).collect::<Vec<_>>(), [2.0, 2.0]);
    }

    #[test]
    fn a_bad_ensemble_weight_is_refused_by_name() {
        for k in [-0.1, 10.5, f32::NAN, f32::INFINITY] {
            let e = Execute::new(Box::new(Ramp(4)), 1).unwrap().ensembled(k).unwrap_err().to_string();
            assert!(e.contains("--ensemble") && e.contains("from 0 to 10"), "{e}");
        }
    }
}
