//! DeepThinkVLA's RL stage (§3.3, appendix A.2): GRPO in the simulator, natively with burn.
//!
//! - **Rollouts.** Each update draws `groups` (task, initial state) pairs from the pool, the
//!   initial states from the demonstration range (never one of the 50 evaluation states), and runs
//!   a group of `group` episodes from each with the policy sampling its CoT (`cot_temp`) and its
//!   actions (`action_temp`). The episodes are [`crate::eval::run_episode`]'s, each seeded from
//!   (run seed, update, group, member) alone, so the rollouts do not depend on the thread count.
//! - **Reward** (Eq. 2): `alpha_s · success + alpha_f · format`, format being the share of the
//!   episode's decisions whose chain of thought passes the dataset's schema
//!   ([`crate::expert::cot::check`]).
//! - **Advantages** (Eq. 4): the reward standardised within its group, shared by every token of
//!   the trajectory; a group whose rewards are all equal carries no signal and is dropped
//!   (dynamic filtering, counted in the log).
//! - **Objective** (Eq. 3): the token-level clipped surrogate with the asymmetric clip
//!   (`clip_low`, `clip_high`) over the CoT and action tokens, one forward per sample under the
//!   decoder's mask, as in SFT; plus `beta` × the k3 estimate of the KL to the SFT reference
//!   (Eq. 5; 0 is the public code's choice and skips the reference's forward).
//! - **Task pool.** A task whose groups so far (at least two) succeed in under `pool_low` (10 %) or
//!   over `pool_high` (90 %) of their rollouts leaves the pool (the public code keeps tasks while
//!   their group accuracy is between 0.1 and 0.9): its groups would mostly be dropped.
//! - A checkpoint after every update (`OUT/checkpoint/`: f32 weights, AdamW state, progress and
//!   the pool); rerunning the same command resumes from it and ends with the same weights as an
//!   uninterrupted run. `OUT/train_log.csv` has a row per update and `OUT/grpo_log.jsonl` every
//!   group's (suite, task, init, seeds, rewards, advantages), so the advantages can be recomputed.

use super::infer::{CotMode, Engine};
use super::layout::roles;
use super::model::{Batch, Model, scalar};
use super::vla::VlaPolicy;
use super::weights::{PROPRIO_DIM, Weights};
use crate::eval::policy::{Chunk, Observation, Policy};
use crate::rng::Rng;
use crate::scene::{Perturbation, Scene};
use crate::tasks::{DEMO_STATES, INIT_STATES, Instance, Suite};
use crate::{Error, Result};
use burn::optim::{AdamWConfig, GradientsParams, grad_clipping::GradientClippingConfig};
use burn::tensor::{Device, Int, Tensor, TensorData, activation};
use std::path::Path;
use std::sync::Arc;

/// The RL recipe.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Preset {
    /// `tiny` or `default`.
    pub name: String,
    /// Updates in the run.
    pub updates: usize,
    /// (task, initial state) groups rolled out per update.
    pub groups: usize,
    /// Rollouts per group (G).
    pub group: usize,
    /// Ticks an episode may run at most (0: the task's own step limit).
    pub horizon: u32,
    /// CoT sampling temperature of the rollouts (the log-probabilities are taken at it too).
    pub cot_temp: f32,
    /// Action sampling temperature.
    pub action_temp: f32,
    /// Success reward coefficient (α_s).
    pub alpha_s: f32,
    /// Format reward coefficient (α_f; the public code's 0.4).
    pub alpha_f: f32,
    /// Lower clip (ε_low).
    pub clip_low: f32,
    /// Upper clip (ε_high).
    pub clip_high: f32,
    /// KL coefficient (β; 0: off).
    pub beta: f32,
    /// Decisions of the kept trajectories the update trains on (sampled uniformly; 0: all).
    pub decisions: usize,
    /// Decisions per minibatch.
    pub minibatch: usize,
    /// Passes over the update's decisions (PPO epochs).
    pub ppo_epochs: usize,
    /// Learning rate (constant).
    pub lr: f64,
    /// Which groups dynamic filtering drops: `reward` (no reward variance, the rule) or
    /// `success` (every rollout of the group succeeded, or none did: DAPO's dynamic sampling, and
    /// the public code's accuracy filter), where the format reward alone would otherwise steer
    /// the update.
    #[serde(default = "reward_filter")]
    pub filter: String,
    /// A task leaves the pool once it has run at least two groups and its success rate is below
    /// this (the public code's 0.1)…
    #[serde(default = "pool_low")]
    pub pool_low: f32,
    /// …or above this (0.9).
    #[serde(default = "pool_high")]
    pub pool_high: f32,
    /// Share of the groups rolled out with the chain of thought masked (`<think></think>`, no CoT
    /// tokens trained), drawn per group from the run seed: SFT's CoT dropout carried into RL, so
    /// the Mask path is trained too (0: every group in Full CoT, the paper's recipe).
    #[serde(default)]
    pub mask_share: f32,
}

fn pool_low() -> f32 {
    0.1
}

fn pool_high() -> f32 {
    0.9
}

fn reward_filter() -> String {
    "reward".into()
}

impl Preset {
    /// The named preset.
    pub fn named(name: &str) -> Result<Self> {
        match name {
            // Tests and CI: two updates of two groups of two short rollouts.
            "tiny" => Ok(Self {
                name: name.into(),
                updates: 2,
                groups: 2,
                group: 2,
                horizon: 24,
                cot_temp: 1.0,
                action_temp: 1.0,
                alpha_s: 1.0,
                alpha_f: 0.4,
                clip_low: 0.2,
                clip_high: 0.28,
                beta: 0.0,
                decisions: 8,
                minibatch: 4,
                ppo_epochs: 1,
                lr: 1e-3,
                filter: reward_filter(),
                pool_low: pool_low(),
                pool_high: pool_high(),
                mask_share: 0.0,
            }),
            // The committed run (README: its cost on this machine): tiny's objective, at scale.
            "default" => Ok(Self { name: name.into(), updates: 40, groups: 4, group: 8, horizon: 0, decisions: 256, minibatch: 32, lr: 1e-4, ..Self::named("tiny")? }),
            other => Err(Error::invalid("--preset", other, "expected tiny or default")),
        }
    }

