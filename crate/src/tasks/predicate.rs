//! Success predicates on geometry and contact, in LIBERO's style (its `On` is: above, in contact,
//! xy distance under a threshold). Every threshold is a named constant with its reason.
//!
//! A placed object must also be released: no finger touches it. LIBERO does not ask this; we do so
//! that an object held against its destination does not count.
//!
//! Evaluated every tick; an episode succeeds at the first tick where all of its task's goals hold
//! (LIBERO ends the episode there). The button is momentary (spring-loaded), so [`Monitor`]
//! latches "pressed" once seen; every other goal must hold at that tick.

use crate::scene::Scene;
use crate::scene::layout::{BUTTON_CAP, CUBE_HALF, DRAWER_CLOSED, ObjectKind};
use rapier3d::prelude::*;

/// `On` for a cube on a cube: centres within this xy distance, metres (LIBERO's 3 cm).
pub const ON_CUBE_XY: f32 = 0.03;
/// `On` for the plate: centre within this xy distance of the plate's, metres (the plate's radius
/// is 7 cm; a cube centred within 6 cm rests wholly on it).
pub const ON_PLATE_XY: f32 = 0.06;
/// The drawer counts as open when pulled out at least this far, metres (of its 14 cm travel).
pub const DRAWER_OPEN_MIN: f32 = 0.10;
/// The button counts as pressed when its cap is pushed down this far, metres (of 12 mm travel).
pub const BUTTON_PRESS_MIN: f32 = 0.008;
/// A pushed object must move at least this far toward the front (+x), metres.
pub const PUSH_MIN: f32 = 0.08;

/// Inner half extents of the containers (container frame), metres, and the height of the rim
/// above the container's origin: an object is in when its centre is inside these.
/// Basket: 17 × 13 cm outside, 5 mm walls, 8 cm tall.
const BASKET_INNER: [f32; 3] = [0.08, 0.06, 0.08];
/// Bowl: inner radius 5.3 cm, rim 5 cm.
const BOWL_INNER: [f32; 2] = [0.053, 0.05];
/// Drawer: 17 × 18 cm box, 8 cm deep, centred on its origin.
const DRAWER_INNER: [f32; 3] = [0.079, 0.084, 0.04];

/// One goal with concrete object names.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "goal", rename_all = "snake_case")]
pub enum Goal {
    /// `obj` rests on `support`: above it, touching it, centred on it, released.
    On {
        /// The object placed.
        obj: String,
        /// The plate or cube under it.
        support: String,
    },
    /// `obj` is inside `container` (bowl, basket, drawer), released.
    In {
        /// The object placed.
        obj: String,
        /// The container.
        container: String,
    },
    /// `obj` moved at least [`PUSH_MIN`] toward the front from `from_x`, on the table, released.
    PushedFront {
        /// The object pushed.
        obj: String,
        /// Its initial x, metres.
        from_x: f32,
    },
    /// The drawer is out by at least [`DRAWER_OPEN_MIN`].
    DrawerOpen,
    /// The button's cap went down by at least [`BUTTON_PRESS_MIN`] (latched).
    ButtonPressed,
}

fn pose(scene: &Scene, name: &str) -> Option<Pose> {
    scene.body(name).map(|b| *b.position())
}

impl Goal {
    /// A short description for the page and reports, e.g. `red cube in bowl`.
    pub fn describe(&self) -> String {
        use super::display_name as d;
        match self {
            Goal::On { obj, support } => format!("{} on {}", d(obj), d(support)),
            Goal::In { obj, container } => format!("{} in {}", d(obj), d(container)),
            Goal::PushedFront { obj, .. } => format!("{} pushed to the front", d(obj)),
            Goal::DrawerOpen => "drawer open".into(),
            Goal::ButtonPressed => "button pressed".into(),
        }
    }

