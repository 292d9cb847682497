//! The whole JavaScript boundary: every `#[wasm_bindgen]` export lives here, and every
//! [`crate::Error`] becomes a `JsError` here, in one place. `web/` holds the plain JS modules that
//! drive these exports.

use crate::eval::Episode;
use crate::eval::live::{LiveReasoner, LiveStack};
use crate::observe::{DEFAULT_SIZE, Proprio, Renderer};
use crate::tasks::Monitor;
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

/// Our half of the benchmark against rapier.js (`tests-node/bench-physics-peer.mjs`): seed
/// `seed`'s scripted pick run to tick `at`, then `ticks` held ticks timed; returns JSON
/// `{"ms_per_tick", "positions": [[x, y, z], ...]}` (every body, in the body set's order).
#[wasm_bindgen]
pub fn bench_physics_held(seed: f64, at: f64, ticks: f64) -> Result<String, JsError> {
    let seed = whole("seed", seed, 9_007_199_254_740_991.0).map_err(js)? as u64;
    let at = whole("at", at, 100_000.0).map_err(js)? as u64;
    let ticks = whole("ticks", ticks, 1e6).map_err(js)? as u64;
    let mut scene = crate::bench::pick_state(seed, at).map_err(js)?;
    let (ms, positions) = crate::bench::held(&mut scene, ticks.max(1)).map_err(js)?;
    Ok(serde_json::json!({"ms_per_tick": ms, "positions": positions}).to_string())
}

/// The names of the scripted scenarios.
#[wasm_bindgen]
pub fn scenarios() -> Vec<String> {
    scripted::SCENARIOS.iter().map(|s| s.to_string()).collect()
}

/// Every task as JSON, the shape of `vla-lab tasks --json`:
/// `{"tasks": [{"suite", "task", "instruction", "max_steps"}]}`.
/// The decoding benchmark in wasm (the CPU engine): the weights of hybrid, ar and ar-cot, and
/// decisions per mode; returns the lines `vla-lab bench decode` prints natively.
#[wasm_bindgen(js_name = benchDecode)]
pub fn bench_decode(hybrid: &[u8], ar: &[u8], ar_cot: &[u8], decisions: f64) -> Result<Vec<String>, JsError> {
    use crate::policy::{infer::Engine, weights::Weights};
    let n = whole("decisions", decisions, 10_000.0).map_err(js)?.max(1.0) as usize;
    let load = |b: &[u8], name: &str| Weights::from_bytes(b, &format!("{name} weights")).map(Engine::new).map_err(js);
    crate::policy::bench::run(&load(hybrid, "hybrid")?, &load(ar, "ar")?, &load(ar_cot, "ar-cot")?, n, "wasm").map_err(js)
}

/// `vla-lab bench decode` on the page's WebGPU kernels: the weights of hybrid, ar and ar-cot, and
/// decisions per mode; a promise of the lines, joined by newlines (the last
/// `mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>`). Rejects with a message when a file is bad or
/// the browser has no WebGPU adapter.
#[wasm_bindgen(js_name = benchDecodeGpu)]
pub async fn bench_decode_gpu(hybrid: Vec<u8>, ar: Vec<u8>, ar_cot: Vec<u8>, decisions: f64) -> Result<String, JsError> {
    use crate::policy::{gpu::GpuEngine, infer::Engine, weights::Weights};
    let n = whole("decisions", decisions, 10_000.0).map_err(js)?.max(1.0) as usize;
    async fn upload(b: &[u8], name: &str) -> Result<GpuEngine, JsError> {
        let w = Weights::from_bytes(b, &format!("{name} weights")).map_err(js)?;
        GpuEngine::new(std::sync::Arc::new(Engine::new(w))).await.map_err(js)
    }
    let (mut h, mut a, mut c) = (upload(&hybrid, "hybrid").await?, upload(&ar, "ar").await?, upload(&ar_cot, "ar-cot").await?);
    Ok(crate::policy::gpu::bench([&mut h, &mut a, &mut c], n).await.map_err(js)?.join("\n"))
}

/// `vla-lab bench reasoner` in wasm: the committed hybrid weights and reasoner files' bytes, one
/// thread, the CPU engine; the lines it prints, the last `reasoner_over_policy=<r>
/// batched_speedup=<s> sims_per_s=<n>`.
#[wasm_bindgen(js_name = benchReasoner)]
pub fn bench_reasoner(hybrid: &[u8], world: &[u8], value: &[u8], kde: &[u8], decisions: f64) -> Result<Vec<String>, JsError> {
    use crate::policy::{infer::Engine, weights::Weights};
    let n = whole("decisions", decisions, 10_000.0).map_err(js)?.max(1.0) as usize;
    let e = Engine::new(Weights::from_bytes(hybrid, "hybrid weights").map_err(js)?);
    let parts = crate::reasoner::Parts::from_bytes(world, value, kde, ["world_model.bin", "value.bin", "kde.bin"]).map_err(js)?;
    crate::reasoner::bench::run(&e, &parts, n, "wasm", crate::reasoner::search::Config::default()).map_err(js)
}

/// `vla-lab bench reasoner` on the page's WebGPU kernels (`tests-node/bench-reasoner-gpu.mjs`):
/// the policy's decisions on its kernels, the search's leaf evaluations batched on the reasoner's
/// ([`crate::reasoner::gpu::bench`]); the lines, joined, the last `reasoner_over_policy=<r>
/// batched_speedup=<s> sims_per_s=<n>`. Rejects without a WebGPU adapter.
#[wasm_bindgen(js_name = benchReasonerGpu)]
pub async fn bench_reasoner_gpu(hybrid: Vec<u8>, world: Vec<u8>, value: Vec<u8>, kde: Vec<u8>, decisions: f64) -> Result<String, JsError> {
    use crate::policy::{infer::Engine, weights::Weights};
    let n = whole("decisions", decisions, 10_000.0).map_err(js)?.max(1.0) as usize;
    let e = Engine::new(Weights::from_bytes(&hybrid, "hybrid weights").map_err(js)?);
    let parts = crate::reasoner::Parts::from_bytes(&world, &value, &kde, ["world_model.bin", "value.bin", "kde.bin"]).map_err(js)?;
    let mut policy = crate::policy::gpu::GpuEngine::new(std::sync::Arc::new(e)).await.map_err(js)?;
    let mut gpu = crate::reasoner::gpu::GpuMlps::new(&parts).await.map_err(js)?;
    Ok(crate::reasoner::gpu::bench(&mut policy, &mut gpu, &parts, n, crate::reasoner::search::Config::default()).await.map_err(js)?.join("\n"))
}

#[wasm_bindgen(js_name = tasksJson)]
pub fn tasks_json() -> String {
    let rows: Vec<serde_json::Value> = crate::tasks::all_tasks()
        .iter()
        .map(|t| serde_json::json!({"suite": t.suite.name(), "task": t.index, "instruction": t.instruction, "max_steps": t.suite.max_steps()}))
        .collect();
    serde_json::json!({ "tasks": rows }).to_string()
}

/// A task loaded into the page: its instance, the expert if it plays, and when it first succeeded.
struct LoadedTask {
    instance: crate::tasks::Instance,
    expert: Option<crate::expert::Expert>,
    cot: Option<String>,
    /// Tick at which all goals first held.
    success_at: Option<u64>,
    /// The trajectory hash at that tick: `vla-lab eval`'s and `vla-lab episode`'s hash of the
    /// same episode, which stops there.
    success_hash: Option<String>,
}

