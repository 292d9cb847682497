//! The KDE action prior of VLA-Reasoner (Section III-C, Eq. 6): a Gaussian kernel density over the
//! demonstrations' actions (each action, or action chunk flattened, one point), with a diagonal
//! bandwidth from Scott's rule, `h_d = σ_d · n^(−1/(D+4))`, times an exposed multiplier.
//! Sampling picks a point uniformly and adds kernel noise; the log-density is the log of the mean
//! kernel value (log-sum-exp for stability). The paper sets a visit-count prior `N(a) ∝ p(a)` from
//! it and expands nodes with the k nearest of N samples.
//!
//! Kernel noise is drawn per **block** ([`Kde::with_block`]): for action chunks the block is one
//! action (7 values), so one offset moves every tick of a chunk the same way (a chunk shifted
//! as a whole, not 8 independent jitters); the density stays the product kernel's.

use crate::rng::Rng;
use crate::{Error, Result};

/// A fitted Gaussian KDE.
#[derive(Debug, Clone, PartialEq)]
pub struct Kde {
    dim: usize,
    block: usize,
    points: Vec<f32>,
    sigma: Vec<f32>,
    bandwidth: Vec<f32>,
}

impl Kde {
    /// Fits `points` (`n × dim`, flattened) with Scott's bandwidth times `multiplier`.
    pub fn fit(points: Vec<f32>, dim: usize, multiplier: f32) -> Result<Self> {
        if dim == 0 || points.is_empty() || !points.len().is_multiple_of(dim) {
            return Err(Error::invalid("KDE points", points.len(), format!("need a whole, non-zero number of {dim}-D points")));
        }
        if !(multiplier.is_finite() && multiplier > 0.0) {
            return Err(Error::invalid("KDE bandwidth multiplier", multiplier, "must be a positive number"));
        }
        if points.iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid("KDE points", "NaN or infinity", "every coordinate must be finite"));
        }
        let n = points.len() / dim;
        let scott = libm::pow(n as f64, -1.0 / (dim as f64 + 4.0));
        let mut bandwidth = Vec::with_capacity(dim);
        let mut sigmas = Vec::with_capacity(dim);
        for d in 0..dim {
            let mean = (0..n).map(|i| f64::from(points[i * dim + d])).sum::<f64>() / n as f64;
            let var = (0..n).map(|i| (f64::from(points[i * dim + d]) - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64;
            // A constant dimension (the gripper in a short demo) still gets a usable width.
            let sigma = var.sqrt().max(1e-3);
            sigmas.push(sigma as f32);
            bandwidth.push((sigma * scott * f64::from(multiplier)) as f32);
        }
        Ok(Self { dim, block: dim, points, sigma: sigmas, bandwidth })
    }

    /// The same density with kernel noise drawn once per `block` values and repeated over the
    /// point's blocks (`block` = 7 for action chunks: one offset per chunk, not per tick).
    pub fn with_block(mut self, block: usize) -> Result<Self> {
        if block == 0 || !self.dim.is_multiple_of(block) {
            return Err(Error::invalid("KDE noise block", block, format!("must divide the dimension {}", self.dim)));
        }
        self.block = block;
        Ok(self)
    }

    /// Points.
    pub fn len(&self) -> usize {
        self.points.len() / self.dim
    }

    /// Whether it has no point (never: `fit` refuses that).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The data's standard deviation per dimension (the unit of standardised distances).
    pub fn sigma(&self) -> &[f32] {
        &self.sigma
    }

    /// Dimensions.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The per-dimension bandwidth.
    pub fn bandwidth(&self) -> &[f32] {
        &self.bandwidth
    }

    /// Draws one point into `out` (`dim` values).
    pub fn sample(&self, rng: &mut Rng, out: &mut [f32]) {
        let n = self.points.len() / self.dim;
        let i = rng.below(n as u64) as usize;
        let point = &self.points[i * self.dim..(i + 1) * self.dim];
        self.offset(rng, point, out);
    }

    /// `centre` plus one draw of the kernel's noise (one offset per block), into `out`: the
    /// residual expansion around the policy's proposal.
    pub fn offset(&self, rng: &mut Rng, centre: &[f32], out: &mut [f32]) {
        let z: Vec<f32> = (0..self.block).map(|_| rng.normal()).collect();
        for (d, ((o, &p), &h)) in out.iter_mut().zip(centre).zip(&self.bandwidth).enumerate() {
            *o = p + h * z[d % self.block];
        }
    }

    /// The log-density at `x`.
    pub fn log_density(&self, x: &[f32]) -> f64 {
        let n = self.points.len() / self.dim;
        let log_norm: f64 = self.bandwidth.iter().map(|&h| crate::mathx::ln64(f64::from(h) * (2.0 * std::f64::consts::PI).sqrt())).sum();
        let mut terms = Vec::with_capacity(n);
        for i in 0..n {
            let point = &self.points[i * self.dim..(i + 1) * self.dim];
            let q: f64 = x
                .iter()
                .zip(point)
                .zip(&self.bandwidth)
                .map(|((&xv, &p), &h)| {
                    let z = (f64::from(xv) - f64::from(p)) / f64::from(h);
                    z * z
                })
                .sum();
            terms.push(-0.5 * q);
        }
        let max = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = terms.iter().map(|t| crate::mathx::exp64(t - max)).sum();
        max + crate::mathx::ln64(sum / n as f64) - log_norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_blobs(n: usize, rng: &mut Rng) -> Vec<f32> {
        let mut v = Vec::new();
        for i in 0..n {
            let (cx, cy) = if i % 3 == 0 { (-1.0, 0.5) } else { (0.8, -0.2) };
            v.push(cx + 0.3 * rng.normal());
            v.push(cy + 0.2 * rng.normal());
        }
        v
    }

    #[test]
    fn the_density_integrates_to_one_on_a_grid() {
        let kde = Kde::fit(two_blobs(200, &mut Rng::new(1)), 2, 1.0).unwrap();
        let (lo, hi, steps) = (-4.0f64, 4.0f64, 200);
        let h = (hi - lo) / steps as f64;
        let mut total = 0.0;
        for i in 0..steps {
            for j in 0..steps {
                let x = [(lo + (i as f64 + 0.5) * h) as f32, (lo + (j as f64 + 0.5) * h) as f32];
                total += kde.log_density(&x).exp() * h * h;
            }
        }
        assert!((total - 1.0).abs() < 0.01, "integral {total}");
        // Denser at a blob centre than between the blobs.
        assert!(kde.log_density(&[0.8, -0.2]) > kde.log_density(&[-0.1, 1.5]) + 1.0);
    }

    #[test]
    fn samples_have_the_data_mean_and_the_data_covariance_plus_the_bandwidth() {
        let data = two_blobs(300, &mut Rng::new(2));
        let kde = Kde::fit(data.clone(), 2, 1.5).unwrap();
        let n = data.len() / 2;
        let mean = |v: &[f32], d: usize, m: usize| (0..m).map(|i| f64::from(v[i * 2 + d])).sum::<f64>() / m as f64;
        let var = |v: &[f32], d: usize, m: usize| {
            let mu = mean(v, d, m);
            (0..m).map(|i| (f64::from(v[i * 2 + d]) - mu).powi(2)).sum::<f64>() / m as f64
        };
        let mut rng = Rng::new(3);
        let m = 100_000;
        let mut s = vec![0.0f32; m * 2];
        for i in 0..m {
            kde.sample(&mut rng, &mut s[i * 2..i * 2 + 2]);
        }
        for d in 0..2 {
            let (dm, sm) = (mean(&data, d, n), mean(&s, d, m));
            assert!((dm - sm).abs() < 0.02, "dim {d}: mean {sm} vs {dm}");
            let expected = var(&data, d, n) + f64::from(kde.bandwidth()[d]).powi(2);
            let got = var(&s, d, m);
            assert!((got / expected - 1.0).abs() < 0.03, "dim {d}: variance {got} vs {expected}");
        }
        assert!(kde.bandwidth()[0] > Kde::fit(data, 2, 1.0).unwrap().bandwidth()[0], "the multiplier widens the kernel");
    }

    #[test]
    fn one_offset_per_block_moves_every_block_alike() {
        // Two 2-D "ticks" per point: with a block of 2 both ticks get the same offset.
        let mut rng = Rng::new(4);
        let pts: Vec<f32> = (0..400).map(|_| rng.normal()).collect();
        let kde = Kde::fit(pts, 4, 1.0).unwrap().with_block(2).unwrap();
        let centre = [0.1, 0.2, 0.1, 0.2];
        let mut out = [0.0f32; 4];
        for _ in 0..20 {
            kde.offset(&mut rng, &centre, &mut out);
            for d in 0..2 {
                let (a, b) = ((out[d] - centre[d]) / kde.bandwidth()[d], (out[d + 2] - centre[d + 2]) / kde.bandwidth()[d + 2]);
                assert!((a - b).abs() < 1e-4, "tick offsets {a} vs {b}");
            }
        }
        assert_eq!(kde.len(), 100);
        assert!(Kde::fit(vec![0.0; 8], 4, 1.0).unwrap().with_block(3).unwrap_err().to_string().contains("divide"));
    }

    #[test]
    fn bad_inputs_are_refused_by_name() {
        assert!(Kde::fit(vec![1.0, 2.0, 3.0], 2, 1.0).unwrap_err().to_string().contains("2-D points"));
        assert!(Kde::fit(vec![1.0, 2.0], 2, 0.0).unwrap_err().to_string().contains("multiplier"));
        assert!(Kde::fit(vec![f32::NAN, 2.0], 2, 1.0).unwrap_err().to_string().contains("finite"));
    }
}
