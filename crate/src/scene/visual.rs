//! What the scene looks like: world-space triangles built from the colliders themselves (so what is
//! drawn is what collides), shared by the policy's CPU renderer and the page's wgpu renderer.
//!
//! A collider's colour travels in its `user_data` ([`colour_tag`]); colliders without the tag are
//! not drawn.

use super::Scene;
use crate::mathx::{cos, sin};
use rapier3d::parry::shape::{Shape, TypedShape};
use rapier3d::prelude::*;

const VISIBLE: u128 = 1 << 24;

/// The `user_data` value that marks a collider visible with colour `rgb`.
pub fn colour_tag(rgb: [u8; 3]) -> u128 {
    VISIBLE | (u128::from(rgb[0]) << 16) | (u128::from(rgb[1]) << 8) | u128::from(rgb[2])
}

fn tag_colour(tag: u128) -> Option<[u8; 3]> {
    (tag & VISIBLE != 0).then_some([(tag >> 16) as u8, (tag >> 8) as u8, tag as u8])
}

/// One world-space triangle with a flat normal and a colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangle {
    /// Vertices, counter-clockwise seen from outside, metres.
    pub p: [Vector; 3],
    /// Unit outward normal.
    pub n: Vector,
    /// Colour, RGB.
    pub colour: [u8; 3],
}

/// Unit meshes, built once with `libm` trigonometry (deterministic on every target).
#[derive(Debug, Clone)]
pub struct MeshLibrary {
    /// Unit circle points for cylinders and capsules.
    ring: Vec<(f32, f32)>,
    /// Latitude rings of a unit hemisphere (z ≥ 0), from the pole down: (radius, height).
    lat: Vec<(f32, f32)>,
}

impl Default for MeshLibrary {
    fn default() -> Self {
        Self::new(16)
    }
}

impl MeshLibrary {
    /// Meshes with `segments` around each round shape.
    pub fn new(segments: usize) -> Self {
        let ring = (0..segments)
            .map(|i| {
                let a = i as f32 * core::f32::consts::TAU / segments as f32;
                (cos(a), sin(a))
            })
            .collect();
        let n_lat = 4;
        let lat = (0..=n_lat)
            .map(|i| {
                let a = i as f32 * core::f32::consts::FRAC_PI_2 / n_lat as f32;
                (sin(a), cos(a))
            })
            .collect();
        Self { ring, lat }
    }

    /// Appends the triangles of every visible collider of `scene`.
    pub fn scene_triangles(&self, scene: &Scene, out: &mut Vec<Triangle>) {
        self.posed_triangles(scene, &[], out);
    }

    /// The scene's triangles with the bodies of `posed` drawn at the given world poses instead of
    /// their own (an imagined state: the reasoner's world-model predictions); other bodies, the
    /// table among them, are drawn where they are.
    pub fn posed_triangles(&self, scene: &Scene, posed: &[(RigidBodyHandle, Pose)], out: &mut Vec<Triangle>) {
        for (_, c) in scene.colliders().iter() {
            if let Some(colour) = tag_colour(c.user_data) {
                let moved = c.parent().and_then(|h| posed.iter().find(|(b, _)| *b == h)).zip(c.position_wrt_parent());
                match moved {
                    Some(((_, body), local)) => self.shape_triangles(c.shape(), &(*body * *local), colour, out),
                    None => self.shape_triangles(c.shape(), c.position(), colour, out),
                }
            }
        }
    }

    /// Appends the triangles of one shape at world pose `pose`.
    pub fn shape_triangles(&self, shape: &dyn Shape, pose: &Pose, colour: [u8; 3], out: &mut Vec<Triangle>) {
        match shape.as_typed_shape() {
            TypedShape::Cuboid(c) => self.cuboid(pose, c.half_extents, colour, out),
            TypedShape::Cylinder(c) => self.cylinder(pose, c.half_height, c.radius, colour, out),
            TypedShape::Ball(b) => self.capsule(pose, Vector::ZERO, Vector::ZERO, b.radius, colour, out),
            TypedShape::Capsule(c) => self.capsule(pose, c.segment.a, c.segment.b, c.radius, colour, out),
            TypedShape::Compound(c) => {
                for (local, s) in c.shapes() {
                    self.shape_triangles(s.as_ref(), &(*pose * *local), colour, out);
                }
            }
            _ => {}
        }
    }

