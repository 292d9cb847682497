//! The reasoner's state: what the renderer needs to draw the scene, the pose of every body but the
//! table (the arm's links and fingers, so the gripper's width too, and the objects), in the order
//! the dataset stores them (`dataset::stored_bodies`). A world model maps (state, action chunk) to
//! the next state, and an imagined state is drawn by [`render`], so the value reads the same kind of
//! image the policy reads, and the page can show an imagined future as a ghost of the scene.

use crate::observe::{Image, Renderer};
use crate::scene::Scene;
use crate::scene::layout::ObjectKind;
use rapier3d::prelude::{Pose, RigidBodyHandle, Rotation, Vector};

/// Object kinds, for the body classes.
pub const OBJECT_KINDS: usize = 8;

/// One body's pose: `[x, y, z, qx, qy, qz, qw]` (metres; unit quaternion).
pub type BodyPose = [f32; 7];

/// A (real or imagined) state: one pose per stored body.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct WorldState {
    /// Poses, in [`Bodies`] order.
    pub poses: Vec<BodyPose>,
}

/// Which bodies a state's poses belong to, for one scene: their handles (to draw them) and classes
/// (what a learned world model conditions on).
#[derive(Debug, Clone, PartialEq)]
pub struct Bodies {
    /// Handles, in state order.
    pub handles: Vec<RigidBodyHandle>,
    /// Per body: its rank among the bodies that are not objects (the arm's links and fingers, and
    /// any fixture part), or `arm + kind` for an object.
    pub class: Vec<usize>,
    /// The arm's bodies (the classes below `arm`).
    pub arm: usize,
    /// The index of the hand (the last link, which carries the fingers).
    pub hand: usize,
    /// The indices of the two fingers.
    pub fingers: [usize; 2],
}

impl Bodies {
    /// The stored bodies of `scene`.
    pub fn of(scene: &Scene) -> Self {
        let stored: Vec<_> = scene.named_bodies().iter().filter(|b| b.name != "table").collect();
        let arm = stored.iter().filter(|b| b.kind.is_none()).count();
        let mut rank = 0;
        let class = stored
            .iter()
            .map(|b| match b.kind {
                Some(k) => arm + kind_index(k),
                None => {
                    rank += 1;
                    rank - 1
                }
            })
            .collect();
        let find = |name: &str| stored.iter().position(|b| b.name == name).unwrap_or(0);
        let fingers = [find("finger_left"), find("finger_right")];
        let hand = stored.iter().rposition(|b| b.kind.is_none() && b.name.starts_with("link")).unwrap_or(0);
        Self { handles: stored.iter().map(|b| b.handle).collect(), class, arm, hand, fingers }
    }

    /// Classes in all (the one-hot width a world model uses).
    pub fn classes(&self) -> usize {
        self.arm + OBJECT_KINDS
    }
}

fn kind_index(k: ObjectKind) -> usize {
    match k {
        ObjectKind::Cube => 0,
        ObjectKind::Can => 1,
        ObjectKind::Bowl => 2,
        ObjectKind::Plate => 3,
        ObjectKind::Basket => 4,
        ObjectKind::Cabinet => 5,
        ObjectKind::Drawer => 6,
        ObjectKind::Button => 7,
    }
}

impl WorldState {
    /// The state of `scene` (the bodies of [`Bodies::of`]).
    pub fn of(scene: &Scene, bodies: &Bodies) -> Self {
        let poses = bodies
            .handles
            .iter()
            .map(|&h| {
                let p = scene.bodies()[h].position();
                let (t, r) = (p.translation, p.rotation);
                [t.x, t.y, t.z, r.x, r.y, r.z, r.w]
            })
            .collect();
        Self { poses }
    }

    /// Whether every coordinate is finite.
    pub fn is_finite(&self) -> bool {
        self.poses.iter().flatten().all(|v| v.is_finite())
    }
}

/// A body pose as rapier's `Pose` (the quaternion renormalised).
pub fn to_pose(p: &BodyPose) -> Pose {
    let q = Rotation::from_xyzw(p[3], p[4], p[5], p[6]);
    let q = if q.length_squared() > 1e-12 { q.normalize() } else { Rotation::IDENTITY };
    Pose::from_parts(Vector::new(p[0], p[1], p[2]), q)
}

/// Draws `state` with the geometry of `scene` (the bodies of `bodies` moved to their poses).
pub fn render(renderer: &mut Renderer, scene: &Scene, bodies: &Bodies, state: &WorldState) -> Image {
    let posed: Vec<(RigidBodyHandle, Pose)> = bodies.handles.iter().zip(&state.poses).map(|(&h, p)| (h, to_pose(p))).collect();
    renderer.render_posed(scene, &posed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::{Suite, find};

    #[test]
    fn a_state_read_from_the_scene_renders_as_the_scene_does() {
        let inst = find(Suite::Object, 0).unwrap().instance(3).unwrap();
        let mut scene = Scene::with_layout(inst.layout.clone());
        for _ in 0..5 {
            scene.step(&[0.5, 0.0, -0.3, 0.0, 0.0, 0.0, 1.0]).unwrap();
        }
        let bodies = Bodies::of(&scene);
        let state = WorldState::of(&scene, &bodies);
        assert_eq!(state.poses.len(), scene.named_bodies().len() - 1);
        let mut r = Renderer::new(64, 64);
        let direct = r.render(&scene);
        let posed = render(&mut r, &scene, &bodies, &state);
        let diff = direct.rgb.iter().zip(&posed.rgb).filter(|(a, b)| a.abs_diff(**b) > 2).count();
        assert!(diff <= 4, "{diff} pixels differ between the scene and its own state drawn");
        // Moving the arm's bodies 10 cm up changes the picture.
        let mut up = state.clone();
        for i in 0..bodies.arm {
            up.poses[i][2] += 0.1;
        }
        let moved = render(&mut r, &scene, &bodies, &up);
        let diff = direct.rgb.iter().zip(&moved.rgb).filter(|(a, b)| a.abs_diff(**b) > 2).count();
        assert!(diff > 50, "moving the arm changed only {diff} pixels");
        // Every object's body (a cabinet adds its drawer) is classed as an object.
        let objects = scene.named_bodies().iter().filter(|b| b.kind.is_some()).count();
        assert!(objects >= inst.layout.objects.len());
        assert_eq!(bodies.class.iter().filter(|&&c| c >= bodies.arm).count(), objects);
    }
}
