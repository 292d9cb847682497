//! The physics benchmark, shared by `vla-lab bench physics` and the wasm export `bench_physics`, so
//! both measure the same work: the default scene driven by the scripted pick (arm moving, a grasp,
//! contacts), every sub-step included.

use crate::Result;
use crate::scene::Scene;
use crate::scene::scripted::{PICK_TICKS, PickScript};

/// Figures of one benchmark run.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct PhysicsBench {
    /// Control ticks timed.
    pub ticks: u64,
    /// Mean wall time of one control tick (IK + all physics sub-steps), milliseconds.
    pub ms_per_tick: f64,
    /// Control ticks per second.
    pub ticks_per_s: f64,
    /// Whether rapier's enhanced determinism was compiled in.
    pub enhanced_determinism: bool,
}

impl PhysicsBench {
    /// The benchmark's last line: `ms_per_tick=<x> ticks_per_s=<y>`.
    pub fn line(&self) -> String {
        format!("ms_per_tick={:.4} ticks_per_s={:.1}", self.ms_per_tick, self.ticks_per_s)
    }
}

/// Runs at least `ticks` control ticks: repeated pick episodes over seeds 0, 1, 2, ... (each
/// [`PICK_TICKS`] long), timing only `Scene::step` (not scene construction).
pub fn physics(ticks: u64) -> Result<PhysicsBench> {
    let mut done = 0u64;
    let mut ms = 0.0f64;
    let mut seed = 0;
    while done < ticks {
        let mut scene = Scene::new(seed);
        let mut script = PickScript::new(&scene, "red_cube")?;
        for _ in 0..PICK_TICKS {
            let a = script.action(&scene.tcp_pose());
            let t0 = crate::clock::now_ms();
            scene.step(&a)?;
            ms += crate::clock::now_ms() - t0;
            done += 1;
            if done >= ticks {
                break;
            }
        }
        seed += 1;
    }
    let ms_per_tick = ms / done as f64;
    Ok(PhysicsBench { ticks: done, ms_per_tick, ticks_per_s: 1e3 / ms_per_tick, enhanced_determinism: cfg!(feature = "determinism") })
}

/// A state of the benchmark against rapier.js: seed `seed`'s scripted pick (the arm moving, the
/// grasp, the lift) run to tick `at`.
pub fn pick_state(seed: u64, at: u64) -> Result<Scene> {
    let mut scene = Scene::new(seed);
    let mut script = PickScript::new(&scene, "red_cube")?;
    while scene.tick() < at {
        let a = script.action(&scene.tcp_pose());
        scene.step(&a)?;
    }
    Ok(scene)
}

/// `ticks` held ticks ([`Scene::step_held`]) of `scene`, timed: the mean milliseconds per tick,
/// and every body's position after them, in the body set's order (rapier.js iterates its bodies
/// in the same order).
pub fn held(scene: &mut Scene, ticks: u64) -> Result<(f64, Vec<[f32; 3]>)> {
    let t0 = crate::clock::now_ms();
    for _ in 0..ticks {
        scene.step_held()?;
    }
    let ms = (crate::clock::now_ms() - t0) / ticks.max(1) as f64;
    Ok((ms, scene.bodies().iter().map(|(_, b)| b.translation().to_array()).collect()))
}
