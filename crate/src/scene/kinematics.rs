//! Forward and inverse kinematics of the lab's arm: a Franka-Panda-like 7-joint chain described by
//! modified Denavit–Hartenberg parameters (Craig's convention, Franka's published values), so that
//! the multibody built in [`super::arm`] and the IK solved here share one description.
//!
//! IK is damped least squares (Wampler 1986; Buss 2004) on the geometric Jacobian, with a
//! null-space pull toward a comfortable posture and joint-limit clamping; all in `f32` with `libm`
//! trigonometry so it gives the same bits natively and in wasm.

// Matrix code below indexes rows and columns as the equations do.
#![allow(clippy::needless_range_loop)]

use crate::mathx::{cos, sin};
use rapier3d::prelude::{Pose, Rotation, Vector};

/// Number of revolute arm joints.
pub const N_JOINTS: usize = 7;

/// Modified DH parameters per joint: `(a_{i-1}, d_i, alpha_{i-1})`, metres and radians
/// (Franka Emika Panda datasheet).
pub const DH: [(f32, f32, f32); N_JOINTS] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -core::f32::consts::FRAC_PI_2),
    (0.0, 0.316, core::f32::consts::FRAC_PI_2),
    (0.0825, 0.0, core::f32::consts::FRAC_PI_2),
    (-0.0825, 0.384, -core::f32::consts::FRAC_PI_2),
    (0.0, 0.0, core::f32::consts::FRAC_PI_2),
    (0.088, 0.0, core::f32::consts::FRAC_PI_2),
];

/// Flange offset along joint 7's axis, metres.
pub const FLANGE: f32 = 0.107;
/// Tool centre point (midway between the finger pads) below the flange, metres.
pub const TCP_OFFSET: f32 = 0.1034;

/// Joint limits, radians (Panda datasheet).
pub const LIMITS: [[f32; 2]; N_JOINTS] = [
    [-2.8973, 2.8973],
    [-1.7628, 1.7628],
    [-2.8973, 2.8973],
    [-3.0718, -0.0698],
    [-2.8973, 2.8973],
    [-0.0175, 3.7525],
    [-2.8973, 2.8973],
];

/// How far inside each limit IK keeps its solutions, radians: the motors overshoot a little, and
/// the physical limit must never be the thing that stops the arm.
pub const LIMIT_MARGIN: f32 = 0.05;

/// A comfortable posture (elbow up, hand down) the null-space term pulls toward, radians.
pub const REST: [f32; N_JOINTS] = [0.0, -0.2, 0.0, -2.2, 0.0, 2.0, core::f32::consts::FRAC_PI_4];

/// The fixed transform from joint `i-1`'s frame to joint `i`'s frame at zero angle.
pub fn joint_offset(i: usize) -> Pose {
    let (a, d, alpha) = DH[i];
    Pose::from_rotation(Rotation::from_axis_angle(Vector::X, alpha))
        * Pose::from_translation(Vector::new(a, 0.0, d))
}

/// The hand frame in joint 7's frame: the flange offset, then −45° about z (Franka's hand mount).
pub fn hand_offset() -> Pose {
    Pose::from_translation(Vector::new(0.0, 0.0, FLANGE))
        * Pose::from_rotation(Rotation::from_axis_angle(Vector::Z, -core::f32::consts::FRAC_PI_4))
}

fn rot_z(q: f32) -> Pose {
    // libm trigonometry: glam's from_rotation_z would use std's sin/cos.
    let (s, c) = (sin(0.5 * q), cos(0.5 * q));
    Pose::from_rotation(Rotation::from_xyzw(0.0, 0.0, s, c))
}

/// Forward kinematics.
///
/// # Shapes
/// Returns the world poses of the 7 joint frames (index `i` is link `i + 1`), and the TCP pose, for
/// an arm whose base frame is `base`.
pub fn forward(base: &Pose, q: &[f32; N_JOINTS]) -> ([Pose; N_JOINTS], Pose) {
    let mut frames = [Pose::identity(); N_JOINTS];
    let mut t = *base;
    for i in 0..N_JOINTS {
        t = t * joint_offset(i) * rot_z(q[i]);
        frames[i] = t;
    }
    let tcp = t * hand_offset() * Pose::from_translation(Vector::new(0.0, 0.0, TCP_OFFSET));
    (frames, tcp)
}

