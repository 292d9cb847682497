//! The trained decoders as evaluation-harness policies: `hybrid`, `ar`, `ar-cot`.

use super::infer::{CotMode, Engine, Inputs};
use super::layout::Decoder;
use super::weights::Weights;
use crate::eval::policy::{ActionDistribution, Chunk, Observation, Policy};
use crate::rng::Rng;
use crate::scene::{ACTION_DIM, Scene};
use crate::tasks::Instance;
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

/// How a decision's action tokens become actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ActionDecode {
    /// The chosen bin's centre (greedy: the most likely bin; the paper's inference).
    #[default]
    Argmax,
    /// The mean of each token's distribution over the bin centres (temperature 1): where the
    /// distribution has two modes, a hedge between them rather than the extreme one.
    Mean,
    /// The mean over the bins within [`LOCAL_WINDOW`] of the decoded bin: the distribution's
    /// mode kept (no hedge between two objects' places), its spread around the mode averaged.
    Local,
    /// The centre of the bin that holds [`ActionDecode::Mean`]'s mean: the mean's hedge, kept
    /// on the bin grid (at most half a bin, a 512th of a dimension's range, from the mean), so a
    /// decision made on other kernels whose logits differ in the last bits decodes to the same
    /// actions unless a mean lies that close to a bin edge (such decisions are made again on
    /// the CPU engine: [`MEAN_BIN_GUARD`]). The page's default.
    MeanBin,
}

/// Bins on either side of the decoded one that [`ActionDecode::Local`] averages over (of 256 a
/// dimension in the committed policies: about a sixteenth of a dimension's range).
pub const LOCAL_WINDOW: u32 = 16;

impl ActionDecode {
    /// `argmax`, `mean`, `local` or `mean-bin`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Argmax => "argmax",
            Self::Mean => "mean",
            Self::Local => "local",
            Self::MeanBin => "mean-bin",
        }
    }
    /// Whether the actions are bin centres chosen from the logits (argmax, mean-bin), so that a
    /// decision made on kernels whose logits differ from the CPU engine's in the last bits (the
    /// page's WebGPU path) decodes to the CPU's actions, as a continuous mean would not.
    pub fn on_the_bin_grid(self) -> bool {
        matches!(self, Self::Argmax | Self::MeanBin)
    }
    /// Parses `--action-decode`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "argmax" => Ok(Self::Argmax),
            "mean" => Ok(Self::Mean),
            "local" => Ok(Self::Local),
            "mean-bin" => Ok(Self::MeanBin),
            _ => Err(Error::invalid("--action-decode", s, "expected argmax, mean, local or mean-bin")),
        }
    }
}

/// The mean of each action token's distribution `probs` (`[tokens][bins]`) over the bin centres
/// of `bins`, `[tokens]` (token `i` is dimension `i % 7`).
pub fn mean_actions(bins: &super::tokens::ActionBins, probs: &[f32]) -> Vec<f32> {
    probs
        .chunks_exact(bins.bins)
        .enumerate()
        .map(|(i, p)| {
            let (sum, total) = weighted_sum(bins, i % ACTION_DIM, p, 0, p.len() - 1);
            sum / total.max(f32::MIN_POSITIVE)
        })
        .collect()
}

/// How near a bin edge (in bins) a mean of a decision made on other kernels may lie before the
/// CPU engine decides again ([`VlaPolicy::inject`]): the WebGPU kernels moved no mean by more than
/// 1.5e-4 bins in the browser test (`wasm_browser`, SwiftShader), so beyond this a mean is in the
/// CPU's bin; within it (a mean's place in its bin is spread evenly, so one action token in 500,
/// about one decision of 56 tokens in ten) the CPU engine's own decision is taken.
pub const MEAN_BIN_GUARD: f32 = 1e-3;

/// Whether any token's mean (`probs`, `[tokens][bins]`) lies within `guard` bins of a bin edge.
pub fn near_bin_edge(bins: &super::tokens::ActionBins, probs: &[f32], guard: f32) -> bool {
    mean_actions(bins, probs).iter().enumerate().any(|(i, &m)| bins.edge_distance(i % ACTION_DIM, m) < guard)
}

