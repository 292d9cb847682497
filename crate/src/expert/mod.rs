//! The scripted demonstrator: reads privileged state (object poses) and drives the arm through the
//! same 7-D action interface as every policy, by waypoints, a proportional follower on the
//! measured TCP, and the controller's IK. Seeded noise makes demonstrations vary; failure modes
//! (heavy noise, an early release, the wrong object) give the world model failures to learn from
//! (VLA-Reasoner trains its world model with failure demonstrations).
//!
//! A task's steps become skills (pick-and-place, push, open the drawer, press the button); each
//! skill is a list of phases, each phase one waypoint or one wait, computed from the scene when
//! the phase starts. Every phase names its subtask, which the chain of thought ([`cot`]) states.

pub mod cot;

use crate::mathx::atan2;
use crate::rng::Rng;
use crate::scene::arm::hand_down;
use crate::scene::scripted::{proportional_step, quarter_turn};
use crate::scene::kinematics::rotation_error;
use crate::scene::layout::{CAN_HALF_HEIGHT, CUBE_HALF, HANDLE_AT, HANDLE_HALF, ObjectKind};
use crate::scene::{ACTION_DIM, Scene};
use crate::tasks::predicate::{BUTTON_PRESS_MIN, PUSH_MIN, button_depth};
use crate::tasks::{Goal, Instance, display_name};
use rapier3d::prelude::*;

/// Height the TCP carries objects at, metres: a held cube's bottom (4.8 cm below the TCP) clears
/// the drawer handle's top (14 cm) by 1 cm and the basket's rim by 6 cm.
const CARRY_Z: f32 = 0.19;

/// How the demonstrator behaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The demonstrator: small seeded noise on waypoints and actions.
    Nominal,
    /// Heavy action noise and grasp offsets (mostly fails).
    Perturbed,
    /// Opens the gripper partway through the first carry (fails unless the drop lands).
    EarlyRelease,
    /// Moves a different object than the instruction says (fails).
    WrongTarget,
    /// No expert drove: a learned policy ran the whole episode, recorded tick by tick (`vla-lab
    /// data rollouts`), its labels and chain of thought the expert's, taken over afresh at every
    /// tick. Not a demonstration (training on demonstrations skips it) and not one of
    /// [`Mode::ALL`], the expert's own modes.
    Policy,
}

impl Mode {
    /// All modes; the failure modes follow [`Mode::Nominal`].
    pub const ALL: [Mode; 4] = [Mode::Nominal, Mode::Perturbed, Mode::EarlyRelease, Mode::WrongTarget];

    /// σ of the Gaussian noise on the executed xyz commands, action units (1 = full scale, 1.5 cm
    /// per tick). Nominal: 0.03, a spread of demonstrations around the plan; perturbed: 0.6, a
    /// rollout that mostly fails.
    pub fn default_noise(self) -> f32 {
        match self {
            Mode::Perturbed => 0.6,
            Mode::Policy => 0.0,
            _ => 0.03,
        }
    }

    /// The mode's name in datasets.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Nominal => "nominal",
            Mode::Perturbed => "perturbed",
            Mode::EarlyRelease => "early_release",
            Mode::WrongTarget => "wrong_target",
            Mode::Policy => "policy",
        }
    }
}

/// One skill of a plan.
#[derive(Debug, Clone, PartialEq)]
enum Skill {
    /// Pick `obj` up and release it on or in `dest`.
    PickPlace { obj: String, dest: String, into: bool },
    /// Push `obj` toward the front until it is [`PUSH_MIN`] past `from_x`.
    Push { obj: String, from_x: f32 },
    /// Pull the drawer open by its handle.
    OpenDrawer,
    /// Press the button down.
    PressButton,
}

/// What a phase does.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Action {
    /// Go to a waypoint.
    Move,
    /// Stay, for `ticks`.
    Wait(u32),
}

/// One phase: a waypoint (or a wait) with its gripper command and subtask.
#[derive(Debug, Clone)]
struct Phase {
    action: Action,
    goal: Vector,
    yaw: f32,
    /// Gripper command, −1 open, +1 closed.
    grip: f32,
    /// Share of full speed.
    speed: f32,
    /// Position tolerance, metres.
    tol: f32,
    /// Ticks within tolerance needed (1 for pass-through waypoints).
    settle: u32,
    /// The subtask this phase works on (no numerals).
    subtask: String,
    /// What the chain of thought says motivates it.
    reason: String,
}

