//! Supervised fine-tuning (DeepThinkVLA's SFT stage) on the demonstrations, natively with burn.
//!
//! - Samples: every `frame_stride`-th frame of each successful episode; the target is the next
//!   `chunk` actions (the last action repeated past the episode's end) and the frame's CoT.
//! - Loss: token-level cross-entropy over CoT tokens (causal) and action tokens (hybrid:
//!   bidirectional) in one forward under the decoder's mask.
//! - CoT dropout: with probability `cot_dropout` a sample's CoT is the empty `<think></think>` and
//!   carries no CoT loss, so that Mask CoT is in-distribution.
//! - AdamW, linear warm-up then cosine decay, gradient-norm clipping at 1, seeded: the same data,
//!   preset and seed give the same weights.
//! - A checkpoint after every epoch under `OUT/checkpoint/` (weights, optimiser state, progress);
//!   a rerun of the same command resumes from it.

use super::infer::patchify;
use super::layout::{Decoder, roles};
use super::model::{Batch, Model};
use super::tokens::{ActionBins, COT_TAGS, Vocab};
use super::weights::{Arch, ModelConfig, PROPRIO_DIM, Weights};
use crate::dataset::Dataset;
use crate::rng::Rng;
use crate::scene::ACTION_DIM;
use crate::{Error, Result};
use burn::optim::{AdamWConfig, GradientsParams, grad_clipping::GradientClippingConfig};
use burn::tensor::Device;
use std::path::Path;

/// A training recipe: the network's size and the optimisation.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Preset {
    /// `tiny` or `default`.
    pub name: String,
    /// Width.
    pub d_model: usize,
    /// Blocks.
    pub n_layers: usize,
    /// Heads.
    pub n_heads: usize,
    /// MLP width.
    pub d_ff: usize,
    /// Patch side, pixels.
    pub patch: usize,
    /// Actions per chunk.
    pub chunk: usize,
    /// Bins per action dimension.
    pub bins: usize,
    /// Samples per step.
    pub batch: usize,
    /// Passes over the samples.
    pub epochs: usize,
    /// Every n-th frame of an episode is a sample.
    pub frame_stride: usize,
    /// At most this many episodes (0: all).
    pub max_episodes: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// Warm-up steps.
    pub warmup: usize,
    /// AdamW weight decay.
    pub weight_decay: f32,
    /// Probability that a sample's CoT is dropped (empty).
    pub cot_dropout: f32,
}

impl Preset {
    /// The named preset.
    pub fn named(name: &str) -> Result<Self> {
        match name {
            // CI's smoke test: a handful of episodes, a minute or two on two cores.
            "tiny" => Ok(Self {
                name: name.into(),
                d_model: 32,
                n_layers: 2,
                n_heads: 2,
                d_ff: 64,
                patch: 16,
                chunk: 8,
                bins: 256,
                batch: 8,
                epochs: 80,
                frame_stride: 16,
                max_episodes: 4,
                lr: 1e-2,
                warmup: 10,
                weight_decay: 0.0,
                cot_dropout: 0.3,
            }),
            // The committed weights (README: the measured cost on this machine).
            "default" => Ok(Self {
                name: name.into(),
                d_model: 64,
                n_layers: 3,
                n_heads: 4,
                d_ff: 128,
                patch: 16,
                chunk: 8,
                bins: 256,
                batch: 32,
                epochs: 3,
                frame_stride: 8,
                max_episodes: 0,
                lr: 2e-3,
                warmup: 100,
                weight_decay: 0.01,
                cot_dropout: 0.3,
            }),
            other => Err(Error::invalid("--preset", other, "expected tiny or default")),
        }
    }
}

/// One training sample, in memory.
#[derive(Debug, Clone)]
struct Sample {
    image: Vec<u8>,
    instr: Vec<u32>,
    proprio: [f32; PROPRIO_DIM],
    cot: Vec<u32>,
    bins: Vec<u32>,
}

