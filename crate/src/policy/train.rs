//! Supervised fine-tuning (DeepThinkVLA's SFT stage) on the demonstrations, natively with burn.
//!
//! - Samples: frames of the successful nominal demonstrations (never an evaluation initial
//!   state: the dataset is refused otherwise), every `frame_stride`-th from an offset drawn per
//!   epoch and episode, plus extra copies of the frames near a gripper change; the target is the
//!   next `chunk` labels (the expert's clean commands; the last repeated past the episode's end)
//!   and the frame's CoT; in a policy episode that stores the expert's plans (`data rollouts
//!   --plan`), the plan from the frame's state.
//! - Loss: token-level cross-entropy over CoT tokens (causal) and action tokens (hybrid:
//!   bidirectional) in one forward under the decoder's mask.
//! - CoT dropout: with probability `cot_dropout` a sample's CoT is the empty `<think></think>` and
//!   carries no CoT loss, so that Mask CoT is in-distribution.
//! - AdamW, linear warm-up then cosine decay, gradient-norm clipping at 1, seeded: the same data,
//!   preset and seed give the same weights.
//! - A checkpoint after every epoch under `OUT/checkpoint/` (weights, optimiser state, progress),
//!   and every `checkpoint_every` steps within one; a rerun of the same command resumes from it,
//!   mid-epoch too (an epoch's sample order and CoT dropout are drawn from the seed and the
//!   epoch, so the resumed run skips the batches already taken and ends with the uninterrupted
//!   run's weights bit for bit).

use super::infer::chw;
use crate::numeric::patchify;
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

/// Most objects an instruction names (a long-suite task: two placements, four objects): the
/// slots of the auxiliary localisation head.
pub const AUX_OBJECTS: usize = 4;

/// The objects whose image positions the first agent-view keypoints are trained onto with
/// `--keypoint-weight` (keypoint `i` onto object `i`, where the scene holds it): every movable
/// object a colour names alone (the spatial suite's two red cubes do not), then the containers.
/// The probe found no keypoint on any cube or can before (README, "The encoder does not see the
/// small objects").
pub const KEYPOINT_OBJECTS: [&str; 8] = ["red_cube", "green_cube", "blue_cube", "yellow_can", "white_can", "bowl", "plate", "basket"];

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
    /// Wrist-view patch side, pixels (0: the model reads no wrist view).
    pub wrist_patch: usize,
    /// Keypoints per view of the convolutional stem (0: patches only).
    #[serde(default)]
    pub keypoints: usize,
    /// Whether the instruction conditions the keypoint stem (FiLM).
    #[serde(default)]
    pub film: bool,
    /// Objects of the instruction whose positions relative to the hand a training-only head
    /// regresses (0: no auxiliary loss); see [`Arch::aux`].
    #[serde(default)]
    pub aux: usize,
    /// Weight of that regression's loss (mean squared error in decimetres) beside the
    /// cross-entropies.
    #[serde(default)]
    pub aux_weight: f32,
    /// Actions per chunk.
    pub chunk: usize,
    /// Bins per action dimension.
    pub bins: usize,
    /// Samples per step.
    pub batch: usize,
    /// Passes over the samples.
    pub epochs: usize,
    /// Every n-th frame of an episode is a sample in one epoch (from a random offset per epoch).
    pub frame_stride: usize,
    /// Frames within this many ticks of a gripper change count as near it.
    pub gripper_window: usize,
    /// Extra copies per epoch of each frame near a gripper change (0: none): the closing and the
    /// opening are a few frames of each episode and decide the grasp.
    pub gripper_oversample: usize,
    /// Extra copies per epoch of each demonstration's first frame (0: none): the one frame
    /// where only the instruction and the image say which object is meant (from the next on,
    /// where the hand is heading says it too), and the one the policy's first decision sees.
    #[serde(default)]
    pub initial_oversample: usize,
    /// Which episodes' first frames `initial_oversample` copies: every learned episode's first
    /// recorded frame (`Recorded`, the default and the recipe of the models committed before
    /// 2026-12-22's tenth session), or only those of episodes recorded from the task's initial
    /// scene (`Scene`). A takeover episode's first frame is wherever the roll-in left the arm, and
    /// one whose roll-in already succeeded is a single *finish* frame: 58 of them on the pressed
    /// button and 50 on the open drawer in `/tmp/ds_ct4`.
    #[serde(default)]
    pub initial_frames: InitialFrames,
    /// At most this many episodes (0: all).
    pub max_episodes: usize,
    /// Which episodes are learned from (`train sft --episodes`): the demonstrations (`expert`,
    /// the default), or with them the episodes of `vla-lab data rollouts` (`all`), the policy's
    /// own states labelled by the expert (DAgger).
    #[serde(default = "expert_episodes")]
    pub episodes: crate::dataset::EpisodeSet,
    /// Peak learning rate.
    pub lr: f64,
    /// Warm-up steps.
    pub warmup: usize,
    /// AdamW weight decay.
    pub weight_decay: f32,
    /// Probability that a sample's CoT is dropped (empty).
    pub cot_dropout: f32,
    /// Weight of the location tags' tokens in the CoT loss (`red cube (left - front )`: the
    /// words after `(` up to and including `)`), the others 1: the tag is where the chain of
    /// thought grounds the named object in the image, and the action pass follows it.
    #[serde(default = "unit_weight")]
    pub tag_weight: f32,
    /// Weight of the keypoint loss: the first agent-view keypoints' squared distance from the
    /// image positions of [`KEYPOINT_OBJECTS`] (0: none; older configs have none).
    #[serde(default)]
    pub keypoint_weight: f32,
}

/// Whose first frames [`Preset::initial_oversample`] copies (`train sft --initial-frames`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitialFrames {
    /// Every learned episode's first recorded frame, a takeover's too.
    #[default]
    Recorded,
    /// Only the first frames of episodes recorded from the task's initial scene (roll-in 0).
    Scene,
}

impl InitialFrames {
    /// Parses the CLI's spelling.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "recorded" => Some(Self::Recorded),
            "scene" => Some(Self::Scene),
            _ => None,
        }
    }
}

fn unit_weight() -> f32 {
    1.0
}

fn expert_episodes() -> crate::dataset::EpisodeSet {
    crate::dataset::EpisodeSet::Expert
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
                wrist_patch: 8,
                keypoints: 4,
                film: true,
                aux: 0,
                aux_weight: 0.0,
                chunk: 8,
                bins: 256,
                batch: 8,
                epochs: 80,
                frame_stride: 16,
                gripper_window: 3,
                gripper_oversample: 1,
                initial_oversample: 0,
                initial_frames: InitialFrames::Recorded,
                max_episodes: 4,
                episodes: crate::dataset::EpisodeSet::Expert,
                lr: 1e-2,
                warmup: 10,
                weight_decay: 0.0,
                cot_dropout: 0.3,
                tag_weight: 1.0,
                keypoint_weight: 0.0,
            }),
            // The committed weights (README: the measured cost on this machine).
            "default" => Ok(Self {
                name: name.into(),
                d_model: 64,
                n_layers: 3,
                n_heads: 4,
                d_ff: 128,
                patch: 16,
                // 16 wrist tokens of 8×8 px from the 32×32 wrist view.
                wrist_patch: 8,
                // 16 keypoints per view from the conv stem's spatial softmax: the patches alone
                // left the policy unable to tell on which side of the hand the object is.
                keypoints: 16,
                // FiLM off: with it the same run scored 3.8 % against 5.0 % without (paired
                // −1.2, interval −2.9…+0.4; README, Table 4), so it is the `film` preset.
                film: false,
                aux: 0,
                aux_weight: 0.0,
                chunk: 8,
                bins: 256,
                batch: 32,
                epochs: 3,
                frame_stride: 8,
                gripper_window: 3,
                gripper_oversample: 1,
                initial_oversample: 0,
                initial_frames: InitialFrames::Recorded,
                max_episodes: 0,
                episodes: crate::dataset::EpisodeSet::Expert,
                lr: 2e-3,
                warmup: 100,
                weight_decay: 0.01,
                cot_dropout: 0.3,
                tag_weight: 1.0,
                keypoint_weight: 0.0,
            }),
            // The default network trained twice as long (6 epochs, each frame seen about
            // 0.75 times): the default run is still underfitting when its schedule ends. About
            // 95 minutes on one core (5 800 s measured); it resumes from its per-epoch checkpoint.
            // It fits its own frames better, and is not better closed loop (README, Table 4).
            "long" => Ok(Self { name: name.into(), epochs: 6, ..Self::named("default")? }),
            // The default with the instruction conditioning the keypoint stem (FiLM): the
            // ablation row of README's Table 4.
            "film" => Ok(Self { name: name.into(), film: true, ..Self::named("default")? }),
            // The default with the auxiliary localisation loss: the network must say where the
            // instruction's objects are relative to the hand (the trace of README's Table 4: a
            // clean grasp of the wrong cube).
            "aux" => Ok(Self { name: name.into(), aux: AUX_OBJECTS, aux_weight: 1.0, ..Self::named("default")? }),
            // The auxiliary loss and the long schedule together (6 epochs).
            "aux-long" => Ok(Self { name: name.into(), epochs: 6, ..Self::named("aux")? }),
            // A wider network (d_model 96, d_ff 192): the lever issue 12
            // names after the aux head showed that capacity binds at d_model 64. Native only
            // until the page fetches weights lazily (the page's size budget).
            "wide" => Ok(Self { name: name.into(), d_model: 96, d_ff: 192, ..Self::named("default")? }),
            // The wide network with FiLM: the instruction scales and shifts the keypoint stems'
            // channels. Meant to continue a trained wide model (`--init`, its FiLM tables then
            // start at zero): the object suite's binding of the named colour to the object
            // (README, "The default on its own training layouts").
            "wide-film" => Ok(Self { name: name.into(), film: true, ..Self::named("wide")? }),
            other => Err(Error::invalid("--preset", other, "expected tiny, default, long, film, aux, aux-long, wide or wide-film")),
        }
    }
}

