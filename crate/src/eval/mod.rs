//! The evaluation harness: a [`Policy`] (observation + instruction → action chunk) runs episodes on
//! the tasks' fixed initial states, in parallel across cores, and the results go into one JSON
//! shape close to LeRobot's `eval_info.json` ([`Report`]).
//!
//! Results do not depend on the number of threads: every episode's scene, policy and noise are
//! seeded from (eval seed, suite, task, initial state) alone, and the report lists episodes in a
//! fixed order.

pub mod episode;
pub mod failure;
pub mod live;
pub mod policy;
pub mod report;

pub use episode::{Episode, POLICY_STREAM};
pub use policy::{Chunk, Execute, Observation, Policy, make_policy};
pub use report::{EpisodeResult, Report, Settings};

use crate::rng::Rng;
use crate::scene::hash::TrajectoryHash;
use crate::scene::{Perturbation, Scene};
use crate::tasks::{self, INIT_STATES, Instance, Suite};
use crate::Result;

/// One episode to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeSpec {
    /// Suite.
    pub suite: Suite,
    /// Task index.
    pub task: usize,
    /// Initial state: 0–49 for the evaluation's, 50 and up for demonstration states.
    pub init: usize,
    /// The episode's seed (policy sampling, expert noise, action noise).
    pub seed: u64,
}

impl EpisodeSpec {
    /// The task instance the episode runs (its suite, task and initial state; an unknown one is
    /// an error naming it).
    pub fn instance(&self) -> Result<Instance> {
        tasks::find(self.suite, self.task)?.any_instance(self.init)
    }
}

/// The seed of one episode, from the evaluation seed and where the episode is.
pub fn episode_seed(seed: u64, suite: Suite, task: usize, init: usize) -> u64 {
    let mut h = TrajectoryHash::new();
    for v in [(seed & 0xFFFF_FFFF) as u32, (seed >> 32) as u32, suite as u32, task as u32, init as u32] {
        h.add_u32(v);
    }
    h.value()
}

/// Which `k` of the 50 initial states of a task an evaluation with `seed` uses: a seeded
/// permutation's first `k`, sorted. The same seed gives the same states.
pub fn choose_inits(seed: u64, suite: Suite, task: usize, k: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..INIT_STATES).collect();
    let mut rng = Rng::new(seed).split(0x1417 + (suite as u64) * 16 + task as u64);
    for i in (1..idx.len()).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        idx.swap(i, j);
    }
    let mut out: Vec<usize> = idx.into_iter().take(k.min(INIT_STATES)).collect();
    out.sort_unstable();
    out
}

/// The episodes of an evaluation: for each suite and task, `k` initial states chosen by `seed`.
pub fn plan(suites: &[Suite], tasks_filter: Option<&[usize]>, k: usize, seed: u64) -> Vec<EpisodeSpec> {
    let mut out = Vec::new();
    for &suite in suites {
        for task in 0..tasks::TASKS_PER_SUITE {
            if tasks_filter.is_some_and(|f| !f.contains(&task)) {
                continue;
            }
            for init in choose_inits(seed, suite, task, k) {
                out.push(EpisodeSpec { suite, task, init, seed: episode_seed(seed, suite, task, init) });
            }
        }
    }
    out
}

/// The same episodes as [`plan`] but on the demonstration initial states (index
/// `INIT_STATES + i` for evaluation state `i`: the states `vla-lab demos --per-task 50` records),
/// reseeded for their indices: how well a policy fits the layouts it was trained on, against
/// [`plan`]'s held-out ones.
pub fn on_demonstration_states(plan: &[EpisodeSpec], seed: u64) -> Vec<EpisodeSpec> {
    plan.iter()
        .map(|e| {
            let init = INIT_STATES + e.init;
            EpisodeSpec { init, seed: episode_seed(seed, e.suite, e.task, init), ..*e }
        })
        .collect()
}

