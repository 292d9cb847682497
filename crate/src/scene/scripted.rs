//! Hand-written scenarios through the 7-D action interface, for tests, the CLI and the page: a
//! waypoint follower on the measured TCP (proprioception) and the object's initial pose from the
//! layout (the seed sets it).
//!
//! `pick`: open, rotate to the cube's yaw, move above the red cube, descend, close, wait, lift
//! 20 cm, then hold still. [`rollout`] runs it and reports the trajectory hash and whether the cube
//! was lifted.

use super::arm::{LIN_STEP, ROT_STEP, hand_down};
use super::kinematics::rotation_error;
use super::layout::CUBE_HALF;
use super::{ACTION_DIM, Scene};
use crate::{Error, Result};
use rapier3d::prelude::*;

/// The scenarios `vla-lab scene --scenario` knows.
pub const SCENARIOS: [&str; 1] = ["pick"];
/// Ticks the pick script needs to finish its lift and a 2 s hold, plus margin.
pub const PICK_TICKS: u32 = 200;
/// Height the cube's centre must rise to count as lifted, metres.
pub const LIFT_MIN: f32 = 0.10;

/// Feedback gain of the waypoint follower, per tick (see [`proportional_step`]).
const GAIN: f32 = 0.5;

/// A named, checked scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    /// Pick up and lift the red cube.
    Pick,
}

impl std::str::FromStr for Scenario {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "pick" => Ok(Self::Pick),
            _ => Err(Error::invalid("scenario", s, format!("expected one of: {}", SCENARIOS.join(", ")))),
        }
    }
}

/// One phase of the pick script.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Open the gripper, turn to the cube's yaw, move 12 cm above it.
    Approach,
    /// Go down to grasp height.
    Descend,
    /// Close and wait for the fingers to squeeze.
    Close,
    /// Lift to 20 cm above the table.
    Lift,
    /// Hold still with the cube (the slip test measures here).
    Hold,
}

/// The pick script's state: which phase, and how long it has been in it.
#[derive(Debug, Clone)]
pub struct PickScript {
    target: Vector,
    yaw: f32,
    /// Current phase.
    pub phase: Phase,
    ticks_in_phase: u32,
    /// Consecutive ticks within tolerance of the goal (a waypoint counts as reached after 3, so a
    /// TCP sweeping through it at speed does not).
    settled: u32,
}

impl PickScript {
    /// A script for the object named `object` in `scene`'s layout.
    pub fn new(scene: &Scene, object: &str) -> Result<Self> {
        let o = scene.layout().object(object).ok_or_else(|| Error::invalid("object", object, "not in this layout"))?;
        // A cube looks the same every quarter turn: grasp at the yaw nearest the hand's.
        let yaw = quarter_turn(o.yaw);
        Ok(Self { target: Vector::from_array(o.position), yaw, phase: Phase::Approach, ticks_in_phase: 0, settled: 0 })
    }

    /// Ticks spent in the current phase.
    pub fn ticks_in_phase(&self) -> u32 {
        self.ticks_in_phase
    }

