//! The CPU inference engine: the network of [`super::weights`] in plain Rust, with a KV cache.
//! It runs the evaluation natively and is the page's CPU path; the burn model (training) and the
//! page's WebGPU kernels are tested against it.
//!
//! A decision is: the prefix (image patches, instruction, proprio) in one pass; then the chain of
//! thought one token at a time over the cache (Full CoT), or the two tags of an empty one (Mask
//! CoT), or random CoT words (Random CoT); then the action block: the hybrid decoder's whole
//! chunk in one pass, the AR decoders' tokens one at a time.

use super::layout::{Decoder, Role, allowed};
use super::tokens::{COT_TAGS, Vocab};
use super::weights::{PROPRIO_DIM, Weights, kp_prefix};
use crate::numeric::{argmax, patchify, silu, softmax};
use crate::rng::Rng;
use crate::{Error, Result};

/// Layer-norm epsilon (the burn model uses the same).
pub const LN_EPS: f32 = 1e-5;

/// How the chain of thought is produced at inference (DeepThinkVLA's three modes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CotMode {
    /// Generate the CoT greedily, then the action pass.
    Full,
    /// An empty CoT (`<think></think>`) straight to the action pass.
    Mask,
    /// The CoT replaced by uniformly random CoT words of the usual length.
    Random,
}

impl CotMode {
    /// Every mode.
    pub const ALL: [CotMode; 3] = [CotMode::Full, CotMode::Mask, CotMode::Random];
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            CotMode::Full => "full",
            CotMode::Mask => "mask",
            CotMode::Random => "random",
        }
    }
    /// Parses a name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == s)
    }
}

/// What one decision reads.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a> {
    /// Agent-view RGB bytes, `image × image × 3`.
    pub image: &'a [u8],
    /// Wrist-view RGB bytes, `wrist × wrist × 3` (empty for a model without a wrist camera).
    pub wrist: &'a [u8],
    /// Instruction token ids (longer ones are cut to the model's slots).
    pub instr: &'a [u32],
    /// Raw proprio (normalised here with the model's statistics).
    pub proprio: [f32; PROPRIO_DIM],
}

/// One decision's output.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The CoT token ids the action block attended to (tags included; empty for AR).
    pub cot: Vec<u32>,
    /// The chosen bin of each action token, `[chunk][7]` flattened.
    pub bins: Vec<u32>,
    /// Probabilities over bins of each action token at temperature 1, `[chunk][7][bins]`.
    pub probs: Vec<f32>,
}

/// Keys and values of every token fed so far, per layer.
#[derive(Debug, Clone, Default)]
pub struct Cache {
    roles: Vec<Role>,
    k: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl Cache {
    /// Tokens cached.
    pub fn len(&self) -> usize {
        self.roles.len()
    }
    /// Whether nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.roles.is_empty()
    }
    /// Drops every token after the first `n`.
    pub fn truncate(&mut self, n: usize, d: usize) {
        self.roles.truncate(n);
        for l in self.k.iter_mut().chain(self.v.iter_mut()) {
            l.truncate(n * d);
        }
    }
}

/// `out[n×m] = x[n×k] · w[k×m] + b[m]`.
///
/// Each output starts at its bias and adds `x[i][kk] · w[kk][j]` for kk in order, a zero input
/// skipped. Rows go four at a time, so a row of `w` is read once for four rows of `x` (the
/// one-pass action block and the prefix are such blocks; an AR token is one row): the same
/// additions in the same order per output, so bit for bit the row-at-a-time result (tested).
pub fn matmul(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: Option<&[f32]>) -> Vec<f32> {
    let mut out = vec![0.0f32; n * m];
    if let Some(b) = b {
        for o in out.chunks_exact_mut(m) {
            o.copy_from_slice(b);
        }
    }
    let quads = n / 4;
    for (q, block) in out.chunks_exact_mut(4 * m).take(quads).enumerate() {
        let (o0, rest) = block.split_at_mut(m);
        let (o1, rest) = rest.split_at_mut(m);
        let (o2, o3) = rest.split_at_mut(m);
        let xs = &x[4 * q * k..4 * (q + 1) * k];
        for kk in 0..k {
            let a = [xs[kk], xs[k + kk], xs[2 * k + kk], xs[3 * k + kk]];
            let wr = &w[kk * m..(kk + 1) * m];
            if a.iter().all(|&v| v != 0.0) {
                for ((((j0, j1), j2), j3), &wj) in o0.iter_mut().zip(o1.iter_mut()).zip(o2.iter_mut()).zip(o3.iter_mut()).zip(wr) {
                    *j0 += a[0] * wj;
                    *j1 += a[1] * wj;
                    *j2 += a[2] * wj;
                    *j3 += a[3] * wj;
                }
            } else {
                for (o, &av) in [&mut *o0, &mut *o1, &mut *o2, &mut *o3].into_iter().zip(&a) {
                    if av != 0.0 {
                        for (oj, wj) in o.iter_mut().zip(wr) {
                            *oj += av * wj;
                        }
                    }
                }
            }
        }
    }
    for i in 4 * quads..n {
        let o = &mut out[i * m..(i + 1) * m];
        for (kk, &a) in x[i * k..(i + 1) * k].iter().enumerate() {
            if a != 0.0 {
                for (oj, wj) in o.iter_mut().zip(&w[kk * m..(kk + 1) * m]) {
                    *oj += a * wj;
                }
            }
        }
    }
    out
}

/// Layer norm of each `d`-row of `x` with gain `g` and bias `b` (population variance).
pub fn layer_norm(x: &[f32], d: usize, g: &[f32], b: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0; x.len()];
    for (row, o) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        let mean = row.iter().sum::<f32>() / d as f32;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
        let inv = 1.0 / (var + LN_EPS).sqrt();
        for j in 0..d {
            o[j] = (row[j] - mean) * inv * g[j] + b[j];
        }
    }
    out
}

/// Draws from softmax(`logits` / `temperature`); the argmax at temperature 0.
pub fn sample(logits: &[f32], temperature: f32, rng: &mut Rng) -> usize {
    if temperature <= 0.0 {
        return argmax(logits);
    }
    let mut p: Vec<f32> = logits.iter().map(|l| l / temperature).collect();
    softmax(&mut p);
    let u = rng.unit();
    let mut acc = 0.0;
    for (i, &pi) in p.iter().enumerate() {
        acc += pi;
        if u < acc {
            return i;
        }
    }
    p.len() - 1
}

