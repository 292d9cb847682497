//! The tabletop world: rapier3d bodies for a table, a 7-joint arm with a parallel-jaw gripper, and
//! the task objects; the 7-D action interface and the controller that turns it into joint targets.
//!
//! Conventions: z up, metres, seconds, radians; the table top is the plane z = 0 and the arm's base
//! sits on it at the origin, facing +x. One control tick is 1/20 s ([`CONTROL_HZ`]) and is
//! integrated as [`SUBSTEPS`] physics steps.
//!
//! Nothing here moves a body by setting its pose after construction: the arm moves by joint motors
//! toward IK targets, and a grasped object is held only by finger contact and friction.

pub mod arm;
pub mod hash;
pub mod kinematics;
pub mod layout;
pub mod scripted;
pub mod visual;

use crate::{Error, Result};
use arm::{Arm, Controller};
use hash::TrajectoryHash;
use layout::{Layout, ObjectKind};
use rapier3d::prelude::*;

/// Control rate, Hz (LIBERO's 20 Hz).
pub const CONTROL_HZ: f32 = 20.0;
/// Physics steps per control tick: 5 steps of 10 ms. Measured (`vla-lab scene --scenario pick`,
/// seeds 0–29): 28/30 lifts with 5 sub-steps and a 14 N squeeze, as with 10 sub-steps, at half the
/// cost (0.9 vs 1.8 ms per tick natively); with 5 sub-steps and a 20 N squeeze the soft contacts
/// let the fingers sink 4 mm into the cube, which then creeps out (5/12 lifts).
pub const SUBSTEPS: usize = 5;
/// Action dimension: `[dx, dy, dz, droll, dpitch, dyaw, grip]`.
pub const ACTION_DIM: usize = 7;

/// Two bodies closer than this touch, metres (rapier's contacts rest within about 1 mm).
pub const TOUCH_TOL: f32 = 0.002;
/// Gravity, m/s².
const GRAVITY: Vector = Vector::new(0.0, 0.0, -9.81);
/// Any body farther than this from the origin, or not finite, means the simulation blew up, metres
/// (inside the floor's edge: a can rolling on the floor, at most about 15 m in an episode, is not).
const DIVERGED_AT: f32 = 45.0;
/// Height of the floor's top, metres (the table top is at 0).
pub const FLOOR_Z: f32 = -0.75;
/// Half the floor's side, metres.
const FLOOR_HALF: f32 = 50.0;

/// Robustness perturbations (all off by default): the scene is built and stepped with them, the
/// policy is not told. Each is a plain number so that a CLI flag, a URL parameter or a JSON report
/// can carry it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Perturbation {
    /// Share of each joint's range kept, around the rest pose (1 = Panda's limits; DeepThinkVLA's
    /// OOD joint-limit test narrows them). See [`kinematics::narrowed_limits`].
    pub joint_limit_scale: f32,
    /// Factor on every movable object's mass (1 = as built).
    pub mass_scale: f32,
    /// Factor on every object's friction coefficient (1 = as built).
    pub friction_scale: f32,
    /// Standard deviation of Gaussian noise added to each action element before it is clamped,
    /// in action units (0 = none); drawn from the scene's seeded noise stream.
    pub action_noise: f32,
    /// Sideways shift of the agent-view camera, metres (0 = none); the renderer applies it.
    pub camera_shift: f32,
}

impl Default for Perturbation {
    fn default() -> Self {
        Self { joint_limit_scale: 1.0, mass_scale: 1.0, friction_scale: 1.0, action_noise: 0.0, camera_shift: 0.0 }
    }
}

