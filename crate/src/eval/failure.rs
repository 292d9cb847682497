//! How a failed episode failed: the first of its goals that does not hold at the end, and how far
//! the hand got with that goal's object (reached it, grasped it, lifted it), from the scene seen
//! tick by tick. `vla-lab eval --failures` prints the counts by suite beside the usual table:
//! the same episodes, outcomes and hashes as without it (tested), so a count pairs with the
//! report it came with.

use super::report::EpisodeResult;
use super::{Observer, TickView};
use crate::scene::layout::ObjectKind;
use crate::tasks::{Goal, Instance};

/// The hand has reached an object when the TCP comes this close to the object's centre, metres
/// (the open fingers leave ±1.75 cm of slack around a 4.5 cm cube).
pub const REACH_M: f32 = 0.04;
/// An object is lifted once its centre rises this far above where it started, metres.
pub const LIFT_M: f32 = 0.03;
/// A lifted object that ends within this far of its destination's centre, horizontally, was
/// released at its target, metres (the basket's inner half-width is about 7 cm).
pub const AT_TARGET_M: f32 = 0.08;

/// The way an episode failed, by the first goal that does not hold at its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// It ended with an error (a physics divergence, an empty chunk).
    Error,
    /// The goal held at some tick and not at the end (placed, then knocked or carried off).
    Undone,
    /// The goal's object was never grasped, and an object no goal names was.
    WrongObject,
    /// The hand never came within [`REACH_M`] of the goal's object, and came that close to a
    /// cube or can no goal names (without grasping it).
    OtherReached,
    /// The hand never came within [`REACH_M`] of any cube or can, but was above its object
    /// (within [`REACH_M`] of it horizontally): it did not come down.
    AboveTarget,
    /// The hand never came within [`REACH_M`] of any cube or can, nor above its object, but above
    /// another.
    AboveOther,
    /// The hand came within [`REACH_M`] of no cube or can, nor above one.
    NotReached,
    /// Reached, never grasped by both fingers.
    NotGrasped,
    /// Grasped, never lifted [`LIFT_M`].
    NotLifted,
    /// Lifted, the goal never held, and still in both fingers at the end.
    StillHeld,
    /// Lifted, the goal never held, released within [`AT_TARGET_M`] of another bowl, plate,
    /// basket or drawer than its destination (the instruction's second object not followed).
    OtherDestination,
    /// Lifted, the goal never held, released more than [`AT_TARGET_M`] from its destination and
    /// from every other.
    Dropped,
    /// Lifted, the goal never held, released within [`AT_TARGET_M`] of its destination (on the
    /// rim, beside the plate, off-centre).
    Beside,
    /// A drawer, button or push goal that never held, nothing wrong grasped.
    FixtureNotDone,
}

impl Failure {
    /// Every class, in the order the command prints them.
    pub const ALL: [Failure; 14] = [
        Failure::WrongObject,
        Failure::OtherReached,
        Failure::AboveTarget,
        Failure::AboveOther,
        Failure::NotReached,
        Failure::NotGrasped,
        Failure::NotLifted,
        Failure::StillHeld,
        Failure::OtherDestination,
        Failure::Dropped,
        Failure::Beside,
        Failure::Undone,
        Failure::FixtureNotDone,
        Failure::Error,
    ];

    /// The class as the command prints it.
    pub fn label(self) -> &'static str {
        match self {
            Failure::Error => "error",
            Failure::Undone => "placed then undone",
            Failure::WrongObject => "wrong object grasped",
            Failure::OtherReached => "another object reached",
            Failure::AboveTarget => "above its object, not lowered",
            Failure::AboveOther => "above another object",
            Failure::NotReached => "no object reached",
            Failure::NotGrasped => "reached, not grasped",
            Failure::NotLifted => "grasped, not lifted",
            Failure::StillHeld => "lifted, still held at the end",
            Failure::OtherDestination => "lifted, released at another destination",
            Failure::Dropped => "lifted, dropped away from any destination",
            Failure::Beside => "lifted, released at its target, not placed",
            Failure::FixtureNotDone => "drawer/button/push not done",
        }
    }
}

/// What the hand did with one object over an episode.
#[derive(Debug, Clone)]
struct Handled {
    name: String,
    z0: f32,
    nearest: f32,
    /// The nearest horizontally (the hand above it).
    nearest_xy: f32,
    grasped: bool,
    lifted: bool,
    /// Where it was and whether both fingers held it, at the last tick.
    last_xy: [f32; 2],
    held: bool,
}