/// One demonstration in memory, with what its samples need precomputed.
#[derive(Debug)]
struct Demo {
    ep: crate::dataset::Episode,
    instr: Vec<u32>,
    /// Token ids of each distinct CoT string of the episode.
    cot_ids: Vec<Vec<u32>>,
    /// The label's bin per tick and dimension, `[T][7]`.
    bins: Vec<u32>,
    /// The bins of the expert's plan from each tick, `[T][chunk][7]`, where the episode stores
    /// plans ([`crate::dataset::Episode::plans`]: the policy's own episodes); empty otherwise,
    /// and the chunk is then the labels of the ticks that follow.
    plan_bins: Vec<u32>,
    /// The auxiliary targets, `[T][aux][3]`: each of the instruction's objects relative to the
    /// TCP, decimetres (empty without the auxiliary head).
    aux: Vec<f32>,
    /// Which of the `aux` slots hold an object, `[aux]`.
    aux_mask: Vec<f32>,
    /// The keypoint targets, `[T][KEYPOINT_OBJECTS][2]`: each object's centre in the agent view,
    /// (x, y) in (−1, 1) from left to right and top to bottom (empty without the keypoint loss).
    kp: Vec<f32>,
    /// Which of [`KEYPOINT_OBJECTS`] the episode's scene holds, `[KEYPOINT_OBJECTS]`.
    kp_mask: Vec<f32>,
    /// Where [`Keep::Epochs`] compacted the images: per tick, the slot of its agent-view and wrist
    /// images in `ep.images` and `ep.wrist`, [`DROPPED`] for a frame no epoch of the run samples;
    /// empty when every frame is kept (`ep`'s images are then indexed by tick).
    slots: Vec<u32>,
}

/// A tick whose images [`Keep::Epochs`] did not keep.
const DROPPED: u32 = u32::MAX;

impl Demo {
    /// Tick `t`'s slot in the (possibly compacted) images.
    fn slot(&self, t: usize) -> usize {
        match self.slots.get(t) {
            None => t,
            Some(&DROPPED) => panic!("tick {t}'s images were not kept: no epoch of this run samples it"),
            Some(&s) => s as usize,
        }
    }
    /// The agent-view image of tick `t`.
    fn image(&self, t: usize) -> &[u8] {
        self.ep.image(self.slot(t))
    }
    /// The wrist image of tick `t`.
    fn wrist(&self, t: usize) -> &[u8] {
        self.ep.wrist(self.slot(t))
    }
}

/// Which frames' images [`load_samples`] keeps in memory. The images are nearly all of a
/// dataset's memory (15.4 of about 16 KB a frame), and an epoch samples one frame in
/// [`Preset::frame_stride`] (from an offset drawn per epoch and demonstration) besides the
/// oversampled ones, so a run of fewer epochs than the stride needs a fraction of them.
#[derive(Debug, Clone, PartialEq)]
pub enum Keep {
    /// Every frame's.
    All,
    /// Only the frames that epochs `epochs` of a run with `seed` can sample ([`Samples::epoch`]'s
    /// offsets for each, every first frame and every frame near a gripper change); every frame's
    /// when the epochs cover every offset.
    Epochs {
        /// The run's seed (`train sft --seed`).
        seed: u64,
        /// The epochs the run trains (from a checkpoint's on).
        epochs: std::ops::Range<usize>,
    },
}

/// The per-epoch offset of each of `demos` demonstrations for the epochs of `keep` (as
/// [`Samples::epoch`] draws them, [`demo_offsets`]), or `None` where every frame is kept.
fn kept_offsets(keep: &Keep, demos: usize, stride: usize) -> Option<Vec<Vec<usize>>> {
    match keep {
        Keep::Epochs { seed, epochs } if epochs.len() < stride => Some(
            epochs
                .clone()
                .map(|e| demo_offsets(&mut epoch_rng(*seed, e), demos, stride))
                .collect(),
        ),
        _ => None,
    }
}

/// Each of `demos` demonstrations' offset in `0..stride` for one epoch: the first draws of the
/// epoch's generator, [`Samples::epoch`]'s and [`kept_offsets`]' alike.
fn demo_offsets(rng: &mut Rng, demos: usize, stride: usize) -> Vec<usize> {
    (0..demos).map(|_| rng.below(stride as u64) as usize).collect()
}

/// The generator of epoch `epoch` of a run with `seed`: its sample order, then its CoT dropout.
fn epoch_rng(seed: u64, epoch: usize) -> Rng {
    Rng::new(seed).split(1 + epoch as u64)
}

/// Whether tick `t` of `ep` lies within `w` ticks of a gripper change (a keyframe after the first
/// tick).
fn near_gripper_change(ep: &crate::dataset::Episode, w: usize, t: usize) -> bool {
    (t.saturating_sub(w)..(t + w + 1).min(ep.ticks)).any(|u| u > 0 && ep.flags[u] & crate::dataset::FLAG_KEYFRAME != 0)
}

/// Drops the images of the ticks `keep` (per tick) rules out from `ep`, and returns each tick's
/// slot in the compacted images ([`Demo::slots`]).
fn compact_images(ep: &mut crate::dataset::Episode, keep: &[bool]) -> Vec<u32> {
    let (n, nw) = (ep.size[0] * ep.size[1] * 3, ep.wrist_size * ep.wrist_size * 3);
    let (mut images, mut wrist) = (Vec::new(), Vec::new());
    let mut next = 0u32;
    let slots = keep
        .iter()
        .enumerate()
        .map(|(t, &k)| {
            if !k {
                return DROPPED;
            }
            images.extend_from_slice(&ep.images[t * n..(t + 1) * n]);
            wrist.extend_from_slice(&ep.wrist[t * nw..(t + 1) * nw]);
            next += 1;
            next - 1
        })
        .collect();
    ep.images = images;
    ep.wrist = wrist;
    slots
}

/// The samples of a dataset and the vocabularies and statistics built from it. A sample is one
/// frame of one demonstration: (episode, tick).
#[derive(Debug)]
pub struct Samples {
    demos: Vec<Demo>,
    /// Frames within [`Preset::gripper_window`] ticks of a gripper change, `(demo, tick)`.
    near_gripper: Vec<(u32, u32)>,
    /// The demonstrations whose first frame [`Preset::initial_oversample`] copies
    /// ([`Preset::initial_frames`]).
    initial: Vec<u32>,
    /// The model configuration the data implies (vocabularies, bins, normalisation, slots).
    pub config: ModelConfig,
    /// Episodes used.
    pub episodes: usize,
    /// Frames in all.
    pub frames: usize,
    /// Samples per epoch ((frames + oversampled gripper-window frames) / stride).
    per_epoch: usize,
}

impl Samples {
    /// Samples per epoch.
    pub fn len(&self) -> usize {
        self.per_epoch
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.per_epoch == 0
    }