/// The samples of a dataset and the vocabularies and statistics built from it.
#[derive(Debug)]
pub struct Samples {
    samples: Vec<Sample>,
    /// The model configuration the data implies (vocabularies, bins, normalisation, slots).
    pub config: ModelConfig,
    /// Episodes used.
    pub episodes: usize,
}

impl Samples {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// Reads `data`'s successful episodes into samples for `decoder` under `preset`.
pub fn load_samples(data: &Path, decoder: Decoder, preset: &Preset, threads: usize) -> Result<Samples> {
    let ds = Dataset::open(data)?;
    let meta = &ds.meta;
    if meta.image[0] != meta.image[1] || meta.image[0] % preset.patch != 0 {
        return Err(Error::Data { file: data.join("dataset.json").display().to_string(), reason: format!("image {:?} is not square or not a multiple of the patch {}", meta.image, preset.patch) });
    }
    let mut chosen: Vec<usize> = (0..meta.episodes.len()).filter(|&i| meta.episodes[i].success).collect();
    if chosen.is_empty() {
        return Err(Error::Data { file: data.join("dataset.json").display().to_string(), reason: "no successful episode to learn from".into() });
    }
    if preset.max_episodes > 0 && chosen.len() > preset.max_episodes {
        // Spread over the dataset (every suite and task), not the first few.
        let step = chosen.len() as f64 / preset.max_episodes as f64;
        chosen = (0..preset.max_episodes).map(|i| chosen[(i as f64 * step) as usize]).collect();
    }
    let episodes = crate::par::map_indexed(chosen.len(), threads, &|| Ok(()), &|_, i| ds.episode(chosen[i]), &|_| {})?;

    let instr_vocab = Vocab::instructions();
    let mut texts: Vec<String> = Vec::new();
    for ep in &episodes {
        for c in &ep.cot_table {
            let (t, s) = crate::expert::cot::check(c).map_err(|r| Error::Data { file: data.display().to_string(), reason: format!("a CoT fails the schema ({r}): {c}") })?;
            texts.push(t.to_string());
            texts.push(s.to_string());
        }
    }
    let cot_vocab = Vocab::cot(texts.iter().map(String::as_str));
    let bins = ActionBins::from_stats(&meta.action_stats, preset.bins)?;
    let instr_len = crate::tasks::all_tasks().iter().map(|t| instr_vocab.encode(&t.instruction).len()).max().unwrap_or(1);

    let h = preset.chunk;
    let mut samples = Vec::new();
    let (mut cot_max, mut cot_sum) = (2usize, 0usize);
    for (ep, &i) in episodes.iter().zip(&chosen) {
        let instr = instr_vocab.encode(&meta.episodes[i].instruction);
        let cot_ids: Vec<Vec<u32>> = ep.cot_table.iter().map(|c| cot_vocab.encode_cot(c)).collect::<Result<_>>()?;
        for t in (0..ep.ticks).step_by(preset.frame_stride.max(1)) {
            let mut b = Vec::with_capacity(h * ACTION_DIM);
            for k in 0..h {
                let tt = (t + k).min(ep.ticks - 1);
                b.extend(bins.encode(&ep.actions[tt * ACTION_DIM..(tt + 1) * ACTION_DIM]));
            }
            let mut proprio = [0.0; PROPRIO_DIM];
            proprio.copy_from_slice(&ep.proprio[t * PROPRIO_DIM..(t + 1) * PROPRIO_DIM]);
            let cot = cot_ids[ep.cot[t] as usize].clone();
            cot_max = cot_max.max(cot.len());
            cot_sum += cot.len();
            samples.push(Sample { image: ep.image(t).to_vec(), instr: instr.clone(), proprio, cot, bins: b });
        }
    }
    let mean_cot_len = (cot_sum as f64 / samples.len().max(1) as f64).round() as usize;
    let arch = Arch {
        decoder,
        d_model: preset.d_model,
        n_layers: preset.n_layers,
        n_heads: preset.n_heads,
        d_ff: preset.d_ff,
        image: meta.image[0],
        patch: preset.patch,
        instr_len,
        cot_len: if decoder.has_cot() { cot_max } else { 0 },
        chunk: h,
        bins: preset.bins,
    };
    let config = ModelConfig {
        arch,
        instr_vocab,
        cot_vocab,
        action_bins: bins,
        proprio_mean: meta.proprio_stats.mean.clone(),
        proprio_std: meta.proprio_stats.std.clone(),
        mean_cot_len,
        training: serde_json::Value::Null,
    };
    Ok(Samples { samples, config, episodes: episodes.len() })
}

/// Builds the padded batch of `idx` (CoT dropped where `drop` says).
fn batch(samples: &Samples, idx: &[usize], drop: &[bool]) -> Batch {
    let c = &samples.config;
    let a = &c.arch;
    let n_act = a.action_tokens();
    let think = c.cot_vocab.tag(COT_TAGS[0]);
    let end_think = c.cot_vocab.tag(COT_TAGS[1]);
    let mut b = Batch { b: idx.len(), ..Default::default() };
    for (&i, &dropped) in idx.iter().zip(drop) {
        let s = &samples.samples[i];
        b.patches.extend(patchify(&s.image, a.image, a.patch));
        let n_instr = s.instr.len().min(a.instr_len);
        b.instr.extend(s.instr[..n_instr].iter().map(|&v| i64::from(v)));
        b.instr.extend(std::iter::repeat_n(0, a.instr_len - n_instr));
        for d in 0..PROPRIO_DIM {
            b.proprio.push((s.proprio[d] - c.proprio_mean[d]) / c.proprio_std[d].max(1e-6));
        }
        let cot: Vec<u32> = if !a.decoder.has_cot() {
            Vec::new()
        } else if dropped {
            vec![think, end_think]
        } else {
            s.cot[..s.cot.len().min(a.cot_len)].to_vec()
        };
        for k in 0..a.cot_len {
            b.cot.push(cot.get(k).map_or(0, |&v| i64::from(v)));
            let target = if dropped { None } else { cot.get(k + 1) };
            b.cot_target.push(target.map_or(0, |&v| i64::from(v)));
            b.cot_weight.push(if target.is_some() { 1.0 } else { 0.0 });
        }
        b.act_target.extend(s.bins.iter().map(|&v| i64::from(v)));
        b.act_in.push(a.bins as i64);
        b.act_in.extend(s.bins[..n_act - 1].iter().map(|&v| i64::from(v)));
        let pad: Vec<bool> = (0..a.prefix_len()).map(|k| k >= a.patches() + n_instr && k < a.patches() + a.instr_len).collect();
        b.roles.push(roles(a.prefix_len(), &pad, cot.len(), a.cot_len - cot.len(), n_act));
    }
    b
}

/// Learning rate at `step` of `total`: linear warm-up, then cosine decay to 10 % of the peak.
pub fn learning_rate(p: &Preset, step: usize, total: usize) -> f64 {
    if step < p.warmup {
        return p.lr * (step + 1) as f64 / p.warmup as f64;
    }
    let f = (step - p.warmup) as f64 / (total - p.warmup).max(1) as f64;
    p.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * f.min(1.0)).cos()))
}

