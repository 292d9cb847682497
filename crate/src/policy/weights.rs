//! The policy's configuration and its weight file, shared by training (burn), the CPU engine and
//! the page's kernels.
//!
//! Format v2 (little-endian):
//! ```text
//! magic "VLAWGT\0\0" | version u32 | dtype u32 (0 f32, 1 f16, 2 int8, 3 per tensor) | config length u32
//! config JSON | tensor count u32 | per tensor: name length u16, name, rows u32, cols u32,
//! [dtype u8, only when the header's is 3], values[rows × cols]
//! (int8: per row an f32 scale then the row's signed bytes; a one-row tensor as f16)
//! FNV-1a 64 of every byte before it
//! ```
//! Final weights are stored as f16 (round to nearest even; half the page's download), checkpoints
//! as f32 (training resumes exactly); `vla-lab weights convert --dtype i8` makes an int8 copy (a
//! quarter of f32) for the page. Loading converts to f32, so every consumer sees the same
//! numbers: what is committed is what is evaluated.
//! Every tensor is 2-D (a bias is `[1, n]`). Loading checks the magic, version, checksum, the JSON,
//! and every tensor's name and shape against what the config implies, and names the file and the
//! mismatch (`expected [64, 192], found [64, 128]`).

use super::layout::Decoder;
use super::tokens::{ActionBins, Vocab};
use crate::numeric::{Dtype, Reader, seal, unseal};
use crate::rng::Rng;
use crate::scene::ACTION_DIM;
use crate::{Error, Result};

/// The file's first bytes.
pub const MAGIC: [u8; 8] = *b"VLAWGT\0\0";
/// The format version this build reads and writes. Version 2 added the wrist camera's tokens
/// (`wrist.*` tensors, [`Arch::wrist`]); a version 1 file is refused by its version.
pub const VERSION: u32 = 2;
/// The header's value type when each tensor carries its own (a byte before its values, one of
/// [`Dtype`]'s codes): an int8 file that keeps a few tensors in f16.
pub const MIXED: u32 = 3;
/// Proprio inputs: TCP position (3), quaternion (4), gripper width (1).
pub const PROPRIO_DIM: usize = 8;

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// The network's shape.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Arch {
    /// Which decoder (mask and action inputs).
    pub decoder: Decoder,
    /// Width of the residual stream.
    pub d_model: usize,
    /// Transformer blocks.
    pub n_layers: usize,
    /// Attention heads (`d_model` must be a multiple).
    pub n_heads: usize,
    /// Hidden width of each block's MLP.
    pub d_ff: usize,
    /// Image side, pixels (square RGB).
    pub image: usize,
    /// Patch side, pixels.
    pub patch: usize,
    /// Wrist image side, pixels (square RGB); 0: no wrist camera.
    #[serde(default)]
    pub wrist: usize,
    /// Wrist patch side, pixels (0 with no wrist camera).
    #[serde(default)]
    pub wrist_patch: usize,
    /// Keypoints per view from the convolutional stem with a spatial softmax (0: none): each
    /// view (agent, then wrist) gets a token per keypoint, its expected image coordinates.
    #[serde(default)]
    pub keypoints: usize,
    /// Whether the instruction scales and shifts the keypoint stem's hidden channels (FiLM).
    #[serde(default)]
    pub film: bool,
    /// Objects whose positions relative to the hand a training-only head regresses from the
    /// proprio token's final state (0: none): the instruction's objects, in its order. The head
    /// shapes what the network learns to see; inference never reads it.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub aux: usize,
    /// Instruction slots (words).
    pub instr_len: usize,
    /// CoT slots, tags included (0 for the AR decoder).
    pub cot_len: usize,
    /// Actions per chunk (h).
    pub chunk: usize,
    /// Bins per action dimension.
    pub bins: usize,
}

