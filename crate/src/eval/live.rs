//! The page's live policy stack: the trained decoders, the one that plays in its CoT mode, the
//! reasoner (when on), how action tokens become actions (`--action-decode`) and the execution
//! (`--execute`, `--ensemble`), every one of them changeable
//! between two decisions. It is a [`Policy`] that an [`super::Episode`] ticks, as `vla-lab eval`'s
//! stack is, and it decides through the same pieces in the same order ([`VlaPolicy`], the
//! reasoner's [`Schedule::around`], [`execute_prefix`]), so an episode played in the page is the
//! episode the CLI plays with the same settings, hash for hash (tested here natively, and in the
//! page by the e2e tests). A decision made on the WebGPU kernels enters through
//! [`LiveStack::inject`].

use super::policy::{Chunk, Observation, Policy, TemporalEnsemble, execute_prefix};
use crate::policy::infer::{CotMode, Decision, Engine, Inputs};
use crate::policy::layout::Decoder;
use crate::policy::vla::{ActionDecode, VlaPolicy};
use crate::reasoner::{Latency, Reasoner, Schedule};
use crate::rng::Rng;
use crate::scene::Scene;
use crate::tasks::Instance;
use std::sync::Arc;

/// The reasoner in the live stack: on or off, and when it searched.
#[derive(Debug)]
pub struct LiveReasoner {
    /// The reasoner (its settings change live).
    pub reasoner: Reasoner,
    /// Whether it searches around the policy's chunks.
    pub on: bool,
    /// When it searches, and what it last did.
    pub schedule: Schedule,
}

impl LiveReasoner {
    /// `reasoner`, on or off, with no search yet (each episode's reset seeds its schedule).
    pub fn new(reasoner: Reasoner, on: bool) -> Self {
        Self { reasoner, on, schedule: Schedule::new(&Rng::new(0)) }
    }
}