    /// Epoch `epoch`'s samples, in training order: from each demonstration the frames `o, o + s,
    /// o + 2s, …` for stride `s` and an offset `o` drawn per epoch and demonstration (every frame
    /// is seen over `s` epochs, none at fixed offsets), plus `gripper_oversample` strided extra
    /// copies of the frames near a gripper change and `initial_oversample` extra copies of each
    /// first frame; shuffled, and cut or cycled to [`Samples::len`] so every
    /// epoch has the same number of steps.
    fn epoch(&self, preset: &Preset, rng: &mut Rng) -> Vec<(u32, u32)> {
        let s = preset.frame_stride.max(1);
        let mut v: Vec<(u32, u32)> = Vec::with_capacity(self.per_epoch);
        for (i, (d, o)) in self.demos.iter().zip(demo_offsets(rng, self.demos.len(), s)).enumerate() {
            v.extend((o..d.ep.ticks).step_by(s).map(|t| (i as u32, t as u32)));
        }
        // Each extra copy of the gripper windows is strided too, from its own offset, so that
        // `gripper_oversample` 1 doubles their weight rather than swamping the epoch.
        for _ in 0..preset.gripper_oversample {
            let o = rng.below(s as u64) as usize;
            v.extend(self.near_gripper.iter().skip(o).step_by(s).copied());
        }
        for _ in 0..preset.initial_oversample {
            v.extend(self.initial.iter().map(|&i| (i, 0)));
        }
        for i in (1..v.len()).rev() {
            v.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let n = v.len();
        (0..self.per_epoch).map(|k| v[k % n.max(1)]).collect()
    }
}

/// Reads `data`'s successful nominal demonstrations into samples for `decoder` under `preset`
/// (failure-mode rollouts are for the world model, even those that happened to succeed).
/// Refuses a dataset that holds an evaluation initial state. `keep` says which frames' images
/// stay in memory.
pub fn load_samples(data: &Path, decoder: Decoder, preset: &Preset, threads: usize, keep: &Keep) -> Result<Samples> {
    let ds = Dataset::open(data)?;
    let meta = &ds.meta;
    let json = data.join("dataset.json").display().to_string();
    crate::dataset::check_held_out(meta, &json)?;
    if meta.image[0] != meta.image[1] || meta.image[0] % preset.patch != 0 {
        return Err(Error::Data { file: json, reason: format!("image {:?} is not square or not a multiple of the patch {}", meta.image, preset.patch) });
    }
    if preset.wrist_patch > 0 && meta.wrist % preset.wrist_patch != 0 {
        return Err(Error::Data { file: json, reason: format!("wrist image {} px is not a multiple of the wrist patch {}", meta.wrist, preset.wrist_patch) });
    }
    let chosen = crate::dataset::learned(meta, preset.episodes, preset.max_episodes);
    if chosen.is_empty() {
        let what = match preset.episodes {
            crate::dataset::EpisodeSet::Policy => "no episode of `vla-lab data rollouts` (policy_episodes=0 in `data check`) to learn from",
            _ => "no successful nominal demonstration to learn from",
        };
        return Err(Error::Data { file: json, reason: what.into() });
    }
    let stride = preset.frame_stride.max(1);
    let offsets = kept_offsets(keep, chosen.len(), stride);
    // Each episode's images are compacted as it is read, so the whole dataset's never are in
    // memory at once.
    let read = |_: &mut (), i: usize| -> Result<(crate::dataset::Episode, Vec<u32>)> {
        let mut ep = ds.episode(chosen[i])?;
        let Some(offsets) = &offsets else { return Ok((ep, Vec::new())) };
        let keep: Vec<bool> = (0..ep.ticks)
            .map(|t| {
                offsets.iter().any(|o| t % stride == o[i])
                    || (t == 0 && preset.initial_oversample > 0)
                    || (preset.gripper_oversample > 0 && near_gripper_change(&ep, preset.gripper_window, t))
            })
            .collect();
        let slots = compact_images(&mut ep, &keep);
        Ok((ep, slots))
    };
    let episodes = crate::par::map_indexed(chosen.len(), threads, &|| Ok(()), &read, &|_| {})?;

    let instr_vocab = Vocab::instructions();
    let mut texts: Vec<String> = Vec::new();
    for (ep, _) in &episodes {
        for c in &ep.cot_table {
            let (t, s) = crate::expert::cot::check(c).map_err(|r| Error::Data { file: data.display().to_string(), reason: format!("a CoT fails the schema ({r}): {c}") })?;
            texts.push(t.to_string());
            texts.push(s.to_string());
        }
    }
    let cot_vocab = Vocab::cot(texts.iter().map(String::as_str));
    let bins = ActionBins::from_stats(&meta.action_stats, preset.bins)?;
    let instr_len = crate::tasks::all_tasks().iter().map(|t| instr_vocab.encode(&t.instruction).len()).max().unwrap_or(1);

    let (mut cot_max, mut cot_sum, mut frames) = (2usize, 0usize, 0usize);
    let mut demos = Vec::with_capacity(episodes.len());
    let mut near_gripper = Vec::new();
    let mut initial = Vec::new();
    for ((ep, slots), &i) in episodes.into_iter().zip(&chosen) {
        let instr = instr_vocab.encode(&meta.episodes[i].instruction);
        let cot_ids: Vec<Vec<u32>> = ep.cot_table.iter().map(|c| cot_vocab.encode_cot(c)).collect::<Result<_>>()?;
        for t in 0..ep.ticks {
            let n = cot_ids[ep.cot[t] as usize].len();
            cot_max = cot_max.max(n);
            cot_sum += n;
        }
        let mut b = Vec::with_capacity(ep.ticks * ACTION_DIM);
        for t in 0..ep.ticks {
            b.extend(bins.encode(&ep.labels[t * ACTION_DIM..(t + 1) * ACTION_DIM]));
        }
        // Gripper changes after the first tick (the first tick is a keyframe by definition).
        if preset.gripper_oversample > 0 {
            let w = preset.gripper_window;
            for t in 0..ep.ticks {
                if near_gripper_change(&ep, w, t) {
                    near_gripper.push((demos.len() as u32, t as u32));
                }
            }
        }
        let (aux, aux_mask) = aux_targets(&ep, &meta.episodes[i], preset.aux).map_err(|reason| Error::Data { file: json.clone(), reason })?;
        let (kp, kp_mask) = if preset.keypoint_weight > 0.0 { keypoint_targets(&ep, &meta.episodes[i]) } else { Default::default() };
        let mut plan_bins = Vec::new();
        if ep.plan_len > 0 {
            if ep.plan_len < preset.chunk {
                let reason = format!("episode {} stores plans of {} ticks, shorter than the chunk of {}", meta.episodes[i].file, ep.plan_len, preset.chunk);
                return Err(Error::Data { file: json, reason });
            }
            plan_bins.reserve(ep.ticks * preset.chunk * ACTION_DIM);
            for t in 0..ep.ticks {
                let plan = &ep.plans[t * ep.plan_len * ACTION_DIM..];
                for k in 0..preset.chunk {
                    plan_bins.extend(bins.encode(&plan[k * ACTION_DIM..(k + 1) * ACTION_DIM]));
                }
            }
        }
        frames += ep.ticks;
        if preset.initial_frames == InitialFrames::Recorded || meta.episodes[i].rollin == 0 {
            initial.push(demos.len() as u32);
        }
        demos.push(Demo { ep, instr, cot_ids, bins: b, plan_bins, aux, aux_mask, kp, kp_mask, slots });
    }
    let mean_cot_len = (cot_sum as f64 / frames.max(1) as f64).round() as usize;
    let wrist = if preset.wrist_patch > 0 { meta.wrist } else { 0 };
    let arch = Arch {
        decoder,
        d_model: preset.d_model,
        n_layers: preset.n_layers,
        n_heads: preset.n_heads,
        d_ff: preset.d_ff,
        image: meta.image[0],
        patch: preset.patch,
        wrist,
        wrist_patch: if wrist > 0 { preset.wrist_patch } else { 0 },
        keypoints: preset.keypoints,
        film: preset.film && preset.keypoints > 0,
        aux: preset.aux,
        instr_len,
        cot_len: if decoder.has_cot() { cot_max } else { 0 },
        chunk: preset.chunk,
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
    let per_epoch = (frames + near_gripper.len() * preset.gripper_oversample) / preset.frame_stride.max(1) + initial.len() * preset.initial_oversample;
    Ok(Samples { episodes: demos.len(), demos, near_gripper, initial, config, frames, per_epoch })
}

/// The auxiliary targets of one episode for `slots` objects (see [`Demo::aux`]): the objects its
/// task's goals name, in order, from the stored body poses; the drawer's and the button's
/// bodies stand for them.
fn aux_targets(ep: &crate::dataset::Episode, meta: &crate::dataset::EpisodeMeta, slots: usize) -> std::result::Result<(Vec<f32>, Vec<f32>), String> {
    if slots == 0 {
        return Ok((Vec::new(), Vec::new()));
    }
    let task = crate::tasks::all_tasks().into_iter().find(|t| t.suite == meta.suite && t.index == meta.task).ok_or_else(|| format!("episode {}: no task {} in its suite", meta.file, meta.task))?;
    let goals = task.any_instance(meta.init).map_err(|e| format!("episode {}: {e}", meta.file))?.goals;
    let names = crate::expert::cot::relevant(&goals);
    let mut index = Vec::new();
    for n in names.iter().take(slots) {
        let k = meta.bodies.iter().position(|b| b == n).ok_or_else(|| format!("episode {}: the pose of `{n}` is not stored", meta.file))?;
        index.push(k);
    }
    let mut aux = Vec::with_capacity(ep.ticks * slots * 3);
    for t in 0..ep.ticks {
        let tcp = &ep.proprio[t * PROPRIO_DIM..t * PROPRIO_DIM + 3];
        for s in 0..slots {
            for (c, &hand) in tcp.iter().enumerate() {
                aux.push(index.get(s).map_or(0.0, |&k| 10.0 * (ep.poses[(t * ep.n_bodies + k) * 7 + c] - hand)));
            }
        }
    }
    let mask = (0..slots).map(|s| if s < index.len() { 1.0 } else { 0.0 }).collect();
    Ok((aux, mask))
}

/// The keypoint targets of one episode (see [`Demo::kp`]): the stored body poses of
/// [`KEYPOINT_OBJECTS`] projected into the agent view.
fn keypoint_targets(ep: &crate::dataset::Episode, meta: &crate::dataset::EpisodeMeta) -> (Vec<f32>, Vec<f32>) {
    let camera = crate::observe::Camera::agent_view();
    let index: Vec<Option<usize>> = KEYPOINT_OBJECTS.iter().map(|n| meta.bodies.iter().position(|b| b == n)).collect();
    let mut kp = Vec::with_capacity(ep.ticks * KEYPOINT_OBJECTS.len() * 2);
    for t in 0..ep.ticks {
        for k in &index {
            let xy = k.and_then(|k| {
                let p = &ep.poses[(t * ep.n_bodies + k) * 7..][..3];
                camera.image_xy(glam::Vec3::new(p[0], p[1], p[2]), 1.0)
            });
            kp.extend(xy.unwrap_or_default());
        }
    }
    (kp, index.iter().map(|k| if k.is_some() { 1.0 } else { 0.0 }).collect())
}

/// Builds the batch of `idx` (CoT dropped where `drop` says), its CoT slots trimmed to the
/// longest chain of thought in it.
fn batch(samples: &Samples, idx: &[(u32, u32)], drop: &[bool], tag_weight: f32) -> Batch {
    let c = &samples.config;
    let (open, close) = (c.cot_vocab.id("("), c.cot_vocab.id(")"));
    let a = &c.arch;
    let n_act = a.action_tokens();
    let think = c.cot_vocab.tag(COT_TAGS[0]);
    let end_think = c.cot_vocab.tag(COT_TAGS[1]);
    let cots: Vec<Vec<u32>> = idx
        .iter()
        .zip(drop)
        .map(|(&(e, t), &dropped)| {
            let d = &samples.demos[e as usize];
            if !a.decoder.has_cot() {
                Vec::new()
            } else if dropped {
                vec![think, end_think]
            } else {
                let ids = &d.cot_ids[d.ep.cot[t as usize] as usize];
                ids[..ids.len().min(a.cot_len)].to_vec()
            }
        })
        .collect();
    let nc = cots.iter().map(Vec::len).max().unwrap_or(0);
    let mut b = Batch { b: idx.len(), cot_len: nc, ..Default::default() };
    for ((&(e, t), &dropped), cot) in idx.iter().zip(drop).zip(&cots) {
        let d = &samples.demos[e as usize];
        let t = t as usize;
        let n_instr = push_prefix(&mut b, c, d.image(t), d.wrist(t), &d.instr, &d.ep.proprio[t * PROPRIO_DIM..(t + 1) * PROPRIO_DIM]);
        let mut in_tag = false;
        for k in 0..nc {
            b.cot.push(cot.get(k).map_or(0, |&v| i64::from(v)));
            let target = if dropped { None } else { cot.get(k + 1) };
            b.cot_target.push(target.map_or(0, |&v| i64::from(v)));
            in_tag |= cot.get(k) == Some(&open);
            b.cot_weight.push(match target {
                None => 0.0,
                Some(_) if in_tag => tag_weight,
                Some(_) => 1.0,
            });
            if target == Some(&close) {
                in_tag = false;
            }
        }
        // The expert's plan from this tick where the episode stores one, else the next `chunk`
        // labels (the last one repeated past the episode's end).
        let mut bins = Vec::with_capacity(n_act);
        if d.plan_bins.is_empty() {
            for k in 0..a.chunk {
                let tt = (t + k).min(d.ep.ticks - 1);
                bins.extend_from_slice(&d.bins[tt * ACTION_DIM..(tt + 1) * ACTION_DIM]);
            }
        } else {
            bins.extend_from_slice(&d.plan_bins[t * n_act..(t + 1) * n_act]);
        }
        b.act_target.extend(bins.iter().map(|&v| i64::from(v)));
        b.act_in.push(a.bins as i64);
        b.act_in.extend(bins[..n_act - 1].iter().map(|&v| i64::from(v)));
        if a.aux > 0 {
            b.aux_target.extend_from_slice(&d.aux[t * a.aux * 3..(t + 1) * a.aux * 3]);
            b.aux_mask.extend(d.aux_mask.iter().flat_map(|&m| [m; 3]));
        }
        if !d.kp.is_empty() {
            let n = KEYPOINT_OBJECTS.len() * 2;
            b.kp_target.extend_from_slice(&d.kp[t * n..(t + 1) * n]);
            b.kp_mask.extend(d.kp_mask.iter().flat_map(|&m| [m; 2]));
        }
        let pad: Vec<bool> = (0..a.prefix_len()).map(|k| k >= a.image_tokens() + n_instr && k < a.image_tokens() + a.instr_len).collect();
        b.roles.push(roles(a.prefix_len(), &pad, cot.len(), nc - cot.len(), n_act));
    }
    b
}

/// Appends one sample's prefix inputs to `b` under `c`: the views' patches and keypoint planes,
/// the instruction ids padded to the slots, the proprio normalised by the dataset's statistics.
/// Returns the instruction's length in slots. SFT's batches and GRPO's share it.
pub(crate) fn push_prefix(b: &mut Batch, c: &ModelConfig, image: &[u8], wrist: &[u8], instr: &[u32], proprio: &[f32]) -> usize {
    let a = &c.arch;
    b.patches.extend(patchify(image, a.image, a.patch));
    if a.wrist > 0 {
        b.wrist.extend(patchify(wrist, a.wrist, a.wrist_patch));
    }
    for (&side, rgb) in a.keypoint_sides().iter().zip([image, wrist]) {
        b.planes.extend(chw(rgb, side));
    }
    let n_instr = instr.len().min(a.instr_len);
    b.instr.extend(instr[..n_instr].iter().map(|&v| i64::from(v)));
    b.instr.extend(std::iter::repeat_n(0, a.instr_len - n_instr));
    b.proprio.extend(proprio.iter().zip(&c.proprio_mean).zip(&c.proprio_std).take(PROPRIO_DIM).map(|((&p, m), s)| (p - m) / s.max(1e-6)));
    n_instr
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
    /// A mid-epoch checkpoint: the sum of this epoch's step losses so far (`step` counts the
    /// steps done in all).
    #[serde(default)]
    epoch_sum: f64,
    /// Samples per epoch and episodes used (for the final record when a finished run is rerun).
    #[serde(default)]
    samples: usize,
    #[serde(default)]
    episodes: usize,
    /// The weights the run started from, if not a fresh initialisation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    init: Option<String>,
}

/// An I/O failure on `p`, named.
fn io(p: &Path, e: std::io::Error) -> Error {
    Error::Data { file: p.display().to_string(), reason: e.to_string() }
}

/// The burn backend a training run computes on (`--backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// burn's flex CPU backend (pure Rust, gemm, rayon): the default, and what every committed
    /// model was trained on.
    Cpu,
    /// burn's wgpu backend (cubecl's kernels) on the adapter wgpu picks: a GPU through Vulkan,
    /// Metal or DX12, or Mesa's lavapipe (a CPU Vulkan device) where there is none.
    Wgpu,
}

impl Backend {
    /// Every backend, as the flag spells it.
    pub const NAMES: &'static str = "cpu or wgpu";

