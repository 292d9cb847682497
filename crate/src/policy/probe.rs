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
    /// Frames whose label CoT tags objects with their locations (`red cube (left-front)`).
    pub tagged: usize,
    /// Of those, frames whose generated CoT wrote the same tags (every bracketed location, in
    /// order): where the chain of thought grounds the named objects in the image.
    pub tags_agree: usize,
}

/// The bracketed location tags of a chain of thought, in order (`red cube (left-front), basket
/// (right)` → `["left-front", "right"]`), spaces dropped (the decoder writes `left - front`).
pub fn tags(cot: &str) -> Vec<String> {
    cot.split('(').skip(1).filter_map(|s| s.split_once(')').map(|(t, _)| t.split_whitespace().collect())).collect()
}

/// A label component counts for the sign agreement when larger than this (action units: the
/// expert moves at its speed limit of 1 far from its target).
pub const SIGN_MIN: f32 = 0.3;

/// The tick ranges of [`TagFit`]: the first chunk (the hand has not moved toward anything yet),
/// the approach, and the rest.
pub const TAG_TICKS: [(usize, usize); 3] = [(0, 8), (8, 40), (40, usize::MAX)];

/// How often the generated CoT's location tags equal the label's, for one suite, in each of
/// [`TAG_TICKS`]: `(agree, tagged frames)`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct TagFit {
    /// The suite's name.
    pub suite: String,
    /// Per tick range.
    pub by_ticks: [(usize, usize); 3],
}

/// What [`open_loop`] measures.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Probe {
    /// By phase in first-seen order, then the total.
    pub phases: Vec<PhaseFit>,
    /// By suite in first-seen order.
    pub tags: Vec<TagFit>,
}

/// Probes `engine` (Full CoT, greedy) on every `stride`-th frame of up to `episodes` successful
/// nominal demonstrations of `ds` spread over its tasks.
pub fn open_loop(engine: &Engine, ds: &Dataset, episodes: usize, stride: usize) -> Result<Probe> {
    let cfg = &engine.weights().config;
    let picked = crate::dataset::demonstrations(&ds.meta, episodes.max(1));
    let mut rows: Vec<PhaseFit> = Vec::new();
    let mut total = PhaseFit { phase: "all".into(), ..PhaseFit::default() };
    let mut by_suite: Vec<TagFit> = Vec::new();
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
            let (label_cot, said) = (ep.cot_text(t), cfg.cot_vocab.decode_cot(&d.cot));
            let label_tags = tags(label_cot);
            let tags_agree = !label_tags.is_empty() && tags(&said) == label_tags;
            if !label_tags.is_empty() {
                let suite = m.suite.name();
                let row = row_of(&mut by_suite, |r| r.suite == suite, || TagFit { suite: suite.into(), ..TagFit::default() });
                let r = TAG_TICKS.iter().position(|&(a, b)| (a..b).contains(&t)).expect("the ranges cover every tick");
                row.by_ticks[r].0 += usize::from(tags_agree);
                row.by_ticks[r].1 += 1;
            }
            let a = cfg.action_bins.decode(&d.bins[..ACTION_DIM]);
            let label = &ep.labels[t * ACTION_DIM..(t + 1) * ACTION_DIM];
            let row = row_of(&mut rows, |r| r.phase == phase, || PhaseFit { phase: phase.clone(), ..PhaseFit::default() });
            for r in [row, &mut total] {
                r.frames += 1;
                for ax in 0..3 {
                    r.abs_err[ax] += f64::from((a[ax] - label[ax]).abs());
                    if label[ax].abs() > SIGN_MIN {
                        r.big[ax] += 1;
                        r.sign_agrees[ax] += usize::from(a[ax].signum() == label[ax].signum());
                    }
                }
                r.gripper_agrees += usize::from((a[ACTION_DIM - 1] >= 0.0) == (label[ACTION_DIM - 1] >= 0.0));
                if !label_tags.is_empty() {
                    r.tagged += 1;
                    r.tags_agree += usize::from(tags_agree);
                }
            }
        }
    }
    rows.push(total);
    for r in &mut rows {
        for e in &mut r.abs_err {
            *e /= r.frames.max(1) as f64;
        }
    }
    Ok(Probe { phases: rows, tags: by_suite })
}