    /// Refuses values out of range, naming the flag.
    pub fn check(&self) -> Result<()> {
        let pos = |flag: &str, v: usize, max: usize| if (1..=max).contains(&v) { Ok(()) } else { Err(Error::invalid(flag, v, format!("expected 1 to {max}"))) };
        pos("--updates", self.updates, 100_000)?;
        pos("--groups", self.groups, 10_000)?;
        pos("--group", self.group, 1024)?;
        if self.group < 2 {
            return Err(Error::invalid("--group", self.group, "a group needs at least 2 rollouts to standardise within"));
        }
        pos("--minibatch", self.minibatch, 4096)?;
        pos("--ppo-epochs", self.ppo_epochs, 100)?;
        for (flag, t) in [("--cot-temp", self.cot_temp), ("--action-temp", self.action_temp)] {
            if !(t > 0.0 && t <= 10.0) {
                return Err(Error::invalid(flag, t, "expected a temperature above 0 and at most 10 (rollouts must sample)"));
            }
        }
        for (flag, v) in [("--clip-low", self.clip_low), ("--clip-high", self.clip_high)] {
            if !(v > 0.0 && v < 1.0) {
                return Err(Error::invalid(flag, v, "expected a clip range above 0 and below 1"));
            }
        }
        if !(self.beta >= 0.0 && self.beta <= 10.0) {
            return Err(Error::invalid("--beta", self.beta, "expected 0 (no KL term) to 10"));
        }
        if !(self.lr > 0.0 && self.lr <= 1.0) {
            return Err(Error::invalid("--lr", self.lr, "expected a learning rate above 0 and at most 1"));
        }
        if !(0.0..=1.0).contains(&self.pool_low) || !(0.0..=1.0).contains(&self.pool_high) || self.pool_low > self.pool_high {
            return Err(Error::invalid("--pool-low/--pool-high", format!("{}/{}", self.pool_low, self.pool_high), "expected success rates 0 ≤ low ≤ high ≤ 1"));
        }
        if !(0.0..=1.0).contains(&self.mask_share) {
            return Err(Error::invalid("--mask-share", self.mask_share, "expected a share of the groups from 0 to 1"));
        }
        if !matches!(self.filter.as_str(), "reward" | "success") {
            return Err(Error::invalid("--filter", &self.filter, "expected reward (drop groups without reward variance) or success (drop groups whose rollouts all succeed or all fail)"));
        }
        if !(self.alpha_s >= 0.0 && self.alpha_f >= 0.0 && self.alpha_s + self.alpha_f > 0.0) {
            return Err(Error::invalid("--alpha-s/--alpha-f", format!("{}/{}", self.alpha_s, self.alpha_f), "expected non-negative coefficients, not both 0"));
        }
        Ok(())
    }
}

/// Group-relative advantages (Eq. 4): `(r − mean) / std` with the population standard deviation;
/// `None` for a group whose rewards are all equal (no signal: dynamic filtering drops it).
pub fn advantages(rewards: &[f32]) -> Option<Vec<f32>> {
    let n = rewards.len() as f64;
    let mean = rewards.iter().map(|&r| f64::from(r)).sum::<f64>() / n;
    let var = rewards.iter().map(|&r| (f64::from(r) - mean).powi(2)).sum::<f64>() / n;
    if n < 2.0 || var.sqrt() < 1e-6 {
        return None;
    }
    let sd = var.sqrt();
    Some(rewards.iter().map(|&r| ((f64::from(r) - mean) / sd) as f32).collect())
}

/// A group's advantages under dynamic filtering `filter` (see [`Preset::filter`]): `None` when the
/// group is dropped.
pub fn group_advantages(filter: &str, rewards: &[f32], successes: &[bool]) -> Option<Vec<f32>> {
    let flat_success = successes.iter().all(|&s| s == successes[0]);
    if filter == "success" && flat_success {
        return None;
    }
    advantages(rewards)
}

/// The format reward of one trajectory: the share of its decisions' chains of thought (token ids
/// under `vocab`) that pass the dataset's schema; 0 for a trajectory with no decision.
pub fn format_reward(vocab: &super::tokens::Vocab, cots: &[Vec<u32>]) -> f32 {
    if cots.is_empty() {
        return 0.0;
    }
    let ok = cots.iter().filter(|c| crate::expert::cot::check(&vocab.decode_cot(c)).is_ok()).count();
    ok as f32 / cots.len() as f32
}

/// The clipped surrogate's loss (Eq. 3, token level): `−Σ w·min(ρ·A, clip(ρ, 1−ε_low, 1+ε_high)·A) /
/// Σ w` with `ρ = exp(logp − old)` per token. Returns the loss and the share of weighted tokens whose
/// ratio lies outside the clip range.
pub fn surrogate(logp: Tensor<1>, old: &[f32], adv: &[f32], weight: &[f32], clip_low: f32, clip_high: f32) -> (Tensor<1>, f32) {
    let device = logp.device();
    let n = old.len();
    let t = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [n]), &device);
    let ratio = (logp - t(old)).exp();
    let a = t(adv);
    let unclipped = ratio.clone() * a.clone();
    let clipped = ratio.clone().clamp(1.0 - clip_low, 1.0 + clip_high) * a;
    let w_sum: f32 = weight.iter().sum::<f32>().max(1.0);
    let loss = -(unclipped.min_pair(clipped) * t(weight)).sum() / w_sum;
    let r = ratio.into_data().as_slice::<f32>().expect("f32").to_vec();
    let outside: f32 = r.iter().zip(weight).filter(|(r, _)| **r < 1.0 - clip_low || **r > 1.0 + clip_high).map(|(_, w)| w).sum();
    (loss, outside / w_sum)
}

/// The k3 estimate of KL(π ‖ π_ref) per token (Schulman's `exp(ref − logp) − (ref − logp) − 1`,
/// ≥ 0, 0 where the two agree), weighted mean over the tokens.
pub fn kl_k3(logp: Tensor<1>, reference: &[f32], weight: &[f32]) -> Tensor<1> {
    let device = logp.device();
    let n = reference.len();
    let t = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [n]), &device);
    let d = t(reference) - logp;
    let w_sum: f32 = weight.iter().sum::<f32>().max(1.0);
    ((d.clone().exp() - d).sub_scalar(1.0) * t(weight)).sum() / w_sum
}

/// One decision of a rollout: what the policy saw and what it sampled.
#[derive(Debug, Clone)]
pub struct Step {
    /// Agent view, RGB.
    pub image: Vec<u8>,
    /// Wrist view, RGB (empty when the model reads none).
    pub wrist: Vec<u8>,
    /// Proprioception, raw.
    pub proprio: [f32; PROPRIO_DIM],
    /// The CoT token ids (tags included).
    pub cot: Vec<u32>,
    /// The sampled action bins, `[chunk × 7]`.
    pub bins: Vec<u32>,
    /// Whether the CoT was forced (Mask CoT) rather than sampled: its tokens carry no
    /// log-probability of the policy's and are not trained.
    pub forced_cot: bool,
}

/// The trained decoder sampling, with every decision recorded.
struct Recorder {
    inner: VlaPolicy,
    steps: Vec<Step>,
}

