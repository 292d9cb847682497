//! One episode of a policy on a task, tick by tick: the engine every caller steps — the
//! evaluation ([`super::run_episode`]), `vla-lab episode` and its `--trace`, the videos, GRPO's
//! rollouts and the dataset's policy roll-ins ([`crate::dataset::record_takeover`]).
//!
//! An [`Episode`] owns the scene, the policy's two cameras, the goal monitor and the queue of the
//! current chunk's actions; the policy is lent to each [`Episode::tick`] (so a caller keeps its
//! own policy stack, and the roll-in hands the scene on to the expert afterwards). A tick is one
//! verb: the queue's next action (a new decision first when the chunk is used up), one physics
//! step, the goals checked. A physics divergence or a policy's empty chunk ends the episode as a
//! failure with its message.

use super::policy::{Observation, Policy};
use super::report::EpisodeResult;
use crate::observe::{Proprio, Renderer};
use crate::rng::Rng;
use crate::scene::{Perturbation, Scene};
use crate::tasks::{Instance, Monitor};
use std::collections::VecDeque;

/// The stream of an episode's seed that seeds its policy (and the page's expert): the same in the
/// evaluation, `vla-lab episode` and the page, so one episode is one trajectory everywhere.
pub const POLICY_STREAM: u64 = 0x9011C7;
/// The stream that seeds the policy of a dataset's takeover roll-in (kept apart from the
/// expert's [`POLICY_STREAM`], which the same episode seed also feeds).
pub const ROLLIN_STREAM: u64 = 0xDA66E5;

/// What one tick did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// The action executed.
    pub action: [f32; 7],
    /// Whether the task's goals all hold after it.
    pub success: bool,
}

/// One episode in progress.
#[derive(Debug)]
pub struct Episode {
    instance: Instance,
    scene: Scene,
    renderer: Renderer,
    wrist: Renderer,
    monitor: Monitor,
    queue: VecDeque<[f32; 7]>,
    steps: u32,
    success: bool,
    error: Option<String>,
    seed: u64,
    t0: f64,
}

impl Episode {
    /// The episode of `instance` under `perturbation` with episode seed `seed`; `policy` is reset
    /// for it with the seed's `stream` ([`POLICY_STREAM`] for an evaluation's episode).
    pub fn new(instance: &Instance, perturbation: Perturbation, seed: u64, stream: u64, policy: &mut dyn Policy) -> Self {
        let t0 = crate::clock::now_ms();
        let scene = Scene::with_perturbation(instance.layout.clone(), perturbation);
        let mut ep = Self::resume(instance, scene, Monitor::new(instance.goals.clone()), seed, stream, policy);
        ep.renderer.camera_mut().eye.y += perturbation.camera_shift;
        // Nothing is checked before the first tick.
        ep.success = false;
        ep.t0 = t0;
        ep
    }

    /// The episode of `instance` carried on from `scene` and `monitor` as they are (the page's
    /// policy taking over mid-task, after teleop or the expert), under the default perturbation:
    /// its steps count from the scene's tick, so the step limit is the task's. From the task's
    /// initial state it is [`Episode::new`]'s episode, tick for tick.
    pub fn resume(instance: &Instance, scene: Scene, monitor: Monitor, seed: u64, stream: u64, policy: &mut dyn Policy) -> Self {
        let t0 = crate::clock::now_ms();
        policy.reset(instance, Rng::new(seed).split(stream));
        let steps = u32::try_from(scene.tick()).unwrap_or(u32::MAX);
        let success = monitor.success();
        Self {
            instance: instance.clone(),
            scene,
            renderer: Renderer::new(crate::observe::DEFAULT_SIZE, crate::observe::DEFAULT_SIZE),
            wrist: Renderer::wrist(crate::observe::WRIST_SIZE),
            monitor,
            queue: VecDeque::new(),
            steps,
            success,
            error: None,
            seed,
            t0,
        }
    }

    /// Whether it has ended: the goals hold, the step limit is reached, or it failed with an error.
    pub fn done(&self) -> bool {
        self.success || self.error.is_some() || self.steps >= self.instance.max_steps
    }

    /// Whether the next tick starts with a decision (the current chunk is used up).
    pub fn needs_decision(&self) -> bool {
        !self.done() && self.queue.is_empty()
    }

    /// The two views the next decision would read, rendered now (the page's GPU path builds its
    /// request from them), and the proprioception.
    pub fn observe(&mut self) -> (crate::observe::Image, crate::observe::Image, Proprio) {
        (self.renderer.render(&self.scene), self.wrist.render(&self.scene), Proprio::of(&self.scene))
    }

    /// Drops what is left of the current chunk, so that the next tick decides afresh (the page's
    /// live controls changed the policy mid-episode).
    pub fn discard_chunk(&mut self) {
        self.queue.clear();
    }

