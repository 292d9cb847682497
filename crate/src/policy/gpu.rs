//! The policy's forward pass on WebGPU compute kernels of our own (`kernels.wgsl`), in the page.
//! burn's wgpu backend was measured too heavy for the page (about 10 MB gzipped) and its matmul
//! asks for `subgroups`, which Chromium's SwiftShader adapter rejects (../shared/TOOLCHAIN.md); these
//! four kernels (matmul with bias/SiLU/residual fused, layer norm, KV store, masked attention) need
//! no optional feature and add a few kilobytes. The decision's control flow is the CPU engine's
//! [`Stepper`], so both paths decode identically up to float rounding (tested in headless
//! Chromium against [`Engine`]).

use super::infer::{CotMode, Decision, Engine, Head, Inputs, Request, Stepper};
use super::layout::Role;
use crate::rng::Rng;
use crate::viewer::{adapter_options, gfx, read_mapped, sleep_ms, webgpu_instance};
use crate::{Error, Result};
use std::sync::Arc;
use wgpu::util::DeviceExt;

/// Bytes between parameter blocks in the uniform buffer (WebGPU's minimum dynamic-offset alignment).
pub(crate) const PARAM_STRIDE: u64 = 256;
/// Forwards one submission may hold: a decision's passes that need no logits (the prefix, a
/// forced `<think></think>`) are recorded into the submission of the next pass that does.
const MAX_MERGED: usize = 4;
/// Tokens the attention kernel's workgroup array holds (`MAX_TOKENS` in kernels.wgsl).
const MAX_TOKENS: usize = 512;

/// One kernel's uniform block (`Params` in kernels.wgsl).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct Params {
    pub(crate) n: u32,
    pub(crate) k: u32,
    pub(crate) m: u32,
    pub(crate) flags: u32,
    pub(crate) x: u32,
    pub(crate) w: u32,
    pub(crate) b: u32,
    pub(crate) out: u32,
    pub(crate) heads: u32,
    pub(crate) dh: u32,
    pub(crate) total: u32,
    pub(crate) base: u32,
    pub(crate) parallel: u32,
    pub(crate) kv: u32,
    pub(crate) pad0: u32,
    pub(crate) pad1: u32,
}

#[derive(Debug, Clone, Copy)]
enum Kernel {
    Matmul,
    LayerNorm,
    KvStore,
    Attention,
}

/// Offsets (f32 elements) of the activation buffer's regions.
#[derive(Debug, Clone, Copy)]
struct Regions {
    x: u32,
    hn: u32,
    qkv: u32,
    att: u32,
    ff: u32,
    logits: u32,
    len: usize,
}

/// The page's one compute device, shared by every loaded decoder. The instance is kept alive with
/// it (Chromium warns when a device outlives its instance).
pub(crate) struct Context {
    _instance: wgpu::Instance,
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) adapter: String,
    /// Why the device was lost (its `lost` promise resolved), once it was.
    lost: Arc<std::sync::Mutex<Option<String>>>,
}

impl Context {
    pub(crate) fn lost(&self) -> Option<String> {
        self.lost.lock().ok().and_then(|l| l.clone())
    }
}

thread_local! {
    static CONTEXT: std::cell::RefCell<Option<std::rc::Rc<Context>>> = const { std::cell::RefCell::new(None) };
}

