//! The decoding benchmark (`vla-lab bench decode`, and the same in wasm): the latency of one
//! decision for hybrid Mask CoT, hybrid Full CoT, AR and AR-CoT on the same observations, one
//! thread, and the ratios the paper's Table 4 reports (0.175× and 1.4/4.0 there).

use super::infer::{CotMode, Engine, Inputs};
use super::layout::Decoder;
use crate::Result;

/// One observation: agent-view RGB image, wrist-view RGB image, instruction, raw proprio.
pub type Obs = (Vec<u8>, Vec<u8>, String, [f32; 8]);

/// The first frame of task 0 of every suite, rendered as the policy sees it.
pub fn observations() -> Result<Vec<Obs>> {
    let mut out = Vec::new();
    for suite in crate::tasks::Suite::ALL {
        let inst = crate::tasks::find(suite, 0)?.instance(0)?;
        let scene = crate::scene::Scene::with_layout(inst.layout.clone());
        let img = crate::observe::Renderer::new(crate::observe::DEFAULT_SIZE, crate::observe::DEFAULT_SIZE).render(&scene);
        let wrist = crate::observe::Renderer::wrist(crate::observe::WRIST_SIZE).render(&scene);
        let p = crate::observe::Proprio::of(&scene);
        let proprio = p.to_array();
        out.push((img.rgb, wrist.rgb, inst.instruction.clone(), proprio));
    }
    Ok(out)
}

/// The engine's inputs for observation `o`, its instruction encoded as `ids`.
pub fn inputs<'a>(e: &Engine, o: &'a Obs, ids: &'a [u32]) -> Inputs<'a> {
    Inputs { image: &o.0, wrist: e.wrist_input(&o.1), instr: ids, proprio: o.3 }
}

/// Milliseconds per decision and CoT tokens per decision of `e` in `mode` over `n` decisions.
pub fn time(e: &Engine, mode: CotMode, obs: &[Obs], n: usize) -> Result<(f64, f64)> {
    let mut rng = crate::rng::Rng::new(0);
    let mut cot = 0usize;
    let t0 = crate::clock::now_ms();
    for i in 0..n {
        let o = &obs[i % obs.len()];
        let ids = e.weights().config.instr_vocab.encode(&o.2);
        cot += e.decide(&inputs(e, o, &ids), mode, 0.0, &mut rng, &mut |_| {})?.cot.len();
    }
    Ok(((crate::clock::now_ms() - t0) / n as f64, cot as f64 / n as f64))
}

/// The benchmark's printed lines for the three decoders' engines; the last line is
/// `mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>`. `where_` names the platform.
pub fn run(hybrid: &Engine, ar: &Engine, ar_cot: &Engine, n: usize, where_: &str) -> Result<Vec<String>> {
    check_order([hybrid, ar, ar_cot])?;
    let obs = observations()?;
    // One warm-up decision each (allocator, caches).
    for e in [hybrid, ar, ar_cot] {
        time(e, CotMode::Mask, &obs, 1)?;
    }
    let (mask, _) = time(hybrid, CotMode::Mask, &obs, n)?;
    let (full, full_cot) = time(hybrid, CotMode::Full, &obs, n)?;
    let (ar_ms, _) = time(ar, CotMode::Mask, &obs, n)?;
    let (ar_cot_ms, ar_cot_len) = time(ar_cot, CotMode::Full, &obs, n)?;
    Ok(lines(&format!("{where_}, CPU engine, one thread"), [hybrid, ar, ar_cot], n, Timings { mask, full, full_cot, ar: ar_ms, ar_cot: ar_cot_ms, ar_cot_len }))
}

/// Refuses engines that are not hybrid, ar and ar-cot, in that order.
pub fn check_order(engines: [&Engine; 3]) -> Result<()> {
    let got = engines.map(Engine::decoder);
    if got != Decoder::ALL {
        return Err(crate::Error::invalid("decoders", got.map(Decoder::name).join(", "), "expected the order hybrid, ar, ar-cot"));
    }
    Ok(())
}

/// Milliseconds per decision of the four measured modes, and CoT tokens per decision of the two
/// that write one.
#[derive(Debug, Clone, Copy)]
pub struct Timings {
    pub mask: f64,
    pub full: f64,
    pub full_cot: f64,
    pub ar: f64,
    pub ar_cot: f64,
    pub ar_cot_len: f64,
}

/// The benchmark's lines for timings measured on `where_` (the platform and the engine) with the
/// engines `[hybrid, ar, ar_cot]` (their shapes and FLOPs); the last is
/// `mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>`, whatever ran the decisions.
pub fn lines(where_: &str, [hybrid, ar, ar_cot]: [&Engine; 3], n: usize, t: Timings) -> Vec<String> {
    let a = &hybrid.weights().config.arch;
    vec![
        format!(
            "bench decode ({where_}): {n} decisions each; chunk {} x 7 action tokens, d_model {}, {} layers, {} parameters (hybrid), {} (ar), {} (ar-cot)",
            a.chunk,
            a.d_model,
            a.n_layers,
            hybrid.weights().parameters(),
            ar.weights().parameters(),
            ar_cot.weights().parameters()
        ),
        format!("hybrid mask-cot: {:.2} ms/decision ({:.1} MFLOP)", t.mask, hybrid.flops(2) as f64 / 1e6),
        format!("hybrid full-cot: {:.2} ms/decision ({:.1} CoT tokens, {:.1} MFLOP)", t.full, t.full_cot, hybrid.flops(t.full_cot.round() as usize) as f64 / 1e6),
        format!("ar:              {:.2} ms/decision ({:.1} MFLOP)", t.ar, ar.flops(0) as f64 / 1e6),
        format!("ar-cot:          {:.2} ms/decision ({:.1} CoT tokens, {:.1} MFLOP)", t.ar_cot, t.ar_cot_len, ar_cot.flops(t.ar_cot_len.round() as usize) as f64 / 1e6),
        format!("mask_cot_over_ar={:.3} full_cot_over_ar_cot={:.3}", t.mask / t.ar, t.full / t.ar_cot),
    ]
}