    /// One tick with `policy`: `None` once the episode has ended (this tick included, if it ended
    /// it with an error: [`Self::error`] says why).
    pub fn tick(&mut self, policy: &mut dyn Policy) -> Option<Tick> {
        if self.done() {
            return None;
        }
        if self.queue.is_empty() {
            let image = policy.needs_image().then(|| self.renderer.render(&self.scene));
            let wrist = policy.needs_image().then(|| self.wrist.render(&self.scene));
            let obs = Observation { image: image.as_ref(), wrist: wrist.as_ref(), proprio: Proprio::of(&self.scene), instruction: &self.instance.instruction, tick: self.steps };
            let chunk = policy.act(&obs, policy.privileged().then_some(&self.scene));
            if chunk.actions.is_empty() {
                self.error = Some(format!("policy `{}` returned an empty action chunk at tick {}", policy.name(), self.steps));
                return None;
            }
            self.queue.extend(chunk.actions);
        }
        let action = self.queue.pop_front().expect("the queue is not empty");
        if let Err(e) = self.scene.step(&action) {
            self.error = Some(e.to_string());
            return None;
        }
        self.steps += 1;
        self.success = self.monitor.update(&self.scene);
        Some(Tick { action, success: self.success })
    }

    /// Ticks with `policy` until the episode ends or `ticks` more have run.
    pub fn run(&mut self, policy: &mut dyn Policy, ticks: u32, on_tick: &mut dyn FnMut(&Self, &Tick)) {
        for _ in 0..ticks {
            match self.tick(policy) {
                Some(t) => on_tick(self, &t),
                None => break,
            }
        }
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The goal monitor.
    pub fn monitor(&self) -> &Monitor {
        &self.monitor
    }

    /// The task instance.
    pub fn instance(&self) -> &Instance {
        &self.instance
    }

    /// Ticks run.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// Whether the goals held after the last tick.
    pub fn success(&self) -> bool {
        self.success
    }

    /// Why it ended early, if it did.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// The scene and the goal monitor, for whoever carries on from where the policy left them (the
    /// takeover's expert).
    pub fn into_parts(self) -> (Scene, Monitor) {
        (self.scene, self.monitor)
    }

    /// The outcome so far, as the report records it.
    pub fn result(&self) -> EpisodeResult {
        EpisodeResult {
            suite: self.instance.suite,
            task: self.instance.task,
            init: self.instance.init,
            seed: self.seed,
            success: self.success,
            steps: self.steps,
            seconds: (crate::clock::now_ms() - self.t0) / 1000.0,
            hash: format!("{:016x}", self.scene.trajectory_hash()),
            error: self.error.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::policy::{Chunk, ExpertPolicy, NoopPolicy};
    use crate::tasks::{Suite, find};

    /// A policy that gives up: an empty chunk.
    struct Mute;
    impl Policy for Mute {
        fn name(&self) -> String {
            "mute".into()
        }
        fn needs_image(&self) -> bool {
            false
        }
        fn reset(&mut self, _instance: &Instance, _rng: Rng) {}
        fn act(&mut self, _obs: &Observation<'_>, _scene: Option<&Scene>) -> Chunk {
            Chunk { actions: Vec::new(), dist: None }
        }
    }

    #[test]
    fn an_episode_ticks_to_its_end_the_same_in_pieces_and_says_why_it_stopped() {
        let inst = find(Suite::Goal, 0).unwrap().instance(2).unwrap();
        let seed = crate::eval::episode_seed(0, Suite::Goal, 0, 2);
        // The expert solves it; stepped in pieces (a roll-in, then the rest) the episode is the
        // one run_episode runs, tick for tick.
        let whole = crate::eval::run_episode(&inst, &mut ExpertPolicy::default(), Perturbation::default(), seed, &mut |_| {});
        assert!(whole.success, "{whole:?}");
        let mut expert = ExpertPolicy::default();
        let mut ep = Episode::new(&inst, Perturbation::default(), seed, POLICY_STREAM, &mut expert);
        let mut seen = 0;
        ep.run(&mut expert, 40, &mut |e, t| {
            seen += 1;
            assert_eq!(e.steps(), seen);
            assert!(!t.success);
        });
        assert_eq!((ep.steps(), ep.done()), (40, false));
        while ep.tick(&mut expert).is_some() {}
        let r = ep.result();
        assert_eq!((r.success, r.steps, &r.hash), (whole.success, whole.steps, &whole.hash));
        assert!(ep.done() && ep.tick(&mut expert).is_none(), "an ended episode does not tick");
        assert_eq!(ep.steps(), whole.steps);

        // Holding still runs out the step limit, a failure without an error.
        let mut noop = NoopPolicy;
        let mut ep = Episode::new(&inst, Perturbation::default(), seed, POLICY_STREAM, &mut noop);
        while ep.tick(&mut noop).is_some() {}
        assert_eq!((ep.steps(), ep.success(), ep.error()), (inst.max_steps, false, None));

        // An empty chunk ends it at once, named.
        let mut mute = Mute;
        let mut ep = Episode::new(&inst, Perturbation::default(), seed, POLICY_STREAM, &mut mute);
        assert!(ep.needs_decision());
        assert!(ep.tick(&mut mute).is_none());
        assert!(ep.done() && !ep.needs_decision());
        assert_eq!(ep.error(), Some("policy `mute` returned an empty action chunk at tick 0"));
        assert_eq!(ep.result().error.as_deref(), ep.error());
    }
}