struct Layer {
    ln1_g: usize,
    ln1_b: usize,
    qkv_w: usize,
    qkv_b: usize,
    o_w: usize,
    o_b: usize,
    ln2_g: usize,
    ln2_b: usize,
    ff1_w: usize,
    ff1_b: usize,
    ff2_w: usize,
    ff2_b: usize,
}

/// A loaded model, ready to decide.
pub struct Engine {
    w: Weights,
    layers: Vec<Layer>,
    /// Tag ids: `<think>`, `</think>`, `<subtask>`, `</subtask>` (0 for AR).
    tags: [u32; 4],
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine").field("arch", &self.w.config.arch).field("parameters", &self.w.parameters()).finish()
    }
}

impl Engine {
    /// An engine over `weights`.
    pub fn new(weights: Weights) -> Self {
        let idx = |n: &str| weights.index(n);
        let layers = (0..weights.config.arch.n_layers)
            .map(|l| {
                let i = |s: &str| idx(&format!("l{l}.{s}"));
                Layer {
                    ln1_g: i("ln1.g"),
                    ln1_b: i("ln1.b"),
                    qkv_w: i("qkv.w"),
                    qkv_b: i("qkv.b"),
                    o_w: i("o.w"),
                    o_b: i("o.b"),
                    ln2_g: i("ln2.g"),
                    ln2_b: i("ln2.b"),
                    ff1_w: i("ff1.w"),
                    ff1_b: i("ff1.b"),
                    ff2_w: i("ff2.w"),
                    ff2_b: i("ff2.b"),
                }
            })
            .collect();
        let tags = if weights.config.arch.decoder.has_cot() { COT_TAGS.map(|t| weights.config.cot_vocab.tag(t)) } else { [0; 4] };
        Self { w: weights, layers, tags }
    }

    /// The weights.
    pub fn weights(&self) -> &Weights {
        &self.w
    }

    /// The decoder.
    pub fn decoder(&self) -> Decoder {
        self.w.config.arch.decoder
    }

    fn t(&self, i: usize) -> &[f32] {
        &self.w.tensors[i]
    }

    /// The prefix's input embeddings and roles: agent patches, wrist patches, instruction words,
    /// proprio.
    pub fn embed_prefix(&self, x: &Inputs<'_>) -> Result<(Vec<f32>, Vec<Role>)> {
        let a = &self.w.config.arch;
        let d = a.d_model;
        if x.image.len() != a.image * a.image * 3 {
            return Err(Error::invalid("image", x.image.len(), format!("expected {}×{}×3 bytes", a.image, a.image)));
        }
        if x.wrist.len() != a.wrist * a.wrist * 3 {
            return Err(Error::invalid("wrist image", x.wrist.len(), format!("expected {}×{}×3 bytes", a.wrist, a.wrist)));
        }
        let patches = patchify(x.image, a.image, a.patch);
        let mut e = matmul(&patches, a.patches(), a.patch_dim(), self.w.get("patch.w"), d, Some(self.w.get("patch.b")));
        add_rows(&mut e, self.w.get("patch.pos"));
        if a.wrist > 0 {
            let wp = patchify(x.wrist, a.wrist, a.wrist_patch);
            let mut we = matmul(&wp, a.wrist_patches(), a.wrist_patch_dim(), self.w.get("wrist.w"), d, Some(self.w.get("wrist.b")));
            add_rows(&mut we, self.w.get("wrist.pos"));
            e.extend(we);
        }
        for (v, rgb) in [x.image, x.wrist].into_iter().enumerate().take(a.keypoint_views()) {
            let name = |t: &str| format!("{}.{t}", kp_prefix(v));
            let pts = self.view_keypoints(v, rgb, x.instr);
            let (wx, wy, pos) = (self.w.get(&name("wx")), self.w.get(&name("wy")), self.w.get(&name("pos")));
            for (k, [px, py]) in pts.into_iter().enumerate() {
                e.extend((0..d).map(|j| px * wx[k * d + j] + py * wy[k * d + j] + pos[k * d + j]));
            }
        }
        let (emb, pos) = (self.w.get("instr.emb"), self.w.get("instr.pos"));
        let vocab = self.w.config.instr_vocab.len();
        for (i, &id) in x.instr.iter().take(a.instr_len).enumerate() {
            let id = if (id as usize) < vocab { id as usize } else { super::tokens::UNK as usize };
            e.extend((0..d).map(|j| emb[id * d + j] + pos[i * d + j]));
        }
        let p = self.normalise_proprio(&x.proprio);
        e.extend(matmul(&p, 1, PROPRIO_DIM, self.w.get("proprio.w"), d, Some(self.w.get("proprio.b"))));
        let n = a.image_tokens() + x.instr.len().min(a.instr_len) + 1;
        Ok((e, vec![Role::Prefix; n]))
    }

    /// The keypoints of view `view` (0: the agent view, 1: the wrist view), `rgb` its image, under
    /// instruction `instr` (read only with FiLM): each map's expected (x, y), in (−1, 1) from left
    /// to right and top to bottom ([`keypoints`]).
    pub fn view_keypoints(&self, view: usize, rgb: &[u8], instr: &[u32]) -> Vec<[f32; 2]> {
        let a = &self.w.config.arch;
        let side = a.keypoint_sides()[view];
        let name = |t: &str| format!("{}.{t}", kp_prefix(view));
        let stem = [name("c1.w"), name("c1.b"), name("c2.w"), name("c2.b")].map(|n| self.w.get(&n));
        let film = a.film.then(|| self.film(&name("film"), instr));
        keypoints(&chw(rgb, side), side, stem, film.as_deref(), a.keypoints)
    }

    /// The FiLM scales and shifts of tensor `name` for instruction `instr`: the mean of its
    /// words' rows (`[2 × KP_HIDDEN]`: scales, then shifts), as the instruction slots hold them.
    pub fn film(&self, name: &str, instr: &[u32]) -> Vec<f32> {
        let t = self.w.get(name);
        let cols = 2 * super::weights::KP_HIDDEN;
        let vocab = self.w.config.instr_vocab.len();
        let words = &instr[..instr.len().min(self.w.config.arch.instr_len)];
        let mut out = vec![0.0; cols];
        for &id in words {
            let id = if (id as usize) < vocab { id as usize } else { super::tokens::UNK as usize };
            for (o, v) in out.iter_mut().zip(&t[id * cols..(id + 1) * cols]) {
                *o += v;
            }
        }
        let n = words.len().max(1) as f32;
        out.iter_mut().for_each(|v| *v /= n);
        out
    }

