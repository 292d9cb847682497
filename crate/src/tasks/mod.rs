//! The lab's benchmark: four LIBERO-like suites of ten tasks each (Liu et al. 2023, LIBERO), on
//! the rapier tabletop. A task is a language instruction, a list of steps (what the expert does
//! and what the success predicate checks), a layout family, 50 fixed initial states, and its
//! suite's step limit.
//!
//! - `spatial`: two identical red cubes; the one to move is named by where it is ("the red cube
//!   on the left", "the red cube next to the bowl").
//! - `object`: five graspables (three cubes, two cans); the one to move is named by what it is.
//! - `goal`: the default scene; ten different goals (put in, put on, stack, push, open the drawer,
//!   press the button).
//! - `long`: two-step compositions of the goal suite's goals.
//!
//! Directions are as seen in the agent-view image (the camera stands at +x looking back at the
//! robot): **left** is −y, **right** +y, **front** toward the camera (+x), **back** toward the
//! robot (−x).
//!
//! Initial states are derived, not stored: initial state `i` of a task is the layout drawn from a
//! seed that is a hash of (suite, task, i); spatial tasks redraw (deterministically) until the
//! relation that names their target holds with a margin, so that the instruction is never
//! ambiguous. The same (suite, task, i) gives the same layout on every run and target.

pub mod predicate;

pub use predicate::{Goal, Monitor};

use crate::scene::hash::TrajectoryHash;
use crate::scene::layout::{CAN_HALF_HEIGHT, CUBE_HALF, DEFAULT_MOVABLES, Layout, Movable, ObjectKind, RED};
use crate::{Error, Result};

/// Fixed initial states per task (LIBERO's 50): the evaluation's, indices 0–49.
pub const INIT_STATES: usize = 50;
/// Initial states per task reserved for demonstrations, indices `INIT_STATES..INIT_STATES +
/// DEMO_STATES`: drawn from the same distribution as the evaluation's (the same layout family and
/// seed hash, other indices), never one of them, so an evaluation measures generalisation to new
/// layouts, as LIBERO keeps its demonstrations apart from its evaluation states.
pub const DEMO_STATES: usize = 1000;
/// Demonstration states from this one on (`k ≥ SHARED_FROM`, index `INIT_STATES + k`) have
/// layouts shared by the tasks of a suite: state k's scene is the same under each of the suite's
/// instructions (where a spatial relation rejects the first draw, that task redraws its own).
/// `vla-lab data takeover --max-rollin 0 --first-state 500` records them as plain
/// demonstrations, so one image appears with several instructions and several answers: the
/// instruction must be read to fit them, which the per-task layouts never require at the first
/// frame (README, "Where the choice goes wrong").
pub const SHARED_FROM: usize = 500;
/// The task index the shared layouts' seeds hash in place of the task's own (no task has it).
const SHARED_TASK: u32 = 0x5EA7;
/// Tasks per suite.
pub const TASKS_PER_SUITE: usize = 10;
/// Tasks in all suites.
pub const TASKS: usize = TASKS_PER_SUITE * Suite::ALL.len();

/// A task suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Suite {
    /// The target named by where it is.
    Spatial,
    /// The target named by what it is.
    Object,
    /// One layout, different goals.
    Goal,
    /// Two-step compositions.
    Long,
}

impl Suite {
    /// All suites, in report order.
    pub const ALL: [Suite; 4] = [Suite::Spatial, Suite::Object, Suite::Goal, Suite::Long];

    /// Task `task`'s index over all suites, `0..TASKS` (suites in report order): the id the
    /// reasoner's KDE file stores per point.
    pub fn task_id(self, task: usize) -> usize {
        Suite::ALL.iter().position(|&s| s == self).expect("every suite is in ALL") * TASKS_PER_SUITE + task
    }