/// Where the scene is: free (teleop, the expert, the scripted pick step it, with the loaded
/// task's goal monitor) or inside the policy's [`Episode`], the evaluation's engine.
enum Stage {
    Free { scene: Box<Scene>, monitor: Option<Monitor> },
    Playing(Box<Episode>),
    /// Only inside a method that moves the scene from one stage to the other.
    Moving,
}

impl Stage {
    fn scene(&self) -> &Scene {
        match self {
            Stage::Free { scene, .. } => scene,
            Stage::Playing(ep) => ep.scene(),
            Stage::Moving => unreachable!("the scene is between stages only inside a method"),
        }
    }
}

/// One live scene for the page: physics, the policy's view, proprioception, a loaded task, and
/// the live policy stack. The policy plays an [`Episode`] (the engine of `vla-lab eval` and
/// `vla-lab episode`) with a [`LiveStack`] (the CLI's stack, changeable between decisions): a
/// figure seen in the page is the command line's, hash for hash.
#[wasm_bindgen]
pub struct Lab {
    stage: Stage,
    seed: u64,
    renderer: Renderer,
    wrist: Renderer,
    ghost: Renderer,
    pick: Option<scripted::PickScript>,
    task: Option<LoadedTask>,
    stack: LiveStack,
}

impl std::fmt::Debug for Lab {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lab").field("seed", &self.seed).finish()
    }
}

impl Lab {
    fn scene(&self) -> &Scene {
        self.stage.scene()
    }

    /// Ends the policy's episode, if one plays: the scene and the monitor go back to the free
    /// stage as the episode left them.
    fn stop_episode(&mut self) {
        if let Stage::Playing(_) = self.stage {
            let Stage::Playing(ep) = std::mem::replace(&mut self.stage, Stage::Moving) else { unreachable!() };
            let (scene, monitor) = ep.into_parts();
            self.stage = Stage::Free { scene: Box::new(scene), monitor: Some(monitor) };
        }
    }

    fn episode(&mut self) -> Option<&mut Episode> {
        match &mut self.stage {
            Stage::Playing(ep) => Some(ep),
            _ => None,
        }
    }

    /// Records the first tick at which the goals all hold, with the trajectory hash there.
    fn note_success(&mut self, success: bool) {
        if !success || self.task.as_ref().is_none_or(|t| t.success_at.is_some()) {
            return;
        }
        let (tick, hash) = (self.scene().tick(), format!("{:016x}", self.scene().trajectory_hash()));
        if let Some(t) = self.task.as_mut() {
            t.success_at = Some(tick);
            t.success_hash = Some(hash);
        }
    }

    fn unloaded(&self) -> JsError {
        js(Error::invalid("policy", self.stack.decoder().name(), "its weights are not loaded"))
    }
}

/// The inputs of one decision, captured from the scene for the GPU path, with the stream the
/// decision draws from.
#[wasm_bindgen]
#[derive(Debug, Clone)]
pub struct PolicyRequest {
    decoder: crate::policy::layout::Decoder,
    image: Vec<u8>,
    wrist: Vec<u8>,
    instr: Vec<u32>,
    proprio: [f32; 8],
    mode: crate::policy::infer::CotMode,
    rng: crate::rng::Rng,
    /// The episode tick it was made at: a decision for another tick is stale.
    tick: u32,
}

impl PolicyRequest {
    fn inputs(&self) -> crate::policy::infer::Inputs<'_> {
        crate::policy::infer::Inputs { image: &self.image, wrist: &self.wrist, instr: &self.instr, proprio: self.proprio }
    }

    /// What the next decision of `ep` on `stack` reads; `None` before the stack plays.
    fn of(ep: &mut Episode, stack: &LiveStack) -> Option<Self> {
        let (image, wrist, proprio) = ep.observe();
        let tick = ep.steps();
        let instruction = ep.instance().instruction.clone();
        let obs = crate::eval::Observation { image: Some(&image), wrist: Some(&wrist), proprio, instruction: &instruction, tick };
        let (x, mode, rng) = stack.request(&obs)?;
        Some(Self { decoder: stack.decoder(), image: x.image.to_vec(), wrist: x.wrist.to_vec(), instr: x.instr.to_vec(), proprio: x.proprio, mode, rng: rng.clone(), tick })
    }
}

impl PolicyDecision {
    /// Hands this decision, made in `ms` on the WebGPU kernels, to the next tick of `ep` on
    /// `stack`; a stale one (another decoder, another tick, a decision already waiting, or the
    /// actions switched to a decoding the CPU engine makes: [`LiveStack::inject`] refuses it) is
    /// dropped.
    fn apply(&self, ep: &Episode, stack: &mut LiveStack, ms: f64) {
        if self.decoder == stack.decoder() && ep.needs_decision() && ep.steps() == self.tick && !stack.decision_waiting() {
            stack.inject(self.decision.clone(), self.rng.clone(), ms, "webgpu");
        }
    }
}

/// A decision made on the GPU, and the stream as it left it.
#[wasm_bindgen]
#[derive(Debug, Clone)]
pub struct PolicyDecision {
    decoder: crate::policy::layout::Decoder,
    decision: crate::policy::infer::Decision,
    rng: crate::rng::Rng,
    tick: u32,
}

/// The reasoner's files as the Lab loaded them ([`Lab::reasoner_files`]).
#[wasm_bindgen]
#[derive(Debug, Clone)]
pub struct ReasonerFiles {
    parts: crate::reasoner::Parts,
}

/// A search copied out of the Lab ([`Lab::search_request`]).
#[wasm_bindgen]
#[derive(Debug, Clone)]
pub struct SearchRequest {
    inner: crate::reasoner::SearchRequest,
}

/// A search made on the WebGPU leaves ([`ReasonerGpu::search`]).
#[wasm_bindgen]
#[derive(Debug, Clone)]
pub struct SearchResult {
    inner: crate::reasoner::SearchResult,
}

/// The reasoner's world model and value heads on a WebGPU device, with a reasoner of its own over
/// the same files: the page's searches with their leaf evaluations batched on the kernels.
#[wasm_bindgen]
#[derive(Debug, Clone)]
pub struct ReasonerGpu {
    inner: std::rc::Rc<std::cell::RefCell<(crate::reasoner::gpu::GpuMlps, crate::reasoner::Reasoner, Option<crate::scene::Scene>)>>,
    adapter: String,
}

/// Uploads the reasoner's models (the Lab's files: [`Lab::reasoner_files`]) to a WebGPU device.
/// Rejects with a message when the browser has no WebGPU adapter.
#[wasm_bindgen(js_name = createReasonerGpu)]
pub async fn create_reasoner_gpu(files: ReasonerFiles) -> Result<ReasonerGpu, JsError> {
    let gpu = crate::reasoner::gpu::GpuMlps::new(&files.parts).await.map_err(js)?;
    let reasoner = crate::reasoner::Reasoner::new(files.parts, crate::reasoner::Settings::default()).map_err(js)?;
    let adapter = gpu.adapter().to_string();
    Ok(ReasonerGpu { inner: std::rc::Rc::new(std::cell::RefCell::new((gpu, reasoner, None))), adapter })
}

#[wasm_bindgen]
impl ReasonerGpu {
    /// The adapter the kernels run on.
    #[wasm_bindgen(getter)]
    pub fn adapter(&self) -> String {
        self.adapter.clone()
    }

