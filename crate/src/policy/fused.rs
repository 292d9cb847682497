//! Softmax over the last dimension and SiLU for training on burn's CPU backend (flex), each fused
//! into one pass forward and one backward, with an exponential the compiler vectorises (native
//! only).
//!
//! Under burn's autodiff both are compositions of element-wise ops: the softmax five forward
//! (max, subtract, exp, sum, divide) and their backward steps, each a pass over the attention
//! scores with its own allocation, and every exponential a scalar call to the platform's `expf`
//! (12.5 % of a training step, `perf record` on `vla-lab bench train`). Here each is a backend
//! extension ([`burn::backend::backend_extension`]) with a backward of its own: the softmax keeps
//! its output and computes `y ⊙ (g − ⟨g, y⟩)` row by row; SiLU keeps its input and recomputes the
//! sigmoid. On any other device (burn's wgpu backend) the functions fall back to burn's ops.
//!
//! [`exp`] is a Cody–Waite range reduction and Cephes' degree-6 polynomial, branch-free, so the
//! row loops vectorise; its relative error is below 3e-7 on the range it is used on (tested against
//! libm), and it returns exactly 0 below −87, so a −∞-masked score keeps an exact 0 weight. The
//! inference engine ([`super::infer`]) keeps libm's `expf`: the page's kernels and the CPU engine
//! must agree bit for bit, and training only needs the same function to within rounding.

use burn::backend::autodiff::{
    Autodiff,
    checkpoint::{base::Checkpointer, strategy::CheckpointStrategy},
    grads::Gradients,
    ops::{Backward, Ops, OpsKind},
};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::{ActivationOps, FloatTensorOps};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, DType, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{Device, Tensor, TensorData, activation};
use rayon::prelude::*;

/// The fused operations; flex has them natively, autodiff over flex with their own backward.
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// Softmax over the last dimension.
    fn softmax_last(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// SiLU, `x · σ(x)`.
    fn silu(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// Layer normalisation over the last dimension (population variance), gain `g` and bias `b`
    /// of that dimension's width (any shape with as many elements).
    fn layer_norm(x: FloatTensor<Self>, g: FloatTensor<Self>, b: FloatTensor<Self>, eps: f32) -> FloatTensor<Self>;
}

/// Rows handed to one rayon task (the scores' rows are 80–182 wide).
const ROWS_PER_TASK: usize = 64;
/// Elements handed to one rayon task by the element-wise ops.
const ELEMS_PER_TASK: usize = 16 * 1024;
/// Independent accumulators of the row reductions (vector lanes for the compiler).
const LANES: usize = 8;

/// `exp(x)` to within 3e-7 relative on [−87, 88], exactly 0 below −87 (and for −∞), NaN for NaN.
/// Branch-free, so loops over it vectorise.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5 · 2²³: adding it rounds to the nearest integer, which then sits in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    let xc = x.clamp(-87.0, 88.0);
    let t = xc * std::f32::consts::LOG2_E + ROUND;
    let n = t - ROUND;
    let k = t.to_bits() as i32 - ROUND.to_bits() as i32;
    let r = xc - n * LN2_HI - n * LN2_LO;
    let p = (((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1) * r + 0.5) * (r * r) + r + 1.0;
    let y = p * f32::from_bits(((k + 127) << 23) as u32);
    if x < -87.0 { 0.0 } else { y }
}

/// `σ(x) = 1 / (1 + e^(−x))` with [`exp`].
#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// The largest element (−∞ for an empty row), in [`LANES`] running maxima.
fn row_max(x: &[f32]) -> f32 {
    let mut m = [f32::NEG_INFINITY; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail = chunks.remainder();
    for c in chunks {
        for (m, &v) in m.iter_mut().zip(c) {
            *m = if v > *m { v } else { *m };
        }
    }
    tail.iter().chain(&m).fold(f32::NEG_INFINITY, |a, &v| if v > a { v } else { a })
}

/// `Σ a_i b_i` in [`LANES`] partial sums, then in order.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut s = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..LANES {
            s[i] += x[i] * y[i];
        }
    }
    s.iter().sum::<f32>() + tail
}

/// `Σ a_i` in [`LANES`] partial sums, then in order.
fn sum(a: &[f32]) -> f32 {
    let mut s = [0.0f32; LANES];
    let chunks = a.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for i in 0..LANES {
            s[i] += c[i];
        }
    }
    s.iter().sum::<f32>() + tail
}

