//! The objects on the table and where they start: a seeded layout (privileged state: the scene,
//! the scripted expert and the task predicates read it; the policy never does).
//!
//! Every object is a real rigid body: three cubes, a bowl and a basket (walls as compound
//! colliders), a plate, a cabinet whose drawer slides on a prismatic joint, and a spring-loaded
//! push button on a prismatic joint.

use super::Body;
use super::visual::colour_tag;
use crate::mathx::{cos, sin};
use crate::rng::Rng;
use rapier3d::prelude::*;

/// Table wood, RGB.
pub const WOOD: [u8; 3] = [150, 111, 74];
/// Arm links.
pub const ARM_GREY: [u8; 3] = [205, 205, 210];
/// The hand.
pub const HAND_WHITE: [u8; 3] = [238, 238, 238];
/// Finger pads.
pub const FINGER_GREY: [u8; 3] = [70, 70, 76];

/// What an object is (the task predicates dispatch on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    /// A 4.5 cm cube, 100 g.
    Cube,
    /// An upright can: a cylinder 8 cm tall, 4.4 cm across, 73 g.
    Can,
    /// An open bowl, walls as a compound collider.
    Bowl,
    /// A flat plate.
    Plate,
    /// An open basket, walls as a compound collider.
    Basket,
    /// The cabinet carcass (fixed).
    Cabinet,
    /// The drawer, on a prismatic joint in the cabinet.
    Drawer,
    /// The push button's cap, on a spring-loaded prismatic joint.
    Button,
}

/// One object of a layout.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ObjectSpec {
    /// Unique name, e.g. `red_cube`.
    pub name: String,
    /// What it is.
    pub kind: ObjectKind,
    /// Colour, RGB.
    pub colour: [u8; 3],
    /// Initial position of the body origin, metres (z is the body's centre height).
    pub position: [f32; 3],
    /// Initial rotation about z, radians.
    pub yaw: f32,
}

/// A full layout: the seed it came from and the objects.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Layout {
    /// The seed the layout was drawn from.
    pub seed: u64,
    /// Objects in build order.
    pub objects: Vec<ObjectSpec>,
}

/// Half side of a cube, metres.
pub const CUBE_HALF: f32 = 0.0225;
/// Half height and radius of a can, metres.
pub const CAN_HALF_HEIGHT: f32 = 0.04;
/// Radius of a can, metres.
pub const CAN_RADIUS: f32 = 0.022;
/// Movable objects are placed in this region of the table, metres: x (away from the base), y. It
/// keeps 6 cm from the cabinet's front and 4 cm from its side, so that the hand, whose palm is
/// 20 cm long, can reach every object from above without touching the cabinet.
pub const REGION: [[f32; 2]; 2] = [[0.32, 0.58], [-0.30, 0.16]];
/// Cabinet carcass centre and half extents, metres (x depth, y width, z height).
pub const CABINET_AT: [f32; 3] = [0.74, 0.32, 0.11];
const CABINET_HALF: [f32; 3] = [0.10, 0.12, 0.11];
/// Drawer travel, metres.
pub const DRAWER_TRAVEL: f32 = 0.14;
/// The drawer's body origin when closed, metres.
pub const DRAWER_CLOSED: [f32; 3] = [CABINET_AT[0] - 0.01, CABINET_AT[1], 0.075];
/// The drawer's handle: a post standing up in front of the drawer (drawer frame), metres: its
/// centre. The gripper closes on it from above, hand down, fingers across y; 7 cm in front of
/// the drawer keeps the wrist clear of the cabinet.
pub const HANDLE_AT: [f32; 3] = [-0.085 - 0.07, 0.0, 0.025];
/// Half extents of the handle post, metres.
pub const HANDLE_HALF: [f32; 3] = [0.008, 0.008, 0.04];
/// Button position, metres, and its travel (pressed when the cap is this far down).
const BUTTON_AT: [f32; 2] = [0.66, -0.32];
/// The button cap's body origin at rest, metres.
pub const BUTTON_CAP: [f32; 3] = [BUTTON_AT[0], BUTTON_AT[1], 0.035];
/// Button cap travel, metres.
pub const BUTTON_TRAVEL: f32 = 0.012;

/// One movable object for [`Layout::sample_with`]: what it is and the room it needs.
#[derive(Debug, Clone, Copy)]
pub struct Movable {
    /// Unique name, e.g. `red_cube`.
    pub name: &'static str,
    /// What it is.
    pub kind: ObjectKind,
    /// Colour, RGB.
    pub colour: [u8; 3],
    /// Footprint radius, metres; a graspable's includes room for the open gripper (8 cm across
    /// the pads) at any yaw.
    pub radius: f32,
    /// Height of the body origin above the table, metres.
    pub z: f32,
}

