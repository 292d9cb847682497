//! The trained decoders as evaluation-harness policies: `hybrid`, `ar`, `ar-cot`.

use super::infer::{CotMode, Engine, Inputs};
use super::layout::Decoder;
#[cfg(not(target_arch = "wasm32"))]
use super::weights::Weights;
use crate::eval::policy::{ActionDistribution, Chunk, Observation, Policy};
use crate::rng::Rng;
use crate::scene::{ACTION_DIM, Scene};
use crate::tasks::Instance;
#[cfg(not(target_arch = "wasm32"))]
use crate::{Error, Result};
use std::sync::Arc;

/// Actions executed per decision by default (`--execute`): the whole chunk until a measured
/// choice replaces it (README: the `--execute` rows).
pub const DEFAULT_EXECUTE: usize = super::layout::DEFAULT_CHUNK;

/// Where the committed default weights of `decoder` are, relative to the repository root.
pub fn default_weights_path(decoder: Decoder) -> String {
    format!("assets/policy/{}/weights.bin", decoder.name())
}

/// A committed file `rel` (a path from the repository root), found from the repository root or
/// from this crate's directory.
#[cfg(not(target_arch = "wasm32"))]
pub fn asset_path(rel: &str) -> std::path::PathBuf {
    let here = std::path::PathBuf::from(rel);
    if here.exists() { here } else { std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel) }
}

/// Loads weights natively: `path`, or the committed default of `decoder` (found from the
/// repository root or from this crate's directory). The file's decoder must be `decoder`.
#[cfg(not(target_arch = "wasm32"))]
pub fn load_weights(decoder: Decoder, path: Option<&str>) -> Result<Weights> {
    let p = path.map_or_else(|| asset_path(&default_weights_path(decoder)), std::path::PathBuf::from);
    let w = Weights::load(&p)?;
    if w.config.arch.decoder != decoder {
        return Err(Error::Data { file: p.display().to_string(), reason: format!("holds a `{}` model, not `{}`", w.config.arch.decoder.name(), decoder.name()) });
    }
    Ok(w)
}

/// A trained decoder driving the arm: one decision per chunk, executed open-loop.
#[derive(Debug)]
pub struct VlaPolicy {
    engine: Arc<Engine>,
    /// The CoT mode of every decision.
    pub mode: CotMode,
    /// Sampling temperature (0: greedy, the paper's inference setting).
    pub temperature: f32,
    instr: Vec<u32>,
    rng: Rng,
    cot: Option<String>,
    last: Option<super::infer::Decision>,
}

impl VlaPolicy {
    /// A policy over `engine` in `mode`.
    pub fn new(engine: Arc<Engine>, mode: CotMode) -> Self {
        Self { engine, mode, temperature: 0.0, instr: Vec::new(), rng: Rng::new(0), cot: None, last: None }
    }

    /// The engine.
    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    /// The last decision (CoT ids, bins, probabilities).
    pub fn last_decision(&self) -> Option<&super::infer::Decision> {
        self.last.as_ref()
    }
}

impl Policy for VlaPolicy {
    fn name(&self) -> String {
        let d = self.engine.decoder();
        if d.has_cot() { format!("{}-{}", d.name(), self.mode.name()) } else { d.name().to_string() }
    }
    fn reset(&mut self, instance: &Instance, rng: Rng) {
        self.instr = self.engine.weights().config.instr_vocab.encode(&instance.instruction);
        self.rng = rng;
        self.cot = None;
        self.last = None;
    }
    fn act(&mut self, obs: &Observation<'_>, _scene: Option<&Scene>) -> Chunk {
        let Some(image) = obs.image else {
            return Chunk { actions: vec![[0.0; ACTION_DIM]], dist: None };
        };
        let p = obs.proprio;
        let proprio = p.to_array();
        let wrist = self.engine.wrist_input(obs.wrist.map_or(&[], |w| &w.rgb));
        let x = Inputs { image: &image.rgb, wrist, instr: &self.instr, proprio };
        let dec = match self.engine.decide(&x, self.mode, self.temperature, &mut self.rng, &mut |_| {}) {
            Ok(d) => d,
            // The engine refuses only a wrongly sized image: the harness renders the model's size,
            // so this is a programming error; hold still rather than act on garbage.
            Err(_) => return Chunk { actions: vec![[0.0; ACTION_DIM]], dist: None },
        };
        let cfg = &self.engine.weights().config;
        let bins = &cfg.action_bins;
        let actions = dec
            .bins
            .chunks_exact(ACTION_DIM)
            .map(|b| {
                let v = bins.decode(b);
                let mut a = [0.0; ACTION_DIM];
                a.copy_from_slice(&v);
                a
            })
            .collect();
        if !dec.cot.is_empty() {
            self.cot = Some(cfg.cot_vocab.decode_cot(&dec.cot));
        }
        let dist = ActionDistribution { bins: cfg.arch.bins, low: bins.low.clone(), high: bins.high.clone(), probs: dec.probs.clone() };
        self.last = Some(dec);
        Chunk { actions, dist: Some(dist) }
    }
    fn cot(&self) -> Option<String> {
        self.cot.clone()
    }
}

