//! wasm in headless Chromium with its real WebGPU adapter (SwiftShader): the GPU renderer draws the
//! policy's view equal to the CPU renderer within a stated tolerance, and the policy's WebGPU
//! kernels decide as the CPU engine does (same CoT and action tokens, probabilities within
//! [`PROB_TOLERANCE`], the same mean-bin actions), and the reasoner's leaf evaluations on those
//! kernels search as the CPU's do. Runs through chromedriver (`cargo test --test wasm_browser` with the wasm
//! flags, see .ci/test); not skipped in CI. It is named on its own rather than put behind a cargo
//! feature, so the crate is compiled once, with the same features, for the page and every wasm test.
#![cfg(target_arch = "wasm32")]

use vla_lab::observe::{Camera, Renderer};
use vla_lab::scene::Scene;
use wasm_bindgen_test::{console_log, wasm_bindgen_test, wasm_bindgen_test_configure};

wasm_bindgen_test_configure!(run_in_browser);

/// Largest difference between a GPU and a CPU action probability. Both sum in the same order
/// except the softmax's reductions (a tree on the GPU); measured differences are about 1e-7.
const PROB_TOLERANCE: f32 = 1e-4;

#[wasm_bindgen_test]
async fn webgpu_policy_kernels_decide_as_the_cpu_engine_does() {
    use std::sync::Arc;
    use vla_lab::policy::{gpu::GpuEngine, infer::{CotMode, Engine, Inputs}, weights::Weights};
    let files: [(&str, &[u8]); 3] = [
        ("hybrid", include_bytes!("../../assets/policy/hybrid/weights.bin")),
        ("ar", include_bytes!("../../assets/policy/ar/weights.bin")),
        ("ar-cot", include_bytes!("../../assets/policy/ar-cot/weights.bin")),
    ];
    for (name, bytes) in files {
        let engine = Arc::new(Engine::new(Weights::from_bytes(bytes, name).unwrap()));
        let mut gpu = GpuEngine::new(engine.clone()).await.expect("headless Chromium with --enable-unsafe-webgpu should offer a WebGPU adapter");
        for (suite, mode) in [(vla_lab::tasks::Suite::Goal, CotMode::Full), (vla_lab::tasks::Suite::Long, CotMode::Mask), (vla_lab::tasks::Suite::Spatial, CotMode::Random)] {
            let inst = vla_lab::tasks::find(suite, 3).unwrap().instance(1).unwrap();
            let scene = Scene::with_layout(inst.layout.clone());
            let img = Renderer::new(64, 64).render(&scene);
            let wrist = Renderer::wrist(vla_lab::observe::WRIST_SIZE).render(&scene);
            let p = vla_lab::observe::Proprio::of(&scene);
            let proprio = p.to_array();
            let instr = engine.weights().config.instr_vocab.encode(&inst.instruction);
            let x = Inputs { image: &img.rgb, wrist: engine.wrist_input(&wrist.rgb), instr: &instr, proprio };
            let cpu = engine.decide(&x, mode, 0.0, &mut vla_lab::rng::Rng::new(5), &mut |_| {}).unwrap();
            let mut streamed = 0;
            let before = gpu.counts();
            let t0 = vla_lab::clock::now_ms();
            let g = gpu.decide(&x, mode, 0.0, &mut vla_lab::rng::Rng::new(5), &mut |_| streamed += 1).await.unwrap();
            let ms = vla_lab::clock::now_ms() - t0;
            assert_eq!(streamed, g.cot.len(), "every CoT token is streamed");
            // The passes that need no logits (the prefix, a forced CoT) ride in the next pass's
            // submission: one submission and one read-back per generated CoT token and per
            // action pass (one for the hybrid's parallel block, one per token for AR).
            let a = &engine.weights().config.arch;
            let action_passes = if a.decoder.parallel_actions() { 1 } else { a.action_tokens() as u64 };
            let expected = if mode == CotMode::Full { g.cot.len() as u64 } else { 0 } + action_passes;
            let after = gpu.counts();
            assert_eq!(after.submissions - before.submissions, expected, "{name} {mode:?}: submissions per decision");
            assert_eq!(after.read_backs - before.read_backs, expected, "{name} {mode:?}: read-backs per decision");
            let worst = cpu.probs.iter().zip(&g.probs).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            console_log!("{name} {mode:?} on {}: {ms:.1} ms, {} CoT tokens, {} action tokens, largest probability difference {worst:.2e}", gpu.adapter(), g.cot.len(), g.bins.len());
            assert_eq!(g.cot, cpu.cot, "{name} {mode:?}: the GPU wrote another chain of thought");
            assert_eq!(g.bins, cpu.bins, "{name} {mode:?}: the GPU chose other action tokens");
            assert!(worst <= PROB_TOLERANCE, "{name} {mode:?}: probabilities differ by {worst}");
            // The page's default decoding, the bin of each token's mean, decodes the GPU's
            // probabilities to the CPU's actions: how far the GPU moves a mean, and how near
            // a bin edge the nearest mean lies, both in bins, are printed.
            let bins = &engine.weights().config.action_bins;
            let (gm, cm) = (vla_lab::policy::vla::mean_bin_actions(bins, &g.probs), vla_lab::policy::vla::mean_bin_actions(bins, &cpu.probs));
            let (cpu_mean, gpu_mean) = (vla_lab::policy::vla::mean_actions(bins, &cpu.probs), vla_lab::policy::vla::mean_actions(bins, &g.probs));
            let dim = |i: usize| i % vla_lab::scene::ACTION_DIM;
            let edge = cpu_mean.iter().enumerate().map(|(i, &m)| bins.edge_distance(dim(i), m)).fold(f32::INFINITY, f32::min);
            let moved = cpu_mean.iter().zip(&gpu_mean).enumerate().map(|(i, (&c, &g))| (bins.position(dim(i), c) - bins.position(dim(i), g)).abs()).fold(0.0f32, f32::max);
            console_log!("{name} {mode:?}: the GPU's means lie within {moved:.2e} bins of the CPU's; the nearest mean lies {edge:.2e} bins from a bin edge");
            assert_eq!(gm, cm, "{name} {mode:?}: the GPU's mean-bin actions are not the CPU's");
        }
    }
}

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