/// The demonstrator for one episode.
#[derive(Debug, Clone)]
pub struct Expert {
    skills: Vec<Skill>,
    skill: usize,
    phase_index: usize,
    phase: Option<Phase>,
    ticks: u32,
    settled: u32,
    mode: Mode,
    rng: Rng,
    /// Hand yaw of the current grasp, radians.
    yaw: f32,
    speed: f32,
    /// Tick of the first carry at which an early release opens the gripper.
    drop_at: Option<u32>,
    carry_ticks: u32,
    /// The object currently meant to be held, for the chain of thought.
    held: Option<String>,
    goals: Vec<Goal>,
    /// The goal each skill achieves (checked after the skill; `None` in the wrong-target mode).
    skill_goals: Vec<Option<Goal>>,
    /// Attempts of the current skill that failed its check so far.
    retries: u32,
    /// Deepest the button went during the current press, metres.
    pressed: f32,
    done: bool,
    /// σ of the Gaussian noise added to the executed xyz commands (action units); `None`: the
    /// mode's default ([`Mode::default_noise`]).
    noise: Option<f32>,
    /// Waypoints without the grasp jitter (a labeller's, [`Expert::resume`]): the label then
    /// points at the object itself, not at one demonstration's draw around it.
    exact: bool,
    /// The noiseless command of the last [`Expert::act`] (DART's label).
    label: [f32; ACTION_DIM],
}

/// Attempts of one skill after the first, when a check finds it failed (nominal mode only): a
/// dropped cube is picked up again, a drawer that slipped is pulled again. The demonstrations
/// then hold recoveries too, which DeepThinkVLA's case study shows a policy can learn from.
pub const MAX_RETRIES: u32 = 2;

/// Yaw of a rotation about world z, radians.
pub fn yaw_of(r: Rotation) -> f32 {
    atan2(2.0 * (r.w * r.z + r.x * r.y), 1.0 - 2.0 * (r.y * r.y + r.z * r.z))
}

/// Half the height of a pickable object of `kind` (a can's, else a cube's), metres.
fn half_height(kind: Option<ObjectKind>) -> f32 {
    if kind == Some(ObjectKind::Can) { CAN_HALF_HEIGHT } else { CUBE_HALF }
}

/// The drawer handle's centre in the world and the height of its top, metres (`None` without a
/// drawer).
fn handle_point(scene: &Scene) -> Option<(Vector, f32)> {
    let h = scene.body("drawer")?.position().transform_point(Vector::from_array(HANDLE_AT));
    Some((h, h.z + HANDLE_HALF[2]))
}

/// Whether the hand stands within 5 cm of the drawer handle's post, sideways, and lower than
/// 5 cm above its top: 1 cm into the tolerance of the retreat's height (6 cm above the top),
/// about where the demonstrator's retreat ends, its fingertips (2.2 cm below the TCP) 2.8 cm
/// clear of the post. Lower, the reach that follows catches the post and pushes the drawer in.
fn straddles_handle(scene: &Scene) -> bool {
    let Some((h, top)) = handle_point(scene) else { return false };
    let tcp = scene.tcp_pose().translation;
    crate::mathx::hypot(tcp.x - h.x, tcp.y - h.y) < 0.05 && tcp.z < top + 0.05
}

/// Half length of the palm along the finger axis, metres, plus a margin.
const PALM_REACH: f32 = crate::scene::arm::PALM_HALF_LENGTH + 0.005;
/// Half width of the palm across the finger axis, metres, plus a margin.
const PALM_HALF_WIDTH: f32 = 0.035;

/// The hand yaw for grasping `obj`: of the yaws the object allows (a cube's two, a can's four
/// tried), the one whose palm keeps farthest from the objects taller than the palm's height at a
/// grasp (the basket's walls, the cans); `preferred` wins ties.
fn grasp_yaw(scene: &Scene, obj: &str, kind: Option<ObjectKind>, preferred: f32) -> f32 {
    let h = core::f32::consts::FRAC_PI_2;
    let candidates: Vec<f32> = if kind == Some(ObjectKind::Can) {
        vec![0.0, h * 0.5, -h * 0.5, h]
    } else {
        let other = if preferred > 0.0 { preferred - h } else { preferred + h };
        vec![preferred, other]
    };
    let Some(p) = scene.body(obj).map(|b| b.translation()) else { return preferred };
    // Obstacles: (pose, half extents) of rectangles; a can is a square around its circle.
    let obstacles: Vec<(Pose, [f32; 2])> = scene
        .named_bodies()
        .iter()
        .filter(|b| b.name != obj)
        .filter_map(|b| {
            let half = match b.kind? {
                ObjectKind::Basket => [0.085, 0.065],
                ObjectKind::Can => [crate::scene::layout::CAN_RADIUS; 2],
                _ => return None,
            };
            Some((*scene.bodies()[b.handle].position(), half))
        })
        .collect();
    let clearance = |yaw: f32| {
        // The finger axis is hand y, which `hand_down(yaw)` turns to world (−sin, cos).
        let axis = Vector::new(-crate::mathx::sin(yaw), crate::mathx::cos(yaw), 0.0);
        let across = Vector::new(axis.y, -axis.x, 0.0);
        let mut best = f32::MAX;
        for i in 0..=8 {
            let t = -PALM_REACH + 2.0 * PALM_REACH * i as f32 / 8.0;
            for w in [-PALM_HALF_WIDTH, 0.0, PALM_HALF_WIDTH] {
                let q = p + axis * t + across * w;
                for (pose, half) in &obstacles {
                    let l = pose.inverse_transform_point(Vector::new(q.x, q.y, pose.translation.z));
                    let dx = (l.x.abs() - half[0]).max(0.0);
                    let dy = (l.y.abs() - half[1]).max(0.0);
                    best = best.min(crate::mathx::hypot(dx, dy));
                }
            }
        }
        best
    };
    let mut best = preferred;
    let mut best_c = clearance(preferred) + 0.005;
    for &y in &candidates[1..] {
        let c = clearance(y);
        if c > best_c {
            best = y;
            best_c = c;
        }
    }
    best
}

