//! What the policy sees (its only view of the world: no privileged poses): an agent-view RGB image
//! and a wrist-camera image from a small deterministic CPU rasteriser, and proprioception (TCP
//! pose, gripper width).
//!
//! The wrist camera rides on the hand (like the camera on a Panda's hand in LIBERO): beside the
//! palm, looking down past the fingers, so the object between the pads fills the view where the
//! agent view gives it 3–5 pixels (DeepThinkVLA's Table 1: 86.0 % without a wrist view, 97.0 %
//! with it).
//!
//! The rasteriser draws the same triangles as the page ([`crate::scene::visual`]) with flat
//! Lambert shading and a z-buffer, in `f32` with no platform maths, so the bytes are identical
//! natively and in wasm.

use crate::mathx::tan;
use crate::scene::Scene;
use crate::scene::visual::{MeshLibrary, Triangle};
use glam::{Mat4, Vec3, Vec4};

/// Default image side, pixels (the policy's input resolution).
pub const DEFAULT_SIZE: u32 = 64;
/// Wrist image side, pixels. At 32 px the wrist view resolves about 3 mm at the pads (the agent
/// view: 14 mm sideways, 22 mm in depth) and costs a quarter of the agent view's pixels.
pub const WRIST_SIZE: u32 = 32;

/// A pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Eye position, metres.
    pub eye: Vec3,
    /// Point looked at, metres.
    pub target: Vec3,
    /// Vertical field of view, radians.
    pub fov_y: f32,
    /// Which way is up in the image (any vector not parallel to the view direction).
    pub up: Vec3,
    /// Near clipping distance, metres.
    pub near: f32,
}

/// Where the wrist camera sits in the TCP frame (x across the palm, y along the finger axis, z the
/// approach direction, pointing down for a hand held straight down), metres: 7 cm to the side,
/// clear of the palm (its half width is 3 cm; at 4.5 cm the palm's side filled half the view),
/// 4 cm above the TCP, so both finger pads are in view.
pub const WRIST_EYE: [f32; 3] = [0.07, 0.0, -0.04];
/// The point the wrist camera looks at, TCP frame: 5 cm beyond the TCP, past the fingertips.
pub const WRIST_TARGET: [f32; 3] = [0.0, 0.0, 0.05];

impl Camera {
    /// LIBERO-style agent view: in front of the table, looking back at the robot and the objects.
    pub fn agent_view() -> Self {
        Self { eye: Vec3::new(1.2, 0.0, 0.62), target: Vec3::new(0.42, 0.0, 0.04), fov_y: 50f32.to_radians(), up: Vec3::Z, near: 0.05 }
    }

    /// The wrist camera for the TCP pose `tcp` ([`WRIST_EYE`], [`WRIST_TARGET`]; 75° field of
    /// view, so both pads and a 4.5 cm cube between them are in view; the image's up is the
    /// TCP frame's +x, the side the camera is on).
    pub fn wrist(tcp: &rapier3d::prelude::Pose) -> Self {
        let at = |p: [f32; 3]| {
            let v = tcp.translation + tcp.rotation * rapier3d::prelude::Vector::new(p[0], p[1], p[2]);
            Vec3::new(v.x, v.y, v.z)
        };
        let x = tcp.rotation * rapier3d::prelude::Vector::X;
        Self { eye: at(WRIST_EYE), target: at(WRIST_TARGET), fov_y: 75f32.to_radians(), up: Vec3::new(x.x, x.y, x.z), near: 0.01 }
    }

    /// An orbit or overview camera: world z up, near 5 cm.
    pub fn looking(eye: Vec3, target: Vec3, fov_y: f32) -> Self {
        Self { eye, target, fov_y, up: Vec3::Z, near: 0.05 }
    }

