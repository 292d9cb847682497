//! The network of [`super::weights`] in burn, for training (native only). One forward over a
//! padded batch with the hybrid (or AR) mask of [`super::layout`] gives the CoT and action logits
//! of every position at once: the paper's SFT supervises CoT tokens causally and action tokens
//! bidirectionally in a single pass. It computes exactly what [`super::infer::Engine`] computes
//! (tested), which is how the page's kernels and the evaluation can use the trained weights.

use super::infer::LN_EPS;
use super::layout::{self, Role};
use super::weights::{ModelConfig, PROPRIO_DIM, Weights};
use crate::Result;
use burn::module::{Module, Param, ParamId};
use burn::tensor::{Device, Int, Tensor, TensorData, activation};

/// The trainable tensors, in [`super::weights::specs`] order.
#[derive(Module, Debug)]
pub struct Net {
    params: Vec<Param<Tensor<2>>>,
}

/// One padded training batch, built on the CPU.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Samples.
    pub b: usize,
    /// Patches, `[b][patches][patch_dim]`.
    pub patches: Vec<f32>,
    /// Wrist patches, `[b][wrist_patches][wrist_patch_dim]` (empty with no wrist camera).
    pub wrist: Vec<f32>,
    /// The views as planes for the keypoint stem: per sample the agent view's `[3][image][image]`
    /// (from [`super::infer::chw`]), then the wrist view's (empty without keypoints).
    pub planes: Vec<f32>,
    /// Instruction ids, `[b][instr_len]`, 0 in padding.
    pub instr: Vec<i64>,
    /// Normalised proprio, `[b][8]`.
    pub proprio: Vec<f32>,
    /// CoT slots in this batch (at most the model's `cot_len`: padding is trimmed to the batch's
    /// longest chain of thought; 0 for AR).
    pub cot_len: usize,
    /// CoT ids, `[b][cot_len]`, 0 in padding.
    pub cot: Vec<i64>,
    /// Action inputs for the AR decoders (previous bin, `bins` for the start), `[b][A]`.
    pub act_in: Vec<i64>,
    /// The roles of every slot, `[b][T]`.
    pub roles: Vec<Vec<Role>>,
    /// Next-token CoT targets at each CoT slot, `[b][cot_len]`.
    pub cot_target: Vec<i64>,
    /// 1 where a CoT slot has a target.
    pub cot_weight: Vec<f32>,
    /// Action bin targets, `[b][A]`.
    pub act_target: Vec<i64>,
    /// The auxiliary head's targets, `[b][aux × 3]` (empty without it).
    pub aux_target: Vec<f32>,
    /// 1 where an auxiliary target is an object's, `[b][aux × 3]`.
    pub aux_mask: Vec<f32>,
    /// The agent-view keypoint targets, `[b][KEYPOINT_OBJECTS.len() × 2]`: where each tracked
    /// object's centre is in the image (empty without the keypoint loss).
    pub kp_target: Vec<f32>,
    /// 1 where a keypoint target is an object's, `[b][KEYPOINT_OBJECTS.len() × 2]`.
    pub kp_mask: Vec<f32>,
}

/// Logits of one forward.
#[derive(Debug)]
pub struct Logits {
    /// `[b × cot_len, cot vocab]` (absent for AR).
    pub cot: Option<Tensor<2>>,
    /// `[b × A, bins]`.
    pub act: Tensor<2>,
    /// The auxiliary head's output, `[b, aux × 3]` (absent without it).
    pub aux: Option<Tensor<2>>,
    /// The agent view's keypoints, `[b, keypoints, 2]` (absent without keypoints).
    pub kp: Option<Tensor<3>>,
}

/// The model: its tensors and what they mean.
#[derive(Debug)]
pub struct Model {
    /// The trainable module.
    pub net: Net,
    /// Its configuration.
    pub config: ModelConfig,
    /// Softmax, SiLU and layer norm fused (the default) or burn's own (`vla-lab bench train`
    /// times both).
    pub kernels: super::fused::Kernels,
    names: Vec<String>,
}

fn ids(v: &[i64], device: &Device) -> Tensor<1, Int> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), device)
}