/// The shared device, created on first use. An adapter request can fail transiently while
/// another one (the 3D view's) is in flight, so it is tried three times.
pub(crate) async fn context() -> Result<std::rc::Rc<Context>> {
    // A lost device is dropped, and a new one requested.
    if let Some(c) = CONTEXT.with(|c| c.borrow().clone()).filter(|c| c.lost().is_none()) {
        return Ok(c);
    }
    let instance = webgpu_instance();
    let mut last = None;
    let mut adapter = None;
    for attempt in 0..3 {
        match instance.request_adapter(&adapter_options(None)).await {
            Ok(a) => {
                adapter = Some(a);
                break;
            }
            Err(e) => {
                last = Some(e);
                sleep_ms(50 * (attempt + 1)).await;
            }
        }
    }
    let adapter = adapter.ok_or_else(|| gfx("no WebGPU adapter", last.map_or_else(String::new, |e| e.to_string())))?;
    let info = adapter.get_info();
    let (device, queue) = adapter
        .request_device(&wgpu::DeviceDescriptor { label: Some("vla-lab policy"), required_limits: wgpu::Limits::downlevel_defaults().using_resolution(adapter.limits()), ..Default::default() })
        .await
        .map_err(|e| gfx("request a compute device", e))?;
    device.on_uncaptured_error(Arc::new(|e: wgpu::Error| {
        web_sys::console::error_1(&format!("vla-lab policy kernels: GPU error: {e}").into());
    }));
    let lost = Arc::new(std::sync::Mutex::new(None));
    let on_lost = lost.clone();
    device.set_device_lost_callback(move |reason, message| {
        if let Ok(mut l) = on_lost.lock() {
            *l = Some(format!("{reason:?}{}", if message.is_empty() { String::new() } else { format!(": {message}") }));
        }
    });
    let c = std::rc::Rc::new(Context { _instance: instance, device, queue, adapter: format!("{} ({:?})", info.name, info.device_type), lost });
    CONTEXT.with(|slot| *slot.borrow_mut() = Some(c.clone()));
    Ok(c)
}

/// The kernels' bind group layout: binding 0 the uniform block ([`Params`], at a dynamic
/// offset), then one storage buffer per entry of `storage`, read-only where it says `true`
/// (`kernels.wgsl`: the weights, the activations, the KV cache, the roles).
pub(crate) fn bind_layout(device: &wgpu::Device, label: &str, storage: &[bool]) -> wgpu::BindGroupLayout {
    let mut entries = vec![wgpu::BindGroupLayoutEntry {
        binding: 0,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: true, min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<Params>() as u64) },
        count: None,
    }];
    for (i, &read_only) in storage.iter().enumerate() {
        entries.push(wgpu::BindGroupLayoutEntry {
            binding: i as u32 + 1,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Storage { read_only }, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        });
    }
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(label), entries: &entries })
}

/// A model on a WebGPU device, with its KV cache.
pub struct GpuEngine {
    cpu: Arc<Engine>,
    _ctx: std::rc::Rc<Context>,
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipelines: [wgpu::ComputePipeline; 4],
    bind: wgpu::BindGroup,
    params: wgpu::Buffer,
    act: wgpu::Buffer,
    roles: wgpu::Buffer,
    readback: wgpu::Buffer,
    /// Each forward's input embeddings, at its tokens' cache positions: copied into the
    /// activations inside the command stream, so several forwards share one submission.
    inputs: wgpu::Buffer,
    /// Forwards recorded but not yet submitted, and what they hold.
    pending: Pending,
    /// Parameter blocks the uniform buffer holds.
    max_dispatches: usize,
    /// Submissions and read-backs made so far (the benchmark and the tests read them).
    counts: Counts,
    offsets: Vec<u32>,
    regions: Regions,
    max_new: usize,
    t_max: usize,
    cache_len: usize,
    adapter: String,
}

/// Commands recorded for the next submission.
#[derive(Default)]
struct Pending {
    encoder: Option<wgpu::CommandEncoder>,
    /// Parameter blocks used, one per dispatch.
    dispatches: usize,
    /// Bytes of logits the last recorded forward copies to the read-back buffer (0: none).
    read: u64,
}

/// Queue submissions and logit read-backs of a [`GpuEngine`] since it was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Command buffers submitted.
    pub submissions: u64,
    /// Read-backs of logits awaited.
    pub read_backs: u64,
}

impl std::fmt::Debug for GpuEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuEngine").field("adapter", &self.adapter).field("cache_len", &self.cache_len).finish()
    }
}

/// Most dispatches one forward records: eight per block, the final norm and a head.
fn dispatches_per_forward(layers: usize) -> usize {
    8 * layers + 2
}