/// [`mean_actions`] each put on the centre of the bin that holds it.
pub fn mean_bin_actions(bins: &super::tokens::ActionBins, probs: &[f32]) -> Vec<f32> {
    let mut v = mean_actions(bins, probs);
    for (i, x) in v.iter_mut().enumerate() {
        *x = bins.value(i % ACTION_DIM, bins.bin(i % ACTION_DIM, *x));
    }
    v
}

/// The mean of each action token's distribution `probs` (`[tokens][bins]`) over the bins within
/// `window` of its decoded bin `chosen[i]`, `[tokens]` (token `i` is dimension `i % 7`).
pub fn local_mean_actions(bins: &super::tokens::ActionBins, probs: &[f32], chosen: &[u32], window: u32) -> Vec<f32> {
    probs
        .chunks_exact(bins.bins)
        .zip(chosen)
        .enumerate()
        .map(|(i, (p, &c))| {
            let (lo, hi) = (c.saturating_sub(window) as usize, ((c + window) as usize).min(p.len() - 1));
            match weighted_sum(bins, i % ACTION_DIM, p, lo, hi) {
                (_, total) if total <= 0.0 => bins.value(i % ACTION_DIM, c),
                (sum, total) => sum / total,
            }
        })
        .collect()
}

/// Averages decision `dec`'s action probabilities with `others`' (each the same `[tokens][bins]`,
/// other trainings' on the same inputs and CoT: an ensemble, `--mix`), with equal weights, and
/// re-chooses each token's bin as the mean distribution's most likely one.
pub fn mix_decision(dec: &mut super::infer::Decision, others: &[Vec<f32>], bins: usize) {
    let n = (others.len() + 1) as f32;
    for (i, p) in dec.probs.iter_mut().enumerate() {
        *p = others.iter().fold(*p, |acc, q| acc + q[i]) / n;
    }
    dec.bins = dec.probs.chunks_exact(bins).map(|row| crate::numeric::argmax(row) as u32).collect();
}

/// Over bins `lo..=hi` of dimension `d`'s distribution `p`: the probability-weighted sum of the
/// bin centres, and the probabilities' sum.
fn weighted_sum(bins: &super::tokens::ActionBins, d: usize, p: &[f32], lo: usize, hi: usize) -> (f32, f32) {
    let total: f32 = p[lo..=hi].iter().sum();
    ((lo..=hi).map(|b| p[b] * bins.value(d, b as u32)).sum(), total)
}

/// What a decision of `engine` reads from `obs` (`None` without an image), `instr` the encoded
/// instruction.
fn inputs_of<'a>(engine: &Engine, instr: &'a [u32], obs: &Observation<'a>) -> Option<Inputs<'a>> {
    let image = obs.image?;
    let wrist = engine.wrist_input(obs.wrist.map_or(&[], |w| &w.rgb));
    Some(Inputs { image: &image.rgb, wrist, instr, proprio: obs.proprio.to_array() })
}

/// A trained decoder driving the arm: one decision per chunk, executed open-loop.
#[derive(Debug)]
pub struct VlaPolicy {
    engine: Arc<Engine>,
    /// The CoT mode of every decision.
    pub mode: CotMode,
    /// Sampling temperature (0: greedy, the paper's inference setting).
    pub temperature: f32,
    /// The CoT's sampling temperature where it differs from the actions' (GRPO's rollouts).
    pub cot_temperature: Option<f32>,
    /// How tokens become actions.
    pub decode: ActionDecode,
    /// Other trainings of the model whose action distributions, given this model's chain of
    /// thought, are averaged with this model's before decoding (`--mix`).
    pub mix: Vec<Arc<Engine>>,
    instr: Vec<u32>,
    rng: Rng,
    cot: Option<String>,
    last: Option<super::infer::Decision>,
    /// A decision made elsewhere for the next [`Policy::act`], and the stream as it left it.
    injected: Option<(super::infer::Decision, Rng)>,
    /// Whether the last act set an injected decision aside (a mean near a bin edge: see
    /// [`VlaPolicy::inject`]) and decided itself.
    redecided_last: bool,
}