impl Model {
    /// The model holding `w`'s tensors, on `device`.
    pub fn from_weights(w: &Weights, device: &Device) -> Self {
        let params = w
            .specs()
            .iter()
            .zip(&w.tensors)
            .enumerate()
            .map(|(k, (s, t))| {
                // A fixed id per tensor (its index), not a fresh random one: the optimiser's saved
                // state is keyed by parameter id, so a resumed run must find the same ids.
                let (_, value, mapper) = Param::from_tensor(Tensor::from_data(TensorData::new(t.clone(), s.shape), device)).consume();
                Param::from_mapped_value(ParamId::from(k as u64), value, mapper)
            })
            .collect();
        Self { net: Net { params }, config: w.config.clone(), kernels: Default::default(), names: w.specs().iter().map(|s| s.name.clone()).collect() }
    }

    /// The current tensors as [`Weights`].
    pub fn to_weights(&self) -> Result<Weights> {
        let tensors = self.net.params.iter().map(|p| p.val().into_data().as_slice::<f32>().expect("f32 tensors").to_vec()).collect();
        Weights::from_tensors(self.config.clone(), tensors)
    }

    /// This model with its module replaced by `f(module)` (an optimiser step).
    pub fn map_net(self, f: impl FnOnce(Net) -> Net) -> Self {
        Self { net: f(self.net), kernels: self.kernels, config: self.config, names: self.names }
    }

    fn p(&self, name: &str) -> Tensor<2> {
        let i = crate::numeric::index_of(self.names.iter().map(String::as_str), name);
        self.net.params[i].val()
    }

    fn linear(&self, x: Tensor<2>, w: &str, b: &str) -> Tensor<2> {
        x.matmul(self.p(w)) + self.p(b)
    }

    fn layer_norm(&self, x: Tensor<3>, g: &str, b: &str) -> Tensor<3> {
        self.kernels.layer_norm(x, self.p(g), self.p(b), LN_EPS)
    }

