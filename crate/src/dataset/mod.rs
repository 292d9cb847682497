//! The demonstration dataset: expert episodes (and labelled failure rollouts) with, per tick, the
//! policy's two images (agent view, wrist view), proprio, the action executed and the clean label,
//! the chain of thought, a keyframe flag, a progress label, a success flag, and every named body's
//! pose (to re-render or check a replay).
//!
//! Two rules make it a fair training set:
//! - **Held-out states.** Episodes are recorded on demonstration initial states
//!   ([`crate::tasks::DEMO_STATES`], indices 50 and up), never on the evaluation's 0–49; `data
//!   check` and training refuse a dataset that holds an evaluation state.
//! - **Clean labels (DART, Laskey et al. 2017).** The expert's exploration noise is added to the
//!   executed action only; the label is its noiseless command at that tick, so the data covers
//!   the states the noise leads to while the policy learns the correction, not the noise.
//!
//! # On-disk format, version 2
//!
//! A directory:
//! - `dataset.json`: [`Meta`]: format name and version, image sizes, dimensions, the noise, the
//!   list of episodes (file, suite, task, initial state, seed, mode, instruction, success, ticks,
//!   keyframes, subtasks, payload checksum), normalisation statistics, and the command that made it.
//! - `episodes/NNNNNN.bin`, one per episode: a 64-byte little-endian header, then the payload.
//!   Header: magic `VLAEPIS\0`, version `u32`, ticks `u32`, width `u16`, height `u16`,
//!   proprio dim `u16`, action dim `u16`, bodies `u16`, CoT strings `u16`, wrist side `u16`,
//!   reserved `u16`, payload length `u64`, image block length `u64` (compressed), wrist block
//!   length `u64`, FNV-1a 64 of the payload `u64`.
//!   Payload, in order: the CoT string table (`u16` length + UTF-8 each); per tick, as arrays:
//!   proprio `f32[T][P]`, executed action `f32[T][7]`, label `f32[T][7]`, CoT index `u16[T]`,
//!   flags `u8[T]` (bit 0 keyframe, bit 1 goals hold), progress `f32[T]`, body poses
//!   `f32[T][B][7]` (x, y, z, qx, qy, qz, qw in the order of `Meta::episodes[i].bodies`); then the
//!   agent images, RGB `u8[T][H][W][3]`, as one zlib (deflate) block (consecutive frames sit
//!   inside deflate's 32 KiB window, so the block is small), then the wrist images, RGB
//!   `u8[T][S][S][3]`, as another.
//!
//! Reading checks everything (magic, version, sizes, checksum, UTF-8, indices) and fails with the
//! file and what is wrong; nothing is skipped.

use crate::expert::{Expert, Mode};
use crate::observe::{DEFAULT_SIZE, Proprio, Renderer, WRIST_SIZE};
use crate::rng::Rng;
use crate::scene::hash::TrajectoryHash;
use crate::scene::{ACTION_DIM, Scene};
use crate::tasks::{self, Monitor, Suite};
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// The dataset format version this build writes and reads (2: labels and wrist images).
pub const VERSION: u32 = 2;
/// The format name in `dataset.json`.
pub const FORMAT: &str = "vla-lab-dataset";
/// Episode file magic.
pub const MAGIC: [u8; 8] = *b"VLAEPIS\0";
/// Proprio dimension: TCP position (3), TCP quaternion (4), gripper width (1).
pub const PROPRIO_DIM: usize = 8;
const HEADER_LEN: usize = 64;

/// Per-tick flag: a keyframe (the first tick, and every change of the gripper command).
pub const FLAG_KEYFRAME: u8 = 1;
/// Per-tick flag: all of the task's goals hold after this tick's action.
pub const FLAG_SUCCESS: u8 = 2;

/// Per-dimension statistics for normalisation.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stats {
    /// Mean.
    pub mean: Vec<f32>,
    /// Standard deviation.
    pub std: Vec<f32>,
    /// Minimum.
    pub min: Vec<f32>,
    /// Maximum.
    pub max: Vec<f32>,
    /// 1st percentile (OpenVLA normalises actions between q01 and q99).
    pub q01: Vec<f32>,
    /// 99th percentile.
    pub q99: Vec<f32>,
}

impl Stats {
    /// Statistics of `rows`, `dim` numbers per row, flattened.
    pub fn of(rows: &[f32], dim: usize) -> Self {
        let n = rows.len() / dim.max(1);
        let mut s = Stats { mean: vec![0.0; dim], std: vec![0.0; dim], min: vec![0.0; dim], max: vec![0.0; dim], q01: vec![0.0; dim], q99: vec![0.0; dim] };
        if n == 0 {
            return s;
        }
        for d in 0..dim {
            let mut col: Vec<f32> = rows.iter().skip(d).step_by(dim).copied().collect();
            let mean = col.iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64;
            let var = col.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / n as f64;
            col.sort_by(f32::total_cmp);
            s.mean[d] = mean as f32;
            s.std[d] = var.sqrt() as f32;
            s.min[d] = col[0];
            s.max[d] = col[n - 1];
            s.q01[d] = col[((n - 1) as f64 * 0.01).round() as usize];
            s.q99[d] = col[((n - 1) as f64 * 0.99).round() as usize];
        }
        s
    }
}

/// One episode's entry in `dataset.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeMeta {
    /// File name under `episodes/`.
    pub file: String,
    /// Suite.
    pub suite: Suite,
    /// Task index.
    pub task: usize,
    /// Initial state.
    pub init: usize,
    /// Episode seed (expert noise).
    pub seed: u64,
    /// How the expert behaved (`nominal`, or a failure mode).
    pub mode: Mode,
    /// The instruction.
    pub instruction: String,
    /// Whether all goals held before the step limit.
    pub success: bool,
    /// Ticks recorded.
    pub ticks: usize,
    /// Ticks that are keyframes.
    pub keyframes: Vec<usize>,
    /// The subtasks in the order worked on.
    pub subtasks: Vec<String>,
    /// Names of the bodies whose poses are stored, in order.
    pub bodies: Vec<String>,
    /// Trajectory hash at the end (replay check).
    pub hash: String,
    /// FNV-1a 64 of the file's payload, hex.
    pub checksum: String,
    /// Why the episode ended before its step limit without success (physics diverged), if so.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Ticks a learned policy drove before the expert took over, unrecorded (a takeover episode
    /// of `vla-lab data takeover`; 0, and absent from the file, for a demonstration).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub rollin: u32,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Meta {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`] for files this build reads.
    pub version: u32,
    /// Image width and height, pixels (RGB).
    pub image: [usize; 2],
    /// Wrist image side, pixels (RGB).
    pub wrist: usize,
    /// σ of the expert's noise on the executed xyz commands of nominal episodes, action units.
    pub noise: f32,
    /// Which initial states the episodes start from (they must all be demonstration states).
    pub initial_states: String,
    /// Proprio dimension.
    pub proprio_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Control rate, Hz.
    pub control_hz: f32,
    /// The episodes.
    pub episodes: Vec<EpisodeMeta>,
    /// Label (clean action) statistics over the successful episodes.
    pub action_stats: Stats,
    /// Proprio statistics over the successful episodes.
    pub proprio_stats: Stats,
    /// The command line that generated it, and the crate version.
    pub generator: String,
}