    /// The suite's name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Suite::Spatial => "spatial",
            Suite::Object => "object",
            Suite::Goal => "goal",
            Suite::Long => "long",
        }
    }

    /// Step limit, control ticks at 20 Hz: LIBERO's 220 / 280 / 300 / 520 (the `max_steps` of
    /// openvla's LIBERO evaluation), unchanged. The expert needs about half of each (see the
    /// README's table), so a policy has room to recover from a slip.
    pub fn max_steps(self) -> u32 {
        match self {
            Suite::Spatial => 220,
            Suite::Object => 280,
            Suite::Goal => 300,
            Suite::Long => 520,
        }
    }

    fn index(self) -> u64 {
        self as u64
    }

    /// Parses a suite name; `all` is handled by [`parse_suites`].
    pub fn parse(s: &str) -> Result<Self> {
        Suite::ALL
            .into_iter()
            .find(|x| x.name() == s)
            .ok_or_else(|| Error::invalid("suite", s, "expected one of: spatial, object, goal, long, all"))
    }
}

/// Parses `spatial|object|goal|long|all` or a comma-separated list of suites.
pub fn parse_suites(s: &str) -> Result<Vec<Suite>> {
    if s == "all" {
        return Ok(Suite::ALL.to_vec());
    }
    let mut out = Vec::new();
    for part in s.split(',') {
        let suite = Suite::parse(part.trim())?;
        if !out.contains(&suite) {
            out.push(suite);
        }
    }
    Ok(out)
}

/// Which objects a task's layouts hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// Two identical red cubes, a bowl, a plate and a basket.
    Spatial,
    /// Three cubes and two cans, a plate and a basket.
    Object,
    /// The default scene: three cubes, a bowl, a plate, a basket.
    Default,
}

const SPATIAL_MOVABLES: [Movable; 5] = [
    Movable { name: "basket", kind: ObjectKind::Basket, colour: [128, 86, 46], radius: 0.105, z: 0.0 },
    Movable { name: "plate", kind: ObjectKind::Plate, colour: [176, 200, 226], radius: 0.075, z: 0.006 },
    Movable { name: "bowl", kind: ObjectKind::Bowl, colour: [232, 222, 192], radius: 0.07, z: 0.0 },
    Movable { name: "red_cube_a", kind: ObjectKind::Cube, colour: RED, radius: 0.055, z: CUBE_HALF },
    Movable { name: "red_cube_b", kind: ObjectKind::Cube, colour: RED, radius: 0.055, z: CUBE_HALF },
];

const OBJECT_MOVABLES: [Movable; 7] = [
    Movable { name: "basket", kind: ObjectKind::Basket, colour: [128, 86, 46], radius: 0.105, z: 0.0 },
    Movable { name: "plate", kind: ObjectKind::Plate, colour: [176, 200, 226], radius: 0.075, z: 0.006 },
    Movable { name: "red_cube", kind: ObjectKind::Cube, colour: RED, radius: 0.05, z: CUBE_HALF },
    Movable { name: "green_cube", kind: ObjectKind::Cube, colour: [40, 165, 65], radius: 0.05, z: CUBE_HALF },
    Movable { name: "blue_cube", kind: ObjectKind::Cube, colour: [40, 85, 205], radius: 0.05, z: CUBE_HALF },
    Movable { name: "yellow_can", kind: ObjectKind::Can, colour: [225, 190, 40], radius: 0.05, z: CAN_HALF_HEIGHT },
    Movable { name: "white_can", kind: ObjectKind::Can, colour: [240, 240, 236], radius: 0.05, z: CAN_HALF_HEIGHT },
];

impl Family {
    fn movables(self) -> &'static [Movable] {
        match self {
            Family::Spatial => &SPATIAL_MOVABLES,
            Family::Object => &OBJECT_MOVABLES,
            Family::Default => &DEFAULT_MOVABLES,
        }
    }
}

/// How a spatial task names its red cube.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Relation {
    /// The one farther left in the image (smaller y).
    Left,
    /// The one farther right (larger y).
    Right,
    /// The one nearer the camera (larger x).
    Front,
    /// The one nearer the robot (smaller x).
    Back,
    /// The one nearer the named object.
    NextTo(&'static str),
}

/// Margins that make a relation unambiguous, metres: the two cubes differ by at least this much in
/// y (left/right), in x (front/back), or in distance to the landmark (next to).
pub const RELATION_MARGIN: [f32; 3] = [0.10, 0.08, 0.08];