/// A `--policy` choice on the command line: a reference policy by name, or a trained decoder
/// with its CoT mode and weights (loaded once, shared by every evaluation thread).
#[cfg(not(target_arch = "wasm32"))]
#[derive(Debug, Clone)]
pub struct PolicyChoice {
    name: String,
    learned: Option<(Arc<Engine>, CotMode, String)>,
}

#[cfg(not(target_arch = "wasm32"))]
impl PolicyChoice {
    /// `policy` is `expert`, `random`, `noop`, `hybrid`, `ar` or `ar-cot`; `cot` (`full`, `mask`,
    /// `random`; default `full`) applies to the CoT decoders; `weights` defaults to the committed
    /// file of the decoder.
    pub fn parse(policy: &str, cot: Option<&str>, weights: Option<&str>) -> Result<Self> {
        let Some(decoder) = Decoder::parse(policy) else {
            crate::eval::make_policy(policy).map_err(|_| {
                let all: Vec<&str> = crate::eval::policy::POLICIES.iter().copied().chain(Decoder::ALL.iter().map(|d| d.name())).collect();
                Error::invalid("--policy", policy, format!("expected one of: {}", all.join(", ")))
            })?;
            if let Some(c) = cot {
                return Err(Error::invalid("--cot", c, format!("applies to the hybrid and ar-cot decoders, not `{policy}`")));
            }
            if let Some(w) = weights {
                return Err(Error::invalid("--weights", w, format!("applies to a trained decoder, not `{policy}`")));
            }
            return Ok(Self { name: policy.to_string(), learned: None });
        };
        let mode = match cot {
            None => CotMode::Full,
            Some(c) => CotMode::parse(c).ok_or_else(|| Error::invalid("--cot", c, "expected full, mask or random"))?,
        };
        if cot.is_some() && !decoder.has_cot() {
            return Err(Error::invalid("--cot", cot.unwrap_or(""), "the ar decoder writes no chain of thought"));
        }
        let path = weights.map_or_else(|| default_weights_path(decoder), str::to_string);
        let w = load_weights(decoder, weights)?;
        Ok(Self { name: policy.to_string(), learned: Some((Arc::new(Engine::new(w)), mode, path)) })
    }

    /// A fresh policy (one per evaluation thread).
    pub fn make(&self) -> Result<Box<dyn Policy>> {
        match &self.learned {
            None => crate::eval::make_policy(&self.name),
            Some((e, mode, _)) => Ok(Box::new(VlaPolicy::new(e.clone(), *mode))),
        }
    }

    /// Settings a report records: decoder, CoT mode, weights file, parameter count.
    pub fn settings(&self) -> Vec<(String, String)> {
        match &self.learned {
            None => Vec::new(),
            Some((e, mode, path)) => vec![
                ("decoder".into(), e.decoder().name().into()),
                ("cot".into(), if e.decoder().has_cot() { mode.name().into() } else { "none".into() }),
                ("weights".into(), path.clone()),
                ("parameters".into(), e.weights().parameters().to_string()),
            ],
        }
    }

    /// The engine, for a trained decoder.
    pub fn engine(&self) -> Option<&Arc<Engine>> {
        self.learned.as_ref().map(|(e, _, _)| e)
    }
}