/// Orientation error `target ⊖ current` as a rotation vector (axis × angle), radians.
pub fn rotation_error(target: Rotation, current: Rotation) -> Vector {
    let mut e = target * current.inverse();
    if e.w < 0.0 {
        e = -e;
    }
    let v = Vector::new(e.x, e.y, e.z);
    let s = v.length();
    if s < 1e-9 {
        return Vector::ZERO;
    }
    let angle = 2.0 * crate::mathx::atan2(s, e.w);
    v * (angle / s)
}

/// Joint limits narrowed toward [`REST`]: each bound moves to `rest + scale · (bound − rest)`, so
/// `scale` 1 is Panda's range and 0.7 keeps 70 % of it (the joint-limit robustness test of
/// DeepThinkVLA, Table 3). `scale` is clamped to [0.2, 1].
pub fn narrowed_limits(scale: f32) -> [[f32; 2]; N_JOINTS] {
    let s = scale.clamp(0.2, 1.0);
    let mut out = LIMITS;
    for j in 0..N_JOINTS {
        let r = REST[j];
        out[j] = [r + s * (LIMITS[j][0] - r), r + s * (LIMITS[j][1] - r)];
    }
    out
}

/// Settings of the damped-least-squares solver.
#[derive(Debug, Clone, Copy)]
pub struct IkConfig {
    /// Damping λ of `Jᵀ(JJᵀ + λ²I)⁻¹`: trades accuracy near singularities for bounded joint steps.
    pub damping: f32,
    /// Iterations per call; the solver warm-starts from the previous solution every tick, so a few
    /// suffice for the ≤ 1.5 cm moves of one tick.
    pub iterations: usize,
    /// Gain of the null-space pull toward [`REST`] (per iteration, dimensionless).
    pub rest_gain: f32,
    /// Weight of orientation error against position error, metres per radian: 0.1 m/rad makes a
    /// 1° error count like 1.7 mm.
    pub rot_weight: f32,
    /// Largest joint step per iteration, radians (keeps far targets from whipping the arm).
    pub max_step: f32,
    /// Joint limits the solution must respect, radians ([`LIMITS`], or narrower under the
    /// joint-limit perturbation).
    pub limits: [[f32; 2]; N_JOINTS],
}

impl Default for IkConfig {
    fn default() -> Self {
        Self { damping: 0.02, iterations: 12, rest_gain: 0.05, rot_weight: 0.1, max_step: 0.2, limits: LIMITS }
    }
}