/// Which object a step acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// A named object.
    Named(&'static str),
    /// One of the spatial suite's two red cubes, by relation.
    RedCube(Relation),
}

/// How an object ends up relative to its destination.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// On a plate or a cube.
    On,
    /// In a bowl, basket or the drawer.
    In,
}

/// One step of a task, as the instruction states it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Pick `what` up and put it on or in `dest`.
    Place {
        /// The object moved.
        what: Target,
        /// On or in.
        how: Placement,
        /// The destination object.
        dest: &'static str,
    },
    /// Push `what` at least [`predicate::PUSH_MIN`] toward the front.
    PushFront(&'static str),
    /// Open the drawer.
    OpenDrawer,
    /// Press the button.
    PressButton,
}

/// One task.
#[derive(Debug, Clone)]
pub struct Task {
    /// Its suite.
    pub suite: Suite,
    /// Index 0–9 within the suite.
    pub index: usize,
    /// The language instruction.
    pub instruction: String,
    /// What must happen, in order (the expert's plan; the predicate checks them all at once).
    pub steps: Vec<Step>,
    /// Which objects its layouts hold.
    pub family: Family,
}

/// A task resolved on one initial state: the layout, and the steps with concrete object names.
#[derive(Debug, Clone)]
pub struct Instance {
    /// Suite of the task.
    pub suite: Suite,
    /// Task index within the suite.
    pub task: usize,
    /// Initial-state index, 0–49.
    pub init: usize,
    /// The instruction.
    pub instruction: String,
    /// The layout the scene starts from.
    pub layout: Layout,
    /// The goals, with names resolved (the spatial suite's target picked by its relation).
    pub goals: Vec<Goal>,
    /// Step limit, ticks.
    pub max_steps: u32,
}

fn cube(colour: &str) -> &'static str {
    match colour {
        "red" => "red_cube",
        "green" => "green_cube",
        _ => "blue_cube",
    }
}

fn place(what: &'static str, how: Placement, dest: &'static str) -> Step {
    Step::Place { what: Target::Named(what), how, dest }
}

/// The display name of an object (`red_cube` → "red cube").
pub fn display_name(name: &str) -> String {
    let base = name.trim_end_matches("_a").trim_end_matches("_b");
    base.replace('_', " ")
}

fn step_phrase(step: &Step) -> String {
    match *step {
        Step::Place { what, how, dest } => {
            let w = match what {
                Target::Named(n) => format!("the {}", display_name(n)),
                Target::RedCube(r) => format!("the red cube {}", relation_phrase(r)),
            };
            match (how, dest) {
                (Placement::On, d) if d.ends_with("cube") => format!("stack {w} on the {}", display_name(d)),
                (Placement::On, d) => format!("put {w} on the {}", display_name(d)),
                (Placement::In, d) => format!("put {w} in the {}", display_name(d)),
            }
        }
        Step::PushFront(n) => format!("push the {} to the front", display_name(n)),
        Step::OpenDrawer => "open the drawer".into(),
        Step::PressButton => "press the button".into(),
    }
}

fn relation_phrase(r: Relation) -> String {
    match r {
        Relation::Left => "on the left".into(),
        Relation::Right => "on the right".into(),
        Relation::Front => "in front".into(),
        Relation::Back => "at the back".into(),
        Relation::NextTo(l) => format!("next to the {}", display_name(l)),
    }
}

fn task(suite: Suite, index: usize, family: Family, steps: Vec<Step>, instruction: Option<String>) -> Task {
    let instruction = instruction.unwrap_or_else(|| {
        let parts: Vec<String> = steps.iter().map(step_phrase).collect();
        parts.join(" and ")
    });
    Task { suite, index, instruction, steps, family }
}