/// The red cube (every suite uses one).
pub const RED: [u8; 3] = [205, 40, 40];
/// The default scene's movable objects (the goal and long suites).
pub const DEFAULT_MOVABLES: [Movable; 6] = [
    Movable { name: "basket", kind: ObjectKind::Basket, colour: [128, 86, 46], radius: 0.105, z: 0.0 },
    Movable { name: "plate", kind: ObjectKind::Plate, colour: [176, 200, 226], radius: 0.075, z: 0.006 },
    Movable { name: "bowl", kind: ObjectKind::Bowl, colour: [232, 222, 192], radius: 0.07, z: 0.0 },
    Movable { name: "red_cube", kind: ObjectKind::Cube, colour: RED, radius: 0.055, z: CUBE_HALF },
    Movable { name: "green_cube", kind: ObjectKind::Cube, colour: [40, 165, 65], radius: 0.055, z: CUBE_HALF },
    Movable { name: "blue_cube", kind: ObjectKind::Cube, colour: [40, 85, 205], radius: 0.055, z: CUBE_HALF },
];

impl Layout {
    /// The default scene's layout for `seed`: three cubes, a bowl, a plate and a basket at seeded,
    /// non-overlapping positions and yaws; the cabinet and button at fixed places.
    pub fn sample(seed: u64) -> Self {
        Self::sample_with(seed, &DEFAULT_MOVABLES)
    }