/// One episode in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Ticks.
    pub ticks: usize,
    /// Image width, height.
    pub size: [usize; 2],
    /// Proprio, `[T][PROPRIO_DIM]` flattened.
    pub proprio: Vec<f32>,
    /// Executed actions (label plus the expert's noise), `[T][7]` flattened: what the world model
    /// learns from.
    pub actions: Vec<f32>,
    /// Labels: the expert's noiseless commands, `[T][7]` flattened: what the policy learns.
    pub labels: Vec<f32>,
    /// The distinct chains of thought.
    pub cot_table: Vec<String>,
    /// Per tick, an index into `cot_table`.
    pub cot: Vec<u16>,
    /// Per tick, [`FLAG_KEYFRAME`] | [`FLAG_SUCCESS`].
    pub flags: Vec<u8>,
    /// Per tick, progress in [0, 1] (linear in time over the episode; see the README).
    pub progress: Vec<f32>,
    /// Per tick, the poses of the stored bodies, `[T][B][7]` flattened.
    pub poses: Vec<f32>,
    /// Bodies per tick in `poses`.
    pub n_bodies: usize,
    /// Images, `[T][H][W][3]` flattened.
    pub images: Vec<u8>,
    /// Wrist image side.
    pub wrist_size: usize,
    /// Wrist images, `[T][S][S][3]` flattened.
    pub wrist: Vec<u8>,
    /// Ticks per plan in `plans` (0: none stored; demonstrations store none).
    pub plan_len: usize,
    /// Per tick, the expert's plan from that tick's state: its labels for this tick and the
    /// `plan_len − 1` after it had it driven from there, simulated on a copy of the scene,
    /// `[T][plan_len][7]` flattened. A policy episode's labels after `t` are the expert's at the
    /// states the policy reached; the plan is what it would have done from `s_t`, and what an
    /// action chunk of the policy learns from ([`record_policy`]).
    pub plans: Vec<f32>,
}

impl Episode {
    /// The chain of thought of tick `t`.
    pub fn cot_text(&self, t: usize) -> &str {
        &self.cot_table[self.cot[t] as usize]
    }

    /// The RGB image of tick `t`.
    pub fn image(&self, t: usize) -> &[u8] {
        let n = self.size[0] * self.size[1] * 3;
        &self.images[t * n..(t + 1) * n]
    }

    /// The wrist camera's RGB image of tick `t`.
    pub fn wrist(&self, t: usize) -> &[u8] {
        let n = self.wrist_size * self.wrist_size * 3;
        &self.wrist[t * n..(t + 1) * n]
    }