/// See the module doc.
#[derive(Debug)]
pub struct LiveStack {
    engines: Vec<Arc<Engine>>,
    decoder: Decoder,
    mode: CotMode,
    /// The playing decoder, from the first episode on.
    vla: Option<VlaPolicy>,
    instance: Option<Instance>,
    /// The reasoner, once its files are loaded.
    pub reasoner: Option<LiveReasoner>,
    decode: ActionDecode,
    execute: Option<usize>,
    ensemble: Option<TemporalEnsemble>,
    /// The injected decision's latency and where it ran, for the next act.
    injected: Option<(f64, &'static str)>,
    /// The last decision's latency, milliseconds.
    pub last_ms: f64,
    /// Decisions this episode.
    pub decisions: u64,
    /// Decisions handed over from elsewhere that were set aside and made on the CPU engine
    /// instead (mean-bin means near a bin edge: [`VlaPolicy::inject`]).
    pub redecided: u64,
    /// Where the last decision ran: `cpu` or `webgpu`.
    pub backend: &'static str,
    /// The policy's decision made ahead of its act for a search to run elsewhere
    /// ([`LiveStack::search_request`]): its tick, chunk, latency and backend.
    prepared: Option<(u32, Chunk, f64, &'static str)>,
    /// A search made elsewhere, for the act at its tick ([`LiveStack::inject_search`]).
    searched: Option<crate::reasoner::SearchResult>,
    /// Searches this episode made elsewhere and taken.
    pub searches_handed: u64,
    /// Searches handed over that were set aside and run on the CPU instead (a choice within
    /// [`crate::reasoner::SEARCH_GUARD`] of going otherwise).
    pub researched: u64,
}

impl Default for LiveStack {
    fn default() -> Self {
        Self {
            engines: Vec::new(),
            decoder: Decoder::Hybrid,
            mode: CotMode::Full,
            vla: None,
            instance: None,
            reasoner: None,
            decode: ActionDecode::Argmax,
            execute: None,
            ensemble: None,
            injected: None,
            last_ms: 0.0,
            decisions: 0,
            redecided: 0,
            backend: "cpu",
            prepared: None,
            searched: None,
            searches_handed: 0,
            researched: 0,
        }
    }
}

impl LiveStack {
    /// Adds (or replaces) the engine of its decoder.
    pub fn load(&mut self, engine: Arc<Engine>) {
        let d = engine.decoder();
        self.engines.retain(|e| e.decoder() != d);
        self.engines.push(engine);
        if self.decoder == d {
            // The playing decoder's weights changed: its next episode (or choice) rebuilds it.
            self.vla = None;
        }
    }

    /// The decoders whose weights are loaded.
    pub fn loaded(&self) -> impl Iterator<Item = Decoder> + '_ {
        self.engines.iter().map(|e| e.decoder())
    }

    /// The engine of the chosen decoder, if its weights are loaded.
    pub fn engine(&self) -> Option<&Arc<Engine>> {
        self.engines.iter().find(|e| e.decoder() == self.decoder)
    }

    /// The chosen decoder.
    pub fn decoder(&self) -> Decoder {
        self.decoder
    }

    /// The chosen CoT mode.
    pub fn mode(&self) -> CotMode {
        self.mode
    }

    /// Chooses decoder `d` (its weights must be loaded: `false` otherwise, nothing changed) in
    /// CoT mode `mode`. Mid-episode the new decoder carries on the episode's stream, the ensemble
    /// forgets the old chunks and a decision waiting from [`LiveStack::inject`] is dropped; the
    /// caller drops the rest of the current chunk.
    pub fn choose(&mut self, d: Decoder, mode: CotMode) -> bool {
        let Some(engine) = self.engines.iter().find(|e| e.decoder() == d).cloned() else { return false };
        // Before the first episode there is no decoder to swap: `reset` builds the chosen one.
        if let (true, Some(old), Some(inst)) = (self.decoder != d, &self.vla, &self.instance) {
            let mut vla = VlaPolicy::new(engine, mode);
            vla.decode = self.decode;
            vla.reset(inst, old.rng().clone());
            self.vla = Some(vla);
        }
        self.decoder = d;
        self.mode = mode;
        if let Some(v) = self.vla.as_mut() {
            v.mode = mode;
            // A decision made under the old choice is not this one's.
            v.discard_injected();
        }
        self.injected = None;
        self.searched = None;
        if let Some(e) = self.ensemble.as_mut() {
            e.clear();
        }
        true
    }

    /// How the action tokens become actions.
    pub fn decode(&self) -> ActionDecode {
        self.decode
    }

    /// Sets how the action tokens become actions, from the next decision on (the chunk under
    /// way keeps the actions it was decoded into).
    pub fn set_decode(&mut self, d: ActionDecode) {
        self.decode = d;
        if let Some(v) = self.vla.as_mut() {
            v.decode = d;
        }
    }

    /// Actions executed per decision (`None`: the whole chunk).
    pub fn execute(&self) -> Option<usize> {
        self.execute
    }

    /// Sets the actions executed per decision (checked by the caller against the chunk).
    pub fn set_execute(&mut self, m: Option<usize>) {
        self.execute = m;
    }

    /// The temporal ensemble, if on.
    pub fn ensemble(&self) -> Option<&TemporalEnsemble> {
        self.ensemble.as_ref()
    }

    /// Sets temporal ensembling (it applies where fewer actions than the chunk run per decision).
    pub fn set_ensemble(&mut self, e: Option<TemporalEnsemble>) {
        self.ensemble = e;
    }

    /// The chain of thought of the last decision.
    pub fn last_cot(&self) -> Option<String> {
        self.vla.as_ref().and_then(|v| v.cot())
    }

    /// What the next decision reads from `obs`, and the stream it draws from (see
    /// [`VlaPolicy::inputs`]); `None` before an episode or without an image.
    pub fn request<'a>(&'a self, obs: &Observation<'a>) -> Option<(Inputs<'a>, CotMode, &'a Rng)> {
        let (x, rng) = self.vla.as_ref()?.inputs(obs)?;
        Some((x, self.mode, rng))
    }

    /// The search due at this decision (`obs`, in `scene`), copied out to run elsewhere (the
    /// page's WebGPU leaves: [`crate::reasoner::search_elsewhere`]); `None` when the reasoner is
    /// off, no search is due, one already waits, or the settings have no learned leaves. The
    /// policy's decision is made now (or the injected one taken) and kept for the act at this
    /// tick, which runs [`LiveStack::inject_search`]'s result, or searches on the CPU.
    pub fn search_request(&mut self, obs: &Observation<'_>, scene: &Scene) -> Option<crate::reasoner::SearchRequest> {
        if !self.search_due(obs.tick) || self.instance.is_none() {
            return None;
        }
        if self.prepared.as_ref().is_none_or(|p| p.0 != obs.tick) {
            let decided = self.decide_policy(obs)?;
            self.prepared = Some((obs.tick, decided.0, decided.1, decided.2));
        }
        let (chunk, instance, r) = (&self.prepared.as_ref()?.1, self.instance.as_ref()?, self.reasoner.as_ref()?);
        r.schedule.request(&r.reasoner, scene, instance, u64::from(obs.tick), chunk)
    }

    /// Whether a decision at `tick` has a search to run elsewhere ([`LiveStack::search_request`]
    /// makes it): the reasoner on, a search due, none waiting, settings with learned leaves.
    pub fn search_due(&self, tick: u32) -> bool {
        self.reasoner.as_ref().is_some_and(|r| r.on && r.schedule.due(&r.reasoner, u64::from(tick)) && r.reasoner.settings().has_learned_leaves()) && self.searched.is_none()
    }