/// A body a goal names, or a bowl, plate, basket or drawer of the layout: where it was at the
/// last tick.
#[derive(Debug, Clone)]
struct Place {
    name: String,
    /// Horizontal position (`None` for a named body the scene does not hold).
    xy: Option<[f32; 2]>,
    /// Whether it is a bowl, plate, basket or drawer (a destination something can be released at).
    receptacle: bool,
}

/// Follows one episode's scene tick by tick: every graspable object's nearest approach, grasp and
/// lift, and which goals ever held. As an [`Observer`] of [`super::run_all_observed`] it
/// concludes with the episode's [`Diagnosed`].
#[derive(Debug, Clone)]
pub struct Tracker {
    goals: Vec<Goal>,
    named: Vec<String>,
    /// The named bodies and the layout's receptacles, each once.
    places: Vec<Place>,
    objects: Vec<Handled>,
    ever: Vec<bool>,
    last: Vec<bool>,
}

impl Tracker {
    /// A tracker for `instance`'s episode, before its first tick.
    pub fn new(instance: &Instance) -> Self {
        let objects = instance
            .layout
            .objects
            .iter()
            .filter(|o| matches!(o.kind, ObjectKind::Cube | ObjectKind::Can))
            .map(|o| Handled { name: o.name.clone(), z0: o.position[2], nearest: f32::INFINITY, nearest_xy: f32::INFINITY, grasped: false, lifted: false, last_xy: [o.position[0], o.position[1]], held: false })
            .collect();
        let n = instance.goals.len();
        let named = crate::expert::cot::relevant(&instance.goals);
        let receptacle = |k: ObjectKind| matches!(k, ObjectKind::Bowl | ObjectKind::Plate | ObjectKind::Basket | ObjectKind::Drawer);
        let mut places: Vec<Place> = instance
            .layout
            .objects
            .iter()
            .filter(|o| receptacle(o.kind))
            .map(|o| Place { name: o.name.clone(), xy: Some([o.position[0], o.position[1]]), receptacle: true })
            .collect();
        for name in &named {
            if !places.iter().any(|p| &p.name == name) {
                places.push(Place { name: name.clone(), xy: None, receptacle: false });
            }
        }
        Self { goals: instance.goals.clone(), named, places, objects, ever: vec![false; n], last: vec![false; n] }
    }

    /// Takes in the scene and the goal monitor after a tick.
    pub fn observe(&mut self, view: &TickView<'_>) {
        let scene = view.scene;
        let tcp = scene.tcp_pose().translation;
        for o in &mut self.objects {
            let Some(body) = scene.body(&o.name) else { continue };
            let p = body.translation();
            o.nearest = o.nearest.min((p - tcp).length());
            o.nearest_xy = o.nearest_xy.min((p - tcp).truncate().length());
            o.held = scene.fingers_touch(&o.name);
            o.grasped |= o.held;
            o.lifted |= o.grasped && p.z >= o.z0 + LIFT_M;
            o.last_xy = [p.x, p.y];
        }
        for p in &mut self.places {
            if let Some(b) = scene.body(&p.name) {
                p.xy = Some([b.translation().x, b.translation().y]);
            }
        }
        // The monitor's state: the goals as the episode's success sees them (the button latched).
        for (i, (_, now)) in view.monitor.state().enumerate() {
            self.ever[i] |= now;
            self.last[i] = now;
        }
    }