    /// Whether these are the files `files` holds (the Lab's reasoner reloaded: a new one is made).
    pub fn serves(&self, files: &ReasonerFiles) -> bool {
        self.inner.try_borrow().is_ok_and(|g| g.0.serves(&files.parts))
    }

    /// Runs `req` with its leaf evaluations on the kernels: a promise of a [`SearchResult`]. One
    /// search at a time; a second call while one runs rejects.
    // The borrow is held across the kernels' awaits on purpose: it is the lock that makes a
    // second search reject (`try_borrow_mut` below) instead of interleaving.
    #[allow(clippy::await_holding_refcell_ref)]
    pub fn search(&self, req: &SearchRequest) -> js_sys::Promise {
        let inner = self.inner.clone();
        let req = req.inner.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            let mut g = inner.try_borrow_mut().map_err(|_| JsValue::from_str("a GPU search is already running"))?;
            let (gpu, reasoner, scratch) = &mut *g;
            let r = crate::reasoner::search_elsewhere(reasoner, scratch, gpu, &req).await.map_err(|e| JsValue::from_str(&e.to_string()))?;
            Ok(SearchResult { inner: r }.into())
        })
    }
}

/// A decoder's weights on a WebGPU device: the page's GPU path.
#[wasm_bindgen]
#[derive(Debug, Clone)]
pub struct PolicyGpu {
    gpu: std::rc::Rc<std::cell::RefCell<crate::policy::gpu::GpuEngine>>,
    adapter: String,
}

/// Uploads the weights (the bytes of a `weights.bin`) of decoder `name` to a WebGPU device.
/// Rejects with a message when the file is bad or the browser has no WebGPU adapter.
#[wasm_bindgen(js_name = createPolicyGpu)]
pub async fn create_policy_gpu(name: String, bytes: Vec<u8>) -> Result<PolicyGpu, JsError> {
    use crate::policy::{infer::Engine, weights::Weights};
    let w = Weights::from_bytes(&bytes, &format!("{name} weights")).map_err(js)?;
    let gpu = crate::policy::gpu::GpuEngine::new(std::sync::Arc::new(Engine::new(w))).await.map_err(js)?;
    let adapter = gpu.adapter().to_string();
    Ok(PolicyGpu { gpu: std::rc::Rc::new(std::cell::RefCell::new(gpu)), adapter })
}

#[wasm_bindgen]
impl PolicyGpu {
    /// The adapter the kernels run on.
    #[wasm_bindgen(getter)]
    pub fn adapter(&self) -> String {
        self.adapter.clone()
    }

    /// Why the device was lost, if it was (`undefined` while it works).
    #[wasm_bindgen(getter)]
    pub fn lost(&self) -> Option<String> {
        self.gpu.try_borrow().ok().and_then(|g| g.lost())
    }

    /// Destroys the device: the fault-injection hook of the device-loss test (a decision after
    /// it fails; the page goes on on the CPU engine).
    #[wasm_bindgen(js_name = loseDevice)]
    pub fn lose_device(&self) -> Result<(), JsError> {
        let g = self.gpu.try_borrow().map_err(|_| JsError::new("a GPU decision is running: lose the device between decisions"))?;
        g.destroy_device();
        Ok(())
    }

    /// Decides on the GPU: a promise of a [`PolicyDecision`]. `on_cot`, if a function, is called
    /// with the chain of thought so far after each token (the page streams it). One decision at a
    /// time per decoder; a second call while one runs rejects.
    // The borrow is held across the kernels' awaits on purpose: it is the lock that makes a
    // second decision on the same device reject (`try_borrow_mut` below) instead of interleaving.
    #[allow(clippy::await_holding_refcell_ref)]
    pub fn decide(&self, req: &PolicyRequest, on_cot: JsValue) -> js_sys::Promise {
        let gpu = self.gpu.clone();
        let req = req.clone();
        let on_cot: Option<js_sys::Function> = on_cot.dyn_into().ok();
        wasm_bindgen_futures::future_to_promise(async move {
            let mut g = gpu.try_borrow_mut().map_err(|_| JsValue::from_str("a GPU decision is already running"))?;
            if g.engine().decoder() != req.decoder {
                return Err(JsValue::from_str("the request is for another decoder"));
            }
            let engine = g.engine().clone();
            let mut ids = Vec::new();
            let mut stream = |id: u32| {
                ids.push(id);
                if let Some(f) = &on_cot {
                    let _ = f.call1(&JsValue::NULL, &JsValue::from_str(&engine.weights().config.cot_vocab.decode_cot(&ids)));
                }
            };
            // The request's stream, advanced as the CPU engine would advance it; the decision
            // carries it back to the episode.
            let mut rng = req.rng.clone();
            let d = g.decide(&req.inputs(), req.mode, 0.0, &mut rng, &mut stream).await.map_err(|e| JsValue::from_str(&e.to_string()))?;
            Ok(PolicyDecision { decoder: req.decoder, decision: d, rng, tick: req.tick }.into())
        })
    }
}