    /// `wrist` if this model reads a wrist view, else the empty image it expects.
    pub fn wrist_input<'a>(&self, wrist: &'a [u8]) -> &'a [u8] {
        if self.w.config.arch.wrist == 0 { &[] } else { wrist }
    }

    /// Proprio normalised by the model's statistics.
    pub fn normalise_proprio(&self, p: &[f32; PROPRIO_DIM]) -> Vec<f32> {
        let c = &self.w.config;
        (0..PROPRIO_DIM).map(|i| (p[i] - c.proprio_mean[i]) / c.proprio_std[i].max(1e-6)).collect()
    }

    /// The input embedding of CoT token `id` at CoT index `i`.
    pub fn embed_cot(&self, i: usize, id: u32) -> Vec<f32> {
        let d = self.w.config.arch.d_model;
        let (emb, pos) = (self.w.get("cot.emb"), self.w.get("cot.pos"));
        let id = (id as usize).min(self.w.config.cot_vocab.len() - 1);
        (0..d).map(|j| emb[id * d + j] + pos[i * d + j]).collect()
    }

    /// The input embedding of action token `j`; for the AR decoders `prev` is the bin of token
    /// `j − 1` (`None` for the first: the start token).
    pub fn embed_action(&self, j: usize, prev: Option<u32>) -> Vec<f32> {
        let a = &self.w.config.arch;
        let d = a.d_model;
        let pos = &self.w.get("act.pos")[j * d..(j + 1) * d];
        if a.decoder.parallel_actions() {
            return pos.to_vec();
        }
        let row = prev.map_or(a.bins, |b| (b as usize).min(a.bins - 1));
        let inp = &self.w.get("act.in")[row * d..(row + 1) * d];
        pos.iter().zip(inp).map(|(p, q)| p + q).collect()
    }

    /// Runs the network over `n` new tokens (`x`: their input embeddings, `n × d`) after what
    /// `cache` holds, appends their keys and values to it, and returns their final hidden states
    /// (after the last layer norm), `n × d`.
    pub fn forward(&self, cache: &mut Cache, x: &[f32], roles: &[Role]) -> Vec<f32> {
        let a = &self.w.config.arch;
        let d = a.d_model;
        let n = roles.len();
        debug_assert_eq!(x.len(), n * d);
        let heads = a.n_heads;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        if cache.k.len() != self.layers.len() {
            cache.k = vec![Vec::new(); self.layers.len()];
            cache.v = vec![Vec::new(); self.layers.len()];
        }
        let base = cache.roles.len();
        cache.roles.extend_from_slice(roles);
        let total = cache.roles.len();
        let mut h = x.to_vec();
        let mut scores = vec![0.0f32; total];
        for (l, ly) in self.layers.iter().enumerate() {
            let hn = layer_norm(&h, d, self.t(ly.ln1_g), self.t(ly.ln1_b));
            let qkv = matmul(&hn, n, d, self.t(ly.qkv_w), 3 * d, Some(self.t(ly.qkv_b)));
            for i in 0..n {
                cache.k[l].extend_from_slice(&qkv[i * 3 * d + d..i * 3 * d + 2 * d]);
                cache.v[l].extend_from_slice(&qkv[i * 3 * d + 2 * d..i * 3 * d + 3 * d]);
            }
            let (ks, vs) = (&cache.k[l], &cache.v[l]);
            let mut att = vec![0.0f32; n * d];
            for i in 0..n {
                let qrole = roles[i];
                for hd in 0..heads {
                    let q = &qkv[i * 3 * d + hd * dh..i * 3 * d + (hd + 1) * dh];
                    let mut max = f32::NEG_INFINITY;
                    for t in 0..total {
                        scores[t] = if allowed(a.decoder, qrole, cache.roles[t]) {
                            let k = &ks[t * d + hd * dh..t * d + (hd + 1) * dh];
                            let s = q.iter().zip(k).map(|(x, y)| x * y).sum::<f32>() * scale;
                            max = max.max(s);
                            s
                        } else {
                            f32::NEG_INFINITY
                        };
                    }
                    let mut sum = 0.0;
                    for s in scores[..total].iter_mut() {
                        *s = if *s == f32::NEG_INFINITY { 0.0 } else { crate::mathx::exp(*s - max) };
                        sum += *s;
                    }
                    let o = &mut att[i * d + hd * dh..i * d + (hd + 1) * dh];
                    for t in 0..total {
                        let p = scores[t] / sum;
                        if p != 0.0 {
                            for (oj, vj) in o.iter_mut().zip(&vs[t * d + hd * dh..t * d + (hd + 1) * dh]) {
                                *oj += p * vj;
                            }
                        }
                    }
                }
            }
            let proj = matmul(&att, n, d, self.t(ly.o_w), d, Some(self.t(ly.o_b)));
            for (hv, p) in h.iter_mut().zip(&proj) {
                *hv += p;
            }
            let hn = layer_norm(&h, d, self.t(ly.ln2_g), self.t(ly.ln2_b));
            let mut f = matmul(&hn, n, d, self.t(ly.ff1_w), a.d_ff, Some(self.t(ly.ff1_b)));
            for v in f.iter_mut() {
                *v = silu(*v);
            }
            let f2 = matmul(&f, n, a.d_ff, self.t(ly.ff2_w), d, Some(self.t(ly.ff2_b)));
            for (hv, p) in h.iter_mut().zip(&f2) {
                *hv += p;
            }
        }
        debug_assert_eq!(base + n, total);
        layer_norm(&h, d, self.w.get("lnf.g"), self.w.get("lnf.b"))
    }

    /// CoT logits of hidden states (`n × d` → `n × vocab`).
    pub fn cot_logits(&self, hidden: &[f32]) -> Vec<f32> {
        let d = self.w.config.arch.d_model;
        let v = self.w.config.cot_vocab.len();
        matmul(hidden, hidden.len() / d, d, self.w.get("cot.head.w"), v, Some(self.w.get("cot.head.b")))
    }

    /// Action logits of hidden states (`n × d` → `n × bins`).
    pub fn action_logits(&self, hidden: &[f32]) -> Vec<f32> {
        let d = self.w.config.arch.d_model;
        let b = self.w.config.arch.bins;
        matmul(hidden, hidden.len() / d, d, self.w.get("act.head.w"), b, Some(self.w.get("act.head.b")))
    }

    /// The CoT ids of Random CoT: `<think>`, uniformly drawn words, `</subtask>`, of the model's
    /// mean CoT length.
    pub fn random_cot(&self, rng: &mut Rng) -> Vec<u32> {
        let vocab: &Vocab = &self.w.config.cot_vocab;
        let words: Vec<u32> = (4..vocab.len() as u32).filter(|id| !self.tags.contains(id)).collect();
        let n = self.w.config.mean_cot_len.clamp(2, self.w.config.arch.cot_len);
        let mut ids = vec![self.tags[0]];
        ids.extend((0..n - 2).map(|_| words[rng.below(words.len() as u64) as usize]));
        ids.push(self.tags[3]);
        ids
    }

    /// One decision: prefix, CoT per `mode`, action block. `temperature` 0 is greedy decoding of
    /// CoT and actions alike; `on_cot` sees each CoT token as it is produced.
    pub fn decide(&self, x: &Inputs<'_>, mode: CotMode, temperature: f32, rng: &mut Rng, on_cot: &mut dyn FnMut(u32)) -> Result<Decision> {
        self.decide_with(x, mode, temperature, temperature, rng, on_cot)
    }

    /// [`Engine::decide`] with the CoT sampled at `cot_temperature` and the actions at
    /// `temperature` (GRPO's rollouts set the two apart).
    pub fn decide_with(&self, x: &Inputs<'_>, mode: CotMode, cot_temperature: f32, temperature: f32, rng: &mut Rng, on_cot: &mut dyn FnMut(u32)) -> Result<Decision> {
        let (stepper, req) = Stepper::new(self, x, mode, temperature)?;
        Ok(self.drive(stepper.with_cot_temperature(cot_temperature), req, rng, on_cot))
    }

    /// Runs `stepper`'s requests on this engine, from `req`, to the finished decision.
    fn drive(&self, mut stepper: Stepper, mut req: Request, rng: &mut Rng, on_cot: &mut dyn FnMut(u32)) -> Decision {
        let mut cache = Cache::default();
        loop {
            let hidden = self.forward(&mut cache, &req.x, &req.roles);
            let logits = match req.head {
                Head::None => Vec::new(),
                Head::Cot => self.cot_logits(&hidden[hidden.len() - self.w.config.arch.d_model..]),
                Head::Action => self.action_logits(&hidden),
            };
            match stepper.feed(self, &logits, rng, on_cot) {
                Some(next) => req = next,
                None => return stepper.finish(),
            }
        }
    }

    /// This model's action-token probabilities (temperature 1, `[chunk][7][bins]`) on inputs `x`
    /// given the chain of thought `cot` (tags included) that another model wrote on them: the
    /// prefix, the CoT and the action block, fed as a decision with that CoT feeds them, so a
    /// model given its own greedy CoT gives its own decision's probabilities (tested). For a
    /// decoder whose action block is one parallel pass (the hybrid): the AR decoders' tokens
    /// would depend on bins the other model chose.
    pub fn action_probs_given(&self, x: &Inputs<'_>, cot: &[u32]) -> Result<Vec<f32>> {
        let a = &self.w.config.arch;
        if !a.decoder.parallel_actions() {
            return Err(Error::invalid("decoder", a.decoder.name(), "a second model's action distributions need a decoder that decodes its chunk in one parallel pass (hybrid)"));
        }
        if cot.len() > a.cot_len {
            return Err(Error::invalid("chain of thought", cot.len(), format!("longer than this model's {} CoT slots", a.cot_len)));
        }
        let (stepper, req) = Stepper::given_cot(self, x, cot.to_vec())?;
        // Greedy decoding never draws from the generator `drive` passes down.
        Ok(self.drive(stepper, req, &mut Rng::new(0), &mut |_| {}).probs)
    }

    /// Multiply–adds of one decision with `cot` CoT tokens (matmuls and attention; embeddings
    /// and norms left out), as FLOPs (2 per multiply–add).
    pub fn flops(&self, cot: usize) -> u64 {
        let a = &self.w.config.arch;
        let (d, ff) = (a.d_model as u64, a.d_ff as u64);
        let per_token = (3 * d * d + d * d + 2 * d * ff) * a.n_layers as u64;
        let prefix = a.prefix_len() as u64;
        let total = prefix + cot as u64 + a.action_tokens() as u64;
        // Attention: each token against those before it (roughly half of all pairs), q·k and p·v.
        let attn = total * total * d * 2 * a.n_layers as u64 / 2;
        let heads = cot as u64 * (a.cot_len.max(1) as u64).min(self.w.config.cot_vocab.len() as u64) + a.action_tokens() as u64 * a.bins as u64;
        2 * (per_token * total + attn + heads * d)
    }
}