    /// Serialises to the episode file's bytes (header + payload).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut payload = Vec::new();
        for s in &self.cot_table {
            payload.extend_from_slice(&(s.len() as u16).to_le_bytes());
            payload.extend_from_slice(s.as_bytes());
        }
        for v in self.proprio.iter().chain(&self.actions).chain(&self.labels) {
            payload.extend_from_slice(&v.to_le_bytes());
        }
        for i in &self.cot {
            payload.extend_from_slice(&i.to_le_bytes());
        }
        payload.extend_from_slice(&self.flags);
        for v in self.progress.iter().chain(&self.poses).chain(&self.plans) {
            payload.extend_from_slice(&v.to_le_bytes());
        }
        let images = miniz_oxide::deflate::compress_to_vec_zlib(&self.images, 6);
        let image_len = images.len();
        payload.extend_from_slice(&images);
        let wrist = miniz_oxide::deflate::compress_to_vec_zlib(&self.wrist, 6);
        let wrist_len = wrist.len();
        payload.extend_from_slice(&wrist);
        let mut h = TrajectoryHash::new();
        h.add_bytes(&payload);
        let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(self.ticks as u32).to_le_bytes());
        for v in [self.size[0], self.size[1], PROPRIO_DIM, ACTION_DIM, self.n_bodies, self.cot_table.len(), self.wrist_size, self.plan_len] {
            out.extend_from_slice(&(v as u16).to_le_bytes());
        }
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&(image_len as u64).to_le_bytes());
        out.extend_from_slice(&(wrist_len as u64).to_le_bytes());
        out.extend_from_slice(&h.value().to_le_bytes());
        out.extend_from_slice(&payload);
        out
    }

    /// Parses an episode file's bytes; `file` names it in errors.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self> {
        Self::parse(bytes, file, true)
    }

    /// Parses an episode file's bytes, checked as [`Episode::from_bytes`] checks them, but leaves
    /// both image blocks compressed and the episode's `images` and `wrist` empty: what a reader of
    /// states and actions only (the world model's training) needs, at a twentieth of the memory.
    pub fn states_from_bytes(bytes: &[u8], file: &str) -> Result<Self> {
        Self::parse(bytes, file, false)
    }

    fn parse(bytes: &[u8], file: &str, with_images: bool) -> Result<Self> {
        let bad = |reason: String| Error::Data { file: file.to_string(), reason };
        if bytes.len() < HEADER_LEN {
            return Err(bad(format!("truncated: {} bytes, shorter than the {HEADER_LEN}-byte header", bytes.len())));
        }
        if bytes[..8] != MAGIC {
            return Err(bad(format!("not a vla-lab episode file (magic {:?}, expected {:?})", &bytes[..8], MAGIC)));
        }
        let u16_at = |o: usize| u16::from_le_bytes([bytes[o], bytes[o + 1]]) as usize;
        let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
        let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().expect("8 bytes"));
        let version = u32_at(8);
        if version != VERSION {
            return Err(bad(format!("format version {version}, this build reads version {VERSION}; regenerate the dataset with `vla-lab demos`")));
        }
        let ticks = u32_at(12) as usize;
        let (w, hgt, pd, ad, nb, nc, ws, pl) = (u16_at(16), u16_at(18), u16_at(20), u16_at(22), u16_at(24), u16_at(26), u16_at(28), u16_at(30));
        if pd != PROPRIO_DIM || ad != ACTION_DIM {
            return Err(bad(format!("proprio/action dims {pd}/{ad}, expected {PROPRIO_DIM}/{ACTION_DIM}")));
        }
        let payload_len = u64_at(32) as usize;
        let image_len = u64_at(40) as usize;
        let wrist_len = u64_at(48) as usize;
        let checksum = header_checksum(bytes);
        let payload = &bytes[HEADER_LEN..];
        if payload.len() != payload_len {
            return Err(bad(format!("truncated or padded: payload is {} bytes, the header says {payload_len}", payload.len())));
        }
        let mut h = TrajectoryHash::new();
        h.add_bytes(payload);
        if h.value() != checksum {
            return Err(bad(format!("corrupted: payload checksum {:016x}, the header says {checksum:016x}", h.value())));
        }
        // Every tick stores at least its flag byte: a tick count past the payload's length is a
        // corrupted header, refused before anything is allocated for it.
        if ticks > payload.len() {
            return Err(bad(format!("the header claims {ticks} ticks, more than the payload's {} bytes can hold", payload.len())));
        }
        let mut r = Reader { b: payload, o: 0, file };
        let mut cot_table = Vec::with_capacity(nc);
        for _ in 0..nc {
            let n = r.u16()? as usize;
            let s = r.take(n)?;
            cot_table.push(std::str::from_utf8(s).map_err(|e| bad(format!("a CoT string is not UTF-8: {e}")))?.to_string());
        }
        let proprio = r.f32s(ticks * PROPRIO_DIM)?;
        let actions = r.f32s(ticks * ACTION_DIM)?;
        let labels = r.f32s(ticks * ACTION_DIM)?;
        let mut cot = Vec::with_capacity(ticks);
        for _ in 0..ticks {
            let i = r.u16()?;
            if i as usize >= nc {
                return Err(bad(format!("CoT index {i} out of the table of {nc}")));
            }
            cot.push(i);
        }
        let flags = r.take(ticks)?.to_vec();
        let progress = r.f32s(ticks)?;
        let poses = r.f32s(ticks * nb * 7)?;
        let plans = r.f32s(ticks * pl * ACTION_DIM)?;
        let block = r.take(image_len)?;
        let wrist_block = r.take(wrist_len)?;
        if r.o != payload.len() {
            return Err(bad(format!("{} unexpected bytes after the image block", payload.len() - r.o)));
        }
        // Inflated to at most the size the header implies (a corrupted block cannot balloon).
        let (image_bytes, wrist_bytes) = match (ticks.checked_mul(w * hgt * 3), ticks.checked_mul(ws * ws * 3)) {
            (Some(a), Some(b)) => (a, b),
            _ => return Err(bad(format!("the header's image sizes ({ticks} ticks of {w}×{hgt} and {ws}×{ws}) overflow"))),
        };
        if !with_images {
            return Ok(Self { ticks, size: [w, hgt], proprio, actions, labels, cot_table, cot, flags, progress, poses, n_bodies: nb, images: Vec::new(), wrist_size: ws, wrist: Vec::new(), plan_len: pl, plans });
        }
        let images = miniz_oxide::inflate::decompress_to_vec_zlib_with_limit(block, image_bytes).map_err(|e| bad(format!("the image block does not inflate to {ticks}×{w}×{hgt}×3 bytes: {e:?}")))?;
        if images.len() != image_bytes {
            return Err(bad(format!("image block holds {} bytes, expected {ticks}×{w}×{hgt}×3", images.len())));
        }
        let wrist = miniz_oxide::inflate::decompress_to_vec_zlib_with_limit(wrist_block, wrist_bytes).map_err(|e| bad(format!("the wrist image block does not inflate to {ticks}×{ws}×{ws}×3 bytes: {e:?}")))?;
        if wrist.len() != wrist_bytes {
            return Err(bad(format!("wrist image block holds {} bytes, expected {ticks}×{ws}×{ws}×3", wrist.len())));
        }
        Ok(Self { ticks, size: [w, hgt], proprio, actions, labels, cot_table, cot, flags, progress, poses, n_bodies: nb, images, wrist_size: ws, wrist, plan_len: pl, plans })
    }
}

/// The payload checksum in an episode file's header (`bytes` already checked to hold a header).
fn header_checksum(bytes: &[u8]) -> u64 {
    u64::from_le_bytes(bytes[56..64].try_into().expect("the header holds 8 checksum bytes at 56"))
}

struct Reader<'a> {
    b: &'a [u8],
    o: usize,
    file: &'a str,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        // `o ≤ len` always; `o + n` could overflow with a length from a corrupted header.
        if n > self.b.len() - self.o {
            return Err(Error::Data { file: self.file.to_string(), reason: format!("payload ends at byte {} but a field needs {n} bytes from {}", self.b.len(), self.o) });
        }
        let b: &'a [u8] = self.b;
        let s = &b[self.o..self.o + n];
        self.o += n;
        Ok(s)
    }
    fn u16(&mut self) -> Result<u16> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    fn f32s(&mut self, n: usize) -> Result<Vec<f32>> {
        let s = self.take(n * 4)?;
        Ok(s.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
}

/// The names of the bodies whose poses an episode stores: every named body but the table.
fn stored_bodies(scene: &Scene) -> Vec<String> {
    scene.named_bodies().iter().filter(|b| b.name != "table").map(|b| b.name.clone()).collect()
}

/// What to record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeJob {
    /// Suite.
    pub suite: Suite,
    /// Task.
    pub task: usize,
    /// Initial state.
    pub init: usize,
    /// The expert's mode.
    pub mode: Mode,
    /// Seed of the expert's noise.
    pub seed: u64,
    /// σ of the noise on the executed xyz commands of a nominal episode (the failure modes keep
    /// their own), action units.
    pub noise: f32,
}

/// σ of the executed actions' noise in nominal demonstrations by default (`vla-lab demos
/// --noise`), action units: the expert's own 0.03 (README: what other values measured).
pub const DEFAULT_NOISE: f32 = 0.03;

impl EpisodeJob {
    /// A nominal demonstration of `suite`'s task `task` from initial state `init`, its noise
    /// seeded by `seed`, at the default σ ([`DEFAULT_NOISE`]).
    pub fn nominal(suite: Suite, task: usize, init: usize, seed: u64) -> Self {
        Self { suite, task, init, mode: Mode::Nominal, seed, noise: DEFAULT_NOISE }
    }
}