    /// A layout of `movables` at seeded, non-overlapping positions and yaws in the objects' region,
    /// plus the cabinet, its drawer and the button at their fixed places. Deterministic in `seed`.
    pub fn sample_with(seed: u64, movables: &[Movable]) -> Self {
        let mut rng = Rng::new(seed).split(0x1A70);
        'attempt: loop {
            let mut placed: Vec<(f32, f32, f32)> = Vec::new();
            let mut objects = Vec::new();
            for m in movables {
                let r = m.radius;
                let mut tries = 0;
                let (x, y) = loop {
                    tries += 1;
                    if tries > 200 {
                        continue 'attempt;
                    }
                    let x = rng.range(REGION[0][0] + r * 0.5, REGION[0][1] - r * 0.5);
                    let y = rng.range(REGION[1][0] + r * 0.5, REGION[1][1] - r * 0.5);
                    if placed.iter().all(|&(px, py, pr)| crate::mathx::hypot(px - x, py - y) > pr + r + 0.015) {
                        break (x, y);
                    }
                };
                placed.push((x, y, r));
                let yaw = rng.range(-core::f32::consts::FRAC_PI_4, core::f32::consts::FRAC_PI_4);
                objects.push(ObjectSpec { name: m.name.into(), kind: m.kind, colour: m.colour, position: [x, y, m.z], yaw });
            }
            objects.push(ObjectSpec { name: "cabinet".into(), kind: ObjectKind::Cabinet, colour: [168, 170, 160], position: CABINET_AT, yaw: 0.0 });
            objects.push(ObjectSpec { name: "drawer".into(), kind: ObjectKind::Drawer, colour: [206, 192, 160], position: DRAWER_CLOSED, yaw: 0.0 });
            objects.push(ObjectSpec { name: "button".into(), kind: ObjectKind::Button, colour: [230, 110, 30], position: BUTTON_CAP, yaw: 0.0 });
            return Self { seed, objects };
        }
    }

    /// The object named `name`.
    pub fn object(&self, name: &str) -> Option<&ObjectSpec> {
        self.objects.iter().find(|o| o.name == name)
    }

    /// Inserts every object's bodies, colliders and joints, and names them.
    pub fn build(&self, bodies: &mut RigidBodySet, colliders: &mut ColliderSet, joints: &mut ImpulseJointSet, named: &mut Vec<Body>) {
        let mut cabinet = None;
        for o in &self.objects {
            let pose = Pose::from_parts(Vector::from_array(o.position), yaw_rotation(o.yaw));
            let tag = colour_tag(o.colour);
            let handle = match o.kind {
                ObjectKind::Cube => {
                    let b = bodies.insert(free_body(pose));
                    colliders.insert_with_parent(
                        ColliderBuilder::cuboid(CUBE_HALF, CUBE_HALF, CUBE_HALF).density(1100.0).friction(0.8).user_data(tag),
                        b,
                        bodies,
                    );
                    b
                }
                ObjectKind::Can => {
                    let b = bodies.insert(free_body(pose));
                    colliders.insert_with_parent(
                        ColliderBuilder::cylinder(CAN_HALF_HEIGHT, CAN_RADIUS).position(z_up()).density(600.0).friction(0.8).user_data(tag),
                        b,
                        bodies,
                    );
                    b
                }
                ObjectKind::Plate => {
                    let b = bodies.insert(free_body(pose));
                    colliders.insert_with_parent(
                        ColliderBuilder::cylinder(0.006, 0.07).position(z_up()).density(800.0).friction(0.7).user_data(tag),
                        b,
                        bodies,
                    );
                    b
                }
                ObjectKind::Bowl => {
                    let b = bodies.insert(free_body(pose));
                    let mut parts = vec![(Pose::from_translation(Vector::new(0.0, 0.0, 0.005)) * z_up(), SharedShape::cylinder(0.005, 0.045))];
                    let n = 12;
                    for i in 0..n {
                        let a = i as f32 * core::f32::consts::TAU / n as f32;
                        let p = Pose::from_parts(Vector::new(0.058 * cos(a), 0.058 * sin(a), 0.025), yaw_rotation(a));
                        parts.push((p, SharedShape::cuboid(0.005, 0.016, 0.025)));
                    }
                    colliders.insert_with_parent(ColliderBuilder::compound(parts).density(700.0).friction(0.7).user_data(tag), b, bodies);
                    b
                }
                ObjectKind::Basket => {
                    let b = bodies.insert(free_body(pose));
                    let (hx, hy, h, t) = (0.085, 0.065, 0.04, 0.005);
                    let parts = vec![
                        (Pose::translation(0.0, 0.0, t), SharedShape::cuboid(hx, hy, t)),
                        (Pose::translation(hx - t, 0.0, h), SharedShape::cuboid(t, hy, h)),
                        (Pose::translation(-hx + t, 0.0, h), SharedShape::cuboid(t, hy, h)),
                        (Pose::translation(0.0, hy - t, h), SharedShape::cuboid(hx, t, h)),
                        (Pose::translation(0.0, -hy + t, h), SharedShape::cuboid(hx, t, h)),
                    ];
                    colliders.insert_with_parent(ColliderBuilder::compound(parts).density(500.0).friction(0.7).user_data(tag), b, bodies);
                    b
                }
                ObjectKind::Cabinet => {
                    let b = bodies.insert(RigidBodyBuilder::fixed().pose(pose));
                    let [hx, hy, hz] = CABINET_HALF;
                    let t = 0.01;
                    // Open toward −x (the robot): top, bottom, back, two sides, and a shelf above the drawer.
                    let parts = vec![
                        (Pose::translation(0.0, 0.0, hz - t), SharedShape::cuboid(hx, hy, t)),
                        (Pose::translation(0.0, 0.0, -hz + t), SharedShape::cuboid(hx, hy, t)),
                        (Pose::translation(hx - t, 0.0, 0.0), SharedShape::cuboid(t, hy, hz)),
                        (Pose::translation(0.0, hy - t, 0.0), SharedShape::cuboid(hx, t, hz)),
                        (Pose::translation(0.0, -hy + t, 0.0), SharedShape::cuboid(hx, t, hz)),
                        (Pose::translation(0.0, 0.0, 0.02), SharedShape::cuboid(hx, hy, t * 0.5)),
                    ];
                    colliders.insert_with_parent(ColliderBuilder::compound(parts).friction(0.5).user_data(tag), b, bodies);
                    cabinet = Some(b);
                    b
                }
                ObjectKind::Drawer => {
                    let carcass = cabinet.expect("the cabinet should be built before its drawer");
                    let b = bodies.insert(RigidBodyBuilder::dynamic().pose(pose).can_sleep(false));
                    let (hx, hy, hz, t) = (0.085, 0.09, 0.04, 0.006);
                    let parts = vec![
                        (Pose::translation(0.0, 0.0, -hz + t), SharedShape::cuboid(hx, hy, t)),
                        (Pose::translation(-hx - 0.005, 0.0, 0.0), SharedShape::cuboid(t, hy + 0.005, hz)),
                        (Pose::translation(hx - t, 0.0, 0.0), SharedShape::cuboid(t, hy, hz * 0.8)),
                        (Pose::translation(0.0, hy - t, 0.0), SharedShape::cuboid(hx, t, hz * 0.8)),
                        (Pose::translation(0.0, -hy + t, 0.0), SharedShape::cuboid(hx, t, hz * 0.8)),
                        // The handle: a post standing up in front of the drawer on an arm, so that
                        // the hand can close on it from above clear of the cabinet.
                        (Pose::translation(HANDLE_AT[0], HANDLE_AT[1], HANDLE_AT[2]), SharedShape::cuboid(HANDLE_HALF[0], HANDLE_HALF[1], HANDLE_HALF[2])),
                        (Pose::translation(0.5 * (HANDLE_AT[0] - hx - 0.011), 0.0, 0.0), SharedShape::cuboid(0.5 * (-hx - 0.011 - HANDLE_AT[0]), 0.008, 0.008)),
                    ];
                    colliders.insert_with_parent(ColliderBuilder::compound(parts).density(400.0).friction(0.6).user_data(tag), b, bodies);
                    let anchor = pose.translation - Vector::from_array(CABINET_AT);
                    // Slides along −x (out, toward the robot) from 0 (closed) to DRAWER_TRAVEL; a
                    // velocity motor with zero target is the runners' friction.
                    let joint = PrismaticJointBuilder::new(-Vector::X)
                        .local_anchor1(anchor)
                        .local_anchor2(Vector::ZERO)
                        .limits([0.0, DRAWER_TRAVEL])
                        .motor_model(MotorModel::ForceBased)
                        .motor_velocity(0.0, 2.0)
                        .motor_max_force(3.0)
                        .contacts_enabled(false);
                    joints.insert(carcass, b, joint, true);
                    b
                }
                ObjectKind::Button => {
                    let base = bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(o.position[0], o.position[1], 0.0125)));
                    colliders.insert_with_parent(ColliderBuilder::cylinder(0.0125, 0.04).position(z_up()).user_data(colour_tag([60, 60, 66])), base, bodies);
                    named.push(Body { name: "button_base".into(), handle: base, kind: None });
                    let b = bodies.insert(RigidBodyBuilder::dynamic().pose(pose).can_sleep(false));
                    colliders.insert_with_parent(ColliderBuilder::cylinder(0.01, 0.025).position(z_up()).density(500.0).user_data(tag), b, bodies);
                    // A spring holds the cap up; pushing it down BUTTON_TRAVEL presses it.
                    let joint = PrismaticJointBuilder::new(Vector::Z)
                        .local_anchor1(Vector::new(0.0, 0.0, pose.translation.z - 0.0125))
                        .local_anchor2(Vector::ZERO)
                        .limits([-BUTTON_TRAVEL, 0.0])
                        .motor_model(MotorModel::ForceBased)
                        .motor_position(0.0, 300.0, 3.0)
                        .motor_max_force(6.0)
                        .contacts_enabled(false);
                    joints.insert(base, b, joint, true);
                    b
                }
            };
            named.push(Body { name: o.name.clone(), handle, kind: Some(o.kind) });
        }
    }
}