    /// The forward pass over `batch` (with `net` in place of this model's own module, so the
    /// training loop can pass the module it is optimising).
    pub fn forward(&self, batch: &Batch, device: &Device) -> Logits {
        let a = &self.config.arch;
        let (b, d) = (batch.b, a.d_model);
        let (np, nw, ni, nc, na) = (a.patches(), a.wrist_patches(), a.instr_len, batch.cot_len.min(a.cot_len), a.action_tokens());
        let nk = a.keypoint_tokens();
        let t_len = np + nw + nk + ni + 1 + nc + na;
        let patches = Tensor::<2>::from_data(TensorData::new(batch.patches.clone(), [b * np, a.patch_dim()]), device);
        let pe = self.linear(patches, "patch.w", "patch.b").reshape([b, np, d]) + self.p("patch.pos").unsqueeze::<3>();
        let mut parts = vec![pe];
        if nw > 0 {
            let wrist = Tensor::<2>::from_data(TensorData::new(batch.wrist.clone(), [b * nw, a.wrist_patch_dim()]), device);
            parts.push(self.linear(wrist, "wrist.w", "wrist.b").reshape([b, nw, d]) + self.p("wrist.pos").unsqueeze::<3>()); // [b, nw, d]
        }
        let mut kp = None;
        if nk > 0 {
            let (tokens, xy) = self.keypoint_tokens(batch, device);
            parts.push(tokens);
            kp = Some(xy);
        }
        let ie = self.p("instr.emb").select(0, ids(&batch.instr, device)).reshape([b, ni, d]) + self.p("instr.pos").unsqueeze::<3>();
        let proprio = Tensor::<2>::from_data(TensorData::new(batch.proprio.clone(), [b, PROPRIO_DIM]), device);
        let pr = self.linear(proprio, "proprio.w", "proprio.b").reshape([b, 1, d]);
        parts.extend([ie, pr]);
        if nc > 0 {
            parts.push(self.p("cot.emb").select(0, ids(&batch.cot, device)).reshape([b, nc, d]) + self.p("cot.pos").slice([0..nc, 0..d]).unsqueeze::<3>());
        }
        let mut ae = self.p("act.pos").unsqueeze::<3>().repeat_dim(0, b);
        if !a.decoder.parallel_actions() {
            ae = ae + self.p("act.in").select(0, ids(&batch.act_in, device)).reshape([b, na, d]);
        }
        parts.push(ae);
        let mut x = Tensor::cat(parts, 1);

        // Attention in three row blocks, each against the keys it can see: the prefix attends only
        // to the prefix, the CoT slots to the prefix and the CoT, the actions to everything
        // (`layout::allowed`). About a third of the `t_len²` scores are masked in every sample;
        // they are not computed, the others are the same scores, and the logits the same (a
        // masked score's weight is exactly 0 either way).
        let pre = np + nw + nk + ni + 1;
        let blocks = attention_blocks(pre, nc, t_len);
        let masks: Vec<Tensor<4>> = blocks.iter().map(|&(q0, q1, keys)| block_mask(a.decoder, &batch.roles, t_len, q0..q1, keys, device)).collect();
        let heads = a.n_heads;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        for l in 0..a.n_layers {
            let n = |s: &str| format!("l{l}.{s}");
            let h = self.layer_norm(x.clone(), &n("ln1.g"), &n("ln1.b")).reshape([b * t_len, d]);
            let qkv = self.linear(h, &n("qkv.w"), &n("qkv.b")).reshape([b, t_len, 3 * d]);
            let split = |i: usize| qkv.clone().slice([0..b, 0..t_len, i * d..(i + 1) * d]).reshape([b, t_len, heads, dh]).swap_dims(1, 2);
            // The scale on the queries, `[b, heads, t, dh]`, rather than on the scores, `t / dh` times larger.
            let (q, k, v) = (split(0).mul_scalar(scale), split(1), split(2));
            let att: Vec<Tensor<4>> = blocks
                .iter()
                .zip(&masks)
                .map(|(&(q0, q1, keys), mask)| {
                    let qb = q.clone().slice([0..b, 0..heads, q0..q1, 0..dh]);
                    let (kb, vb) = (k.clone().slice([0..b, 0..heads, 0..keys, 0..dh]), v.clone().slice([0..b, 0..heads, 0..keys, 0..dh]));
                    let scores = qb.matmul(kb.swap_dims(2, 3)) + mask.clone();
                    self.kernels.softmax_last(scores).matmul(vb)
                })
                .collect();
            let att = Tensor::cat(att, 2).swap_dims(1, 2).reshape([b * t_len, d]);
            x = x + self.linear(att, &n("o.w"), &n("o.b")).reshape([b, t_len, d]);
            let h = self.layer_norm(x.clone(), &n("ln2.g"), &n("ln2.b")).reshape([b * t_len, d]);
            let f = self.kernels.silu(self.linear(h, &n("ff1.w"), &n("ff1.b")));
            x = x + self.linear(f, &n("ff2.w"), &n("ff2.b")).reshape([b, t_len, d]);
        }
        let x = self.layer_norm(x, "lnf.g", "lnf.b");
        let cot = (nc > 0).then(|| {
            let h = x.clone().slice([0..b, pre..pre + nc, 0..d]).reshape([b * nc, d]);
            self.linear(h, "cot.head.w", "cot.head.b")
        });
        let aux = (a.aux > 0).then(|| {
            let h = x.clone().slice([0..b, pre - 1..pre, 0..d]).reshape([b, d]);
            self.linear(h, "aux.head.w", "aux.head.b")
        });
        let h = x.slice([0..b, pre + nc..t_len, 0..d]).reshape([b * na, d]);
        Logits { cot, act: self.linear(h, "act.head.w", "act.head.b"), aux, kp }
    }