    /// Whether the goal holds in `scene` now (the button: whether it is down now).
    pub fn holds(&self, scene: &Scene) -> bool {
        match self {
            Goal::On { obj, support } => on(scene, obj, support),
            Goal::In { obj, container } => inside(scene, obj, container),
            Goal::PushedFront { obj, from_x } => {
                let Some(p) = pose(scene, obj) else { return false };
                p.translation.x - from_x >= PUSH_MIN && p.translation.z < CUBE_HALF + 0.01 && !scene.any_finger_touches(obj)
            }
            Goal::DrawerOpen => drawer_extension(scene) >= DRAWER_OPEN_MIN,
            Goal::ButtonPressed => button_depth(scene) >= BUTTON_PRESS_MIN,
        }
    }
}

/// How far the drawer is pulled out, metres.
pub fn drawer_extension(scene: &Scene) -> f32 {
    pose(scene, "drawer").map_or(0.0, |p| drawer_extension_at(p.translation.x))
}

/// The drawer's extension when its body is at `x`, metres.
pub fn drawer_extension_at(x: f32) -> f32 {
    DRAWER_CLOSED[0] - x
}

/// How far the button's cap is pushed down, metres.
pub fn button_depth(scene: &Scene) -> f32 {
    pose(scene, "button").map_or(0.0, |p| button_depth_at(p.translation.z))
}

/// The button cap's depth when its body is at height `z`, metres.
pub fn button_depth_at(z: f32) -> f32 {
    BUTTON_CAP[2] - z
}

fn on(scene: &Scene, obj: &str, support: &str) -> bool {
    let (Some(a), Some(s), Some(ha), Some(hs)) = (pose(scene, obj), pose(scene, support), scene.handle(obj), scene.handle(support)) else {
        return false;
    };
    let kind = scene.kind(support);
    let xy_max = if kind == Some(ObjectKind::Plate) { ON_PLATE_XY } else { ON_CUBE_XY };
    let d = a.translation - s.translation;
    d.z > 0.0 && crate::mathx::hypot(d.x, d.y) < xy_max && scene.touching(ha, hs) && !scene.any_finger_touches(obj)
}

fn inside(scene: &Scene, obj: &str, container: &str) -> bool {
    let (Some(a), Some(c)) = (pose(scene, obj), pose(scene, container)) else { return false };
    let local = c.inverse_transform_point(a.translation);
    let kind = scene.kind(container);
    let within = match kind {
        Some(ObjectKind::Basket) => local.x.abs() < BASKET_INNER[0] && local.y.abs() < BASKET_INNER[1] && local.z > 0.0 && local.z < BASKET_INNER[2],
        Some(ObjectKind::Bowl) => crate::mathx::hypot(local.x, local.y) < BOWL_INNER[0] && local.z > 0.0 && local.z < BOWL_INNER[1],
        Some(ObjectKind::Drawer) => {
            local.x.abs() < DRAWER_INNER[0] && local.y.abs() < DRAWER_INNER[1] && local.z > -DRAWER_INNER[2] && local.z < DRAWER_INNER[2]
        }
        _ => false,
    };
    within && !scene.any_finger_touches(obj)
}

/// Tracks an episode's goals tick by tick, latching the momentary ones.
#[derive(Debug, Clone)]
pub struct Monitor {
    goals: Vec<Goal>,
    latched: Vec<bool>,
    state: Vec<bool>,
}

impl Monitor {
    /// A monitor for `goals`, nothing satisfied yet.
    pub fn new(goals: Vec<Goal>) -> Self {
        let n = goals.len();
        Self { goals, latched: vec![false; n], state: vec![false; n] }
    }

    /// Evaluates every goal on `scene`; returns whether all hold (the episode's success).
    pub fn update(&mut self, scene: &Scene) -> bool {
        for (i, g) in self.goals.iter().enumerate() {
            let now = g.holds(scene);
            if *g == Goal::ButtonPressed {
                self.latched[i] |= now;
                self.state[i] = self.latched[i];
            } else {
                self.state[i] = now;
            }
        }
        self.success()
    }

    /// Whether every goal held at the last update.
    pub fn success(&self) -> bool {
        self.state.iter().all(|&s| s)
    }

    /// The goals and whether each held at the last update.
    pub fn state(&self) -> impl Iterator<Item = (&Goal, bool)> {
        self.goals.iter().zip(self.state.iter().copied())
    }

    /// The goals.
    pub fn goals(&self) -> &[Goal] {
        &self.goals
    }
}