    /// World → clip transform for an image of aspect `aspect` (width / height).
    pub fn view_proj(&self, aspect: f32) -> Mat4 {
        // Right-handed look-at: camera looks down its −z, `up` up.
        let f = (self.target - self.eye).normalize();
        let s = f.cross(self.up).normalize();
        let u = s.cross(f);
        let view = Mat4::from_cols(
            Vec4::new(s.x, u.x, -f.x, 0.0),
            Vec4::new(s.y, u.y, -f.y, 0.0),
            Vec4::new(s.z, u.z, -f.z, 0.0),
            Vec4::new(-s.dot(self.eye), -u.dot(self.eye), f.dot(self.eye), 1.0),
        );
        let f = 1.0 / tan(0.5 * self.fov_y);
        let (near, far) = (self.near, 10.0);
        // Right-handed perspective with depth in [0, 1] (wgpu's convention), written out so that
        // no platform `tan` is involved.
        let proj = Mat4::from_cols(
            Vec4::new(f / aspect, 0.0, 0.0, 0.0),
            Vec4::new(0.0, f, 0.0, 0.0),
            Vec4::new(0.0, 0.0, far / (near - far), -1.0),
            Vec4::new(0.0, 0.0, near * far / (near - far), 0.0),
        );
        proj * view
    }

    /// Where the world point `p` falls in an image of aspect `aspect`: (x, y) in (−1, 1) from
    /// left to right and top to bottom (the convention of the policy's keypoints); `None` behind
    /// the camera.
    pub fn image_xy(&self, p: Vec3, aspect: f32) -> Option<[f32; 2]> {
        let c = self.view_proj(aspect) * p.extend(1.0);
        (c.w > 0.0).then(|| [c.x / c.w, -c.y / c.w])
    }
}

/// Direction toward the key light (unit), and the ambient share of the shading.
pub const LIGHT_DIR: Vec3 = Vec3::new(0.3464, 0.2, 0.9165);
/// Ambient share of the shading.
pub const AMBIENT: f32 = 0.38;
/// Background colour, RGB.
pub const BACKGROUND: [u8; 3] = [196, 210, 224];

/// An RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width × height × 3` bytes.
    pub rgb: Vec<u8>,
}

impl Image {
    /// The same pixels with an opaque alpha channel, for a canvas `ImageData`.
    pub fn to_rgba(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.rgb.len() / 3 * 4);
        for px in self.rgb.chunks_exact(3) {
            out.extend_from_slice(&[px[0], px[1], px[2], 255]);
        }
        out
    }
}

/// The flat-shaded colour of a triangle, shared by both renderers.
pub fn shade(t: &Triangle) -> [f32; 3] {
    let n = Vec3::new(t.n.x, t.n.y, t.n.z);
    let k = AMBIENT + (1.0 - AMBIENT) * n.dot(LIGHT_DIR).abs();
    [f32::from(t.colour[0]) * k, f32::from(t.colour[1]) * k, f32::from(t.colour[2]) * k]
}

/// The CPU rasteriser, with its scratch buffers kept between frames.
#[derive(Debug, Clone)]
pub struct Renderer {
    width: u32,
    height: u32,
    camera: Camera,
    /// Whether the camera rides on the hand ([`Camera::wrist`], re-placed every frame).
    on_wrist: bool,
    meshes: MeshLibrary,
    tris: Vec<Triangle>,
    depth: Vec<f32>,
}