    /// The keypoint tokens of every view, `[b, views × keypoints, d]`: the stem of
    /// [`super::infer::keypoints`] on the batch's planes; and the agent view's keypoints
    /// themselves, `[b, keypoints, 2]`.
    fn keypoint_tokens(&self, batch: &Batch, device: &Device) -> (Tensor<3>, Tensor<3>) {
        use super::weights::{KP_HIDDEN, KP_KERNEL, kp_prefix, kp_stride};
        use burn::tensor::module::conv2d;
        use burn::tensor::ops::ConvOptions;
        let a = &self.config.arch;
        let (b, k) = (batch.b, a.keypoints);
        let sides = a.keypoint_sides();
        let per_sample: usize = sides.iter().map(|s| 3 * s * s).sum();
        let planes = Tensor::<2>::from_data(TensorData::new(batch.planes.clone(), [b, per_sample]), device);
        // For FiLM: which instruction slots hold words (the batch pads with id 0), `[b, instr_len,
        // 1]`, and how many per sample, `[b, 1]`.
        let words = a.film.then(|| {
            let present: Vec<f32> = batch.instr.iter().map(|&i| if i != 0 { 1.0 } else { 0.0 }).collect();
            let n_words: Vec<f32> = present.chunks_exact(a.instr_len).map(|c| c.iter().sum::<f32>().max(1.0)).collect();
            let present = Tensor::<2>::from_data(TensorData::new(present, [b, a.instr_len]), device).reshape([b, a.instr_len, 1]);
            (present, Tensor::<2>::from_data(TensorData::new(n_words, [b, 1]), device))
        });
        let mut out = Vec::new();
        let mut agent = None;
        let mut at = 0;
        for (v, &side) in sides.iter().enumerate() {
            let p = |t: &str| self.p(&format!("{}.{t}", kp_prefix(v)));
            let x = planes.clone().slice([0..b, at..at + 3 * side * side]).reshape([b, 3, side, side]);
            at += 3 * side * side;
            let s = kp_stride(side);
            let (pad1, m) = (KP_KERNEL / 2, side / s);
            let w1 = p("c1.w").reshape([KP_HIDDEN, 3, KP_KERNEL, KP_KERNEL]);
            let h = conv2d(x, w1, Some(p("c1.b").reshape([KP_HIDDEN])), ConvOptions::new([s, s], [pad1, pad1], [1, 1], 1));
            let h = self.kernels.silu(h);
            let h = if let Some((present, counts)) = &words {
                // FiLM: the mean over the instruction's words (padding slots excluded) of their rows.
                let film = p("film").select(0, ids(&batch.instr, device)).reshape([b, a.instr_len, 2 * KP_HIDDEN]);
                let film = (film * present.clone()).sum_dim(1).reshape([b, 2 * KP_HIDDEN]) / counts.clone();
                let scale = film.clone().slice([0..b, 0..KP_HIDDEN]).add_scalar(1.0).reshape([b, KP_HIDDEN, 1, 1]);
                let shift = film.slice([0..b, KP_HIDDEN..2 * KP_HIDDEN]).reshape([b, KP_HIDDEN, 1, 1]);
                h * scale + shift
            } else {
                h
            };
            let w2 = p("c2.w").reshape([k, KP_HIDDEN, 3, 3]);
            let logits = conv2d(h, w2, Some(p("c2.b").reshape([k])), ConvOptions::new([1, 1], [1, 1], [1, 1], 1));
            let probs = self.kernels.softmax_last(logits.reshape([b * k, m * m]));
            let coord = |i: usize| (2 * i + 1) as f32 / m as f32 - 1.0;
            let grid: Vec<f32> = (0..m * m).flat_map(|i| [coord(i % m), coord(i / m)]).collect();
            let grid = Tensor::<2>::from_data(TensorData::new(grid, [m * m, 2]), device);
            let xy = probs.matmul(grid).reshape([b, k, 2]);
            if v == 0 {
                agent = Some(xy.clone());
            }
            let px = xy.clone().slice([0..b, 0..k, 0..1]);
            let py = xy.slice([0..b, 0..k, 1..2]);
            out.push(px * p("wx").unsqueeze::<3>() + py * p("wy").unsqueeze::<3>() + p("pos").unsqueeze::<3>());
        }
        (Tensor::cat(out, 1), agent.expect("the agent view has keypoints"))
    }