/// Which logits a forward request needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Head {
    /// None (the prefix pass only fills the cache).
    None,
    /// CoT logits of the last new token.
    Cot,
    /// Action logits of every new token.
    Action,
}

/// One forward the decision needs next: input embeddings and roles of the new tokens, and the
/// logits wanted back.
#[derive(Debug, Clone)]
pub struct Request {
    /// Input embeddings, `n × d`.
    pub x: Vec<f32>,
    /// Roles of the new tokens.
    pub roles: Vec<Role>,
    /// The logits wanted.
    pub head: Head,
}

/// The control flow of one decision, independent of where the forward passes run: the CPU
/// engine and the page's WebGPU kernels drive the same stepper, so they decode the same way.
#[derive(Debug)]
pub struct Stepper {
    mode: CotMode,
    temperature: f32,
    cot_temperature: f32,
    phase: Phase,
    /// A chain of thought given from outside ([`Stepper::given_cot`]), fed in place of `mode`'s.
    given: Option<Vec<u32>>,
    cot: Vec<u32>,
    bins: Vec<u32>,
    probs: Vec<f32>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Prefix,
    Cot,
    FixedCot,
    Actions,
    Done,
}

impl Stepper {
    /// Starts a decision; returns the prefix pass to run first.
    pub fn new(e: &Engine, x: &Inputs<'_>, mode: CotMode, temperature: f32) -> Result<(Self, Request)> {
        let (emb, roles) = e.embed_prefix(x)?;
        Ok((Self { mode, temperature, cot_temperature: temperature, phase: Phase::Prefix, given: None, cot: Vec::new(), bins: Vec::new(), probs: Vec::new() }, Request { x: emb, roles, head: Head::None }))
    }

    /// Starts a greedy decision whose action block reads `cot` (tags included), written
    /// elsewhere, fed in one pass as Mask and Random CoT feed theirs.
    pub fn given_cot(e: &Engine, x: &Inputs<'_>, cot: Vec<u32>) -> Result<(Self, Request)> {
        let (mut s, req) = Self::new(e, x, CotMode::Full, 0.0)?;
        s.given = Some(cot);
        Ok((s, req))
    }