impl VlaPolicy {
    /// A policy over `engine` in `mode`.
    pub fn new(engine: Arc<Engine>, mode: CotMode) -> Self {
        Self { engine, mode, temperature: 0.0, cot_temperature: None, decode: ActionDecode::Argmax, mix: Vec::new(), instr: Vec::new(), rng: Rng::new(0), cot: None, last: None, injected: None, redecided_last: false }
    }

    /// The engine.
    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    /// The last decision (CoT ids, bins, probabilities).
    pub fn last_decision(&self) -> Option<&super::infer::Decision> {
        self.last.as_ref()
    }

    /// The inputs the next decision reads from `obs` (`None` without an image), and the stream it
    /// draws from: what a decision made elsewhere (the page's WebGPU kernels) needs to be this
    /// policy's own (see [`VlaPolicy::inject`]).
    pub fn inputs<'a>(&'a self, obs: &Observation<'a>) -> Option<(Inputs<'a>, &'a Rng)> {
        Some((inputs_of(&self.engine, &self.instr, obs)?, &self.rng))
    }

    /// The stream the next decision draws from.
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Hands the next [`Policy::act`] a decision `d` made elsewhere on [`VlaPolicy::inputs`]'s
    /// inputs, with `rng` the stream as that decision left it: the act executes it as its own, so
    /// an episode decided on the GPU is the episode decided on the CPU (the kernels and the CPU
    /// engine decode identically: tested). Decoded by mean-bin, a decision with a mean within
    /// [`MEAN_BIN_GUARD`] of a bin edge, where the kernels' last bits could choose the
    /// neighbouring bin, is set aside and the act decides on the CPU engine instead
    /// ([`VlaPolicy::redecided_last`]).
    pub fn inject(&mut self, d: super::infer::Decision, rng: Rng) {
        self.injected = Some((d, rng));
    }

    /// Whether the last act set an injected decision aside and decided on the CPU engine.
    pub fn redecided_last(&self) -> bool {
        self.redecided_last
    }

    /// Drops an injected decision not yet acted on (the settings it was made under changed).
    pub fn discard_injected(&mut self) {
        self.injected = None;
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
        self.injected = None;
    }
    fn act(&mut self, obs: &Observation<'_>, _scene: Option<&Scene>) -> Chunk {
        let handed = self.injected.take();
        let near = handed.as_ref().is_some_and(|(d, _)| self.decode == ActionDecode::MeanBin && near_bin_edge(&self.engine.weights().config.action_bins, &d.probs, MEAN_BIN_GUARD));
        self.redecided_last = near;
        let mut dec = if let Some((d, rng)) = handed.filter(|_| !near) {
            self.rng = rng;
            d
        } else {
            let Some(x) = inputs_of(&self.engine, &self.instr, obs) else {
                return Chunk { actions: vec![[0.0; ACTION_DIM]], dist: None };
            };
            let cot_t = self.cot_temperature.unwrap_or(self.temperature);
            match self.engine.decide_with(&x, self.mode, cot_t, self.temperature, &mut self.rng, &mut |_| {}) {
                Ok(d) => d,
                // The engine refuses only a wrongly sized image: the harness renders the model's
                // size, so this is a programming error; hold still rather than act on garbage.
                Err(_) => return Chunk { actions: vec![[0.0; ACTION_DIM]], dist: None },
            }
        };
        if !self.mix.is_empty() {
            let Some(x) = inputs_of(&self.engine, &self.instr, obs) else {
                return Chunk { actions: vec![[0.0; ACTION_DIM]], dist: None };
            };
            let others: Result<Vec<Vec<f32>>> = self.mix.iter().map(|m| m.action_probs_given(&x, &dec.cot)).collect();
            match others {
                Ok(o) => mix_decision(&mut dec, &o, self.engine.weights().config.arch.bins),
                // As above: [`PolicyChoice::with_mix`] admits only models of the same shapes.
                Err(_) => return Chunk { actions: vec![[0.0; ACTION_DIM]], dist: None },
            }
        }
        let cfg = &self.engine.weights().config;
        let bins = &cfg.action_bins;
        let values: Vec<f32> = match self.decode {
            ActionDecode::Argmax => dec.bins.chunks_exact(ACTION_DIM).flat_map(|b| bins.decode(b)).collect(),
            ActionDecode::Mean => mean_actions(bins, &dec.probs),
            ActionDecode::Local => local_mean_actions(bins, &dec.probs, &dec.bins, LOCAL_WINDOW),
            ActionDecode::MeanBin => mean_bin_actions(bins, &dec.probs),
        };
        let actions = values
            .chunks_exact(ACTION_DIM)
            .map(|v| {
                let mut a = [0.0; ACTION_DIM];
                a.copy_from_slice(v);
                a
            })
            .collect();
        if !dec.cot.is_empty() {
            self.cot = Some(cfg.cot_vocab.decode_cot(&dec.cot));
        }
        let dist = ActionDistribution::of(bins, dec.probs.clone());
        self.last = Some(dec);
        Chunk { actions, dist: Some(dist) }
    }
    fn cot(&self) -> Option<String> {
        self.cot.clone()
    }
}