    /// How the episode failed (`None` where every goal held at the last tick observed), and the
    /// index of the goal it failed at.
    pub fn failure(&self, error: bool) -> Option<(Failure, usize)> {
        if error {
            let g = self.last.iter().position(|&h| !h).unwrap_or(0);
            return Some((Failure::Error, g));
        }
        let g = self.last.iter().position(|&h| !h)?;
        if self.ever[g] {
            return Some((Failure::Undone, g));
        }
        let (target, destination) = match &self.goals[g] {
            Goal::On { obj, support: d } | Goal::In { obj, container: d } => (Some(obj), Some(d)),
            _ => (None, None),
        };
        let destination_xy = destination.and_then(|d| self.places.iter().find(|p| &p.name == d)).and_then(|p| p.xy);
        let near = |o: &Handled, d: [f32; 2]| ((o.last_xy[0] - d[0]).powi(2) + (o.last_xy[1] - d[1]).powi(2)).sqrt() <= AT_TARGET_M;
        let at_target = |o: &Handled| destination_xy.is_some_and(|d| near(o, d));
        let at_other = |o: &Handled| self.places.iter().any(|p| p.receptacle && Some(&p.name) != destination && p.xy.is_some_and(|xy| near(o, xy)));
        let handled = |n: &str| self.objects.iter().find(|o| o.name == n);
        let others = || self.objects.iter().filter(|o| !self.named.contains(&o.name));
        let wrong = others().any(|o| o.grasped);
        let class = match target.and_then(|t| handled(t)) {
            Some(t) if !t.grasped && wrong => Failure::WrongObject,
            Some(t) if t.nearest > REACH_M && others().any(|o| o.nearest <= REACH_M) => Failure::OtherReached,
            Some(t) if t.nearest > REACH_M && t.nearest_xy <= REACH_M => Failure::AboveTarget,
            Some(t) if t.nearest > REACH_M && others().any(|o| o.nearest_xy <= REACH_M) => Failure::AboveOther,
            Some(t) if t.nearest > REACH_M => Failure::NotReached,
            Some(t) if !t.grasped => Failure::NotGrasped,
            Some(t) if !t.lifted => Failure::NotLifted,
            Some(t) if t.held => Failure::StillHeld,
            Some(t) if at_target(t) => Failure::Beside,
            Some(t) if at_other(t) => Failure::OtherDestination,
            Some(_) => Failure::Dropped,
            None if wrong => Failure::WrongObject,
            None => Failure::FixtureNotDone,
        };
        Some((class, g))
    }
}

/// One episode's result, and for a failure its class and the index of the goal it failed at.
pub type Diagnosed = (EpisodeResult, Option<(Failure, usize)>);

impl Observer for Tracker {
    type Out = Option<(Failure, usize)>;
    fn tick(&mut self, view: &TickView<'_>) {
        self.observe(view);
    }
    /// `None` for a success; for a failure its class and goal.
    fn finish(self, result: &EpisodeResult) -> Option<(Failure, usize)> {
        if result.success { None } else { self.failure(result.error.is_some()) }
    }
}

/// The failures of one suite by class, and how many of them came at a goal after the first.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct SuiteFailures {
    /// The suite's name.
    pub suite: String,
    /// Episodes run.
    pub episodes: usize,
    /// Failures by class, in [`Failure::ALL`]'s order.
    pub counts: [usize; 14],
    /// Failures at the second goal or later.
    pub later_goal: usize,
}

/// Counts `diagnosed` by suite, in the order the suites first appear.
pub fn by_suite(diagnosed: &[Diagnosed]) -> Vec<SuiteFailures> {
    let mut out: Vec<SuiteFailures> = Vec::new();
    for (r, f) in diagnosed {
        let name = r.suite.name();
        let row = match out.iter().position(|s| s.suite == name) {
            Some(k) => &mut out[k],
            None => {
                out.push(SuiteFailures { suite: name.into(), ..SuiteFailures::default() });
                out.last_mut().expect("just pushed")
            }
        };
        row.episodes += 1;
        if let Some((class, goal)) = f {
            let k = Failure::ALL.iter().position(|c| c == class).expect("every class is in ALL");
            row.counts[k] += 1;
            row.later_goal += usize::from(*goal > 0);
        }
    }
    out
}