/// Records one expert episode: the executed action carries the noise, the label does not.
pub fn record(job: &EpisodeJob) -> Result<(Episode, EpisodeMeta)> {
    record_with(job, None)
}

/// Records one takeover episode (DAgger-style, Ross et al. 2011): `policy` drives the arm for
/// the first `rollin` ticks of `job`'s episode (or until the task succeeds), unrecorded; then the
/// expert takes over from the state the policy left ([`Expert::take_over`]) and the episode is
/// recorded from there as a demonstration is. The data then holds the expert's corrections from
/// the states the policy itself drifts into (the wrong object held, a grasp a few centimetres
/// off), which demonstrations from the initial state never visit. The episode's metadata says
/// how many ticks the policy drove ([`EpisodeMeta::rollin`]); its trajectory hash covers them.
pub fn record_takeover(job: &EpisodeJob, rollin: u32, policy: &mut dyn crate::eval::Policy) -> Result<(Episode, EpisodeMeta)> {
    record_with(job, Some((rollin, policy)))
}

fn record_with(job: &EpisodeJob, rollin: Option<(u32, &mut dyn crate::eval::Policy)>) -> Result<(Episode, EpisodeMeta)> {
    let task = tasks::find(job.suite, job.task)?;
    let instance = task.any_instance(job.init)?;
    let mut expert = Expert::new(&instance, job.mode, Rng::new(job.seed).split(crate::eval::POLICY_STREAM));
    if job.mode == Mode::Nominal {
        expert = expert.with_noise(job.noise);
    }
    // The roll-in: the policy's episode (the evaluation's engine, its own seed stream) for up to
    // `ticks` ticks, stopping early where it succeeds or fails; the expert takes over from there.
    let (mut scene, mut monitor, mut success, mut error, start) = match rollin {
        Some((ticks, policy)) => {
            let mut ep = crate::eval::Episode::new(&instance, crate::scene::Perturbation::default(), job.seed, crate::eval::episode::ROLLIN_STREAM, policy);
            ep.run(policy, ticks, &mut |_, _| {});
            let (success, error, start) = (ep.success(), ep.error().map(str::to_string), ep.steps());
            let (scene, monitor) = ep.into_parts();
            expert.take_over(&scene);
            (scene, monitor, success, error, start)
        }
        None => (Scene::with_layout(instance.layout.clone()), Monitor::new(instance.goals.clone()), false, None, 0u32),
    };
    let mut rec = Recorder::new(&scene);
    // A roll-in that diverged records nothing; one that succeeded records the expert's first
    // tick of staying put (its `finish`).
    let end = if error.is_some() { start } else { instance.max_steps };
    for _ in start..end {
        let action = expert.act(&scene);
        let cot = expert.cot(&scene);
        let frame = rec.before(&scene, expert.subtask(), &cot)?;
        if let Err(e) = scene.step(&action) {
            // Physics blew up (rare: an object forced through the table by a perturbed rollout).
            // The episode ends here as a failure that says why; the ticks before are kept.
            rec.abort();
            error = Some(e.to_string());
            break;
        }
        success = monitor.update(&scene);
        rec.after(frame, &action, &expert.label(), cot, success)?;
        if success {
            break;
        }
    }
    Ok(rec.finish(job, &instance, Outcome { mode: job.mode, success, hash: scene.trajectory_hash(), error, rollin: start }))
}

/// Records one episode that a learned policy drives from the initial state to its end, tick by
/// tick ([`Mode::Policy`]): the frames are the policy's own states, its successes and its
/// failures, which is what the reasoner's value and world model must judge and predict (the
/// demonstrations and the scripted failure modes never reach most of them). The executed action
/// is the policy's; the label and the chain of thought are the expert's for the same state, a
/// fresh expert resuming at every tick at the phase the scene is in ([`Expert::resume`]: DAgger's
/// labelling, Ross et al. 2011: a lowering hand is labelled lowering, a held carry carrying, so
/// the labels agree with the demonstrations' in the states they share). The policy's episode is the
/// evaluation's engine ([`crate::eval::Episode`]) with the roll-in's seed stream.
///
/// With `plan` > 0 every tick also stores the expert's plan from its state ([`Episode::plans`]):
/// the resumed expert driven `plan` ticks on a copy of the scene, its label at each. The episode
/// itself (actions, trajectory, hash) is the same with or without plans.
pub fn record_policy(job: &EpisodeJob, plan: usize, policy: &mut dyn crate::eval::Policy) -> Result<(Episode, EpisodeMeta)> {
    let task = tasks::find(job.suite, job.task)?;
    let instance = task.any_instance(job.init)?;
    let plan = u16::try_from(plan).map_err(|_| Error::invalid("plan", plan, "expected at most 65535 ticks"))? as usize;
    let mut run = crate::eval::Episode::new(&instance, crate::scene::Perturbation::default(), job.seed, crate::eval::episode::ROLLIN_STREAM, policy);
    let mut rec = Recorder::new(run.scene());
    rec.ep.plan_len = plan;
    let mut shadow = (plan > 0).then(|| Scene::with_layout(instance.layout.clone()));
    while !run.done() {
        let mut expert = Expert::new(&instance, Mode::Nominal, Rng::new(job.seed).split(crate::eval::POLICY_STREAM)).with_noise(0.0);
        expert.resume(run.scene());
        expert.act(run.scene());
        let cot = expert.cot(run.scene());
        let mut frame = rec.before(run.scene(), expert.subtask(), &cot)?;
        if let Some(shadow) = shadow.as_mut() {
            frame.plan = expert_plan(shadow, run.scene(), &expert, plan);
        }
        match run.tick(policy) {
            Some(t) => rec.after(frame, &t.action, &expert.label(), cot, t.success)?,
            None => rec.abort(),
        }
    }
    let outcome = Outcome { mode: Mode::Policy, success: run.success(), hash: run.scene().trajectory_hash(), error: run.error().map(str::to_string), rollin: 0 };
    Ok(rec.finish(job, &instance, outcome))
}

/// The expert's plan of `len` ticks from `scene`'s state, flattened `[len][7]`: `expert` (which
/// has acted on `scene` this tick, without noise) copied and driven on `shadow`, put back to
/// `scene`'s state first; its label at each tick (`len` ≥ 1). Where the copy's physics fails the last label
/// stands for the rest.
fn expert_plan(shadow: &mut Scene, scene: &Scene, expert: &Expert, len: usize) -> Vec<f32> {
    shadow.restore_owned(scene.snapshot());
    let mut e = expert.clone();
    let mut label = e.label();
    let mut out = Vec::with_capacity(len * ACTION_DIM);
    out.extend_from_slice(&label);
    let mut stepping = true;
    for _ in 1..len {
        stepping = stepping && shadow.step(&label).is_ok();
        if stepping {
            e.act(shadow);
            label = e.label();
        }
        out.extend_from_slice(&label);
    }
    out
}