impl Arch {
    /// Image patches per observation.
    pub fn patches(&self) -> usize {
        (self.image / self.patch).pow(2)
    }
    /// Numbers per patch.
    pub fn patch_dim(&self) -> usize {
        self.patch * self.patch * 3
    }
    /// Wrist image patches per observation (0 with no wrist camera).
    pub fn wrist_patches(&self) -> usize {
        if self.wrist == 0 { 0 } else { (self.wrist / self.wrist_patch).pow(2) }
    }
    /// Numbers per wrist patch.
    pub fn wrist_patch_dim(&self) -> usize {
        self.wrist_patch * self.wrist_patch * 3
    }
    /// Views the keypoint stem reads: the agent view, and the wrist view if there is one (0
    /// without keypoints).
    pub fn keypoint_views(&self) -> usize {
        match (self.keypoints, self.wrist) {
            (0, _) => 0,
            (_, 0) => 1,
            _ => 2,
        }
    }
    /// The sides, pixels, of the views the keypoint stem reads, in token order (agent, wrist).
    pub fn keypoint_sides(&self) -> Vec<usize> {
        [self.image, self.wrist].into_iter().take(self.keypoint_views()).collect()
    }
    /// Keypoint tokens per observation.
    pub fn keypoint_tokens(&self) -> usize {
        self.keypoints * self.keypoint_views()
    }
    /// Image tokens: the agent view's patches, the wrist view's, then the keypoints (agent view's,
    /// wrist view's).
    pub fn image_tokens(&self) -> usize {
        self.patches() + self.wrist_patches() + self.keypoint_tokens()
    }
    /// Prefix slots: agent patches, wrist patches, instruction, proprio.
    pub fn prefix_len(&self) -> usize {
        self.image_tokens() + self.instr_len + 1
    }
    /// Action tokens per chunk.
    pub fn action_tokens(&self) -> usize {
        self.chunk * ACTION_DIM
    }
    /// Checks that the numbers make a network.
    pub fn check(&self) -> std::result::Result<(), String> {
        // Bounds far above any model of this lab, so that a corrupted header cannot make the
        // tensor list (or a shape's product) huge before the file is found short.
        let sizes = [
            ("d_model", self.d_model, 8192),
            ("n_layers", self.n_layers, 64),
            ("n_heads", self.n_heads, 64),
            ("d_ff", self.d_ff, 32768),
            ("image", self.image, 1024),
            ("wrist", self.wrist, 1024),
            ("keypoints", self.keypoints, 256),
            ("aux", self.aux, 64),
            ("instr_len", self.instr_len, 4096),
            ("cot_len", self.cot_len, 4096),
            ("chunk", self.chunk, 256),
            ("bins", self.bins, 65536),
        ];
        if let Some((name, v, max)) = sizes.iter().find(|(_, v, max)| v > max) {
            return Err(format!("{name} {v} is over the largest this build reads ({max})"));
        }
        if self.d_model == 0 || self.n_heads == 0 || !self.d_model.is_multiple_of(self.n_heads) {
            return Err(format!("d_model {} is not a positive multiple of n_heads {}", self.d_model, self.n_heads));
        }
        if self.patch == 0 || !self.image.is_multiple_of(self.patch) {
            return Err(format!("patch {} does not divide image {}", self.patch, self.image));
        }
        if self.wrist > 0 && (self.wrist_patch == 0 || !self.wrist.is_multiple_of(self.wrist_patch)) {
            return Err(format!("wrist patch {} does not divide wrist image {}", self.wrist_patch, self.wrist));
        }
        if self.keypoints > 0 {
            for side in self.keypoint_sides() {
                if !side.is_multiple_of(kp_stride(side)) {
                    return Err(format!("a {side} px view does not suit the keypoint stem (stride {})", kp_stride(side)));
                }
            }
        }
        if self.n_layers == 0 || self.d_ff == 0 || self.chunk == 0 || self.bins < 2 || self.instr_len == 0 {
            return Err("n_layers, d_ff, chunk, instr_len must be positive and bins at least 2".into());
        }
        if self.decoder.has_cot() != (self.cot_len > 0) {
            return Err(format!("decoder {} with cot_len {}", self.decoder.name(), self.cot_len));
        }
        Ok(())
    }
}

/// Hidden channels of the keypoint stem's first convolution.
pub const KP_HIDDEN: usize = 16;
/// Kernel side of the stem's first convolution (its second is 3×3).
pub const KP_KERNEL: usize = 5;
/// The side of the stem's feature maps: a view larger than this is strided down to it.
pub const KP_MAP: usize = 32;

/// The first convolution's stride on a `side`-pixel view: 2 on the 64 px agent view, 1 on the
/// 32 px wrist view (both maps 32 × 32).
pub fn kp_stride(side: usize) -> usize {
    (side / KP_MAP).max(1)
}

/// The tensor-name prefix of keypoint view `v` (0 agent, 1 wrist).
pub fn kp_prefix(v: usize) -> &'static str {
    if v == 0 { "kpa" } else { "kpw" }
}