/// The ten tasks of `suite`.
pub fn suite_tasks(suite: Suite) -> Vec<Task> {
    use Placement::{In, On};
    use Relation::*;
    match suite {
        Suite::Spatial => {
            let specs: [(Relation, Placement, &str); 10] = [
                (Left, On, "plate"),
                (Right, On, "plate"),
                (Front, On, "plate"),
                (Back, On, "plate"),
                (NextTo("bowl"), On, "plate"),
                (NextTo("basket"), On, "plate"),
                (Left, In, "bowl"),
                (Right, In, "basket"),
                (NextTo("plate"), In, "bowl"),
                (Front, In, "basket"),
            ];
            specs
                .iter()
                .enumerate()
                .map(|(i, &(r, how, dest))| {
                    let step = Step::Place { what: Target::RedCube(r), how, dest };
                    let verb = if how == On { "on" } else { "in" };
                    let text = format!("pick up the red cube {} and place it {verb} the {}", relation_phrase(r), display_name(dest));
                    task(suite, i, Family::Spatial, vec![step], Some(text))
                })
                .collect()
        }
        Suite::Object => {
            let objects = ["red_cube", "green_cube", "blue_cube", "yellow_can", "white_can"];
            let mut out = Vec::new();
            for (dest, how) in [("basket", In), ("plate", On)] {
                for o in objects {
                    let verb = if how == On { "on" } else { "in" };
                    let text = format!("pick up the {} and place it {verb} the {dest}", display_name(o));
                    out.push(task(suite, out.len(), Family::Object, vec![place(o, how, dest)], Some(text)));
                }
            }
            out
        }
        Suite::Goal => {
            let steps = [
                Step::OpenDrawer,
                Step::PressButton,
                place(cube("red"), In, "bowl"),
                place(cube("green"), On, "plate"),
                place(cube("blue"), In, "basket"),
                place(cube("red"), On, cube("green")),
                place(cube("blue"), On, cube("red")),
                Step::PushFront(cube("green")),
                place(cube("red"), On, "plate"),
                Step::PushFront(cube("blue")),
            ];
            steps.iter().enumerate().map(|(i, s)| task(suite, i, Family::Default, vec![*s], None)).collect()
        }
        Suite::Long => {
            let pairs: [[Step; 2]; 10] = [
                [Step::OpenDrawer, Step::PressButton],
                [place(cube("red"), In, "bowl"), place(cube("green"), On, "plate")],
                [place(cube("blue"), In, "basket"), Step::PressButton],
                [place(cube("red"), On, cube("green")), Step::OpenDrawer],
                [place(cube("green"), In, "bowl"), place(cube("blue"), On, "plate")],
                [Step::OpenDrawer, place(cube("red"), In, "drawer")],
                [place(cube("red"), On, "plate"), place(cube("blue"), In, "basket")],
                [Step::PressButton, place(cube("green"), In, "basket")],
                [place(cube("blue"), On, cube("red")), Step::PressButton],
                [place(cube("red"), In, "basket"), place(cube("green"), In, "basket")],
            ];
            pairs
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let text = if matches!(p[1], Step::Place { dest: "drawer", .. }) {
                        "open the drawer and put the red cube in it".to_string()
                    } else {
                        format!("{} and {}", step_phrase(&p[0]), step_phrase(&p[1]))
                    };
                    task(suite, i, Family::Default, p.to_vec(), Some(text))
                })
                .collect()
        }
    }
}

/// All 40 tasks, suite by suite.
pub fn all_tasks() -> Vec<Task> {
    Suite::ALL.iter().flat_map(|&s| suite_tasks(s)).collect()
}

/// The task `index` of `suite`, or an error naming the range.
pub fn find(suite: Suite, index: usize) -> Result<Task> {
    suite_tasks(suite)
        .into_iter()
        .nth(index)
        .ok_or_else(|| Error::invalid("task", index, format!("the {} suite has tasks 0–{}", suite.name(), TASKS_PER_SUITE - 1)))
}

impl Task {
    /// The layout seed of initial state `init` (before any spatial redraw): the task's own, or
    /// on the shared demonstration states ([`SHARED_FROM`]) the suite's.
    fn init_seed(&self, init: usize, attempt: u64) -> u64 {
        let mut h = TrajectoryHash::new();
        let task = if init >= INIT_STATES + SHARED_FROM { SHARED_TASK } else { self.index as u32 };
        for v in [0x7A5C_u32, self.suite.index() as u32, task, init as u32, attempt as u32] {
            h.add_u32(v);
        }
        h.value()
    }