fn role_code(r: Role) -> u32 {
    match r {
        Role::Prefix => 0,
        Role::Cot(i) => 1 << 16 | u32::from(i),
        Role::Action(j) => 2 << 16 | u32::from(j),
        Role::Pad => 3 << 16,
    }
}

impl GpuEngine {
    /// Uploads `engine`'s weights to a WebGPU device (an error if the browser has no adapter).
    pub async fn new(engine: Arc<Engine>) -> Result<Self> {
        let ctx = context().await?;
        let (device, queue) = (ctx.device.clone(), ctx.queue.clone());
        let adapter_name = ctx.adapter.clone();
        let w = engine.weights();
        let a = w.config.arch.clone();
        let t_max = a.prefix_len() + a.cot_len + a.action_tokens();
        if t_max > MAX_TOKENS {
            return Err(Error::invalid("model", t_max, format!("a sequence of more than {MAX_TOKENS} tokens does not fit the attention kernel")));
        }
        let mut flat = Vec::with_capacity(w.parameters());
        let mut offsets = Vec::new();
        for t in &w.tensors {
            offsets.push(flat.len() as u32);
            flat.extend_from_slice(t);
        }
        let d = a.d_model;
        let max_new = t_max;
        let vocab = w.config.cot_vocab.len().max(a.bins);
        let mut at = 0usize;
        let mut region = |n: usize| {
            let o = at as u32;
            at += n;
            o
        };
        let regions = Regions {
            x: region(max_new * d),
            hn: region(max_new * d),
            qkv: region(max_new * 3 * d),
            att: region(max_new * d),
            ff: region(max_new * a.d_ff),
            logits: region(max_new * vocab),
            len: 0,
        };
        let regions = Regions { len: at, ..regions };
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let wts = device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some("policy weights"), contents: bytemuck::cast_slice(&flat), usage: storage });
        let act = device.create_buffer(&wgpu::BufferDescriptor { label: Some("policy activations"), size: (regions.len * 4) as u64, usage: storage | wgpu::BufferUsages::COPY_SRC, mapped_at_creation: false });
        let cache = device.create_buffer(&wgpu::BufferDescriptor { label: Some("policy KV cache"), size: (a.n_layers * 2 * t_max * d * 4) as u64, usage: storage, mapped_at_creation: false });
        let roles = device.create_buffer(&wgpu::BufferDescriptor { label: Some("policy roles"), size: (t_max * 4) as u64, usage: storage, mapped_at_creation: false });
        let max_dispatches = MAX_MERGED * dispatches_per_forward(a.n_layers);
        let params = device.create_buffer(&wgpu::BufferDescriptor { label: Some("policy params"), size: PARAM_STRIDE * max_dispatches as u64, usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
        let inputs = device.create_buffer(&wgpu::BufferDescriptor { label: Some("policy inputs"), size: (t_max * d * 4) as u64, usage: wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
        let readback = device.create_buffer(&wgpu::BufferDescriptor { label: Some("policy readback"), size: (max_new * vocab * 4) as u64, usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
        let layout = bind_layout(&device, "policy layout", &[true, false, false, true]);
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("policy bind group"),
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer: &params, offset: 0, size: wgpu::BufferSize::new(std::mem::size_of::<Params>() as u64) }),
                },
                wgpu::BindGroupEntry { binding: 1, resource: wts.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: act.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: cache.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 4, resource: roles.as_entire_binding() },
            ],
        });
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("kernels.wgsl"), source: wgpu::ShaderSource::Wgsl(include_str!("kernels.wgsl").into()) });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some("policy pipeline layout"), bind_group_layouts: &[Some(&layout)], immediate_size: 0 });
        let pipeline = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor { label: Some(entry), layout: Some(&pl), module: &shader, entry_point: Some(entry), compilation_options: Default::default(), cache: None })
        };
        let pipelines = [pipeline("matmul"), pipeline("layer_norm"), pipeline("kv_store"), pipeline("attention")];
        Ok(Self { cpu: engine, _ctx: ctx, device, queue, pipelines, bind, params, act, roles, readback, inputs, pending: Pending::default(), max_dispatches, counts: Counts::default(), offsets, regions, max_new, t_max, cache_len: 0, adapter: adapter_name })
    }

    /// The adapter's name and type (SwiftShader is a CPU device).
    pub fn adapter(&self) -> &str {
        &self.adapter
    }

    /// Why the device was lost, once it was: every later decision fails with it (the page then
    /// decides on the CPU engine, which gives the same decisions).
    pub fn lost(&self) -> Option<String> {
        self._ctx.lost()
    }

    /// Destroys the device (a fault injected by the tests: its `lost` promise resolves).
    pub fn destroy_device(&self) {
        self.device.destroy();
    }

    /// The CPU engine whose weights this holds.
    pub fn engine(&self) -> &Arc<Engine> {
        &self.cpu
    }

    fn w(&self, name: &str) -> u32 {
        self.offsets[self.cpu.weights().index(name)]
    }

    /// Submissions and read-backs so far.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// Runs one request over the cache and returns the logits it asks for (empty for
    /// [`Head::None`]): one submission, with whatever was recorded before it.
    pub async fn forward(&mut self, req: &Request) -> Result<Vec<f32>> {
        self.record(req)?;
        self.submit().await
    }

    /// Records one request's kernels into the pending command buffer (its input embeddings and
    /// parameter blocks written to their own places, so forwards recorded together do not
    /// overwrite each other's); [`GpuEngine::submit`] sends them.
    fn record(&mut self, req: &Request) -> Result<()> {
        if let Some(why) = self.lost() {
            return Err(Error::Graphics(format!("the WebGPU device was lost ({why})")));
        }
        // A pending forward whose logits are read is submitted first (its read-back would be
        // overwritten), as is a full parameter buffer.
        if !self.can_defer() {
            return Err(Error::invalid("forward", "record", "the pending submission is full or reads logits: submit it first"));
        }
        let a = self.cpu.weights().config.arch.clone();
        let d = a.d_model as u32;
        let n = req.roles.len();
        if n == 0 || n > self.max_new || self.cache_len + n > self.t_max {
            return Err(Error::invalid("forward", n, format!("{} tokens cached, at most {} in all", self.cache_len, self.t_max)));
        }
        let base = self.cache_len as u32;
        let total = base + n as u32;
        if req.x.len() != n * d as usize {
            return Err(Error::invalid("forward", req.x.len(), format!("{n} tokens of {d} values expected")));
        }
        let codes: Vec<u32> = req.roles.iter().map(|&r| role_code(r)).collect();
        self.queue.write_buffer(&self.roles, u64::from(base) * 4, bytemuck::cast_slice(&codes));
        let staged = u64::from(base) * u64::from(d) * 4;
        self.queue.write_buffer(&self.inputs, staged, bytemuck::cast_slice(&req.x));
        let r = self.regions;
        let nn = n as u32;
        let (heads, dh) = (a.n_heads as u32, d / a.n_heads as u32);
        let ff = a.d_ff as u32;
        let kv_half = (self.t_max as u32) * d;
        let mut list: Vec<(Kernel, Params, [u32; 3])> = Vec::new();
        let mm = |x: u32, k: u32, m: u32, w: u32, b: u32, out: u32, flags: u32, rows: u32| {
            (Kernel::Matmul, Params { n: rows, k, m, flags, x, w, b, out, ..Default::default() }, [m.div_ceil(64), rows, 1])
        };
        let ln = |x: u32, g: u32, b: u32, out: u32, rows: u32| (Kernel::LayerNorm, Params { n: rows, k: d, x, w: g, b, out, ..Default::default() }, [rows, 1, 1]);
        for l in 0..a.n_layers {
            let p = |s: &str| self.w(&format!("l{l}.{s}"));
            let kv = (l as u32) * 2 * kv_half;
            list.push(ln(r.x, p("ln1.g"), p("ln1.b"), r.hn, nn));
            list.push(mm(r.hn, d, 3 * d, p("qkv.w"), p("qkv.b"), r.qkv, 1, nn));
            list.push((Kernel::KvStore, Params { n: nn, m: kv_half, x: r.qkv, heads, dh, base, kv, ..Default::default() }, [d.div_ceil(64), nn, 1]));
            list.push((
                Kernel::Attention,
                Params { n: nn, m: kv_half, x: r.qkv, out: r.att, heads, dh, total, base, parallel: u32::from(a.decoder.parallel_actions()), kv, ..Default::default() },
                [nn, heads, 1],
            ));
            list.push(mm(r.att, d, d, p("o.w"), p("o.b"), r.x, 1 | 4, nn));
            list.push(ln(r.x, p("ln2.g"), p("ln2.b"), r.hn, nn));
            list.push(mm(r.hn, d, ff, p("ff1.w"), p("ff1.b"), r.ff, 1 | 2, nn));
            list.push(mm(r.ff, ff, d, p("ff2.w"), p("ff2.b"), r.x, 1 | 4, nn));
        }
        list.push(ln(r.x, self.w("lnf.g"), self.w("lnf.b"), r.hn, nn));
        let (rows, cols) = match req.head {
            Head::None => (0, 0),
            Head::Cot => {
                let v = self.cpu.weights().config.cot_vocab.len() as u32;
                list.push(mm(r.hn + (nn - 1) * d, d, v, self.w("cot.head.w"), self.w("cot.head.b"), r.logits, 1, 1));
                (1, v)
            }
            Head::Action => {
                let b = a.bins as u32;
                list.push(mm(r.hn, d, b, self.w("act.head.w"), self.w("act.head.b"), r.logits, 1, nn));
                (nn, b)
            }
        };
        debug_assert!(list.len() <= dispatches_per_forward(a.n_layers));
        let first = self.pending.dispatches;
        let mut blocks = vec![0u8; list.len() * PARAM_STRIDE as usize];
        for (i, (_, p, _)) in list.iter().enumerate() {
            let at = i * PARAM_STRIDE as usize;
            blocks[at..at + std::mem::size_of::<Params>()].copy_from_slice(bytemuck::bytes_of(p));
        }
        self.queue.write_buffer(&self.params, first as u64 * PARAM_STRIDE, &blocks);
        let enc = self.pending.encoder.get_or_insert_with(|| self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("policy decision") }));
        enc.copy_buffer_to_buffer(&self.inputs, staged, &self.act, u64::from(r.x) * 4, u64::from(nn * d) * 4);
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("policy forward"), timestamp_writes: None });
            for (i, (k, _, groups)) in list.iter().enumerate() {
                pass.set_pipeline(&self.pipelines[*k as usize]);
                pass.set_bind_group(0, &self.bind, &[((first + i) as u64 * PARAM_STRIDE) as u32]);
                pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
            }
        }
        let bytes = u64::from(rows * cols) * 4;
        if bytes > 0 {
            enc.copy_buffer_to_buffer(&self.act, u64::from(r.logits) * 4, &self.readback, 0, bytes);
        }
        self.pending.dispatches += list.len();
        self.pending.read = bytes;
        self.cache_len += n;
        Ok(())
    }

    /// Whether another forward fits the pending submission without submitting it first: it reads
    /// no logits yet and its parameter blocks leave room.
    fn can_defer(&self) -> bool {
        self.pending.read == 0 && self.pending.dispatches + dispatches_per_forward(self.cpu.weights().config.arch.n_layers) <= self.max_dispatches
    }

    /// Submits what was recorded and returns the logits its last forward asked for (empty when
    /// none did).
    async fn submit(&mut self) -> Result<Vec<f32>> {
        let Some(enc) = self.pending.encoder.take() else { return Ok(Vec::new()) };
        let bytes = std::mem::take(&mut self.pending.read);
        self.pending.dispatches = 0;
        self.queue.submit([enc.finish()]);
        self.counts.submissions += 1;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        self.counts.read_backs += 1;
        let raw = read_mapped(&self.readback, bytes, "the policy's logits").await?;
        Ok(raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect())
    }

    /// One decision on the GPU, with the CPU engine's control flow; `on_cot` sees each CoT token
    /// as it is produced (the page streams the text).
    ///
    /// A pass that needs no logits (the prefix; Mask CoT's forced `<think></think>`) is not
    /// submitted on its own: it goes in the submission of the next pass, so a Mask-CoT decision is
    /// one submission and one read-back, and a CoT token one each.
    pub async fn decide(&mut self, x: &Inputs<'_>, mode: CotMode, temperature: f32, rng: &mut Rng, on_cot: &mut dyn FnMut(u32)) -> Result<Decision> {
        self.cache_len = 0;
        // Whatever an earlier, failed decision left recorded is dropped with its cache.
        self.pending = Pending::default();
        let engine = self.cpu.clone();
        let (mut stepper, mut req) = Stepper::new(&engine, x, mode, temperature)?;
        loop {
            if !self.can_defer() {
                self.submit().await?;
            }
            self.record(&req)?;
            let logits = if req.head == Head::None { Vec::new() } else { self.submit().await? };
            match stepper.feed(&engine, &logits, rng, on_cot) {
                Some(next) => req = next,
                None => return Ok(stepper.finish()),
            }
        }
    }
}