impl Policy for Recorder {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn reset(&mut self, instance: &Instance, rng: Rng) {
        self.inner.reset(instance, rng);
        self.steps.clear();
    }
    fn act(&mut self, obs: &Observation<'_>, scene: Option<&Scene>) -> Chunk {
        let chunk = self.inner.act(obs, scene);
        if let (Some(image), Some(d)) = (obs.image, self.inner.last_decision()) {
            let wrist = self.inner.engine().wrist_input(obs.wrist.map_or(&[], |w| &w.rgb)).to_vec();
            let forced_cot = self.inner.mode != CotMode::Full;
            self.steps.push(Step { image: image.rgb.clone(), wrist, proprio: obs.proprio.to_array(), cot: d.cot.clone(), bins: d.bins.clone(), forced_cot });
        }
        chunk
    }
    fn cot(&self) -> Option<String> {
        self.inner.cot()
    }
}

/// One rollout's outcome and decisions.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// Whether the task succeeded.
    pub success: bool,
    /// The format reward.
    pub format: f32,
    /// R(τ).
    pub reward: f32,
    /// Ticks run.
    pub steps: u32,
    /// The episode's trajectory hash.
    pub hash: String,
    /// Its seed.
    pub seed: u64,
    /// Its decisions.
    pub decisions: Vec<Step>,
}

/// A (task, initial state) group of one update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct GroupSpec {
    /// Suite.
    pub suite: Suite,
    /// Task index.
    pub task: usize,
    /// Initial state (a demonstration state: [`INIT_STATES`] and up).
    pub init: usize,
}

/// The seed of rollout `member` of group `group` of update `update`.
pub fn rollout_seed(seed: u64, update: usize, group: usize, member: usize) -> u64 {
    let mut h = crate::scene::hash::TrajectoryHash::new();
    for v in [(seed & 0xFFFF_FFFF) as u32, (seed >> 32) as u32, 0x6790, update as u32, group as u32, member as u32] {
        h.add_u32(v);
    }
    h.value()
}

/// The CoT mode of group `group` of update `update`: Mask for a `mask_share` of the groups (a draw
/// of the run seed, the update and the group alone), Full otherwise.
pub fn group_mode(seed: u64, update: usize, group: usize, mask_share: f32) -> CotMode {
    if mask_share <= 0.0 {
        return CotMode::Full;
    }
    let draw = Rng::new(rollout_seed(seed, update, group, usize::MAX)).unit();
    if draw < mask_share { CotMode::Mask } else { CotMode::Full }
}

/// Runs the `preset.group` rollouts of each group in `groups` with `engine` (sampling; each
/// group's CoT mode by [`group_mode`]), on `threads` threads; results in group-major order,
/// independent of the thread count.
pub fn rollouts(engine: &Arc<Engine>, preset: &Preset, groups: &[GroupSpec], seed: u64, update: usize, threads: usize) -> Result<Vec<Rollout>> {
    let instances: Vec<Instance> = groups
        .iter()
        .map(|g| {
            let mut inst = crate::tasks::find(g.suite, g.task)?.any_instance(g.init)?;
            if preset.horizon > 0 {
                inst.max_steps = inst.max_steps.min(preset.horizon);
            }
            Ok(inst)
        })
        .collect::<Result<_>>()?;
    let n = groups.len() * preset.group;
    let vocab = &engine.weights().config.cot_vocab;
    crate::par::map_indexed(
        n,
        threads,
        &|| {
            let mut inner = VlaPolicy::new(engine.clone(), CotMode::Full);
            inner.temperature = preset.action_temp;
            inner.cot_temperature = Some(preset.cot_temp);
            Ok(Recorder { inner, steps: Vec::new() })
        },
        &|rec, i| {
            let (g, m) = (i / preset.group, i % preset.group);
            let s = rollout_seed(seed, update, g, m);
            rec.inner.mode = group_mode(seed, update, g, preset.mask_share);
            let r = crate::eval::run_episode(&instances[g], rec, Perturbation::default(), s, &mut |_| {});
            let decisions = std::mem::take(&mut rec.steps);
            let cots: Vec<Vec<u32>> = decisions.iter().map(|d| d.cot.clone()).collect();
            let format = format_reward(vocab, &cots);
            let reward = preset.alpha_s * f32::from(u8::from(r.success)) + preset.alpha_f * format;
            Ok(Rollout { success: r.success, format, reward, steps: r.steps, hash: r.hash, seed: s, decisions })
        },
        &|_| {},
    )
}

/// The tokens of a batch of decisions whose log-probabilities the objective needs: for each
/// sample its CoT targets (weight 0 where padded or forced) then its action tokens.
struct Tokens {
    batch: Batch,
    /// Weight per token, CoT tokens first (`[b × cot_len]`), then action tokens (`[b × A]`).
    weight: Vec<f32>,
    /// Which sample each token belongs to.
    sample: Vec<usize>,
}

/// Lays `steps` out as one padded batch under `model`'s configuration for the instruction ids
/// `instr[k]` of each step.
fn tokens(model: &Model, steps: &[(&Step, &[u32])]) -> Tokens {
    let c = &model.config;
    let a = &c.arch;
    let n_act = a.action_tokens();
    let nc = if a.decoder.has_cot() { steps.iter().map(|(s, _)| s.cot.len().min(a.cot_len)).max().unwrap_or(0) } else { 0 };
    let mut b = Batch { b: steps.len(), cot_len: nc, ..Default::default() };
    for (s, instr) in steps {
        let n_instr = super::train::push_prefix(&mut b, c, &s.image, &s.wrist, instr, &s.proprio);
        let cot = &s.cot[..s.cot.len().min(nc)];
        for k in 0..nc {
            b.cot.push(cot.get(k).map_or(0, |&v| i64::from(v)));
            // The engine forces `</subtask>` into the last slot: that token was not sampled.
            let target = cot.get(k + 1).filter(|_| k + 2 < a.cot_len);
            b.cot_target.push(target.map_or(0, |&v| i64::from(v)));
            b.cot_weight.push(if target.is_some() && !s.forced_cot { 1.0 } else { 0.0 });
        }
        b.act_target.extend(s.bins.iter().map(|&v| i64::from(v)));
        b.act_in.push(a.bins as i64);
        b.act_in.extend(s.bins[..n_act - 1].iter().map(|&v| i64::from(v)));
        let pad: Vec<bool> = (0..a.prefix_len()).map(|k| k >= a.image_tokens() + n_instr && k < a.image_tokens() + a.instr_len).collect();
        b.roles.push(roles(a.prefix_len(), &pad, cot.len(), nc - cot.len(), n_act));
    }
    let mut weight = b.cot_weight.clone();
    weight.extend(std::iter::repeat_n(1.0, b.b * n_act));
    let mut sample: Vec<usize> = (0..b.b).flat_map(|i| std::iter::repeat_n(i, nc)).collect();
    sample.extend((0..b.b).flat_map(|i| std::iter::repeat_n(i, n_act)));
    Tokens { batch: b, weight, sample }
}