    /// Hands the act at its tick a search made elsewhere on [`LiveStack::search_request`]'s
    /// copy; `false` (nothing changed) when no decision waits for it at that tick or one already
    /// waits. The act still sets it aside (and searches on the CPU) where it does not fit the
    /// schedule, or a choice came within [`crate::reasoner::SEARCH_GUARD`] of going otherwise.
    pub fn inject_search(&mut self, result: crate::reasoner::SearchResult) -> bool {
        if self.searched.is_some() || self.prepared.as_ref().is_none_or(|p| u64::from(p.0) != result.tick) {
            return false;
        }
        self.searched = Some(result);
        true
    }

    /// Whether a search handed over by [`LiveStack::inject_search`] waits for the next act.
    pub fn search_waiting(&self) -> bool {
        self.searched.is_some()
    }

    /// The playing decoder's decision at `obs`: its chunk, the milliseconds it took and where
    /// it ran (an injected decision's, or the CPU engine's).
    fn decide_policy(&mut self, obs: &Observation<'_>) -> Option<(Chunk, f64, &'static str)> {
        let vla = self.vla.as_mut()?;
        let t0 = crate::clock::now_ms();
        let chunk = vla.act(obs, None);
        // An injected decision the policy set aside (a mean-bin mean near a bin edge) was
        // decided here, on the CPU engine, in the time just measured.
        let handed = self.injected.take().filter(|_| !vla.redecided_last());
        self.redecided += u64::from(vla.redecided_last());
        let (ms, backend) = handed.unwrap_or((crate::clock::now_ms() - t0, "cpu"));
        self.decisions += 1;
        Some((chunk, ms, backend))
    }

    /// Whether a decision waits for the next act, handed over by [`LiveStack::inject`] or made
    /// ahead for a search by [`LiveStack::search_request`] (the episode then needs no other).
    pub fn decision_waiting(&self) -> bool {
        self.injected.is_some() || self.prepared.is_some()
    }

    /// Whether a decision made elsewhere can be this stack's own: only while actions are decoded
    /// onto the bin grid (argmax, mean-bin), which absorbs the rounding by which the WebGPU
    /// kernels' logits differ from the CPU engine's (a continuous mean would not: those
    /// decisions are the CPU engine's).
    pub fn takes_decisions(&self) -> bool {
        self.decode.on_the_bin_grid()
    }

    /// Hands the next act the decision `d` made elsewhere on [`LiveStack::request`]'s inputs (the
    /// stream left as `rng`), in `ms` milliseconds on `backend`; `false` (nothing changed) when
    /// no episode is under way or the stack takes no decisions from elsewhere
    /// ([`LiveStack::takes_decisions`]).
    pub fn inject(&mut self, d: Decision, rng: Rng, ms: f64, backend: &'static str) -> bool {
        if !self.takes_decisions() {
            return false;
        }
        let Some(v) = self.vla.as_mut() else { return false };
        v.inject(d, rng);
        self.injected = Some((ms, backend));
        true
    }
}