    /// `cpu` or `wgpu`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "cpu" => Some(Self::Cpu),
            "wgpu" => Some(Self::Wgpu),
            _ => None,
        }
    }

    /// The flag's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Wgpu => "wgpu",
        }
    }

    /// The device tensors are made on (without autodiff). wgpu's is initialised here, so a
    /// machine with no adapter is told so by name before any data is read.
    pub fn device(self) -> Result<Device> {
        match self {
            Self::Cpu => Ok(Device::flex()),
            Self::Wgpu => Device::wgpu_options().init().map_err(|e| {
                Error::invalid("--backend", "wgpu", format!("no wgpu adapter to train on ({e}); on a machine without a GPU, Mesa's lavapipe is one: apt-get install mesa-vulkan-drivers libvulkan1"))
            }),
        }
    }

    /// A short description of the device `device()` gives, for logs and the bench.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Cpu => "burn flex CPU backend",
            Self::Wgpu => "burn wgpu backend",
        }
    }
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
    /// Weights to start from instead of a fresh initialisation (`--init`: training continued
    /// under a new schedule); their architecture must be the one the data and preset imply.
    pub init: Option<&'a Path>,
    /// Also checkpoint every this many steps within an epoch (0: at the epoch's end only), so a
    /// run on a shared machine keeps its progress across sessions.
    pub checkpoint_every: usize,
    /// The backend the steps run on.
    pub backend: Backend,
}