/// Log-probabilities of every token of `t` under `model` (CoT logits / `cot_temp`, action
/// logits / `action_temp`), in [`Tokens`] order, and the mean entropy of the weighted tokens'
/// distributions.
fn log_probs(model: &Model, t: &Tokens, cot_temp: f32, action_temp: f32, device: &Device) -> (Tensor<1>, f32) {
    let logits = model.forward(&t.batch, device);
    let gather = |l: Tensor<2>, targets: &[i64], temp: f32| {
        let lp = activation::log_softmax(l.div_scalar(temp), 1);
        let ent = -(lp.clone().exp() * lp.clone()).sum_dim(1);
        let idx = Tensor::<2, Int>::from_data(TensorData::new(targets.to_vec(), [targets.len(), 1]), device);
        (lp.gather(1, idx).reshape([targets.len()]), ent.reshape([targets.len()]))
    };
    let (act, act_ent) = gather(logits.act, &t.batch.act_target, action_temp);
    let (lp, ent) = match logits.cot {
        Some(c) if !t.batch.cot_target.is_empty() => {
            let (cot, cot_ent) = gather(c, &t.batch.cot_target, cot_temp);
            (Tensor::cat(vec![cot, act], 0), Tensor::cat(vec![cot_ent, act_ent], 0))
        }
        _ => (act, act_ent),
    };
    let n = t.weight.len();
    let w = Tensor::<1>::from_data(TensorData::new(t.weight.clone(), [n]), device);
    let entropy = scalar(&((ent.detach() * w).sum() / t.weight.iter().sum::<f32>().max(1.0)));
    (lp, entropy)
}

/// What one update measured.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct UpdateStats {
    /// Update index (1-based).
    pub update: usize,
    /// Mean reward of its rollouts.
    pub reward: f32,
    /// Their success rate.
    pub success: f32,
    /// Their mean format reward.
    pub format: f32,
    /// Groups kept (reward variance above zero).
    pub kept: usize,
    /// Groups dropped.
    pub dropped: usize,
    /// Decisions trained on.
    pub decisions: usize,
    /// Mean loss over its minibatches.
    pub loss: f32,
    /// Share of tokens whose ratio was clipped.
    pub clip_frac: f32,
    /// Mean KL (k3) to the SFT reference over the update's minibatches (logged whatever β is).
    pub kl: f32,
    /// Mean token entropy.
    pub entropy: f32,
    /// Wall time of the rollouts, seconds.
    pub rollout_s: f64,
    /// Wall time of the gradient steps, seconds.
    pub train_s: f64,
    /// Tasks left in the pool.
    pub pool: usize,
}

/// A task's record in the pool.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoolTask {
    /// Suite.
    pub suite: Suite,
    /// Task index.
    pub task: usize,
    /// Rollouts run so far.
    pub rollouts: usize,
    /// Successes among them.
    pub successes: usize,
    /// Groups so far.
    pub groups: usize,
    /// Whether it is still drawn.
    pub active: bool,
}

