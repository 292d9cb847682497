//! The page's 3D view on wgpu: WebGPU where the browser has an adapter, WebGL2 otherwise. It draws
//! the scene's collider triangles ([`crate::scene::visual`]) shaded as the policy's image is, plus
//! planar shadows cast by the key light onto the table so depth reads, from an orbit camera.
//!
//! Set-up (instance, adapter, device, pipeline) happens once in [`Viewer::create`]; each frame only
//! rewrites the vertex buffer and one uniform.

use crate::observe::{Camera, LIGHT_DIR, shade};
use crate::scene::Scene;
use crate::scene::visual::{MeshLibrary, Triangle};
use crate::{Error, Result};
use glam::Vec3;
use wgpu::util::DeviceExt;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    position: [f32; 3],
    colour: [f32; 3],
}

/// Shadow colour as a share of the table's lit colour.
const SHADOW: f32 = 0.55;
/// Height of the shadow plane above the table top, metres (keeps shadows in front in depth).
const SHADOW_LIFT: f32 = 0.0015;

/// Device-level state shared by the on-screen view and the offscreen renderer: set up once.
struct Gpu {
    /// Kept alive for the surfaces' sake: on WebGPU a dropped instance invalidates its surfaces.
    _instance: wgpu::Instance,
    /// Likewise kept: Chromium releases the device's instance once the adapter is collected
    /// ("A valid external Instance reference no longer exists", and nothing is drawn).
    _adapter: wgpu::Adapter,
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::RenderPipeline,
    uniforms: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    vertices: Option<(wgpu::Buffer, u64)>,
    backend: &'static str,
}

pub(crate) fn webgpu_instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor { backends: wgpu::Backends::BROWSER_WEBGPU, ..wgpu::InstanceDescriptor::new_without_display_handle() })
}

pub(crate) fn adapter_options<'a, 'w>(surface: Option<&'a wgpu::Surface<'w>>) -> wgpu::RequestAdapterOptions<'a, 'w> {
    wgpu::RequestAdapterOptions { power_preference: wgpu::PowerPreference::LowPower, force_fallback_adapter: false, compatible_surface: surface, apply_limit_buckets: false }
}

impl Gpu {
    async fn new(instance: wgpu::Instance, adapter: wgpu::Adapter, backend: &'static str, format: wgpu::TextureFormat) -> Result<Self> {
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("vla-lab viewer"),
                required_limits: wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
                ..Default::default()
            })
            .await
            .map_err(|e| gfx("request device", e))?;
        // GPU validation errors would otherwise vanish (no logger in the page): send them to the
        // console, where the page's tests look for errors.
        device.on_uncaptured_error(std::sync::Arc::new(|e: wgpu::Error| {
            web_sys::console::error_1(&format!("vla-lab viewer: GPU error: {e}").into());
        }));
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("viewer.wgsl"), source: wgpu::ShaderSource::Wgsl(include_str!("viewer.wgsl").into()) });
        let uniforms = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("viewer uniforms"),
            contents: bytemuck::cast_slice(&glam::Mat4::IDENTITY.to_cols_array()),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("viewer bind group layout"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None },
                count: None,
            }],
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("viewer bind group"),
            layout: &layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: uniforms.as_entire_binding() }],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some("viewer pipeline layout"), bind_group_layouts: &[Some(&layout)], immediate_size: 0 });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("viewer pipeline"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
                })],
            },
            primitive: wgpu::PrimitiveState { cull_mode: None, ..Default::default() },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState { module: &shader, entry_point: Some("fs_main"), compilation_options: Default::default(), targets: &[Some(format.into())] }),
            multiview_mask: None,
            cache: None,
        });
        Ok(Self { _instance: instance, _adapter: adapter, device, queue, pipeline, uniforms, bind_group, vertices: None, backend })
    }

    /// Uploads `verts` and draws them into `target` with depth buffer `depth`.
    fn draw(&mut self, target: &wgpu::TextureView, depth: &wgpu::TextureView, verts: &[Vertex], view_proj: glam::Mat4) -> wgpu::CommandEncoder {
        let bytes: &[u8] = bytemuck::cast_slice(verts);
        let need = (bytes.len() as u64).max(4);
        if self.vertices.as_ref().is_none_or(|(_, cap)| *cap < need) {
            let cap = need.next_power_of_two().max(1024);
            let buf = self.device.create_buffer(&wgpu::BufferDescriptor { label: Some("viewer vertices"), size: cap, usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
            self.vertices = Some((buf, cap));
        }
        let (vbuf, _) = self.vertices.as_ref().expect("the vertex buffer should exist after allocation");
        self.queue.write_buffer(vbuf, 0, bytes);
        self.queue.write_buffer(&self.uniforms, 0, bytemuck::cast_slice(&view_proj.to_cols_array()));
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("viewer frame") });
        {
            let bg = crate::observe::BACKGROUND.map(|c| f64::from(c) / 255.0);
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("viewer pass"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: target,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color { r: bg[0], g: bg[1], b: bg[2], a: 1.0 }), store: wgpu::StoreOp::Store },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: depth,
                    depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Store }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_vertex_buffer(0, vbuf.slice(..need));
            pass.draw(0..verts.len() as u32, 0..1);
        }
        enc
    }
}