/// One suite's line as `eval --failures` prints it.
pub fn line(s: &SuiteFailures) -> String {
    let failed: usize = s.counts.iter().sum();
    let classes: Vec<String> = Failure::ALL.iter().zip(&s.counts).map(|(c, n)| format!("{} {n}", c.label())).collect();
    format!("failures {:<8} {failed} of {}: {}; at a later goal {}", s.suite, s.episodes, classes.join(", "), s.later_goal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::policy::{ExpertPolicy, NoopPolicy};
    use crate::eval::{Policy, run_all_observed, run_episode};
    use crate::scene::Perturbation;
    use crate::Result;
    use crate::expert::Mode;
    use crate::tasks::{Suite, find};

    fn expert(mode: Mode) -> ExpertPolicy {
        let mut p = ExpertPolicy::default();
        p.mode = Some(mode);
        p
    }

    fn diagnose(policy: &mut dyn Policy, suite: Suite, task: usize, init: usize) -> Diagnosed {
        let inst = find(suite, task).unwrap().instance(init).unwrap();
        let seed = crate::eval::episode_seed(0, suite, task, init);
        let mut tracker = Tracker::new(&inst);
        let r = run_episode(&inst, policy, Perturbation::default(), seed, &mut |v| tracker.observe(v));
        let f = tracker.finish(&r);
        (r, f)
    }

    #[test]
    fn the_classes_name_what_the_scripted_failures_do() {
        // Object suite, task 0: pick one cube, place it in the basket.
        // The nominal expert succeeds: no failure.
        let (r, f) = diagnose(&mut ExpertPolicy::default(), Suite::Object, 0, 0);
        assert!(r.success && f.is_none(), "{r:?} {f:?}");
        // Holding still never reaches the object.
        assert_eq!(diagnose(&mut NoopPolicy, Suite::Object, 0, 0).1, Some((Failure::NotReached, 0)));
        // The expert moving another object than the instruction names: a wrong object, on
        // every state tried.
        for init in 0..4 {
            let mut wrong = expert(Mode::WrongTarget);
            let (r, f) = diagnose(&mut wrong, Suite::Object, 0, init);
            assert!(!r.success);
            assert_eq!(f, Some((Failure::WrongObject, 0)), "state {init}");
        }
        // Opening the gripper 2–7 ticks into the first carry: reached, and lifted then not
        // placed, or (the fingers opened before they had closed on it) not grasped.
        let mut placed_not = 0;
        for init in 0..6 {
            let (r, f) = diagnose(&mut expert(Mode::EarlyRelease), Suite::Object, 0, init);
            assert!(!r.success);
            assert!(matches!(f, Some((Failure::Dropped | Failure::OtherDestination | Failure::NotGrasped, 0))), "state {init}: {f:?}");
            placed_not += usize::from(matches!(f, Some((Failure::Dropped | Failure::OtherDestination, 0))));
        }
        assert!(placed_not >= 3, "only {placed_not} of 6 early releases were lifted");
        // A drawer task held still: a fixture goal not done.
        let drawer = (0..crate::tasks::TASKS_PER_SUITE).find(|&t| find(Suite::Goal, t).unwrap().instance(0).unwrap().goals == vec![Goal::DrawerOpen]).expect("a drawer task");
        assert_eq!(diagnose(&mut NoopPolicy, Suite::Goal, drawer, 0).1, Some((Failure::FixtureNotDone, 0)));
    }

    #[test]
    fn an_unreached_object_is_told_apart_by_where_the_hand_went_instead() {
        // Object suite task 0 (the red cube into the basket), its tracker's records set by hand.
        let inst = find(Suite::Object, 0).unwrap().instance(0).unwrap();
        let mut t = Tracker::new(&inst);
        t.ever = vec![false];
        t.last = vec![false];
        let set = |t: &mut Tracker, name: &str, nearest: f32, grasped: bool, lifted: bool| {
            let o = t.objects.iter_mut().find(|o| o.name == name).unwrap();
            (o.nearest, o.nearest_xy, o.grasped, o.lifted) = (nearest, nearest.min(o.nearest_xy), grasped, lifted);
        };
        for o in &mut t.objects {
            (o.nearest, o.nearest_xy) = (0.2, 0.2);
        }
        assert_eq!(t.failure(false), Some((Failure::NotReached, 0)));
        // Hovering 10 cm above an object: above another, then above its own.
        let above = |t: &mut Tracker, name: &str, xy: f32| t.objects.iter_mut().find(|o| o.name == name).unwrap().nearest_xy = xy;
        above(&mut t, "blue_cube", REACH_M + 0.005);
        assert_eq!(t.failure(false), Some((Failure::NotReached, 0)), "just outside above another");
        above(&mut t, "blue_cube", REACH_M - 0.005);
        assert_eq!(t.failure(false), Some((Failure::AboveOther, 0)));
        above(&mut t, "red_cube", 0.01);
        assert_eq!(t.failure(false), Some((Failure::AboveTarget, 0)), "above its own object outranks above another");
        above(&mut t, "red_cube", 0.2);
        set(&mut t, "green_cube", REACH_M + 0.005, false, false);
        assert_eq!(t.failure(false), Some((Failure::AboveOther, 0)), "just outside the reach of another, above it");
        set(&mut t, "green_cube", REACH_M - 0.005, false, false);
        assert_eq!(t.failure(false), Some((Failure::OtherReached, 0)));
        set(&mut t, "green_cube", 0.0, true, false);
        assert_eq!(t.failure(false), Some((Failure::WrongObject, 0)));
        set(&mut t, "red_cube", 0.01, false, false);
        assert_eq!(t.failure(false), Some((Failure::WrongObject, 0)), "its own object reached, another grasped");
        set(&mut t, "green_cube", 0.2, false, false);
        above(&mut t, "green_cube", 0.2);
        assert_eq!(t.failure(false), Some((Failure::NotGrasped, 0)));
        set(&mut t, "red_cube", 0.0, true, false);
        assert_eq!(t.failure(false), Some((Failure::NotLifted, 0)));
        set(&mut t, "red_cube", 0.0, true, true);
        // Lifted: still held at the end, else dropped away from the basket, else released at it.
        t.objects.iter_mut().find(|o| o.name == "red_cube").unwrap().held = true;
        assert_eq!(t.failure(false), Some((Failure::StillHeld, 0)));
        let place = |t: &mut Tracker, name: &str, xy: [f32; 2]| t.places.iter_mut().find(|p| p.name == name).unwrap_or_else(|| panic!("no place {name}")).xy = Some(xy);
        for p in &mut t.places {
            p.xy = Some([-1.0, -1.0]);
        }
        assert!(t.named.iter().any(|n| n == "basket"), "the goal's container is named");
        place(&mut t, "basket", [0.5, 0.2]);
        let red = t.objects.iter_mut().find(|o| o.name == "red_cube").unwrap();
        (red.held, red.last_xy) = (false, [0.5, 0.2 - AT_TARGET_M - 0.01]);
        assert_eq!(t.failure(false), Some((Failure::Dropped, 0)));
        assert!(t.places.iter().any(|p| p.name == "plate" && p.receptacle), "the scene has a plate");
        place(&mut t, "plate", [0.5, 0.2 - AT_TARGET_M - 0.03]);
        assert_eq!(t.failure(false), Some((Failure::OtherDestination, 0)), "released 2 cm from the plate");
        t.objects.iter_mut().find(|o| o.name == "red_cube").unwrap().last_xy = [0.5, 0.2 - AT_TARGET_M + 0.01];
        assert_eq!(t.failure(false), Some((Failure::Beside, 0)));
        t.ever = vec![true];
        assert_eq!(t.failure(false), Some((Failure::Undone, 0)));
        assert_eq!(t.failure(true), Some((Failure::Error, 0)));
        t.last = vec![true];
        assert_eq!(t.failure(false), None, "every goal holds");
    }

    #[test]
    fn diagnosed_runs_give_run_alls_results_and_count_them_by_suite() {
        let plan = crate::eval::plan(&[Suite::Object, Suite::Goal], Some(&[0]), 2, 0);
        let make = || -> Result<Box<dyn Policy>> { Ok(Box::new(expert(Mode::WrongTarget))) };
        let plain = crate::eval::run_all(&plan, &make, Perturbation::default(), 2, &|_| {}).unwrap();
        let diagnosed = run_all_observed(&plan, &make, Perturbation::default(), 2, &|_| {}, &Tracker::new).unwrap();
        let same = |a: &EpisodeResult, b: &EpisodeResult| (a.success, a.steps, &a.hash) == (b.success, b.steps, &b.hash);
        assert!(plain.iter().zip(&diagnosed).all(|(a, (b, _))| same(a, b)));
        let unwatched = run_all_observed(&plan, &make, Perturbation::default(), 1, &|_| {}, &|_| None::<Tracker>).unwrap();
        assert!(plain.iter().zip(&unwatched).all(|(a, (b, f))| same(a, b) && f.is_none()), "no tracker: the same episodes, no diagnosis");
        let rows = by_suite(&diagnosed);
        assert_eq!(rows.iter().map(|r| (r.suite.as_str(), r.episodes)).collect::<Vec<_>>(), [("object", 2), ("goal", 2)]);
        for (row, suite) in rows.iter().zip([Suite::Object, Suite::Goal]) {
            let failed = diagnosed.iter().filter(|(r, f)| r.suite == suite && f.is_some()).count();
            assert_eq!(row.counts.iter().sum::<usize>(), failed);
        }
        assert_eq!(rows[0].counts[0], 2, "both object episodes grasp the wrong object: {rows:?}");
        assert!(line(&rows[0]).starts_with("failures object   2 of 2: wrong object grasped 2, another object reached 0, above its object, not lowered 0, above another object 0, no object reached 0, reached, not grasped 0, grasped, not lifted 0, lifted, still held at the end 0, lifted, released at another destination 0, lifted, dropped away from any destination 0, lifted, released at its target, not placed 0, placed then undone 0"), "{}", line(&rows[0]));
    }
}