/// What one tick of an episode looked like, for videos and the page.
#[derive(Debug)]
pub struct TickView<'a> {
    /// The scene after the tick.
    pub scene: &'a Scene,
    /// The action executed.
    pub action: [f32; 7],
    /// The policy's chain of thought, if it writes one.
    pub cot: Option<&'a str>,
    /// Whether the task's goals all hold.
    pub success: bool,
    /// The goal monitor after the tick: which goals hold (the button latched).
    pub monitor: &'a crate::tasks::Monitor,
}

/// Runs one episode of `policy` on `instance` under `perturbation` ([`Episode`], seeded with
/// [`POLICY_STREAM`]); `on_tick` sees every tick. A physics divergence ends the episode as a
/// failure with its message, not the evaluation.
pub fn run_episode(
    instance: &Instance,
    policy: &mut dyn Policy,
    perturbation: Perturbation,
    seed: u64,
    on_tick: &mut dyn FnMut(&TickView<'_>),
) -> EpisodeResult {
    let mut ep = Episode::new(instance, perturbation, seed, POLICY_STREAM, policy);
    while let Some(t) = ep.tick(policy) {
        let cot = policy.cot();
        on_tick(&TickView { scene: ep.scene(), action: t.action, cot: cot.as_deref(), success: t.success, monitor: ep.monitor() });
    }
    ep.result()
}

/// Runs `episodes` with policies from `make` on `threads` threads (natively; one in wasm).
/// Results come back in the order of `episodes` whatever the thread count. `progress` is called
/// with the number finished after each episode.
pub fn run_all(
    episodes: &[EpisodeSpec],
    make: &(dyn Fn() -> Result<Box<dyn Policy>> + Sync),
    perturbation: Perturbation,
    threads: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<EpisodeResult>> {
    Ok(run_all_observed(episodes, make, perturbation, threads, progress, &|_| ())?.into_iter().map(|(r, ())| r).collect())
}

/// What watches one episode of [`run_all_observed`] tick by tick, and what it makes of it.
pub trait Observer {
    /// What it concludes.
    type Out: Send;
    /// Takes in one tick.
    fn tick(&mut self, view: &TickView<'_>);
    /// The conclusion, once the episode has ended with `result`.
    fn finish(self, result: &EpisodeResult) -> Self::Out;
}

/// Watches nothing.
impl Observer for () {
    type Out = ();
    fn tick(&mut self, _: &TickView<'_>) {}
    fn finish(self, _: &EpisodeResult) {}
}

/// An observer or none (`None` watches nothing and concludes `None`).
impl<O: Observer> Observer for Option<O> {
    type Out = Option<O::Out>;
    fn tick(&mut self, view: &TickView<'_>) {
        if let Some(o) = self {
            o.tick(view);
        }
    }
    fn finish(self, result: &EpisodeResult) -> Option<O::Out> {
        self.map(|o| o.finish(result))
    }
}

/// [`run_all`] with an observer from `observe` on each episode (given its instance, before the
/// first tick): the same episodes and results, each with what its observer concludes. Observing
/// changes nothing in an episode (its trajectory hash included).
pub fn run_all_observed<O: Observer>(
    episodes: &[EpisodeSpec],
    make: &(dyn Fn() -> Result<Box<dyn Policy>> + Sync),
    perturbation: Perturbation,
    threads: usize,
    progress: &(dyn Fn(usize) + Sync),
    observe: &(dyn Fn(&Instance) -> O + Sync),
) -> Result<Vec<(EpisodeResult, O::Out)>> {
    // Resolve every instance first, so a bad task fails before any work.
    let instances: Vec<Instance> = episodes.iter().map(EpisodeSpec::instance).collect::<Result<_>>()?;
    crate::par::map_indexed(
        episodes.len(),
        threads,
        make,
        &|policy, i| {
            let mut o = observe(&instances[i]);
            let r = run_episode(&instances[i], policy.as_mut(), perturbation, episodes[i].seed, &mut |v| o.tick(v));
            let out = o.finish(&r);
            Ok((r, out))
        },
        progress,
    )
}