pub(crate) fn gfx(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Graphics(format!("{what}: {e}"))
}

const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth24Plus;

/// The scene's triangles as vertices, shaded as the policy's image is, optionally with the planar
/// shadows of everything standing above the table.
fn build_vertices(meshes: &MeshLibrary, scene: &Scene, shadows: bool, tris: &mut Vec<Triangle>, verts: &mut Vec<Vertex>) {
    tris.clear();
    meshes.scene_triangles(scene, tris);
    verts.clear();
    if shadows {
        let table_lit = shade(&Triangle { p: [rapier3d::prelude::Vector::ZERO; 3], n: rapier3d::prelude::Vector::Z, colour: crate::scene::layout::WOOD });
        let shadow = table_lit.map(|c| c * SHADOW / 255.0);
        for t in tris.iter() {
            // Project along the light onto the table (only what stands above it casts).
            if t.p.iter().all(|p| p.z > 0.002) {
                for p in t.p {
                    let s = p.z / LIGHT_DIR.z;
                    verts.push(Vertex { position: [p.x - LIGHT_DIR.x * s, p.y - LIGHT_DIR.y * s, SHADOW_LIFT], colour: shadow });
                }
            }
        }
    }
    for t in tris.iter() {
        let c = shade(t).map(|v| v / 255.0);
        for p in t.p {
            verts.push(Vertex { position: [p.x, p.y, p.z], colour: c });
        }
    }
}

/// The page's 3D view on a canvas.
pub struct Viewer {
    gpu: Gpu,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    depth: wgpu::TextureView,
    meshes: MeshLibrary,
    tris: Vec<Triangle>,
    verts: Vec<Vertex>,
}

impl std::fmt::Debug for Viewer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Viewer").field("backend", &self.gpu.backend).finish()
    }
}

