//! The arm as a rapier multibody (reduced coordinates, so joints never drift apart): a fixed base,
//! seven revolute links with motors and Panda limits, a hand, and two prismatic fingers; plus the
//! [`Controller`] that turns 7-D actions into joint and finger targets.
//!
//! The arm's links have gravity scale 0: perfect gravity compensation, as a torque-controlled Panda
//! has. Objects feel gravity as usual, so a held object's weight loads the fingers' friction.

use super::kinematics::{self, IkConfig, N_JOINTS};
use super::layout::{ARM_GREY, FINGER_GREY, HAND_WHITE};
use super::visual::colour_tag;
use super::{ACTION_DIM, Body};
use crate::mathx::{cos, sin};
use rapier3d::prelude::*;

/// Full-scale translation per tick, metres (0.3 m/s at 20 Hz).
pub const LIN_STEP: f32 = 0.015;
/// Full-scale rotation per tick, radians (1.6 rad/s at 20 Hz).
pub const ROT_STEP: f32 = 0.08;
/// Half length of the palm along the finger axis, metres.
pub const PALM_HALF_LENGTH: f32 = 0.08;
/// Widest finger opening from the centre, metres (gripper width 8 cm, Panda's).
pub const FINGER_MAX: f32 = 0.04;
/// How far the commanded TCP may run ahead of the measured one, metres: when the arm is blocked
/// (pressing the table, a drawer at its end stop) the command does not wind up.
pub const MAX_LEAD: f32 = 0.03;
/// Reachable box for the commanded TCP, metres (x, y, z in the base frame). The lowest TCP height
/// keeps the pads of an upright hand (they reach 2.2 cm below the TCP) 3 mm above the table.
pub const WORKSPACE: [[f32; 2]; 3] = [[0.2, 0.8], [-0.45, 0.45], [0.025, 0.6]];

/// Joint motor: acceleration-based spring (ω = 80 rad/s), critically damped (2ω); tracks a tick's
/// target within about 12 ms, so the TCP lags a full-speed command by about 5 mm.
const JOINT_STIFFNESS: f32 = 6400.0;
const JOINT_DAMPING: f32 = 160.0;
/// Joint torque limits, N·m (Franka Panda datasheet): a blocked arm presses with the force a real
/// one could, not with whatever the solver would need to win.
const JOINT_MAX_TORQUE: [f32; N_JOINTS] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];
/// Finger motor: force-based spring, N/m and N·s/m, capped at `FINGER_MAX_FORCE` newtons per
/// finger (Franka's hand: 70 N continuous for both). 14 N a side holds a 100 g cube with a safety
/// factor of 30 at μ = 1.2, and sinks into rapier's soft contacts little enough that the cube is
/// not squeezed out (see `SUBSTEPS`; measured: 20 N lets it creep out, 10 N lets it slip 1.2 cm
/// in 2 s).
const FINGER_STIFFNESS: f32 = 1000.0;
const FINGER_DAMPING: f32 = 12.0;
const FINGER_MAX_FORCE: f32 = 14.0;
/// Joint speed limits, rad/s (Franka Panda datasheet).
const JOINT_SPEED: [f32; N_JOINTS] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// Reflected rotor inertia of the shoulder and elbow joints, kg·m² (wrist joints: 40 % of it).
const ARMATURE: f32 = 0.3;
/// Friction coefficient of the finger pads (rubber on plastic).
const FINGER_FRICTION: f32 = 1.2;

/// The start configuration: hand down, 45 cm in front of the base, 30 cm above the table.
pub fn start_tcp() -> Pose {
    Pose::from_parts(Vector::new(0.45, 0.0, 0.30), hand_down(0.0))
}

/// The TCP orientation pointing the hand straight down, rotated `yaw` radians about world z
/// (yaw 0: fingers open along world y).
pub fn hand_down(yaw: f32) -> Rotation {
    // Hand z (approach) → world −z, hand y (finger axis) → world y at yaw 0: a half-turn about x.
    let flip = Rotation::from_xyzw(1.0, 0.0, 0.0, 0.0);
    let (s, c) = (sin(0.5 * yaw), cos(0.5 * yaw));
    Rotation::from_xyzw(0.0, 0.0, s, c) * flip
}