/// An episode being recorded, tick by tick: the two cameras, the stored bodies, the frames so far.
struct Recorder {
    renderer: Renderer,
    wrist: Renderer,
    bodies: Vec<String>,
    handles: Vec<rapier3d::prelude::RigidBodyHandle>,
    ep: Episode,
    subtasks: Vec<String>,
    keyframes: Vec<usize>,
    last_grip: Option<bool>,
}

/// A tick's observation, taken before its step.
struct Frame {
    image: crate::observe::Image,
    wrist: crate::observe::Image,
    proprio: Proprio,
    /// The expert's plan from this state (empty where the episode stores none).
    plan: Vec<f32>,
}

impl Recorder {
    fn new(scene: &Scene) -> Self {
        let bodies = stored_bodies(scene);
        let handles = bodies.iter().map(|n| scene.handle(n).expect("stored bodies are named")).collect();
        let (w, h) = (DEFAULT_SIZE as usize, DEFAULT_SIZE as usize);
        let ep = Episode {
            ticks: 0,
            size: [w, h],
            proprio: Vec::new(),
            actions: Vec::new(),
            labels: Vec::new(),
            cot_table: Vec::new(),
            cot: Vec::new(),
            flags: Vec::new(),
            progress: Vec::new(),
            poses: Vec::new(),
            n_bodies: bodies.len(),
            images: Vec::new(),
            wrist_size: WRIST_SIZE as usize,
            wrist: Vec::new(),
            plan_len: 0,
            plans: Vec::new(),
        };
        Self { renderer: Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE), wrist: Renderer::wrist(WRIST_SIZE), bodies, handles, ep, subtasks: Vec::new(), keyframes: Vec::new(), last_grip: None }
    }

    /// The tick's views and proprio, and the bodies' poses, before its step; checks the chain of
    /// thought and notes the subtask.
    fn before(&mut self, scene: &Scene, subtask: &str, cot: &str) -> Result<Frame> {
        let frame = Frame { image: self.renderer.render(scene), wrist: self.wrist.render(scene), proprio: Proprio::of(scene), plan: Vec::new() };
        crate::expert::cot::check(cot).map_err(|e| Error::invalid("chain of thought", cot, e))?;
        if self.subtasks.last().map(String::as_str) != Some(subtask) {
            self.subtasks.push(subtask.to_string());
        }
        for body in &self.handles {
            let pose = scene.bodies()[*body].position();
            let (tr, r) = (pose.translation, pose.rotation);
            self.ep.poses.extend_from_slice(&[tr.x, tr.y, tr.z, r.x, r.y, r.z, r.w]);
        }
        Ok(frame)
    }

    /// The tick's step failed: its poses are dropped and nothing of it is kept.
    fn abort(&mut self) {
        self.ep.poses.truncate(self.ep.ticks * self.ep.n_bodies * 7);
    }

    /// The tick stepped: its frame, `action` executed, `label`, chain of thought and whether the
    /// goals hold after it are kept.
    fn after(&mut self, frame: Frame, action: &[f32; ACTION_DIM], label: &[f32; ACTION_DIM], cot: String, success: bool) -> Result<()> {
        let ep = &mut self.ep;
        let grip = action[6] > 0.0;
        let key = self.last_grip != Some(grip);
        self.last_grip = Some(grip);
        ep.images.extend_from_slice(&frame.image.rgb);
        ep.wrist.extend_from_slice(&frame.wrist.rgb);
        ep.proprio.extend_from_slice(&frame.proprio.to_array());
        ep.actions.extend_from_slice(action);
        ep.labels.extend_from_slice(label);
        if frame.plan.len() != ep.plan_len * ACTION_DIM {
            return Err(Error::invalid("plan", frame.plan.len(), format!("expected {} values ({} ticks of {ACTION_DIM})", ep.plan_len * ACTION_DIM, ep.plan_len)));
        }
        ep.plans.extend_from_slice(&frame.plan);
        let idx = match ep.cot_table.iter().position(|c| *c == cot) {
            Some(i) => i,
            None => {
                ep.cot_table.push(cot);
                ep.cot_table.len() - 1
            }
        };
        ep.cot.push(u16::try_from(idx).map_err(|_| Error::invalid("chain of thought table", idx, "more than 65535 distinct strings in one episode"))?);
        if key {
            self.keyframes.push(ep.ticks);
        }
        ep.flags.push(if key { FLAG_KEYFRAME } else { 0 } | if success { FLAG_SUCCESS } else { 0 });
        ep.ticks += 1;
        Ok(())
    }

    /// The episode of `job` on `instance`, with its progress labels, and its metadata.
    fn finish(mut self, job: &EpisodeJob, instance: &tasks::Instance, o: Outcome) -> (Episode, EpisodeMeta) {
        let n = self.ep.ticks.max(2) - 1;
        self.ep.progress = (0..self.ep.ticks).map(|t| t as f32 / n as f32).collect();
        let meta = EpisodeMeta {
            file: String::new(),
            suite: job.suite,
            task: job.task,
            init: job.init,
            seed: job.seed,
            mode: o.mode,
            instruction: instance.instruction.clone(),
            success: o.success,
            ticks: self.ep.ticks,
            keyframes: self.keyframes,
            subtasks: self.subtasks,
            bodies: self.bodies,
            hash: format!("{:016x}", o.hash),
            checksum: String::new(),
            error: o.error,
            rollin: o.rollin,
        };
        (self.ep, meta)
    }
}

/// How a recorded episode ended, for its metadata.
struct Outcome {
    mode: Mode,
    success: bool,
    hash: u64,
    error: Option<String>,
    rollin: u32,
}

