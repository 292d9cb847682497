//! One evaluation run: the policy stack (a policy, the reasoner around it, the actions executed per
//! decision), the episodes, and the settings its report records. `vla-lab eval` and the page's
//! evaluation worker (`web::Evaluation`) both build a [`Run`] and step it through
//! [`crate::eval::run_episode`], so for the same settings they write the same report: the same
//! episodes, outcomes and trajectory hashes (tested).

use crate::eval::live::{LiveReasoner, LiveStack};
use crate::eval::{self, Episode, EpisodeResult, EpisodeSpec, Policy, Report};
use crate::policy::vla::PolicyChoice;
use crate::reasoner::{self, Parts, ReasonerPolicy};
use crate::scene::Perturbation;
use crate::tasks::{self, Instance, Suite};
use crate::{Error, Result};

/// The reasoner's settings and its three files.
pub type ReasonerStack = (reasoner::Settings, Parts);

/// What an evaluation runs: the policy, the episodes, the perturbation.
#[derive(Debug, Clone)]
pub struct Run {
    /// The policy (a reference policy or a trained decoder with its weights).
    pub choice: PolicyChoice,
    /// Actions executed per decision (trained decoders only).
    pub execute: Option<usize>,
    /// ACT's temporal ensembling of the chunks ([`eval::Execute::ensembled`]), its weight
    /// exponent; only with `execute` below the chunk ([`Run::ensemble_for`]).
    pub ensemble: Option<f32>,
    /// Suites run (the report's rows).
    pub suites: Vec<Suite>,
    /// The episodes, in report order.
    pub plan: Vec<EpisodeSpec>,
    /// Initial states per task.
    pub k: usize,
    /// Evaluation seed.
    pub seed: u64,
    /// Worker threads (results do not depend on it).
    pub threads: usize,
    /// Perturbations.
    pub perturbation: Perturbation,
    /// The slice of the episode list run (`--shard`), if any.
    pub shard: Option<eval::report::Shard>,
}

impl Run {
    /// The actions per decision of `choice` when `execute` is given (`None`: the default, the
    /// whole chunk): `Err` names `--execute` and the range. `None` for the reference policies,
    /// where giving it is an error.
    pub fn execute_for(choice: &PolicyChoice, execute: Option<usize>) -> Result<Option<usize>> {
        let Some(e) = choice.engine() else {
            return match execute {
                Some(v) => Err(Error::invalid("--execute", v, "applies to the trained decoders (hybrid, ar, ar-cot), which predict action chunks")),
                None => Ok(None),
            };
        };
        let h = e.weights().config.arch.chunk;
        let m = execute.unwrap_or(crate::policy::vla::DEFAULT_EXECUTE.min(h));
        if m == 0 || m > h {
            return Err(Error::invalid("--execute", m, format!("expected 1–{h} (actions per decision, at most the model's chunk of {h})")));
        }
        Ok(Some(m))
    }

    /// `ensemble` checked against the execution it blends (`execute`, from [`Self::execute_for`]):
    /// it needs chunks that overlap, so actions per decision below the chunk; `Err` names
    /// `--ensemble`.
    pub fn ensemble_for(choice: &PolicyChoice, execute: Option<usize>, ensemble: Option<f32>) -> Result<Option<f32>> {
        let Some(k) = ensemble else { return Ok(None) };
        let Some(e) = choice.engine() else {
            return Err(Error::invalid("--ensemble", k, "applies to the trained decoders (hybrid, ar, ar-cot), which predict action chunks"));
        };
        let h = e.weights().config.arch.chunk;
        match execute {
            Some(m) if m < h => Ok(Some(eval::policy::check_ensemble(k)?)),
            m => Err(Error::invalid(
                "--ensemble",
                k,
                format!("blends overlapping chunks, and with {} of {h} actions executed per decision none overlap: give --execute below {h} (ACT decides every tick: --execute 1)", m.unwrap_or(h)),
            )),
        }
    }