/// The row of `rows` that `is` picks, pushed from `make` when there is none yet (rows stay in
/// first-seen order).
fn row_of<T>(rows: &mut Vec<T>, is: impl Fn(&T) -> bool, make: impl FnOnce() -> T) -> &mut T {
    let k = match rows.iter().position(is) {
        Some(k) => k,
        None => {
            rows.push(make());
            rows.len() - 1
        }
    };
    &mut rows[k]
}

/// One initial scene as the first decision sees it: both views rendered once, for any number of
/// instructions.
struct FirstFrame {
    scene: crate::scene::Scene,
    image: crate::observe::Image,
    wrist: crate::observe::Image,
}

impl FirstFrame {
    fn new(inst: &crate::tasks::Instance) -> Self {
        use crate::observe::{DEFAULT_SIZE, Renderer, WRIST_SIZE};
        let scene = crate::scene::Scene::with_layout(inst.layout.clone());
        let image = Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE).render(&scene);
        let wrist = Renderer::wrist(WRIST_SIZE).render(&scene);
        Self { scene, image, wrist }
    }

    /// The location tags of `engine`'s first decision (Full CoT, greedy) under `instruction`.
    fn tags(&self, engine: &Engine, instruction: &str) -> Result<Vec<String>> {
        let cfg = &engine.weights().config;
        let instr = cfg.instr_vocab.encode(instruction);
        let proprio = crate::observe::Proprio::of(&self.scene).to_array();
        let x = Inputs { image: &self.image.rgb, wrist: engine.wrist_input(&self.wrist.rgb), instr: &instr, proprio };
        let d = engine.decide(&x, CotMode::Full, 0.0, &mut Rng::new(0), &mut |_| {})?;
        Ok(tags(&cfg.cot_vocab.decode_cot(&d.cot)))
    }

    /// The zone the expert's chain of thought gives `object` here.
    fn zone(&self, object: &str) -> String {
        crate::expert::cot::location(&self.scene, object).to_string()
    }
}

/// Initial states `first..first + states` of `task`: the evaluation's, or with `demonstration` the
/// demonstration states.
fn initial_instances(task: &crate::tasks::Task, first: usize, states: usize, demonstration: bool) -> Result<Vec<crate::tasks::Instance>> {
    (first..first + states).map(|k| if demonstration { task.demo_instance(k) } else { task.instance(k) }).collect()
}

/// The first decision's location tags on the initial scenes themselves, against the expert's
/// chain of thought there, for one suite: `(agree, scenes)` for the first tag (the object the
/// task acts on first) and for every tag.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct FirstFrames {
    /// The suite's name.
    pub suite: String,
    /// The first tag.
    pub first: (usize, usize),
    /// Every tag, in order.
    pub all: (usize, usize),
}

/// Runs `engine`'s first decision (Full CoT, greedy) on the initial scene of `states` initial
/// states of every task of `suites` from state `first` on: the evaluation's, or with
/// `demonstration` the demonstration states (0…: the layouts the default dataset records;
/// [`crate::tasks::SHARED_FROM`]…: the layouts a suite's tasks share). This is the
/// frame the closed loop's first decision reads, where only the instruction and the image say
/// which object is meant.
pub fn first_frames(engine: &Engine, suites: &[crate::tasks::Suite], first: usize, states: usize, demonstration: bool) -> Result<Vec<FirstFrames>> {
    let mut out = Vec::new();
    for &suite in suites {
        let mut row = FirstFrames { suite: suite.name().into(), ..FirstFrames::default() };
        for task in crate::tasks::suite_tasks(suite) {
            for inst in initial_instances(&task, first, states, demonstration)? {
                let frame = FirstFrame::new(&inst);
                let want: Vec<String> = crate::expert::cot::relevant(&inst.goals).iter().map(|n| frame.zone(n)).collect();
                let said = frame.tags(engine, &inst.instruction)?;
                row.first.0 += usize::from(said.first() == want.first());
                row.first.1 += 1;
                row.all.0 += usize::from(said == want);
                row.all.1 += 1;
            }
        }
        out.push(row);
    }
    Ok(out)
}

/// The object suite's first frames with the instruction swapped: each initial scene given the
/// instructions of the five tasks that share its destination (pick up the red cube, the green
/// cube, … and place it in the basket). A policy that reads the object's name off the
/// instruction writes five different zones where the five objects lie in five zones.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Swap {
    /// Scenes by how many distinct first tags the five instructions got (index 0: one zone for
    /// all five, … index 4: five zones).
    pub distinct: [usize; 5],
    /// How many distinct zones the five named objects really lie in, over the same scenes.
    pub distinct_truth: [usize; 5],
    /// First tags equal to the named object's zone.
    pub right: usize,
    /// Decisions in all (five per scene).
    pub asked: usize,
}