/// Solves for joint angles that put the TCP at `target`, starting from `q0`. Returns the solution
/// (inside `cfg.limits` shrunk by [`LIMIT_MARGIN`]) and the remaining position error in metres.
pub fn solve(base: &Pose, target: &Pose, q0: &[f32; N_JOINTS], cfg: &IkConfig) -> ([f32; N_JOINTS], f32) {
    let mut q = *q0;
    for j in 0..N_JOINTS {
        q[j] = q[j].clamp(cfg.limits[j][0] + LIMIT_MARGIN, cfg.limits[j][1] - LIMIT_MARGIN);
    }
    for _ in 0..cfg.iterations {
        let (frames, tcp) = forward(base, &q);
        let ep = target.translation - tcp.translation;
        let er = rotation_error(target.rotation, tcp.rotation) * cfg.rot_weight;
        let e = [ep.x, ep.y, ep.z, er.x, er.y, er.z];
        // Geometric Jacobian, 6×7: linear rows z_i × (p_tcp − p_i), angular rows z_i (weighted).
        let mut jac = [[0.0f32; N_JOINTS]; 6];
        for (i, f) in frames.iter().enumerate() {
            let z = f.rotation * Vector::Z;
            let lin = z.cross(tcp.translation - f.translation);
            let ang = z * cfg.rot_weight;
            let col = [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z];
            for r in 0..6 {
                jac[r][i] = col[r];
            }
        }
        // A = J Jᵀ + λ² I (6×6); solve A y = e and A Y = J (for the null-space projector).
        let mut a = [[0.0f32; 6]; 6];
        for r in 0..6 {
            for c in 0..6 {
                let mut s = 0.0;
                for k in 0..N_JOINTS {
                    s += jac[r][k] * jac[c][k];
                }
                a[r][c] = s + if r == c { cfg.damping * cfg.damping } else { 0.0 };
            }
        }
        let y = solve6(a, e);
        let mut dq = [0.0f32; N_JOINTS];
        for k in 0..N_JOINTS {
            for r in 0..6 {
                dq[k] += jac[r][k] * y[r];
            }
        }
        // Null space: z = g (rest − q); dq += z − J⁺ J z.
        let mut z = [0.0f32; N_JOINTS];
        for k in 0..N_JOINTS {
            z[k] = cfg.rest_gain * (REST[k] - q[k]);
        }
        let mut jz = [0.0f32; 6];
        for r in 0..6 {
            for k in 0..N_JOINTS {
                jz[r] += jac[r][k] * z[k];
            }
        }
        let w = solve6(a, jz);
        for k in 0..N_JOINTS {
            let mut pz = z[k];
            for r in 0..6 {
                pz -= jac[r][k] * w[r];
            }
            dq[k] += pz;
        }
        let largest = dq.iter().fold(0.0f32, |m, d| m.max(d.abs()));
        let scale = if largest > cfg.max_step { cfg.max_step / largest } else { 1.0 };
        for k in 0..N_JOINTS {
            q[k] = (q[k] + dq[k] * scale).clamp(cfg.limits[k][0] + LIMIT_MARGIN, cfg.limits[k][1] - LIMIT_MARGIN);
        }
    }
    let (_, tcp) = forward(base, &q);
    (q, (target.translation - tcp.translation).length())
}

/// Gaussian elimination with partial pivoting for the 6×6 symmetric positive-definite system of
/// the DLS step (λ > 0 keeps it non-singular).
fn solve6(mut a: [[f32; 6]; 6], mut b: [f32; 6]) -> [f32; 6] {
    for col in 0..6 {
        let mut piv = col;
        for r in col + 1..6 {
            if a[r][col].abs() > a[piv][col].abs() {
                piv = r;
            }
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let d = a[col][col];
        for r in col + 1..6 {
            let f = a[r][col] / d;
            for c in col..6 {
                a[r][c] -= f * a[col][c];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0f32; 6];
    for r in (0..6).rev() {
        let mut s = b[r];
        for c in r + 1..6 {
            s -= a[r][c] * x[c];
        }
        x[r] = s / a[r][r];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solve6_inverts_a_known_system() {
        let mut a = [[0.0f32; 6]; 6];
        for i in 0..6 {
            a[i][i] = 2.0 + i as f32;
            if i > 0 {
                a[i][i - 1] = 0.5;
                a[i - 1][i] = 0.5;
            }
        }
        let x_true = [1.0, -2.0, 0.5, 3.0, -1.0, 0.25];
        let mut b = [0.0f32; 6];
        for r in 0..6 {
            for c in 0..6 {
                b[r] += a[r][c] * x_true[c];
            }
        }
        let x = solve6(a, b);
        for i in 0..6 {
            assert!((x[i] - x_true[i]).abs() < 1e-5, "x[{i}] = {} != {}", x[i], x_true[i]);
        }
    }

    #[test]
    fn ready_pose_points_the_hand_down() {
        let q = [0.0, -core::f32::consts::FRAC_PI_4, 0.0, -3.0 * core::f32::consts::FRAC_PI_4, 0.0, core::f32::consts::FRAC_PI_2, core::f32::consts::FRAC_PI_4];
        let (_, tcp) = forward(&Pose::identity(), &q);
        let down = tcp.rotation * Vector::Z;
        assert!(down.z < -0.999, "tcp z axis {down:?} should point down");
        // Franka's ready pose puts the flange at x ≈ 0.307, z ≈ 0.59 (+ 0.1034 of TCP offset down).
        assert!((tcp.translation.x - 0.307).abs() < 0.005, "{:?}", tcp.translation);
        assert!((tcp.translation.z - (0.59 - TCP_OFFSET)).abs() < 0.01, "{:?}", tcp.translation);
    }
}