impl Perturbation {
    /// Whether every switch is off.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Checks the values: scales positive and finite, noise and shift finite and not negative.
    pub fn check(&self) -> Result<()> {
        let scales = [("joint_limit_scale", self.joint_limit_scale), ("mass_scale", self.mass_scale), ("friction_scale", self.friction_scale)];
        for (name, v) in scales {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(name, v, "expected a positive number (1 = unperturbed)"));
            }
        }
        if !(0.2..=1.0).contains(&self.joint_limit_scale) {
            return Err(Error::invalid("joint_limit_scale", self.joint_limit_scale, "expected a share of the range in [0.2, 1]"));
        }
        if !(self.action_noise.is_finite() && self.action_noise >= 0.0) {
            return Err(Error::invalid("action_noise", self.action_noise, "expected a standard deviation ≥ 0"));
        }
        if !(self.camera_shift.is_finite() && self.camera_shift.abs() <= 0.3) {
            return Err(Error::invalid("camera_shift", self.camera_shift, "expected metres in [-0.3, 0.3]"));
        }
        Ok(())
    }
}

/// One rigid body of the scene with a name for messages, hashing and the task predicates.
#[derive(Debug, Clone)]
pub struct Body {
    /// Human-readable name, e.g. `red_cube`, `link3`, `drawer`.
    pub name: String,
    /// The body's handle in the scene's [`RigidBodySet`].
    pub handle: RigidBodyHandle,
    /// What it is, for objects; `None` for the table and the arm.
    pub kind: Option<ObjectKind>,
}

/// Everything needed to put the world back exactly as it was (see [`Scene::snapshot`]).
#[derive(Clone)]
pub struct Snapshot {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    ccd: CCDSolver,
    controller: Controller,
    noise: crate::rng::Rng,
    tick: u64,
    hash: TrajectoryHash,
}

impl std::fmt::Debug for Snapshot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Snapshot").field("tick", &self.tick).field("hash", &self.hash).finish()
    }
}

/// The simulated tabletop.
pub struct Scene {
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    /// All rigid bodies (read-only access through [`Scene::bodies`]).
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    arm: Arm,
    controller: Controller,
    named: Vec<Body>,
    layout: Layout,
    perturbation: Perturbation,
    /// The action-noise stream (seeded from the layout's seed; used only when action noise is on).
    noise: crate::rng::Rng,
    tick: u64,
    hash: TrajectoryHash,
    /// Wall time of the last [`Scene::step`]'s physics, milliseconds.
    last_physics_ms: f64,
    /// Set once the physics diverged: further steps are refused until [`Scene::new`].
    diverged: Option<String>,
}

impl std::fmt::Debug for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scene").field("seed", &self.layout.seed).field("tick", &self.tick).finish()
    }
}

impl Scene {
    /// Builds the default scene with the object layout drawn from `seed`.
    pub fn new(seed: u64) -> Self {
        Self::with_layout(Layout::sample(seed))
    }

    /// Builds the scene for a given layout.
    pub fn with_layout(layout: Layout) -> Self {
        Self::with_perturbation(layout, Perturbation::default())
    }