/// [`Swap`] over `states` initial states of every object-suite task from state `first` on (the
/// evaluation's, or with `demonstration` the demonstration states). On the shared layouts
/// ([`crate::tasks::SHARED_FROM`]) the five tasks of a destination hold one scene, so each scene
/// is counted five times.
pub fn instruction_swap(engine: &Engine, first: usize, states: usize, demonstration: bool) -> Result<Swap> {
    use crate::tasks::Suite;
    let tasks = crate::tasks::suite_tasks(Suite::Object);
    // Each task's instruction and the object it names (the first its goals name), by destination.
    let named: Vec<(String, String, String)> = tasks
        .iter()
        .map(|t| {
            let inst = t.instance(0)?;
            let objs = crate::expert::cot::relevant(&inst.goals);
            Ok((inst.instruction.clone(), objs[0].clone(), objs.get(1).cloned().unwrap_or_default()))
        })
        .collect::<Result<_>>()?;
    let mut out = Swap::default();
    for (task, (_, _, destination)) in tasks.iter().zip(&named) {
        for inst in initial_instances(task, first, states, demonstration)? {
            let frame = FirstFrame::new(&inst);
            let (mut said, mut truth) = (Vec::new(), Vec::new());
            for (instruction, object, _) in named.iter().filter(|n| &n.2 == destination) {
                let first = frame.tags(engine, instruction)?.into_iter().next().unwrap_or_default();
                let zone = frame.zone(object);
                out.right += usize::from(first == zone);
                out.asked += 1;
                said.push(first);
                truth.push(zone);
            }
            for (mut v, counts) in [(said, &mut out.distinct), (truth, &mut out.distinct_truth)] {
                v.sort();
                v.dedup();
                counts[v.len().clamp(1, 5) - 1] += 1;
            }
        }
    }
    Ok(out)
}

/// A keypoint counts as on an object within this many pixels of the object's centre in the
/// 64-pixel agent view (a 4.5 cm cube is 3–5 pixels across there).
pub const TRACK_PX: f32 = 4.0;

/// One agent-view keypoint over the object suite's initial scenes: the object it lies nearest to
/// on average, and how often it is on it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct KeypointTrack {
    /// The stem's output map.
    pub channel: usize,
    /// The object (layout name) whose centre it is nearest to on average.
    pub object: String,
    /// Its mean distance from that object's centre, pixels.
    pub mean_px: f32,
    /// Scenes in which it lies within [`TRACK_PX`] of that object's centre.
    pub within: usize,
    /// Scenes with that object.
    pub scenes: usize,
    /// The keypoint's own RMS distance from its mean position, pixels: near 0 for a map that
    /// stays put (a fixture, the table), larger for one that follows what moves.
    pub spread_px: f32,
}

/// For every agent-view keypoint of `engine`, over the initial scenes of `states` states of every
/// object-suite task from state `first` (as [`first_frames`]), the object it tracks best: whether
/// the encoder sees each object apart before anything asks which one is meant (the keypoints do
/// not read the instruction without FiLM).
pub fn keypoint_tracking(engine: &Engine, first: usize, states: usize, demonstration: bool) -> Result<Vec<KeypointTrack>> {
    use crate::observe::{Camera, DEFAULT_SIZE, Renderer};
    use std::collections::BTreeMap;
    let camera = Camera::agent_view();
    let half = DEFAULT_SIZE as f32 / 2.0;
    // Per scene: the keypoints and every object's image position.
    type Scene = (Vec<[f32; 2]>, BTreeMap<String, [f32; 2]>);
    let mut scenes: Vec<Scene> = Vec::new();
    for task in crate::tasks::suite_tasks(crate::tasks::Suite::Object) {
        for inst in initial_instances(&task, first, states, demonstration)? {
            // The agent view alone: the keypoints read no wrist view.
            let image = Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE).render(&crate::scene::Scene::with_layout(inst.layout.clone()));
            let instr = engine.weights().config.instr_vocab.encode(&inst.instruction);
            let kps = engine.view_keypoints(0, &image.rgb, &instr);
            let objects = inst
                .layout
                .objects
                .iter()
                .filter_map(|o| Some((o.name.clone(), camera.image_xy(glam::Vec3::from(o.position), 1.0)?)))
                .collect();
            scenes.push((kps, objects));
        }
    }
    let px = |a: [f32; 2], b: [f32; 2]| half * ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let names: std::collections::BTreeSet<&String> = scenes.iter().flat_map(|(_, o)| o.keys()).collect();
    let channels = scenes.first().map_or(0, |(k, _)| k.len());
    let mut out = Vec::new();
    for c in 0..channels {
        let n = scenes.len() as f32;
        let mean = scenes.iter().fold([0.0, 0.0], |m, (k, _)| [m[0] + k[c][0] / n, m[1] + k[c][1] / n]);
        let spread_px = (scenes.iter().map(|(k, _)| px(k[c], mean).powi(2)).sum::<f32>() / n).sqrt();
        let mut best: Option<KeypointTrack> = None;
        for &name in &names {
            let d: Vec<f32> = scenes.iter().filter_map(|(k, o)| Some(px(k[c], *o.get(name)?))).collect();
            let mean_px = d.iter().sum::<f32>() / d.len() as f32;
            if best.as_ref().is_none_or(|b| mean_px < b.mean_px) {
                let within = d.iter().filter(|&&v| v <= TRACK_PX).count();
                best = Some(KeypointTrack { channel: c, object: name.clone(), mean_px, within, scenes: d.len(), spread_px });
            }
        }
        out.extend(best);
    }
    Ok(out)
}

