//! The whole JavaScript boundary: every `#[wasm_bindgen]` export lives here, and every
//! [`crate::Error`] becomes a `JsError` here, in one place. `web/` holds the plain JS modules that
//! drive these exports.

use crate::observe::{DEFAULT_SIZE, Proprio, Renderer};
use crate::scene::Scene;
use crate::scene::scripted::{self, Scenario};
use crate::viewer::Viewer;
use crate::{Error, Result};
use wasm_bindgen::prelude::*;

fn js(e: Error) -> JsError {
    JsError::new(&e.to_string())
}

/// A JS number that must be a whole number in `0..=max`.
fn whole(what: &str, v: f64, max: f64) -> Result<f64> {
    if !v.is_finite() || v < 0.0 || v.fract() != 0.0 || v > max {
        return Err(Error::invalid(what, v, format!("expected a whole number from 0 to {max}")));
    }
    Ok(v)
}

/// Installs the panic hook, so that a Rust panic reaches the console (and the page's error panel)
/// with its message rather than as `unreachable`.
#[wasm_bindgen(start)]
pub fn start() {
    console_error_panic_hook::set_once();
}

/// Runs a scripted scenario and returns the CLI's very line: `hash=<hex> lifted=<true|false>`.
#[wasm_bindgen]
pub fn scene_rollout(scenario: &str, seed: f64, ticks: f64) -> Result<String, JsError> {
    let scenario: Scenario = scenario.parse().map_err(js)?;
    let seed = whole("seed", seed, 9_007_199_254_740_991.0).map_err(js)? as u64;
    let ticks = whole("ticks", ticks, 100_000.0).map_err(js)? as u32;
    scripted::rollout(scenario, seed, ticks).map(|r| r.line()).map_err(js)
}

/// The physics benchmark in wasm; returns `ms_per_tick=<x> ticks_per_s=<y>`.
#[wasm_bindgen]
pub fn bench_physics(ticks: f64) -> Result<String, JsError> {
    let ticks = whole("ticks", ticks, 1e7).map_err(js)? as u64;
    if ticks == 0 {
        return Err(js(Error::invalid("ticks", 0, "must be at least 1")));
    }
    crate::bench::physics(ticks).map(|b| b.line()).map_err(js)
}

/// The names of the scripted scenarios.
#[wasm_bindgen]
pub fn scenarios() -> Vec<String> {
    scripted::SCENARIOS.iter().map(|s| s.to_string()).collect()
}

/// One live scene for the page: physics, the policy's view, proprioception.
#[wasm_bindgen]
pub struct Lab {
    scene: Scene,
    seed: u64,
    renderer: Renderer,
    pick: Option<scripted::PickScript>,
}

impl std::fmt::Debug for Lab {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lab").field("seed", &self.seed).finish()
    }
}

#[wasm_bindgen]
impl Lab {
    /// A scene with the layout of `seed` (a whole number ≥ 0).
    #[wasm_bindgen(constructor)]
    pub fn new(seed: f64) -> Result<Lab, JsError> {
        let seed = whole("seed", seed, 9_007_199_254_740_991.0).map_err(js)? as u64;
        Ok(Self { scene: Scene::new(seed), seed, renderer: Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE), pick: None })
    }

    /// Rebuilds the scene with the layout of `seed`.
    pub fn reset(&mut self, seed: f64) -> Result<(), JsError> {
        *self = Self::new(seed)?;
        Ok(())
    }

    /// One control tick with a 7-D action `[dx, dy, dz, droll, dpitch, dyaw, grip]` in [-1, 1].
    /// A bad action, or physics that blew up, throws with a message; the scene is unchanged by a
    /// refused action.
    pub fn step(&mut self, action: &[f32]) -> Result<(), JsError> {
        self.scene.step(action).map_err(js)
    }

    /// The seed of the current layout.
    #[wasm_bindgen(getter)]
    pub fn seed(&self) -> f64 {
        self.seed as f64
    }

    /// Control ticks since the last reset.
    #[wasm_bindgen(getter)]
    pub fn tick(&self) -> f64 {
        self.scene.tick() as f64
    }

    /// Wall time of the last tick's physics, milliseconds.
    #[wasm_bindgen(getter, js_name = physicsMs)]
    pub fn physics_ms(&self) -> f64 {
        self.scene.last_physics_ms()
    }

    /// The trajectory hash so far, as 16 hex digits.
    pub fn hash(&self) -> String {
        format!("{:016x}", self.scene.trajectory_hash())
    }

    /// The policy's 64×64 view as RGBA bytes (for a canvas `ImageData`).
    pub fn observation(&mut self) -> Vec<u8> {
        self.renderer.render(&self.scene).to_rgba()
    }

    /// Proprioception: `[x, y, z, qx, qy, qz, qw, gripper_width]`, metres.
    pub fn proprio(&self) -> Vec<f32> {
        let p = Proprio::of(&self.scene);
        let mut v = p.ee_pos.to_vec();
        v.extend_from_slice(&p.ee_quat);
        v.push(p.gripper_width);
        v
    }

    /// Starts the scripted pick-and-lift of the red cube from the current state.
    #[wasm_bindgen(js_name = startPick)]
    pub fn start_pick(&mut self) -> Result<(), JsError> {
        self.pick = Some(scripted::PickScript::new(&self.scene, "red_cube").map_err(js)?);
        Ok(())
    }

    /// The scripted pick's next action, or `undefined` when no script runs (or it has finished
    /// its hold phase).
    #[wasm_bindgen(js_name = scriptedAction)]
    pub fn scripted_action(&mut self) -> Option<Vec<f32>> {
        let tcp = self.scene.tcp_pose();
        let script = self.pick.as_mut()?;
        if script.phase == scripted::Phase::Hold && script.ticks_in_phase() > 40 {
            self.pick = None;
            return None;
        }
        Some(script.action(&tcp).to_vec())
    }

    /// Height of the red cube's centre above the table, metres (for the page's status line).
    #[wasm_bindgen(js_name = objectHeight)]
    pub fn object_height(&self, name: &str) -> Result<f32, JsError> {
        self.scene.body(name).map(|b| b.translation().z).ok_or_else(|| js(Error::invalid("object", name, "not in this scene")))
    }
}

/// The page's 3D view (wgpu on WebGPU or WebGL2).
#[wasm_bindgen]
#[derive(Debug)]
pub struct View {
    viewer: Viewer,
}

/// Creates the 3D view on `canvas`; rejects with a readable message when no adapter exists.
#[wasm_bindgen(js_name = createView)]
pub async fn create_view(canvas: web_sys::HtmlCanvasElement) -> Result<View, JsError> {
    Viewer::create(canvas).await.map(|viewer| View { viewer }).map_err(js)
}

#[wasm_bindgen]
impl View {
    /// `"WebGPU"` or `"WebGL2"`.
    #[wasm_bindgen(getter)]
    pub fn backend(&self) -> String {
        self.viewer.backend().to_string()
    }

    /// Follows a canvas resize, pixels.
    pub fn resize(&mut self, width: u32, height: u32) {
        self.viewer.resize(width, height);
    }

    /// Draws `lab`'s scene from an orbit camera: yaw and pitch in radians, distance in metres.
    pub fn render(&mut self, lab: &Lab, yaw: f32, pitch: f32, distance: f32) -> Result<(), JsError> {
        self.viewer.render(&lab.scene, yaw, pitch, distance).map_err(js)
    }
}