    /// Builds the scene for a given layout under `perturbation` (checked by the caller with
    /// [`Perturbation::check`]; out-of-range values are clamped here).
    pub fn with_perturbation(layout: Layout, perturbation: Perturbation) -> Self {
        let params = IntegrationParameters { dt: 1.0 / (CONTROL_HZ * SUBSTEPS as f32), ..Default::default() };
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let mut impulse_joints = ImpulseJointSet::new();
        let mut multibody_joints = MultibodyJointSet::new();
        let mut named = Vec::new();

        // The table top is 20 cm thick: an object the arm forces into it is pushed back up, where a
        // thin slab would let it pass its mid-plane and be pushed out below (seen in perturbed
        // rollouts with a 5 cm slab).
        let table = bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(0.3, 0.0, -0.1)));
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(0.62, 0.55, 0.1).friction(0.6).user_data(visual::colour_tag(layout::WOOD)),
            table,
            &mut bodies,
        );
        named.push(Body { name: "table".into(), handle: table, kind: None });
        // An invisible floor 75 cm below the table top: an object swept off the table's edge
        // comes to rest there instead of falling out of the world (a divergence).
        let floor = bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(0.3, 0.0, FLOOR_Z - 0.05)));
        // It is the room's floor, 100 m across: a can knocked off the table rolls on it (rapier has
        // no rolling resistance) and, with a 6 m floor, rolled off its edge (seen once in 400
        // policy episodes).
        colliders.insert_with_parent(ColliderBuilder::cuboid(FLOOR_HALF, FLOOR_HALF, 0.05).friction(0.6), floor, &mut bodies);

        let limits = kinematics::narrowed_limits(perturbation.joint_limit_scale);
        let arm = Arm::build(&mut bodies, &mut colliders, &mut multibody_joints, &mut named, limits);
        layout.build(&mut bodies, &mut colliders, &mut impulse_joints, &mut named);
        if perturbation.mass_scale != 1.0 || perturbation.friction_scale != 1.0 {
            for b in named.iter().filter(|b| b.kind.is_some()) {
                for &c in bodies[b.handle].colliders() {
                    let col = &mut colliders[c];
                    col.set_density(col.density() * perturbation.mass_scale.max(1e-3));
                    col.set_friction(col.friction() * perturbation.friction_scale.max(1e-3));
                }
            }
        }
        let noise = crate::rng::Rng::new(layout.seed).split(0xAC71_0A0E);
        let controller = Controller::new(&arm);

        let mut scene = Self {
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints,
            multibody_joints,
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            arm,
            controller,
            named,
            layout,
            perturbation,
            noise,
            tick: 0,
            hash: TrajectoryHash::new(),
            last_physics_ms: 0.0,
            diverged: None,
        };
        scene.arm.apply_targets(&mut scene.multibody_joints, &scene.controller);
        scene
    }

    /// One control tick.
    ///
    /// 1. Check the action: 7 finite numbers; each is clamped to [-1, 1].
    /// 2. Integrate it into the commanded TCP pose (metres and radians per tick: [`arm::LIN_STEP`],
    ///    [`arm::ROT_STEP`]) and the gripper command (grip < 0 opens, ≥ 0 closes).
    /// 3. Solve IK for joint targets and hand them to the joint motors.
    /// 4. Step the physics [`SUBSTEPS`] times.
    /// 5. Check for divergence, and fold the body poses into the trajectory hash.
    pub fn step(&mut self, action: &[f32]) -> Result<()> {
        self.refuse_if_diverged()?;
        let mut action = check_action(action)?;
        if self.perturbation.action_noise > 0.0 {
            for v in &mut action {
                *v = (*v + self.perturbation.action_noise * self.noise.normal()).clamp(-1.0, 1.0);
            }
        }
        let q = self.arm.joint_positions(&self.multibody_joints);
        self.controller.command(&action, &q);
        self.arm.apply_targets(&mut self.multibody_joints, &self.controller);
        self.physics_tick()
    }

    /// One control tick of physics alone, the motors tracking the targets they already have (no
    /// action, no IK): the work the benchmark against rapier.js times on both engines from the
    /// same world (`vla-lab bench physics-peer`).
    pub fn step_held(&mut self) -> Result<()> {
        self.refuse_if_diverged()?;
        self.physics_tick()
    }

    /// The world in the format of rapier.js's `World.restoreSnapshot`: bincode 1 of gravity,
    /// integration parameters, islands, broad phase, narrow phase, bodies, colliders, impulse
    /// joints, multibody joints and soft bodies, in that order (found by comparing an empty
    /// world's bytes with rapier.js 0.21.0's `takeSnapshot`: identical), with rapier's `fem`
    /// feature on as rapier.js builds it (its soft-body settings are serialized). So the official
    /// JS build steps this very world; it bundles the same rapier (its wasm names parry3d 0.31.1,
    /// as this build does).
    #[cfg(feature = "peer")]
    pub fn rapier_js_snapshot(&self) -> Result<Vec<u8>> {
        let world = (GRAVITY, &self.params, &self.islands, &self.broad_phase, &self.narrow_phase, &self.bodies, &self.colliders, &self.impulse_joints, &self.multibody_joints, &self.soft_bodies);
        bincode::serialize(&world).map_err(|e| Error::invalid("rapier.js snapshot", "", e.to_string()))
    }

    /// `Err` once the physics diverged: the scene steps no more until it is rebuilt.
    fn refuse_if_diverged(&self) -> Result<()> {
        match &self.diverged {
            Some(why) => Err(Error::invalid("scene step", format!("tick {}", self.tick), format!("the scene stopped ({why}); reset it"))),
            None => Ok(()),
        }
    }

    /// The sub-steps of one control tick, then the divergence check and the hash.
    fn physics_tick(&mut self) -> Result<()> {
        let t0 = crate::clock::now_ms();
        for _ in 0..SUBSTEPS {
            self.pipeline.step(
                GRAVITY,
                &self.params,
                &mut self.islands,
                &mut self.broad_phase,
                &mut self.narrow_phase,
                &mut self.bodies,
                &mut self.colliders,
                &mut self.impulse_joints,
                &mut self.multibody_joints,
                &mut self.soft_bodies,
                &mut self.ccd,
                &(),
                &(),
            );
        }
        self.last_physics_ms = crate::clock::now_ms() - t0;
        self.tick += 1;
        self.check_divergence()?;
        for b in &self.named {
            self.hash.add_pose(self.bodies[b.handle].position());
        }
        Ok(())
    }

    fn check_divergence(&mut self) -> Result<()> {
        for b in &self.named {
            let p = self.bodies[b.handle].translation();
            if !p.is_finite() || p.length() > DIVERGED_AT {
                let err = Error::PhysicsDiverged { tick: self.tick, body: b.name.clone(), position: p.to_array() };
                self.diverged = Some(err.to_string());
                return Err(err);
            }
        }
        Ok(())
    }

    /// Everything needed to come back to this exact state with [`Scene::restore`].
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            ccd: self.ccd.clone(),
            controller: self.controller.clone(),
            noise: self.noise.clone(),
            tick: self.tick,
            hash: self.hash.clone(),
        }
    }

    /// Puts the world back to `snap`: the following steps give the same trajectory, bit for bit, as
    /// the ones that followed the snapshot.
    pub fn restore(&mut self, snap: &Snapshot) {
        self.restore_owned(snap.clone());
    }

    /// [`Scene::restore`] from a snapshot taken for this once (`shadow.restore_owned(scene.snapshot())`:
    /// a copy of another scene's state without cloning it twice).
    pub fn restore_owned(&mut self, s: Snapshot) {
        self.bodies = s.bodies;
        self.colliders = s.colliders;
        self.impulse_joints = s.impulse_joints;
        self.multibody_joints = s.multibody_joints;
        self.islands = s.islands;
        self.broad_phase = s.broad_phase;
        self.narrow_phase = s.narrow_phase;
        self.ccd = s.ccd;
        self.controller = s.controller;
        self.noise = s.noise;
        self.tick = s.tick;
        self.hash = s.hash;
        // The pipeline holds only per-step scratch space; a fresh one makes that explicit.
        self.pipeline = PhysicsPipeline::new();
        self.diverged = None;
    }

    /// The trajectory hash so far: every named body's pose after every tick.
    pub fn trajectory_hash(&self) -> u64 {
        self.hash.value()
    }

    /// Control ticks stepped since construction.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Wall time of the last tick's physics (all sub-steps), milliseconds.
    pub fn last_physics_ms(&self) -> f64 {
        self.last_physics_ms
    }

    /// The layout this scene was built from (object kinds, colours, initial poses; privileged).
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The perturbation this scene was built with.
    pub fn perturbation(&self) -> &Perturbation {
        &self.perturbation
    }

    /// Whether the gripper is commanded closed.
    pub fn gripper_closed(&self) -> bool {
        self.controller.closed
    }

    /// What the named object is (`None` for the table, the arm, or an unknown name).
    pub fn kind(&self, name: &str) -> Option<ObjectKind> {
        self.named.iter().find(|b| b.name == name).and_then(|b| b.kind)
    }

    /// The named body's handle, if any.
    pub fn handle(&self, name: &str) -> Option<RigidBodyHandle> {
        self.named.iter().find(|b| b.name == name).map(|b| b.handle)
    }

    /// Whether either finger touches `name` (held or brushed).
    pub fn any_finger_touches(&self, name: &str) -> bool {
        let Some(h) = self.handle(name) else { return false };
        self.arm.fingers.iter().any(|&f| self.touching(f, h))
    }

    /// All named bodies: the table, the arm's links and fingers, the objects.
    pub fn named_bodies(&self) -> &[Body] {
        &self.named
    }

    /// The body named `name`, if any.
    pub fn body(&self, name: &str) -> Option<&RigidBody> {
        self.named.iter().find(|b| b.name == name).map(|b| &self.bodies[b.handle])
    }

    /// Read access to the rigid bodies and colliders, for rendering and task predicates.
    pub fn bodies(&self) -> &RigidBodySet {
        &self.bodies
    }

    /// Read access to the colliders (shapes and colours), for rendering.
    pub fn colliders(&self) -> &ColliderSet {
        &self.colliders
    }

    /// Measured joint angles of the arm, radians.
    pub fn joint_positions(&self) -> [f32; kinematics::N_JOINTS] {
        self.arm.joint_positions(&self.multibody_joints)
    }

    /// Measured finger positions (each finger's opening from the centre), metres.
    pub fn finger_positions(&self) -> [f32; 2] {
        self.arm.finger_positions(&self.multibody_joints)
    }

    /// The TCP pose computed from the measured joint angles (proprioception, not privileged).
    pub fn tcp_pose(&self) -> Pose {
        kinematics::forward(&self.arm.base, &self.joint_positions()).1
    }

    /// The pose the controller is currently commanding for the TCP.
    pub fn commanded_tcp(&self) -> Pose {
        self.controller.target
    }

    /// Whether the two fingers both touch the collider(s) of `body` (a grasp by contact).
    pub fn fingers_touch(&self, name: &str) -> bool {
        let Some(obj) = self.named.iter().find(|b| b.name == name) else { return false };
        self.arm.fingers.iter().all(|&f| self.touching(f, obj.handle))
    }

    /// Whether bodies `a` and `b` touch: some collider of one within [`TOUCH_TOL`] of one of the
    /// other, by an exact distance query. (rapier's contact pairs stay "active" while the bounding
    /// boxes overlap and the manifold is stale, so they cannot say this.)
    pub fn touching(&self, a: RigidBodyHandle, b: RigidBodyHandle) -> bool {
        self.bodies[a].colliders().iter().any(|&ca| {
            self.bodies[b].colliders().iter().any(|&cb| {
                let (c1, c2) = (&self.colliders[ca], &self.colliders[cb]);
                rapier3d::parry::query::distance(c1.position(), c1.shape(), c2.position(), c2.shape()).is_ok_and(|d| d.distance <= TOUCH_TOL)
            })
        })
    }

    /// Whether any collider of body `a` is in active contact with any collider of body `b`.
    pub fn bodies_in_contact(&self, a: RigidBodyHandle, b: RigidBodyHandle) -> bool {
        self.bodies[a].colliders().iter().any(|&ca| {
            self.bodies[b].colliders().iter().any(|&cb| {
                self.narrow_phase.contact_pair(ca, cb).is_some_and(|p| p.has_any_active_contact())
            })
        })
    }
}

/// Validates an action: exactly 7 finite numbers, then clamped to [-1, 1].
pub fn check_action(action: &[f32]) -> Result<[f32; ACTION_DIM]> {
    if action.len() != ACTION_DIM {
        return Err(Error::InvalidAction {
            values: action.to_vec(),
            reason: format!("expected {ACTION_DIM} numbers [dx, dy, dz, droll, dpitch, dyaw, grip], got {}", action.len()),
        });
    }
    if let Some(i) = action.iter().position(|v| !v.is_finite()) {
        return Err(Error::InvalidAction { values: action.to_vec(), reason: format!("element {i} is not a finite number") });
    }
    let mut a = [0.0; ACTION_DIM];
    for (o, v) in a.iter_mut().zip(action) {
        *o = v.clamp(-1.0, 1.0);
    }
    Ok(a)
}