    fn cuboid(&self, pose: &Pose, h: Vector, colour: [u8; 3], out: &mut Vec<Triangle>) {
        // Each face: its normal axis and sign, and two tangent axes forming a right-handed frame.
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let mut n = Vector::ZERO;
                n[axis] = sign;
                let corner = |su: f32, sv: f32| {
                    let mut p = Vector::ZERO;
                    p[axis] = sign * h[axis];
                    p[u] = su * h[u];
                    p[v] = sv * h[v];
                    p
                };
                let (a, b, c, d) = (corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0));
                if sign > 0.0 {
                    push_quad(pose, [a, b, c, d], n, colour, out);
                } else {
                    push_quad(pose, [a, d, c, b], n, colour, out);
                }
            }
        }
    }

    fn cylinder(&self, pose: &Pose, hh: f32, r: f32, colour: [u8; 3], out: &mut Vec<Triangle>) {
        // Along local y, as rapier's cylinders are.
        let n = self.ring.len();
        for i in 0..n {
            let (c0, s0) = self.ring[i];
            let (c1, s1) = self.ring[(i + 1) % n];
            let p0 = Vector::new(r * c0, 0.0, r * s0);
            let p1 = Vector::new(r * c1, 0.0, r * s1);
            let up = Vector::new(0.0, hh, 0.0);
            let side_n = Vector::new(c0 + c1, 0.0, s0 + s1).normalize();
            push_quad(pose, [p0 - up, p0 + up, p1 + up, p1 - up], side_n, colour, out);
            push_tri(pose, [up, p1 + up, p0 + up], Vector::Y, colour, out);
            push_tri(pose, [-up, p0 - up, p1 - up], -Vector::Y, colour, out);
        }
    }

    fn capsule(&self, pose: &Pose, a: Vector, b: Vector, r: f32, colour: [u8; 3], out: &mut Vec<Triangle>) {
        // A local frame with z along the segment.
        let axis = b - a;
        let len = axis.length();
        let rot = if len > 1e-6 { Rotation::from_rotation_arc(Vector::Z, axis / len) } else { Rotation::IDENTITY };
        let frame = *pose * Pose::from_parts(a, rot);
        let n = self.ring.len();
        let ring_at = |i: usize, rad: f32, z: f32| {
            let (c, s) = self.ring[i % n];
            Vector::new(rad * c, rad * s, z)
        };
        // Cylinder body from z = 0 to z = len.
        if len > 1e-6 {
            for i in 0..n {
                let (p0, p1) = (ring_at(i, r, 0.0), ring_at(i + 1, r, 0.0));
                let (q0, q1) = (ring_at(i, r, len), ring_at(i + 1, r, len));
                let nn = (p0 + p1).with_z(0.0).normalize();
                push_quad(&frame, [p0, p1, q1, q0], nn, colour, out);
            }
        }
        // Hemispheres: top at z = len (+z), bottom at z = 0 (−z).
        for (centre, dir) in [(len, 1.0f32), (0.0, -1.0)] {
            for k in 0..self.lat.len() - 1 {
                let (r0, h0) = self.lat[k];
                let (r1, h1) = self.lat[k + 1];
                for i in 0..n {
                    let p00 = ring_at(i, r * r0, centre + dir * r * h0);
                    let p01 = ring_at(i + 1, r * r0, centre + dir * r * h0);
                    let p10 = ring_at(i, r * r1, centre + dir * r * h1);
                    let p11 = ring_at(i + 1, r * r1, centre + dir * r * h1);
                    let c = (p00 + p11) * 0.5 - Vector::new(0.0, 0.0, centre);
                    let nn = c.normalize_or_zero();
                    if dir > 0.0 {
                        push_quad(&frame, [p10, p11, p01, p00], nn, colour, out);
                    } else {
                        push_quad(&frame, [p00, p01, p11, p10], nn, colour, out);
                    }
                }
            }
        }
    }
}

fn push_tri(pose: &Pose, p: [Vector; 3], n: Vector, colour: [u8; 3], out: &mut Vec<Triangle>) {
    let w = [pose.transform_point(p[0]), pose.transform_point(p[1]), pose.transform_point(p[2])];
    out.push(Triangle { p: w, n: pose.rotation * n, colour });
}

fn push_quad(pose: &Pose, q: [Vector; 4], n: Vector, colour: [u8; 3], out: &mut Vec<Triangle>) {
    push_tri(pose, [q[0], q[1], q[2]], n, colour, out);
    push_tri(pose, [q[0], q[2], q[3]], n, colour, out);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_tags_round_trip_and_untagged_is_invisible() {
        assert_eq!(tag_colour(colour_tag([1, 2, 3])), Some([1, 2, 3]));
        assert_eq!(tag_colour(0), None);
    }

    #[test]
    fn cuboid_faces_point_outward() {
        let lib = MeshLibrary::default();
        let mut tris = Vec::new();
        lib.cuboid(&Pose::identity(), Vector::new(1.0, 2.0, 3.0), [0; 3], &mut tris);
        assert_eq!(tris.len(), 12);
        for t in &tris {
            let centroid = (t.p[0] + t.p[1] + t.p[2]) / 3.0;
            assert!(centroid.dot(t.n) > 0.0, "normal {:?} points inward at {centroid:?}", t.n);
            let winding = (t.p[1] - t.p[0]).cross(t.p[2] - t.p[0]);
            assert!(winding.dot(t.n) > 0.0, "triangle wound clockwise: {t:?}");
        }
    }
}