/// `vla-lab bench decode`'s work on the WebGPU kernels (the page's GPU path; run from headless
/// Chromium by `tests-node/bench-decode-gpu.mjs`): the same observations, decoders, modes and
/// greedy decisions as [`super::bench::run`], the same lines, the platform named in the first and
/// the last `mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>`. Each decision is awaited to its
/// read-back before the next starts, as the page's are.
pub async fn bench(gpus: [&mut GpuEngine; 3], n: usize) -> Result<Vec<String>> {
    let engines = [gpus[0].engine().clone(), gpus[1].engine().clone(), gpus[2].engine().clone()];
    super::bench::check_order([&engines[0], &engines[1], &engines[2]])?;
    let adapter = gpus[0].adapter().to_string();
    let obs = super::bench::observations()?;
    /// Mean milliseconds, CoT tokens and submissions per decision.
    async fn time(g: &mut GpuEngine, mode: CotMode, obs: &[super::bench::Obs], n: usize) -> Result<(f64, f64, f64)> {
        let e = g.engine().clone();
        let mut rng = Rng::new(0);
        let mut cot = 0usize;
        let before = g.counts().submissions;
        let t0 = crate::clock::now_ms();
        for i in 0..n {
            let o = &obs[i % obs.len()];
            let ids = e.weights().config.instr_vocab.encode(&o.2);
            cot += g.decide(&super::bench::inputs(&e, o, &ids), mode, 0.0, &mut rng, &mut |_| {}).await?.cot.len();
        }
        let ms = (crate::clock::now_ms() - t0) / n as f64;
        Ok((ms, cot as f64 / n as f64, (g.counts().submissions - before) as f64 / n as f64))
    }
    let [hybrid, ar, ar_cot] = gpus;
    // One warm-up decision each (pipelines compiled, buffers touched).
    for g in [&mut *hybrid, &mut *ar, &mut *ar_cot] {
        time(g, CotMode::Mask, &obs, 1).await?;
    }
    let (mask, _, mask_subs) = time(hybrid, CotMode::Mask, &obs, n).await?;
    let (full, full_cot, full_subs) = time(hybrid, CotMode::Full, &obs, n).await?;
    let (ar_ms, _, ar_subs) = time(ar, CotMode::Mask, &obs, n).await?;
    let (ar_cot_ms, ar_cot_len, ar_cot_subs) = time(ar_cot, CotMode::Full, &obs, n).await?;
    let t = super::bench::Timings { mask, full, full_cot, ar: ar_ms, ar_cot: ar_cot_ms, ar_cot_len };
    let mut lines = super::bench::lines(&format!("wasm, WebGPU kernels on {adapter}"), [&engines[0], &engines[1], &engines[2]], n, t);
    // Before the last line, which stays the ratios.
    let last = lines.len() - 1;
    lines.insert(last, format!("submissions per decision (each with one read-back): hybrid mask-cot {mask_subs:.1}, full-cot {full_subs:.1}, ar {ar_subs:.1}, ar-cot {ar_cot_subs:.1}"));
    Ok(lines)
}