#[wasm_bindgen]
impl Lab {
    /// A scene with the layout of `seed` (a whole number ≥ 0).
    #[wasm_bindgen(constructor)]
    pub fn new(seed: f64) -> Result<Lab, JsError> {
        let seed = whole("seed", seed, 9_007_199_254_740_991.0).map_err(js)? as u64;
        Ok(Self {
            stage: Stage::Free { scene: Box::new(Scene::new(seed)), monitor: None },
            seed,
            renderer: Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE),
            wrist: Renderer::wrist(crate::observe::WRIST_SIZE),
            ghost: Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE),
            pick: None,
            task: None,
            stack: LiveStack::default(),
        })
    }

    /// Resets the scene to initial state `init` (0–49) of task `task` (0–9) of `suite`
    /// (`spatial`, `object`, `goal`, `long`). Bad values throw with a message; the scene is then
    /// unchanged.
    #[wasm_bindgen(js_name = loadTask)]
    pub fn load_task(&mut self, suite: &str, task: f64, init: f64) -> Result<(), JsError> {
        let suite = crate::tasks::Suite::parse(suite).map_err(js)?;
        let task = whole("task", task, 9.0).map_err(js)? as usize;
        let init = whole("initial state", init, (crate::tasks::INIT_STATES - 1) as f64).map_err(js)? as usize;
        let instance = crate::tasks::find(suite, task).and_then(|t| t.instance(init)).map_err(js)?;
        self.stage = Stage::Free { scene: Box::new(Scene::with_layout(instance.layout.clone())), monitor: Some(Monitor::new(instance.goals.clone())) };
        self.seed = instance.layout.seed;
        self.pick = None;
        if let Some(r) = self.stack.reasoner.as_mut() {
            // The oracle value reads the task's goals (its scales set afresh for the episode).
            // The oracle value's goals and the task-scoped KDE prior (a file without task ids
            // says so on the next search).
            r.schedule.error = r.reasoner.set_instance(&instance).err().map(|e| e.to_string());
        }
        self.task = Some(LoadedTask { instance, expert: None, cot: None, success_at: None, success_hash: None });
        Ok(())
    }

    /// Starts the scripted expert on the loaded task, from the current state (its noise seeded
    /// as `vla-lab eval` seeds it with evaluation seed 0). Stops the policy.
    #[wasm_bindgen(js_name = playExpert)]
    pub fn play_expert(&mut self) -> Result<(), JsError> {
        if self.task.is_none() {
            return Err(js(Error::invalid("expert", "", "load a task first")));
        }
        self.stop_episode();
        let t = self.task.as_mut().expect("checked above");
        let (suite, task, init) = (t.instance.suite, t.instance.task, t.instance.init);
        let seed = crate::eval::episode_seed(0, suite, task, init);
        t.expert = Some(crate::expert::Expert::new(&t.instance, crate::expert::Mode::Nominal, crate::rng::Rng::new(seed).split(crate::eval::POLICY_STREAM)));
        self.pick = None;
        Ok(())
    }

    /// Stops the expert (teleop takes over).
    #[wasm_bindgen(js_name = stopExpert)]
    pub fn stop_expert(&mut self) {
        if let Some(t) = self.task.as_mut() {
            t.expert = None;
        }
    }

    /// The expert's next action (and its chain of thought, see [`Lab::cot`]), or `undefined`
    /// when it does not play or has finished.
    #[wasm_bindgen(js_name = expertAction)]
    pub fn expert_action(&mut self) -> Option<Vec<f32>> {
        let Stage::Free { scene, .. } = &self.stage else { return None };
        let t = self.task.as_mut()?;
        let e = t.expert.as_mut()?;
        if e.done() {
            t.expert = None;
            return None;
        }
        let a = e.act(scene);
        t.cot = Some(e.cot(scene));
        Some(a.to_vec())
    }

    /// The loaded task's instruction, or `undefined`.
    #[wasm_bindgen(getter)]
    pub fn instruction(&self) -> Option<String> {
        self.task.as_ref().map(|t| t.instance.instruction.clone())
    }

    /// The expert's last chain of thought, `<think>…</think><subtask>…</subtask>`, or `undefined`.
    pub fn cot(&self) -> Option<String> {
        self.task.as_ref().and_then(|t| t.cot.clone())
    }

    /// Whether the expert is playing.
    #[wasm_bindgen(getter, js_name = expertPlaying)]
    pub fn expert_playing(&self) -> bool {
        self.task.as_ref().is_some_and(|t| t.expert.is_some())
    }

    /// The success predicate's state as JSON: `{"task": "goal 3 init 0", "max_steps", "goals":
    /// [{"goal", "holds"}], "success", "success_at", "success_hash"}`, or `null` with no task
    /// loaded.
    #[wasm_bindgen(js_name = taskState)]
    pub fn task_state(&self) -> String {
        let Some(t) = &self.task else { return "null".into() };
        let monitor = match &self.stage {
            Stage::Free { monitor, .. } => monitor.as_ref(),
            Stage::Playing(ep) => Some(ep.monitor()),
            Stage::Moving => None,
        };
        let goals: Vec<serde_json::Value> = monitor.into_iter().flat_map(Monitor::state).map(|(g, ok)| serde_json::json!({"goal": g.describe(), "holds": ok})).collect();
        serde_json::json!({
            "task": format!("{} {} init {}", t.instance.suite.name(), t.instance.task, t.instance.init),
            "max_steps": t.instance.max_steps,
            "goals": goals,
            "success": monitor.is_some_and(Monitor::success),
            "success_at": t.success_at,
            "success_hash": t.success_hash,
        })
        .to_string()
    }

    /// Rebuilds the scene with the layout of `seed` (no task); the loaded policies, the reasoner
    /// and the live settings stay.
    pub fn reset(&mut self, seed: f64) -> Result<(), JsError> {
        let fresh = Self::new(seed)?;
        let stack = std::mem::take(&mut self.stack);
        *self = Self { stack, ..fresh };
        Ok(())
    }

    /// Loads trained weights (the bytes of a `weights.bin`) for decoder `name` (`hybrid`, `ar`,
    /// `ar-cot`). A bad file throws with what is wrong and changes nothing. Returns a JSON summary:
    /// `{"decoder", "parameters", "d_model", "layers", "chunk", "bins"}`.
    #[wasm_bindgen(js_name = loadPolicy)]
    pub fn load_policy(&mut self, name: &str, bytes: &[u8]) -> Result<String, JsError> {
        use crate::policy::{infer::Engine, layout::Decoder, weights::Weights};
        let decoder = Decoder::parse(name).ok_or_else(|| js(Error::invalid("decoder", name, "expected hybrid, ar or ar-cot")))?;
        let w = Weights::from_bytes(bytes, &format!("{name} weights")).map_err(js)?;
        if w.config.arch.decoder != decoder {
            return Err(js(Error::Data { file: format!("{name} weights"), reason: format!("holds a `{}` model", w.config.arch.decoder.name()) }));
        }
        let a = w.config.arch.clone();
        let summary = serde_json::json!({"decoder": name, "parameters": w.parameters(), "d_model": a.d_model, "layers": a.n_layers, "chunk": a.chunk, "bins": a.bins}).to_string();
        if self.stack.decoder() == decoder {
            self.stop_episode();
        }
        self.stack.load(std::sync::Arc::new(Engine::new(w)));
        Ok(summary)
    }

    /// Chooses the decoder (`hybrid`, `ar`, `ar-cot`) and CoT mode (`full`, `mask`, `random`);
    /// live: it takes effect at the next tick, mid-episode. Throws on an unknown or unloaded
    /// decoder or mode, changing nothing.
    #[wasm_bindgen(js_name = setPolicy)]
    pub fn set_policy(&mut self, decoder: &str, cot: &str) -> Result<(), JsError> {
        use crate::policy::{infer::CotMode, layout::Decoder};
        let d = Decoder::parse(decoder).ok_or_else(|| js(Error::invalid("decoder", decoder, "expected hybrid, ar or ar-cot")))?;
        let m = CotMode::parse(cot).ok_or_else(|| js(Error::invalid("CoT mode", cot, "expected full, mask or random")))?;
        if !self.stack.choose(d, m) {
            return Err(js(Error::invalid("decoder", decoder, "its weights are not loaded")));
        }
        if let Some(ep) = self.episode() {
            ep.discard_chunk();
        }
        Ok(())
    }

    /// Actions executed per decision, 1 to the chunk length (`vla-lab eval --execute`), or 0 for
    /// the whole chunk; live: applies from the next decision. Throws on a value out of range,
    /// changing nothing.
    #[wasm_bindgen(js_name = setExecute)]
    pub fn set_execute(&mut self, m: f64) -> Result<(), JsError> {
        let chunk = self.stack.engine().map_or(crate::policy::layout::DEFAULT_CHUNK, |e| e.weights().config.arch.chunk);
        if m.fract() != 0.0 || !(0.0..=chunk as f64).contains(&m) {
            return Err(js(Error::invalid("execute", m, format!("expected a whole number of actions from 1 to the chunk's {chunk}, or 0 for the whole chunk"))));
        }
        self.stack.set_execute((m > 0.0).then_some(m as usize));
        Ok(())
    }

    /// How the action tokens become actions (`vla-lab eval --action-decode`): `argmax` (the
    /// most likely bin, the paper's inference and the Lab's and the CLI's default), `mean` (each
    /// token's distribution's mean over the bin centres), `local` (the mean within 16 bins of
    /// the argmax) or `mean-bin` (the centre of the bin holding the mean; the page sets it as
    /// its default); live, from the next decision. `mean` and `local` decide on the CPU engine
    /// (the WebGPU kernels' logits agree with the CPU's to rounding, which the bin grid of argmax
    /// and mean-bin absorbs and a continuous mean would not: the episode stays the CLI's, hash
    /// for hash). Throws on a bad name, changing nothing.
    #[wasm_bindgen(js_name = setActionDecode)]
    pub fn set_action_decode(&mut self, name: &str) -> Result<(), JsError> {
        let d = crate::policy::vla::ActionDecode::parse(name).map_err(|e| js(e.renamed(|_| "action decode".into())))?;
        self.stack.set_decode(d);
        Ok(())
    }

    /// ACT's temporal ensembling (`vla-lab eval --ensemble K`): `"off"`, or the weight exponent K
    /// from 0 to 10 as text; live, from the next decision, and only where fewer actions than the
    /// chunk are executed per decision (at the whole chunk no two chunks overlap). Throws on a
    /// bad value, changing nothing.
    #[wasm_bindgen(js_name = setEnsemble)]
    pub fn set_ensemble(&mut self, k: &str) -> Result<(), JsError> {
        let e = match k.trim() {
            "off" => None,
            t => {
                let v: f32 = t.parse().map_err(|_| js(Error::invalid("ensemble", t, "expected off or a number from 0 to 10")))?;
                Some(crate::eval::policy::TemporalEnsemble::new(v).map_err(|e| js(e.renamed(|_| "ensemble".into())))?)
            }
        };
        self.stack.set_ensemble(e);
        Ok(())
    }

    /// Starts the chosen decoder on the loaded task, from the current state, as an episode of
    /// `vla-lab eval --seed S` (`eval_seed` S, default 0): from the initial state it is that
    /// evaluation's episode, tick for tick. Stops the expert, and a policy episode under way.
    #[wasm_bindgen(js_name = playPolicy)]
    pub fn play_policy(&mut self, eval_seed: Option<f64>) -> Result<(), JsError> {
        let eval_seed = whole("evaluation seed", eval_seed.unwrap_or(0.0), 9_007_199_254_740_991.0).map_err(js)? as u64;
        let Some(t) = self.task.as_mut() else { return Err(js(Error::invalid("policy", "", "load a task first"))) };
        if self.stack.engine().is_none() {
            return Err(self.unloaded());
        }
        t.expert = None;
        let instance = t.instance.clone();
        self.pick = None;
        self.stop_episode();
        let seed = crate::eval::episode_seed(eval_seed, instance.suite, instance.task, instance.init);
        let Stage::Free { scene, monitor } = std::mem::replace(&mut self.stage, Stage::Moving) else { unreachable!("stopped above") };
        let monitor = monitor.unwrap_or_else(|| Monitor::new(instance.goals.clone()));
        let ep = Episode::resume(&instance, *scene, monitor, seed, crate::eval::POLICY_STREAM, &mut self.stack);
        self.stage = Stage::Playing(Box::new(ep));
        Ok(())
    }

    /// Loads the reasoner's three files (`world_model.bin`, `value.bin`, `kde.bin` bytes); it
    /// starts off. A bad file throws naming it and what is wrong, changing nothing. Returns a JSON
    /// summary `{"chunk", "kde_points", "world_parameters", "value_parameters"}`.
    #[wasm_bindgen(js_name = loadReasoner)]
    pub fn load_reasoner(&mut self, world: &[u8], value: &[u8], kde: &[u8]) -> Result<String, JsError> {
        use crate::reasoner::{Parts, Reasoner, Settings};
        let parts = Parts::from_bytes(world, value, kde, ["world_model.bin", "value.bin", "kde.bin"]).map_err(js)?;
        let summary = serde_json::json!({
            "chunk": parts.chunk,
            "kde_points": parts.kde_points.len() / (parts.chunk * crate::scene::ACTION_DIM),
            "world_parameters": parts.world.mlp.layers.iter().map(|(w, b)| w.len() + b.len()).sum::<usize>(),
            "value_parameters": parts.value.value.layers.iter().map(|(w, b)| w.len() + b.len()).sum::<usize>(),
        })
        .to_string();
        let mut reasoner = Reasoner::new(parts, Settings::default()).map_err(js)?;
        if let Some(t) = &self.task {
            // A file without task ids serves `kde_scope: "all"` only; the search says so.
            let _ = reasoner.set_instance(&t.instance);
        }
        self.stack.reasoner = Some(LiveReasoner::new(reasoner, false));
        Ok(summary)
    }

    /// Changes the reasoner's settings live (the next decision uses them): a JSON object with any
    /// of `on`, `alpha`, `depth`, `k`, `n`, `every`, `c`, `world` (`learned`/`oracle`),
    /// `expansion` (`kde`/`residual`/`noise`), `kde_scope` (`task`/`all`), `value` (`image`/`token`/`oracle`), `bandwidth`, `gate` (`off`, `inf` or
    /// a margin), `sims` (`off` or a count of simulations). A bad value throws
    /// naming the field, and nothing changes.
    #[wasm_bindgen(js_name = setReasoner)]
    pub fn set_reasoner(&mut self, json: &str) -> Result<(), JsError> {
        let r = self.stack.reasoner.as_mut().ok_or_else(|| js(Error::invalid("reasoner", "", "its files are not loaded")))?;
        let (s, on) = r.reasoner.settings().with_changes(json).map_err(js)?;
        r.reasoner.set(s).map_err(js)?;
        if let Some(on) = on {
            r.on = on;
        }
        Ok(())
    }

    /// The reasoner as JSON: `{"loaded", "on", "settings", "searches", "searches_webgpu",
    /// "searches_researched", "error", "latency":
    /// {"policy_ms", "world_ms", "value_ms", "search_ms"}, "tree": {"parent", "depth", "value",
    /// "q", "visits", "prior", "path", "chosen", "proposal_child", "injected"}}` (the last search's
    /// tree; with the gate, the policy's proposal's node and whether the blend ran).
    #[wasm_bindgen(js_name = reasonerState)]
    pub fn reasoner_state(&self) -> String {
        let Some(r) = self.stack.reasoner.as_ref() else { return serde_json::json!({"loaded": false}).to_string() };
        let t = &r.reasoner.tree;
        let l = &r.schedule.latency;
        serde_json::json!({
            "loaded": true,
            "on": r.on,
            "settings": r.reasoner.settings(),
            "searches": r.schedule.searches,
            // Searches made on the WebGPU leaves and taken, and those set aside (a choice within
            // the guard of going otherwise) and made again on the CPU.
            "searches_webgpu": self.stack.searches_handed,
            "searches_researched": self.stack.researched,
            "error": r.schedule.error,
            "latency": {"policy_ms": l.policy_ms, "world_ms": l.search.world_ms, "value_ms": l.search.value_ms, "search_ms": l.search.search_ms},
            "tree": {
                "parent": t.parent.iter().map(|&p| if p == crate::reasoner::search::NO_PARENT { -1 } else { p as i64 }).collect::<Vec<_>>(),
                "depth": t.depth, "value": t.value, "q": t.q, "visits": t.visits, "prior": t.prior, "path": t.path, "chosen": t.chosen,
                "proposal_child": t.proposal_child, "injected": t.injected,
                // Iterated search only (`sims`): the simulations through each node; else null.
                "sims": (!t.sims.is_empty()).then_some(&t.sims),
            },
        })
        .to_string()
    }

    /// The reasoner's files, for [`createReasonerGpu`] (its leaves on the WebGPU kernels).
    /// Throws before they are loaded.
    #[wasm_bindgen(js_name = reasonerFiles)]
    pub fn reasoner_files(&self) -> Result<ReasonerFiles, JsError> {
        let r = self.stack.reasoner.as_ref().ok_or_else(|| js(Error::invalid("reasoner", "", "its files are not loaded")))?;
        Ok(ReasonerFiles { parts: r.reasoner.parts().clone() })
    }

    /// The search due at the playing policy's next decision, copied out for
    /// [`ReasonerGpu::search`]; `undefined` when none is due (the reasoner off, between
    /// searches, a search already waiting, or settings with no learned leaves: the oracle
    /// value). The policy's decision is made now (the one handed over by [`Lab::policy_apply`]
    /// taken: the page asks after the GPU's decision), and the next [`Lab::policy_tick`] runs it with the
    /// search [`Lab::search_apply`] hands it, or searches on the CPU.
    #[wasm_bindgen(js_name = searchRequest)]
    pub fn search_request(&mut self) -> Option<SearchRequest> {
        let Stage::Playing(ep) = &mut self.stage else { return None };
        // Checked before the views are rendered: most decisions have no search.
        if !ep.needs_decision() || !self.stack.search_due(ep.steps()) {
            return None;
        }
        let (image, wrist, proprio) = ep.observe();
        let instruction = ep.instance().instruction.clone();
        let obs = crate::eval::Observation { image: Some(&image), wrist: Some(&wrist), proprio, instruction: &instruction, tick: ep.steps() };
        self.stack.search_request(&obs, ep.scene()).map(|inner| SearchRequest { inner })
    }

    /// Hands the next [`Lab::policy_tick`] a search made on the WebGPU leaves for
    /// [`Lab::search_request`]'s request; a stale one (the episode moved on) is dropped.
    #[wasm_bindgen(js_name = searchApply)]
    pub fn search_apply(&mut self, result: &SearchResult) {
        if matches!(&self.stage, Stage::Playing(ep) if u64::from(ep.steps()) == result.inner.tick) {
            self.stack.inject_search(result.inner.clone());
        }
    }

    /// The imagined state of node `node` of the last tree drawn over the present scene as a ghost
    /// (the agent view; imagined bodies at half opacity): RGBA, 64 × 64. Throws for a node that
    /// does not exist.
    #[wasm_bindgen(js_name = reasonerGhost)]
    pub fn reasoner_ghost(&mut self, node: f64) -> Result<Vec<u8>, JsError> {
        let r = self.stack.reasoner.as_ref().ok_or_else(|| js(Error::invalid("reasoner", "", "its files are not loaded")))?;
        let n = r.reasoner.tree.len();
        if n == 0 {
            return Err(js(Error::invalid("node", node, "no search has run yet")));
        }
        let i = whole("node", node, (n - 1) as f64).map_err(js)? as usize;
        let scene = self.stage.scene();
        let now = self.ghost.render(scene);
        let imagined = r.reasoner.render_node(scene, i, &mut self.ghost).ok_or_else(|| js(Error::invalid("node", node, "no state")))?;
        let mut out = Vec::with_capacity(now.rgb.len() / 3 * 4);
        for (a, b) in now.rgb.chunks_exact(3).zip(imagined.rgb.chunks_exact(3)) {
            let differs = a.iter().zip(b).any(|(x, y)| x.abs_diff(*y) > 6);
            for c in 0..3 {
                // Where the imagined scene differs, a half-and-half blend tinted toward cyan.
                let v = if differs { (u16::from(a[c]) + u16::from(b[c])) / 2 + [0, 30, 40][c] } else { u16::from(a[c]) };
                out.push(v.min(255) as u8);
            }
            out.push(255);
        }
        Ok(out)
    }

    /// Stops the policy: its episode ends where it is, and teleop takes over.
    #[wasm_bindgen(js_name = stopPolicy)]
    pub fn stop_policy(&mut self) {
        self.stop_episode();
    }

    /// Whether a policy is playing.
    #[wasm_bindgen(getter, js_name = policyPlaying)]
    pub fn policy_playing(&self) -> bool {
        matches!(self.stage, Stage::Playing(_))
    }

    /// One tick of the policy's episode ([`Episode::tick`]: the chunk's next action, a new
    /// decision first, on the CPU engine, when the chunk is used up, or the GPU's decision handed
    /// over by [`Lab::policy_apply`]; one physics step; the goals checked). Returns the action
    /// executed, or `undefined` when no policy plays. When the episode ends (the goals hold, the
    /// step limit is reached, or the physics failed: then this throws with the message) the
    /// policy stops and teleop takes over.
    #[wasm_bindgen(js_name = policyTick)]
    pub fn policy_tick(&mut self) -> Result<Option<Vec<f32>>, JsError> {
        let Stage::Playing(ep) = &mut self.stage else { return Ok(None) };
        let tick = ep.tick(&mut self.stack);
        let (done, success, error) = (ep.done(), ep.success(), ep.error().map(str::to_string));
        self.note_success(success);
        if done {
            self.stop_episode();
        }
        match (tick, error) {
            (_, Some(e)) => Err(JsError::new(&e)),
            (t, None) => Ok(t.map(|t| t.action.to_vec())),
        }
    }

    /// Whether the playing policy needs a new decision before its next action (its chunk is used
    /// up): the page then runs [`PolicyGpu::decide`] on [`Lab::policy_request`] and hands the
    /// result to [`Lab::policy_apply`]; without a GPU, [`Lab::policy_tick`] decides on the CPU.
    /// Always `false` while actions are decoded off the bin grid (`mean`, `local`:
    /// [`Lab::set_action_decode`]): those decisions are the CPU engine's.
    #[wasm_bindgen(getter, js_name = policyNeedsDecision)]
    pub fn policy_needs_decision(&self) -> bool {
        matches!(&self.stage, Stage::Playing(ep) if ep.needs_decision()) && !self.stack.decision_waiting() && self.stack.takes_decisions()
    }

    /// What the next decision reads (image, proprio, instruction, CoT mode, stream), for the GPU
    /// path. Throws when no policy plays.
    #[wasm_bindgen(js_name = policyRequest)]
    pub fn policy_request(&mut self) -> Result<PolicyRequest, JsError> {
        let Stage::Playing(ep) = &mut self.stage else { return Err(js(Error::invalid("policy", "", "no policy plays"))) };
        PolicyRequest::of(ep, &self.stack).ok_or_else(|| self.unloaded())
    }

    /// Takes a decision made on the GPU (for the request of [`Lab::policy_request`]) and the time
    /// it took: the next [`Lab::policy_tick`] executes it as the episode's own. A stale decision
    /// (the decoder switched, or the episode moved on, while the GPU decided) is dropped.
    #[wasm_bindgen(js_name = policyApply)]
    pub fn policy_apply(&mut self, decision: &PolicyDecision, ms: f64) -> Result<(), JsError> {
        if let Stage::Playing(ep) = &self.stage {
            decision.apply(ep, &mut self.stack, ms);
        }
        Ok(())
    }

    /// The policy's state as JSON: `{"decoder", "cot_mode", "playing", "cot", "decision_ms",
    /// "decisions", "redecided" (of them, the WebGPU decisions set aside for the CPU engine's:
    /// a mean-bin mean near a bin edge), "backend", "action_decode", "execute", "ensemble",
    /// "loaded": [names]}`.
    #[wasm_bindgen(js_name = policyState)]
    pub fn policy_state(&self) -> String {
        let s = &self.stack;
        serde_json::json!({
            "decoder": s.decoder().name(),
            "cot_mode": s.mode().name(),
            "playing": self.policy_playing(),
            "cot": s.last_cot(),
            "decision_ms": s.last_ms,
            "decisions": s.decisions,
            "redecided": s.redecided,
            "backend": s.backend,
            "action_decode": s.decode().name(),
            "execute": s.execute(),
            "ensemble": s.ensemble().map(crate::eval::policy::TemporalEnsemble::k),
            "loaded": s.loaded().map(|d| d.name()).collect::<Vec<_>>(),
        })
        .to_string()
    }

    /// One control tick with a 7-D action `[dx, dy, dz, droll, dpitch, dyaw, grip]` in [-1, 1]
    /// (teleop, the expert, the scripted pick). A bad action, or physics that blew up, throws
    /// with a message; the scene is unchanged by a refused action. While the policy plays its
    /// episode steps the scene ([`Lab::policy_tick`]): this throws, changing nothing.
    pub fn step(&mut self, action: &[f32]) -> Result<(), JsError> {
        let Stage::Free { scene, monitor } = &mut self.stage else {
            return Err(js(Error::invalid("step", "", "the policy plays: stop it first")));
        };
        scene.step(action).map_err(js)?;
        let success = monitor.as_mut().is_some_and(|m| m.update(scene));
        self.note_success(success);
        Ok(())
    }

    /// The seed of the current layout.
    #[wasm_bindgen(getter)]
    pub fn seed(&self) -> f64 {
        self.seed as f64
    }

    /// Control ticks since the last reset.
    #[wasm_bindgen(getter)]
    pub fn tick(&self) -> f64 {
        self.scene().tick() as f64
    }

    /// Wall time of the last tick's physics, milliseconds.
    #[wasm_bindgen(getter, js_name = physicsMs)]
    pub fn physics_ms(&self) -> f64 {
        self.scene().last_physics_ms()
    }

    /// The trajectory hash so far, as 16 hex digits.
    pub fn hash(&self) -> String {
        format!("{:016x}", self.scene().trajectory_hash())
    }

    /// The policy's 64×64 view as RGBA bytes (for a canvas `ImageData`).
    pub fn observation(&mut self) -> Vec<u8> {
        self.renderer.render(self.stage.scene()).to_rgba()
    }

    /// The wrist camera's view ([`crate::observe::WRIST_SIZE`] square) as RGBA bytes.
    #[wasm_bindgen(js_name = wristObservation)]
    pub fn wrist_observation(&mut self) -> Vec<u8> {
        self.wrist.render(self.stage.scene()).to_rgba()
    }

    /// Proprioception: `[x, y, z, qx, qy, qz, qw, gripper_width]`, metres.
    pub fn proprio(&self) -> Vec<f32> {
        Proprio::of(self.scene()).to_array().to_vec()
    }

    /// Starts the scripted pick-and-lift of the red cube from the current state (stopping the
    /// policy).
    #[wasm_bindgen(js_name = startPick)]
    pub fn start_pick(&mut self) -> Result<(), JsError> {
        self.stop_episode();
        self.pick = Some(scripted::PickScript::new(self.scene(), "red_cube").map_err(js)?);
        Ok(())
    }

    /// The scripted pick's next action, or `undefined` when no script runs (or it has finished
    /// its hold phase).
    #[wasm_bindgen(js_name = scriptedAction)]
    pub fn scripted_action(&mut self) -> Option<Vec<f32>> {
        let tcp = self.scene().tcp_pose();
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
        self.scene().body(name).map(|b| b.translation().z).ok_or_else(|| js(Error::invalid("object", name, "not in this scene")))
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
        self.viewer.render(lab.scene(), yaw, pitch, distance).map_err(js)
    }
}