    /// This stepper sampling the CoT at `t` (the actions keep the temperature it was made with).
    pub fn with_cot_temperature(mut self, t: f32) -> Self {
        self.cot_temperature = t;
        self
    }

    fn action_request(&mut self, e: &Engine) -> Request {
        let a = &e.w.config.arch;
        self.phase = Phase::Actions;
        if a.decoder.parallel_actions() {
            let n = a.action_tokens();
            let mut x = Vec::with_capacity(n * a.d_model);
            for j in 0..n {
                x.extend(e.embed_action(j, None));
            }
            Request { x, roles: (0..n).map(|j| Role::Action(j as u16)).collect(), head: Head::Action }
        } else {
            let j = self.bins.len();
            Request { x: e.embed_action(j, self.bins.last().copied()), roles: vec![Role::Action(j as u16)], head: Head::Action }
        }
    }

    /// The whole of a chain of thought not generated here, in one pass (the action block next;
    /// straight to it when `cot` is empty).
    fn fixed_cot_request(&mut self, e: &Engine, cot: Vec<u32>, on_cot: &mut dyn FnMut(u32)) -> Request {
        if cot.is_empty() {
            return self.action_request(e);
        }
        self.phase = Phase::FixedCot;
        let mut x = Vec::with_capacity(cot.len() * e.w.config.arch.d_model);
        for (i, &id) in cot.iter().enumerate() {
            on_cot(id);
            x.extend(e.embed_cot(i, id));
        }
        self.cot = cot;
        Request { x, roles: (0..self.cot.len()).map(|i| Role::Cot(i as u16)).collect(), head: Head::None }
    }

    fn cot_request(&self, e: &Engine) -> Request {
        let i = self.cot.len() - 1;
        Request { x: e.embed_cot(i, self.cot[i]), roles: vec![Role::Cot(i as u16)], head: Head::Cot }
    }

    /// Takes the logits of the last request; returns the next request, or `None` when the
    /// decision is complete.
    pub fn feed(&mut self, e: &Engine, logits: &[f32], rng: &mut Rng, on_cot: &mut dyn FnMut(u32)) -> Option<Request> {
        let a = &e.w.config.arch;
        match self.phase {
            Phase::Prefix if !a.decoder.has_cot() => Some(self.action_request(e)),
            Phase::Prefix if self.given.is_some() => {
                let cot = self.given.take().unwrap_or_default();
                Some(self.fixed_cot_request(e, cot, on_cot))
            }
            Phase::Prefix => match self.mode {
                CotMode::Full => {
                    self.phase = Phase::Cot;
                    self.cot.push(e.tags[0]);
                    on_cot(e.tags[0]);
                    Some(self.cot_request(e))
                }
                CotMode::Mask => Some(self.fixed_cot_request(e, vec![e.tags[0], e.tags[1]], on_cot)),
                CotMode::Random => {
                    let cot = e.random_cot(rng);
                    Some(self.fixed_cot_request(e, cot, on_cot))
                }
            },
            Phase::Cot => {
                if self.cot.last() == Some(&e.tags[3]) {
                    return Some(self.action_request(e));
                }
                let id = if self.cot.len() + 1 >= a.cot_len { e.tags[3] } else { sample(logits, self.cot_temperature, rng) as u32 };
                self.cot.push(id);
                on_cot(id);
                Some(self.cot_request(e))
            }
            Phase::FixedCot => Some(self.action_request(e)),
            Phase::Actions => {
                for row in logits.chunks_exact(a.bins) {
                    self.bins.push(sample(row, self.temperature, rng) as u32);
                    let mut p = row.to_vec();
                    softmax(&mut p);
                    self.probs.extend(p);
                }
                if self.bins.len() >= a.action_tokens() {
                    self.phase = Phase::Done;
                    None
                } else {
                    Some(self.action_request(e))
                }
            }
            Phase::Done => None,
        }
    }

    /// The finished decision.
    pub fn finish(self) -> Decision {
        Decision { cot: self.cot, bins: self.bins, probs: self.probs }
    }
}

/// The image as planes, `[3][side][side]`, each value `pixel / 255 − 0.5` (as [`patchify`]).
pub fn chw(rgb: &[u8], side: usize) -> Vec<f32> {
    let n = side * side;
    let mut out = vec![0.0; 3 * n];
    for (i, px) in rgb.chunks_exact(3).take(n).enumerate() {
        for c in 0..3 {
            out[c * n + i] = f32::from(px[c]) / 255.0 - 0.5;
        }
    }
    out
}

/// A 2-D convolution of `x` (`[cin][h][w]`) with kernels `w` (`[cout][cin][k][k]`) and biases
/// `b`, zero padding `k / 2`, stride `s`: `[cout][h / s][w / s]`.
///
/// Each output starts at its bias and adds `w · x` tap by tap in (channel, row, column) order,
/// the taps outside the image skipped. The loops run a whole output row per tap (the columns a
/// tap reaches worked out once, so the inner loop has no bounds test and vectorises), which keeps
/// every output's sequence of additions, so the result is bit for bit that of the per-pixel loop
/// it replaced (`conv2d_reference` in the tests; 4–5× faster, README "Decoding speed").
fn conv2d(x: &[f32], (cin, h): (usize, usize), (w, b): (&[f32], &[f32]), cout: usize, k: usize, s: usize) -> Vec<f32> {
    let (oh, pad) = (h / s, k / 2);
    // For tap column kx, the output columns whose input column ox·s + kx − pad is inside.
    let cols: Vec<(usize, usize)> = (0..k)
        .map(|kx| {
            let lo = if kx >= pad { 0 } else { (pad - kx).div_ceil(s) };
            let hi = if h + pad > kx { ((h - 1 + pad - kx) / s + 1).min(oh) } else { 0 };
            (lo, hi.max(lo))
        })
        .collect();
    let mut out = vec![0.0; cout * oh * oh];
    for (o, plane) in out.chunks_exact_mut(oh * oh).enumerate() {
        let ko = &w[o * cin * k * k..(o + 1) * cin * k * k];
        for (oy, acc) in plane.chunks_exact_mut(oh).enumerate() {
            acc.fill(b[o]);
            for c in 0..cin {
                for ky in 0..k {
                    let Some(iy) = (oy * s + ky).checked_sub(pad).filter(|&iy| iy < h) else { continue };
                    let row = &x[(c * h + iy) * h..(c * h + iy + 1) * h];
                    for (kx, &(lo, hi)) in cols.iter().enumerate() {
                        let wv = ko[(c * k + ky) * k + kx];
                        if lo == hi {
                            continue;
                        }
                        let first = lo * s + kx - pad;
                        if s == 1 {
                            for (a, &xv) in acc[lo..hi].iter_mut().zip(&row[first..first + (hi - lo)]) {
                                *a += wv * xv;
                            }
                        } else {
                            for (a, &xv) in acc[lo..hi].iter_mut().zip(row[first..].iter().step_by(s)) {
                                *a += wv * xv;
                            }
                        }
                    }
                }
            }
        }
    }
    out
}