impl Renderer {
    /// A `width × height` agent-view renderer.
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, camera: Camera::agent_view(), on_wrist: false, meshes: MeshLibrary::new(12), tris: Vec::new(), depth: Vec::new() }
    }

    /// A `size × size` wrist-camera renderer: the camera follows the measured TCP pose (the
    /// robot's own kinematics, as a camera bolted to the hand would).
    pub fn wrist(size: u32) -> Self {
        Self { on_wrist: true, ..Self::new(size, size) }
    }

    /// The camera, to move it (camera-shift perturbations).
    pub fn camera_mut(&mut self) -> &mut Camera {
        &mut self.camera
    }

    /// Renders `scene`.
    pub fn render(&mut self, scene: &Scene) -> Image {
        self.render_posed(scene, &[])
    }

    /// Renders `scene` with the bodies of `posed` at the given poses (see
    /// [`crate::scene::visual::MeshLibrary::posed_triangles`]): how the reasoner sees an imagined state.
    pub fn render_posed(&mut self, scene: &Scene, posed: &[(rapier3d::prelude::RigidBodyHandle, rapier3d::prelude::Pose)]) -> Image {
        if self.on_wrist {
            self.camera = Camera::wrist(&scene.tcp_pose());
        }
        self.tris.clear();
        self.meshes.posed_triangles(scene, posed, &mut self.tris);
        let (w, h) = (self.width as usize, self.height as usize);
        let mut rgb = Vec::with_capacity(w * h * 3);
        for _ in 0..w * h {
            rgb.extend_from_slice(&BACKGROUND);
        }
        self.depth.clear();
        self.depth.resize(w * h, f32::INFINITY);
        let vp = self.camera.view_proj(w as f32 / h as f32);
        for t in &self.tris {
            let clip = t.p.map(|p| vp * Vec4::new(p.x, p.y, p.z, 1.0));
            let c = shade(t).map(|v| v.round().clamp(0.0, 255.0) as u8);
            for poly in clip_near(&clip).windows_fan() {
                raster(&poly, w, h, c, &mut rgb, &mut self.depth);
            }
        }
        Image { width: self.width, height: self.height, rgb }
    }
}

/// A convex polygon (≤ 4 vertices after clipping a triangle against one plane).
struct Poly {
    v: [Vec4; 4],
    n: usize,
}

impl Poly {
    /// The polygon as a fan of triangles.
    fn windows_fan(&self) -> impl Iterator<Item = [Vec4; 3]> + '_ {
        (1..self.n.saturating_sub(1)).map(|i| [self.v[0], self.v[i], self.v[i + 1]])
    }
}

/// Clips a clip-space triangle against the near plane `z ≥ 0` (wgpu depth convention).
fn clip_near(tri: &[Vec4; 3]) -> Poly {
    let mut out = Poly { v: [Vec4::ZERO; 4], n: 0 };
    for i in 0..3 {
        let (a, b) = (tri[i], tri[(i + 1) % 3]);
        let (da, db) = (a.z, b.z);
        if da >= 0.0 {
            out.v[out.n] = a;
            out.n += 1;
        }
        if (da >= 0.0) != (db >= 0.0) {
            let t = da / (da - db);
            out.v[out.n] = a + (b - a) * t;
            out.n += 1;
        }
    }
    out
}

/// Fills one clip-space triangle into `rgb` with depth test (depth = z/w, smaller is nearer).
fn raster(tri: &[Vec4; 3], w: usize, h: usize, c: [u8; 3], rgb: &mut [u8], depth: &mut [f32]) {
    let mut sx = [0.0f32; 3];
    let mut sy = [0.0f32; 3];
    let mut sz = [0.0f32; 3];
    for i in 0..3 {
        let v = tri[i];
        if v.w <= 1e-6 {
            return;
        }
        sx[i] = (v.x / v.w * 0.5 + 0.5) * w as f32;
        sy[i] = (0.5 - v.y / v.w * 0.5) * h as f32;
        sz[i] = v.z / v.w;
    }
    let area = (sx[1] - sx[0]) * (sy[2] - sy[0]) - (sx[2] - sx[0]) * (sy[1] - sy[0]);
    if area.abs() < 1e-12 {
        return;
    }
    let x0 = sx.iter().fold(f32::INFINITY, |m, &v| m.min(v)).floor().max(0.0) as usize;
    let x1 = (sx.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v)).ceil() as i64).clamp(0, w as i64) as usize;
    let y0 = sy.iter().fold(f32::INFINITY, |m, &v| m.min(v)).floor().max(0.0) as usize;
    let y1 = (sy.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v)).ceil() as i64).clamp(0, h as i64) as usize;
    let inv = 1.0 / area;
    for y in y0..y1 {
        let py = y as f32 + 0.5;
        for x in x0..x1 {
            let px = x as f32 + 0.5;
            let w0 = ((sx[1] - px) * (sy[2] - py) - (sx[2] - px) * (sy[1] - py)) * inv;
            let w1 = ((sx[2] - px) * (sy[0] - py) - (sx[0] - px) * (sy[2] - py)) * inv;
            let w2 = 1.0 - w0 - w1;
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            let z = w0 * sz[0] + w1 * sz[1] + w2 * sz[2];
            let i = y * w + x;
            if z < depth[i] && z >= 0.0 {
                depth[i] = z;
                rgb[i * 3..i * 3 + 3].copy_from_slice(&c);
            }
        }
    }
}