/// What the training loop reports after each step.
#[derive(Debug, Clone, Copy)]
pub struct StepInfo {
    /// Steps done.
    pub step: usize,
    /// Steps in all.
    pub total: usize,
    /// Epoch of this step.
    pub epoch: usize,
    /// Loss of this step.
    pub loss: f32,
    /// CoT part.
    pub cot: f32,
    /// Action part.
    pub act: f32,
}

/// A finished (or resumed and finished) run.
#[derive(Debug)]
pub struct Trained {
    /// The final weights, rounded to f16 as `OUT/weights.bin` stores them.
    pub weights: Weights,
    /// Mean loss of the first and the last epoch.
    pub first_epoch_loss: f32,
    /// Mean loss of the last epoch.
    pub last_epoch_loss: f32,
    /// Samples per epoch.
    pub samples: usize,
    /// Steps run in this invocation (fewer than all when it resumed).
    pub steps_run: usize,
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Checkpoint {
    epoch: usize,
    step: usize,
    preset: Preset,
    decoder: Decoder,
    seed: u64,
    data: String,
    epoch_losses: Vec<f32>,
    /// Samples per epoch and episodes used (for the final record when a finished run is rerun).
    #[serde(default)]
    samples: usize,
    #[serde(default)]
    episodes: usize,
}

/// An I/O failure on `p`, named.
fn io(p: &Path, e: std::io::Error) -> Error {
    Error::Data { file: p.display().to_string(), reason: e.to_string() }
}

/// One training run's settings.
#[derive(Debug, Clone, Copy)]
pub struct Job<'a> {
    /// The dataset directory.
    pub data: &'a Path,
    /// Where the weights, config, log and checkpoint go.
    pub out: &'a Path,
    /// The decoder to train.
    pub decoder: Decoder,
    /// The recipe.
    pub preset: &'a Preset,
    /// Seeds initialisation, shuffling and CoT dropout.
    pub seed: u64,
    /// Threads for loading the dataset.
    pub threads: usize,
    /// The command line, recorded in the weights.
    pub command: &'a str,
}