/// What the page's evaluation worker runs: `vla-lab eval`'s flags as one JSON object. Unknown
/// fields are refused by name, as the CLI refuses unknown flags.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct EvalSpec {
    /// `--policy`: expert, random, noop, hybrid, ar, ar-cot.
    policy: String,
    /// `--cot`: full, mask, random.
    #[serde(default)]
    cot: Option<String>,
    /// The weights file's name as the report records it (default: the committed file's path, as
    /// the CLI records it when `--weights` is not given).
    #[serde(default)]
    weights: Option<String>,
    /// `--action-decode`: argmax (the default, as the CLI's), mean, local, mean-bin.
    #[serde(default)]
    action_decode: Option<String>,
    /// `--execute`: actions per decision (default: the whole chunk).
    #[serde(default)]
    execute: Option<usize>,
    /// `--ensemble`: ACT's temporal ensembling's weight exponent (default off).
    #[serde(default)]
    ensemble: Option<f32>,
    /// `--suite`: all, or suites comma-separated.
    #[serde(default)]
    suite: Option<String>,
    /// `--task`: task indices (default: all ten).
    #[serde(default)]
    tasks: Option<Vec<usize>>,
    /// `--episodes-per-task`: 1–50.
    episodes_per_task: usize,
    /// `--seed`.
    #[serde(default)]
    seed: u64,
    /// `--joint-limit-scale`, `--mass-scale`, … as the report's `perturbation` object.
    #[serde(default)]
    perturbation: crate::scene::Perturbation,
    /// `--reasoner on` and its settings: the object `Lab.setReasoner` takes (`on` ignored);
    /// absent: the policy alone.
    #[serde(default)]
    reasoner: Option<serde_json::Value>,
    /// `--shard i/n`: this worker's slice of the episodes (the page splits a run over workers and
    /// joins their reports with [`merge_reports`], as `vla-lab merge` does).
    #[serde(default)]
    shard: Option<String>,
}