/// Largest difference between a GPU and a CPU output of the reasoner's MLPs (the world model's
/// normalised pose changes, the value heads' logits): the same `matmul` kernel as the policy's,
/// the same sums in the same order.
const MLP_TOLERANCE: f32 = 1e-4;

/// The reasoner's committed files (the page's).
fn committed_parts() -> vla_lab::reasoner::Parts {
    vla_lab::reasoner::Parts::from_bytes(
        include_bytes!("../../assets/reasoner/world_model.bin"),
        include_bytes!("../../assets/reasoner/value.bin"),
        include_bytes!("../../assets/reasoner/kde.bin"),
        ["world_model.bin", "value.bin", "kde.bin"],
    )
    .expect("the committed reasoner files load")
}

#[wasm_bindgen_test]
async fn webgpu_reasoner_leaves_search_as_the_cpus_do() {
    use vla_lab::policy::{infer::{CotMode, Engine, Inputs}, weights::Weights};
    use vla_lab::reasoner::{Reasoner, Settings, gpu::GpuMlps, search::Config};
    let parts = committed_parts();
    let mut gpu = GpuMlps::new(&parts).await.expect("headless Chromium with --enable-unsafe-webgpu should offer a WebGPU adapter");
    // Each net over 37 rows of unit-normal inputs: the kernels' outputs are the CPU's.
    let before = gpu.counts();
    let diff = vla_lab::reasoner::gpu::max_differences(&mut gpu, 37, 11).await.unwrap();
    console_log!("reasoner MLPs on {}: largest differences from the CPU: world {:.2e}, image value {:.2e}, token value {:.2e}", gpu.adapter(), diff[0], diff[1], diff[2]);
    assert!(diff.iter().all(|&d| d <= MLP_TOLERANCE), "GPU and CPU MLP outputs differ by {diff:?}");
    assert_eq!(gpu.counts().submissions - before.submissions, 3, "one submission per MLP call");
    assert_eq!(gpu.counts().read_backs - before.read_backs, 3, "one read-back per MLP call");

    // Searches with the WebGPU leaves choose as the CPU's do: the page's default (one pass, the
    // gate), and an iterated search two chunks deep whose selections read the Q values.
    let engine = Engine::new(Weights::from_bytes(include_bytes!("../../assets/policy/hybrid/weights.bin"), "hybrid").unwrap());
    let bins = &engine.weights().config.action_bins;
    for config in [Config::default(), Config { depth: 2, sims: Some(8), ..Config::default() }] {
        let settings = Settings { search: config, ..Settings::default() };
        let (mut on_gpu, mut on_cpu) = (Reasoner::new(parts.clone(), settings).unwrap(), Reasoner::new(parts.clone(), settings).unwrap());
        let mut margin = f32::INFINITY;
        for (i, (scene, instruction, task)) in vla_lab::reasoner::bench::scenes().unwrap().into_iter().enumerate() {
            let img = Renderer::new(64, 64).render(&scene);
            let wrist = Renderer::wrist(vla_lab::observe::WRIST_SIZE).render(&scene);
            let ids = engine.weights().config.instr_vocab.encode(&instruction);
            let x = Inputs { image: &img.rgb, wrist: engine.wrist_input(&wrist.rgb), instr: &ids, proprio: vla_lab::observe::Proprio::of(&scene).to_array() };
            let d = engine.decide(&x, CotMode::Full, 0.0, &mut vla_lab::rng::Rng::new(3), &mut |_| {}).unwrap();
            let proposal: Vec<f32> = d.bins.chunks_exact(vla_lab::scene::ACTION_DIM).flat_map(|b| bins.decode(b)).collect();
            let dist = vla_lab::eval::policy::ActionDistribution::of(bins, d.probs);
            on_gpu.set_task(task).unwrap();
            on_cpu.set_task(task).unwrap();
            let calls = gpu.counts().submissions;
            let a = on_gpu.decide_gpu(&mut gpu, &scene, &instruction, &proposal, Some(&dist), &mut vla_lab::rng::Rng::new(i as u64)).await.unwrap();
            let b = on_cpu.decide(&scene, &instruction, &proposal, Some(&dist), &mut vla_lab::rng::Rng::new(i as u64)).unwrap();
            let (tg, tc) = (&on_gpu.tree, &on_cpu.tree);
            // One world-model call and one value call per expansion, as on the CPU.
            let t = on_gpu.timing;
            assert_eq!(gpu.counts().submissions - calls, u64::from(t.world_calls + t.value_calls), "{config:?}: one submission per leaf call");
            assert_eq!((t.world_calls, t.value_calls, t.simulations), (on_cpu.timing.world_calls, on_cpu.timing.value_calls, on_cpu.timing.simulations));
            assert_eq!(tg.len(), tc.len(), "{config:?}, scene {i}: another tree");
            let worst = tg.q.iter().zip(&tc.q).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(worst <= MLP_TOLERANCE, "{config:?}, scene {i}: Q values differ by {worst}");
            assert_eq!((tg.chosen, tg.injected), (tc.chosen, tc.injected), "{config:?}, scene {i}: another choice");
            assert_eq!(a, b, "{config:?}, scene {i}: another executed chunk");
            // How near the choice came to another: the best root child's Q over the next best
            // of those with another action (a sample equal to the proposal ties with it exactly,
            // on both paths).
            if let Some(best) = tc.chosen {
                let runner_up = tc.children_of(vla_lab::reasoner::search::ROOT).filter(|&c| tc.action_of(c) != tc.action_of(best)).map(|c| tc.q[c]).fold(f32::NEG_INFINITY, f32::max);
                margin = margin.min(tc.q[best] - runner_up);
            }
        }
        console_log!("search {:?} on the WebGPU leaves: the CPU's choices in 4 scenes; the smallest lead of a chosen root child over another action's Q {margin:.2e} (0: two actions valued alike to the bit)", config.sims);
    }
}