impl Expert {
    /// The demonstrator for `instance` in `mode`, its noise drawn from `rng`.
    pub fn new(instance: &Instance, mode: Mode, rng: Rng) -> Self {
        let mut rng = rng;
        let mut skills: Vec<Skill> = instance
            .goals
            .iter()
            .map(|g| match g {
                Goal::On { obj, support } => Skill::PickPlace { obj: obj.clone(), dest: support.clone(), into: false },
                Goal::In { obj, container } => Skill::PickPlace { obj: obj.clone(), dest: container.clone(), into: true },
                Goal::PushedFront { obj, from_x } => Skill::Push { obj: obj.clone(), from_x: *from_x },
                Goal::DrawerOpen => Skill::OpenDrawer,
                Goal::ButtonPressed => Skill::PressButton,
            })
            .collect();
        if mode == Mode::WrongTarget {
            // Move another graspable of the layout than the instruction names; a task with nothing
            // to pick (drawer, button) works the other fixture instead.
            let graspable: Vec<(String, f32)> = instance
                .layout
                .objects
                .iter()
                .filter(|o| matches!(o.kind, ObjectKind::Cube | ObjectKind::Can))
                .map(|o| (o.name.clone(), o.position[0]))
                .collect();
            match skills.iter_mut().find(|s| matches!(s, Skill::PickPlace { .. } | Skill::Push { .. })) {
                Some(Skill::PickPlace { obj, dest, .. }) => {
                    let others: Vec<&(String, f32)> = graspable.iter().filter(|(n, _)| n != obj && n != dest).collect();
                    if !others.is_empty() {
                        *obj = others[rng.below(others.len() as u64) as usize].0.clone();
                    }
                }
                Some(Skill::Push { obj, from_x }) => {
                    let others: Vec<&(String, f32)> = graspable.iter().filter(|(n, _)| n != obj).collect();
                    if !others.is_empty() {
                        let (n, x) = others[rng.below(others.len() as u64) as usize].clone();
                        *obj = n;
                        *from_x = x;
                    }
                }
                _ => {
                    let other = if skills.first() == Some(&Skill::OpenDrawer) { Skill::PressButton } else { Skill::OpenDrawer };
                    skills = vec![other];
                }
            }
        }
        let skill_goals: Vec<Option<Goal>> =
            if mode == Mode::WrongTarget { vec![None; skills.len()] } else { instance.goals.iter().cloned().map(Some).collect() };
        let speed = match mode {
            Mode::Nominal => rng.range(0.85, 1.0),
            _ => rng.range(0.7, 1.0),
        };
        let drop_at = (mode == Mode::EarlyRelease).then(|| 2 + rng.below(6) as u32);
        Self {
            skills,
            skill: 0,
            phase_index: 0,
            phase: None,
            ticks: 0,
            settled: 0,
            mode,
            rng,
            yaw: 0.0,
            speed,
            drop_at,
            carry_ticks: 0,
            held: None,
            goals: instance.goals.clone(),
            skill_goals,
            retries: 0,
            pressed: 0.0,
            done: false,
            noise: None,
            exact: false,
            label: [0.0; ACTION_DIM],
        }
    }

    /// The same demonstrator with σ `noise` on its executed xyz commands instead of the mode's
    /// default (DART, Laskey et al. 2017: the noise widens the states the data covers; the labels
    /// stay clean, see [`Expert::label`]).
    pub fn with_noise(mut self, noise: f32) -> Self {
        self.noise = Some(noise);
        self
    }

    /// Starts this (fresh) demonstrator mid-episode, from whatever state another policy left
    /// `scene` in: the expert half of a DAgger-style takeover (Ross et al. 2011; here the expert
    /// takes the controls rather than only labelling, so its labels stay those of a plan it
    /// executes). Skills whose goal already holds are skipped; a pick-and-place whose object is
    /// already between both closed fingers goes on from the lift, at the hand's present yaw;
    /// anything else starts its skill from the reach (the open gripper lets go of whatever the
    /// policy held, the wrong object included).
    pub fn take_over(&mut self, scene: &Scene) {
        while self.skill < self.skills.len() && self.skill_goals.get(self.skill).cloned().flatten().is_some_and(|g| g.holds(scene)) {
            self.skill += 1;
        }
        if let Some(Skill::PickPlace { obj, .. }) = self.skills.get(self.skill)
            && scene.gripper_closed()
            && scene.fingers_touch(obj)
        {
            self.yaw = yaw_of(scene.tcp_pose().rotation);
            self.phase_index = 3;
        }
    }