impl EvalSpec {
    fn build(json: &str, weights: &[u8], world: &[u8], value: &[u8], kde: &[u8]) -> Result<(crate::run::Run, Option<crate::run::ReasonerStack>)> {
        use crate::policy::{vla::{ActionDecode, PolicyChoice}, weights::Weights};
        let s: EvalSpec = serde_json::from_str(json).map_err(|e| Error::invalid("evaluation settings", json, e.to_string()))?;
        let label = s.weights.clone();
        let load = |decoder: crate::policy::layout::Decoder| {
            let name = label.clone().unwrap_or_else(|| crate::policy::vla::default_weights_path(decoder));
            Weights::from_bytes(weights, &name)
        };
        let decode = s.action_decode.as_deref().map_or(Ok(ActionDecode::Argmax), ActionDecode::parse)?;
        let choice = PolicyChoice::resolve(&s.policy, s.cot.as_deref(), s.weights.as_deref(), &load)?.with_decode(decode)?;
        let suites = crate::tasks::parse_suites(s.suite.as_deref().unwrap_or("all"))?;
        if let Some(t) = s.tasks.as_ref().and_then(|t| t.iter().find(|&&i| i >= crate::tasks::TASKS_PER_SUITE)) {
            return Err(Error::invalid("tasks", t, "expected task indices 0–9"));
        }
        let k = s.episodes_per_task;
        if k == 0 || k > crate::tasks::INIT_STATES {
            return Err(Error::invalid("episodes_per_task", k, format!("expected 1–{}", crate::tasks::INIT_STATES)));
        }
        s.perturbation.check()?;
        let execute = crate::run::Run::execute_for(&choice, s.execute)?;
        let ensemble = crate::run::Run::ensemble_for(&choice, execute, s.ensemble)?;
        let mut plan = crate::eval::plan(&suites, s.tasks.as_deref(), k, s.seed);
        let shard = s.shard.as_deref().map(crate::eval::report::Shard::parse).transpose()?;
        if let Some(sh) = shard {
            plan = sh.take_checked(&plan, "shard")?;
        }
        let run = crate::run::Run { choice, execute, ensemble, suites, plan, k, seed: s.seed, threads: 1, perturbation: s.perturbation, shard };
        let reasoner = match &s.reasoner {
            None => None,
            Some(r) => {
                let parts = crate::reasoner::Parts::from_bytes(world, value, kde, ["world_model.bin", "value.bin", "kde.bin"])?;
                let (settings, _) = crate::reasoner::Settings::default().with_changes(&r.to_string())?;
                Some((settings, parts))
            }
        };
        Ok((run, reasoner))
    }
}