/// The keypoint stem on one view (planes from [`chw`], `side` pixels): conv 5×5 → SiLU → FiLM
/// (`h · (1 + scale) + shift` per hidden channel, `film` from [`Engine::film`]; none without
/// FiLM) → conv 3×3, then
/// per output map a softmax over its pixels and the expected (x, y), each in (−1, 1) from left to
/// right and top to bottom. `stem` is `[c1.w, c1.b, c2.w, c2.b]`.
pub fn keypoints(planes: &[f32], side: usize, stem: [&[f32]; 4], film: Option<&[f32]>, k: usize) -> Vec<[f32; 2]> {
    use super::weights::{KP_HIDDEN, KP_KERNEL, kp_stride};
    let s = kp_stride(side);
    let m = side / s;
    let mut h = conv2d(planes, (3, side), (stem[0], stem[1]), KP_HIDDEN, KP_KERNEL, s);
    for (c, plane) in h.chunks_exact_mut(m * m).enumerate() {
        let (g, b) = film.map_or((1.0, 0.0), |f| (1.0 + f[c], f[KP_HIDDEN + c]));
        for v in plane {
            *v = silu(*v) * g + b;
        }
    }
    let mut logits = conv2d(&h, (KP_HIDDEN, m), (stem[2], stem[3]), k, 3, 1);
    let coord = |i: usize| (2 * i + 1) as f32 / m as f32 - 1.0;
    logits
        .chunks_exact_mut(m * m)
        .map(|map| {
            softmax(map);
            let (mut x, mut y) = (0.0, 0.0);
            for (i, p) in map.iter().enumerate() {
                x += p * coord(i % m);
                y += p * coord(i / m);
            }
            [x, y]
        })
        .collect()
}

fn add_rows(x: &mut [f32], pos: &[f32]) {
    for (v, p) in x.iter_mut().zip(pos) {
        *v += p;
    }
}

#[cfg(test)]
mod tests {
    use super::super::weights::tests::{test_config, test_wrist};
    use super::*;

    fn engine(decoder: Decoder, seed: u64) -> Engine {
        Engine::new(Weights::init(test_config(decoder), &mut Rng::new(seed)).unwrap())
    }

    fn inputs(seed: u64) -> (Vec<u8>, Vec<u32>, [f32; PROPRIO_DIM]) {
        let mut r = Rng::new(seed);
        let img: Vec<u8> = (0..16 * 16 * 3).map(|_| r.below(256) as u8).collect();
        let instr = Vocab::instructions().encode("pick up the red cube and place it on the plate");
        let mut p = [0.0; PROPRIO_DIM];
        for v in &mut p {
            *v = r.normal();
        }
        (img, instr, p)
    }

    /// The whole sequence in one uncached pass.
    fn full_pass(e: &Engine, x: &Inputs<'_>, cot: &[u32], actions: &[Option<u32>]) -> Vec<f32> {
        let (mut emb, mut roles) = e.embed_prefix(x).unwrap();
        for (i, &id) in cot.iter().enumerate() {
            emb.extend(e.embed_cot(i, id));
            roles.push(Role::Cot(i as u16));
        }
        for (j, &p) in actions.iter().enumerate() {
            emb.extend(e.embed_action(j, p));
            roles.push(Role::Action(j as u16));
        }
        e.forward(&mut Cache::default(), &emb, &roles)
    }