impl Policy for LiveStack {
    fn name(&self) -> String {
        let base = self.vla.as_ref().map_or_else(|| self.decoder.name().to_string(), Policy::name);
        if self.reasoner.as_ref().is_some_and(|r| r.on) { format!("{base}+reasoner") } else { base }
    }
    fn privileged(&self) -> bool {
        // The search's root is the simulator's state, as in `ReasonerPolicy`.
        self.reasoner.as_ref().is_some_and(|r| r.on)
    }
    fn reset(&mut self, instance: &Instance, rng: Rng) {
        self.instance = Some(instance.clone());
        self.vla = self.engine().map(|e| {
            let mut v = VlaPolicy::new(e.clone(), self.mode);
            v.decode = self.decode;
            v.reset(instance, rng.clone());
            v
        });
        if let Some(r) = self.reasoner.as_mut() {
            r.schedule = Schedule::new(&rng);
            // A file without task ids serves `kde_scope: "all"` only; a task-scoped search says so.
            r.schedule.error = r.reasoner.set_instance(instance).err().map(|e| e.to_string());
        }
        if let Some(e) = self.ensemble.as_mut() {
            e.clear();
        }
        self.injected = None;
        self.prepared = None;
        self.searched = None;
        self.decisions = 0;
        self.redecided = 0;
        self.searches_handed = 0;
        self.researched = 0;
    }
    fn act(&mut self, obs: &Observation<'_>, scene: Option<&Scene>) -> Chunk {
        // The decision made ahead for a search elsewhere, if it is this tick's.
        let decided = match self.prepared.take().filter(|p| p.0 == obs.tick) {
            Some((_, chunk, ms, backend)) => Some((chunk, ms, backend)),
            None => self.decide_policy(obs),
        };
        let Some((mut chunk, ms, backend)) = decided else { return Chunk::default() };
        self.last_ms = ms;
        self.backend = backend;
        let searched = self.searched.take();
        if let Some(r) = self.reasoner.as_mut() {
            if r.on {
                let tick = u64::from(obs.tick);
                let handed = searched.is_some();
                if searched.is_some_and(|s| r.schedule.take(&mut r.reasoner, s, tick, &mut chunk, ms)) {
                    self.searches_handed += 1;
                } else {
                    // A search set aside is made here, as the CLI makes it.
                    self.researched += u64::from(handed);
                    r.schedule.around(&mut r.reasoner, scene, obs.instruction, tick, &mut chunk, ms);
                }
            } else {
                r.schedule.latency = Latency { policy_ms: ms, search: Default::default() };
            }
        }
        match self.execute {
            Some(m) => execute_prefix(self.ensemble.as_mut(), m, obs.tick, chunk),
            None => chunk,
        }
    }
    fn cot(&self) -> Option<String> {
        self.last_cot()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{Episode, POLICY_STREAM, episode_seed};
    use crate::policy::vla::PolicyChoice;
    use crate::run::Run;
    use crate::scene::Perturbation;
    use crate::tasks::{Monitor, Suite, find};

    fn engine() -> Arc<Engine> {
        let w = crate::policy::vla::load_weights(Decoder::Hybrid, None).unwrap();
        Arc::new(Engine::new(w))
    }

    /// The CLI's run of `choice` with these execution settings, as `vla-lab eval` builds it.
    fn cli_run(choice: PolicyChoice, execute: Option<usize>, ensemble: Option<f32>) -> Run {
        Run { choice, execute, ensemble, suites: vec![Suite::Goal], plan: Vec::new(), k: 1, seed: 0, threads: 1, perturbation: Perturbation::default(), shard: None }
    }

    /// The CLI's stack for the same settings, as `vla-lab eval` builds it.
    fn cli_stack(mode: CotMode, execute: Option<usize>, ensemble: Option<f32>, reasoner: Option<&crate::run::ReasonerStack>) -> Box<dyn Policy> {
        cli_run(PolicyChoice::parse("hybrid", Some(mode.name()), None).unwrap(), execute, ensemble).make(reasoner).unwrap()
    }

    fn play(inst: &Instance, seed: u64, p: &mut dyn Policy, ticks: u32) -> (u32, String) {
        let mut ep = Episode::new(inst, Perturbation::default(), seed, POLICY_STREAM, p);
        ep.run(p, ticks, &mut |_, _| {});
        (ep.steps(), ep.result().hash)
    }

    /// Plays `ticks` of `inst` on `live` with every decision made outside the stack, as the GPU
    /// path makes them (the request's inputs and stream, decided by `e`, injected as `webgpu`'s
    /// in 1.5 ms), each first passed through `alter`: the steps and hash, and the decisions
    /// injected.
    fn play_injected(e: &Engine, live: &mut LiveStack, inst: &Instance, seed: u64, ticks: u32, mut alter: impl FnMut(&mut Decision, &mut Rng)) -> ((u32, String), u64) {
        let mut ep = Episode::new(inst, Perturbation::default(), seed, POLICY_STREAM, live);
        let mut injected = 0;
        while ep.steps() < ticks {
            if ep.needs_decision() {
                let (image, wrist, proprio) = ep.observe();
                let obs = Observation { image: Some(&image), wrist: Some(&wrist), proprio, instruction: &inst.instruction, tick: ep.steps() };
                let (x, m, rng) = live.request(&obs).unwrap();
                let mut rng = rng.clone();
                let mut d = e.decide(&x, m, 0.0, &mut rng, &mut |_| {}).unwrap();
                alter(&mut d, &mut rng);
                assert!(live.inject(d, rng, 1.5, "webgpu"));
                assert!(live.decision_waiting());
                injected += 1;
            }
            ep.tick(live).unwrap();
            assert!(!live.decision_waiting(), "the tick took the injected decision");
        }
        ((ep.steps(), ep.result().hash), injected)
    }

    #[test]
    fn the_live_stack_plays_the_clis_episode_and_a_decision_made_elsewhere_changes_nothing() {
        let e = engine();
        let inst = find(Suite::Goal, 2).unwrap().instance(21).unwrap();
        let seed = episode_seed(0, Suite::Goal, 2, 21);
        for (mode, execute, ensemble) in [(CotMode::Full, None, None), (CotMode::Random, Some(4), None), (CotMode::Mask, Some(2), Some(0.0))] {
            let mut live = LiveStack::default();
            live.load(e.clone());
            assert!(live.choose(Decoder::Hybrid, mode));
            live.set_execute(execute);
            live.set_ensemble(ensemble.map(|k| TemporalEnsemble::new(k).unwrap()));
            let ticks = 40;
            let cli = play(&inst, seed, cli_stack(mode, execute, ensemble, None).as_mut(), ticks);
            assert_eq!(play(&inst, seed, &mut live, ticks), cli, "{mode:?} {execute:?} {ensemble:?}");

            // Every decision made outside the stack (as the GPU path does: the request's inputs
            // and stream, decided by an engine, injected) gives the same episode.
            let mut live2 = LiveStack::default();
            live2.load(e.clone());
            live2.choose(Decoder::Hybrid, mode);
            live2.set_execute(execute);
            live2.set_ensemble(ensemble.map(|k| TemporalEnsemble::new(k).unwrap()));
            let (played, injected) = play_injected(&e, &mut live2, &inst, seed, ticks, |_, _| {});
            assert!(injected > 0 && live2.backend == "webgpu" && live2.last_ms == 1.5);
            assert_eq!(played, cli, "injected {mode:?}");
        }
    }

    #[test]
    fn the_live_stack_decodes_the_mean_as_the_clis_action_decode_mean_and_switches_at_a_decision() {
        let e = engine();
        let inst = find(Suite::Goal, 2).unwrap().instance(21).unwrap();
        let seed = episode_seed(0, Suite::Goal, 2, 21);
        let ticks = 40;
        let run = cli_run(PolicyChoice::parse("hybrid", Some("full"), None).unwrap().with_decode(ActionDecode::Mean).unwrap(), Some(4), None);
        let cli = play(&inst, seed, run.make(None).unwrap().as_mut(), ticks);
        let argmax = play(&inst, seed, cli_stack(CotMode::Full, Some(4), None, None).as_mut(), ticks);
        assert_ne!(cli, argmax, "mean decoding moves the arm elsewhere than argmax does");
        let mut live = LiveStack::default();
        live.load(e.clone());
        live.set_execute(Some(4));
        live.set_decode(ActionDecode::Mean);
        assert_eq!(play(&inst, seed, &mut live, ticks), cli);
        assert_eq!(live.decode(), ActionDecode::Mean);

        // Switched mid-episode: the actions of the chunk under way stand, the next decision is
        // decoded the new way (so from there the argmax episode's actions, not its state).
        let mut live = LiveStack::default();
        live.load(e);
        live.set_execute(Some(4));
        let mut ep = Episode::new(&inst, Perturbation::default(), seed, POLICY_STREAM, &mut live);
        let first = ep.tick(&mut live).unwrap().action;
        live.set_decode(ActionDecode::Mean);
        let mut rest = Vec::new();
        for _ in 1..5 {
            rest.push(ep.tick(&mut live).unwrap().action);
        }
        let mut plain = LiveStack::default();
        plain.load(engine());
        plain.set_execute(Some(4));
        let mut ep2 = Episode::new(&inst, Perturbation::default(), seed, POLICY_STREAM, &mut plain);
        let same: Vec<_> = (0..5).map(|_| ep2.tick(&mut plain).unwrap().action).collect();
        assert_eq!((first, &rest[..3]), (same[0], &same[1..4]), "the chunk under way keeps its argmax actions");
        assert_ne!(rest[3], same[4], "the next decision is the mean");
    }

    #[test]
    fn mean_bin_decisions_made_elsewhere_play_the_clis_mean_bin_episode_those_near_a_bin_edge_are_redecided_and_a_mean_takes_none() {
        let e = engine();
        let inst = find(Suite::Goal, 2).unwrap().instance(21).unwrap();
        let seed = episode_seed(0, Suite::Goal, 2, 21);
        let ticks = 40;
        let with = |d| cli_run(PolicyChoice::parse("hybrid", Some("full"), None).unwrap().with_decode(d).unwrap(), Some(4), None);
        let cli = play(&inst, seed, with(ActionDecode::MeanBin).make(None).unwrap().as_mut(), ticks);
        for other in [ActionDecode::Argmax, ActionDecode::Mean] {
            assert_ne!(cli, play(&inst, seed, with(other).make(None).unwrap().as_mut(), ticks), "mean-bin plays {other:?}'s episode");
        }
        // The CLI's run serves the live path (the worker's GPU evaluations) with its decoding;
        // every decision made outside the stack, its probabilities moved in the last bits as
        // another device's kernels move them, gives the CLI's episode.
        let mut live = with(ActionDecode::MeanBin).live_stack(None).unwrap().expect("a mean-bin run is the live path's");
        assert_eq!(live.decode(), ActionDecode::MeanBin);
        assert!(live.takes_decisions());
        let (played, injected) = play_injected(&e, &mut live, &inst, seed, ticks, |d, _| {
            for (i, p) in d.probs.iter_mut().enumerate() {
                *p *= 1.0 + if i % 2 == 0 { 1e-6 } else { -1e-6 };
            }
        });
        assert!(injected > 0);
        assert_eq!(played, cli);
        // (Of the 10 decisions here, 1 had a mean within the guard of an edge: decided again.)
        assert!(live.redecided < injected, "{} of {injected} set aside", live.redecided);
        // A decision whose every mean lies on a bin edge (each token's probability split evenly
        // over two neighbouring bins: garbage, but one whose bins the kernels' last bits would
        // decide) is set aside and made on the CPU engine: the CLI's episode again.
        let mut live = with(ActionDecode::MeanBin).live_stack(None).unwrap().unwrap();
        let cfg = &e.weights().config;
        let (played, handed) = play_injected(&e, &mut live, &inst, seed, ticks, |d, rng| {
            for t in d.probs.chunks_exact_mut(cfg.arch.bins) {
                t.fill(0.0);
                t[100] = 0.5;
                t[101] = 0.5;
            }
            assert!(crate::policy::vla::near_bin_edge(&cfg.action_bins, &d.probs, crate::policy::vla::MEAN_BIN_GUARD));
            *rng = Rng::new(99);
        });
        assert_eq!(live.redecided, handed);
        assert_eq!(live.backend, "cpu", "a decision set aside is the CPU engine's");
        assert_eq!(played, cli, "the set-aside decisions are the CPU's own");
        // A continuous mean's decisions are the CPU engine's: none is taken from elsewhere.
        assert!(with(ActionDecode::Mean).live_stack(None).unwrap().is_none());
        let mut mean = LiveStack::default();
        mean.load(e.clone());
        mean.set_decode(ActionDecode::Mean);
        assert!(!mean.takes_decisions());
        let d = crate::policy::infer::Decision { cot: vec![], bins: vec![], probs: vec![] };
        assert!(!mean.inject(d, Rng::new(0), 1.0, "webgpu"));
    }

    #[test]
    fn a_sampled_episode_is_reproducible_and_not_the_greedy_one_and_the_live_path_declines_it() {
        let inst = find(Suite::Goal, 2).unwrap().instance(21).unwrap();
        let seed = episode_seed(0, Suite::Goal, 2, 21);
        let run = |t: f32| cli_run(PolicyChoice::parse("hybrid", Some("full"), None).unwrap().with_temperature(t).unwrap(), None, None);
        let sampled = play(&inst, seed, run(1.0).make(None).unwrap().as_mut(), 24);
        assert_eq!(play(&inst, seed, run(1.0).make(None).unwrap().as_mut(), 24), sampled, "the episode's stream seeds the samples");
        assert_ne!(play(&inst, seed, run(0.0).make(None).unwrap().as_mut(), 24), sampled);
        assert!(run(1.0).choice.settings().contains(&("temperature".into(), "1".into())));
        assert!(!run(0.0).choice.settings().iter().any(|(k, _)| k == "temperature"), "greedy reports keep their settings");
        assert!(run(1.0).live_stack(None).unwrap().is_none(), "the live stack decides greedily");
        let e = PolicyChoice::parse("hybrid", None, None).unwrap().with_temperature(-1.0).unwrap_err().to_string();
        assert!(e.contains("--temperature") && e.contains("from 0"), "{e}");
        let e = PolicyChoice::parse("expert", None, None).unwrap().with_temperature(1.0).unwrap_err().to_string();
        assert!(e.contains("applies to a trained decoder"), "{e}");
    }

    #[test]
    fn a_model_mixed_with_itself_plays_its_own_episode_another_plays_another_and_the_live_path_declines_it() {
        use crate::policy::vla::asset_path;
        let inst = find(Suite::Goal, 2).unwrap().instance(21).unwrap();
        let seed = episode_seed(0, Suite::Goal, 2, 21);
        let own = asset_path("assets/policy/hybrid/weights.bin").display().to_string();
        let other = asset_path("assets/policy/hybrid-wide-16ep-ct4s/weights.bin").display().to_string();
        let base = || PolicyChoice::parse("hybrid", Some("full"), None).unwrap();
        let alone = play(&inst, seed, cli_run(base(), None, None).make(None).unwrap().as_mut(), 48);
        let mixed = |path: &str| cli_run(base().with_mix(path).unwrap(), None, None);
        // The mean of a distribution with itself is itself: the argmax episode, hash for hash.
        assert_eq!(play(&inst, seed, mixed(&own).make(None).unwrap().as_mut(), 48), alone);
        assert_ne!(play(&inst, seed, mixed(&other).make(None).unwrap().as_mut(), 48), alone, "a second training moves the actions");
        assert!(mixed(&other).choice.settings().contains(&("mix".into(), other.clone())));
        assert!(mixed(&other).live_stack(None).unwrap().is_none(), "the live stack decides one model's argmax");
        let e = base().with_mix(&other).unwrap().with_temperature(1.0).unwrap_err().to_string();
        assert!(e.contains("--temperature") && e.contains("--mix"), "{e}");
        let e = PolicyChoice::parse("expert", None, None).unwrap().with_mix(&other).unwrap_err().to_string();
        assert!(e.contains("--mix") && e.contains("trained decoder"), "{e}");
        let ar = asset_path("assets/policy/ar/weights.bin").display().to_string();
        let e = base().with_mix(&ar).unwrap_err().to_string();
        assert!(e.contains("differ from the policy's"), "{e}");
        assert!(base().with_mix("/nonexistent/w.bin").unwrap_err().to_string().contains("/nonexistent/w.bin"));
    }

    #[test]
    fn the_live_stack_with_the_reasoner_on_searches_as_the_clis_reasoner_policy() {
        use crate::reasoner::{Parts, Settings};
        let e = engine();
        let inst = find(Suite::Goal, 2).unwrap().instance(21).unwrap();
        let seed = episode_seed(0, Suite::Goal, 2, 21);
        let parts = Parts::load(None, None, None).unwrap();
        let cli = play(&inst, seed, cli_stack(CotMode::Full, None, None, Some(&(Settings::default(), parts.clone()))).as_mut(), 17);
        let mut live = LiveStack::default();
        live.load(e);
        live.reasoner = Some(LiveReasoner::new(Reasoner::new(parts, Settings::default()).unwrap(), true));
        assert_eq!(play(&inst, seed, &mut live, 17), cli);
        let r = live.reasoner.as_ref().unwrap();
        assert!(r.schedule.searches >= 1 && r.schedule.error.is_none(), "{:?}", r.schedule);
        assert_eq!(live.name(), "hybrid-full+reasoner");
    }

    /// The reasoner's MLPs on the CPU with every output moved by ±`by` of itself, as the WebGPU
    /// kernels' rounding moves them (about 2e-6: the browser test prints it).
    struct Nudged {
        cpu: crate::reasoner::search::ModelsOnCpu,
        by: f32,
    }
    impl crate::reasoner::search::Heads for Nudged {
        async fn forward(&mut self, net: crate::reasoner::search::Net, x: &[f32], n: usize) -> crate::Result<Vec<f32>> {
            let mut y = self.cpu.forward(net, x, n).await?;
            for (i, v) in y.iter_mut().enumerate() {
                *v *= 1.0 + if i % 2 == 0 { self.by } else { -self.by };
            }
            Ok(y)
        }
    }

    /// Plays `ticks` of `inst` on `live` with every search made elsewhere: a second reasoner
    /// over `parts` with its leaves on `heads`, each result passed through `alter` and handed to
    /// the stack; returns the tick count and hash, and the searches handed over.
    /// With `decider`, every policy decision is made elsewhere too, first, as the page's GPU
    /// path makes it.
    #[allow(clippy::too_many_arguments)]
    fn play_searched_elsewhere(live: &mut LiveStack, parts: &crate::reasoner::Parts, inst: &Instance, seed: u64, ticks: u32, decider: Option<&Engine>, heads: &mut Nudged, mut alter: impl FnMut(&mut crate::reasoner::SearchResult)) -> ((u32, String), u64) {
        use crate::reasoner::{Settings, search_elsewhere};
        let mut other = Reasoner::new(parts.clone(), Settings::default()).unwrap();
        let mut scratch = None;
        let mut ep = Episode::new(inst, Perturbation::default(), seed, POLICY_STREAM, live);
        let mut handed = 0;
        while ep.steps() < ticks {
            if ep.needs_decision() {
                let (image, wrist, proprio) = ep.observe();
                let obs = Observation { image: Some(&image), wrist: Some(&wrist), proprio, instruction: &inst.instruction, tick: ep.steps() };
                if let Some(e) = decider {
                    let (x, m, rng) = live.request(&obs).unwrap();
                    let mut rng = rng.clone();
                    let d = e.decide(&x, m, 0.0, &mut rng, &mut |_| {}).unwrap();
                    assert!(live.inject(d, rng, 1.5, "webgpu"));
                }
                let due = live.search_due(obs.tick);
                let req = live.search_request(&obs, ep.scene());
                assert_eq!(due, req.is_some(), "search_due says whether search_request makes one");
                if let Some(req) = req {
                    // The decision made ahead waits for the act: the page asks the GPU for no other.
                    assert!(live.decision_waiting());
                    let mut res = crate::par::ready(search_elsewhere(&mut other, &mut scratch, heads, &req)).unwrap();
                    alter(&mut res);
                    assert!(live.inject_search(res));
                    assert!(live.search_waiting());
                    handed += 1;
                }
            }
            ep.tick(live).unwrap();
            assert!(!live.search_waiting(), "the tick took the search handed over");
        }
        ((ep.steps(), ep.result().hash), handed)
    }

    #[test]
    fn searches_made_elsewhere_play_the_clis_reasoner_episode_and_those_near_a_tie_are_searched_again() {
        use crate::reasoner::{Parts, SEARCH_GUARD, Settings};
        let e = engine();
        let inst = find(Suite::Goal, 2).unwrap().instance(21).unwrap();
        let seed = episode_seed(0, Suite::Goal, 2, 21);
        let parts = Parts::load(None, None, None).unwrap();
        let ticks = 40;
        let cli = play(&inst, seed, cli_stack(CotMode::Full, None, None, Some(&(Settings::default(), parts.clone()))).as_mut(), ticks);
        let fresh = || {
            let mut live = LiveStack::default();
            live.load(e.clone());
            live.reasoner = Some(LiveReasoner::new(Reasoner::new(parts.clone(), Settings::default()).unwrap(), true));
            live
        };
        let cpu = || crate::reasoner::search::ModelsOnCpu { world: parts.world.clone(), value: parts.value.clone() };

        // Leaves that round as the kernels do: every search is taken, and the episode is the CLI's.
        let mut live = fresh();
        let mut margins = Vec::new();
        let (got, handed) = play_searched_elsewhere(&mut live, &parts, &inst, seed, ticks, None, &mut Nudged { cpu: cpu(), by: 1e-6 }, |r| margins.push(r.tree.margin));
        assert_eq!(got, cli);
        // The policy's decisions made elsewhere too, first (the page's order): the same episode.
        let mut live2 = fresh();
        assert_eq!(play_searched_elsewhere(&mut live2, &parts, &inst, seed, ticks, Some(&e), &mut Nudged { cpu: cpu(), by: 1e-6 }, |_| {}), (cli.clone(), handed));
        assert_eq!(live2.backend, "webgpu");
        assert_eq!(handed, 5, "a search at each of the 5 decisions of 40 ticks");
        assert_eq!((live.searches_handed, live.researched), (handed - live.researched, margins.iter().filter(|&&m| m < SEARCH_GUARD).count() as u64), "{margins:?}");
        // Both happen in this episode: the search's choices among samples of the policy's own
        // distribution are often close (leads of 2e-6 to 5e-4 here).
        assert!(live.searches_handed >= 1 && live.researched >= 1, "{margins:?}");
        let r = live.reasoner.as_ref().unwrap();
        assert_eq!((r.schedule.searches, r.schedule.error.as_deref()), (5, None));

        // A result whose choice came within the guard of another is set aside, however wrong it
        // is (here its executed chunk is replaced by zeros): the CPU searches, the CLI's episode.
        let mut live = fresh();
        let (got, handed) = play_searched_elsewhere(&mut live, &parts, &inst, seed, ticks, None, &mut Nudged { cpu: cpu(), by: 1e-6 }, |r| {
            r.tree.margin = SEARCH_GUARD / 2.0;
            r.action.iter_mut().for_each(|a| *a = 0.0);
        });
        assert_eq!(got, cli);
        assert_eq!((live.searches_handed, live.researched), (0, handed));
        // Taken, the zeros would have run: the guard is what kept the episode.
        let mut live = fresh();
        let (got, _) = play_searched_elsewhere(&mut live, &parts, &inst, seed, ticks, None, &mut Nudged { cpu: cpu(), by: 1e-6 }, |r| {
            r.tree.margin = f32::INFINITY;
            r.action.iter_mut().for_each(|a| *a = 0.0);
        });
        assert_ne!(got, cli);
        assert_eq!(live.researched, 0);
    }

    #[test]
    fn an_episode_resumed_from_the_initial_state_is_the_fresh_one_and_a_switch_redecides() {
        let e = engine();
        let inst = find(Suite::Goal, 2).unwrap().instance(21).unwrap();
        let seed = episode_seed(0, Suite::Goal, 2, 21);
        let mut live = LiveStack::default();
        live.load(e.clone());
        let fresh = play(&inst, seed, &mut live, 24);
        let scene = Scene::with_layout(inst.layout.clone());
        let mut ep = Episode::resume(&inst, scene, Monitor::new(inst.goals.clone()), seed, POLICY_STREAM, &mut live);
        ep.run(&mut live, 24, &mut |_, _| {});
        assert_eq!((ep.steps(), ep.result().hash), fresh);
        assert_eq!(live.decisions, 3, "24 ticks of 8-action chunks");

        // Switching the CoT mode mid-chunk: the rest of the chunk is dropped and the next tick
        // decides in the new mode.
        assert!(live.choose(Decoder::Hybrid, CotMode::Mask));
        ep.tick(&mut live).unwrap();
        ep.discard_chunk();
        ep.tick(&mut live).unwrap();
        assert_eq!((live.decisions, live.mode()), (5, CotMode::Mask));
        assert!(live.last_cot().is_some_and(|c| c.starts_with("<think></think>")), "{:?}", live.last_cot());
        // A decoder whose weights are not loaded is refused, and nothing changes.
        assert!(!live.choose(Decoder::Ar, CotMode::Full));
        assert_eq!(live.decoder(), Decoder::Hybrid);
    }
}