    /// Token-level cross-entropy: the mean over CoT targets plus the mean over action tokens,
    /// plus `aux_weight` × the auxiliary head's mean squared error over its objects, plus
    /// `kp_weight` × the mean squared error of the first agent-view keypoints from the tracked
    /// objects' image positions (`Batch::kp_target`, image units: 1 is half the image). Returns
    /// (total, CoT part, action part); the parts are for logging.
    pub fn loss(&self, batch: &Batch, aux_weight: f32, kp_weight: f32, device: &Device) -> (Tensor<1>, f32, f32) {
        let logits = self.forward(batch, device);
        let na = batch.act_target.len();
        let act_t = Tensor::<2, Int>::from_data(TensorData::new(batch.act_target.clone(), [na, 1]), device);
        let act = -activation::log_softmax(logits.act, 1).gather(1, act_t).mean();
        let mut total = act.clone();
        let mut cot_part = 0.0;
        if let Some(c) = logits.cot {
            let nc = batch.cot_target.len();
            let weight_sum: f32 = batch.cot_weight.iter().sum();
            if weight_sum > 0.0 {
                let t = Tensor::<2, Int>::from_data(TensorData::new(batch.cot_target.clone(), [nc, 1]), device);
                let w = Tensor::<2>::from_data(TensorData::new(batch.cot_weight.clone(), [nc, 1]), device);
                let cl = -(activation::log_softmax(c, 1).gather(1, t) * w).sum() / weight_sum;
                cot_part = scalar(&cl);
                total = total + cl;
            }
        }
        if let Some(pred) = logits.aux.filter(|_| aux_weight > 0.0) {
            let n = batch.aux_target.len();
            let shape = [batch.b, n / batch.b.max(1)];
            let target = Tensor::<2>::from_data(TensorData::new(batch.aux_target.clone(), shape), device);
            let mask = Tensor::<2>::from_data(TensorData::new(batch.aux_mask.clone(), shape), device);
            let count = batch.aux_mask.iter().sum::<f32>().max(1.0);
            let err = (pred - target) * mask;
            total = total + (err.clone() * err).sum().mul_scalar(aux_weight / count);
        }
        if let Some(xy) = logits.kp.filter(|_| kp_weight > 0.0 && !batch.kp_target.is_empty()) {
            let n = batch.kp_target.len() / batch.b.max(1) / 2;
            let target = Tensor::<3>::from_data(TensorData::new(batch.kp_target.clone(), [batch.b, n, 2]), device);
            let mask = Tensor::<3>::from_data(TensorData::new(batch.kp_mask.clone(), [batch.b, n, 2]), device);
            let count = batch.kp_mask.iter().sum::<f32>().max(1.0);
            let err = (xy.slice([0..batch.b, 0..n, 0..2]) - target) * mask;
            total = total + (err.clone() * err).sum().mul_scalar(kp_weight / count);
        }
        let act_part = scalar(&act);
        (total, cot_part, act_part)
    }
}

/// The row blocks of [`Model::forward`]'s attention over `t_len` tokens, a prefix of `prefix` and
/// `cot` CoT slots: (first row, end row, keys seen), each block against the keys its rows may
/// attend to under every decoder's mask (the prefix the prefix, the CoT slots the prefix and the
/// CoT, the actions everything); empty blocks left out.
pub fn attention_blocks(prefix: usize, cot: usize, t_len: usize) -> Vec<(usize, usize, usize)> {
    [(0, prefix, prefix), (prefix, prefix + cot, prefix + cot), (prefix + cot, t_len, t_len)].into_iter().filter(|&(q0, q1, _)| q1 > q0).collect()
}

/// The additive attention mask of the query rows `rows` against the first `keys` keys of every
/// sample, `[b, 1, rows, keys]`: 0 where [`layout::mask`] allows, −∞ where not (an exact 0 weight, and
/// libm's `expf` returns it at once, where −1e9 took its underflow path, 5 % of a training
/// step). Panics if a row may attend a key past `keys`: the blocks of [`Model::forward`] would
/// drop it.
fn block_mask(decoder: layout::Decoder, roles: &[Vec<Role>], t_len: usize, rows: std::ops::Range<usize>, keys: usize, device: &Device) -> Tensor<4> {
    let mut mask = Vec::with_capacity(roles.len() * rows.len() * keys);
    for r in roles {
        assert_eq!(r.len(), t_len, "a sample's roles do not cover the batch's tokens");
        let allowed = layout::mask(decoder, r);
        for row in allowed.chunks_exact(t_len).skip(rows.start).take(rows.len()) {
            mask.extend(row[..keys].iter().map(|&a| if a { 0.0f32 } else { f32::NEG_INFINITY }));
            assert!(!row[keys..].contains(&true), "a query of rows {rows:?} attends a key past {keys}");
        }
    }
    Tensor::<3>::from_data(TensorData::new(mask, [roles.len(), rows.len(), keys]), device).unsqueeze_dim::<4>(1)
}

/// The value of a one-element tensor.
pub fn scalar(t: &Tensor<1>) -> f32 {
    t.clone().into_data().as_slice::<f32>().expect("f32")[0]
}

#[cfg(test)]
mod tests {
    use super::super::infer::{Cache, CotMode, Engine, Inputs, chw};
    use crate::numeric::{patchify, softmax};
    use super::super::layout::{Decoder, roles};
    use super::super::weights::tests::{test_config, test_wrist};
    use super::*;
    use crate::rng::Rng;