/// Trains `job.decoder` with `job.preset` on `job.data`, writing to `job.out`. Resumes from
/// `out/checkpoint/` when it holds a run of the same settings.
pub fn train(job: &Job<'_>, on_step: &mut dyn FnMut(&StepInfo)) -> Result<Trained> {
    let Job { data, out, decoder, preset, seed, threads, command } = *job;
    let ckpt_dir = out.join("checkpoint");
    std::fs::create_dir_all(&ckpt_dir).map_err(|e| io(&ckpt_dir, e))?;
    let state_path = ckpt_dir.join("state.json");
    let data_name = data.display().to_string();
    let resumed = match std::fs::read_to_string(&state_path) {
        Err(_) => None,
        Ok(text) => {
            let old: Checkpoint = serde_json::from_str(&text).map_err(|e| Error::Data { file: state_path.display().to_string(), reason: e.to_string() })?;
            if old.preset == *preset && old.decoder == decoder && old.seed == seed && old.data == data_name {
                Some(old)
            } else {
                eprintln!("ignoring {}: it is from a run with other settings", ckpt_dir.display());
                None
            }
        }
    };
    // A finished run rerun: nothing to train, so the dataset is not even read.
    if let Some(done) = resumed.as_ref().filter(|c| c.epoch >= preset.epochs) {
        let w = Weights::load(&ckpt_dir.join("weights.bin"))?;
        eprintln!("{} holds a finished run; writing its final weights", ckpt_dir.display());
        return finish(w, done, command, out, 0);
    }
    let samples = load_samples(data, decoder, preset, threads)?;
    let device = Device::flex().autodiff();
    device.seed(seed);
    let n = samples.len();
    let steps_per_epoch = n.div_ceil(preset.batch);
    let total = steps_per_epoch * preset.epochs;
    let mut optim = AdamWConfig::new().with_weight_decay(preset.weight_decay).with_grad_clipping(Some(GradientClippingConfig::Norm(1.0))).init();
    let mut ckpt = Checkpoint { epoch: 0, step: 0, preset: preset.clone(), decoder, seed, data: data_name.clone(), epoch_losses: Vec::new(), samples: n, episodes: samples.episodes };
    let mut weights = Weights::init(samples.config.clone(), &mut Rng::new(seed))?;
    if let Some(old) = resumed {
        let w = Weights::load(&ckpt_dir.join("weights.bin"))?;
        if w.config.arch != samples.config.arch {
            return Err(Error::Data { file: ckpt_dir.join("weights.bin").display().to_string(), reason: "the checkpoint's architecture differs from this run's".into() });
        }
        weights = w;
        optim = optim.load(ckpt_dir.join("optim.bin")).map_err(|e| Error::Data { file: ckpt_dir.join("optim.bin").display().to_string(), reason: format!("{e:?}") })?;
        eprintln!("resuming from {} (epoch {} of {})", ckpt_dir.display(), old.epoch, preset.epochs);
        ckpt = Checkpoint { samples: n, episodes: samples.episodes, ..old };
    }
    let mut model = Model::from_weights(&weights, &device);
    let mut steps_run = 0;
    let mut log = String::new();
    for epoch in ckpt.epoch..preset.epochs {
        let mut rng = Rng::new(seed).split(1 + epoch as u64);
        let mut order: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let drop: Vec<bool> = (0..n).map(|_| decoder.has_cot() && rng.unit() < preset.cot_dropout).collect();
        let mut sum = 0.0f64;
        for (k, idx) in order.chunks(preset.batch).enumerate() {
            let step = epoch * steps_per_epoch + k;
            let dr: Vec<bool> = idx.iter().map(|&i| drop[i]).collect();
            let b = batch(&samples, idx, &dr);
            let (loss, cot, act) = model.loss(&b, &device);
            let value = super::model::scalar(&loss);
            if !value.is_finite() {
                return Err(Error::Data { file: data_name.clone(), reason: format!("the loss became {value} at step {step}; lower the learning rate") });
            }
            let grads = GradientsParams::from_grads(loss.backward(), &model.net);
            let lr = learning_rate(preset, step, total);
            model = model.map_net(|net| optim.step(lr, net, grads));
            sum += f64::from(value);
            steps_run += 1;
            log.push_str(&format!("{step},{epoch},{lr:.6},{value:.5},{cot:.5},{act:.5}\n"));
            on_step(&StepInfo { step: step + 1, total, epoch, loss: value, cot, act });
        }
        ckpt.epoch_losses.push((sum / steps_per_epoch as f64) as f32);
        ckpt.epoch = epoch + 1;
        ckpt.step = (epoch + 1) * steps_per_epoch;
        model.to_weights()?.save(&ckpt_dir.join("weights.bin"))?;
        optim.save(ckpt_dir.join("optim.bin")).map_err(|e| Error::Data { file: ckpt_dir.join("optim.bin").display().to_string(), reason: format!("{e:?}") })?;
        std::fs::write(&state_path, serde_json::to_string_pretty(&ckpt).expect("serialises")).map_err(|e| io(&state_path, e))?;
        let log_path = out.join("train_log.csv");
        let mut prev = std::fs::read_to_string(&log_path).unwrap_or_else(|_| "step,epoch,lr,loss,cot_loss,action_loss\n".into());
        prev.push_str(&log);
        log.clear();
        std::fs::write(&log_path, prev).map_err(|e| io(&log_path, e))?;
    }
    finish(model.to_weights()?, &ckpt, command, out, steps_run)
}

