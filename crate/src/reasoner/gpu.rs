//! The reasoner's leaf evaluations on the page's WebGPU kernels (issue 13, part 7): the learned
//! world model's MLP and the value heads, each expansion's children in one submission and one
//! read-back per model, on the policy's own `matmul` kernel (`policy/kernels.wgsl`: bias and
//! SiLU fused; the same sums in the same order as [`super::file::Mlp::forward`]). The world
//! model's rows, the imagined states' rendering and encoding, and the tree stay on the CPU, as the
//! policy's control flow does ([`crate::policy::gpu`]).
//!
//! A CPU has no per-call cost to amortise (one MLP call over 84 rows is the multiply-adds of four
//! over 21: `vla-lab bench reasoner`'s `batched_speedup` about 1); a GPU call is a submission and a
//! read-back, whatever its size, so a search's leaves are batched here ([`bench`] measures it).

use super::search::{Config, Heads, ModelsOnCpu, Net};
use super::value::{ValueHead, ValueModel};
use super::world::LearnedWorld;
use super::{Parts, Reasoner};
use crate::policy::gpu::{Context, PARAM_STRIDE, Params, bind_layout, context};
use crate::viewer::{gfx, read_mapped};
use crate::{Error, Result};
use std::sync::Arc;
use wgpu::util::DeviceExt;

/// Parameter blocks the uniform buffer holds: one per layer of the deepest MLP.
const MAX_LAYERS: usize = 8;

/// One MLP's layers in the weight buffer.
#[derive(Debug, Clone)]
struct OnDevice {
    widths: Vec<usize>,
    /// `(weight, bias)` offsets, f32 elements.
    layers: Vec<(u32, u32)>,
}

/// Submissions and read-backs of a [`GpuMlps`] since it was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Command buffers submitted (one per MLP call).
    pub submissions: u64,
    /// Read-backs awaited (one per MLP call).
    pub read_backs: u64,
}

/// The reasoner's learned MLPs (the world model's, the image and token value heads) on a WebGPU
/// device: a search's [`super::search::Leaves`] ([`Heads`]).
pub struct GpuMlps {
    ctx: std::rc::Rc<Context>,
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    wts: wgpu::Buffer,
    params: wgpu::Buffer,
    /// Activations and read-back, grown to the largest call so far, and their bind group.
    act: Option<(wgpu::Buffer, wgpu::Buffer, wgpu::BindGroup, usize)>,
    nets: [OnDevice; 3],
    world: Arc<LearnedWorld>,
    value: Arc<ValueModel>,
    counts: Counts,
}

impl std::fmt::Debug for GpuMlps {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuMlps").field("adapter", &self.ctx.adapter).field("counts", &self.counts).finish()
    }
}

fn slot(net: Net) -> usize {
    match net {
        Net::World => 0,
        Net::Value(ValueHead::Image) => 1,
        Net::Value(ValueHead::Token) => 2,
    }
}

impl GpuMlps {
    /// Uploads `parts`' world model and value heads to the page's WebGPU device (an error if the
    /// browser has no adapter).
    pub async fn new(parts: &Parts) -> Result<Self> {
        let ctx = context().await?;
        let device = &ctx.device;
        let mut flat: Vec<f32> = Vec::new();
        let mut upload = |mlp: &super::file::Mlp| -> Result<OnDevice> {
            if mlp.layers.len() > MAX_LAYERS {
                return Err(Error::invalid("reasoner MLP", mlp.layers.len(), format!("at most {MAX_LAYERS} layers run on the WebGPU kernels")));
            }
            let layers = mlp
                .layers
                .iter()
                .map(|(w, b)| {
                    let wo = flat.len() as u32;
                    flat.extend_from_slice(w);
                    let bo = flat.len() as u32;
                    flat.extend_from_slice(b);
                    (wo, bo)
                })
                .collect();
            Ok(OnDevice { widths: mlp.widths.clone(), layers })
        };
        let nets = [upload(&parts.world.mlp)?, upload(&parts.value.value)?, upload(&parts.value.token)?];
        let wts = device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some("reasoner weights"), contents: bytemuck::cast_slice(&flat), usage: wgpu::BufferUsages::STORAGE });
        let params = device.create_buffer(&wgpu::BufferDescriptor { label: Some("reasoner params"), size: PARAM_STRIDE * MAX_LAYERS as u64, usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
        // `matmul` reads the uniform block, the weights and the activations only (bindings 0–2).
        let layout = bind_layout(device, "reasoner layout", &[true, false]);
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("kernels.wgsl"), source: wgpu::ShaderSource::Wgsl(include_str!("../policy/kernels.wgsl").into()) });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some("reasoner pipeline layout"), bind_group_layouts: &[Some(&layout)], immediate_size: 0 });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor { label: Some("matmul"), layout: Some(&pl), module: &shader, entry_point: Some("matmul"), compilation_options: Default::default(), cache: None });
        Ok(Self { pipeline, layout, wts, params, act: None, nets, world: parts.world.clone(), value: parts.value.clone(), counts: Counts::default(), ctx })
    }

    /// The adapter's name and type (SwiftShader is a CPU device).
    pub fn adapter(&self) -> &str {
        &self.ctx.adapter
    }

    /// Submissions and read-backs so far.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// Whether these are `parts`' models (the same files, loaded once).
    pub fn serves(&self, parts: &Parts) -> bool {
        Arc::ptr_eq(&self.world, &parts.world) && Arc::ptr_eq(&self.value, &parts.value)
    }

    /// The same models on the CPU.
    pub fn on_cpu(&self) -> ModelsOnCpu {
        ModelsOnCpu { world: self.world.clone(), value: self.value.clone() }
    }

    /// Activation and read-back buffers of at least `len` and `out` f32 elements.
    fn buffers(&mut self, len: usize, out: usize) -> &(wgpu::Buffer, wgpu::Buffer, wgpu::BindGroup, usize) {
        let need = len.max(out);
        if self.act.as_ref().is_none_or(|a| a.3 < need) {
            let size = need.next_power_of_two().max(1024);
            let device = &self.ctx.device;
            let act = device.create_buffer(&wgpu::BufferDescriptor { label: Some("reasoner activations"), size: (size * 4) as u64, usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC, mapped_at_creation: false });
            let readback = device.create_buffer(&wgpu::BufferDescriptor { label: Some("reasoner readback"), size: (size * 4) as u64, usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
            let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("reasoner bind group"),
                layout: &self.layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer: &self.params, offset: 0, size: wgpu::BufferSize::new(std::mem::size_of::<Params>() as u64) }),
                    },
                    wgpu::BindGroupEntry { binding: 1, resource: self.wts.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 2, resource: act.as_entire_binding() },
                ],
            });
            self.act = Some((act, readback, bind, size));
        }
        self.act.as_ref().expect("just made")
    }
}