    /// A fresh policy stack, wrapped in the reasoner when `reasoner` is given (the reasoner works
    /// on whole chunks; `execute` cuts what it returns).
    pub fn make(&self, reasoner: Option<&ReasonerStack>) -> Result<Box<dyn Policy>> {
        let base = self.choice.make()?;
        let p: Box<dyn Policy> = match reasoner {
            None => base,
            Some((s, parts)) => {
                if self.choice.engine().is_none() {
                    return Err(Error::invalid("--reasoner", "on", format!("needs a trained decoder (hybrid, ar, ar-cot) proposing action chunks, not `{}`", base.name())));
                }
                Box::new(ReasonerPolicy::new(base, parts.clone(), *s)?)
            }
        };
        match (self.execute, self.ensemble) {
            (Some(m), Some(k)) => Ok(Box::new(eval::Execute::new(p, m)?.ensembled(k)?)),
            (Some(m), None) => Ok(Box::new(eval::Execute::new(p, m)?)),
            (None, _) => Ok(p),
        }
    }

    /// The settings the report of this run records (`probe`: a policy from [`Self::make`]).
    pub fn settings(&self, probe: &dyn Policy, reasoner: Option<&reasoner::Settings>) -> eval::Settings {
        let mut extra: Vec<(String, String)> = self.choice.settings();
        if self.plan.first().is_some_and(|e| e.init >= tasks::INIT_STATES) {
            extra.push(("initial_states".into(), "demonstration".into()));
        }
        if let Some(m) = self.execute {
            extra.push(("execute".into(), m.to_string()));
        }
        if let Some(k) = self.ensemble {
            extra.push(("ensemble".into(), k.to_string()));
        }
        if let Some(s) = reasoner {
            extra.extend(s.report());
        }
        eval::Settings {
            policy: probe.name(),
            privileged: probe.privileged(),
            suites: self.suites.clone(),
            episodes_per_task: self.k,
            seed: self.seed,
            perturbation: self.perturbation,
            threads: self.threads,
            version: env!("CARGO_PKG_VERSION").to_string(),
            extra: extra.into_iter().map(|(k, v)| (k, serde_json::Value::String(v))).collect(),
            shard: self.shard,
        }
    }

    /// This run's policy stack as the page's live stack ([`LiveStack`]: the same pieces in the
    /// same order as [`Self::make`]'s, so the same decisions, tested), whose decisions can be made
    /// elsewhere (on the WebGPU kernels) and injected; `None` where that path does not serve the
    /// run: a reference policy, actions decoded off the bin grid (a continuous mean), a sampling
    /// temperature (the live stack decides greedily), or a second model mixed in (`--mix`).
    pub fn live_stack(&self, reasoner: Option<&ReasonerStack>) -> Result<Option<LiveStack>> {
        let (Some(engine), Some(mode)) = (self.choice.engine(), self.choice.mode()) else { return Ok(None) };
        if !self.choice.decode().on_the_bin_grid() || self.choice.temperature() != 0.0 || self.choice.mix().next().is_some() {
            return Ok(None);
        }
        let mut stack = LiveStack::default();
        stack.load(engine.clone());
        stack.choose(engine.decoder(), mode);
        stack.set_decode(self.choice.decode());
        stack.set_execute(self.execute);
        stack.set_ensemble(match (self.execute, self.ensemble) {
            (Some(_), Some(k)) => Some(eval::policy::TemporalEnsemble::new(k)?),
            _ => None,
        });
        if let Some((s, parts)) = reasoner {
            stack.reasoner = Some(LiveReasoner::new(reasoner::Reasoner::new(parts.clone(), *s)?, true));
        }
        Ok(Some(stack))
    }

    /// The task instances of the plan, resolved before any episode runs (a bad task fails first).
    pub fn instances(&self) -> Result<Vec<Instance>> {
        self.plan.iter().map(EpisodeSpec::instance).collect()
    }
}

/// A run stepped one episode at a time on one policy stack (the page's worker: it reports
/// progress and can stop between episodes). On one thread it gives exactly what
/// [`eval::run_all`] gives on any number.
pub struct Stepper {
    run: Run,
    instances: Vec<Instance>,
    policy: Box<dyn Policy>,
    settings: eval::Settings,
    results: Vec<EpisodeResult>,
    started_ms: f64,
    reasoner: Option<ReasonerStack>,
    /// Tick-by-tick play on the live stack (see [`Stepper::go_live`]), and the episode under way.
    live: Option<(LiveStack, Option<Episode>)>,
}