    /// A batch of one sample from the engine's own decision, laid out with padding.
    fn batch_of(e: &Engine, img: &[u8], instr: &[u32], proprio: &[f32; 8], cot: &[u32], bins: &[u32]) -> Batch {
        let a = &e.weights().config.arch;
        let mut instr_ids: Vec<i64> = instr.iter().map(|&i| i64::from(i)).collect();
        let pad: Vec<bool> = (0..a.prefix_len()).map(|i| i >= a.image_tokens() + instr.len() && i < a.image_tokens() + a.instr_len).collect();
        instr_ids.resize(a.instr_len, 0);
        let mut cot_ids: Vec<i64> = cot.iter().map(|&i| i64::from(i)).collect();
        cot_ids.resize(a.cot_len, 0);
        let act_in: Vec<i64> = if a.decoder.parallel_actions() {
            vec![0; bins.len()]
        } else {
            std::iter::once(a.bins as i64).chain(bins[..bins.len() - 1].iter().map(|&b| i64::from(b))).collect()
        };
        Batch {
            b: 1,
            patches: patchify(img, a.image, a.patch),
            wrist: patchify(test_wrist(), a.wrist, a.wrist_patch),
            planes: if a.keypoints > 0 { [chw(img, a.image), chw(test_wrist(), a.wrist)].concat() } else { Vec::new() },
            instr: instr_ids,
            proprio: e.normalise_proprio(proprio),
            cot_len: a.cot_len,
            cot: cot_ids,
            act_in,
            roles: vec![roles(a.prefix_len(), &pad, cot.len(), a.cot_len - cot.len(), a.action_tokens())],
            cot_target: vec![0; a.cot_len],
            cot_weight: vec![0.0; a.cot_len],
            act_target: bins.iter().map(|&b| i64::from(b)).collect(),
            aux_target: vec![0.5; 3 * a.aux],
            aux_mask: vec![1.0; 3 * a.aux],
            kp_target: Vec::new(),
            kp_mask: Vec::new(),
        }
    }