impl Heads for GpuMlps {
    /// One submission (a `matmul` dispatch per layer, SiLU between them) and one read-back.
    async fn forward(&mut self, net: Net, x: &[f32], n: usize) -> Result<Vec<f32>> {
        if let Some(why) = self.ctx.lost() {
            return Err(Error::Graphics(format!("the WebGPU device was lost ({why})")));
        }
        let d = self.nets[slot(net)].clone();
        if n == 0 || x.len() != n * d.widths[0] {
            return Err(Error::invalid("reasoner MLP", x.len(), format!("{n} rows of {} values expected", d.widths[0])));
        }
        // Each layer's input at its own offset: the rows, then every layer's output.
        let mut at = vec![0usize];
        for w in &d.widths {
            at.push(at.last().copied().unwrap_or(0) + n * w);
        }
        let (len, out_w) = (at[d.widths.len()], *d.widths.last().unwrap_or(&0));
        let last = d.layers.len() - 1;
        let blocks: Vec<u8> = d
            .layers
            .iter()
            .zip(d.widths.windows(2))
            .enumerate()
            .flat_map(|(i, (&(w, b), io))| {
                let p = Params { n: n as u32, k: io[0] as u32, m: io[1] as u32, flags: if i < last { 1 | 2 } else { 1 }, x: at[i] as u32, w, b, out: at[i + 1] as u32, ..Default::default() };
                let mut block = vec![0u8; PARAM_STRIDE as usize];
                block[..std::mem::size_of::<Params>()].copy_from_slice(bytemuck::bytes_of(&p));
                block
            })
            .collect();
        let groups: Vec<[u32; 2]> = d.widths.windows(2).map(|io| [(io[1] as u32).div_ceil(64), n as u32]).collect();
        let (queue, device, pipeline) = (self.ctx.queue.clone(), self.ctx.device.clone(), self.pipeline.clone());
        let params = self.params.clone();
        let (act, readback, bind, _) = self.buffers(len, n * out_w).clone();
        queue.write_buffer(&params, 0, &blocks);
        queue.write_buffer(&act, 0, bytemuck::cast_slice(x));
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("reasoner leaves") });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("reasoner MLP"), timestamp_writes: None });
            pass.set_pipeline(&pipeline);
            for (i, g) in groups.iter().enumerate() {
                pass.set_bind_group(0, &bind, &[(i as u64 * PARAM_STRIDE) as u32]);
                pass.dispatch_workgroups(g[0], g[1], 1);
            }
        }
        let bytes = (n * out_w * 4) as u64;
        enc.copy_buffer_to_buffer(&act, (at[last + 1] * 4) as u64, &readback, 0, bytes);
        queue.submit([enc.finish()]);
        self.counts.submissions += 1;
        self.counts.read_backs += 1;
        let raw = read_mapped(&readback, bytes, "the reasoner's MLP outputs").await?;
        Ok(raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect())
    }
}

impl Reasoner {
    /// [`Reasoner::decide`] with the search's leaf evaluations on `gpu` (which must hold this
    /// reasoner's models: [`GpuMlps::serves`]).
    pub async fn decide_gpu(&mut self, gpu: &mut GpuMlps, scene: &crate::scene::Scene, instruction: &str, proposal: &[f32], dist: Option<&crate::eval::policy::ActionDistribution>, rng: &mut crate::rng::Rng) -> Result<Vec<f32>> {
        if !gpu.serves(self.parts()) {
            return Err(Error::invalid("reasoner", "GPU models", "the WebGPU kernels hold another reasoner's world model or value"));
        }
        self.decide_on(gpu, scene, instruction, proposal, dist, rng).await
    }
}