    /// Resolves evaluation initial state `init` (0–49): its layout and the goals with concrete names.
    pub fn instance(&self, init: usize) -> Result<Instance> {
        if init >= INIT_STATES {
            return Err(Error::invalid("initial state", init, format!("expected 0–{}", INIT_STATES - 1)));
        }
        self.resolve_init(init)
    }

    /// Resolves demonstration initial state `k` (0–[`DEMO_STATES`]−1), whose index is
    /// `INIT_STATES + k`.
    pub fn demo_instance(&self, k: usize) -> Result<Instance> {
        if k >= DEMO_STATES {
            return Err(Error::invalid("demonstration state", k, format!("expected 0–{}", DEMO_STATES - 1)));
        }
        self.resolve_init(INIT_STATES + k)
    }

    /// Resolves initial state `init` of either range: 0–49 evaluation, then demonstrations.
    pub fn any_instance(&self, init: usize) -> Result<Instance> {
        if init >= INIT_STATES + DEMO_STATES {
            return Err(Error::invalid("initial state", init, format!("expected 0–{} (0–{} evaluation, then demonstration states)", INIT_STATES + DEMO_STATES - 1, INIT_STATES - 1)));
        }
        self.resolve_init(init)
    }

    fn resolve_init(&self, init: usize) -> Result<Instance> {
        for attempt in 0..1000 {
            let layout = Layout::sample_with(self.init_seed(init, attempt), self.family.movables());
            if let Some(goals) = self.resolve(&layout) {
                return Ok(Instance {
                    suite: self.suite,
                    task: self.index,
                    init,
                    instruction: self.instruction.clone(),
                    layout,
                    goals,
                    max_steps: self.suite.max_steps(),
                });
            }
        }
        unreachable!("1000 layouts without an unambiguous spatial relation: the relation margins should be reachable")
    }

    /// The goals with names resolved on `layout`, or `None` if a spatial relation is ambiguous.
    fn resolve(&self, layout: &Layout) -> Option<Vec<Goal>> {
        let mut goals = Vec::new();
        for step in &self.steps {
            goals.push(match *step {
                Step::Place { what, how, dest } => {
                    let obj = match what {
                        Target::Named(n) => n.to_string(),
                        Target::RedCube(r) => resolve_relation(layout, r)?,
                    };
                    match how {
                        Placement::On => Goal::On { obj, support: dest.to_string() },
                        Placement::In => Goal::In { obj, container: dest.to_string() },
                    }
                }
                Step::PushFront(n) => {
                    let from_x = layout.object(n).map(|o| o.position[0]).unwrap_or(0.0);
                    Goal::PushedFront { obj: n.to_string(), from_x }
                }
                Step::OpenDrawer => Goal::DrawerOpen,
                Step::PressButton => Goal::ButtonPressed,
            });
        }
        Some(goals)
    }
}

/// The name of the red cube that `r` picks out on `layout`, or `None` if the two are too close
/// to tell apart (see [`RELATION_MARGIN`]).
fn resolve_relation(layout: &Layout, r: Relation) -> Option<String> {
    let a = layout.object("red_cube_a")?;
    let b = layout.object("red_cube_b")?;
    let (pa, pb) = (a.position, b.position);
    let (score_a, score_b, margin) = match r {
        Relation::Left => (-pa[1], -pb[1], RELATION_MARGIN[0]),
        Relation::Right => (pa[1], pb[1], RELATION_MARGIN[0]),
        Relation::Front => (pa[0], pb[0], RELATION_MARGIN[1]),
        Relation::Back => (-pa[0], -pb[0], RELATION_MARGIN[1]),
        Relation::NextTo(l) => {
            let p = layout.object(l)?.position;
            let d = |q: [f32; 3]| crate::mathx::hypot(q[0] - p[0], q[1] - p[1]);
            (-d(pa), -d(pb), RELATION_MARGIN[2])
        }
    };
    if (score_a - score_b).abs() < margin {
        return None;
    }
    Some(if score_a > score_b { a.name.clone() } else { b.name.clone() })
}