/// Everything needed to run a trained model besides its tensors.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelConfig {
    /// The network.
    pub arch: Arch,
    /// Instruction words.
    pub instr_vocab: Vocab,
    /// CoT words and tags.
    pub cot_vocab: Vocab,
    /// Action quantisation.
    pub action_bins: ActionBins,
    /// Proprio normalisation: mean per dimension.
    pub proprio_mean: Vec<f32>,
    /// Proprio normalisation: standard deviation per dimension.
    pub proprio_std: Vec<f32>,
    /// Mean CoT length in tokens, tags included (Random CoT's length).
    pub mean_cot_len: usize,
    /// How the weights were made (command, steps, final loss); free-form.
    #[serde(default)]
    pub training: serde_json::Value,
}

/// One tensor's name and shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Spec {
    /// Name, e.g. `l0.qkv.w`.
    pub name: String,
    /// `[rows, cols]`.
    pub shape: [usize; 2],
}

/// How a tensor starts before training.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Init {
    Normal(f32),
    Zeros,
    Ones,
}

fn specs_with_init(c: &ModelConfig) -> Vec<(Spec, Init)> {
    let a = &c.arch;
    let d = a.d_model;
    let std = 0.02;
    let out_std = 0.02 / (2.0 * a.n_layers as f32).sqrt();
    let mut v = Vec::new();
    let mut add = |name: &str, r: usize, cl: usize, init: Init| v.push((Spec { name: name.to_string(), shape: [r, cl] }, init));
    add("patch.w", a.patch_dim(), d, Init::Normal(std));
    add("patch.b", 1, d, Init::Zeros);
    add("patch.pos", a.patches(), d, Init::Normal(std));
    if a.wrist > 0 {
        // The wrist view's own patch embedding and positions: its tokens are a role of their own.
        add("wrist.w", a.wrist_patch_dim(), d, Init::Normal(std));
        add("wrist.b", 1, d, Init::Zeros);
        add("wrist.pos", a.wrist_patches(), d, Init::Normal(std));
    }
    for v in 0..a.keypoint_views() {
        // The stem: conv 5×5 (3 → 16, SiLU, FiLM), conv 3×3 (16 → keypoints) whose maps a spatial
        // softmax turns into expected (x, y); a keypoint's token is x·wx + y·wy + pos, per
        // keypoint (Levine et al. 2016). Convolution kernels are `[out, in × kh × kw]`.
        let p = |s: &str| format!("{}.{s}", kp_prefix(v));
        let (k1, k2) = (3 * KP_KERNEL * KP_KERNEL, KP_HIDDEN * 9);
        add(&p("c1.w"), KP_HIDDEN, k1, Init::Normal((2.0 / k1 as f32).sqrt()));
        add(&p("c1.b"), 1, KP_HIDDEN, Init::Zeros);
        // FiLM from the instruction (RT-1's FiLM-conditioned image encoder): per word a scale
        // and a shift of the hidden channels, averaged over the instruction's words; zero at
        // the start, so the stem starts unconditioned.
        if a.film {
            add(&p("film"), c.instr_vocab.len(), 2 * KP_HIDDEN, Init::Zeros);
        }
        add(&p("c2.w"), a.keypoints, k2, Init::Normal((1.0 / k2 as f32).sqrt()));
        add(&p("c2.b"), 1, a.keypoints, Init::Zeros);
        add(&p("wx"), a.keypoints, d, Init::Normal(std));
        add(&p("wy"), a.keypoints, d, Init::Normal(std));
        add(&p("pos"), a.keypoints, d, Init::Normal(std));
    }
    add("instr.emb", c.instr_vocab.len(), d, Init::Normal(std));
    add("instr.pos", a.instr_len, d, Init::Normal(std));
    add("proprio.w", PROPRIO_DIM, d, Init::Normal(std));
    add("proprio.b", 1, d, Init::Zeros);
    if a.decoder.has_cot() {
        add("cot.emb", c.cot_vocab.len(), d, Init::Normal(std));
        add("cot.pos", a.cot_len, d, Init::Normal(std));
    }
    add("act.pos", a.action_tokens(), d, Init::Normal(std));
    if !a.decoder.parallel_actions() {
        // The previous action token's bin, and one start token.
        add("act.in", a.bins + 1, d, Init::Normal(std));
    }
    for l in 0..a.n_layers {
        let p = |s: &str| format!("l{l}.{s}");
        add(&p("ln1.g"), 1, d, Init::Ones);
        add(&p("ln1.b"), 1, d, Init::Zeros);
        add(&p("qkv.w"), d, 3 * d, Init::Normal(std));
        add(&p("qkv.b"), 1, 3 * d, Init::Zeros);
        add(&p("o.w"), d, d, Init::Normal(out_std));
        add(&p("o.b"), 1, d, Init::Zeros);
        add(&p("ln2.g"), 1, d, Init::Ones);
        add(&p("ln2.b"), 1, d, Init::Zeros);
        add(&p("ff1.w"), d, a.d_ff, Init::Normal(std));
        add(&p("ff1.b"), 1, a.d_ff, Init::Zeros);
        add(&p("ff2.w"), a.d_ff, d, Init::Normal(out_std));
        add(&p("ff2.b"), 1, d, Init::Zeros);
    }
    add("lnf.g", 1, d, Init::Ones);
    add("lnf.b", 1, d, Init::Zeros);
    if a.decoder.has_cot() {
        add("cot.head.w", d, c.cot_vocab.len(), Init::Normal(std));
        add("cot.head.b", 1, c.cot_vocab.len(), Init::Zeros);
    }
    add("act.head.w", d, a.bins, Init::Normal(std));
    add("act.head.b", 1, a.bins, Init::Zeros);
    if a.aux > 0 {
        // Training only (Levine et al. 2016's pose auxiliary): (x, y, z) of each of the
        // instruction's objects relative to the hand, from the proprio token.
        add("aux.head.w", d, 3 * a.aux, Init::Normal(std));
        add("aux.head.b", 1, 3 * a.aux, Init::Zeros);
    }
    v
}