/// Writes the final files of a run whose last checkpoint is `ckpt`: `weights.bin` (f16, with the
/// training record), `config.json`.
fn finish(mut w: Weights, ckpt: &Checkpoint, command: &str, out: &Path, steps_run: usize) -> Result<Trained> {
    let steps = ckpt.samples.div_ceil(ckpt.preset.batch) * ckpt.preset.epochs;
    w.config.training = serde_json::json!({
        "command": command,
        "preset": ckpt.preset,
        "seed": ckpt.seed,
        "episodes": ckpt.episodes,
        "samples": ckpt.samples,
        "steps": steps,
        "epoch_losses": ckpt.epoch_losses,
        "crate_version": env!("CARGO_PKG_VERSION"),
    });
    // The committed file is f16; round here so the returned weights are exactly what it holds.
    w.round_to_f16();
    w.save_as(&out.join("weights.bin"), super::weights::Dtype::F16)?;
    let cfg_path = out.join("config.json");
    let mut shown = serde_json::to_value(&w.config).expect("serialises");
    shown["parameters"] = serde_json::json!(w.parameters());
    std::fs::write(&cfg_path, serde_json::to_string_pretty(&shown).expect("serialises")).map_err(|e| io(&cfg_path, e))?;
    Ok(Trained {
        first_epoch_loss: ckpt.epoch_losses.first().copied().unwrap_or(f32::NAN),
        last_epoch_loss: ckpt.epoch_losses.last().copied().unwrap_or(f32::NAN),
        weights: w,
        samples: ckpt.samples,
        steps_run,
    })
}