/// Rotation about world z.
pub fn yaw_rotation(yaw: f32) -> Rotation {
    let (s, c) = (sin(0.5 * yaw), cos(0.5 * yaw));
    Rotation::from_xyzw(0.0, 0.0, s, c)
}

/// rapier's cylinders stand along y; this turns one to stand along z.
fn z_up() -> Pose {
    let h = core::f32::consts::FRAC_1_SQRT_2;
    Pose::from_rotation(Rotation::from_xyzw(h, 0.0, 0.0, h))
}

/// A free object's body: dynamic, with continuous collision detection, so that a fast push by
/// the hand cannot tunnel it into the table or through a wall (seen with random and adversarial
/// actions: a can driven down through the table top).
fn free_body(pose: Pose) -> RigidBodyBuilder {
    RigidBodyBuilder::dynamic().pose(pose).ccd_enabled(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_seeded_and_objects_do_not_overlap() {
        let a = Layout::sample(3);
        let b = Layout::sample(3);
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        assert_ne!(format!("{a:?}"), format!("{:?}", Layout::sample(4)));
        for seed in 0..50 {
            let l = Layout::sample(seed);
            let cubes: Vec<_> = l.objects.iter().filter(|o| o.kind == ObjectKind::Cube).collect();
            assert_eq!(cubes.len(), 3);
            for (i, p) in cubes.iter().enumerate() {
                for q in &cubes[i + 1..] {
                    let d = crate::mathx::hypot(p.position[0] - q.position[0], p.position[1] - q.position[1]);
                    assert!(d > 0.08, "seed {seed}: {} and {} only {d} m apart", p.name, q.name);
                }
            }
        }
    }
}