    /// Starts this (fresh) demonstrator mid-skill where the scene already is, for labelling a
    /// state another policy reached (DAgger's expert, who labels and does not drive): what
    /// [`Expert::take_over`] does, then the current skill entered at the phase the hand is in
    /// (an open hand over the object and below the reach height is lowering around it, a hand
    /// closed at the grasp point before both fingers touch is closing, a held object over its
    /// destination is being lowered onto it, a closed hand on the drawer handle is pulling, a
    /// hand over the button is pressing, a hand low behind a cube is pushing, a hand still
    /// closed on a drawer that is open lets go, an open one still at its handle backs away
    /// from it), then on past every waypoint the hand already
    /// stands at (a hand at the grasp point is closing, a lifted object is being carried). Without this a fresh expert labels
    /// every such state with its skill's first waypoint: a lowering hand is sent back up, a hand
    /// closed on the handle is told to open, a carry is told to stand still.
    pub fn resume(&mut self, scene: &Scene) {
        self.take_over(scene);
        // The drawer skill is done and the hand is still at the drawer: a closed hand on it lets
        // go first (the release), an open one that still straddles the handle backs away clear
        // of it (the retreat), or the reach for the next skill drags the drawer shut on its way.
        if let Some(k) = self.skills.iter().position(|s| matches!(s, Skill::OpenDrawer)) {
            let closed = scene.gripper_closed();
            let unfinished = if closed && scene.any_finger_touches("drawer") && k < self.skill {
                Some(4)
            } else if !closed && k + 1 == self.skill && straddles_handle(scene) {
                Some(5)
            } else {
                None
            };
            if let Some(phase) = unfinished {
                self.skill = k;
                self.phase_index = phase;
                self.phase = None;
                return;
            }
        }
        let Some(skill) = self.skills.get(self.skill).cloned() else { return };
        let tcp = scene.tcp_pose().translation;
        let over = |p: Vector, r: f32| crate::mathx::hypot(tcp.x - p.x, tcp.y - p.y) < r;
        self.exact = true;
        // Held also when the fingers are closed around a lifted object that neither pad quite
        // touches this tick (a cube tilted in the grip): the carry goes on.
        if let Skill::PickPlace { obj, .. } = &skill
            && self.phase_index == 0
            && scene.gripper_closed()
            && let Some(p) = scene.body(obj).map(|b| b.translation())
            && (p - tcp).length() < 0.025
            && p.z > half_height(scene.kind(obj)) + 0.01
        {
            self.yaw = yaw_of(scene.tcp_pose().rotation);
            self.phase_index = 3;
        }
        let open = !scene.gripper_closed();
        let held = self.phase_index == 3;
        // The reach waypoint (phase 0) also sets the grasp's yaw that the phases after it use;
        // a held object keeps the hand's yaw that `take_over` took.
        let reach = if held { None } else { self.plan(scene, 0) };
        // Within `radius` of the (exact) reach waypoint and lower than it.
        let below_reach = |r: &Option<Phase>, radius: f32| r.as_ref().is_some_and(|r| over(r.goal, radius) && tcp.z < r.goal.z - r.tol);
        let entry = match &skill {
            Skill::PickPlace { obj, dest, .. } if held => {
                self.held = Some(obj.clone());
                // Within 2.5 cm of the drop spot: the lowering centres it on the way down.
                if self.drop_spot(scene, obj, dest).is_some_and(|s| over(s, 0.025)) { 5 } else { 3 }
            }
            Skill::OpenDrawer if !open && scene.fingers_touch("drawer") => 3,
            // A hand closing at the grasp point, before both fingers touch, goes on closing.
            Skill::PickPlace { .. } | Skill::OpenDrawer if !open => {
                let at_grasp = self.plan(scene, 1).is_some_and(|g| (g.goal - tcp).length() < 2.0 * g.tol);
                if at_grasp { 2 } else { 0 }
            }
            // Within 2.5 cm of the object (the exact reach waypoint is over it): the
            // demonstrator's reach ends within its tolerance of a waypoint jittered by up to 1.1 cm.
            Skill::PickPlace { .. } => usize::from(below_reach(&reach, 0.025)),
            Skill::OpenDrawer => usize::from(below_reach(&reach, 0.015)),
            Skill::PressButton => usize::from(below_reach(&reach, 0.015)),
            Skill::Push { obj, .. } => {
                // Low behind the cube with the fingers (1.25 cm either side of the TCP) still on its
                // back face: at or past the spot behind it and down at the pushing height, pushing.
                let stage = self.plan(scene, 1);
                match (scene.body(obj).map(|b| b.translation()), stage) {
                    (Some(p), Some(s)) if !open && (tcp.y - p.y).abs() < CUBE_HALF + 0.0125 && tcp.z < 0.06 && tcp.x < p.x => {
                        if tcp.x > s.goal.x - s.tol && tcp.z < s.goal.z + 0.01 { 2 } else { 1 }
                    }
                    _ => 0,
                }
            }
        };
        let mut index = entry;
        // On past the move waypoints already reached, never past the skill's last phase, nor
        // past a pull, whose waypoint moves with the hand (the next phase is probed on a copy:
        // planning a phase sets what is held).
        while !(matches!(skill, Skill::OpenDrawer) && index == 3) {
            match self.plan(scene, index) {
                Some(ph) if matches!(ph.action, Action::Move) && (ph.goal - tcp).length() < ph.tol && self.clone().plan(scene, index + 1).is_some() => index += 1,
                _ => break,
            }
        }
        self.phase_index = index;
        self.phase = None;
    }