impl std::fmt::Debug for Stepper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stepper").field("episodes", &self.run.plan.len()).field("done", &self.results.len()).finish()
    }
}

impl Stepper {
    /// Builds the stack and resolves every episode (errors name what is wrong, before any work).
    pub fn new(run: Run, reasoner: Option<&ReasonerStack>) -> Result<Self> {
        let instances = run.instances()?;
        let policy = run.make(reasoner)?;
        let settings = run.settings(policy.as_ref(), reasoner.map(|(s, _)| s));
        Ok(Self { run, instances, policy, settings, results: Vec::new(), started_ms: crate::clock::now_ms(), reasoner: reasoner.cloned(), live: None })
    }

    /// Plays the remaining episodes tick by tick on the run's live stack ([`Run::live_stack`]),
    /// so that each decision can be made elsewhere (the worker's WebGPU kernels) and injected:
    /// [`Self::live_begin`], then [`Self::live`] to request and inject, [`Self::live_advance`] to
    /// tick. The episodes, outcomes and hashes are [`Self::step`]'s (tested). `false`, nothing
    /// changed, where the live stack does not serve the run.
    pub fn go_live(&mut self) -> Result<bool> {
        if self.live.is_none() {
            match self.run.live_stack(self.reasoner.as_ref())? {
                Some(stack) => self.live = Some((stack, None)),
                None => return Ok(false),
            }
        }
        Ok(true)
    }

    /// Starts the next episode on the live stack unless one is under way; `false` once every
    /// episode has run (or before [`Self::go_live`]).
    pub fn live_begin(&mut self) -> bool {
        let i = self.results.len();
        let (Some(spec), Some((stack, ep))) = (self.run.plan.get(i).copied(), self.live.as_mut()) else { return false };
        if ep.is_none() {
            *ep = Some(Episode::new(&self.instances[i], self.run.perturbation, spec.seed, eval::POLICY_STREAM, stack));
        }
        true
    }

    /// The episode under way on the live stack, and the stack.
    pub fn live(&mut self) -> Option<(&mut Episode, &mut LiveStack)> {
        let (stack, ep) = self.live.as_mut()?;
        Some((ep.as_mut()?, stack))
    }

    /// Whether the episode under way waits for a decision to be made and injected (none is).
    pub fn live_needs_decision(&self) -> bool {
        matches!(&self.live, Some((stack, Some(ep))) if ep.needs_decision() && !stack.decision_waiting())
    }

    /// Ticks the episode under way (a tick whose decision was not injected decides on the CPU
    /// engine) until its next decision is due or it ends; its result when it ended.
    pub fn live_advance(&mut self) -> Option<&EpisodeResult> {
        let (stack, slot) = self.live.as_mut()?;
        let ep = slot.as_mut()?;
        while ep.tick(stack).is_some() && !ep.needs_decision() {}
        if !ep.done() {
            return None;
        }
        let r = slot.take()?.result();
        self.results.push(r);
        self.results.last()
    }

    /// Episodes in the run.
    pub fn total(&self) -> usize {
        self.run.plan.len()
    }

    /// Episodes finished.
    pub fn done(&self) -> usize {
        self.results.len()
    }

    /// The next episode of the plan, if any.
    pub fn next_spec(&self) -> Option<&EpisodeSpec> {
        self.run.plan.get(self.results.len())
    }

    /// Runs the next episode; `None` when all have run.
    pub fn step(&mut self) -> Option<&EpisodeResult> {
        let i = self.results.len();
        let spec = *self.run.plan.get(i)?;
        let r = eval::run_episode(&self.instances[i], self.policy.as_mut(), self.run.perturbation, spec.seed, &mut |_| {});
        self.results.push(r);
        self.results.last()
    }