#[wasm_bindgen_test]
async fn a_live_episode_with_the_reasoners_leaves_on_webgpu_is_the_cpus() {
    use std::sync::Arc;
    use vla_lab::eval::live::{LiveReasoner, LiveStack};
    use vla_lab::eval::{Episode, Observation, POLICY_STREAM, episode_seed};
    use vla_lab::policy::{infer::Engine, vla::ActionDecode, weights::Weights};
    use vla_lab::reasoner::{Reasoner, Settings, gpu::GpuMlps, search_elsewhere};
    use vla_lab::tasks::{Suite, find};
    let parts = committed_parts();
    let engine = Arc::new(Engine::new(Weights::from_bytes(include_bytes!("../../assets/policy/hybrid/weights.bin"), "hybrid").unwrap()));
    let mut gpu = GpuMlps::new(&parts).await.expect("a WebGPU adapter");
    let (suite, task, init) = (Suite::Goal, 2, 4);
    let inst = find(suite, task).unwrap().instance(init).unwrap();
    let seed = episode_seed(0, suite, task, init);
    let stack = || {
        let mut live = LiveStack::default();
        live.load(engine.clone());
        live.set_decode(ActionDecode::MeanBin);
        live.reasoner = Some(LiveReasoner::new(Reasoner::new(parts.clone(), Settings::default()).unwrap(), true));
        live
    };
    let ticks = 104;
    let mut cpu_live = stack();
    let mut ep = Episode::new(&inst, vla_lab::scene::Perturbation::default(), seed, POLICY_STREAM, &mut cpu_live);
    while ep.steps() < ticks && ep.tick(&mut cpu_live).is_some() {}
    let cpu = (ep.steps(), ep.result().hash);

    let mut live = stack();
    let (mut on_gpu, mut on_cpu) = (Reasoner::new(parts.clone(), Settings::default()).unwrap(), Reasoner::new(parts.clone(), Settings::default()).unwrap());
    let (mut s1, mut s2) = (None, None);
    let mut heads = gpu.on_cpu();
    let mut ep = Episode::new(&inst, vla_lab::scene::Perturbation::default(), seed, POLICY_STREAM, &mut live);
    let mut worst = 0.0f32;
    while ep.steps() < ticks {
        if ep.needs_decision() {
            let (image, wrist, proprio) = ep.observe();
            let obs = Observation { image: Some(&image), wrist: Some(&wrist), proprio, instruction: &inst.instruction, tick: ep.steps() };
            if let Some(req) = live.search_request(&obs, ep.scene()) {
                let g = search_elsewhere(&mut on_gpu, &mut s1, &mut gpu, &req).await.unwrap();
                let c = search_elsewhere(&mut on_cpu, &mut s2, &mut heads, &req).await.unwrap();
                let dq = g.tree.q.iter().zip(&c.tree.q).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
                let ds = g.tree.state.iter().zip(&c.tree.state).flat_map(|(a, b)| a.poses.iter().flatten().zip(b.poses.iter().flatten()).map(|(x, y)| (x - y).abs())).fold(0.0f32, f32::max);
                worst = worst.max(dq);
                console_log!("tick {}: GPU margin {:.2e} CPU margin {:.2e}, chosen {:?}/{:?} injected {:?}/{:?}, largest Q difference {dq:.2e}, largest pose difference {ds:.2e}, same action {}", req.tick, g.tree.margin, c.tree.margin, g.tree.chosen, c.tree.chosen, g.tree.injected, c.tree.injected, g.action == c.action);
                assert!(live.inject_search(g));
            }
        }
        if ep.tick(&mut live).is_none() {
            break;
        }
    }
    console_log!("live episode with WebGPU leaves: {} taken, {} set aside; largest Q difference {worst:.2e}", live.searches_handed, live.researched);
    assert_eq!((ep.steps(), ep.result().hash), cpu, "the WebGPU leaves changed the episode");
}