/// The tensors `config` implies, in file order.
pub fn specs(config: &ModelConfig) -> Vec<Spec> {
    specs_with_init(config).into_iter().map(|(s, _)| s).collect()
}

/// A model's configuration and tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// The configuration.
    pub config: ModelConfig,
    /// Tensors in [`specs`] order, each row-major.
    pub tensors: Vec<Vec<f32>>,
    names: Vec<Spec>,
}

impl Weights {
    /// Fresh weights for `config`, drawn from `rng` (normal(0, 0.02) matrices and embeddings, output
    /// projections scaled by 1/√(2·layers), zero biases, unit layer-norm gains).
    pub fn init(config: ModelConfig, rng: &mut Rng) -> Result<Self> {
        config.arch.check().map_err(|r| Error::invalid("model config", format!("{:?}", config.arch), r))?;
        let mut tensors = Vec::new();
        let mut names = Vec::new();
        for (s, init) in specs_with_init(&config) {
            let n = s.shape[0] * s.shape[1];
            tensors.push(match init {
                Init::Normal(std) => (0..n).map(|_| rng.normal() * std).collect(),
                Init::Zeros => vec![0.0; n],
                Init::Ones => vec![1.0; n],
            });
            names.push(s);
        }
        Ok(Self { config, tensors, names })
    }

    /// Weights from tensors in [`specs`] order; their sizes are checked.
    pub fn from_tensors(config: ModelConfig, tensors: Vec<Vec<f32>>) -> Result<Self> {
        let names = specs(&config);
        if names.len() != tensors.len() {
            return Err(Error::invalid("weights", tensors.len(), format!("expected {} tensors", names.len())));
        }
        for (s, t) in names.iter().zip(&tensors) {
            if t.len() != s.shape[0] * s.shape[1] {
                return Err(Error::invalid("weights", &s.name, format!("{} numbers, expected {:?}", t.len(), s.shape)));
            }
        }
        Ok(Self { config, tensors, names })
    }

    /// The tensor specs, in order.
    pub fn specs(&self) -> &[Spec] {
        &self.names
    }

    /// The tensor called `name`.
    ///
    /// # Panics
    /// If there is none: names come from [`specs`], so this is a programming error.
    pub fn get(&self, name: &str) -> &[f32] {
        &self.tensors[self.index(name)]
    }

    /// The position of the tensor called `name` in [`Self::specs`] (panics as [`Self::get`]).
    pub fn index(&self, name: &str) -> usize {
        crate::numeric::index_of(self.names.iter().map(|s| s.name.as_str()), name)
    }