/// An evaluation stepped one episode at a time: the page's worker runs it, reporting progress
/// and stopping between episodes when asked. The same episodes, policy stack and report as
/// `vla-lab eval` with the same settings on one thread (the report's outcomes and trajectory
/// hashes are equal; tested against the CLI's golden report).
#[wasm_bindgen]
#[derive(Debug)]
pub struct Evaluation {
    stepper: crate::run::Stepper,
}

#[wasm_bindgen]
impl Evaluation {
    /// `spec`: the settings as JSON (`{"policy", "cot", "weights", "action_decode", "execute",
    /// "ensemble", "suite", "tasks", "episodes_per_task", "seed", "perturbation", "reasoner"}`, the CLI's
    /// flags); `weights`: the trained decoder's `weights.bin` bytes (empty for a reference
    /// policy); `world`, `value`, `kde`: the reasoner's files (empty without the reasoner). A bad
    /// setting or file throws naming it, before any episode.
    #[wasm_bindgen(constructor)]
    pub fn new(spec: &str, weights: &[u8], world: &[u8], value: &[u8], kde: &[u8]) -> Result<Evaluation, JsError> {
        let (run, reasoner) = EvalSpec::build(spec, weights, world, value, kde).map_err(js)?;
        Ok(Self { stepper: crate::run::Stepper::new(run, reasoner.as_ref()).map_err(js)? })
    }

