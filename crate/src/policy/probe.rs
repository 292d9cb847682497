//! `vla-lab data probe`: a trained decoder run open loop on a dataset's own frames, its first
//! action of each decision against the clean label, split by the phase the demonstration was in
//! (the subtask's verb: reach, grasp, lift, move, place, open, press, push, …). Where closed-loop
//! success says only that a policy fails, this says in which phase its actions stop following the
//! expert's (native only).

use super::infer::{CotMode, Engine, Inputs};
use super::weights::PROPRIO_DIM;
use crate::Result;
use crate::dataset::Dataset;
use crate::rng::Rng;
use crate::scene::ACTION_DIM;

/// The open-loop fit of one phase.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct PhaseFit {
    /// The subtask's first word.
    pub phase: String,
    /// Frames probed.
    pub frames: usize,
    /// Per axis (x, y, z): frames where |label| > [`SIGN_MIN`], and of those, how many the
    /// policy's action had the label's sign.
    pub big: [usize; 3],
    /// See `big`.
    pub sign_agrees: [usize; 3],
    /// Mean |action − label| per axis (x, y, z), in action units.
    pub abs_err: [f64; 3],
    /// Frames where the gripper command had the label's sign.
    pub gripper_agrees: usize,
}

/// A label component counts for the sign agreement when larger than this (action units: the
/// expert moves at its speed limit of 1 far from its target).
pub const SIGN_MIN: f32 = 0.3;

/// Probes `engine` (Full CoT, greedy) on every `stride`-th frame of up to `episodes` successful
/// nominal demonstrations of `ds` spread over its tasks. Rows by phase in first-seen order,
/// then the total.
pub fn open_loop(engine: &Engine, ds: &Dataset, episodes: usize, stride: usize) -> Result<Vec<PhaseFit>> {
    let cfg = &engine.weights().config;
    let picked = crate::dataset::demonstrations(&ds.meta, episodes.max(1));
    let mut rows: Vec<PhaseFit> = Vec::new();
    let mut total = PhaseFit { phase: "all".into(), ..PhaseFit::default() };
    for i in picked {
        let m = &ds.meta.episodes[i];
        let ep = ds.episode(i)?;
        let instr = cfg.instr_vocab.encode(&m.instruction);
        for t in (0..ep.ticks).step_by(stride.max(1)) {
            let subtask = ep.cot_text(t).split("<subtask>").nth(1).unwrap_or("").trim_end_matches("</subtask>");
            let phase = subtask.split_whitespace().next().unwrap_or("?").to_string();
            let mut p = [0.0; PROPRIO_DIM];
            p.copy_from_slice(&ep.proprio[t * PROPRIO_DIM..(t + 1) * PROPRIO_DIM]);
            let x = Inputs { image: ep.image(t), wrist: engine.wrist_input(ep.wrist(t)), instr: &instr, proprio: p };
            let d = engine.decide(&x, CotMode::Full, 0.0, &mut Rng::new(0), &mut |_| {})?;
            let a = cfg.action_bins.decode(&d.bins[..ACTION_DIM]);
            let label = &ep.labels[t * ACTION_DIM..(t + 1) * ACTION_DIM];
            let k = match rows.iter().position(|r| r.phase == phase) {
                Some(k) => k,
                None => {
                    rows.push(PhaseFit { phase, ..PhaseFit::default() });
                    rows.len() - 1
                }
            };
            for r in [&mut rows[k], &mut total] {
                r.frames += 1;
                for ax in 0..3 {
                    r.abs_err[ax] += f64::from((a[ax] - label[ax]).abs());
                    if label[ax].abs() > SIGN_MIN {
                        r.big[ax] += 1;
                        r.sign_agrees[ax] += usize::from(a[ax].signum() == label[ax].signum());
                    }
                }
                r.gripper_agrees += usize::from((a[ACTION_DIM - 1] >= 0.0) == (label[ACTION_DIM - 1] >= 0.0));
            }
        }
    }
    rows.push(total);
    for r in &mut rows {
        for e in &mut r.abs_err {
            *e /= r.frames.max(1) as f64;
        }
    }
    Ok(rows)
}

/// One row as the command prints it.
pub fn line(r: &PhaseFit) -> String {
    let pct = |a: usize, b: usize| if b == 0 { "   -".to_string() } else { format!("{:3.0}%", 100.0 * a as f64 / b as f64) };
    format!(
        "{:<10} {:>6}  sign x {} y {} z {}  |err| x {:.3} y {:.3} z {:.3}  gripper {}",
        r.phase,
        r.frames,
        pct(r.sign_agrees[0], r.big[0]),
        pct(r.sign_agrees[1], r.big[1]),
        pct(r.sign_agrees[2], r.big[2]),
        r.abs_err[0],
        r.abs_err[1],
        r.abs_err[2],
        pct(r.gripper_agrees, r.frames)
    )
}