/// The jobs of a default dataset: for each task, `per_task` nominal demonstrations on the
/// demonstration states `INIT_STATES..` (never an evaluation state) and `failures` failure
/// rollouts cycling through the failure modes on the same states; `noise` is the nominal
/// episodes' executed-action σ.
pub fn plan(suites: &[Suite], per_task: usize, failures: usize, seed: u64, noise: f32) -> Vec<EpisodeJob> {
    let mut out = Vec::new();
    let n = tasks::DEMO_STATES;
    for &suite in suites {
        for task in 0..tasks::TASKS_PER_SUITE {
            for k in 0..per_task.min(n) {
                let init = tasks::INIT_STATES + k;
                out.push(EpisodeJob { suite, task, init, mode: Mode::Nominal, seed: crate::eval::episode_seed(seed, suite, task, init), noise });
            }
            for k in 0..failures {
                let init = tasks::INIT_STATES + k % n;
                let mode = Mode::ALL[1 + k % 3];
                out.push(EpisodeJob { suite, task, init, mode, seed: crate::eval::episode_seed(seed ^ 0xFA11, suite, task, init) ^ k as u64, noise });
            }
        }
    }
    out
}

/// Which of a dataset's episodes a model learns from (`--episodes` of `train world-model`,
/// `train value` and `train sft`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeSet {
    /// Every episode: demonstrations, failure rollouts, takeovers and policy episodes.
    #[default]
    All,
    /// Only the episodes a learned policy drove (`vla-lab data rollouts`): the value then
    /// estimates that policy's own chance of success from a state, V^π, on the states it visits.
    Policy,
    /// Only the expert's episodes (demonstrations, failure rollouts, takeovers).
    Expert,
}

impl EpisodeSet {
    /// Parses `all`, `policy` or `expert`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "all" => Ok(Self::All),
            "policy" => Ok(Self::Policy),
            "expert" => Ok(Self::Expert),
            _ => Err(Error::invalid("--episodes", s, "expected all, policy (the episodes of `data rollouts`) or expert")),
        }
    }

    /// The flag's value.
    pub fn name(self) -> &'static str {
        match self {
            Self::All => "all",
            Self::Policy => "policy",
            Self::Expert => "expert",
        }
    }

    /// Whether an episode recorded in `mode` is in the set (the world model and the value).
    pub fn takes(self, mode: Mode) -> bool {
        match self {
            Self::All => true,
            Self::Policy => mode == Mode::Policy,
            Self::Expert => mode != Mode::Policy,
        }
    }
}

/// The indices of `meta`'s successful nominal demonstrations (what the policy learns from;
/// failure-mode rollouts, even those that happened to succeed, are for the world model), at most
/// `max` of them (0: all) spread evenly over the dataset, so every suite and task keeps a share.
pub fn demonstrations(meta: &Meta, max: usize) -> Vec<usize> {
    learned(meta, EpisodeSet::Expert, max)
}

/// The indices of the episodes of `meta` a policy learns from under `set`, at most `max` (0: all)
/// spread evenly over the dataset: the successful nominal demonstrations (`expert`), the episodes
/// a learned policy drove, successes and failures alike, whose labels are the expert's for the
/// states that policy reached (`policy`: DAgger's aggregate, [`record_policy`]; one that ended in
/// a physics error is left out), or both (`all`).
pub fn learned(meta: &Meta, set: EpisodeSet, max: usize) -> Vec<usize> {
    let takes = |e: &EpisodeMeta| match e.mode {
        Mode::Nominal => e.success && set.takes(Mode::Nominal),
        Mode::Policy => e.error.is_none() && set.takes(Mode::Policy),
        _ => false,
    };
    let all: Vec<usize> = (0..meta.episodes.len()).filter(|&i| takes(&meta.episodes[i])).collect();
    if max == 0 || all.len() <= max {
        return all;
    }
    let step = all.len() as f64 / max as f64;
    (0..max).map(|i| all[(i as f64 * step) as usize]).collect()
}

/// Refuses `meta` if an episode starts from one of the evaluation's initial states (0–49), naming
/// the first: training on them would make the evaluation measure fitting, not generalisation.
pub fn check_held_out(meta: &Meta, file: &str) -> Result<()> {
    let overlap: Vec<&EpisodeMeta> = meta.episodes.iter().filter(|e| e.init < tasks::INIT_STATES).collect();
    if let Some(e) = overlap.first() {
        return Err(Error::Data {
            file: file.to_string(),
            reason: format!(
                "{} of {} episodes start from evaluation initial states (first: {} task {} init {} in {}); demonstrations must use states {}–{} (regenerate with `vla-lab demos`)",
                overlap.len(),
                meta.episodes.len(),
                e.suite.name(),
                e.task,
                e.init,
                e.file,
                tasks::INIT_STATES,
                tasks::INIT_STATES + tasks::DEMO_STATES - 1
            ),
        });
    }
    Ok(())
}

/// Writes one recorded episode as `episodes/NNNNNN.bin` (`index`) of `dir` and fills in its
/// metadata's file name and checksum.
fn write_episode(dir: &Path, index: usize, ep: &Episode, meta: &mut EpisodeMeta) -> Result<()> {
    let bytes = ep.to_bytes();
    meta.file = format!("{index:06}.bin");
    meta.checksum = format!("{:016x}", header_checksum(&bytes));
    let path = dir.join("episodes").join(&meta.file);
    std::fs::write(&path, &bytes).map_err(|e| Error::Data { file: path.display().to_string(), reason: format!("cannot write: {e}") })
}

fn create_episodes_dir(dir: &Path) -> Result<()> {
    let ep_dir = dir.join("episodes");
    std::fs::create_dir_all(&ep_dir).map_err(|e| Error::Data { file: ep_dir.display().to_string(), reason: format!("cannot create: {e}") })
}

fn write_meta(dir: &Path, meta: &Meta) -> Result<()> {
    let path = dir.join("dataset.json");
    let text = serde_json::to_string_pretty(meta).expect("the metadata serialises");
    std::fs::write(&path, text).map_err(|e| Error::Data { file: path.display().to_string(), reason: format!("cannot write: {e}") })
}

fn initial_states_text(inits: impl Iterator<Item = usize> + Clone) -> String {
    format!(
        "demonstration states {}–{} of each task, disjoint from the evaluation's 0–{}",
        inits.clone().min().unwrap_or(tasks::INIT_STATES),
        inits.max().unwrap_or(tasks::INIT_STATES),
        tasks::INIT_STATES - 1
    )
}