/// The robot's own state, measured (joint encoders through forward kinematics), not privileged.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Proprio {
    /// TCP position, metres.
    pub ee_pos: [f32; 3],
    /// TCP orientation, quaternion `[x, y, z, w]`.
    pub ee_quat: [f32; 4],
    /// Distance between the finger pads, metres.
    pub gripper_width: f32,
}

impl Proprio {
    /// `[x, y, z, qx, qy, qz, qw, gripper_width]`: the order the dataset stores and the policy reads.
    pub fn to_array(&self) -> [f32; 8] {
        let mut a = [0.0; 8];
        a[..3].copy_from_slice(&self.ee_pos);
        a[3..7].copy_from_slice(&self.ee_quat);
        a[7] = self.gripper_width;
        a
    }

    /// Reads the proprioception of `scene`.
    pub fn of(scene: &Scene) -> Self {
        let tcp = scene.tcp_pose();
        let f = scene.finger_positions();
        let r = tcp.rotation;
        Self { ee_pos: tcp.translation.to_array(), ee_quat: [r.x, r.y, r.z, r.w], gripper_width: f[0] + f[1] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_objects_image_position_is_where_it_is_drawn() {
        // Each movable object of object-suite scenes: the pixel at its projected centre changes
        // when the object is taken out of the layout (so x runs left to right, y top to bottom).
        // A cube behind the basket's wall is hidden there, so most, not all, must change; a
        // flipped or shifted projection lands on the table and changes almost none.
        let render = |l: &crate::scene::layout::Layout| Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE).render(&crate::scene::Scene::with_layout(l.clone()));
        let movable = |o: &crate::scene::layout::ObjectSpec| matches!(o.kind, crate::scene::layout::ObjectKind::Cube | crate::scene::layout::ObjectKind::Can);
        let (mut seen, mut all) = (0, 0);
        for init in 0..4 {
            let layout = crate::tasks::find(crate::tasks::Suite::Object, 0).unwrap().instance(init).unwrap().layout;
            let full = render(&layout);
            for (i, o) in layout.objects.iter().enumerate().filter(|(_, o)| movable(o)) {
                let [x, y] = Camera::agent_view().image_xy(Vec3::from(o.position), 1.0).unwrap();
                let side = DEFAULT_SIZE as f32;
                let (col, row) = (((x + 1.0) * side / 2.0) as usize, ((y + 1.0) * side / 2.0) as usize);
                let mut without = layout.clone();
                without.objects.remove(i);
                let px = |img: &Image| img.rgb[(row * DEFAULT_SIZE as usize + col) * 3..][..3].to_vec();
                seen += usize::from(px(&full) != px(&render(&without)));
                all += 1;
            }
        }
        assert_eq!(all, 20, "five small objects in each of four scenes");
        assert!(seen >= 17, "only {seen} of {all} objects are drawn at their projected centre");
    }

    #[test]
    fn clipping_keeps_front_triangles_and_drops_back_ones() {
        let front = [Vec4::new(0.0, 0.0, 0.5, 1.0), Vec4::new(1.0, 0.0, 0.5, 1.0), Vec4::new(0.0, 1.0, 0.5, 1.0)];
        assert_eq!(clip_near(&front).n, 3);
        let back = front.map(|v| Vec4::new(v.x, v.y, -0.5, 1.0));
        assert_eq!(clip_near(&back).n, 0);
        let straddle = [front[0], front[1], back[2]];
        assert_eq!(clip_near(&straddle).n, 4);
    }
}