    fn close(a: &[f32], b: &[f32], tol: f32) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs())))
    }

    #[test]
    fn cached_decoding_equals_one_uncached_pass() {
        for decoder in Decoder::ALL {
            let e = engine(decoder, 3);
            let (img, instr, p) = inputs(4);
            let x = Inputs { image: &img, wrist: test_wrist(), instr: &instr, proprio: p };
            let dec = e.decide(&x, CotMode::Full, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
            let prev: Vec<Option<u32>> = if decoder.parallel_actions() {
                vec![None; dec.bins.len()]
            } else {
                std::iter::once(None).chain(dec.bins[..dec.bins.len() - 1].iter().map(|&b| Some(b))).collect()
            };
            let hidden = full_pass(&e, &x, &dec.cot, &prev);
            let d = e.w.config.arch.d_model;
            let n_act = dec.bins.len();
            let act_hidden = &hidden[hidden.len() - n_act * d..];
            let mut probs = e.action_logits(act_hidden);
            for row in probs.chunks_exact_mut(e.w.config.arch.bins) {
                softmax(row);
            }
            assert!(close(&probs, &dec.probs, 1e-4), "{decoder:?}: action distributions differ between the cached and the one-pass forward");
            if decoder.has_cot() {
                // Greedy CoT from the cache equals the argmax of the one-pass CoT logits.
                let prefix = e.w.config.arch.image_tokens() + instr.len().min(e.w.config.arch.instr_len) + 1;
                let cot_hidden = &hidden[prefix * d..(prefix + dec.cot.len()) * d];
                let logits = e.cot_logits(cot_hidden);
                let v = e.w.config.cot_vocab.len();
                for i in 0..dec.cot.len() - 1 {
                    let next = argmax(&logits[i * v..(i + 1) * v]) as u32;
                    if i + 2 < e.w.config.arch.cot_len {
                        assert_eq!(next, dec.cot[i + 1], "{decoder:?}: CoT token {}", i + 1);
                    }
                }
            }
        }
    }

    #[test]
    fn a_model_given_its_own_cot_gives_its_own_decisions_distributions_and_another_model_others() {
        let e = engine(Decoder::Hybrid, 21);
        let (img, instr, p) = inputs(22);
        let x = Inputs { image: &img, wrist: test_wrist(), instr: &instr, proprio: p };
        for mode in [CotMode::Full, CotMode::Mask] {
            let dec = e.decide(&x, mode, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
            let own = e.action_probs_given(&x, &dec.cot).unwrap();
            assert!(close(&own, &dec.probs, 1e-5), "{mode:?}: the CoT fed at once is not the decision's CoT fed token by token");
            // A second training (other initial weights) on the same CoT: other distributions, of
            // the same shape, each row a distribution.
            let other = engine(Decoder::Hybrid, 23).action_probs_given(&x, &dec.cot).unwrap();
            assert_eq!(other.len(), own.len());
            assert!(!close(&other, &own, 1e-3), "{mode:?}: another model's distributions should differ");
            for row in other.chunks_exact(e.w.config.arch.bins) {
                assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-4);
            }
        }
        // A CoT longer than the model's slots, and an AR decoder, are refused by name.
        let long = vec![e.tags[0]; e.w.config.arch.cot_len + 1];
        assert!(e.action_probs_given(&x, &long).unwrap_err().to_string().contains("CoT slots"));
        let ar = engine(Decoder::ArCot, 24);
        assert!(ar.action_probs_given(&x, &[]).unwrap_err().to_string().contains("parallel pass"));
    }

    #[test]
    fn a_later_cot_token_never_changes_an_earlier_tokens_output() {
        let e = engine(Decoder::Hybrid, 5);
        let (img, instr, p) = inputs(6);
        let x = Inputs { image: &img, wrist: test_wrist(), instr: &instr, proprio: p };
        let d = e.w.config.arch.d_model;
        let prefix = e.w.config.arch.image_tokens() + instr.len() + 1;
        let a = full_pass(&e, &x, &[4, 5, 6, 7], &[]);
        let b = full_pass(&e, &x, &[4, 5, 9, 7], &[]);
        assert_eq!(a[..(prefix + 2) * d], b[..(prefix + 2) * d], "the prefix and CoT tokens 0–1 are unchanged");
        assert!(!close(&a[(prefix + 2) * d..], &b[(prefix + 2) * d..], 1e-6), "CoT token 2 and later do change");
    }

    #[test]
    fn the_hybrid_action_block_is_bidirectional_and_never_leaks_backwards() {
        let (img, instr, p) = inputs(8);
        let x = Inputs { image: &img, wrist: test_wrist(), instr: &instr, proprio: p };
        for decoder in [Decoder::Hybrid, Decoder::ArCot] {
            let e = engine(decoder, 7);
            let d = e.w.config.arch.d_model;
            let cot = [e.tags[0], 5, e.tags[3]];
            let n_act = e.w.config.arch.action_tokens();
            let (mut emb, mut roles) = e.embed_prefix(&x).unwrap();
            let before = emb.len() / d + cot.len();
            for (i, &id) in cot.iter().enumerate() {
                emb.extend(e.embed_cot(i, id));
                roles.push(Role::Cot(i as u16));
            }
            for j in 0..n_act {
                emb.extend(e.embed_action(j, if decoder.parallel_actions() || j == 0 { None } else { Some(3) }));
                roles.push(Role::Action(j as u16));
            }
            let base = e.forward(&mut Cache::default(), &emb, &roles);
            // Perturb the input of the last action token (not by a constant: layer norm removes a
            // token's mean, so a constant shift would reach the others only as rounding noise).
            let last = before + n_act - 1;
            let mut pert = emb.clone();
            for (k, v) in pert[last * d..(last + 1) * d].iter_mut().enumerate() {
                *v += if k % 2 == 0 { 0.5 } else { -0.3 } * (1.0 + k as f32 / d as f32);
            }
            let moved = e.forward(&mut Cache::default(), &pert, &roles);
            assert_eq!(base[..before * d], moved[..before * d], "{decoder:?}: prefix and CoT never see the actions");
            // Any change at all: at initialisation the weights are small, so the effect is too.
            let others_changed = (before..last).all(|t| base[t * d..(t + 1) * d] != moved[t * d..(t + 1) * d]);
            if decoder.parallel_actions() {
                let same: Vec<usize> = (before..last).filter(|&t| base[t * d..(t + 1) * d] == moved[t * d..(t + 1) * d]).collect();
                assert!(others_changed, "hybrid: every other action token sees the perturbed one; unchanged: {same:?} of tokens {before}..{last}");
            } else {
                assert_eq!(base[..last * d], moved[..last * d], "AR-CoT: earlier action tokens do not see a later one");
            }
        }
    }

    #[test]
    fn mask_and_random_cot_have_their_shapes_and_ar_has_none() {
        let e = engine(Decoder::Hybrid, 9);
        let (img, instr, p) = inputs(10);
        let x = Inputs { image: &img, wrist: test_wrist(), instr: &instr, proprio: p };
        let m = e.decide(&x, CotMode::Mask, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
        assert_eq!(m.cot, vec![e.tags[0], e.tags[1]]);
        let r = e.decide(&x, CotMode::Random, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
        assert_eq!(r.cot.len(), e.w.config.mean_cot_len);
        assert_eq!((r.cot[0], *r.cot.last().unwrap()), (e.tags[0], e.tags[3]));
        let r2 = e.decide(&x, CotMode::Random, 0.0, &mut Rng::new(1), &mut |_| {}).unwrap();
        assert_ne!(r.cot, r2.cot, "random CoT depends on the seed");
        assert_eq!(m.probs.len(), 14 * 16);
        for row in m.probs.chunks_exact(16) {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
        let ar = engine(Decoder::Ar, 9).decide(&x, CotMode::Full, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
        assert!(ar.cot.is_empty());
        let bad = Inputs { image: &img[..10], ..x };
        assert!(e.decide(&bad, CotMode::Mask, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap_err().to_string().contains("image"));
        let bad = Inputs { wrist: &img[..10], ..x };
        let err = e.decide(&bad, CotMode::Mask, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap_err().to_string();
        assert!(err.contains("wrist image") && err.contains("8×8×3"), "{err}");
    }

    #[test]
    fn the_wrist_view_changes_the_decision_and_only_through_its_tokens() {
        let e = engine(Decoder::Hybrid, 13);
        let (img, instr, p) = inputs(14);
        let x = Inputs { image: &img, wrist: test_wrist(), instr: &instr, proprio: p };
        let (a, roles) = e.embed_prefix(&x).unwrap();
        let other: Vec<u8> = test_wrist().iter().map(|v| 255 - v).collect();
        let (b, _) = e.embed_prefix(&Inputs { wrist: &other, ..x }).unwrap();
        let arch = &e.w.config.arch;
        let d = arch.d_model;
        let k = arch.keypoints;
        assert_eq!(roles.len(), arch.patches() + 4 + 2 * k + instr.len().min(arch.instr_len) + 1, "16 px / 8 px agent patches, 4 wrist patches, keypoints of both views");
        // Agent patches | wrist patches | agent keypoints | wrist keypoints | instruction, proprio.
        let (w0, w1) = (arch.patches() * d, (arch.patches() + arch.wrist_patches()) * d);
        let (k0, k1) = ((arch.image_tokens() - k) * d, arch.image_tokens() * d);
        assert_eq!(a[..w0], b[..w0], "agent patches do not see the wrist image");
        assert_eq!(a[w1..k0], b[w1..k0], "nor do the agent view's keypoints");
        assert_eq!(a[k1..], b[k1..], "instruction and proprio do not see it");
        assert!(a[w0..w1] != b[w0..w1], "the wrist patches do");
        assert!(a[k0..k1] != b[k0..k1], "the wrist keypoints do");
    }

    #[test]
    fn a_keypoint_follows_a_bright_spot() {
        // A stem whose second convolution reads only the first hidden channel, which is the red
        // plane: the softmax's expected (x, y) moves toward the one bright red pixel.
        use super::super::weights::{KP_HIDDEN, KP_KERNEL};
        let side = 32;
        let mut w1 = vec![0.0; KP_HIDDEN * 3 * KP_KERNEL * KP_KERNEL];
        w1[(KP_KERNEL / 2) * KP_KERNEL + KP_KERNEL / 2] = 1.0;
        let b1 = vec![0.0; KP_HIDDEN];
        let mut w2 = vec![0.0; KP_HIDDEN * 9];
        w2[4] = 40.0;
        let b2 = vec![0.0; 1];
        for (px, py) in [(3usize, 20usize), (28, 5)] {
            let mut rgb = vec![0u8; side * side * 3];
            rgb[(py * side + px) * 3] = 255;
            let [x, y] = keypoints(&chw(&rgb, side), side, [&w1, &b1, &w2, &b2], None, 1)[0];
            let (ex, ey) = ((2 * px + 1) as f32 / side as f32 - 1.0, (2 * py + 1) as f32 / side as f32 - 1.0);
            assert!((x - ex).abs() < 0.05 && (y - ey).abs() < 0.05, "pixel ({px}, {py}): keypoint ({x}, {y}), expected about ({ex}, {ey})");
        }
    }

    /// The per-pixel convolution `conv2d` replaced: the reference it must equal bit for bit.
    fn conv2d_reference(x: &[f32], (cin, h): (usize, usize), (w, b): (&[f32], &[f32]), cout: usize, k: usize, s: usize) -> Vec<f32> {
        let (oh, pad) = (h / s, (k / 2) as isize);
        let mut out = vec![0.0; cout * oh * oh];
        for o in 0..cout {
            let ko = &w[o * cin * k * k..(o + 1) * cin * k * k];
            for oy in 0..oh {
                for ox in 0..oh {
                    let mut acc = b[o];
                    for c in 0..cin {
                        for ky in 0..k {
                            let iy = (oy * s) as isize + ky as isize - pad;
                            if iy < 0 || iy >= h as isize {
                                continue;
                            }
                            let row = &x[(c * h + iy as usize) * h..];
                            for kx in 0..k {
                                let ix = (ox * s) as isize + kx as isize - pad;
                                if ix >= 0 && ix < h as isize {
                                    acc += ko[(c * k + ky) * k + kx] * row[ix as usize];
                                }
                            }
                        }
                    }
                    out[(o * oh + oy) * oh + ox] = acc;
                }
            }
        }
        out
    }

    #[test]
    fn the_four_row_matmul_is_the_row_at_a_time_one_bit_for_bit() {
        let mut r = Rng::new(4);
        for (n, k, m) in [(1, 7, 5), (4, 64, 192), (7, 64, 64), (56, 64, 192), (9, 192, 64), (3, 3, 3)] {
            // Zeros sprinkled in: the skip of a zero input is part of the order kept.
            let x: Vec<f32> = (0..n * k).map(|i| if i % 5 == 0 { 0.0 } else { r.range(-1.0, 1.0) }).collect();
            let w: Vec<f32> = (0..k * m).map(|_| r.range(-1.0, 1.0)).collect();
            let b: Vec<f32> = (0..m).map(|_| r.range(-1.0, 1.0)).collect();
            for bias in [Some(&b[..]), None] {
                let rows: Vec<f32> = (0..n).flat_map(|i| matmul(&x[i * k..(i + 1) * k], 1, k, &w, m, bias)).collect();
                let all = matmul(&x, n, k, &w, m, bias);
                assert!(all.iter().zip(&rows).all(|(a, b)| a.to_bits() == b.to_bits()), "n {n} k {k} m {m}");
            }
        }
    }

    #[test]
    fn the_row_convolution_is_the_per_pixel_one_bit_for_bit() {
        let mut r = Rng::new(3);
        // The stem's two shapes (5×5 stride 2 on 64 px, 5×5 stride 1 on 32 px, 3×3 on the maps)
        // and odd ones (a side not a multiple of the stride, a kernel wider than the image).
        for (cin, h, cout, k, s) in [(3, 64, 16, 5, 2), (3, 32, 16, 5, 1), (16, 32, 16, 3, 1), (2, 7, 3, 5, 2), (1, 3, 2, 7, 1), (2, 9, 2, 3, 3)] {
            let x: Vec<f32> = (0..cin * h * h).map(|_| r.range(-1.0, 1.0)).collect();
            let w: Vec<f32> = (0..cout * cin * k * k).map(|_| r.range(-1.0, 1.0)).collect();
            let b: Vec<f32> = (0..cout).map(|_| r.range(-1.0, 1.0)).collect();
            let (fast, slow) = (conv2d(&x, (cin, h), (&w, &b), cout, k, s), conv2d_reference(&x, (cin, h), (&w, &b), cout, k, s));
            assert_eq!(fast.len(), slow.len());
            assert!(fast.iter().zip(&slow).all(|(a, b)| a.to_bits() == b.to_bits()), "cin {cin} h {h} cout {cout} k {k} s {s}");
        }
    }

    #[test]
    fn patches_are_row_major_blocks() {
        let img: Vec<u8> = (0..4 * 4 * 3).map(|i| i as u8).collect();
        let p = patchify(&img, 4, 2);
        // Patch 1 (top-right) starts at pixel (0, 2): byte 6.
        assert!((p[12] - (6.0 / 255.0 - 0.5)).abs() < 1e-7);
        // Its second row starts at pixel (1, 2): byte 18.
        assert!((p[12 + 6] - (18.0 / 255.0 - 0.5)).abs() < 1e-7);
    }
}