/// Writes the dataset of `jobs` to `dir` with `threads` workers; `progress` sees the count done.
/// The files and `dataset.json` do not depend on the thread count.
pub fn write(dir: &Path, jobs: &[EpisodeJob], threads: usize, generator: &str, progress: &(dyn Fn(usize) + Sync)) -> Result<Meta> {
    create_episodes_dir(dir)?;
    let recorded = crate::par::map_indexed(
        jobs.len(),
        threads,
        &|| Ok(()),
        &|_, i| {
            let (ep, mut meta) = record(&jobs[i])?;
            write_episode(dir, i, &ep, &mut meta)?;
            Ok((meta, ep.labels, ep.proprio))
        },
        progress,
    )?;
    let mut episodes = Vec::new();
    let (mut actions, mut proprio) = (Vec::new(), Vec::new());
    for (meta, a, p) in recorded {
        if meta.success {
            actions.extend(a);
            proprio.extend(p);
        }
        episodes.push(meta);
    }
    let meta = Meta {
        format: FORMAT.into(),
        version: VERSION,
        image: [DEFAULT_SIZE as usize; 2],
        wrist: WRIST_SIZE as usize,
        noise: jobs.iter().find(|j| j.mode == Mode::Nominal).map_or(DEFAULT_NOISE, |j| j.noise),
        initial_states: initial_states_text(jobs.iter().map(|j| j.init)),
        proprio_dim: PROPRIO_DIM,
        action_dim: ACTION_DIM,
        control_hz: crate::scene::CONTROL_HZ,
        episodes,
        action_stats: Stats::of(&actions, ACTION_DIM),
        proprio_stats: Stats::of(&proprio, PROPRIO_DIM),
        generator: generator.to_string(),
    };
    write_meta(dir, &meta)?;
    Ok(meta)
}

/// One takeover episode to record: the episode, and how many ticks the policy drives first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TakeoverJob {
    /// The episode (a nominal expert's, on a demonstration state).
    pub job: EpisodeJob,
    /// Ticks the policy drives before the expert takes over.
    pub rollin: u32,
}

/// The takeover episodes of `vla-lab data takeover`: for each task, `per_task` episodes on the
/// demonstration states `INIT_STATES..` (the layouts a `per_task`-wide [`plan`] records, no new
/// ones), each with a roll-in drawn uniformly from 8 ticks (one chunk) to `max_rollin` of the
/// task's step limit, seeded by `seed`. `max_rollin` 0 gives no roll-in: plain demonstrations
/// with the same seeds, the control that adds as many expert frames without the policy's states.
pub fn takeover_plan(suites: &[Suite], (first, per_task): (usize, usize), seed: u64, noise: f32, max_rollin: f32) -> Result<Vec<TakeoverJob>> {
    let mut out = Vec::new();
    for &suite in suites {
        for task in 0..tasks::TASKS_PER_SUITE {
            let max_steps = tasks::find(suite, task)?.any_instance(tasks::INIT_STATES)?.max_steps;
            let hi = (max_steps as f32 * max_rollin) as u32;
            let lo = hi.min(8);
            for k in first.min(tasks::DEMO_STATES)..(first + per_task).min(tasks::DEMO_STATES) {
                let init = tasks::INIT_STATES + k;
                let s = crate::eval::episode_seed(seed ^ crate::eval::episode::ROLLIN_STREAM, suite, task, init);
                let rollin = lo + Rng::new(s).split(0x7011).below(u64::from(hi - lo) + 1) as u32;
                out.push(TakeoverJob { job: EpisodeJob { suite, task, init, mode: Mode::Nominal, seed: s, noise }, rollin });
            }
        }
    }
    Ok(out)
}