    /// The report of the episodes run so far (all of them once [`Self::step`] returned `None`).
    pub fn report(&self) -> Report {
        Report::new(self.results.clone(), self.settings.clone(), (crate::clock::now_ms() - self.started_ms) / 1000.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expert_run(threads: usize) -> Run {
        let choice = PolicyChoice::resolve("expert", None, None, &|_| unreachable!("no weights for the expert")).unwrap();
        let suites = vec![Suite::Goal];
        Run { execute: None, ensemble: None, plan: eval::plan(&suites, Some(&[3]), 2, 5), choice, suites, k: 2, seed: 5, threads, perturbation: Perturbation::default(), shard: None }
    }

    #[test]
    fn stepping_one_episode_at_a_time_gives_the_harness_report() {
        let run = expert_run(1);
        let whole = eval::run_all(&run.plan, &|| run.make(None), run.perturbation, 2, &|_| {}).unwrap();
        let mut s = Stepper::new(run, None).unwrap();
        assert_eq!(s.total(), 2);
        while s.step().is_some() {}
        let r = s.report();
        assert_eq!(r.per_episode.len(), 2);
        for (a, b) in r.per_episode.iter().zip(&whole) {
            assert_eq!((a.init, a.seed, a.success, a.steps, &a.hash), (b.init, b.seed, b.success, b.steps, &b.hash));
        }
        assert_eq!(r.settings.policy, "expert");
        assert!(r.settings.extra.is_empty());
    }

    #[test]
    fn live_play_with_decisions_made_outside_writes_the_steppers_report() {
        // Press the button: the committed policy solves it in a few decisions (a short test in
        // debug builds).
        let choice = PolicyChoice::parse("hybrid", Some("full"), None).unwrap();
        let suites = vec![Suite::Goal];
        let plan = eval::plan(&suites, Some(&[1]), 1, 0);
        let run = |execute, ensemble| Run { choice: choice.clone(), execute, ensemble, suites: suites.clone(), plan: plan.clone(), k: 1, seed: 0, threads: 1, perturbation: Perturbation::default(), shard: None };
        let reasoner = (reasoner::Settings::default(), Parts::load(None, None, None).unwrap());
        for (execute, ensemble, r) in [(None, None, None), (Some(2), Some(0.0), Some(&reasoner))] {
            let mut cpu = Stepper::new(run(execute, ensemble), r).unwrap();
            while cpu.step().is_some() {}
            let mut live = Stepper::new(run(execute, ensemble), r).unwrap();
            assert!(live.go_live().unwrap());
            let (mut injected, mut left) = (0, 0);
            while live.live_begin() {
                loop {
                    if live.live_needs_decision() {
                        // As the worker's GPU path does: the request's inputs and stream, decided
                        // by an engine, injected; every third decision left to the stack's own
                        // CPU engine (a GPU that failed), which must change nothing either.
                        if (injected + left) % 3 == 2 {
                            left += 1;
                        } else {
                            let (ep, stack) = live.live().unwrap();
                            let (image, wrist, proprio) = ep.observe();
                            let instruction = ep.instance().instruction.clone();
                            let obs = eval::Observation { image: Some(&image), wrist: Some(&wrist), proprio, instruction: &instruction, tick: ep.steps() };
                            let engine = stack.engine().unwrap().clone();
                            let (x, mode, rng) = stack.request(&obs).unwrap();
                            let mut rng = rng.clone();
                            let d = engine.decide(&x, mode, 0.0, &mut rng, &mut |_| {}).unwrap();
                            assert!(stack.inject(d, rng, 1.0, "webgpu"));
                            assert!(!live.live_needs_decision(), "a decision waits");
                            injected += 1;
                        }
                    }
                    if live.live_advance().is_some() {
                        break;
                    }
                }
            }
            assert!(injected > 0 && left > 0);
            let outcomes = |s: &Stepper| s.report().per_episode.iter().map(|e| (e.init, e.seed, e.success, e.steps, e.hash.clone())).collect::<Vec<_>>();
            assert_eq!(outcomes(&live), outcomes(&cpu), "execute {execute:?} ensemble {ensemble:?} reasoner {}", r.is_some());
            assert_eq!(live.report().settings, cpu.report().settings);
            assert!(!live.live_begin(), "every episode has run");
        }
        // A reference policy has no live stack: it is stepped on the CPU as before.
        assert!(!Stepper::new(expert_run(1), None).unwrap().go_live().unwrap());
    }

    #[test]
    fn execute_is_refused_for_a_reference_policy_by_name() {
        let run = expert_run(1);
        let e = Run::execute_for(&run.choice, Some(4)).unwrap_err().to_string();
        assert!(e.contains("--execute") && e.contains("trained decoders"), "{e}");
        assert_eq!(Run::execute_for(&run.choice, None).unwrap(), None);
    }
}
