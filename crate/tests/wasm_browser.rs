//! wasm in headless Chromium with its real WebGPU adapter (SwiftShader): the GPU renderer draws the
//! policy's view equal to the CPU renderer within a stated tolerance. Runs with
//! `--features browser-tests` through chromedriver (see .ci/test); not skipped in CI.
#![cfg(all(target_arch = "wasm32", feature = "browser-tests"))]

use vla_lab::observe::{Camera, Renderer};
use vla_lab::scene::Scene;
use wasm_bindgen_test::{console_log, wasm_bindgen_test, wasm_bindgen_test_configure};

wasm_bindgen_test_configure!(run_in_browser);

/// Per-channel difference above which a pixel counts as different. Colours are identical by
/// construction (same shading function); only coverage of edge pixels differs between the two
/// rasterisers, so differing pixels must be few.
const CHANNEL_TOLERANCE: i32 = 16;
/// Largest share of differing pixels: triangle edges at 64×64, rasterised with different rules
/// (measured: 0.17 % and 0.15 % for seeds 0 and 3).
const MAX_DIFFERING: f32 = 0.01;

#[wasm_bindgen_test]
async fn webgpu_render_equals_the_cpu_render_within_tolerance() {
    for seed in [0, 3] {
        let scene = Scene::new(seed);
        let cpu = Renderer::new(64, 64).render(&scene).to_rgba();
        let gpu = vla_lab::viewer::render_offscreen_webgpu(&scene, &Camera::agent_view(), 64, false)
            .await
            .expect("headless Chromium with --enable-unsafe-webgpu should offer a WebGPU adapter");
        assert_eq!(gpu.len(), cpu.len());
        let mut differing = 0;
        let mut first = Vec::new();
        for (i, (g, c)) in gpu.chunks_exact(4).zip(cpu.chunks_exact(4)).enumerate() {
            let d = (0..3).map(|k| (i32::from(g[k]) - i32::from(c[k])).abs()).max().unwrap_or(0);
            if d > CHANNEL_TOLERANCE {
                differing += 1;
                if first.len() < 5 {
                    first.push((i % 64, i / 64, &g[..3], &c[..3]));
                }
            }
        }
        let share = differing as f32 / (64.0 * 64.0);
        console_log!("seed {seed}: {differing} of 4096 pixels ({:.2}%) differ by more than {CHANNEL_TOLERANCE}/255 between WebGPU and CPU", share * 100.0);
        assert!(share <= MAX_DIFFERING, "seed {seed}: {differing} pixels ({:.1}%) differ; first (x, y, gpu, cpu): {first:?}", share * 100.0);
        let colours: std::collections::BTreeSet<&[u8]> = gpu.chunks_exact(4).collect();
        assert!(colours.len() > 8, "seed {seed}: the GPU image has only {} colours", colours.len());
    }
}