/// The arm's bodies and joints.
#[derive(Debug, Clone)]
pub struct Arm {
    /// The base frame (fixed on the table).
    pub base: Pose,
    /// Link bodies 1–7.
    pub links: [RigidBodyHandle; N_JOINTS],
    /// Left and right finger bodies.
    pub fingers: [RigidBodyHandle; 2],
    /// Joint angles of the start configuration (IK of [`start_tcp`]), radians.
    pub start_q: [f32; N_JOINTS],
    /// The joint limits this arm was built with, radians.
    pub limits: [[f32; 2]; N_JOINTS],
    joints: [MultibodyJointHandle; N_JOINTS],
    finger_joints: [MultibodyJointHandle; 2],
}

impl Arm {
    /// Builds the multibody in the start configuration and names its bodies.
    pub fn build(
        bodies: &mut RigidBodySet,
        colliders: &mut ColliderSet,
        joints: &mut MultibodyJointSet,
        named: &mut Vec<Body>,
        limits: [[f32; 2]; N_JOINTS],
    ) -> Self {
        let base = Pose::identity();
        let (q0, err) = kinematics::solve(&base, &start_tcp(), &kinematics::REST, &IkConfig { iterations: 200, limits, ..IkConfig::default() });
        debug_assert!(err < 1e-3 || limits != kinematics::LIMITS, "the start pose should be reachable (err {err})");
        let (frames, _) = kinematics::forward(&base, &[0.0; N_JOINTS]);

        let grey = colour_tag(ARM_GREY);
        let base_body = bodies.insert(RigidBodyBuilder::fixed().pose(base));
        colliders.insert_with_parent(
            ColliderBuilder::capsule_z(0.13, 0.07).translation(Vector::new(0.0, 0.0, 0.2)).user_data(grey),
            base_body,
            bodies,
        );
        named.push(Body { name: "link0".into(), handle: base_body, kind: None });

        let mut links = [base_body; N_JOINTS];
        let mut handles = Vec::with_capacity(N_JOINTS);
        let mut parent = base_body;
        // Link radii, metres: shoulder and upper arm thick, wrist thin (Panda's proportions).
        let radius = [0.06, 0.06, 0.055, 0.055, 0.05, 0.045, 0.04];
        for i in 0..N_JOINTS {
            let body = bodies.insert(link_body(frames[i]));
            // The link's shape: a capsule from its joint to the next joint's origin.
            let next = if i + 1 < N_JOINTS { kinematics::joint_offset(i + 1).translation } else { Vector::new(0.0, 0.0, kinematics::FLANGE) };
            let shape = if next.length() < 1e-3 {
                ColliderBuilder::ball(radius[i])
            } else {
                ColliderBuilder::capsule_from_endpoints(Vector::ZERO, next, radius[i])
            };
            colliders.insert_with_parent(shape.density(400.0).user_data(grey), body, bodies);
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(kinematics::joint_offset(i) * x_to_z())
                .local_frame2(x_to_z())
                .limits(JointAxis::AngX, limits[i])
                .motor_position(JointAxis::AngX, 0.0, JOINT_STIFFNESS, JOINT_DAMPING)
                .motor_max_force(JointAxis::AngX, JOINT_MAX_TORQUE[i])
                .build();
            let h = joints.insert(parent, body, joint, true).expect("each link should join the chain once");
            handles.push(h);
            links[i] = body;
            named.push(Body { name: format!("link{}", i + 1), handle: body, kind: None });
            parent = body;
        }

        // The hand: a palm on link 7, in the hand frame: 16 cm along the finger axis (room for the
        // fingers' 8 cm stroke and their pads), 6 cm across, 5 cm tall.
        let hand = kinematics::hand_offset();
        let l7 = links[N_JOINTS - 1];
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(0.03, PALM_HALF_LENGTH, 0.025)
                .position(hand * Pose::from_translation(Vector::new(0.0, 0.0, 0.045)))
                .density(400.0)
                .user_data(colour_tag(HAND_WHITE)),
            l7,
            bodies,
        );