    /// The noiseless command the last [`Expert::act`] computed, before the executed action's
    /// noise: what a demonstration records as the label (DART), so the policy learns the
    /// correction from the state the noise led to, not the noise.
    pub fn label(&self) -> [f32; ACTION_DIM] {
        self.label
    }

    /// The subtask being worked on (`finish` once the plan is through).
    pub fn subtask(&self) -> &str {
        self.phase.as_ref().map_or("finish", |p| p.subtask.as_str())
    }

    /// The reason the chain of thought gives for the current subtask.
    pub fn reason(&self) -> &str {
        self.phase.as_ref().map_or("every step of the instruction is done, so the arm can stay still.", |p| p.reason.as_str())
    }

    /// The object the expert means to be holding, if any.
    pub fn held(&self) -> Option<&str> {
        self.held.as_deref()
    }

    /// The episode's goals (the objects the chain of thought tags).
    pub fn goals(&self) -> &[Goal] {
        &self.goals
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether every skill has finished.
    pub fn done(&self) -> bool {
        self.done
    }

    /// The chain of thought for this tick: `<think>…</think><subtask>…</subtask>`.
    pub fn cot(&self, scene: &Scene) -> String {
        cot::write(self, scene)
    }

    /// Grasp noise: xy offset of precise waypoints, metres.
    fn jitter(&mut self, precise: bool) -> Vector {
        if self.exact {
            return Vector::ZERO;
        }
        let r = match (self.mode, precise) {
            (Mode::Perturbed, _) => 0.02,
            (_, true) => 0.002,
            (_, false) => 0.008,
        };
        Vector::new(self.rng.range(-r, r), self.rng.range(-r, r), 0.0)
    }

    /// The phase `index` of the current skill from the scene now, or `None` when the skill is done.
    fn plan(&mut self, scene: &Scene, index: usize) -> Option<Phase> {
        let skill = self.skills.get(self.skill)?.clone();
        let mv = |goal: Vector, yaw: f32, grip: f32, speed: f32, tol: f32, settle: u32, subtask: String, reason: String| Phase {
            action: Action::Move,
            goal,
            yaw,
            grip,
            speed,
            tol,
            settle,
            subtask,
            reason,
        };
        let wait = |ticks: u32, goal: Vector, yaw: f32, grip: f32, subtask: String, reason: String| Phase {
            action: Action::Wait(ticks),
            goal,
            yaw,
            grip,
            speed: 1.0,
            tol: 1.0,
            settle: 1,
            subtask,
            reason,
        };
        let here = scene.commanded_tcp().translation;
        match skill {
            Skill::PickPlace { obj, dest, into } => {
                let o = scene.body(&obj)?;
                let kind = scene.kind(&obj);
                let half = half_height(kind);
                // TCP above the object's centre by this much at the grasp: a cube just above its
                // middle (the pads' tips then clear the table by 3 mm), a can 1.2 cm above.
                let grasp_dz = if kind == Some(ObjectKind::Can) { 0.012 } else { 0.003 };
                let p = o.translation();
                let (n, d) = (display_name(&obj), display_name(&dest));
                let verb = if into { "in" } else { "on" };
                match index {
                    0 => {
                        self.yaw = grasp_yaw(scene, &obj, kind, quarter_turn(yaw_of(*o.rotation())));
                        self.held = None;
                        let g = Vector::new(p.x, p.y, (p.z + half + 0.08).max(0.12)) + self.jitter(false);
                        let why = if self.retries > 0 {
                            format!("the {n} is not {verb} the {d} yet, so the open gripper goes back above it.")
                        } else {
                            format!("the {n} stands free on the table, so the open gripper moves above it.")
                        };
                        Some(mv(g, self.yaw, -1.0, 1.0, 0.012, 1, format!("reach the {n}"), why))
                    }
                    1 => {
                        let g = Vector::new(p.x, p.y, p.z + grasp_dz) + self.jitter(true);
                        Some(mv(g, self.yaw, -1.0, 0.5, 0.004, 2, format!("grasp the {n}"), format!("the gripper is above the {n} and lowers around it.")))
                    }
                    2 => Some(wait(8, here, self.yaw, 1.0, format!("grasp the {n}"), format!("the fingers straddle the {n} and close on it."))),
                    3 => {
                        self.held = Some(obj.clone());
                        let g = Vector::new(here.x, here.y, CARRY_Z);
                        Some(mv(g, self.yaw, 1.0, 1.0, 0.02, 1, format!("lift the {n}"), format!("the {n} is held and is lifted clear of the table.")))
                    }
                    4 => {
                        let spot = self.drop_spot(scene, &obj, &dest)?;
                        // Turn the hand on the way: over a cube, so that the held cube's faces
                        // line up with the one below (a square stack stands); over the drawer,
                        // so that the palm's long axis runs along the drawer's front, clear of
                        // the cabinet.
                        let dest_body = scene.body(&dest)?;
                        let dest_kind = scene.kind(&dest);
                        match dest_kind {
                            Some(ObjectKind::Cube) => self.yaw += quarter_turn(yaw_of(*dest_body.rotation()) - self.yaw),
                            Some(ObjectKind::Drawer) => self.yaw = 0.0,
                            _ => {}
                        }
                        let g = Vector::new(spot.x, spot.y, CARRY_Z) + self.jitter(false) * 0.5;
                        Some(mv(g, self.yaw, 1.0, 1.0, 0.008, 1, format!("move the {n} to the {d}"), format!("the {d} is the destination, so the {n} is carried over it.")))
                    }
                    5 => {
                        let spot = self.drop_spot(scene, &obj, &dest)?;
                        let floor = self.release_floor(scene, &dest)?;
                        // TCP height that leaves the object's bottom 8 mm above the surface (5 mm
                        // above a cube, for a stack that lands square).
                        let gap = if dest.ends_with("cube") { 0.005 } else { 0.008 };
                        let z = floor + gap + half + grasp_dz;
                        let g = Vector::new(spot.x, spot.y, z) + self.jitter(true);
                        let what = if dest.ends_with("cube") { format!("stack the {n} on the {d}") } else { format!("place the {n} {verb} the {d}") };
                        Some(mv(g, self.yaw, 1.0, 0.5, 0.005, 2, what, format!("the {n} is over the {d} and is lowered {verb} it.")))
                    }
                    6 => {
                        self.held = None;
                        Some(wait(6, here, self.yaw, -1.0, format!("release the {n}"), format!("the {n} rests {verb} the {d}, so the fingers open.")))
                    }
                    7 => {
                        let g = Vector::new(here.x, here.y, CARRY_Z);
                        Some(mv(g, self.yaw, -1.0, 1.0, 0.03, 1, "move the gripper away".into(), format!("the {n} is {verb} the {d} and the gripper rises clear of it.")))
                    }
                    _ => None,
                }
            }
            Skill::Push { obj, from_x } => {
                let p = scene.body(&obj)?.translation();
                let n = display_name(&obj);
                match index {
                    0 => {
                        self.held = None;
                        let g = Vector::new(p.x - CUBE_HALF - 0.045, p.y, 0.10) + self.jitter(false) * 0.3;
                        Some(mv(g, 0.0, 1.0, 1.0, 0.01, 1, format!("move behind the {n}"), format!("the {n} must go toward the front, so the closed gripper moves behind it.")))
                    }
                    1 => {
                        let g = Vector::new(p.x - CUBE_HALF - 0.03, p.y, 0.028);
                        Some(mv(g, 0.0, 1.0, 0.6, 0.005, 1, format!("move behind the {n}"), format!("the gripper lowers to the table behind the {n}.")))
                    }
                    2 => {
                        let g = Vector::new(from_x + PUSH_MIN + 0.025 - CUBE_HALF - 0.01, p.y, 0.028);
                        Some(mv(g, 0.0, 1.0, 0.4, 0.005, 1, format!("push the {n} to the front"), format!("the gripper is behind the {n} and pushes it toward the front.")))
                    }
                    3 => {
                        let g = Vector::new(here.x - 0.04, here.y, 0.12);
                        Some(mv(g, 0.0, 1.0, 1.0, 0.03, 1, "move the gripper away".into(), format!("the {n} is at the front and the gripper backs away from it.")))
                    }
                    _ => None,
                }
            }
            Skill::OpenDrawer => {
                let (h, top) = handle_point(scene)?;
                match index {
                    0 => {
                        self.held = None;
                        let g = Vector::new(h.x, h.y, top + 0.05) + self.jitter(false) * 0.3;
                        Some(mv(g, 0.0, -1.0, 1.0, 0.01, 1, "reach the drawer handle".into(), "the drawer is closed and its handle stands in front of it, so the open gripper moves above the handle.".into()))
                    }
                    1 => {
                        // The post rises between the pads up to the palm, which sits 3.3 cm above
                        // the TCP: stop with the palm 6 mm above the post's top.
                        let g = Vector::new(h.x, h.y, top - 0.0334 + 0.006) + self.jitter(true);
                        Some(mv(g, 0.0, -1.0, 0.5, 0.004, 2, "grasp the drawer handle".into(), "the gripper is above the handle and lowers around it.".into()))
                    }
                    2 => Some(wait(8, here, 0.0, 1.0, "grasp the drawer handle".into(), "the fingers straddle the handle and close on it.".into())),
                    3 => {
                        self.held = Some("drawer".into());
                        let g = Vector::new(here.x - 0.125, here.y, here.z);
                        Some(mv(g, 0.0, 1.0, 0.5, 0.008, 1, "pull the drawer open".into(), "the handle is held, so pulling it toward the robot opens the drawer.".into()))
                    }
                    4 => {
                        self.held = None;
                        Some(wait(6, here, 0.0, -1.0, "release the drawer handle".into(), "the drawer is out, so the fingers let go of the handle.".into()))
                    }
                    5 => {
                        let g = Vector::new(here.x - 0.03, here.y, top + 0.06);
                        Some(mv(g, 0.0, -1.0, 1.0, 0.03, 1, "move the gripper away".into(), "the drawer is open and the gripper rises clear of the handle.".into()))
                    }
                    _ => None,
                }
            }
            Skill::PressButton => {
                let b = scene.body("button")?.translation();
                match index {
                    0 => {
                        self.held = None;
                        let g = Vector::new(b.x, b.y, 0.12) + self.jitter(false) * 0.3;
                        Some(mv(g, 0.0, 1.0, 1.0, 0.01, 1, "reach the button".into(), "the button is up, so the closed gripper moves above it.".into()))
                    }
                    1 => {
                        // Pads' tips 2.2 cm below the TCP; the cap's top 1 cm above its centre.
                        let g = Vector::new(b.x, b.y, 0.045 + 0.022 - 0.012);
                        Some(mv(g, 0.0, 1.0, 0.4, 0.003, 2, "press the button".into(), "the gripper is over the button and pushes its cap down.".into()))
                    }
                    2 => {
                        let g = Vector::new(here.x, here.y, 0.12);
                        Some(mv(g, 0.0, 1.0, 1.0, 0.03, 1, "move the gripper away".into(), "the button was pressed and the gripper rises off it.".into()))
                    }
                    _ => None,
                }
            }
        }
    }

    /// Where over `dest` to release `obj`, world xy: the centre, or for a basket holding another
    /// object, the free end of its long axis.
    fn drop_spot(&self, scene: &Scene, obj: &str, dest: &str) -> Option<Vector> {
        let d = *scene.body(dest)?.position();
        let kind = scene.kind(dest);
        match kind {
            Some(ObjectKind::Basket) => {
                let candidates = [-0.04f32, 0.04, 0.0].map(|x| d.transform_point(Vector::new(x, 0.0, 0.0)));
                let others: Vec<Vector> = scene
                    .named_bodies()
                    .iter()
                    .filter(|b| matches!(b.kind, Some(ObjectKind::Cube | ObjectKind::Can)) && b.name != obj)
                    .map(|b| scene.bodies()[b.handle].translation())
                    .collect();
                let clearance = |c: &Vector| others.iter().map(|o| crate::mathx::hypot(o.x - c.x, o.y - c.y)).fold(f32::MAX, f32::min);
                candidates.into_iter().max_by(|a, b| clearance(a).total_cmp(&clearance(b)))
            }
            Some(ObjectKind::Drawer) => Some(d.transform_point(Vector::new(-0.03, 0.0, 0.0))),
            _ => Some(d.translation),
        }
    }

    /// The height of the surface an object is released onto, metres.
    fn release_floor(&self, scene: &Scene, dest: &str) -> Option<f32> {
        let d = scene.body(dest)?.translation();
        let kind = scene.kind(dest)?;
        Some(match kind {
            ObjectKind::Plate => d.z + 0.006,
            ObjectKind::Cube => d.z + CUBE_HALF,
            ObjectKind::Can => d.z + CAN_HALF_HEIGHT,
            // Released above the rim: the open pads would not fit inside the bowl.
            ObjectKind::Bowl => d.z + 0.055,
            // Dropped from 2 cm above the floor: the palm (3.3 cm above the TCP, 20 cm long) then
            // clears the rims of the basket and of the drawer.
            ObjectKind::Basket => d.z + 0.03,
            ObjectKind::Drawer => d.z - 0.028 + 0.012,
            ObjectKind::Cabinet | ObjectKind::Button => return None,
        })
    }

    /// The next action, from the measured TCP and the privileged scene state.
    ///
    /// 1. Start the next phase (or skill) if the current one is done.
    /// 2. Step toward its waypoint: proportional, at most full scale, with its gripper command.
    /// 3. Keep that as the label ([`Expert::label`]), then add the noise to what is executed.
    pub fn act(&mut self, scene: &Scene) -> [f32; ACTION_DIM] {
        if self.phase.is_none() && !self.done {
            self.advance(scene);
        }
        let tcp = scene.tcp_pose();
        let Some(ph) = self.phase.clone() else {
            let g = if scene.gripper_closed() { 1.0 } else { -1.0 };
            self.label = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g];
            return self.label;
        };
        let err = ph.goal - tcp.translation;
        let rot = rotation_error(hand_down(ph.yaw), tcp.rotation);
        if err.length() < ph.tol && rot.length() < 0.03 {
            self.settled += 1;
        } else {
            self.settled = 0;
        }
        let mut a = proportional_step(err, rot, ph.speed * self.speed, ph.grip);
        self.ticks += 1;
        if ph.subtask.starts_with("move the") && ph.grip > 0.0 && self.held.is_some() {
            self.carry_ticks += 1;
            if self.drop_at.is_some_and(|t| self.carry_ticks >= t) {
                a[6] = -1.0;
                self.held = None;
                if let Some(p) = self.phase.as_mut() {
                    p.grip = -1.0;
                }
            }
        }
        self.label = a;
        let noise = self.noise.unwrap_or_else(|| self.mode.default_noise());
        for v in a.iter_mut().take(3) {
            *v = (*v + noise * self.rng.normal()).clamp(-1.0, 1.0);
        }
        if ph.subtask == "press the button" {
            self.pressed = self.pressed.max(button_depth(scene));
        }
        let finished = match ph.action {
            Action::Wait(n) => self.ticks >= n,
            Action::Move => {
                let pressed = ph.subtask == "press the button" && button_depth(scene) >= BUTTON_PRESS_MIN + 0.001;
                self.settled >= ph.settle || pressed || self.ticks > 120
            }
        };
        if self.dropped(scene) {
            self.retry(scene);
        } else if finished {
            if self.check_failed(scene) {
                self.retry(scene);
            } else {
                self.phase = None;
                self.phase_index += 1;
                self.advance(scene);
            }
        }
        a
    }