    #[test]
    fn the_burn_forward_with_padding_equals_the_engines_cached_decoding() {
        let device = Device::flex();
        for decoder in Decoder::ALL {
            let mut w = Weights::init(test_config(decoder), &mut Rng::new(11)).unwrap();
            // The FiLM tables and the biases start at zero: make them matter.
            let names: Vec<String> = w.specs().iter().map(|s| s.name.clone()).collect();
            let mut r = Rng::new(13);
            for (n, t) in names.iter().zip(&mut w.tensors) {
                if n.ends_with("film") || n.ends_with(".b") {
                    t.iter_mut().for_each(|v| *v = 0.3 * r.normal());
                }
            }
            let e = Engine::new(w.clone());
            let m = Model::from_weights(&w, &device);
            let mut r = Rng::new(12);
            let img: Vec<u8> = (0..16 * 16 * 3).map(|_| r.below(256) as u8).collect();
            let instr = super::super::tokens::Vocab::instructions().encode("open the drawer");
            let p = [0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0, 0.04];
            let x = Inputs { image: &img, wrist: test_wrist(), instr: &instr, proprio: p };
            let dec = e.decide(&x, CotMode::Full, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
            let batch = batch_of(&e, &img, &instr, &p, &dec.cot, &dec.bins);
            let logits = m.forward(&batch, &device);
            let bins = w.config.arch.bins;
            let mut probs = logits.act.into_data().as_slice::<f32>().unwrap().to_vec();
            for row in probs.chunks_exact_mut(bins) {
                softmax(row);
            }
            let worst = probs.iter().zip(&dec.probs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{decoder:?}: burn vs engine action probabilities differ by {worst}");
            if let Some(c) = logits.cot {
                // CoT logits at the CoT slots equal the engine's from one uncached pass.
                let v = w.config.cot_vocab.len();
                let c = c.into_data().as_slice::<f32>().unwrap().to_vec();
                let (mut emb, mut rl) = e.embed_prefix(&x).unwrap();
                for (i, &id) in dec.cot.iter().enumerate() {
                    emb.extend(e.embed_cot(i, id));
                    rl.push(Role::Cot(i as u16));
                }
                let hidden = e.forward(&mut Cache::default(), &emb, &rl);
                let d = w.config.arch.d_model;
                let pre = w.config.arch.image_tokens() + instr.len() + 1;
                let ec = e.cot_logits(&hidden[pre * d..]);
                let worst = ec.iter().zip(&c[..dec.cot.len() * v]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
                assert!(worst < 1e-4, "{decoder:?}: CoT logits differ by {worst}");
            }
        }
    }

    #[test]
    fn the_attention_blocks_cover_every_row_once_and_every_key_a_row_may_attend() {
        use crate::policy::layout::{Decoder, allowed, roles};
        // A prefix with a padded instruction slot, a CoT with padding, actions: every role pair.
        let (prefix, cot, cot_pad, actions) = (5, 3, 2, 4);
        let r = roles(prefix, &[false, false, false, true, false], cot, cot_pad, actions);
        let t = r.len();
        let blocks = attention_blocks(prefix, cot + cot_pad, t);
        assert_eq!(blocks.iter().map(|&(q0, q1, _)| q1 - q0).sum::<usize>(), t);
        assert!(blocks.windows(2).all(|w| w[0].1 == w[1].0) && blocks[0].0 == 0, "{blocks:?}");
        let mut dropped = 0;
        for d in Decoder::ALL {
            for &(q0, q1, keys) in &blocks {
                for q in q0..q1 {
                    for k in 0..t {
                        if k >= keys {
                            assert!(!allowed(d, r[q], r[k]), "{d:?}: row {q} may attend key {k}, past its block's {keys}");
                            dropped += 1;
                        }
                    }
                }
            }
        }
        // The prefix's rows skip the CoT and the actions, the CoT's the actions.
        let per = prefix * (cot + cot_pad + actions) + (cot + cot_pad) * actions;
        assert_eq!(dropped, Decoder::ALL.len() * per);
        assert!(attention_blocks(prefix, 0, prefix + actions).len() == 2, "no CoT block without CoT slots");
    }

    #[test]
    fn trimming_the_cot_padding_changes_no_logit() {
        let device = Device::flex();
        for decoder in [Decoder::Hybrid, Decoder::ArCot] {
            let w = Weights::init(test_config(decoder), &mut Rng::new(21)).unwrap();
            let e = Engine::new(w.clone());
            let m = Model::from_weights(&w, &device);
            let mut r = Rng::new(22);
            let img: Vec<u8> = (0..16 * 16 * 3).map(|_| r.below(256) as u8).collect();
            let instr = super::super::tokens::Vocab::instructions().encode("press the button");
            let p = [0.2, 0.1, 0.3, 0.0, 0.0, 0.0, 1.0, 0.02];
            let x = Inputs { image: &img, wrist: test_wrist(), instr: &instr, proprio: p };
            let dec = e.decide(&x, CotMode::Mask, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
            let full = batch_of(&e, &img, &instr, &p, &dec.cot, &dec.bins);
            // The same sample with its CoT slots cut to the CoT's own length (no padding slot).
            let a = &w.config.arch;
            let nc = dec.cot.len();
            let pad: Vec<bool> = (0..a.prefix_len()).map(|i| i >= a.image_tokens() + instr.len() && i < a.image_tokens() + a.instr_len).collect();
            let trimmed = Batch {
                cot_len: nc,
                cot: full.cot[..nc].to_vec(),
                cot_target: full.cot_target[..nc].to_vec(),
                cot_weight: full.cot_weight[..nc].to_vec(),
                roles: vec![roles(a.prefix_len(), &pad, nc, 0, a.action_tokens())],
                ..full.clone()
            };
            assert!(nc < a.cot_len, "the test needs padding to trim");
            let (la, lb) = (m.forward(&full, &device), m.forward(&trimmed, &device));
            let (a1, b1) = (la.act.into_data().as_slice::<f32>().unwrap().to_vec(), lb.act.into_data().as_slice::<f32>().unwrap().to_vec());
            let worst = a1.iter().zip(&b1).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{decoder:?}: action logits differ by {worst} with the padding trimmed");
            let v = w.config.cot_vocab.len();
            let (c1, c2) = (la.cot.unwrap().into_data().as_slice::<f32>().unwrap().to_vec(), lb.cot.unwrap().into_data().as_slice::<f32>().unwrap().to_vec());
            let worst = c1[..nc * v].iter().zip(&c2).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{decoder:?}: CoT logits differ by {worst} with the padding trimmed");
        }
    }

    #[test]
    fn weights_survive_the_trip_through_burn() {
        let device = Device::flex();
        let w = Weights::init(test_config(Decoder::ArCot), &mut Rng::new(2)).unwrap();
        assert_eq!(Model::from_weights(&w, &device).to_weights().unwrap(), w);
    }
}