/// Trains `job.decoder` with `job.preset` on `job.data`, writing to `job.out`. Resumes from
/// `out/checkpoint/` when it holds a run of the same settings.
pub fn train(job: &Job<'_>, on_step: &mut dyn FnMut(&StepInfo)) -> Result<Trained> {
    let Job { data, out, decoder, preset, seed, threads, command, init, checkpoint_every, backend } = *job;
    let init_name = init.map(|p| p.display().to_string());
    let ckpt_dir = out.join("checkpoint");
    std::fs::create_dir_all(&ckpt_dir).map_err(|e| io(&ckpt_dir, e))?;
    let state_path = ckpt_dir.join("state.json");
    let data_name = data.display().to_string();
    let resumed = match std::fs::read_to_string(&state_path) {
        Err(_) => None,
        Ok(text) => {
            let old: Checkpoint = serde_json::from_str(&text).map_err(|e| Error::Data { file: state_path.display().to_string(), reason: e.to_string() })?;
            if old.preset == *preset && old.decoder == decoder && old.seed == seed && old.data == data_name && old.init == init_name {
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
    // The device before the dataset: a backend that cannot start is refused before the data is
    // read (a finished run, above, needs no device).
    let device = backend.device()?.autodiff();
    let keep = Keep::Epochs { seed, epochs: resumed.as_ref().map_or(0, |c| c.epoch)..preset.epochs };
    let samples = load_samples(data, decoder, preset, threads, &keep)?;
    device.seed(seed);
    let n = samples.len();
    let steps_per_epoch = n.div_ceil(preset.batch);
    let total = steps_per_epoch * preset.epochs;
    let mut optim = AdamWConfig::new().with_weight_decay(preset.weight_decay).with_grad_clipping(Some(GradientClippingConfig::Norm(1.0))).init();
    let mut ckpt = Checkpoint { epoch: 0, step: 0, preset: preset.clone(), decoder, seed, data: data_name.clone(), epoch_losses: Vec::new(), epoch_sum: 0.0, samples: n, episodes: samples.episodes, init: init_name.clone() };
    let mut weights = Weights::init(samples.config.clone(), &mut Rng::new(seed))?;
    if let Some(p) = init {
        let w = Weights::load(p)?;
        let arch = &samples.config.arch;
        // A model without FiLM may start a run with it: its FiLM tables start at zero (the
        // stems compute what they computed), every other tensor is the file's.
        let adds_film = arch.film && w.config.arch == super::weights::Arch { film: false, ..arch.clone() };
        if (w.config.arch != *arch && !adds_film) || w.config.action_bins != samples.config.action_bins || w.config.cot_vocab != samples.config.cot_vocab {
            return Err(Error::Data { file: p.display().to_string(), reason: "--init: its architecture, action bins or CoT vocabulary differ from what this dataset and preset imply".into() });
        }
        if adds_film {
            // Every tensor the file has, by name; the FiLM tables keep their fresh (zero) init.
            let names: Vec<String> = weights.specs().iter().map(|s| s.name.clone()).collect();
            for (name, t) in names.iter().zip(weights.tensors.iter_mut()).filter(|(n, _)| !n.ends_with("film")) {
                *t = w.tensors[w.index(name)].clone();
            }
            eprintln!("starting from {} (its FiLM tables added, at zero)", p.display());
        } else {
            weights.tensors = w.tensors;
            eprintln!("starting from {}", p.display());
        }
    }
    if let Some(old) = resumed {
        let w = Weights::load(&ckpt_dir.join("weights.bin"))?;
        if w.config.arch != samples.config.arch {
            return Err(Error::Data { file: ckpt_dir.join("weights.bin").display().to_string(), reason: "the checkpoint's architecture differs from this run's".into() });
        }
        weights = w;
        optim = optim.load(ckpt_dir.join("optim.bin")).map_err(|e| Error::Data { file: ckpt_dir.join("optim.bin").display().to_string(), reason: format!("{e:?}") })?;
        eprintln!("resuming from {} (epoch {} of {}, step {} of {total})", ckpt_dir.display(), old.epoch, preset.epochs, old.step);
        ckpt = Checkpoint { samples: n, episodes: samples.episodes, ..old };
    }
    let mut model = Model::from_weights(&weights, &device);
    let mut steps_run = 0;
    let mut log = String::new();
    let log_path = out.join("train_log.csv");
    let optim_path = ckpt_dir.join("optim.bin");
    let optim_error = |e: &dyn std::fmt::Debug| Error::Data { file: optim_path.display().to_string(), reason: format!("{e:?}") };
    // The weights, the progress and the log lines so far (the optimiser's state is saved first).
    let save = |model: &Model, ckpt: &Checkpoint, log: &mut String| -> Result<()> {
        model.to_weights()?.save(&ckpt_dir.join("weights.bin"))?;
        std::fs::write(&state_path, serde_json::to_string_pretty(ckpt).expect("serialises")).map_err(|e| io(&state_path, e))?;
        let mut prev = std::fs::read_to_string(&log_path).unwrap_or_else(|_| "step,epoch,lr,loss,cot_loss,action_loss\n".into());
        prev.push_str(log);
        log.clear();
        std::fs::write(&log_path, prev).map_err(|e| io(&log_path, e))
    };
    for epoch in ckpt.epoch..preset.epochs {
        let mut rng = epoch_rng(seed, epoch);
        let order = samples.epoch(preset, &mut rng);
        let drop: Vec<bool> = (0..n).map(|_| decoder.has_cot() && rng.unit() < preset.cot_dropout).collect();
        // Resumed mid-epoch: the batches this epoch already took are skipped.
        let done = ckpt.step.saturating_sub(epoch * steps_per_epoch).min(steps_per_epoch);
        let mut sum = if done > 0 { ckpt.epoch_sum } else { 0.0f64 };
        for (k, (idx, dr)) in order.chunks(preset.batch).zip(drop.chunks(preset.batch)).enumerate().skip(done) {
            let step = epoch * steps_per_epoch + k;
            let b = batch(&samples, idx, dr, preset.tag_weight);
            let (loss, cot, act) = model.loss(&b, preset.aux_weight, preset.keypoint_weight, &device);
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
            if checkpoint_every > 0 && (k + 1) % checkpoint_every == 0 && k + 1 < steps_per_epoch {
                ckpt.step = step + 1;
                ckpt.epoch_sum = sum;
                optim.save(optim_path.clone()).map_err(|e| optim_error(&e))?;
                save(&model, &ckpt, &mut log)?;
            }
            on_step(&StepInfo { step: step + 1, total, epoch, loss: value, cot, act });
        }
        ckpt.epoch_losses.push((sum / steps_per_epoch as f64) as f32);
        ckpt.epoch = epoch + 1;
        ckpt.step = (epoch + 1) * steps_per_epoch;
        ckpt.epoch_sum = 0.0;
        optim.save(optim_path.clone()).map_err(|e| optim_error(&e))?;
        save(&model, &ckpt, &mut log)?;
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
        "init": ckpt.init,
        "crate_version": env!("CARGO_PKG_VERSION"),
    });
    write_final(&mut w, out)?;
    Ok(Trained {
        first_epoch_loss: ckpt.epoch_losses.first().copied().unwrap_or(f32::NAN),
        last_epoch_loss: ckpt.epoch_losses.last().copied().unwrap_or(f32::NAN),
        weights: w,
        samples: ckpt.samples,
        steps_run,
    })
}

/// Writes a run's final files under `out`: `weights.bin` in f16 (rounding `w` first, so the
/// caller's weights are exactly what the file holds) and `config.json` (the config, readable, with
/// the parameter count). SFT and GRPO end the same way.
pub(crate) fn write_final(w: &mut Weights, out: &Path) -> Result<()> {
    w.round_to(crate::numeric::Dtype::F16);
    w.save_as(&out.join("weights.bin"), crate::numeric::Dtype::F16)?;
    let cfg_path = out.join("config.json");
    let mut shown = serde_json::to_value(&w.config).expect("serialises");
    shown["parameters"] = serde_json::json!(w.parameters());
    std::fs::write(&cfg_path, serde_json::to_string_pretty(&shown).expect("serialises")).map_err(|e| io(&cfg_path, e))
}

/// Multiply–adds ×2 of one training sample's forward pass under `config`'s shapes with `cot`
/// CoT slots: the blocks over every token, their attention over the scores the model's forward
/// computes (the prefix against the prefix, the CoT against the prefix and the CoT, the actions
/// against everything: [`attention_scores`]), the embeddings and the heads. A training step costs
/// about three forward passes (backward ≈ 2×).
pub fn forward_flops(config: &ModelConfig, cot: usize) -> u64 {
    let a = &config.arch;
    let (d, ff) = (a.d_model as u64, a.d_ff as u64);
    let t = (a.prefix_len() + cot + a.action_tokens()) as u64;
    let blocks = a.n_layers as u64 * (t * (4 * d * d + 2 * d * ff) + 2 * attention_scores(config, cot) * d);
    let embed = a.patches() as u64 * a.patch_dim() as u64 * d + a.wrist_patches() as u64 * a.wrist_patch_dim() as u64 * d + PROPRIO_DIM as u64 * d;
    let heads = cot as u64 * d * config.cot_vocab.len() as u64 + a.action_tokens() as u64 * d * a.bins as u64;
    let stem: u64 = a
        .keypoint_sides()
        .into_iter()
        .map(|side| {
            use super::weights::{KP_HIDDEN, KP_KERNEL, kp_stride};
            let m = (side / kp_stride(side)).pow(2) as u64;
            m * KP_HIDDEN as u64 * (3 * KP_KERNEL * KP_KERNEL) as u64 + m * a.keypoints as u64 * (KP_HIDDEN * 9) as u64
        })
        .sum();
    2 * (blocks + embed + heads + stem)
}

/// The median of `v` (the mean of the middle two for an even count); NaN when empty.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// Attention scores per head and layer that one training sample's forward computes with `cot` CoT
/// slots: the row blocks of `Model::forward`, each against the keys it can see (the full
/// `t²` would count the masked third that is never computed).
pub fn attention_scores(config: &ModelConfig, cot: usize) -> u64 {
    let a = &config.arch;
    let t = a.prefix_len() + cot + a.action_tokens();
    super::model::attention_blocks(a.prefix_len(), cot, t).iter().map(|&(q0, q1, keys)| ((q1 - q0) * keys) as u64).sum()
}

/// `vla-lab bench train`: `steps` training steps (forward, backward, AdamW) of `preset` on
/// synthetic batches shaped as `config` says (the committed model's vocabularies and slots; CoT
/// of the mean length, 30 % of samples dropped to `<think></think>` as in training), and in the
/// same run, one after each step, a plain f32 1024×1024×1024 matmul on the same backend and
/// threads, the machine's practical peak; each the median of its timings. The last line is
/// `samples_per_s=<x> fraction_of_matmul_peak=<f>`.
pub fn bench(config: &ModelConfig, preset: &Preset, steps: usize, backend: Backend) -> Result<Vec<String>> {
    use burn::tensor::{Tensor, TensorData};
    let a = &config.arch;
    let b = preset.batch;
    let mut rng = Rng::new(7);
    let n_act = a.action_tokens();
    let nc = if a.decoder.has_cot() { config.mean_cot_len.clamp(2, a.cot_len) } else { 0 };
    let make_batch = |rng: &mut Rng| {
        let mut x = Batch { b, cot_len: nc, ..Default::default() };
        x.patches = (0..b * a.patches() * a.patch_dim()).map(|_| rng.unit()).collect();
        x.wrist = (0..b * a.wrist_patches() * a.wrist_patch_dim()).map(|_| rng.unit()).collect();
        let planes: usize = a.keypoint_sides().iter().map(|s| 3 * s * s).sum();
        x.planes = (0..b * planes).map(|_| rng.unit() - 0.5).collect();
        x.instr = (0..b * a.instr_len).map(|_| rng.below(config.instr_vocab.len() as u64) as i64).collect();
        x.proprio = (0..b * PROPRIO_DIM).map(|_| rng.normal()).collect();
        for _ in 0..b {
            let dropped = nc > 0 && rng.unit() < preset.cot_dropout;
            let len = if dropped { 2 } else { nc };
            for k in 0..nc {
                x.cot.push(rng.below(config.cot_vocab.len() as u64) as i64);
                x.cot_target.push(rng.below(config.cot_vocab.len() as u64) as i64);
                x.cot_weight.push(if k + 1 < len { 1.0 } else { 0.0 });
            }
            let bins: Vec<i64> = (0..n_act).map(|_| rng.below(a.bins as u64) as i64).collect();
            x.act_in.push(a.bins as i64);
            x.act_in.extend_from_slice(&bins[..n_act - 1]);
            x.act_target.extend(bins);
            x.roles.push(roles(a.prefix_len(), &[], len, nc - len, n_act));
        }
        x
    };
    let plain = backend.device()?;
    let device = plain.clone().autodiff();
    device.seed(7);
    let weights = Weights::init(config.clone(), &mut rng)?;
    let mut model = Model::from_weights(&weights, &device);
    let mut optim = AdamWConfig::new().with_weight_decay(preset.weight_decay).with_grad_clipping(Some(GradientClippingConfig::Norm(1.0))).init();
    let batches: Vec<Batch> = (0..4).map(|_| make_batch(&mut rng)).collect();
    // Each step reads its loss back, as `train` does (on the wgpu backend that waits for the
    // step's kernels: its reads are where the queue is flushed).
    let mut step = |model: Model, x: &Batch| {
        let (loss, _, _) = model.loss(x, preset.aux_weight, preset.keypoint_weight, &device);
        let _ = super::model::scalar(&loss);
        let grads = GradientsParams::from_grads(loss.backward(), &model.net);
        model.map_net(|net| optim.step(1e-4, net, grads))
    };
    let n = 1024;
    let m1: Vec<f32> = (0..n * n).map(|_| rng.normal()).collect();
    let m2: Vec<f32> = (0..n * n).map(|_| rng.normal()).collect();
    let (x, y) = (Tensor::<2>::from_data(TensorData::new(m1, [n, n]), &plain), Tensor::<2>::from_data(TensorData::new(m2, [n, n]), &plain));
    let matmul_s = || {
        let t0 = crate::clock::now_ms();
        // The values read back (`try_to_vec`): on the wgpu backend `into_data` alone returns before
        // the kernel has run (0.5 ms for 2 GFLOP on lavapipe).
        let z = x.clone().matmul(y.clone());
        let _ = z.into_data().try_to_vec::<f32>();
        (crate::clock::now_ms() - t0) / 1000.0
    };
    // Two warm-up steps and one matmul (allocator, caches), then the timed burst: each step timed
    // alone and a matmul after it, so that both see the same spells of a shared machine's noise,
    // and the median of each (the mean of the steps against the best of a few matmuls, as this
    // measured until the twenty-second session, charged every spell to the training alone). After
    // each matmul, the same step with burn's own softmax, SiLU and layer norm in place of the fused
    // ones (`policy::fused`), so their gain is a ratio measured side by side.
    for x in batches.iter().take(2) {
        model = step(model, x);
    }
    matmul_s();
    let (mut step_s, mut mm_s, mut burn_s) = (Vec::with_capacity(steps), Vec::with_capacity(steps.max(5)), Vec::with_capacity(steps));
    let kernels = model.kernels;
    for k in 0..steps {
        let t0 = crate::clock::now_ms();
        model = step(model, &batches[k % batches.len()]);
        step_s.push((crate::clock::now_ms() - t0) / 1000.0);
        mm_s.push(matmul_s());
        model.kernels = super::fused::Kernels::Burn;
        let t0 = crate::clock::now_ms();
        model = step(model, &batches[(k + 1) % batches.len()]);
        burn_s.push((crate::clock::now_ms() - t0) / 1000.0);
        model.kernels = kernels;
    }
    while mm_s.len() < 5 {
        mm_s.push(matmul_s());
    }
    let (step_median, mm_median, burn_median) = (median(&mut step_s), median(&mut mm_s), median(&mut burn_s));
    let samples_per_s = b as f64 / step_median;
    let flops = 3 * forward_flops(config, nc);
    let train_gflops = samples_per_s * flops as f64 / 1e9;
    let peak_gflops = 2.0 * (n * n * n) as f64 / mm_median / 1e9;
    let t = a.prefix_len() + nc + n_act;
    Ok(vec![
        format!(
            "bench train (native, {}): preset {}, {} decoder, batch {b}, {steps} steps; {t} tokens per sample ({} CoT slots; {} of the {t}² attention scores per head computed), {:.1} MFLOP per training sample (3× forward)",
            backend.describe(),
            preset.name,
            a.decoder.name(),
            nc,
            attention_scores(config, nc),
            flops as f64 / 1e6
        ),
        format!("training: {samples_per_s:.1} samples/s, {train_gflops:.2} GFLOP/s (the median of {steps} steps, {:.0} ms each)", step_median * 1e3),
        format!("plain f32 matmul 1024x1024x1024: {:.1} ms, {peak_gflops:.2} GFLOP/s (the median of {}, one after each step)", mm_median * 1e3, mm_s.len()),
        format!(
            "with burn's softmax, SiLU and layer norm instead of the fused ones: {:.1} samples/s ({:.0} ms a step, the median of {steps}, one after each matmul); fused over burn's {:.2}x",
            b as f64 / burn_median,
            burn_median * 1e3,
            burn_median / step_median
        ),
        format!("samples_per_s={samples_per_s:.1} fraction_of_matmul_peak={:.3}", train_gflops / peak_gflops),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::EpisodeJob;

    #[test]
    fn the_median_is_the_middle_timing_whatever_the_spells_around_it() {
        assert_eq!(median(&mut [0.5, 9.0, 0.4]), 0.5);
        assert_eq!(median(&mut [3.0, 1.0, 2.0, 10.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }

    #[test]
    fn the_counted_attention_scores_are_the_blocks_not_every_pair() {
        let config = crate::policy::vla::load_weights(crate::policy::layout::Decoder::Hybrid, None).expect("the committed hybrid").config;
        let a = &config.arch;
        let (p, c, n) = (a.prefix_len() as u64, 46u64, a.action_tokens() as u64);
        let t = p + c + n;
        assert_eq!(attention_scores(&config, 46), p * p + c * (p + c) + n * t);
        assert!(attention_scores(&config, 46) < t * t * 3 / 4, "{} of {}", attention_scores(&config, 46), t * t);
        assert_eq!(attention_scores(&config, 0), p * p + n * (p + n));
    }
    use crate::scene::Scene;
    use crate::tasks::Suite;

    /// A demonstration's chunk target is the labels of the ticks that follow; a policy episode's,
    /// where it stores plans, is the expert's plan from the sample's own state; plans shorter
    /// than the chunk are refused by name.
    #[test]
    fn a_policy_episodes_chunk_target_is_the_experts_plan_from_its_state() {
        let base = std::env::temp_dir().join(format!("vla-lab-plan-base-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let job = EpisodeJob::nominal(Suite::Goal, 1, 50, 1);
        crate::dataset::write(&base, &[job], 1, "test", &|_| {}).unwrap();
        let jobs = &crate::dataset::rollout_plan(&[Suite::Goal], (0, 1), 0)[1..2];
        let preset = Preset { episodes: crate::dataset::EpisodeSet::All, ..Preset::named("tiny").unwrap() };
        let (n, chunk) = (preset.chunk * ACTION_DIM, preset.chunk);
        for plan in [chunk + 2, chunk - 1] {
            let data = std::env::temp_dir().join(format!("vla-lab-plan-{plan}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&data);
            crate::dataset::write_rollouts(&data, &Dataset::open(&base).unwrap(), (jobs, plan), &|| crate::eval::make_policy("random"), 1, "test", &|_| {}).unwrap();
            let loaded = load_samples(&data, Decoder::Hybrid, &preset, 1, &Keep::All);
            let _ = std::fs::remove_dir_all(&data);
            if plan < chunk {
                let e = loaded.unwrap_err().to_string();
                assert!(e.contains(&format!("plans of {plan} ticks, shorter than the chunk of {chunk}")), "{e}");
                continue;
            }
            let s = loaded.unwrap();
            assert_eq!(s.demos.len(), 2);
            let (demo, policy) = (&s.demos[0], &s.demos[1]);
            assert!(demo.plan_bins.is_empty() && policy.plan_bins.len() == policy.ep.ticks * n);
            let t = 5;
            let b = batch(&s, &[(0, t as u32), (1, t as u32)], &[false, false], 1.0);
            let target = |i: usize| b.act_target[i * n..(i + 1) * n].iter().map(|&v| v as u32).collect::<Vec<_>>();
            assert_eq!(target(0), demo.bins[t * ACTION_DIM..(t + chunk) * ACTION_DIM], "a demonstration: the labels that follow");
            let bins = &s.config.action_bins;
            let plan_rows = &policy.ep.plans[t * plan * ACTION_DIM..(t * plan + chunk) * ACTION_DIM];
            let want: Vec<u32> = plan_rows.chunks(ACTION_DIM).flat_map(|a| bins.encode(a)).collect();
            assert_eq!(target(1), want, "a policy episode: the plan from its state");
            assert_ne!(target(1), policy.bins[t * ACTION_DIM..(t + chunk) * ACTION_DIM], "which is not the labels along the random policy's path");
            assert_eq!(b.act_in[n..n + 1], [s.config.arch.bins as i64], "the second sample's decoder input starts at the start token");
            assert_eq!(b.act_in[n + 1..2 * n].iter().map(|&v| v as u32).collect::<Vec<_>>(), want[..n - 1], "and is the plan shifted by one");
        }
        let _ = std::fs::remove_dir_all(&base);
    }

    /// A fresh dataset under the temporary directory: one nominal demonstration of each task, on
    /// demonstration state 0 (index 50).
    fn nominal_dataset(name: &str, tasks: [(Suite, usize); 2]) -> std::path::PathBuf {
        let data = std::env::temp_dir().join(format!("vla-lab-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&data);
        let jobs = tasks.map(|(suite, task)| EpisodeJob::nominal(suite, task, 50, 1));
        crate::dataset::write(&data, &jobs, 2, "test", &|_| {}).unwrap();
        data
    }

    #[test]
    fn initial_frames_scene_skips_the_takeovers_first_frames() {
        // Two demonstrations and a takeover of the first one's task whose expert roll-in already
        // pressed the button: that episode's first frame is the pressed button, not the scene.
        let base = nominal_dataset("initial-scene-base", [(Suite::Goal, 1), (Suite::Object, 3)]);
        let data = base.with_extension("tk");
        let _ = std::fs::remove_dir_all(&data);
        let job = EpisodeJob::nominal(Suite::Goal, 1, 51, 2);
        let jobs = [crate::dataset::TakeoverJob { job, rollin: 60 }];
        let ds = Dataset::open(&base).unwrap();
        crate::dataset::write_takeover(&data, &ds, &jobs, &|| crate::eval::make_policy("expert"), 1, "test", &|_| {}).unwrap();
        let meta = Dataset::open(&data).unwrap().meta;
        assert_eq!(meta.episodes.iter().map(|e| e.rollin > 0).collect::<Vec<_>>(), [false, false, true], "the takeover is the third episode");
        let recorded = Preset { initial_oversample: 4, ..Preset::named("tiny").unwrap() };
        let scene = Preset { initial_frames: InitialFrames::Scene, ..recorded.clone() };
        let (a, b) = (load_samples(&data, Decoder::Hybrid, &recorded, 1, &Keep::All).unwrap(), load_samples(&data, Decoder::Hybrid, &scene, 1, &Keep::All).unwrap());
        assert_eq!((a.demos.len(), b.demos.len()), (3, 3), "both learn from all three episodes");
        assert_eq!((a.initial.clone(), b.initial.clone()), (vec![0, 1, 2], vec![0, 1]));
        assert_eq!(a.len() - b.len(), 4, "four fewer copies of the takeover's first frame per epoch");
        let order = b.epoch(&scene, &mut Rng::new(3));
        let firsts = |i: u32| order.iter().filter(|&&x| x == (i, 0)).count();
        assert!(firsts(0) >= 3 && firsts(1) >= 3 && firsts(2) <= 1, "first frames per episode: {} {} {}", firsts(0), firsts(1), firsts(2));
        assert_eq!(InitialFrames::parse("scene"), Some(InitialFrames::Scene));
        assert_eq!(InitialFrames::parse("first"), None);
        let old: Preset = serde_json::from_value({
            let mut v = serde_json::to_value(&recorded).unwrap();
            v.as_object_mut().unwrap().remove("initial_frames");
            v
        })
        .unwrap();
        assert_eq!(old.initial_frames, InitialFrames::Recorded, "a config written before the field reads as the committed recipe");
        let _ = (std::fs::remove_dir_all(&base), std::fs::remove_dir_all(&data));
    }

    #[test]
    fn a_run_keeps_only_the_images_its_epochs_sample_and_batches_them_as_from_the_whole_dataset() {
        let data = nominal_dataset("keep", [(Suite::Object, 3), (Suite::Goal, 1)]);
        let preset = Preset { initial_oversample: 2, ..Preset::named("tiny").unwrap() };
        assert!(preset.frame_stride >= 8 && preset.gripper_oversample > 0);
        let all = load_samples(&data, Decoder::Hybrid, &preset, 2, &Keep::All).unwrap();
        let (seed, epochs) = (5, 1..3);
        let some = load_samples(&data, Decoder::Hybrid, &preset, 2, &Keep::Epochs { seed, epochs: epochs.clone() }).unwrap();
        assert_eq!((some.len(), some.frames, &some.near_gripper, &some.initial), (all.len(), all.frames, &all.near_gripper, &all.initial));
        let images = |s: &Samples| s.demos.iter().map(|d| d.ep.images.len() + d.ep.wrist.len()).sum::<usize>();
        // Two offsets of sixteen, the first frames and the gripper windows (7 ticks at each of two
        // changes) of about 120-tick episodes: well under half.
        assert!(images(&some) * 2 < images(&all), "kept {} of {} image bytes", images(&some), images(&all));
        for d in &some.demos {
            let kept = d.slots.iter().filter(|&&s| s != DROPPED).count();
            assert_eq!(d.ep.images.len(), kept * d.ep.size[0] * d.ep.size[1] * 3);
            assert_eq!(d.ep.wrist.len(), kept * d.ep.wrist_size * d.ep.wrist_size * 3);
        }
        for e in epochs {
            let order = all.epoch(&preset, &mut epoch_rng(seed, e));
            assert_eq!(order, some.epoch(&preset, &mut epoch_rng(seed, e)), "epoch {e}: the same samples");
            for &(i, t) in &order {
                let (a, b) = (&all.demos[i as usize], &some.demos[i as usize]);
                assert!(a.image(t as usize) == b.image(t as usize) && a.wrist(t as usize) == b.wrist(t as usize), "epoch {e}: demo {i} tick {t}");
            }
            let drop = vec![false; order.len()];
            let (ba, bb) = (batch(&all, &order, &drop, 1.0), batch(&some, &order, &drop, 1.0));
            assert!(ba.patches == bb.patches && ba.wrist == bb.wrist && ba.planes == bb.planes && ba.act_target == bb.act_target, "epoch {e}: the same batch");
        }
        // An epoch outside the run samples frames it dropped; epochs that cover every offset keep
        // every frame, uncompacted.
        let other = all.epoch(&preset, &mut epoch_rng(seed, 7));
        assert!(other.iter().any(|&(i, t)| some.demos[i as usize].slots[t as usize] == DROPPED));
        let every = load_samples(&data, Decoder::Hybrid, &preset, 2, &Keep::Epochs { seed, epochs: 0..preset.frame_stride }).unwrap();
        assert!(every.demos.iter().all(|d| d.slots.is_empty()) && images(&every) == images(&all));
        let _ = std::fs::remove_dir_all(&data);
    }

    #[test]
    fn initial_oversample_adds_each_first_frame_k_times_per_epoch() {
        let data = nominal_dataset("initial", [(Suite::Object, 3), (Suite::Goal, 1)]);
        let plain = Preset::named("tiny").unwrap();
        let more = Preset { initial_oversample: 3, ..plain.clone() };
        let (a, b) = (load_samples(&data, Decoder::Hybrid, &plain, 2, &Keep::All).unwrap(), load_samples(&data, Decoder::Hybrid, &more, 2, &Keep::All).unwrap());
        assert_eq!(b.len(), a.len() + 3 * a.demos.len(), "each demonstration's first frame three more times");
        let (mut without, mut with) = (0, 0);
        for seed in 0..8 {
            let firsts = |s: &Samples, p: &Preset| {
                let order = s.epoch(p, &mut Rng::new(seed));
                (0..s.demos.len() as u32).map(|i| order.iter().filter(|&&x| x == (i, 0)).count()).collect::<Vec<_>>()
            };
            let (fa, fb) = (firsts(&a, &plain), firsts(&b, &more));
            // The strided pass gives a first frame at most once; the epoch's cut to its length may
            // drop a few samples, its cycling repeat a few.
            for (x, y) in fa.iter().zip(&fb) {
                assert!(*x <= 2 && (1..=5).contains(y), "seed {seed}: first frames {fa:?} without, {fb:?} with");
            }
            without += fa.iter().sum::<usize>();
            with += fb.iter().sum::<usize>();
        }
        let n = 8 * a.demos.len();
        assert!(without <= n && with >= without + 5 * n / 2, "over 8 epochs: {without} first frames without, {with} with, of {n} demonstrations");
        let _ = std::fs::remove_dir_all(&data);
    }

    #[test]
    fn the_keypoint_targets_are_the_objects_image_positions_and_the_loss_weighs_them() {
        let data = nominal_dataset("kp", [(Suite::Object, 3), (Suite::Spatial, 0)]);
        let preset = Preset { keypoint_weight: 1.0, keypoints: KEYPOINT_OBJECTS.len(), ..Preset::named("tiny").unwrap() };
        let s = load_samples(&data, Decoder::Hybrid, &preset, 2, &Keep::All).unwrap();
        let metas = Dataset::open(&data).unwrap().meta.episodes;
        let camera = crate::observe::Camera::agent_view();
        for (d, meta) in s.demos.iter().zip(&metas) {
            let inst = crate::tasks::find(meta.suite, meta.task).unwrap().any_instance(meta.init).unwrap();
            assert_eq!(d.kp.len(), d.ep.ticks * KEYPOINT_OBJECTS.len() * 2);
            // Tick 0 against the initial layout itself: each object the scene holds is where the
            // camera sees its centre; the others are masked out and zero.
            for (k, name) in KEYPOINT_OBJECTS.iter().enumerate() {
                let scene = Scene::with_layout(inst.layout.clone());
                match scene.body(name) {
                    Some(body) => {
                        let p = body.translation();
                        let want = camera.image_xy(glam::Vec3::new(p.x, p.y, p.z), 1.0).unwrap();
                        assert_eq!(d.kp_mask[k], 1.0, "{name}");
                        assert!((d.kp[2 * k] - want[0]).abs() < 1e-4 && (d.kp[2 * k + 1] - want[1]).abs() < 1e-4, "{name}: {:?} vs {want:?}", &d.kp[2 * k..2 * k + 2]);
                    }
                    None => assert!(d.kp_mask[k] == 0.0 && d.kp[2 * k] == 0.0 && d.kp[2 * k + 1] == 0.0, "{name} is not in {:?}", meta.suite),
                }
            }
        }
        // The object suite's scene holds its five small objects, the plate and the basket; the
        // spatial suite's none of the named cubes (its two red cubes are `red_cube_a`, `_b`).
        assert_eq!(s.demos[0].kp_mask, [1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 1.0]);
        assert_eq!(s.demos[1].kp_mask[..5], [0.0; 5]);
        // The loss adds the weighted masked mean squared error of the first keypoints.
        let b = batch(&s, &[(0, 5), (1, 0)], &[false, false], 1.0);
        assert_eq!(b.kp_target[..KEYPOINT_OBJECTS.len() * 2], s.demos[0].kp[5 * 16..6 * 16]);
        let device = burn::tensor::Device::flex();
        let m = Model::from_weights(&Weights::init(s.config.clone(), &mut Rng::new(3)).unwrap(), &device);
        let xy = m.forward(&b, &device).kp.unwrap().into_data().as_slice::<f32>().unwrap().to_vec();
        let k = s.config.arch.keypoints;
        let (mut count, mut sq) = (0.0f32, 0.0f32);
        for i in 0..2 {
            for j in 0..KEYPOINT_OBJECTS.len() * 2 {
                let (p, t, w) = (xy[i * k * 2 + j], b.kp_target[i * 16 + j], b.kp_mask[i * 16 + j]);
                count += w;
                sq += w * (p - t) * (p - t);
            }
        }
        let (l0, ..) = m.loss(&b, 0.0, 0.0, &device);
        let (l3, ..) = m.loss(&b, 0.0, 3.0, &device);
        let got = super::super::model::scalar(&l3) - super::super::model::scalar(&l0);
        assert!(got > 0.0 && (got - 3.0 * sq / count).abs() < 1e-3 * got.max(1.0), "{got} vs {}", 3.0 * sq / count);
    }

    #[test]
    fn the_auxiliary_targets_are_the_instructions_objects_relative_to_the_hand() {
        // A long-suite task names four objects (two placements); the goal suite's drawer one.
        let data = nominal_dataset("aux", [(Suite::Long, 9), (Suite::Goal, 1)]);
        let preset = Preset { aux: AUX_OBJECTS, aux_weight: 1.0, ..Preset::named("tiny").unwrap() };
        let s = load_samples(&data, Decoder::Hybrid, &preset, 2, &Keep::All).unwrap();
        assert_eq!(s.config.arch.aux, AUX_OBJECTS);
        let metas = Dataset::open(&data).unwrap().meta.episodes;
        assert!(metas.iter().all(|m| m.success) && s.demos.len() == metas.len());
        for (d, meta) in s.demos.iter().zip(&metas) {
            let inst = crate::tasks::find(meta.suite, meta.task).unwrap().any_instance(meta.init).unwrap();
            let names = crate::expert::cot::relevant(&inst.goals);
            let expect_slots = names.len().min(AUX_OBJECTS);
            assert!(expect_slots >= 1);
            assert_eq!(d.aux_mask.iter().filter(|&&m| m == 1.0).count(), expect_slots, "{names:?}");
            // Tick 0 checked against the initial scene itself, not the stored poses.
            let scene = Scene::with_layout(inst.layout.clone());
            let tcp = scene.tcp_pose().translation;
            for (k, n) in names.iter().take(AUX_OBJECTS).enumerate() {
                let p = scene.body(n).unwrap().translation();
                let want = [p.x - tcp.x, p.y - tcp.y, p.z - tcp.z].map(|v| 10.0 * v);
                for (c, &w) in want.iter().enumerate() {
                    assert!((d.aux[k * 3 + c] - w).abs() < 1e-4, "{n}[{c}]: {} vs {w}", d.aux[k * 3 + c]);
                }
            }
            // Empty slots are zero and masked out.
            assert!(d.aux[expect_slots * 3..AUX_OBJECTS * 3].iter().all(|&v| v == 0.0));
            assert_eq!(d.aux.len(), d.ep.ticks * AUX_OBJECTS * 3);
        }
        // A batch carries each sample's targets and masks, three values per slot.
        let b = batch(&s, &[(0, 3), (1, 0)], &[false, true], 1.0);
        assert_eq!(b.aux_target.len(), 2 * AUX_OBJECTS * 3);
        assert_eq!(b.aux_target[..AUX_OBJECTS * 3], s.demos[0].aux[3 * AUX_OBJECTS * 3..4 * AUX_OBJECTS * 3]);
        assert_eq!(b.aux_mask[AUX_OBJECTS * 3..], s.demos[1].aux_mask.iter().flat_map(|&m| [m; 3]).collect::<Vec<_>>()[..]);
        // The loss adds the weighted masked mean squared error of the head's output.
        let device = burn::tensor::Device::flex();
        let m = Model::from_weights(&Weights::init(s.config.clone(), &mut Rng::new(3)).unwrap(), &device);
        let pred = m.forward(&b, &device).aux.unwrap().into_data().as_slice::<f32>().unwrap().to_vec();
        let (count, sq) = pred.iter().zip(&b.aux_target).zip(&b.aux_mask).fold((0.0f32, 0.0f32), |(n, e), ((p, t), m)| (n + m, e + m * (p - t) * (p - t)));
        let (l0, ..) = m.loss(&b, 0.0, 0.0, &device);
        let (l2, ..) = m.loss(&b, 2.0, 0.0, &device);
        let got = super::super::model::scalar(&l2) - super::super::model::scalar(&l0);
        assert!((got - 2.0 * sq / count).abs() < 1e-3 * got.abs().max(1.0), "{got} vs {}", 2.0 * sq / count);

        // `tag_weight` weighs exactly the targets inside a location tag's brackets, `)` included.
        let (plain, tagged) = (batch(&s, &[(0, 0)], &[false], 1.0), batch(&s, &[(0, 0)], &[false], 7.0));
        let vocab = &s.config.cot_vocab;
        let label = s.demos[0].ep.cot_text(0);
        let n_tags: usize = crate::policy::probe::tags(label).iter().map(|t| vocab.encode(t).len() + 1).sum();
        assert!(n_tags >= 4, "a long-suite CoT tags its objects: {label}");
        let mut inside = false;
        for k in 0..plain.cot_len {
            let (w1, w7) = (plain.cot_weight[k], tagged.cot_weight[k]);
            if plain.cot[k] == i64::from(vocab.id("(")) {
                inside = true;
            }
            let want = if w1 == 0.0 { 0.0 } else if inside { 7.0 } else { 1.0 };
            assert_eq!(w7, want, "slot {k}: target {}", vocab.decode(&[plain.cot_target[k] as u32]));
            if plain.cot_target[k] == i64::from(vocab.id(")")) {
                inside = false;
            }
        }
        assert_eq!(tagged.cot_weight.iter().filter(|&&w| w == 7.0).count(), n_tags, "{label}");
        let _ = std::fs::remove_dir_all(&data);
    }
}