impl Viewer {
    /// Sets up the view on `canvas`: tries WebGPU first (the adapter is requested before the canvas
    /// is touched, so a failure leaves it free for WebGL2), then WebGL2.
    pub async fn create(canvas: web_sys::HtmlCanvasElement) -> Result<Self> {
        let (w, h) = (canvas.width().max(1), canvas.height().max(1));
        let webgpu = webgpu_instance();
        let (instance, surface, adapter, backend) = match webgpu.request_adapter(&adapter_options(None)).await {
            Ok(adapter) => {
                let surface = webgpu.create_surface(wgpu::SurfaceTarget::Canvas(canvas)).map_err(|e| gfx("WebGPU surface", e))?;
                (webgpu, surface, adapter, "WebGPU")
            }
            Err(webgpu_err) => {
                let gl = wgpu::Instance::new(wgpu::InstanceDescriptor { backends: wgpu::Backends::GL, ..wgpu::InstanceDescriptor::new_without_display_handle() });
                let surface = gl.create_surface(wgpu::SurfaceTarget::Canvas(canvas)).map_err(|e| gfx(&format!("no WebGPU adapter ({webgpu_err}), and WebGL2 surface"), e))?;
                let adapter = gl.request_adapter(&adapter_options(Some(&surface))).await.map_err(|e| gfx(&format!("no WebGPU adapter ({webgpu_err}), and no WebGL2 adapter"), e))?;
                (gl, surface, adapter, "WebGL2")
            }
        };
        let mut config = surface.get_default_config(&adapter, w, h).ok_or_else(|| Error::Graphics("the canvas surface is not supported by the adapter".into()))?;
        // Prefer a non-sRGB format: vertex colours are already display-referred bytes / 255.
        if let Some(f) = surface.get_capabilities(&adapter).formats.iter().find(|f| !f.is_srgb()) {
            config.format = *f;
        }
        let gpu = Gpu::new(instance, adapter, backend, config.format).await?;
        surface.configure(&gpu.device, &config);
        let depth = depth_view(&gpu.device, w, h);
        Ok(Self { gpu, surface, config, depth, meshes: MeshLibrary::new(20), tris: Vec::new(), verts: Vec::new() })
    }

    /// `"WebGPU"` or `"WebGL2"`.
    pub fn backend(&self) -> &'static str {
        self.gpu.backend
    }

    /// Follows a canvas resize, pixels.
    pub fn resize(&mut self, width: u32, height: u32) {
        let (w, h) = (width.max(1), height.max(1));
        if (w, h) != (self.config.width, self.config.height) {
            self.config.width = w;
            self.config.height = h;
            self.surface.configure(&self.gpu.device, &self.config);
            self.depth = depth_view(&self.gpu.device, w, h);
        }
    }

    /// Draws `scene` from an orbit camera around the workspace: `yaw` and `pitch` in radians,
    /// `distance` in metres.
    pub fn render(&mut self, scene: &Scene, yaw: f32, pitch: f32, distance: f32) -> Result<()> {
        build_vertices(&self.meshes, scene, true, &mut self.tris, &mut self.verts);
        let target = Vec3::new(0.38, 0.0, 0.16);
        let (cp, sp) = (crate::mathx::cos(pitch), crate::mathx::sin(pitch));
        let eye = target + Vec3::new(cp * crate::mathx::cos(yaw), cp * crate::mathx::sin(yaw), sp) * distance;
        let camera = Camera::looking(eye, target, 45f32.to_radians());
        let vp = camera.view_proj(self.config.width as f32 / self.config.height as f32);
        let frame = match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(f) | wgpu::CurrentSurfaceTexture::Suboptimal(f) => f,
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                self.surface.configure(&self.gpu.device, &self.config);
                return Ok(());
            }
            _ => return Ok(()), // timeout or occluded: skip this frame
        };
        let view = frame.texture.create_view(&Default::default());
        let enc = self.gpu.draw(&view, &self.depth, &self.verts, vp);
        self.gpu.queue.submit([enc.finish()]);
        self.gpu.queue.present(frame);
        Ok(())
    }
}