        // Fingers: prismatic along the hand's ±y; body x points outward, so each pad's inner face
        // sits at the joint coordinate and the gripper width is the sum of the two coordinates.
        let mut fingers = [l7; 2];
        let mut finger_joints = Vec::with_capacity(2);
        for (side, yaw) in [(0usize, core::f32::consts::FRAC_PI_2), (1, -core::f32::consts::FRAC_PI_2)] {
            let frame = hand * Pose::from_rotation(Rotation::from_axis_angle(Vector::Z, yaw));
            let world = frames[N_JOINTS - 1] * frame;
            let body = bodies.insert(link_body(world));
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(0.006, 0.01, 0.0277)
                    .translation(Vector::new(0.006, 0.0, 0.0977))
                    .density(5000.0)
                    .friction(FINGER_FRICTION)
                    .friction_combine_rule(CoefficientCombineRule::Max)
                    .user_data(colour_tag(FINGER_GREY)),
                body,
                bodies,
            );
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_PRISMATIC_AXES)
                .local_frame1(frame)
                .local_frame2(Pose::identity())
                .limits(JointAxis::LinX, [0.0, FINGER_MAX])
                .motor_model(JointAxis::LinX, MotorModel::ForceBased)
                .motor_position(JointAxis::LinX, FINGER_MAX, FINGER_STIFFNESS, FINGER_DAMPING)
                .motor_max_force(JointAxis::LinX, FINGER_MAX_FORCE)
                .build();
            finger_joints.push(joints.insert(l7, body, joint, true).expect("each finger should join the hand once"));
            fingers[side] = body;
            named.push(Body { name: if side == 0 { "finger_left" } else { "finger_right" }.into(), handle: body, kind: None });
        }

        let arm = Self {
            start_q: q0,
            limits,
            joints: handles.try_into().expect("seven joints"),
            base,
            links,
            fingers,
            finger_joints: finger_joints.try_into().expect("two fingers"),
        };
        // Put the multibody in the start configuration (construction, before the first step).
        for (i, h) in arm.joints.iter().enumerate() {
            let (mb, link) = joints.get_mut(*h).expect("arm joint should exist");
            mb.link_mut(link).expect("arm link should exist").joint.apply_displacement(&[q0[i]]);
        }
        for h in arm.finger_joints {
            let (mb, link) = joints.get_mut(h).expect("finger joint should exist");
            mb.link_mut(link).expect("finger link should exist").joint.apply_displacement(&[FINGER_MAX]);
        }
        let (mb, _) = joints.get_mut(arm.joints[0]).expect("arm joint should exist");
        // rapier enables contacts between a multibody's own links by default; ours overlap at the
        // joints (as a real arm's housings nest), so they must not push each other apart.
        mb.set_self_contacts_enabled(false);
        // Armature: the motors' rotor inertia reflected through the gearboxes (a real Panda's is
        // ~0.1–0.3 kg·m²). Besides being real, it makes the nearly parallel axes of joints 1 and 3
        // far less coupled in the mass matrix, which the constraint solver needs to track them
        // without a slow wobble (measured: 2 Hz, ±2 cm at the TCP without it).
        // Dofs 0–6 are joints 1–7 (inserted first, the fixed root has none).
        for dof in 0..N_JOINTS {
            mb.armature_mut()[dof] = if dof < 4 { ARMATURE } else { 0.4 * ARMATURE };
        }
        mb.forward_kinematics(bodies, true);
        mb.update_rigid_bodies(bodies, true);
        arm
    }

    /// Measured joint angles, radians.
    pub fn joint_positions(&self, joints: &MultibodyJointSet) -> [f32; N_JOINTS] {
        let mut q = [0.0; N_JOINTS];
        for (i, h) in self.joints.iter().enumerate() {
            let (mb, link) = joints.get(*h).expect("arm joint should exist");
            q[i] = mb.link(link).expect("arm link should exist").joint.coords()[3];
        }
        q
    }

    /// Measured finger openings from the centre, metres.
    pub fn finger_positions(&self, joints: &MultibodyJointSet) -> [f32; 2] {
        let mut p = [0.0; 2];
        for (i, h) in self.finger_joints.iter().enumerate() {
            let (mb, link) = joints.get(*h).expect("finger joint should exist");
            p[i] = mb.link(link).expect("finger link should exist").joint.coords()[0];
        }
        p
    }

    /// Hands the controller's joint and finger targets to the motors.
    pub fn apply_targets(&self, joints: &mut MultibodyJointSet, c: &Controller) {
        for (i, h) in self.joints.iter().enumerate() {
            let (mb, link) = joints.get_mut(*h).expect("arm joint should exist");
            let data = &mut mb.link_mut(link).expect("arm link should exist").joint.data;
            data.set_motor_position(JointAxis::AngX, c.q_target[i], JOINT_STIFFNESS, JOINT_DAMPING);
        }
        let finger = if c.closed { 0.0 } else { FINGER_MAX };
        for h in self.finger_joints {
            let (mb, link) = joints.get_mut(h).expect("finger joint should exist");
            let data = &mut mb.link_mut(link).expect("finger link should exist").joint.data;
            data.set_motor_position(JointAxis::LinX, finger, FINGER_STIFFNESS, FINGER_DAMPING);
        }
    }
}