/// One row's softmax into `y`.
fn softmax_row(x: &[f32], y: &mut [f32]) {
    let max = row_max(x);
    for (o, &v) in y.iter_mut().zip(x) {
        *o = exp(v - max);
    }
    let inv = 1.0 / sum(y);
    for o in y.iter_mut() {
        *o *= inv;
    }
}

/// A contiguous f32 flex tensor's elements.
fn values(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("a contiguous f32 tensor")
}

fn from_values(v: Vec<f32>, like: &FlexTensor) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(v, like.shape()))
}

fn last_dim(t: &FlexTensor) -> usize {
    *t.shape().as_slice().last().expect("a tensor of rank ≥ 1")
}

fn flex_softmax_last(x: FlexTensor) -> FlexTensor {
    let x = x.to_contiguous();
    let n = last_dim(&x);
    let input = values(&x);
    let mut out = vec![0.0f32; input.len()];
    if n > 0 {
        out.par_chunks_mut(ROWS_PER_TASK * n).zip(input.par_chunks(ROWS_PER_TASK * n)).for_each(|(o, i)| {
            for (o, i) in o.chunks_exact_mut(n).zip(i.chunks_exact(n)) {
                softmax_row(i, o);
            }
        });
    }
    from_values(out, &x)
}

/// The softmax's input gradient from its output `y` and output gradient `g`: `y ⊙ (g − ⟨g, y⟩)`
/// per row.
fn flex_softmax_last_backward(y: FlexTensor, g: FlexTensor) -> FlexTensor {
    let (y, g) = (y.to_contiguous(), g.to_contiguous());
    let n = last_dim(&y);
    let (yv, gv) = (values(&y), values(&g));
    let mut out = vec![0.0f32; yv.len()];
    if n > 0 {
        out.par_chunks_mut(ROWS_PER_TASK * n).zip(yv.par_chunks(ROWS_PER_TASK * n).zip(gv.par_chunks(ROWS_PER_TASK * n))).for_each(|(o, (y, g))| {
            for ((o, y), g) in o.chunks_exact_mut(n).zip(y.chunks_exact(n)).zip(g.chunks_exact(n)) {
                let d = dot(g, y);
                for ((o, &y), &g) in o.iter_mut().zip(y).zip(g) {
                    *o = y * (g - d);
                }
            }
        });
    }
    from_values(out, &y)
}

fn flex_silu(x: FlexTensor) -> FlexTensor {
    let x = x.to_contiguous();
    let input = values(&x);
    let mut out = vec![0.0f32; input.len()];
    out.par_chunks_mut(ELEMS_PER_TASK).zip(input.par_chunks(ELEMS_PER_TASK)).for_each(|(o, i)| {
        for (o, &v) in o.iter_mut().zip(i) {
            *o = v * sigmoid(v);
        }
    });
    from_values(out, &x)
}

/// SiLU's input gradient from its input `x` and output gradient `g`: `g · σ(x) (1 + x (1 − σ(x)))`.
fn flex_silu_backward(x: FlexTensor, g: FlexTensor) -> FlexTensor {
    let (x, g) = (x.to_contiguous(), g.to_contiguous());
    let (xv, gv) = (values(&x), values(&g));
    let mut out = vec![0.0f32; xv.len()];
    out.par_chunks_mut(ELEMS_PER_TASK).zip(xv.par_chunks(ELEMS_PER_TASK).zip(gv.par_chunks(ELEMS_PER_TASK))).for_each(|(o, (x, g))| {
        for ((o, &x), &g) in o.iter_mut().zip(x).zip(g) {
            let s = sigmoid(x);
            *o = g * s * (1.0 + x * (1.0 - s));
        }
    });
    from_values(out, &x)
}