/// A `--policy` choice on the command line (or in the page's evaluation): a reference policy by
/// name, or a trained decoder with its CoT mode and weights (loaded once, shared by every
/// evaluation thread).
#[derive(Debug, Clone)]
pub struct PolicyChoice {
    name: String,
    learned: Option<(Arc<Engine>, CotMode, String)>,
    decode: ActionDecode,
    temperature: f32,
    /// The other trainings of `--mix` and their files' names.
    mix: Vec<(Arc<Engine>, String)>,
}

/// The highest sampling temperature [`PolicyChoice::with_temperature`] takes.
pub const MAX_TEMPERATURE: f32 = 10.0;

impl PolicyChoice {
    /// `policy` is `expert`, `random`, `noop`, `hybrid`, `ar` or `ar-cot`; `cot` (`full`, `mask`,
    /// `random`; default `full`) applies to the CoT decoders; `weights` defaults to the committed
    /// file of the decoder.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn parse(policy: &str, cot: Option<&str>, weights: Option<&str>) -> Result<Self> {
        Self::resolve(policy, cot, weights, &|decoder| load_weights(decoder, weights))
    }

    /// [`Self::parse`] with the weights of a trained decoder from `load` (the page hands over the
    /// bytes it fetched); `weights` is the file's name as the report records it (default: the
    /// committed file's path).
    pub fn resolve(policy: &str, cot: Option<&str>, weights: Option<&str>, load: &dyn Fn(Decoder) -> Result<Weights>) -> Result<Self> {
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
            return Ok(Self { name: policy.to_string(), learned: None, decode: ActionDecode::Argmax, temperature: 0.0, mix: Vec::new() });
        };
        let mode = match cot {
            None => CotMode::Full,
            Some(c) => CotMode::parse(c).ok_or_else(|| Error::invalid("--cot", c, "expected full, mask or random"))?,
        };
        if cot.is_some() && !decoder.has_cot() {
            return Err(Error::invalid("--cot", cot.unwrap_or(""), "the ar decoder writes no chain of thought"));
        }
        let path = weights.map_or_else(|| default_weights_path(decoder), str::to_string);
        let w = load(decoder)?;
        if w.config.arch.decoder != decoder {
            return Err(Error::Data { file: path, reason: format!("holds a `{}` model, not `{}`", w.config.arch.decoder.name(), decoder.name()) });
        }
        Ok(Self { name: policy.to_string(), learned: Some((Arc::new(Engine::new(w)), mode, path)), decode: ActionDecode::Argmax, temperature: 0.0, mix: Vec::new() })
    }

    /// This choice decoding actions by `decode` (`--action-decode`; trained decoders only).
    pub fn with_decode(mut self, decode: ActionDecode) -> Result<Self> {
        if self.learned.is_none() && decode != ActionDecode::Argmax {
            return Err(Error::invalid("--action-decode", decode.name(), format!("applies to a trained decoder, not `{}`", self.name)));
        }
        self.decode = decode;
        Ok(self)
    }

    /// This choice sampling its chain of thought and action tokens at temperature `t`
    /// (`--temperature`; 0, the default, is greedy, the paper's inference; GRPO's rollouts
    /// sample at 1), from the episode's own stream, so a sampled episode is as reproducible as a
    /// greedy one. Trained decoders only; `t` from 0 to [`MAX_TEMPERATURE`].
    pub fn with_temperature(mut self, t: f32) -> Result<Self> {
        if !(0.0..=MAX_TEMPERATURE).contains(&t) {
            return Err(Error::invalid("--temperature", t, format!("expected a number from 0 (greedy) to {MAX_TEMPERATURE}")));
        }
        if self.learned.is_none() && t != 0.0 {
            return Err(Error::invalid("--temperature", t, format!("applies to a trained decoder, not `{}`", self.name)));
        }
        if !self.mix.is_empty() && t != 0.0 {
            return Err(Error::invalid("--temperature", t, "does not combine with --mix (the mixed distributions are decoded greedily)"));
        }
        self.temperature = t;
        Ok(self)
    }

    /// This choice averaging its action distributions with those of the model in file `path`
    /// (`--mix`, once per file), given this model's chain of thought: an ensemble of trainings.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn with_mix(self, path: &str) -> Result<Self> {
        let w = Weights::load(std::path::Path::new(path))?;
        self.with_mix_weights(w, path)
    }

    /// [`Self::with_mix`] with the second model's weights `w` (read from `path`, as the report
    /// records it). The two models must agree on everything but their weights: architecture,
    /// vocabularies and action bins; the hybrid decoder only, greedy only.
    pub fn with_mix_weights(mut self, w: Weights, path: &str) -> Result<Self> {
        let Some((e, _, _)) = &self.learned else {
            return Err(Error::invalid("--mix", path, format!("applies to a trained decoder, not `{}`", self.name)));
        };
        let (a, b) = (&e.weights().config, &w.config);
        if !a.arch.decoder.parallel_actions() {
            return Err(Error::invalid("--mix", path, format!("applies to the hybrid decoder, whose chunk is one parallel pass, not `{}`", a.arch.decoder.name())));
        }
        let differs = if a.arch != b.arch {
            Some("architecture")
        } else if a.instr_vocab != b.instr_vocab || a.cot_vocab != b.cot_vocab {
            Some("vocabularies")
        } else if a.action_bins != b.action_bins {
            Some("action bins")
        } else {
            None
        };
        if let Some(what) = differs {
            return Err(Error::Data { file: path.to_string(), reason: format!("its {what} differ from the policy's: --mix needs two trainings of one model") });
        }
        if self.temperature != 0.0 {
            return Err(Error::invalid("--mix", path, "does not combine with --temperature (the mixed distributions are decoded greedily)"));
        }
        self.mix.push((Arc::new(Engine::new(w)), path.to_string()));
        Ok(self)
    }

    /// The other trainings of `--mix` (none without it).
    pub fn mix(&self) -> impl Iterator<Item = &Arc<Engine>> {
        self.mix.iter().map(|(e, _)| e)
    }

    /// The sampling temperature (0: greedy).
    pub fn temperature(&self) -> f32 {
        self.temperature
    }

    /// A fresh policy (one per evaluation thread).
    pub fn make(&self) -> Result<Box<dyn Policy>> {
        match &self.learned {
            None => crate::eval::make_policy(&self.name),
            Some((e, mode, _)) => {
                let mut p = VlaPolicy::new(e.clone(), *mode);
                p.decode = self.decode;
                p.temperature = self.temperature;
                p.mix = self.mix.iter().map(|(e, _)| e.clone()).collect();
                Ok(Box::new(p))
            }
        }
    }

    /// Settings a report records: decoder, CoT mode, weights file, parameter count, action
    /// decoding, and the sampling temperature where it is not greedy.
    pub fn settings(&self) -> Vec<(String, String)> {
        match &self.learned {
            None => Vec::new(),
            Some((e, mode, path)) => {
                let mut s = vec![
                    ("decoder".into(), e.decoder().name().into()),
                    ("cot".into(), if e.decoder().has_cot() { mode.name().into() } else { "none".into() }),
                    ("weights".into(), path.clone()),
                    ("parameters".into(), e.weights().parameters().to_string()),
                    ("action_decode".into(), self.decode.name().into()),
                ];
                if self.temperature != 0.0 {
                    s.push(("temperature".into(), self.temperature.to_string()));
                }
                if !self.mix.is_empty() {
                    s.push(("mix".into(), self.mix.iter().map(|(_, p)| p.as_str()).collect::<Vec<_>>().join(",")));
                }
                s
            }
        }
    }

    /// The CoT mode, for a trained decoder.
    pub fn mode(&self) -> Option<CotMode> {
        self.learned.as_ref().map(|(_, m, _)| *m)
    }

    /// How the actions are decoded from the action head's distributions.
    pub fn decode(&self) -> ActionDecode {
        self.decode
    }

    /// The engine, for a trained decoder.
    pub fn engine(&self) -> Option<&Arc<Engine>> {
        self.learned.as_ref().map(|(e, _, _)| e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_decoding_is_the_distributions_mean_over_bin_centres() {
        let bins = super::super::tokens::ActionBins::new(vec![-1.0; ACTION_DIM], vec![1.0; ACTION_DIM], 4).unwrap();
        // Centres −0.75, −0.25, 0.25, 0.75. Token 0: two modes (0.5 at −0.75, 0.5 at 0.75) → 0;
        // token 1: all on the third bin → 0.25; token 2: unnormalised 1:3 over bins 0 and 1.
        let mut probs = vec![0.0f32; ACTION_DIM * 4];
        probs[0] = 0.5;
        probs[3] = 0.5;
        probs[4 + 2] = 1.0;
        probs[8] = 1.0;
        probs[9] = 3.0;
        for t in 3..ACTION_DIM {
            probs[t * 4 + 3] = 1.0;
        }
        let m = mean_actions(&bins, &probs);
        assert_eq!(m.len(), ACTION_DIM);
        assert!(m[0].abs() < 1e-6 && (m[1] - 0.25).abs() < 1e-6, "{m:?}");
        assert!((m[2] - (-0.75 * 0.25 - 0.25 * 0.75)).abs() < 1e-6, "{m:?}");
        assert!(m[3..].iter().all(|&v| (v - 0.75).abs() < 1e-6));
        // Argmax would take an extreme for token 0; the mean hedges between the modes.
        assert_eq!(bins.decode(&[0, 2, 1, 3, 3, 3, 3])[1], 0.25);
        assert_eq!(ActionDecode::parse("mean").unwrap(), ActionDecode::Mean);
        assert!(ActionDecode::parse("median").unwrap_err().to_string().contains("--action-decode"));
    }

    #[test]
    fn mixing_averages_the_two_distributions_and_decodes_the_mean_ones_mode() {
        // Two tokens over 3 bins: each model alone would choose bin 0; their mean chooses 1 and 2.
        let mut dec = super::super::infer::Decision { cot: vec![], bins: vec![0, 0], probs: vec![0.6, 0.4, 0.0, 0.7, 0.0, 0.3] };
        let mut three = dec.clone();
        mix_decision(&mut dec, &[vec![0.0, 0.5, 0.5, 0.1, 0.0, 0.9]], 3);
        assert_eq!(dec.bins, vec![1, 2]);
        let want = [0.3, 0.45, 0.25, 0.4, 0.0, 0.6];
        assert!(dec.probs.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6), "{:?}", dec.probs);
        // Three models weigh a third each.
        mix_decision(&mut three, &[vec![0.0, 0.5, 0.5, 0.1, 0.0, 0.9], vec![0.0, 0.0, 1.0, 0.1, 0.9, 0.0]], 3);
        assert_eq!(three.bins, vec![2, 2]);
        assert!((three.probs[2] - 0.5).abs() < 1e-6 && (three.probs[4] - 0.3).abs() < 1e-6, "{:?}", three.probs);
    }

    #[test]
    fn local_decoding_keeps_the_mode_and_averages_only_around_it() {
        let bins = super::super::tokens::ActionBins::new(vec![-1.0; ACTION_DIM], vec![1.0; ACTION_DIM], 8).unwrap();
        // Centres −0.875, −0.625, …, 0.875 (0.25 apart). Token 0: two modes, 0.4 on bin 0 and
        // 0.6 split over bins 6 and 7, decoded at bin 7; token 1: all on bin 3.
        let mut probs = vec![0.0f32; ACTION_DIM * 8];
        probs[0] = 0.4;
        probs[6] = 0.2;
        probs[7] = 0.4;
        probs[8 + 3] = 1.0;
        for t in 2..ACTION_DIM {
            probs[t * 8] = 1.0;
        }
        let chosen = [7, 3, 0, 0, 0, 0, 0];
        let local = local_mean_actions(&bins, &probs, &chosen, 1);
        // Within one bin of bin 7: (0.2 · 0.625 + 0.4 · 0.875) / 0.6; the other mode is left out.
        assert!((local[0] - (0.2 * 0.625 + 0.4 * 0.875) / 0.6).abs() < 1e-6, "{local:?}");
        assert!((local[1] - bins.value(1, 3)).abs() < 1e-6 && (local[2] - bins.value(2, 0)).abs() < 1e-6);
        // The plain mean hedges towards the other mode; a window as wide as the bins is the mean.
        let mean = mean_actions(&bins, &probs);
        assert!(mean[0] < local[0] - 0.5, "mean {} local {}", mean[0], local[0]);
        let wide = local_mean_actions(&bins, &probs, &chosen, 8);
        assert!(wide.iter().zip(&mean).all(|(a, b)| (a - b).abs() < 1e-6));
        assert_eq!(ActionDecode::parse("local").unwrap(), ActionDecode::Local);
        assert_eq!(ActionDecode::Local.name(), "local");
    }

    #[test]
    fn mean_bin_decoding_puts_each_mean_on_the_centre_of_the_bin_that_holds_it() {
        let bins = super::super::tokens::ActionBins::new(vec![-1.0; ACTION_DIM], vec![1.0; ACTION_DIM], 4).unwrap();
        // Centres −0.75, −0.25, 0.25, 0.75, edges at −0.5, 0, 0.5. Token 0: modes at the two
        // ends, mean 0.3 · 0.75 − 0.7 · 0.75 = −0.3 → bin 1; token 1: mean 0.05 (just above
        // the middle edge) → bin 2; the rest all on bin 3.
        let mut probs = vec![0.0f32; ACTION_DIM * 4];
        probs[0] = 0.7;
        probs[3] = 0.3;
        probs[4 + 1] = 0.4;
        probs[4 + 2] = 0.6;
        for t in 2..ACTION_DIM {
            probs[t * 4 + 3] = 1.0;
        }
        let m = mean_bin_actions(&bins, &probs);
        assert_eq!(m[..3], [-0.25, 0.25, 0.75], "{m:?}");
        // Argmax would take −0.75 and 0.25; the continuous mean −0.3 and 0.05.
        let mean = mean_actions(&bins, &probs);
        assert!((mean[0] + 0.3).abs() < 1e-6 && (mean[1] - 0.05).abs() < 1e-6, "{mean:?}");
        // The mean's distance to the nearest edge, in bins: 0.4 and 0.1; a centre is 0.5 away,
        // a value beyond the range as far as it is from the end edge.
        assert!((bins.edge_distance(0, mean[0]) - 0.4).abs() < 1e-5 && (bins.edge_distance(1, mean[1]) - 0.1).abs() < 1e-5);
        assert!((bins.edge_distance(0, 0.75) - 0.5).abs() < 1e-6 && (bins.edge_distance(0, 2.0) - 3.0).abs() < 1e-6 && (bins.edge_distance(0, -1.0) - 1.0).abs() < 1e-6);
        assert_eq!(ActionDecode::parse("mean-bin").unwrap(), ActionDecode::MeanBin);
        assert_eq!(ActionDecode::MeanBin.name(), "mean-bin");
        assert!(ActionDecode::MeanBin.on_the_bin_grid() && ActionDecode::Argmax.on_the_bin_grid() && !ActionDecode::Mean.on_the_bin_grid() && !ActionDecode::Local.on_the_bin_grid());
    }
}