fn link_body(pose: Pose) -> RigidBodyBuilder {
    RigidBodyBuilder::dynamic().pose(pose).gravity_scale(0.0).can_sleep(false)
}

/// Rotation taking x to z: rapier's revolute joints turn about their frame's x axis, DH joints
/// about z.
fn x_to_z() -> Pose {
    Pose::from_rotation(Rotation::from_axis_angle(Vector::Y, -core::f32::consts::FRAC_PI_2))
}

/// Turns actions into targets: the commanded TCP pose (integrated from the deltas), the IK joint
/// solution for it, and the gripper command.
#[derive(Debug, Clone)]
pub struct Controller {
    /// Commanded TCP pose.
    pub target: Pose,
    /// Joint targets from IK, radians.
    pub q_target: [f32; N_JOINTS],
    /// Gripper command: closed after a grip > 0, open after a grip < 0.
    pub closed: bool,
    base: Pose,
    ik: IkConfig,
}

impl Controller {
    /// A controller holding the arm at its start configuration.
    pub fn new(arm: &Arm) -> Self {
        Self { target: start_tcp(), q_target: arm.start_q, closed: false, base: arm.base, ik: IkConfig { limits: arm.limits, ..IkConfig::default() } }
    }

    /// Integrates one (already checked) action, given the measured joint angles `q`.
    pub fn command(&mut self, a: &[f32; ACTION_DIM], q: &[f32; N_JOINTS]) {
        let measured = kinematics::forward(&self.base, q).1.translation;
        let mut p = self.target.translation + Vector::new(a[0], a[1], a[2]) * LIN_STEP;
        let lead = p - measured;
        if lead.length() > MAX_LEAD {
            p = measured + lead * (MAX_LEAD / lead.length());
        }
        for (k, range) in WORKSPACE.iter().enumerate() {
            p[k] = p[k].clamp(range[0], range[1]);
        }
        let w = Vector::new(a[3], a[4], a[5]) * ROT_STEP;
        let angle = w.length();
        let delta = if angle > 1e-9 {
            let (s, c) = (sin(0.5 * angle), cos(0.5 * angle));
            let ax = w / angle * s;
            Rotation::from_xyzw(ax.x, ax.y, ax.z, c)
        } else {
            Rotation::IDENTITY
        };
        self.target = Pose::from_parts(p, (delta * self.target.rotation).normalize());
        let (qt, _) = kinematics::solve(&self.base, &self.target, &self.q_target, &self.ik);
        // Joint speed limits: the motors then never chase a jump, and never slam into a limit.
        for j in 0..N_JOINTS {
            let max = JOINT_SPEED[j] / super::CONTROL_HZ;
            self.q_target[j] += (qt[j] - self.q_target[j]).clamp(-max, max);
        }
        // Hysteresis at zero: a zero grip (the no-op action) keeps the gripper as it is.
        if a[6] > 0.0 {
            self.closed = true;
        } else if a[6] < 0.0 {
            self.closed = false;
        }
    }
}