/// One row's mean and 1 / √(variance + eps) (the population variance, as [`super::infer`]'s).
fn moments(x: &[f32], eps: f32) -> (f32, f32) {
    let n = x.len() as f32;
    let mean = sum(x) / n;
    let mut v = [0.0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().map(|&a| (a - mean) * (a - mean)).sum();
    for c in chunks {
        for i in 0..LANES {
            v[i] += (c[i] - mean) * (c[i] - mean);
        }
    }
    let var = (v.iter().sum::<f32>() + tail) / n;
    (mean, 1.0 / (var + eps).sqrt())
}

fn flex_layer_norm(x: FlexTensor, g: FlexTensor, b: FlexTensor, eps: f32) -> FlexTensor {
    let (x, g, b) = (x.to_contiguous(), g.to_contiguous(), b.to_contiguous());
    let n = last_dim(&x);
    let (input, gv, bv) = (values(&x), values(&g), values(&b));
    assert!(gv.len() == n && bv.len() == n, "layer norm: gain and bias of {} and {} for rows of {n}", gv.len(), bv.len());
    let mut out = vec![0.0f32; input.len()];
    if n > 0 {
        out.par_chunks_mut(ROWS_PER_TASK * n).zip(input.par_chunks(ROWS_PER_TASK * n)).for_each(|(o, i)| {
            for (o, x) in o.chunks_exact_mut(n).zip(i.chunks_exact(n)) {
                let (mean, rstd) = moments(x, eps);
                for (((o, &x), &g), &b) in o.iter_mut().zip(x).zip(gv).zip(bv) {
                    *o = (x - mean) * rstd * g + b;
                }
            }
        });
    }
    from_values(out, &x)
}

/// The layer norm's gradients (input, gain, bias) from its input `x`, gain `g` and output gradient
/// `dy`: with x̂ the normalised row and d = dy ⊙ g, `dx = rstd (d − mean(d) − x̂ mean(d ⊙ x̂))`,
/// `dg = Σ_rows dy ⊙ x̂`, `db = Σ_rows dy`. The sums over rows are taken per task and then in task
/// order, so they do not depend on the thread count.
fn flex_layer_norm_backward(x: FlexTensor, g: FlexTensor, dy: FlexTensor, eps: f32) -> (FlexTensor, FlexTensor, FlexTensor) {
    let (x, g, dy) = (x.to_contiguous(), g.to_contiguous(), dy.to_contiguous());
    let n = last_dim(&x);
    let (xv, gv, dyv) = (values(&x), values(&g), values(&dy));
    let mut dx = vec![0.0f32; xv.len()];
    let mut dg = vec![0.0f32; n];
    let mut db = vec![0.0f32; n];
    if n > 0 {
        let partials: Vec<(Vec<f32>, Vec<f32>)> = dx
            .par_chunks_mut(ROWS_PER_TASK * n)
            .zip(xv.par_chunks(ROWS_PER_TASK * n).zip(dyv.par_chunks(ROWS_PER_TASK * n)))
            .map(|(o, (x, dy))| {
                let (mut pg, mut pb) = (vec![0.0f32; n], vec![0.0f32; n]);
                let mut d = vec![0.0f32; n];
                let mut xhat = vec![0.0f32; n];
                for ((o, x), dy) in o.chunks_exact_mut(n).zip(x.chunks_exact(n)).zip(dy.chunks_exact(n)) {
                    let (mean, rstd) = moments(x, eps);
                    for ((((h, dd), &x), &dy), &g) in xhat.iter_mut().zip(d.iter_mut()).zip(x).zip(dy).zip(gv) {
                        *h = (x - mean) * rstd;
                        *dd = dy * g;
                    }
                    let inv_n = 1.0 / n as f32;
                    let (md, mdx) = (sum(&d) * inv_n, dot(&d, &xhat) * inv_n);
                    for (((o, &dd), &h), ((pg, pb), &dy)) in o.iter_mut().zip(&d).zip(&xhat).zip(pg.iter_mut().zip(pb.iter_mut()).zip(dy)) {
                        *o = rstd * (dd - md - h * mdx);
                        *pg += dy * h;
                        *pb += dy;
                    }
                }
                (pg, pb)
            })
            .collect();
        for (pg, pb) in &partials {
            for ((a, b), (p, q)) in dg.iter_mut().zip(db.iter_mut()).zip(pg.iter().zip(pb)) {
                *a += p;
                *b += q;
            }
        }
    }
    (from_values(dx, &x), from_values(dg, &g), from_values(db, &g))
}

impl FusedOps for Flex {
    fn softmax_last(x: FloatTensor<Self>) -> FloatTensor<Self> {
        if x.dtype() != DType::F32 {
            let rank = x.shape().num_dims();
            return Flex::softmax(x, rank - 1);
        }
        flex_softmax_last(x)
    }

    fn silu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        if x.dtype() != DType::F32 {
            return Flex::float_mul(x.clone(), Flex::sigmoid(x));
        }
        flex_silu(x)
    }

    fn layer_norm(x: FloatTensor<Self>, g: FloatTensor<Self>, b: FloatTensor<Self>, eps: f32) -> FloatTensor<Self> {
        assert!(x.dtype() == DType::F32, "the fused layer norm takes f32 tensors, not {:?}", x.dtype());
        flex_layer_norm(x, g, b, eps)
    }
}