    fn advance(&mut self, scene: &Scene) {
        loop {
            if self.skill >= self.skills.len() {
                self.done = true;
                return;
            }
            match self.plan(scene, self.phase_index) {
                Some(p) => {
                    self.phase = Some(p);
                    self.ticks = 0;
                    self.settled = 0;
                    return;
                }
                None => {
                    self.skill += 1;
                    self.phase_index = 0;
                    self.retries = 0;
                    self.pressed = 0.0;
                }
            }
        }
    }

    /// Whether retries are allowed now (nominal mode, attempts left).
    fn may_retry(&self) -> bool {
        self.mode == Mode::Nominal && self.retries < MAX_RETRIES
    }

    /// Starts the current skill over.
    fn retry(&mut self, scene: &Scene) {
        self.retries += 1;
        self.held = None;
        self.pressed = 0.0;
        self.phase = None;
        self.phase_index = 0;
        self.advance(scene);
    }

    /// During a carry or a lowering: the object fell out of the gripper.
    fn dropped(&self, scene: &Scene) -> bool {
        if !self.may_retry() {
            return false;
        }
        let Some(Skill::PickPlace { obj, .. }) = self.skills.get(self.skill) else { return false };
        if !(self.phase_index == 4 || self.phase_index == 5) {
            return false;
        }
        let low = scene.body(obj).is_some_and(|b| b.translation().z < CARRY_Z - 0.1);
        self.phase_index == 4 && low && !scene.any_finger_touches(obj)
    }

    /// At a checkpoint (the phase that just finished): whether the skill failed and may be retried.
    fn check_failed(&self, scene: &Scene) -> bool {
        if !self.may_retry() {
            return false;
        }
        let goal_fails = || self.skill_goals.get(self.skill).cloned().flatten().is_some_and(|g| !g.holds(scene));
        match self.skills.get(self.skill) {
            // After the lift: is the object in the gripper and off the table?
            Some(Skill::PickPlace { obj, .. }) if self.phase_index == 3 => {
                let up = scene.body(obj).is_some_and(|b| b.translation().z > CARRY_Z - 0.1);
                !(up && scene.any_finger_touches(obj))
            }
            Some(Skill::PickPlace { .. }) if self.phase_index == 7 => goal_fails(),
            Some(Skill::Push { .. }) if self.phase_index == 3 => goal_fails(),
            Some(Skill::OpenDrawer) if self.phase_index == 5 => goal_fails(),
            Some(Skill::PressButton) if self.phase_index == 1 => self.pressed < BUTTON_PRESS_MIN,
            _ => false,
        }
    }
}