    /// Episodes in the evaluation.
    #[wasm_bindgen(getter)]
    pub fn total(&self) -> usize {
        self.stepper.total()
    }

    /// Episodes finished.
    #[wasm_bindgen(getter)]
    pub fn done(&self) -> usize {
        self.stepper.done()
    }

    /// Runs the next episode and returns its outcome as the report's `per_episode` entry (JSON);
    /// `undefined` once every episode has run.
    pub fn step(&mut self) -> Option<String> {
        self.stepper.step().map(|r| serde_json::to_string(r).expect("an episode result serialises"))
    }

    /// The report of the episodes run so far, in `vla-lab eval --json`'s schema.
    pub fn report(&self) -> String {
        serde_json::to_string_pretty(&self.stepper.report()).expect("the report serialises")
    }

    /// Plays the remaining episodes tick by tick, so that their decisions can be made on the
    /// WebGPU kernels (the worker's GPU path; the same decisions as the CPU engine's, so the same
    /// report): [`Evaluation::begin`], then while [`Evaluation::needs_decision`]
    /// [`PolicyGpu::decide`] on [`Evaluation::request`] and [`Evaluation::apply`], and
    /// [`Evaluation::advance`]. `false`, nothing changed, for a run that path does not serve (a
    /// reference policy, `action_decode: "mean"` or `"local"`): [`Evaluation::step`] runs it on
    /// the CPU.
    #[wasm_bindgen(js_name = useLive)]
    pub fn use_live(&mut self) -> Result<bool, JsError> {
        self.stepper.go_live().map_err(js)
    }

    /// Starts the next episode unless one is under way; `false` once every episode has run.
    pub fn begin(&mut self) -> bool {
        self.stepper.live_begin()
    }

    /// Whether the episode under way waits for a decision (none applied yet).
    #[wasm_bindgen(getter, js_name = needsDecision)]
    pub fn needs_decision(&self) -> bool {
        self.stepper.live_needs_decision()
    }

    /// What the episode's next decision reads, for [`PolicyGpu::decide`]. Throws when no
    /// episode is under way.
    pub fn request(&mut self) -> Result<PolicyRequest, JsError> {
        let Some((ep, stack)) = self.stepper.live() else { return Err(js(Error::invalid("evaluation", "", "no episode is under way: call begin()"))) };
        PolicyRequest::of(ep, stack).ok_or_else(|| js(Error::invalid("evaluation", "", "no episode is under way: call begin()")))
    }

    /// Takes a decision made on the GPU for [`Evaluation::request`]'s request, made in `ms`.
    pub fn apply(&mut self, decision: &PolicyDecision, ms: f64) {
        if let Some((ep, stack)) = self.stepper.live() {
            decision.apply(ep, stack, ms);
        }
    }

    /// Ticks the episode under way (a decision not applied is made on the CPU engine) until its
    /// next decision is due or it ends: its `per_episode` entry (JSON) when it ended, else
    /// `undefined`.
    pub fn advance(&mut self) -> Option<String> {
        self.stepper.live_advance().map(|r| serde_json::to_string(r).expect("an episode result serialises"))
    }
}

/// Joins the reports of the shards of one evaluation (a JSON array of reports, one per worker)
/// into the report of the whole run: `vla-lab merge`'s [`crate::eval::Report::merge`], so the
/// result is the unsharded run's (the same episodes in plan order, the same tables). A shard
/// missing, repeated or run with other settings throws naming it.
#[wasm_bindgen(js_name = mergeReports)]
pub fn merge_reports(reports: &str) -> Result<String, JsError> {
    let parts: Vec<crate::eval::Report> = serde_json::from_str(reports).map_err(|e| js(Error::invalid("reports", "", format!("not a list of evaluation reports: {e}"))))?;
    let names: Vec<String> = (0..parts.len()).map(|i| format!("worker {i}")).collect();
    let r = crate::eval::Report::merge(&parts, &names).map_err(js)?;
    Ok(serde_json::to_string_pretty(&r).expect("the report serialises"))
}

/// A report of the episodes `per_episode` (JSON list, any order: they are put in plan order by
/// suite, task and initial state) under `settings` (a report's `settings`, its `shard` dropped):
/// the tables of a cancelled run's finished episodes, across its workers.
#[wasm_bindgen(js_name = reportFrom)]
pub fn report_from(per_episode: &str, settings: &str, eval_s: f64) -> Result<String, JsError> {
    let mut eps: Vec<crate::eval::EpisodeResult> = serde_json::from_str(per_episode).map_err(|e| js(Error::invalid("per_episode", "", e.to_string())))?;
    let mut s: crate::eval::Settings = serde_json::from_str(settings).map_err(|e| js(Error::invalid("settings", "", e.to_string())))?;
    s.shard = None;
    eps.sort_by_key(|e| (e.suite as usize, e.task, e.init));
    Ok(serde_json::to_string_pretty(&crate::eval::Report::new(eps, s, eval_s)).expect("the report serialises"))
}