/// The backward step of a one-input fused op: its input gradient from the tensor it kept (its
/// input or its output) and its output gradient.
#[derive(Debug)]
struct Unary(fn(FlexTensor, FlexTensor) -> FlexTensor);

impl Backward<Flex, 1> for Unary {
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [parent] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        if let Some(node) = parent {
            grads.register::<Flex>(node.id, (self.0)(ops.state, grad));
        }
    }
}

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
    fn softmax_last(x: FloatTensor<Self>) -> FloatTensor<Self> {
        // The backward keeps the output.
        match Unary(flex_softmax_last_backward).prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let y = <Flex as FusedOps>::softmax_last(x.into_primitive());
                prep.finish(y.clone(), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(<Flex as FusedOps>::softmax_last(x.into_primitive())),
        }
    }

    fn silu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        // The backward keeps the input.
        match Unary(flex_silu_backward).prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let input = x.primitive().clone();
                prep.finish(input.clone(), <Flex as FusedOps>::silu(input))
            }
            OpsKind::UnTracked(prep) => prep.finish(<Flex as FusedOps>::silu(x.into_primitive())),
        }
    }

    fn layer_norm(x: FloatTensor<Self>, g: FloatTensor<Self>, b: FloatTensor<Self>, eps: f32) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct LayerNorm;

        impl Backward<Flex, 3> for LayerNorm {
            // The input, the gain, ε.
            type State = (FlexTensor, FlexTensor, f32);

            fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
                let [px, pg, pb] = ops.parents;
                let grad = grads.consume::<Flex>(&ops.node);
                let (x, g, eps) = ops.state;
                let (dx, dg, db) = flex_layer_norm_backward(x, g, grad, eps);
                for (parent, grad) in [(px, dx), (pg, dg), (pb, db)] {
                    if let Some(node) = parent {
                        grads.register::<Flex>(node.id, grad);
                    }
                }
            }
        }

        match LayerNorm.prepare::<C>([x.node(), g.node(), b.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (xp, gp, bp) = (x.primitive().clone(), g.primitive().clone(), b.into_primitive());
                let y = <Flex as FusedOps>::layer_norm(xp.clone(), gp.clone(), bp, eps);
                prep.finish((xp, gp, eps), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(<Flex as FusedOps>::layer_norm(x.into_primitive(), g.into_primitive(), b.into_primitive(), eps)),
        }
    }
}

/// Whether `device` is burn's CPU backend (with or without autodiff), where the fused ops run.
fn on_flex(device: &Device) -> bool {
    device.clone().without_autodiff() == Device::flex()
}

/// Which implementation of softmax, SiLU and layer norm [`super::model::Model::forward`] uses:
/// the same functions either way (tested), so `vla-lab bench train` can time both in one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernels {
    /// This module's, on the CPU backend (burn's ops on any other device).
    #[default]
    Fused,
    /// burn's ops everywhere.
    Burn,
}

impl Kernels {
    fn fused_on(self, device: &Device) -> bool {
        self == Kernels::Fused && on_flex(device)
    }