    /// Number of parameters.
    pub fn parameters(&self) -> usize {
        self.tensors.iter().map(Vec::len).sum()
    }

    /// Rounds every value in place to what a `dtype` file stores (and loads back).
    pub fn round_to(&mut self, dtype: Dtype) {
        for (s, t) in self.names.iter().zip(&mut self.tensors) {
            dtype.round(s.shape, t);
        }
    }

    /// The file's bytes, values as f32.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.to_bytes_as(Dtype::F32)
    }

    /// The file's bytes, values as `dtype`.
    pub fn to_bytes_as(&self, dtype: Dtype) -> Vec<u8> {
        self.encode(dtype as u32, |_| dtype)
    }

    /// The file's bytes with a value type per tensor ([`MIXED`]): `dtype_of` gets each tensor's
    /// name (int8 for most, f16 for the few whose rounding costs success, say).
    pub fn to_bytes_mixed(&self, dtype_of: impl Fn(&str) -> Dtype) -> Vec<u8> {
        self.encode(MIXED, dtype_of)
    }

    /// Rounds every value in place to what [`Self::to_bytes_mixed`] stores (and loads back).
    pub fn round_mixed(&mut self, dtype_of: impl Fn(&str) -> Dtype) {
        for (s, t) in self.names.iter().zip(&mut self.tensors) {
            dtype_of(&s.name).round(s.shape, t);
        }
    }

    /// [`Self::to_bytes_as`] `dtype`, or with `f16_kept` [`Self::to_bytes_mixed`] with the tensors it
    /// names in f16, and another draw of the int8 rounding: each int8 row's scale times a factor
    /// uniform in [1, 1.02) from `Rng::new(draw)`, one per row in file order (`vla-lab weights
    /// convert --draw`; README, *The spatial loss is the rounding's draw*). `draw` 0 draws no
    /// factor and gives the plain conversion's bytes.
    pub fn to_bytes_drawn(&self, dtype: Dtype, f16_kept: Option<&dyn Fn(&str) -> bool>, draw: u64) -> Vec<u8> {
        let code = if f16_kept.is_some() { MIXED } else { dtype as u32 };
        let dtype_of = |n: &str| if f16_kept.is_some_and(|k| k(n)) { Dtype::F16 } else { dtype };
        let mut rng = crate::rng::Rng::new(draw);
        let mut factor = || if draw == 0 { 1.0 } else { rng.range(1.0, 1.02) };
        self.encode_drawn(code, dtype_of, &mut factor)
    }

    fn encode(&self, code: u32, dtype_of: impl Fn(&str) -> Dtype) -> Vec<u8> {
        self.encode_drawn(code, dtype_of, &mut || 1.0)
    }

    fn encode_drawn(&self, code: u32, dtype_of: impl Fn(&str) -> Dtype, factor: &mut dyn FnMut() -> f32) -> Vec<u8> {
        let json = serde_json::to_vec(&self.config).expect("a config serialises");
        let mut b = Vec::with_capacity(self.parameters() * 4 + json.len() + 1024);
        b.extend_from_slice(&MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&code.to_le_bytes());
        b.extend_from_slice(&(json.len() as u32).to_le_bytes());
        b.extend_from_slice(&json);
        b.extend_from_slice(&(self.tensors.len() as u32).to_le_bytes());
        for (s, t) in self.names.iter().zip(&self.tensors) {
            b.extend_from_slice(&(s.name.len() as u16).to_le_bytes());
            b.extend_from_slice(s.name.as_bytes());
            b.extend_from_slice(&(s.shape[0] as u32).to_le_bytes());
            b.extend_from_slice(&(s.shape[1] as u32).to_le_bytes());
            let dtype = dtype_of(&s.name);
            if code == MIXED {
                b.push(dtype as u8);
            }
            dtype.encode_drawn(s.shape, t, &mut b, factor);
        }
        seal(&mut b);
        b
    }

    /// Reads a weight file's bytes; `file` names it in errors.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self> {
        let bad = |reason: String| Error::Data { file: file.to_string(), reason };
        let body = unseal(bytes, &MAGIC, VERSION, 8 + 4 + 4 + 4 + 8, "weight file", file)?;
        let mut r = Reader { b: body, at: 12 };
        let code = r.u32();
        let mixed = code == Some(MIXED);
        let file_dtype = code.and_then(Dtype::from_code);
        if !mixed && file_dtype.is_none() {
            return Err(bad(format!("unknown value type {code:?} ({}, {MIXED} is a type per tensor)", Dtype::CODES)));
        }
        let json_len = r.u32().ok_or_else(|| bad("truncated config".into()))? as usize;
        let json = r.take(json_len).ok_or_else(|| bad("truncated config".into()))?;
        let config: ModelConfig = serde_json::from_slice(json).map_err(|e| bad(format!("config: {e}")))?;
        config.arch.check().map_err(|e| bad(format!("config: {e}")))?;
        let expected = specs(&config);
        let count = r.u32().ok_or_else(|| bad("truncated".into()))? as usize;
        if count != expected.len() {
            return Err(bad(format!("{count} tensors, the config implies {}", expected.len())));
        }
        let mut tensors = Vec::with_capacity(count);
        for s in &expected {
            let name_len = r.u16().ok_or_else(|| bad("truncated".into()))? as usize;
            let name = r.take(name_len).and_then(|n| std::str::from_utf8(n).ok()).ok_or_else(|| bad("truncated tensor name".into()))?;
            if name != s.name {
                return Err(bad(format!("tensor `{name}` where `{}` was expected", s.name)));
            }
            let shape = [r.u32().ok_or_else(|| bad("truncated".into()))? as usize, r.u32().ok_or_else(|| bad("truncated".into()))? as usize];
            if shape != s.shape {
                return Err(bad(format!("tensor `{name}`: expected shape {:?}, found {shape:?}", s.shape)));
            }
            let dtype = match file_dtype {
                Some(d) => d,
                None => {
                    let c = r.take(1).ok_or_else(|| bad(format!("tensor `{name}` is truncated")))?[0];
                    Dtype::from_code(u32::from(c)).ok_or_else(|| bad(format!("tensor `{name}`: unknown value type {c} ({})", Dtype::CODES)))?
                }
            };
            let raw = dtype.stored_len(shape).and_then(|n| r.take(n)).ok_or_else(|| bad(format!("tensor `{name}` is truncated")))?;
            tensors.push(dtype.decode(shape, raw));
        }
        if r.at != body.len() {
            return Err(bad(format!("{} bytes after the last tensor", body.len() - r.at)));
        }
        if let Some((s, _)) = expected.iter().zip(&tensors).find(|(_, t)| t.iter().any(|v| !v.is_finite())) {
            return Err(bad(format!("tensor `{}` holds a NaN or infinity", s.name)));
        }
        Ok(Self { config, tensors, names: expected })
    }

    /// Writes the file with f32 values (a checkpoint).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        self.save_as(path, Dtype::F32)
    }

    /// Writes the file with `dtype` values.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn save_as(&self, path: &std::path::Path, dtype: Dtype) -> Result<()> {
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, self.to_bytes_as(dtype)).and_then(|()| std::fs::rename(&tmp, path)).map_err(|e| Error::Data { file: path.display().to_string(), reason: e.to_string() })
    }

    /// Reads the file.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::Data { file: path.display().to_string(), reason: e.to_string() })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A wrist image for [`test_config`]'s 8×8 wrist camera (seeded random pixels).
    pub(crate) fn test_wrist() -> &'static [u8] {
        static W: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        W.get_or_init(|| {
            let mut r = Rng::new(99);
            (0..8 * 8 * 3).map(|_| r.below(256) as u8).collect()
        })
    }

    /// A small config for tests.
    pub(crate) fn test_config(decoder: Decoder) -> ModelConfig {
        let cot_vocab = super::super::tokens::Vocab::cot(["red cube (left). pick it", "place it on the plate"]);
        ModelConfig {
            arch: Arch {
                decoder,
                d_model: 16,
                n_layers: 2,
                n_heads: 2,
                d_ff: 24,
                image: 16,
                patch: 8,
                wrist: 8,
                wrist_patch: 4,
                keypoints: 2,
                film: true,
                aux: 2,
                instr_len: 12,
                cot_len: if decoder.has_cot() { 10 } else { 0 },
                chunk: 2,
                bins: 16,
            },
            instr_vocab: Vocab::instructions(),
            cot_vocab,
            action_bins: ActionBins::new(vec![-1.0; 7], vec![1.0; 7], 16).unwrap(),
            proprio_mean: vec![0.0; PROPRIO_DIM],
            proprio_std: vec![1.0; PROPRIO_DIM],
            mean_cot_len: 6,
            training: serde_json::Value::Null,
        }
    }

    #[test]
    fn int8_draws_are_seeded_other_roundings_and_draw_zero_is_the_plain_conversion() {
        let w = Weights::init(test_config(Decoder::Hybrid), &mut Rng::new(1)).unwrap();
        let plain = w.to_bytes_as(Dtype::I8);
        assert_eq!(w.to_bytes_drawn(Dtype::I8, None, 0), plain, "draw 0 is the plain conversion");
        let patch = |n: &str| n.starts_with("patch.");
        let mixed = w.to_bytes_mixed(|n| if patch(n) { Dtype::F16 } else { Dtype::I8 });
        assert_eq!(w.to_bytes_drawn(Dtype::I8, Some(&patch), 0), mixed, "and with kept tensors, the mixed conversion");
        let d1 = w.to_bytes_drawn(Dtype::I8, None, 1);
        assert_eq!(w.to_bytes_drawn(Dtype::I8, None, 1), d1, "a draw is its seed's");
        assert_ne!(w.to_bytes_drawn(Dtype::I8, None, 2), d1, "another seed, another draw");
        assert_eq!(d1.len(), plain.len(), "the same layout");
        let (q, d) = (Weights::from_bytes(&plain, "q.bin").unwrap(), Weights::from_bytes(&d1, "d.bin").unwrap());
        let (mut moved, mut values) = (0, 0);
        for (s, (a, (p, x))) in w.names.iter().zip(w.tensors.iter().zip(q.tensors.iter().zip(&d.tensors))) {
            if s.shape[0] == 1 {
                assert_eq!(p, x, "tensor {}: a one-row tensor is f16 in every draw", s.name);
                continue;
            }
            for (ra, rx) in a.chunks_exact(s.shape[1]).zip(x.chunks_exact(s.shape[1])) {
                let step = ra.iter().fold(0.0f32, |m, v| m.max(v.abs())) / 127.0 * 1.02;
                assert!(ra.iter().zip(rx).all(|(v, y)| (v - y).abs() <= step * 0.5001), "tensor {}: a value moved more than half a drawn step", s.name);
            }
            moved += p.iter().zip(x).filter(|(u, v)| u != v).count();
            values += a.len();
        }
        assert!(moved * 2 > values, "a draw moves most values' rounding: {moved} of {values}");
    }

    /// Replaces a forged file's checksum with its bytes' own, so that the check after it is reached.
    fn reseal(b: &mut Vec<u8>) {
        b.truncate(b.len() - 8);
        crate::numeric::seal(b);
    }

    #[test]
    fn weights_round_trip_and_bad_files_name_what_is_wrong() {
        let w = Weights::init(test_config(Decoder::Hybrid), &mut Rng::new(1)).unwrap();
        let bytes = w.to_bytes();
        assert_eq!(Weights::from_bytes(&bytes, "w.bin").unwrap(), w);
        let e = Weights::from_bytes(&bytes[..bytes.len() - 100], "w.bin").unwrap_err().to_string();
        assert!(e.contains("w.bin") && e.contains("corrupted or truncated"), "{e}");
        let mut flipped = bytes.clone();
        flipped[bytes.len() / 2] ^= 0x40;
        assert!(Weights::from_bytes(&flipped, "w.bin").unwrap_err().to_string().contains("checksum"));
        let e = Weights::from_bytes(b"PK\x03\x04 not weights at all, a zip", "x.zip").unwrap_err().to_string();
        assert!(e.contains("x.zip") && e.contains("magic"), "{e}");
        let mut half = w.clone();
        half.round_to(Dtype::F16);
        let hb = w.to_bytes_as(Dtype::F16);
        assert!(hb.len() < bytes.len() * 6 / 10, "f16 files are about half the size");
        assert_eq!(Weights::from_bytes(&hb, "h.bin").unwrap(), half, "an f16 file loads as the rounded weights");
        // int8: a quarter of f32 and more, loaded as the rounded weights, each value within half
        // its row's step of the original; written again, the same bytes.
        let mut quarter = w.clone();
        quarter.round_to(Dtype::I8);
        let qb = w.to_bytes_as(Dtype::I8);
        // (A third here: the test model's rows are short, so their scales and its one-row f16
        // tensors weigh more than in a real model, where int8 is 52 % of the f16 file.)
        assert!(qb.len() * 100 < bytes.len() * 35, "int8 files are about a quarter of f32: {} of {}", qb.len(), bytes.len());
        let q = Weights::from_bytes(&qb, "q.bin").unwrap();
        assert_eq!(q, quarter, "an int8 file loads as the rounded weights");
        assert_eq!(q.to_bytes_as(Dtype::I8), qb, "int8 rounding is idempotent");
        for ((s, a), b) in w.names.iter().zip(&w.tensors).zip(&q.tensors) {
            for (ra, rb) in a.chunks_exact(s.shape[1]).zip(b.chunks_exact(s.shape[1])) {
                if s.shape[0] == 1 {
                    let f16 = |x: f32| crate::numeric::f16_to_f32(crate::numeric::f32_to_f16(x));
                    assert!(ra.iter().zip(rb).all(|(x, y)| f16(*x) == *y), "tensor {}: a one-row tensor is stored as f16", s.name);
                } else {
                    let step = ra.iter().fold(0.0f32, |m, v| m.max(v.abs())) / 127.0;
                    assert!(ra.iter().zip(rb).all(|(x, y)| (x - y).abs() <= step * 0.5001), "tensor {}: a value moved more than half a step", s.name);
                }
            }
        }
        // A type per tensor: int8 but the patch embedding in f16, loaded as each tensor rounded by
        // its own type, and written again, the same bytes.
        let pick = |n: &str| if n.starts_with("patch.") { Dtype::F16 } else { Dtype::I8 };
        let mb = w.to_bytes_mixed(pick);
        let mut mixed = w.clone();
        mixed.round_mixed(pick);
        let m = Weights::from_bytes(&mb, "m.bin").unwrap();
        assert_eq!(m, mixed, "a mixed file loads as each tensor rounded by its own type");
        assert_eq!(m.get("patch.w"), half.get("patch.w"), "the kept tensor is the f16's");
        assert_eq!(m.get("l0.qkv.w"), quarter.get("l0.qkv.w"), "the others are the int8's");
        assert_eq!(m.to_bytes_mixed(pick), mb, "mixed rounding is idempotent");
        assert!(mb.len() > qb.len() && mb.len() < hb.len(), "between int8 and f16: {} vs {} and {}", mb.len(), qb.len(), hb.len());
        // A tensor's type byte out of range names the tensor (re-sealed so the check is reached).
        let at = 8 + 4 + 4 + 4 + serde_json::to_vec(&w.config).unwrap().len() + 4 + 2 + "patch.w".len() + 8;
        let mut bad_code = mb.clone();
        assert_eq!(bad_code[at], Dtype::F16 as u8);
        bad_code[at] = 9;
        reseal(&mut bad_code);
        let e = Weights::from_bytes(&bad_code, "m.bin").unwrap_err().to_string();
        assert!(e.contains("m.bin") && e.contains("tensor `patch.w`: unknown value type 9"), "{e}");
        let mut code = qb.clone();
        code[12] = 7;
        reseal(&mut code);
        let e = Weights::from_bytes(&code, "c.bin").unwrap_err().to_string();
        assert!(e.contains("c.bin") && e.contains("unknown value type Some(7)") && e.contains("2 is int8"), "{e}");
        // A version 1 file (before the wrist camera) is refused by its version.
        let mut v1 = bytes.clone();
        v1[8] = 1;
        let e = Weights::from_bytes(&v1, "w.bin").unwrap_err().to_string();
        assert!(e.contains("w.bin") && e.contains("version 1") && e.contains("reads version 2"), "{e}");

        // A file whose config says d_model 16 but whose patch tensor is 8 wide: a shape mismatch,
        // reported with both shapes (the checksum is recomputed so that the shape check is reached).
        let mut other = test_config(Decoder::Hybrid);
        other.arch.d_model = 8;
        other.arch.n_heads = 2;
        let small = Weights::init(other, &mut Rng::new(1)).unwrap();
        let mut forged = Weights { config: w.config.clone(), tensors: small.tensors.clone(), names: small.names.clone() }.to_bytes();
        // Re-seal: to_bytes wrote `small`'s shapes under `w`'s config.
        reseal(&mut forged);
        let e = Weights::from_bytes(&forged, "forged.bin").unwrap_err().to_string();
        assert!(e.contains("forged.bin") && e.contains("expected shape [192, 16], found [192, 8]"), "{e}");
        assert!(Weights::from_tensors(w.config.clone(), vec![vec![0.0; 3]]).is_err());
    }
}