    /// The next action, from the measured TCP pose.
    pub fn action(&mut self, tcp: &Pose) -> [f32; ACTION_DIM] {
        let above = self.target + Vector::new(0.0, 0.0, 0.12);
        let grasp = Vector::new(self.target.x, self.target.y, CUBE_HALF + 0.003);
        let lifted = Vector::new(self.target.x, self.target.y, 0.20 + CUBE_HALF);
        let (goal, grip, done) = match self.phase {
            Phase::Approach => (above, -1.0, self.ticks_in_phase > 10),
            Phase::Descend => (grasp, -1.0, false),
            Phase::Close => (grasp, 1.0, self.ticks_in_phase >= 10),
            Phase::Lift => (lifted, 1.0, false),
            Phase::Hold => (lifted, 1.0, false),
        };
        let err = goal - tcp.translation;
        let rot = rotation_error(hand_down(self.yaw), tcp.rotation);
        if err.length() < 0.004 && rot.length() < 0.02 {
            self.settled += 1;
        } else {
            self.settled = 0;
        }
        let reached = self.settled >= 3;
        // Descend at half speed: the last centimetres decide whether the pads straddle the cube.
        let speed = if self.phase == Phase::Descend { 0.5 } else { 1.0 };
        let a = proportional_step(err, rot, speed, grip);
        self.ticks_in_phase += 1;
        let next = match self.phase {
            Phase::Approach if done && reached => Some(Phase::Descend),
            Phase::Descend if reached => Some(Phase::Close),
            Phase::Close if done => Some(Phase::Lift),
            Phase::Lift if reached => Some(Phase::Hold),
            _ => None,
        };
        if let Some(p) = next {
            self.phase = p;
            self.ticks_in_phase = 0;
            self.settled = 0;
        }
        a
    }
}

/// One proportional step toward a waypoint: the position error `err` (metres) and rotation error
/// `rot` (axis-angle, radians) scaled by [`GAIN`] into action units, each part capped at full
/// scale, the translation at the share `speed` of full speed; `grip` as the gripper command.
/// Gain 0.5 per tick: the command integrates these steps while the arm lags it by about a tick,
/// and a full-gain loop around that lag rings (measured: ±2 cm at 5 Hz when holding).
pub fn proportional_step(err: Vector, rot: Vector, speed: f32, grip: f32) -> [f32; ACTION_DIM] {
    let mut a = [0.0; ACTION_DIM];
    let lin = err * GAIN / (LIN_STEP * speed);
    let scale = if lin.length() > 1.0 { 1.0 / lin.length() } else { 1.0 };
    let w = rot * GAIN / ROT_STEP;
    let wscale = if w.length() > 1.0 { 1.0 / w.length() } else { 1.0 };
    for k in 0..3 {
        a[k] = lin[k] * scale * speed;
        a[3 + k] = w[k] * wscale;
    }
    a[6] = grip;
    a
}

/// `yaw` folded into (−π/4, π/4]: a cube looks the same every quarter turn.
pub fn quarter_turn(mut yaw: f32) -> f32 {
    let q = core::f32::consts::FRAC_PI_2;
    while yaw > q * 0.5 {
        yaw -= q;
    }
    while yaw <= -q * 0.5 {
        yaw += q;
    }
    yaw
}

/// What a scenario rollout ends with.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// The trajectory hash after the last tick.
    pub hash: u64,
    /// Whether the cube ended at least [`LIFT_MIN`] above its start, held between both fingers.
    pub lifted: bool,
    /// Ticks run.
    pub ticks: u32,
}

impl Rollout {
    /// The line the CLI prints and the wasm export returns: `hash=<hex> lifted=<true|false>`.
    pub fn line(&self) -> String {
        format!("hash={:016x} lifted={}", self.hash, self.lifted)
    }
}

/// Runs `scenario` for `ticks` control ticks on the layout of `seed`.
pub fn rollout(scenario: Scenario, seed: u64, ticks: u32) -> Result<Rollout> {
    let mut scene = Scene::new(seed);
    match scenario {
        Scenario::Pick => {
            let mut script = PickScript::new(&scene, "red_cube")?;
            for _ in 0..ticks {
                let a = script.action(&scene.tcp_pose());
                scene.step(&a)?;
            }
            Ok(Rollout { hash: scene.trajectory_hash(), lifted: cube_lifted(&scene, "red_cube"), ticks })
        }
    }
}

/// Whether `object` is at least [`LIFT_MIN`] above its initial height and touched by a finger.
pub fn cube_lifted(scene: &Scene, object: &str) -> bool {
    let (Some(o), Some(b)) = (scene.layout().object(object), scene.body(object)) else { return false };
    b.translation().z - o.position[2] >= LIFT_MIN && scene.any_finger_touches(object)
}