/// One hash of every task's 50 initial states (object positions and yaws, bit for bit, and the
/// resolved goals): the golden file holds it, so native and wasm agree on all 2000 layouts.
pub fn initial_states_hash() -> Result<u64> {
    let mut h = TrajectoryHash::new();
    for t in all_tasks() {
        for init in 0..INIT_STATES {
            let inst = t.instance(init)?;
            for o in &inst.layout.objects {
                h.add_bytes(o.name.as_bytes());
                for v in [o.position[0], o.position[1], o.position[2], o.yaw] {
                    h.add_u32(v.to_bits());
                }
            }
            for g in &inst.goals {
                h.add_bytes(g.describe().as_bytes());
            }
        }
    }
    Ok(h.value())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forty_tasks_with_distinct_instructions() {
        let tasks = all_tasks();
        assert_eq!(tasks.len(), 40);
        for s in Suite::ALL {
            let t = suite_tasks(s);
            assert_eq!(t.len(), TASKS_PER_SUITE, "{}", s.name());
            let mut ins: Vec<&str> = t.iter().map(|t| t.instruction.as_str()).collect();
            ins.sort_unstable();
            ins.dedup();
            assert_eq!(ins.len(), TASKS_PER_SUITE, "{}: instructions repeat", s.name());
        }
        assert_eq!(tasks[0].instruction, "pick up the red cube on the left and place it on the plate");
        assert_eq!(find(Suite::Goal, 5).unwrap().instruction, "stack the red cube on the green cube");
        assert!(find(Suite::Goal, 10).is_err());
    }

    #[test]
    fn initial_states_are_fixed_and_spatial_targets_unambiguous() {
        let t = find(Suite::Spatial, 0).unwrap();
        let a = t.instance(7).unwrap();
        let b = t.instance(7).unwrap();
        assert_eq!(format!("{:?}", a.layout), format!("{:?}", b.layout));
        assert_ne!(format!("{:?}", a.layout), format!("{:?}", t.instance(8).unwrap().layout));
        for init in 0..INIT_STATES {
            let inst = t.instance(init).unwrap();
            let Goal::On { obj, .. } = &inst.goals[0] else { panic!("spatial task 0 places on the plate") };
            let other = if obj == "red_cube_a" { "red_cube_b" } else { "red_cube_a" };
            let (p, q) = (inst.layout.object(obj).unwrap().position, inst.layout.object(other).unwrap().position);
            assert!(q[1] - p[1] >= RELATION_MARGIN[0], "init {init}: the target should be the left cube by a margin");
        }
        assert!(t.instance(INIT_STATES).is_err());
    }

    #[test]
    fn shared_demonstration_states_share_the_suite_layout_and_the_others_do_not() {
        let layout = |task: usize, k: usize| format!("{:?}", find(Suite::Object, task).unwrap().demo_instance(k).unwrap().layout.objects);
        let k = SHARED_FROM + 3;
        assert_eq!(layout(0, k), layout(7, k), "object tasks 0 and 7 should share demonstration state {k}'s scene");
        assert_ne!(layout(0, k), layout(0, k + 1));
        assert_ne!(layout(0, 3), layout(7, 3), "below SHARED_FROM each task draws its own layout");
        // The shared scene answers differently per instruction: the tasks name different objects.
        let (a, b) = (find(Suite::Object, 0).unwrap().demo_instance(k).unwrap(), find(Suite::Object, 1).unwrap().demo_instance(k).unwrap());
        assert_ne!(format!("{:?}", a.goals), format!("{:?}", b.goals));
    }

    #[test]
    fn suites_parse() {
        assert_eq!(parse_suites("all").unwrap().len(), 4);
        assert_eq!(parse_suites("goal,long").unwrap(), vec![Suite::Goal, Suite::Long]);
        let e = parse_suites("spacial").unwrap_err().to_string();
        assert!(e.contains("spacial") && e.contains("spatial"), "{e}");
    }
}