/// One keypoint's row as the command prints it.
pub fn keypoint_line(r: &KeypointTrack) -> String {
    format!("keypoint {:>2}  nearest {:<14} mean {:5.1} px  within {TRACK_PX} px in {} of {:<4}  spread {:5.1} px", r.channel, r.object, r.mean_px, pct(r.within, r.scenes), r.scenes, r.spread_px)
}

/// The swap's line as the command prints it.
pub fn swap_line(r: &Swap) -> String {
    let counts = |c: &[usize; 5]| c.iter().enumerate().map(|(i, n)| format!("{}: {n}", i + 1)).collect::<Vec<_>>().join(", ");
    format!(
        "instruction swap, object suite (each scene with the five instructions of its destination): scenes by distinct first tags {}; the named objects' own zones {}; first tag right {} of {}",
        counts(&r.distinct),
        counts(&r.distinct_truth),
        r.right,
        r.asked
    )
}

/// One suite's first-frame tags as the command prints it.
pub fn first_line(r: &FirstFrames) -> String {
    format!("{:<10} first tag {} of {:<4}  every tag {} of {}", r.suite, pct(r.first.0, r.first.1), r.first.1, pct(r.all.0, r.all.1), r.all.1)
}

fn pct(a: usize, b: usize) -> String {
    if b == 0 { "   -".to_string() } else { format!("{:3.0}%", 100.0 * a as f64 / b as f64) }
}

/// One suite's tag agreement as the command prints it.
pub fn tag_line(r: &TagFit) -> String {
    let cells: Vec<String> = r.by_ticks.iter().map(|&(a, n)| format!("{} of {n:<4}", pct(a, n))).collect();
    format!("{:<10} {}", r.suite, cells.join("  "))
}

/// One row as the command prints it.
pub fn line(r: &PhaseFit) -> String {
    format!(
        "{:<10} {:>6}  sign x {} y {} z {}  |err| x {:.3} y {:.3} z {:.3}  gripper {}  tags {}",
        r.phase,
        r.frames,
        pct(r.sign_agrees[0], r.big[0]),
        pct(r.sign_agrees[1], r.big[1]),
        pct(r.sign_agrees[2], r.big[2]),
        r.abs_err[0],
        r.abs_err[1],
        r.abs_err[2],
        pct(r.gripper_agrees, r.frames),
        pct(r.tags_agree, r.tagged)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_are_the_bracketed_locations_in_order_with_spaces_dropped() {
        let label = "<think>initial frame. red cube (left-front), basket (right). the red cube stands free.</think><subtask>reach the red cube</subtask>";
        assert_eq!(tags(label), ["left-front", "right"]);
        // The decoder's spelling of the same tags compares equal; another location does not.
        assert_eq!(tags("<think>initial frame . red cube ( left - front ) , basket ( right ) .</think>"), tags(label));
        assert_ne!(tags("red cube (left-back), basket (right)"), tags(label));
        assert!(tags("<think>the gripper is open.</think><subtask>finish</subtask>").is_empty());
    }
}