impl PoolTask {
    /// Whether it leaves the pool: at least two groups, and a success rate outside `low..=high`.
    fn settled(&self, low: f32, high: f32) -> bool {
        let acc = self.successes as f64 / self.rollouts.max(1) as f64;
        self.groups >= 2 && !(f64::from(low)..=f64::from(high)).contains(&acc)
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Checkpoint {
    update: usize,
    preset: Preset,
    seed: u64,
    init: String,
    pool: Vec<PoolTask>,
    history: Vec<UpdateStats>,
}

/// One GRPO run's settings.
#[derive(Debug, Clone, Copy)]
pub struct Job<'a> {
    /// The SFT weights to start from (and the KL's reference).
    pub init: &'a Path,
    /// Where the weights, logs and checkpoint go.
    pub out: &'a Path,
    /// The recipe.
    pub preset: &'a Preset,
    /// The tasks drawn from.
    pub tasks: &'a [(Suite, usize)],
    /// Seeds the draws and the rollouts.
    pub seed: u64,
    /// Threads for the rollouts.
    pub threads: usize,
    /// The command line, recorded in the weights.
    pub command: &'a str,
}

/// A finished run.
#[derive(Debug)]
pub struct Trained {
    /// The final weights (rounded to f16 as `OUT/weights.bin` holds them).
    pub weights: Weights,
    /// Every update's figures.
    pub history: Vec<UpdateStats>,
    /// Updates run in this invocation.
    pub updates_run: usize,
}

fn io(p: &Path, e: std::io::Error) -> Error {
    Error::Data { file: p.display().to_string(), reason: e.to_string() }
}

/// The groups of update `update`: `groups` draws, each a task of the active pool (uniform) and a
/// demonstration initial state (uniform), from a stream of the run seed and the update alone.
fn draw_groups(pool: &[PoolTask], groups: usize, seed: u64, update: usize) -> Vec<GroupSpec> {
    let active: Vec<&PoolTask> = pool.iter().filter(|t| t.active).collect();
    let mut rng = Rng::new(seed).split(0x6790_0000 + update as u64);
    (0..groups)
        .map(|_| {
            let t = active[rng.below(active.len() as u64) as usize];
            GroupSpec { suite: t.suite, task: t.task, init: INIT_STATES + rng.below(DEMO_STATES as u64) as usize }
        })
        .collect()
}

/// Runs GRPO from `job.init`, writing to `job.out`; resumes from `out/checkpoint/` when it holds a
/// run of the same settings. `on_update` sees each update's figures.
pub fn train(job: &Job<'_>, on_update: &mut dyn FnMut(&UpdateStats)) -> Result<Trained> {
    let Job { init, out, preset, tasks, seed, threads, command } = *job;
    preset.check()?;
    if tasks.is_empty() {
        return Err(Error::invalid("--task", "", "no task to train on"));
    }
    let reference = Weights::load(init)?;
    let init_name = init.display().to_string();
    let ckpt_dir = out.join("checkpoint");
    std::fs::create_dir_all(&ckpt_dir).map_err(|e| io(&ckpt_dir, e))?;
    let state_path = ckpt_dir.join("state.json");
    let pool: Vec<PoolTask> = tasks.iter().map(|&(suite, task)| PoolTask { suite, task, rollouts: 0, successes: 0, groups: 0, active: true }).collect();
    let mut ckpt = Checkpoint { update: 0, preset: preset.clone(), seed, init: init_name.clone(), pool, history: Vec::new() };
    let device = Device::flex().autodiff();
    device.seed(seed);
    let mut optim = AdamWConfig::new().with_weight_decay(0.0).with_grad_clipping(Some(GradientClippingConfig::Norm(1.0))).init();
    let mut weights = reference.clone();
    if let Ok(text) = std::fs::read_to_string(&state_path) {
        let old: Checkpoint = serde_json::from_str(&text).map_err(|e| Error::Data { file: state_path.display().to_string(), reason: e.to_string() })?;
        let same_pool = old.pool.iter().map(|t| (t.suite, t.task)).eq(ckpt.pool.iter().map(|t| (t.suite, t.task)));
        let same_recipe = Preset { updates: 0, ..old.preset.clone() } == Preset { updates: 0, ..preset.clone() };
        if same_recipe && old.seed == seed && old.init == init_name && same_pool && old.update <= preset.updates {
            weights = Weights::load(&ckpt_dir.join("weights.bin"))?;
            if old.update > 0 {
                optim = optim.load(ckpt_dir.join("optim.bin")).map_err(|e| Error::Data { file: ckpt_dir.join("optim.bin").display().to_string(), reason: format!("{e:?}") })?;
            }
            eprintln!("resuming from {} (update {} of {})", ckpt_dir.display(), old.update, preset.updates);
            ckpt = Checkpoint { preset: preset.clone(), ..old };
        } else {
            eprintln!("ignoring {}: it is from a run with other settings", ckpt_dir.display());
        }
    }
    let plain = Device::flex();
    // The reference runs whatever β is, so the KL to it is logged even when it is not penalised.
    let ref_model = Model::from_weights(&reference, &plain);
    let mut model = Model::from_weights(&weights, &device);
    let instr_vocab = reference.config.instr_vocab.clone();
    let mut updates_run = 0;
    while ckpt.update < preset.updates {
        let u = ckpt.update;
        if !ckpt.pool.iter().any(|t| t.active) {
            eprintln!("every task has left the pool (success under 10 % or over 90 %): stopping after {u} updates");
            break;
        }
        let t0 = crate::clock::now_ms();
        let current = model.to_weights()?;
        let engine = Arc::new(Engine::new(current.clone()));
        let groups = draw_groups(&ckpt.pool, preset.groups, seed, u);
        let rolls = rollouts(&engine, preset, &groups, seed, u, threads)?;
        let rollout_s = (crate::clock::now_ms() - t0) / 1000.0;

        // Advantages per group; groups without reward variance are dropped.
        let mut log_groups = Vec::new();
        let mut picked: Vec<(usize, usize, f32)> = Vec::new(); // (rollout, decision, advantage)
        let (mut kept, mut dropped) = (0, 0);
        for (g, spec) in groups.iter().enumerate() {
            let members = &rolls[g * preset.group..(g + 1) * preset.group];
            let rewards: Vec<f32> = members.iter().map(|r| r.reward).collect();
            let successes: Vec<bool> = members.iter().map(|r| r.success).collect();
            let adv = group_advantages(&preset.filter, &rewards, &successes);
            if let Some(p) = ckpt.pool.iter_mut().find(|t| t.suite == spec.suite && t.task == spec.task) {
                p.rollouts += members.len();
                p.successes += members.iter().filter(|r| r.success).count();
                p.groups += 1;
            }
            match &adv {
                Some(a) => {
                    kept += 1;
                    for (m, (r, &am)) in members.iter().zip(a).enumerate() {
                        picked.extend((0..r.decisions.len()).map(|d| (g * preset.group + m, d, am)));
                    }
                }
                None => dropped += 1,
            }
            log_groups.push(serde_json::json!({
                "suite": spec.suite.name(), "task": spec.task, "init": spec.init,
                "cot": group_mode(seed, u, g, preset.mask_share).name(),
                "seeds": members.iter().map(|r| r.seed).collect::<Vec<_>>(),
                "success": members.iter().map(|r| r.success).collect::<Vec<_>>(),
                "format": members.iter().map(|r| r.format).collect::<Vec<_>>(),
                "rewards": rewards,
                "advantages": adv,
                "hashes": members.iter().map(|r| r.hash.clone()).collect::<Vec<_>>(),
            }));
        }
        for p in &mut ckpt.pool {
            if p.active && p.settled(preset.pool_low, preset.pool_high) {
                p.active = false;
            }
        }
        // The decisions trained on: a seeded uniform choice of `decisions` among the kept ones.
        let mut rng = Rng::new(seed).split(0x6791_0000 + u as u64);
        for i in (1..picked.len()).rev() {
            picked.swap(i, rng.below(i as u64 + 1) as usize);
        }
        if preset.decisions > 0 {
            picked.truncate(preset.decisions);
        }
        let t1 = crate::clock::now_ms();
        let (mut loss_sum, mut clip_sum, mut kl_sum, mut ent_sum, mut batches) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0usize);
        if !picked.is_empty() {
            let instrs: Vec<Vec<u32>> = groups.iter().map(|g| crate::tasks::find(g.suite, g.task).and_then(|t| t.any_instance(g.init)).map(|i| instr_vocab.encode(&i.instruction))).collect::<Result<_>>()?;
            let old_model = Model::from_weights(&current, &plain);
            let mbs: Vec<&[(usize, usize, f32)]> = picked.chunks(preset.minibatch).collect();
            // The old policy's and the reference's log-probabilities, before any step.
            let mut fixed = Vec::with_capacity(mbs.len());
            for mb in &mbs {
                let steps: Vec<(&Step, &[u32])> = mb.iter().map(|&(r, d, _)| (&rolls[r].decisions[d], instrs[r / preset.group].as_slice())).collect();
                let t = tokens(&old_model, &steps);
                let (old, _) = log_probs(&old_model, &t, preset.cot_temp, preset.action_temp, &plain);
                let old = old.into_data().as_slice::<f32>().expect("f32").to_vec();
                let refl = log_probs(&ref_model, &t, preset.cot_temp, preset.action_temp, &plain).0.into_data().as_slice::<f32>().expect("f32").to_vec();
                let adv: Vec<f32> = t.sample.iter().map(|&i| mb[i].2).collect();
                fixed.push((t, old, refl, adv));
            }
            for _ in 0..preset.ppo_epochs {
                for (t, old, refl, adv) in &fixed {
                    let (lp, ent) = log_probs(&model, t, preset.cot_temp, preset.action_temp, &device);
                    let (mut loss, clip) = surrogate(lp.clone(), old, adv, &t.weight, preset.clip_low, preset.clip_high);
                    let kl = kl_k3(lp, refl, &t.weight);
                    kl_sum += f64::from(scalar(&kl));
                    if preset.beta > 0.0 {
                        loss = loss + kl.mul_scalar(preset.beta);
                    }
                    let value = scalar(&loss);
                    if !value.is_finite() {
                        return Err(Error::Data { file: init_name.clone(), reason: format!("the GRPO loss became {value} at update {}; lower --lr", u + 1) });
                    }
                    let grads = GradientsParams::from_grads(loss.backward(), &model.net);
                    model = model.map_net(|net| optim.step(preset.lr, net, grads));
                    loss_sum += f64::from(value);
                    clip_sum += f64::from(clip);
                    ent_sum += f64::from(ent);
                    batches += 1;
                }
            }
        }
        let nb = batches.max(1) as f64;
        let n = rolls.len().max(1) as f32;
        let stats = UpdateStats {
            update: u + 1,
            reward: rolls.iter().map(|r| r.reward).sum::<f32>() / n,
            success: rolls.iter().filter(|r| r.success).count() as f32 / n,
            format: rolls.iter().map(|r| r.format).sum::<f32>() / n,
            kept,
            dropped,
            decisions: picked.len(),
            loss: (loss_sum / nb) as f32,
            clip_frac: (clip_sum / nb) as f32,
            kl: (kl_sum / nb) as f32,
            entropy: (ent_sum / nb) as f32,
            rollout_s,
            train_s: (crate::clock::now_ms() - t1) / 1000.0,
            pool: ckpt.pool.iter().filter(|t| t.active).count(),
        };
        // Checkpoint: weights, optimiser, progress; then the logs.
        ckpt.update = u + 1;
        ckpt.history.push(stats.clone());
        model.to_weights()?.save(&ckpt_dir.join("weights.bin"))?;
        optim.save(ckpt_dir.join("optim.bin")).map_err(|e| Error::Data { file: ckpt_dir.join("optim.bin").display().to_string(), reason: format!("{e:?}") })?;
        std::fs::write(&state_path, serde_json::to_string_pretty(&ckpt).expect("serialises")).map_err(|e| io(&state_path, e))?;
        let line = serde_json::json!({ "update": u + 1, "groups": log_groups });
        append(&out.join("grpo_log.jsonl"), "", &format!("{line}\n"))?;
        append(
            &out.join("train_log.csv"),
            "update,reward,success,format,kept,dropped,decisions,loss,clip_frac,kl,entropy,rollout_s,train_s,pool\n",
            &format!(
                "{},{:.4},{:.4},{:.4},{},{},{},{:.5},{:.4},{:.5},{:.4},{:.1},{:.1},{}\n",
                stats.update, stats.reward, stats.success, stats.format, stats.kept, stats.dropped, stats.decisions, stats.loss, stats.clip_frac, stats.kl, stats.entropy, stats.rollout_s, stats.train_s, stats.pool
            ),
        )?;
        updates_run += 1;
        on_update(&stats);
    }
    let mut w = model.to_weights()?;
    let mut training = reference.config.training.clone();
    let rl = serde_json::json!({
        "command": command,
        "grpo_preset": ckpt.preset,
        "seed": seed,
        "init": init_name,
        "updates": ckpt.update,
        "pool": ckpt.pool,
        "crate_version": env!("CARGO_PKG_VERSION"),
    });
    match training.as_object_mut() {
        Some(o) => {
            o.insert("grpo".into(), rl);
        }
        None => training = serde_json::json!({ "sft": training, "grpo": rl }),
    }
    w.config.training = training;
    super::train::write_final(&mut w, out)?;
    Ok(Trained { weights: w, history: ckpt.history, updates_run })
}