/// Renders `scene` through `camera` on a WebGPU device into a `size × size` RGBA image and reads
/// it back: the GPU path's equivalence test against the CPU renderer ([`crate::observe`]) uses it.
/// Without shadows, the GPU draws exactly the CPU renderer's triangles and colours.
pub async fn render_offscreen_webgpu(scene: &Scene, camera: &Camera, size: u32, shadows: bool) -> Result<Vec<u8>> {
    let instance = webgpu_instance();
    let adapter = instance.request_adapter(&adapter_options(None)).await.map_err(|e| gfx("no WebGPU adapter", e))?;
    let format = wgpu::TextureFormat::Rgba8Unorm;
    let mut gpu = Gpu::new(instance, adapter, "WebGPU", format).await?;
    let texture = gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: Some("offscreen colour"),
        size: wgpu::Extent3d { width: size, height: size, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    });
    let depth = depth_view(&gpu.device, size, size);
    let (mut tris, mut verts) = (Vec::new(), Vec::new());
    build_vertices(&MeshLibrary::new(12), scene, shadows, &mut tris, &mut verts);
    let mut enc = gpu.draw(&texture.create_view(&Default::default()), &depth, &verts, camera.view_proj(1.0));
    let row = (size * 4).div_ceil(256) * 256;
    let readback = gpu.device.create_buffer(&wgpu::BufferDescriptor { label: Some("offscreen readback"), size: u64::from(row * size), usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ, mapped_at_creation: false });
    enc.copy_texture_to_buffer(
        texture.as_image_copy(),
        wgpu::TexelCopyBufferInfo { buffer: &readback, layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row), rows_per_image: Some(size) } },
        wgpu::Extent3d { width: size, height: size, depth_or_array_layers: 1 },
    );
    gpu.queue.submit([enc.finish()]);
    let data = read_mapped(&readback, u64::from(row * size), "the offscreen image").await?;
    let mut out = Vec::with_capacity((size * size * 4) as usize);
    for y in 0..size {
        let start = (y * row) as usize;
        out.extend_from_slice(&data[start..start + (size * 4) as usize]);
    }
    Ok(out)
}

/// Maps the first `bytes` of a `MAP_READ` buffer (after the commands writing it were submitted),
/// copies them out and unmaps it; `what` names the data in errors. Waits up to [`MAP_TIMEOUT_MS`].
///
/// The wait is a promise that the mapping's callback resolves, raced against a timer: polling a
/// flag every millisecond instead costs each read-back 1–4 ms of timer latency (browsers clamp
/// nested timeouts to 4 ms), which an AR decision pays 56 times.
pub(crate) async fn read_mapped(buffer: &wgpu::Buffer, bytes: u64, what: &str) -> Result<Vec<u8>> {
    let done = std::rc::Rc::new(std::cell::Cell::new(None));
    let flag = done.clone();
    let mut resolve = None;
    let mapped = js_sys::Promise::new(&mut |res, _| resolve = Some(res));
    let resolve = resolve.expect("a Promise's executor runs at once");
    buffer.slice(..bytes).map_async(wgpu::MapMode::Read, move |r| {
        flag.set(Some(r.is_ok()));
        let _ = resolve.call0(&wasm_bindgen::JsValue::NULL);
    });
    let _ = wasm_bindgen_futures::JsFuture::from(js_sys::Promise::race(&js_sys::Array::of2(&mapped, &timer(MAP_TIMEOUT_MS)))).await;
    match done.get() {
        Some(true) => {}
        Some(false) => return Err(Error::Graphics(format!("mapping the buffer of {what} failed"))),
        None => return Err(Error::Graphics(format!("mapping the buffer of {what} timed out after {} s", MAP_TIMEOUT_MS / 1000))),
    }
    let out = buffer.slice(..bytes).get_mapped_range().map_err(|e| gfx(&format!("read back {what}"), e))?.to_vec();
    buffer.unmap();
    Ok(out)
}

/// How long [`read_mapped`] waits for a mapping, milliseconds.
const MAP_TIMEOUT_MS: i32 = 20_000;

/// Yields to the JS event loop for about `ms` milliseconds (browser or Node).
pub(crate) async fn sleep_ms(ms: i32) {
    let _ = wasm_bindgen_futures::JsFuture::from(timer(ms)).await;
}

/// A promise that `setTimeout` resolves after `ms` milliseconds (browser or Node).
fn timer(ms: i32) -> js_sys::Promise {
    js_sys::Promise::new(&mut |resolve, _| {
        let global = js_sys::global();
        let set_timeout: js_sys::Function = js_sys::Reflect::get(&global, &"setTimeout".into()).expect("setTimeout should exist").into();
        let _ = set_timeout.call2(&global, &resolve, &ms.into());
    })
}

fn depth_view(device: &wgpu::Device, w: u32, h: u32) -> wgpu::TextureView {
    device
        .create_texture(&wgpu::TextureDescriptor {
            label: Some("viewer depth"),
            size: wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        })
        .create_view(&Default::default())
}