/// `vla-lab bench reasoner`'s work in the page (`tests-node/bench-reasoner-gpu.mjs`, headless
/// Chromium): the policy's decision on its WebGPU kernels, the search with its leaves on `gpu`,
/// and the batched vs one-at-a-time leaf evaluation on `gpu`; the CPU's leaves measured beside
/// them in the same run. The same lines as [`super::bench::run`], the platform named in the
/// first, the last `reasoner_over_policy=<r> batched_speedup=<s> sims_per_s=<n>`.
pub async fn bench(policy: &mut crate::policy::gpu::GpuEngine, gpu: &mut GpuMlps, parts: &Parts, n: usize, search: Config) -> Result<Vec<String>> {
    let adapter = gpu.adapter().to_string();
    let where_ = format!("wasm, WebGPU kernels on {adapter}");
    let scenes = super::bench::scenes()?;
    let settings = super::bench::settings(search);
    let mut reasoner = Reasoner::new(parts.clone(), settings)?;
    let mut cameras = super::bench::cameras();
    let mut rng = crate::rng::Rng::new(0);
    let mut m = super::bench::Means::default();
    let mut cpu_ms = 0.0;
    for i in 0..=n {
        let (scene, instr, task) = &scenes[i % scenes.len()];
        reasoner.set_task(*task)?;
        let engine = policy.engine().clone();
        let ids = engine.weights().config.instr_vocab.encode(instr);
        let t0 = crate::clock::now_ms();
        let (img, w) = (cameras.0.render(scene), cameras.1.render(scene));
        let x = crate::policy::infer::Inputs { image: &img.rgb, wrist: engine.wrist_input(&w.rgb), instr: &ids, proprio: crate::observe::Proprio::of(scene).to_array() };
        let d = policy.decide(&x, crate::policy::infer::CotMode::Full, 0.0, &mut rng, &mut |_| {}).await?;
        let (proposal, dist) = super::bench::proposal_of(&engine, d);
        let t1 = crate::clock::now_ms();
        let mut search_rng = rng.clone();
        reasoner.decide_gpu(gpu, scene, instr, &proposal, Some(&dist), &mut search_rng).await?;
        let t2 = crate::clock::now_ms();
        let gpu_tree = (reasoner.tree.chosen, reasoner.tree.injected);
        let timing = reasoner.timing;
        let mut cpu_rng = rng.clone();
        reasoner.decide(scene, instr, &proposal, Some(&dist), &mut cpu_rng)?;
        let t3 = crate::clock::now_ms();
        if (reasoner.tree.chosen, reasoner.tree.injected) != gpu_tree {
            web_sys::console::warn_1(&format!("bench reasoner: decision {i}: the WebGPU leaves chose {gpu_tree:?}, the CPU's {:?}", (reasoner.tree.chosen, reasoner.tree.injected)).into());
        }
        rng = search_rng;
        if i > 0 {
            m.add(t1 - t0, t2 - t1, &timing, &reasoner.tree, &proposal);
            cpu_ms += t3 - t2;
        }
    }
    let mut world = parts.world.as_ref().clone();
    let value = super::ImageValue::new(parts.value.clone(), settings.value);
    let leaves = super::bench::leaf_times(gpu, &mut world, value, &scenes, &settings.search, n).await?;
    let so_far = gpu.counts();
    let mut lines = super::bench::lines(&where_, parts, &settings, n, &m, &leaves);
    let last = lines.len() - 1;
    lines.insert(last, format!("the same searches with the CPU's leaves: {:.2} ms/decision (WebGPU leaves over CPU leaves {:.2})", cpu_ms / n as f64, m.search_ms / cpu_ms.max(1e-9)));
    lines.insert(last + 1, format!("WebGPU submissions so far {} (each with one read-back)", so_far.submissions));
    Ok(lines)
}

/// The learned models' outputs on `gpu` against the CPU's for `rows` rows of each net (the
/// browser test's equivalence check): the largest absolute difference per net, world first,
/// then the image and the token head's logits.
pub async fn max_differences(gpu: &mut GpuMlps, rows: usize, seed: u64) -> Result<[f32; 3]> {
    let mut cpu = gpu.on_cpu();
    let mut rng = crate::rng::Rng::new(seed);
    let mut out = [0.0f32; 3];
    for (o, net) in out.iter_mut().zip([Net::World, Net::Value(ValueHead::Image), Net::Value(ValueHead::Token)]) {
        let w = gpu.nets[slot(net)].widths[0];
        let x: Vec<f32> = (0..rows * w).map(|_| rng.normal()).collect();
        let (a, b) = (gpu.forward(net, &x, rows).await?, cpu.forward(net, &x, rows).await?);
        if a.len() != b.len() {
            return Err(gfx("compare the reasoner's MLPs", format!("{} outputs on the GPU, {} on the CPU", a.len(), b.len())));
        }
        *o = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    }
    Ok(out)
}