/// Writes a takeover dataset to `dir`: every episode of `base` (its files hard-linked, or copied
/// where a link cannot be made), then the takeover episodes of `jobs` ([`record_takeover`]), each
/// worker driving its roll-ins with a policy from `make`. The normalisation statistics stay
/// `base`'s, so the action bins and proprio scaling of a policy trained on `base` still hold and
/// training can continue from it on the aggregate (`train sft --init`), as DAgger aggregates.
pub fn write_takeover(
    dir: &Path,
    base: &Dataset,
    jobs: &[TakeoverJob],
    make: &(dyn Fn() -> Result<Box<dyn crate::eval::Policy>> + Sync),
    threads: usize,
    generator: &str,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Meta> {
    let record = |policy: &mut Box<dyn crate::eval::Policy>, i: usize| record_takeover(&jobs[i].job, jobs[i].rollin, policy.as_mut());
    write_aggregate(dir, base, jobs.len(), make, &record, (threads, generator, progress))
}

/// The policy episodes of `vla-lab data rollouts`: for each task, the demonstration states
/// `INIT_STATES + first ..` (`per_task` of them; never an evaluation state), each episode seeded
/// from `seed` as the takeovers' roll-ins are.
pub fn rollout_plan(suites: &[Suite], (first, per_task): (usize, usize), seed: u64) -> Vec<EpisodeJob> {
    let mut out = Vec::new();
    for &suite in suites {
        for task in 0..tasks::TASKS_PER_SUITE {
            for k in first.min(tasks::DEMO_STATES)..(first + per_task).min(tasks::DEMO_STATES) {
                let init = tasks::INIT_STATES + k;
                let s = crate::eval::episode_seed(seed ^ crate::eval::episode::ROLLIN_STREAM, suite, task, init);
                out.push(EpisodeJob { suite, task, init, mode: Mode::Policy, seed: s, noise: 0.0 });
            }
        }
    }
    out
}

/// Writes a dataset of `base`'s episodes followed by the policy episodes of `jobs`
/// ([`record_policy`], each with the expert's plans of `plan` ticks), each worker driving with
/// a policy from `make`; as [`write_takeover`] does, it keeps `base`'s statistics.
pub fn write_rollouts(
    dir: &Path,
    base: &Dataset,
    (jobs, plan): (&[EpisodeJob], usize),
    make: &(dyn Fn() -> Result<Box<dyn crate::eval::Policy>> + Sync),
    threads: usize,
    generator: &str,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Meta> {
    let record = |policy: &mut Box<dyn crate::eval::Policy>, i: usize| record_policy(&jobs[i], plan, policy.as_mut());
    write_aggregate(dir, base, jobs.len(), make, &record, (threads, generator, progress))
}

type Record<'a> = dyn Fn(&mut Box<dyn crate::eval::Policy>, usize) -> Result<(Episode, EpisodeMeta)> + Sync + 'a;

/// `base`'s episodes (hard-linked) and then `n` episodes of `record`, written to `dir`.
fn write_aggregate(
    dir: &Path,
    base: &Dataset,
    n: usize,
    make: &(dyn Fn() -> Result<Box<dyn crate::eval::Policy>> + Sync),
    record: &Record<'_>,
    (threads, generator, progress): (usize, &str, &(dyn Fn(usize) + Sync)),
) -> Result<Meta> {
    check_held_out(&base.meta, &base.dir.join("dataset.json").display().to_string())?;
    create_episodes_dir(dir)?;
    let mut episodes = base.meta.episodes.clone();
    for (i, e) in episodes.iter_mut().enumerate() {
        let from = base.dir.join("episodes").join(&e.file);
        let name = format!("{i:06}.bin");
        let to = dir.join("episodes").join(&name);
        if std::fs::hard_link(&from, &to).is_err() {
            std::fs::copy(&from, &to).map_err(|err| Error::Data { file: from.display().to_string(), reason: format!("cannot copy to {}: {err}", to.display()) })?;
        }
        e.file = name;
    }
    let offset = episodes.len();
    let recorded = crate::par::map_indexed(
        n,
        threads,
        make,
        &|policy, i| {
            let (ep, mut meta) = record(policy, i)?;
            write_episode(dir, offset + i, &ep, &mut meta)?;
            Ok(meta)
        },
        progress,
    )?;
    episodes.extend(recorded);
    let meta = Meta {
        initial_states: initial_states_text(episodes.iter().map(|e| e.init)),
        episodes,
        generator: generator.to_string(),
        ..base.meta.clone()
    };
    write_meta(dir, &meta)?;
    Ok(meta)
}

/// An opened dataset: the metadata, checked; episodes are read on demand.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Its directory.
    pub dir: PathBuf,
    /// `dataset.json`.
    pub meta: Meta,
}

impl Dataset {
    /// Opens `dir`: reads and checks `dataset.json` (format, version, dimensions, that every
    /// episode file exists).
    pub fn open(dir: &Path) -> Result<Self> {
        let path = dir.join("dataset.json");
        let file = path.display().to_string();
        let text = std::fs::read_to_string(&path).map_err(|e| Error::Data { file: file.clone(), reason: format!("cannot read: {e}") })?;
        let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Data { file: file.clone(), reason: format!("not valid JSON: {e}") })?;
        let format = value.get("format").and_then(|v| v.as_str()).unwrap_or("");
        if format != FORMAT {
            return Err(Error::Data { file, reason: format!("format `{format}`, expected `{FORMAT}`") });
        }
        let version = value.get("version").and_then(serde_json::Value::as_u64).unwrap_or(0);
        if version != u64::from(VERSION) {
            return Err(Error::Data { file, reason: format!("format version {version}, this build reads version {VERSION}; regenerate with `vla-lab demos`") });
        }
        let meta: Meta = serde_json::from_value(value).map_err(|e| Error::Data { file: file.clone(), reason: format!("does not match the version {VERSION} schema: {e}") })?;
        if meta.proprio_dim != PROPRIO_DIM || meta.action_dim != ACTION_DIM {
            return Err(Error::Data { file, reason: format!("proprio/action dims {}/{}, expected {PROPRIO_DIM}/{ACTION_DIM}", meta.proprio_dim, meta.action_dim) });
        }
        for e in &meta.episodes {
            let p = dir.join("episodes").join(&e.file);
            if !p.is_file() {
                return Err(Error::Data { file: p.display().to_string(), reason: format!("missing (listed in {file})") });
            }
        }
        Ok(Self { dir: dir.to_path_buf(), meta })
    }

    /// Reads episode `i` and checks it against its metadata.
    pub fn episode(&self, i: usize) -> Result<Episode> {
        self.read(i, true)
    }

    /// Reads episode `i` without inflating its images ([`Episode::states_from_bytes`]) and checks
    /// it against its metadata.
    pub fn episode_states(&self, i: usize) -> Result<Episode> {
        self.read(i, false)
    }

    fn read(&self, i: usize, with_images: bool) -> Result<Episode> {
        let m = self.meta.episodes.get(i).ok_or_else(|| Error::invalid("episode", i, format!("the dataset has {}", self.meta.episodes.len())))?;
        let path = self.dir.join("episodes").join(&m.file);
        let file = path.display().to_string();
        let bytes = std::fs::read(&path).map_err(|e| Error::Data { file: file.clone(), reason: format!("cannot read: {e}") })?;
        let ep = Episode::parse(&bytes, &file, with_images)?;
        let sum = format!("{:016x}", header_checksum(&bytes));
        if sum != m.checksum {
            return Err(Error::Data { file, reason: format!("checksum {sum} differs from dataset.json's {}", m.checksum) });
        }
        if ep.ticks != m.ticks || ep.n_bodies != m.bodies.len() || ep.size != self.meta.image || ep.wrist_size != self.meta.wrist {
            return Err(Error::Data {
                file,
                reason: format!(
                    "holds {} ticks, {} bodies, {:?} images, {} px wrist images; dataset.json says {} ticks, {} bodies, {:?}, {} px",
                    ep.ticks,
                    ep.n_bodies,
                    ep.size,
                    ep.wrist_size,
                    m.ticks,
                    m.bodies.len(),
                    self.meta.image,
                    self.meta.wrist
                ),
            });
        }
        for (t, c) in ep.cot_table.iter().enumerate() {
            crate::expert::cot::check(c).map_err(|e| Error::Data { file: file.clone(), reason: format!("CoT string {t} fails the schema ({e}): {c}") })?;
        }
        Ok(ep)
    }

    /// Reads every episode; returns the counts `vla-lab data check` prints.
    pub fn check(&self) -> Result<Counts> {
        check_held_out(&self.meta, &self.dir.join("dataset.json").display().to_string())?;
        let mut c = Counts::default();
        for (i, m) in self.meta.episodes.iter().enumerate() {
            let ep = self.episode(i)?;
            c.episodes += 1;
            c.ticks += ep.ticks;
            c.keyframes += m.keyframes.len();
            if m.success {
                c.successes += 1;
            } else {
                c.failures += 1;
            }
            match m.mode {
                Mode::Nominal => {}
                Mode::Policy => c.policy_episodes += 1,
                _ => c.failure_rollouts += 1,
            }
            let f = self.dir.join("episodes").join(&m.file);
            c.bytes += std::fs::metadata(&f).map(|x| x.len()).unwrap_or(0);
        }
        Ok(c)
    }
}

/// What `vla-lab data check` counts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counts {
    /// Episodes.
    pub episodes: usize,
    /// Successful episodes.
    pub successes: usize,
    /// Failed episodes (failure rollouts and failed demonstrations).
    pub failures: usize,
    /// Episodes recorded in a failure mode.
    pub failure_rollouts: usize,
    /// Episodes a learned policy drove ([`Mode::Policy`]).
    pub policy_episodes: usize,
    /// Ticks (frames).
    pub ticks: usize,
    /// Keyframes.
    pub keyframes: usize,
    /// Bytes of episode files.
    pub bytes: u64,
}