/// Appends `text` to `path`, writing `header` first when the file is new; a rerun that resumes
/// appends after the rows of the updates already run.
fn append(path: &Path, header: &str, text: &str) -> Result<()> {
    use std::io::Write;
    let fresh = !path.exists();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| io(path, e))?;
    if fresh {
        f.write_all(header.as_bytes()).map_err(|e| io(path, e))?;
    }
    f.write_all(text.as_bytes()).map_err(|e| io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advantages_are_standardised_within_the_group_and_flat_groups_are_dropped() {
        // Rewards 1, 0, 0, 1.4: mean 0.6, population sd sqrt((0.16 + 0.36 + 0.36 + 0.64) / 4) = sqrt(0.38).
        let a = advantages(&[1.0, 0.0, 0.0, 1.4]).unwrap();
        let sd = 0.38f32.sqrt();
        for (got, want) in a.iter().zip([0.4 / sd, -0.6 / sd, -0.6 / sd, 0.8 / sd]) {
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        }
        assert!(a.iter().sum::<f32>().abs() < 1e-5);
        assert_eq!(advantages(&[0.4, 0.4, 0.4]), None, "a group with one reward carries no signal");
        assert_eq!(advantages(&[1.0]), None);
        assert_eq!(advantages(&[1.0, 0.0]), Some(vec![1.0, -1.0]));
        // Filtering on success drops a group where only the format reward varies; on reward it
        // keeps it; a group with a success and a failure is kept by both.
        let format_only = [0.4, 0.39, 0.4, 0.4];
        assert!(group_advantages("reward", &format_only, &[false; 4]).is_some());
        assert_eq!(group_advantages("success", &format_only, &[false; 4]), None);
        assert_eq!(group_advantages("success", &[1.4, 1.4], &[true; 2]), None);
        let mixed = [1.4, 0.4, 0.39, 0.4];
        assert_eq!(group_advantages("success", &mixed, &[true, false, false, false]), advantages(&mixed));
        assert_eq!(group_advantages("reward", &[0.4; 4], &[false; 4]), None);
    }

    fn grad_of(logp: f32, old: f32, adv: f32) -> (f32, f32, f32) {
        let device = Device::flex().autodiff();
        let x = Tensor::<1>::from_data(TensorData::new(vec![logp], [1]), &device).require_grad();
        let (loss, clip) = surrogate(x.clone(), &[old], &[adv], &[1.0], 0.2, 0.28);
        let v = scalar(&loss);
        let g = x.grad(&loss.backward()).map(|g| g.into_data().as_slice::<f32>().unwrap()[0]).unwrap_or(0.0);
        (v, g, clip)
    }

    #[test]
    fn the_clipped_surrogate_on_hand_cases_at_both_clip_edges() {
        let ln = |r: f32| r.ln();
        // Inside the range: loss −ρ·A, gradient in logp −ρ·A (a positive advantage is pushed up).
        let (v, g, c) = grad_of(ln(1.1), 0.0, 2.0);
        assert!((v + 2.2).abs() < 1e-5 && (g + 2.2).abs() < 1e-4 && c == 0.0, "{v} {g} {c}");
        let (v, g, _) = grad_of(ln(0.9), 0.0, -1.0);
        assert!((v - 0.9).abs() < 1e-5 && (g - 0.9).abs() < 1e-4, "{v} {g}");
        // Above 1 + ε_high with A > 0: clipped at 1.28, no gradient.
        let (v, g, c) = grad_of(ln(1.5), 0.0, 1.0);
        assert!((v + 1.28).abs() < 1e-5 && g.abs() < 1e-7 && c == 1.0, "{v} {g} {c}");
        // Above 1 + ε_high with A < 0: the unclipped term is the minimum, and it is pushed down.
        let (v, g, _) = grad_of(ln(1.5), 0.0, -1.0);
        assert!((v - 1.5).abs() < 1e-5 && (g - 1.5).abs() < 1e-4, "{v} {g}");
        // Below 1 − ε_low with A < 0: clipped at 0.8, no gradient.
        let (v, g, c) = grad_of(ln(0.5), 0.0, -1.0);
        assert!((v - 0.8).abs() < 1e-5 && g.abs() < 1e-7 && c == 1.0, "{v} {g} {c}");
        // Below 1 − ε_low with A > 0: unclipped, pushed up.
        let (v, g, _) = grad_of(ln(0.5), 0.0, 1.0);
        assert!((v + 0.5).abs() < 1e-5 && (g + 0.5).abs() < 1e-4, "{v} {g}");
        // The ratio is exp(logp − old), not of logp alone.
        let (v, ..) = grad_of(0.3 + ln(1.1), 0.3, 1.0);
        assert!((v + 1.1).abs() < 1e-5);
    }

    #[test]
    fn the_kl_term_is_zero_where_the_policy_equals_the_reference() {
        let device = Device::flex();
        let lp = [-0.5f32, -2.0, -0.1];
        let t = Tensor::<1>::from_data(TensorData::new(lp.to_vec(), [3]), &device);
        assert!(scalar(&kl_k3(t.clone(), &lp, &[1.0; 3])).abs() < 1e-7);
        // Elsewhere positive: d = ref − logp = 0.5 on one token → e^0.5 − 0.5 − 1, over 3 tokens.
        let k = scalar(&kl_k3(t, &[0.0, -2.0, -0.1], &[1.0; 3]));
        assert!((k - (0.5f32.exp() - 1.5) / 3.0).abs() < 1e-6, "{k}");
    }

    #[test]
    fn the_format_reward_is_the_share_of_schema_passing_chains_of_thought() {
        let vocab = super::super::tokens::Vocab::cot(["reach the red cube", "grasp the red cube"]);
        let good = vocab.encode_cot("<think>reach the red cube</think><subtask>grasp the red cube</subtask>").unwrap();
        let think = vocab.tag("<think>");
        let end = vocab.tag("</subtask>");
        // No </think> and no <subtask>: malformed.
        let bad = vec![think, good[1], good[2], end];
        let empty = vec![think, vocab.tag("</think>")];
        assert_eq!(format_reward(&vocab, std::slice::from_ref(&good)), 1.0);
        assert_eq!(format_reward(&vocab, &[good.clone(), bad.clone()]), 0.5);
        assert_eq!(format_reward(&vocab, &[bad, empty]), 0.0);
        assert_eq!(format_reward(&vocab, &[]), 0.0);
    }

    #[test]
    fn presets_refuse_values_out_of_range_by_flag() {
        let base = Preset::named("tiny").unwrap();
        base.check().unwrap();
        Preset::named("default").unwrap().check().unwrap();
        for (p, flag) in [
            (Preset { group: 1, ..base.clone() }, "--group"),
            (Preset { filter: "none".into(), ..base.clone() }, "--filter"),
            (Preset { pool_low: 0.5, pool_high: 0.4, ..base.clone() }, "--pool-low"),
            (Preset { action_temp: 0.0, ..base.clone() }, "--action-temp"),
            (Preset { clip_high: 1.5, ..base.clone() }, "--clip-high"),
            (Preset { beta: -1.0, ..base.clone() }, "--beta"),
            (Preset { updates: 0, ..base.clone() }, "--updates"),
            (Preset { minibatch: 0, ..base.clone() }, "--minibatch"),
        ] {
            let e = p.check().unwrap_err().to_string();
            assert!(e.contains(flag), "{e}");
        }
        assert!(Preset::named("huge").unwrap_err().to_string().contains("--preset"));
    }

    /// A committed hybrid, the takeover-long model (a real model whose rollouts write well-formed
    /// CoTs most of the time, but not always at the test's hot CoT temperature, so that groups
    /// differ in their format reward). Not the default: the 9-epoch wide default writes its CoT
    /// well-formed even at 1.6, and its groups carry no signal in these short rollouts.
    fn committed() -> Weights {
        super::super::vla::load_weights(super::super::layout::Decoder::Hybrid, Some(&committed_path())).unwrap()
    }

    fn committed_path() -> String {
        super::super::vla::asset_path("assets/policy/hybrid-takeover-long/weights.bin").display().to_string()
    }

    /// Short rollouts with a hot CoT, so that groups differ in their format reward.
    fn test_preset() -> Preset {
        Preset { groups: 1, group: 4, horizon: 16, cot_temp: 1.6, updates: 2, decisions: 0, minibatch: 4, ..Preset::named("tiny").unwrap() }
    }

    const GROUP: GroupSpec = GroupSpec { suite: Suite::Goal, task: 1, init: INIT_STATES + 7 };

    #[test]
    fn rollouts_are_identical_for_one_and_two_threads() {
        let e = Arc::new(Engine::new(committed()));
        let p = test_preset();
        let a = rollouts(&e, &p, &[GROUP], 5, 0, 1).unwrap();
        let b = rollouts(&e, &p, &[GROUP], 5, 0, 2).unwrap();
        assert_eq!(a.len(), 4);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!((x.hash.as_str(), x.reward, x.seed, x.steps), (y.hash.as_str(), y.reward, y.seed, y.steps));
            assert_eq!(x.decisions.len(), 2, "16 ticks are two decisions of 8");
            for (d, f) in x.decisions.iter().zip(&y.decisions) {
                assert_eq!((&d.cot, &d.bins, &d.image, d.proprio), (&f.cot, &f.bins, &f.image, f.proprio));
            }
        }
        // Members of a group sample differently (their seeds differ), and a rollout is seeded
        // by (run seed, update, group, member) alone.
        assert_ne!(a[0].hash, a[1].hash);
        assert_ne!(rollouts(&e, &p, &[GROUP], 6, 0, 1).unwrap()[0].hash, a[0].hash);
        assert_eq!(rollouts(&e, &p, &[GROUP, GROUP], 5, 0, 2).unwrap()[0].hash, a[0].hash);
    }

    #[test]
    fn an_update_raises_the_rewarded_trajectorys_tokens_and_lowers_the_punished_ones() {
        let w = committed();
        let e = Arc::new(Engine::new(w.clone()));
        let p = test_preset();
        let rolls = rollouts(&e, &p, &[GROUP], 9, 0, 2).unwrap();
        let instr = w.config.instr_vocab.encode(&crate::tasks::find(GROUP.suite, GROUP.task).unwrap().any_instance(GROUP.init).unwrap().instruction);
        let steps: Vec<(&Step, &[u32])> = rolls[0].decisions.iter().chain(&rolls[1].decisions).map(|d| (d, instr.as_slice())).collect();
        let n0 = rolls[0].decisions.len();
        let device = Device::flex().autodiff();
        let mut model = Model::from_weights(&w, &device);
        let t = tokens(&model, &steps);
        let adv: Vec<f32> = t.sample.iter().map(|&i| if i < n0 { 1.0 } else { -1.0 }).collect();
        // Mean log-probability of each trajectory's weighted tokens.
        let means = |m: &Model| {
            let (lp, _) = log_probs(m, &t, p.cot_temp, p.action_temp, &Device::flex());
            let lp = lp.into_data().as_slice::<f32>().unwrap().to_vec();
            let mut s = [(0.0f32, 0.0f32); 2];
            for ((l, &i), w) in lp.iter().zip(&t.sample).zip(&t.weight) {
                let k = usize::from(i >= n0);
                s[k].0 += l * w;
                s[k].1 += w;
            }
            (lp, [s[0].0 / s[0].1, s[1].0 / s[1].1])
        };
        let (old, before) = means(&Model::from_weights(&w, &Device::flex()));
        let mut optim = AdamWConfig::new().init();
        for _ in 0..3 {
            let (lp, _) = log_probs(&model, &t, p.cot_temp, p.action_temp, &device);
            let (loss, _) = surrogate(lp, &old, &adv, &t.weight, p.clip_low, p.clip_high);
            let grads = GradientsParams::from_grads(loss.backward(), &model.net);
            model = model.map_net(|net| optim.step(1e-3, net, grads));
        }
        let (_, after) = means(&Model::from_weights(&model.to_weights().unwrap(), &Device::flex()));
        assert!(after[0] > before[0], "rewarded: {} -> {}", before[0], after[0]);
        assert!(after[1] < before[1], "punished: {} -> {}", before[1], after[1]);
        // The forced last CoT slot and the padding carry no weight; every action token does.
        let a = &w.config.arch;
        assert_eq!(t.weight.len(), steps.len() * (t.batch.cot_len + a.action_tokens()));
        assert!(t.weight[t.weight.len() - steps.len() * a.action_tokens()..].iter().all(|&v| v == 1.0));
    }

    #[test]
    fn masked_groups_roll_out_the_empty_chain_of_thought_and_train_only_their_actions() {
        // The share is drawn per group from the seed: 0 and 1 are all Full and all Mask, a
        // share between gives about that share over many groups, the same draw the same mode.
        assert!((0..64).all(|g| group_mode(3, 1, g, 0.0) == CotMode::Full && group_mode(3, 1, g, 1.0) == CotMode::Mask));
        let masked = (0..400).filter(|&g| group_mode(3, 1, g, 0.3) == CotMode::Mask).count();
        assert!((80..160).contains(&masked), "{masked} of 400 groups masked at a share of 0.3");
        assert_eq!(group_mode(3, 1, 7, 0.3), group_mode(3, 1, 7, 0.3));
        assert!(Preset { mask_share: 1.5, ..test_preset() }.check().unwrap_err().to_string().contains("--mask-share"));

        let w = committed();
        let e = Arc::new(Engine::new(w.clone()));
        let p = Preset { mask_share: 1.0, ..test_preset() };
        let rolls = rollouts(&e, &p, &[GROUP], 5, 0, 2).unwrap();
        let vocab = &w.config.cot_vocab;
        let empty = vec![vocab.tag("<think>"), vocab.tag("</think>")];
        let steps: Vec<&Step> = rolls.iter().flat_map(|r| &r.decisions).collect();
        assert!(!steps.is_empty() && steps.iter().all(|d| d.cot == empty && d.forced_cot), "every decision of a masked group has the forced empty CoT");
        assert!(rolls.iter().all(|r| r.format == 0.0), "an empty CoT fails the schema, the same for every member");
        // No CoT token of a masked decision is trained; every action token is. A Full group's
        // decision, laid out beside it, keeps its CoT weights.
        let full = rollouts(&e, &test_preset(), &[GROUP], 5, 0, 2).unwrap();
        let instr = w.config.instr_vocab.encode(&crate::tasks::find(GROUP.suite, GROUP.task).unwrap().any_instance(GROUP.init).unwrap().instruction);
        let model = Model::from_weights(&w, &Device::flex());
        let mixed: Vec<(&Step, &[u32])> = [&rolls[0].decisions[0], &full[0].decisions[0]].into_iter().map(|d| (d, instr.as_slice())).collect();
        assert!(!full[0].decisions[0].forced_cot);
        let t = tokens(&model, &mixed);
        let nc = t.batch.cot_len;
        assert!(t.weight[..nc].iter().all(|&v| v == 0.0), "the masked decision's CoT is not trained");
        assert!(t.weight[nc..2 * nc].iter().sum::<f32>() > 0.0, "the sampled CoT is");
        assert!(t.weight[2 * nc..].iter().all(|&v| v == 1.0));
    }

    #[test]
    fn a_resumed_run_ends_with_the_weights_of_an_uninterrupted_one() {
        let init = std::path::PathBuf::from(committed_path());
        let base = std::env::temp_dir().join(format!("vla-lab-grpo-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let tasks = [(Suite::Goal, 1), (Suite::Goal, 0)];
        let run = |out: &Path, updates: usize| {
            let preset = Preset { updates, ..test_preset() };
            train(&Job { init: &init, out, preset: &preset, tasks: &tasks, seed: 3, threads: 2, command: "test" }, &mut |_| {}).unwrap()
        };
        let whole = run(&base.join("whole"), 2);
        assert_eq!(whole.updates_run, 2);
        assert!(whole.history.iter().any(|h| h.kept > 0 && h.decisions > 0), "the test needs a group with signal: {:?}", whole.history);
        assert_ne!(whole.weights.tensors, committed().tensors, "an update with signal moves the weights");
        let first = run(&base.join("split"), 1);
        assert_eq!(first.updates_run, 1);
        let rest = run(&base.join("split"), 2);
        assert_eq!(rest.updates_run, 1, "the rerun resumes after update 1");
        let read = |d: &str, f: &str| std::fs::read_to_string(base.join(d).join(f)).unwrap();
        assert_eq!(read("split", "grpo_log.jsonl"), read("whole", "grpo_log.jsonl"));
        assert_eq!(rest.weights.config, whole.weights.config);
        let worst = rest.weights.tensors.iter().flatten().zip(whole.weights.tensors.iter().flatten()).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst == 0.0, "the resumed run's weights differ by up to {worst}");
        // The log's advantages are the group's rewards standardised, recomputable by hand.
        for line in read("whole", "grpo_log.jsonl").lines() {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            for g in v["groups"].as_array().unwrap() {
                let r: Vec<f32> = serde_json::from_value(g["rewards"].clone()).unwrap();
                let a: Option<Vec<f32>> = serde_json::from_value(g["advantages"].clone()).unwrap();
                assert_eq!(a, advantages(&r));
                assert!(g["init"].as_u64().unwrap() as usize >= INIT_STATES, "never an evaluation state");
            }
        }
        assert_eq!(read("whole", "train_log.csv").lines().count(), 3);
        let _ = std::fs::remove_dir_all(&base);
    }
}