    /// Softmax over the last dimension.
    pub fn softmax_last<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        if self.fused_on(&x.device()) { Tensor::from_dispatch(<Dispatch as FusedOps>::softmax_last(x.into_dispatch())) } else { activation::softmax(x, D - 1) }
    }

    /// SiLU.
    pub fn silu<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        if self.fused_on(&x.device()) { Tensor::from_dispatch(<Dispatch as FusedOps>::silu(x.into_dispatch())) } else { activation::silu(x) }
    }

    /// Layer normalisation over the last dimension (population variance) with gain `g` and bias
    /// `b`, each `[1, d]`.
    pub fn layer_norm<const D: usize>(self, x: Tensor<D>, g: Tensor<2>, b: Tensor<2>, eps: f32) -> Tensor<D> {
        if self.fused_on(&x.device()) {
            return Tensor::from_dispatch(<Dispatch as FusedOps>::layer_norm(x.into_dispatch(), g.into_dispatch(), b.into_dispatch(), eps));
        }
        let n = D - 1;
        let mean = x.clone().mean_dim(n);
        let var = x.clone().var_bias(n);
        let row = |t: Tensor<2>| {
            let mut s = [1usize; D];
            s[n] = t.dims()[1];
            t.reshape(s)
        };
        (x - mean) / var.add_scalar(eps).sqrt() * row(g) + row(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vectorisable_exp_is_within_3e_7_of_libm_and_exactly_0_below_its_range() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x <= 88.0 {
            let (got, want) = (exp(x) as f64, libm::exp(x as f64));
            worst = worst.max(((got - want) / want).abs());
            x += 0.000_73;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-87.5), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert!(exp(f32::NAN).is_nan());
    }

    /// A `[2, 3, 5]` tensor with a −∞ entry, as a masked score row has.
    fn scores(device: &Device) -> Tensor<3> {
        let mut v: Vec<f32> = (0..30).map(|i| ((i * 7919) % 23) as f32 * 0.37 - 4.0).collect();
        v[3] = f32::NEG_INFINITY;
        Tensor::<3>::from_data(TensorData::new(v, [2, 3, 5]), device)
    }

    fn close(a: Tensor<3>, b: Tensor<3>, tol: f32) {
        let (a, b) = (a.into_data().try_to_vec::<f32>().unwrap(), b.into_data().try_to_vec::<f32>().unwrap());
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() <= tol, "element {i}: {x} vs {y}");
        }
    }

    #[test]
    fn the_fused_softmax_silu_and_layer_norm_equal_burns_ops_and_their_gradients() {
        let device = Device::flex().autodiff();
        // A weight per output element, so the gradient is not the trivial one of a plain sum.
        let w = Tensor::<3>::from_data(TensorData::new((0..30).map(|i| (i as f32 * 0.31).sin()).collect::<Vec<f32>>(), [2, 3, 5]), &device);
        let grads_of = |f: &dyn Fn(Tensor<3>) -> Tensor<3>| {
            let x = scores(&device).require_grad();
            let y = f(x.clone());
            let g = (y.clone() * w.clone()).sum().backward();
            (y.detach(), x.grad(&g).expect("a gradient"))
        };
        let (y, g) = grads_of(&|x| Kernels::Fused.softmax_last(x));
        let (y_ref, g_ref) = grads_of(&|x| Kernels::Burn.softmax_last(x));
        close(y, y_ref, 1e-6);
        close(g, g_ref, 1e-6);
        let finite = |x: Tensor<3>| x.clamp_min(-20.0);
        let (y, g) = grads_of(&|x| Kernels::Fused.silu(finite(x)));
        let (y_ref, g_ref) = grads_of(&|x| Kernels::Burn.silu(finite(x)));
        close(y, y_ref, 1e-5);
        close(g, g_ref, 1e-5);
        // The layer norm against burn's ops (the composition `model` used), its three gradients.
        let gain = Tensor::<2>::from_data(TensorData::new((0..5).map(|i| 0.5 + i as f32 * 0.3).collect::<Vec<f32>>(), [1, 5]), &device);
        let bias = Tensor::<2>::from_data(TensorData::new((0..5).map(|i| i as f32 * 0.1 - 0.2).collect::<Vec<f32>>(), [1, 5]), &device);
        let ln_grads = |k: Kernels| {
            let x = finite(scores(&device)).detach().require_grad();
            let (g, b) = (gain.clone().require_grad(), bias.clone().require_grad());
            let y = k.layer_norm(x.clone(), g.clone(), b.clone(), 1e-5);
            let grads = (y.clone() * w.clone()).sum().backward();
            let flat = |t: Tensor<2>| t.reshape([1, 1, 5]);
            (y.detach(), x.grad(&grads).unwrap(), flat(g.grad(&grads).unwrap()), flat(b.grad(&grads).unwrap()))
        };
        let (y, gx, gg, gb) = ln_grads(Kernels::Fused);
        let (y_ref, gx_ref, gg_ref, gb_ref) = ln_grads(Kernels::Burn);
        close(y, y_ref, 1e-5);
        close(gx, gx_ref, 1e-4);
        close(gg, gg_ref, 1e-5);
        close(gb, gb_ref, 1e-5);
        // The masked score's weight is exactly 0.
        let y = Kernels::Fused.softmax_last(scores(&Device::flex())).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(y[3], 0.0);
    }
}
