//! Training the reasoner's parts natively with burn (`vla-lab train world-model`, `vla-lab train
//! value`), and the KDE prior's points.
//!
//! - **World model**: every `stride`-th tick `t` of every episode, successes and failure rollouts
//!   alike (the paper fine-tunes its world model on failures too), gives one row per body: its
//!   features at `t` with the actions `t..t+chunk` → its pose change to `t+chunk`. Features and
//!   targets are standardised; MSE.
//! - **Value**: the successful episodes' frames down-sampled every `stride` ticks, labelled by
//!   linear interpolation over the down-sampled sequence (frame `i` of `m` gets `i / (m − 1)`),
//!   encoded once by the frozen encoder and standardised; the image head is fit with MSE through a sigmoid, the token
//!   head with cross-entropy over the progress buckets.
//! - **KDE prior**: action chunks at every `chunk`-th tick, each with its task id, a seeded
//!   subsample of at most `kde_points` spread evenly over the tasks (so that `--kde-scope task`
//!   has every task's share): `train world-model` takes the successful episodes' executed
//!   actions; `train kde` the nominal demonstrations' clean labels (what the policy learns to
//!   propose), from an offset drawn per episode.
//!
//! All seeded: the same data, recipe and seed give the same files.

use super::file::{Mlp, TensorFile};
use super::state::{Bodies, WorldState};
use super::value::{BUCKETS, ValueModel, bucket_of};
use super::world::{self, LearnedWorld};
use crate::dataset::{Dataset, Episode};
use crate::numeric::Dtype;
use crate::policy::weights::Weights;
use crate::rng::Rng;
use crate::scene::{ACTION_DIM, Scene};
use crate::{Error, Result};
use burn::module::{Module, Param};
use burn::optim::AdamWConfig;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Int, Tensor, TensorData, activation};
use std::path::Path;

/// A recipe for one of the small MLPs.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Recipe {
    /// `tiny` (tests) or `default`.
    pub name: String,
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// Passes over the data.
    pub epochs: usize,
    /// Rows per step.
    pub batch: usize,
    /// AdamW learning rate (constant).
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f32,
    /// Ticks between samples.
    pub stride: usize,
    /// Episodes used at most (0: all), spread over the dataset.
    pub max_episodes: usize,
    /// KDE points kept at most (world-model runs write the prior).
    pub kde_points: usize,
    /// The value's labels (value runs only).
    #[serde(default)]
    pub labels: ValueLabels,
    /// Which episodes are learned from (`--episodes`).
    #[serde(default)]
    pub episodes: EpisodeSet,
}

pub use crate::dataset::EpisodeSet;

/// What the value is trained to predict (`train value --value-labels`, issue 13 part 4).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ValueLabels {
    /// The paper's linear progress `i / (m − 1)` over a successful episode's frames (successes only).
    #[default]
    Progress,
    /// The Monte-Carlo return `γ^(T−1−t)` of a successful episode's tick t (T its ticks) and 0 on
    /// every frame of a failure: successes and failure rollouts alike.
    Return,
    /// The episode's outcome on every frame (the return with γ = 1: 1 for a success, 0 for a
    /// failure), so the value estimates the chance of success from here.
    Outcome,
    /// The privileged oracle value ([`super::value::OracleValue`]) of each frame's stored state,
    /// scaled by the episode's first frame as a search scales it by its first state: a value
    /// distilled from the ceiling's judge. An ablation, not a deployable label: it says whether
    /// the value's input (the agent view through the frozen encoder) can rank states at all.
    Oracle,
}

/// The return's discount per control tick: 0.995 (a state 140 ticks, 7 s, before the end of a
/// success is worth one half).
pub const RETURN_GAMMA: f64 = 0.995;

impl ValueLabels {
    /// Parses `--value-labels`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "progress" => Ok(Self::Progress),
            "return" => Ok(Self::Return),
            "outcome" => Ok(Self::Outcome),
            "oracle" => Ok(Self::Oracle),
            _ => Err(Error::invalid("--value-labels", s, "expected progress, return, outcome or oracle")),
        }
    }
}

impl Recipe {
    /// The world model's recipe `name`.
    pub fn world(name: &str) -> Result<Self> {
        match name {
            "default" => Ok(Self { name: name.into(), hidden: vec![128, 128], epochs: 4, batch: 512, lr: 2e-3, weight_decay: 1e-4, stride: 2, max_episodes: 0, kde_points: 2048, labels: ValueLabels::Progress, episodes: EpisodeSet::All }),
            "tiny" => Ok(Self { name: name.into(), hidden: vec![32], epochs: 30, batch: 64, lr: 5e-3, weight_decay: 0.0, stride: 4, max_episodes: 3, kde_points: 64, labels: ValueLabels::Progress, episodes: EpisodeSet::All }),
            _ => Err(Error::invalid("--preset", name, "expected tiny or default")),
        }
    }
    /// The value's recipe `name`.
    pub fn value(name: &str) -> Result<Self> {
        match name {
            "default" => Ok(Self { name: name.into(), hidden: vec![64], epochs: 30, batch: 256, lr: 1e-3, weight_decay: 1e-4, stride: 4, max_episodes: 0, kde_points: 0, labels: ValueLabels::Progress, episodes: EpisodeSet::All }),
            "tiny" => Ok(Self { name: name.into(), hidden: vec![16], epochs: 100, batch: 32, lr: 3e-3, weight_decay: 0.0, stride: 8, max_episodes: 3, kde_points: 0, labels: ValueLabels::Progress, episodes: EpisodeSet::All }),
            _ => Err(Error::invalid("--preset", name, "expected tiny or default")),
        }
    }
}

/// The loss an MLP is fit with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Loss {
    /// Mean squared error of the raw output.
    Mse,
    /// Mean squared error of the sigmoid of the output (targets in [0, 1]).
    SigmoidMse,
    /// Cross-entropy; the targets are class indices.
    CrossEntropy,
}

#[derive(Module, Debug)]
struct Net {
    params: Vec<Param<Tensor<2>>>,
}

impl Net {
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let layers = self.params.len() / 2;
        let mut h = x;
        for l in 0..layers {
            h = h.matmul(self.params[2 * l].val()) + self.params[2 * l + 1].val();
            if l + 1 < layers {
                h = activation::silu(h);
            }
        }
        h
    }
}

/// What fitting reported: the mean loss of each epoch, and the loss over all rows before and after.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Fit {
    /// Mean training loss per epoch.
    pub epochs: Vec<f32>,
    /// Loss over every row before the first step.
    pub initial: f32,
    /// Loss over every row after the last.
    pub last: f32,
}

fn loss_of(net: &Net, x: Tensor<2>, y: &[f32], n: usize, out: usize, loss: Loss, device: &Device) -> Tensor<1> {
    let z = net.forward(x);
    match loss {
        Loss::Mse | Loss::SigmoidMse => {
            let t = Tensor::<2>::from_data(TensorData::new(y.to_vec(), [n, out]), device);
            let z = if loss == Loss::SigmoidMse { activation::sigmoid(z) } else { z };
            (z - t).powi_scalar(2).mean()
        }
        Loss::CrossEntropy => {
            let t = Tensor::<2, Int>::from_data(TensorData::new(y.iter().map(|&v| v as i64).collect::<Vec<i64>>(), [n, 1]), device);
            -activation::log_softmax(z, 1).gather(1, t).mean()
        }
    }
}

/// Fits an MLP `widths` (input, hidden..., output) to rows `x` (`[n][widths[0]]`) and targets `y`
/// (`[n][out]`, or `[n]` class indices for cross-entropy), seeded.
pub fn fit(x: &[f32], y: &[f32], widths: &[usize], loss: Loss, r: &Recipe, seed: u64, on_epoch: &mut dyn FnMut(usize, f32)) -> Result<(Mlp, Fit)> {
    let (din, dout) = (widths[0], *widths.last().expect("widths"));
    let n = x.len() / din;
    let ycols = if loss == Loss::CrossEntropy { 1 } else { dout };
    if n == 0 || x.len() != n * din || y.len() != n * ycols {
        return Err(Error::invalid("training rows", n, format!("{} inputs of width {din} and {} targets do not pair up", x.len(), y.len())));
    }
    let device = Device::flex().autodiff();
    device.seed(seed);
    let mut rng = Rng::new(seed);
    let mut params = Vec::new();
    for w in widths.windows(2) {
        let std = (1.0 / w[0] as f32).sqrt();
        let m: Vec<f32> = (0..w[0] * w[1]).map(|_| std * rng.normal()).collect();
        params.push(Param::from_tensor(Tensor::<2>::from_data(TensorData::new(m, [w[0], w[1]]), &device)));
        params.push(Param::from_tensor(Tensor::<2>::from_data(TensorData::new(vec![0.0f32; w[1]], [1, w[1]]), &device)));
    }
    let mut net = Net { params };
    let mut optim = AdamWConfig::new().with_weight_decay(r.weight_decay).init();
    // The loss over every row, on a copy of the net that tracks no gradient: with the tracked
    // parameters, each 4096-row pass left its activations in the autodiff graph until the next
    // backward, about 5 GB per pass over the 2.7 M rows of a world model's 2240 episodes (the peak
    // went from 12.2 GB to 3.0 GB, the file bit for bit the same).
    let whole = |net: &Net| {
        let net = &net.clone().no_grad();
        let (mut sum, mut rows) = (0.0f64, 0usize);
        for s in (0..n).step_by(4096) {
            let e = (s + 4096).min(n);
            let xt = Tensor::<2>::from_data(TensorData::new(x[s * din..e * din].to_vec(), [e - s, din]), &device);
            let l = loss_of(net, xt, &y[s * ycols..e * ycols], e - s, dout, loss, &device);
            sum += f64::from(crate::policy::model::scalar(&l)) * (e - s) as f64;
            rows += e - s;
        }
        (sum / rows as f64) as f32
    };
    let initial = whole(&net);
    let mut epochs = Vec::new();
    let mut order: Vec<usize> = (0..n).collect();
    for epoch in 0..r.epochs {
        for i in (1..n).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let (mut sum, mut steps) = (0.0f64, 0usize);
        for idx in order.chunks(r.batch) {
            let xb: Vec<f32> = idx.iter().flat_map(|&i| x[i * din..(i + 1) * din].iter().copied()).collect();
            let yb: Vec<f32> = idx.iter().flat_map(|&i| y[i * ycols..(i + 1) * ycols].iter().copied()).collect();
            let xt = Tensor::<2>::from_data(TensorData::new(xb, [idx.len(), din]), &device);
            let l = loss_of(&net, xt, &yb, idx.len(), dout, loss, &device);
            let v = crate::policy::model::scalar(&l);
            if !v.is_finite() {
                return Err(Error::invalid("training", format!("loss {v} at epoch {epoch}"), "lower the learning rate"));
            }
            let grads = GradientsParams::from_grads(l.backward(), &net);
            net = optim.step(r.lr, net, grads);
            sum += f64::from(v);
            steps += 1;
        }
        let mean = (sum / steps.max(1) as f64) as f32;
        epochs.push(mean);
        on_epoch(epoch, mean);
    }
    let last = whole(&net);
    let values: Vec<Vec<f32>> = net.params.iter().map(|p| p.val().into_data().as_slice::<f32>().expect("f32").to_vec()).collect();
    let layers = values.chunks_exact(2).map(|wb| (wb[0].clone(), wb[1].clone())).collect();
    Ok((Mlp { layers, widths: widths.to_vec() }, Fit { epochs, initial, last }))
}

fn pick(ds: &Dataset, successes_only: bool, r: &Recipe) -> Vec<usize> {
    let max = r.max_episodes;
    let takes = |e: &crate::dataset::EpisodeMeta| (!successes_only || e.success) && r.episodes.takes(e.mode);
    let mut chosen: Vec<usize> = (0..ds.meta.episodes.len()).filter(|&i| takes(&ds.meta.episodes[i])).collect();
    if max > 0 && chosen.len() > max {
        let step = chosen.len() as f64 / max as f64;
        chosen = (0..max).map(|i| chosen[(i as f64 * step) as usize]).collect();
    }
    chosen
}

/// Episode `i`'s scene at its initial state and its stored bodies, checked against the names the
/// dataset stores.
fn episode_scene(ds: &Dataset, i: usize) -> Result<(Scene, Bodies)> {
    let m = &ds.meta.episodes[i];
    let inst = crate::tasks::find(m.suite, m.task)?.any_instance(m.init)?;
    let scene = Scene::with_layout(inst.layout);
    let names: Vec<&str> = scene.named_bodies().iter().filter(|b| b.name != "table").map(|b| b.name.as_str()).collect();
    if names != m.bodies.iter().map(String::as_str).collect::<Vec<_>>() {
        return Err(Error::Data { file: ds.dir.join("dataset.json").display().to_string(), reason: format!("episode `{}` stores bodies {:?}, its scene has {names:?}", m.file, m.bodies) });
    }
    let bodies = Bodies::of(&scene);
    Ok((scene, bodies))
}

fn state_at(ep: &Episode, t: usize) -> WorldState {
    let nb = ep.n_bodies;
    WorldState { poses: (0..nb).map(|b| ep.poses[(t * nb + b) * 7..(t * nb + b + 1) * 7].try_into().expect("7 values")).collect() }
}

/// The `chunk` actions of `rows` (`[ticks][7]`: an episode's executed actions or its labels)
/// from tick `t`, the last repeated past the end.
fn chunk_at(rows: &[f32], t: usize, chunk: usize) -> Vec<f32> {
    let ticks = rows.len() / ACTION_DIM;
    (0..chunk).flat_map(|k| {
        let tt = (t + k).min(ticks - 1);
        rows[tt * ACTION_DIM..(tt + 1) * ACTION_DIM].to_vec()
    }).collect()
}

fn stats(rows: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (rows.len() / width).max(1) as f64;
    let mut mean = vec![0.0f64; width];
    for r in rows.chunks_exact(width) {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += f64::from(*v) / n;
        }
    }
    let mut var = vec![0.0f64; width];
    for r in rows.chunks_exact(width) {
        for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
            *s += (f64::from(*v) - m).powi(2) / n;
        }
    }
    (mean.iter().map(|&m| m as f32).collect(), var.iter().map(|&v| (v.sqrt() as f32).max(1e-4)).collect())
}

fn standardise(rows: &mut [f32], mean: &[f32], std: &[f32]) {
    for r in rows.chunks_exact_mut(mean.len()) {
        for ((v, m), s) in r.iter_mut().zip(mean).zip(std) {
            *v = (*v - m) / s;
        }
    }
}

/// What a training run wrote and measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Trained {
    /// Episodes read.
    pub episodes: usize,
    /// Training rows.
    pub rows: usize,
    /// Parameters.
    pub parameters: usize,
    /// Fits (one per head).
    pub fits: Vec<(String, Fit)>,
    /// Held-out figure (world model: mean position error of the hand over one chunk, metres, on
    /// every 10th episode, held out; value: mean absolute progress error on the held-out episodes).
    pub held_out: f32,
    /// The baseline the held-out figure compares with (world model: predicting no motion; value:
    /// predicting 0.5).
    pub baseline: f32,
    /// Value runs: the held-out episodes' success-vs-failure AUC at equal t (the probability that
    /// a success's frame scores above a failure's frame at the same tick) and the pairs it is over;
    /// `None` where the held-out episodes hold no such pair.
    pub auc: Option<(f32, usize)>,
}

fn io(p: &Path, e: std::io::Error) -> Error {
    Error::Data { file: p.display().to_string(), reason: e.to_string() }
}

/// One training run's inputs.
#[derive(Debug, Clone, Copy)]
pub struct Run<'a> {
    /// The dataset directory.
    pub data: &'a Path,
    /// Where the files go.
    pub out: &'a Path,
    /// The recipe.
    pub recipe: &'a Recipe,
    /// Seeds initialisation, shuffling and subsampling.
    pub seed: u64,
    /// Threads for loading the dataset.
    pub threads: usize,
    /// The command line, recorded in the files.
    pub command: &'a str,
}

/// `vla-lab train world-model`: writes `out/world_model.bin` and `out/kde.bin`, for `chunk`-action
/// chunks.
pub fn train_world(run: &Run<'_>, chunk: usize, on_epoch: &mut dyn FnMut(usize, f32)) -> Result<Trained> {
    let Run { data, out, recipe: r, seed, threads, command } = *run;
    let ds = Dataset::open(data)?;
    let chosen = pick(&ds, false, r);
    if chosen.is_empty() {
        return Err(Error::Data { file: data.join("dataset.json").display().to_string(), reason: format!("no episode to learn from (--episodes {})", r.episodes.name()) });
    }
    let eps = crate::par::map_indexed(chosen.len(), threads, &|| Ok(()), &|_, i| ds.episode_states(chosen[i]), &|_| {})?;
    let mut classes = None;
    let (mut x, mut y) = (Vec::new(), Vec::new());
    let mut held_hand = Vec::new();
    let mut kde = Vec::new();
    for (k, (ep, &i)) in eps.iter().zip(&chosen).enumerate() {
        let (_, bodies) = episode_scene(&ds, i)?;
        if *classes.get_or_insert(bodies.classes()) != bodies.classes() {
            return Err(Error::Data { file: data.display().to_string(), reason: "episodes with arms of different body counts".into() });
        }
        let held = chosen.len() >= 10 && k % 10 == 9;
        for t in (0..ep.ticks.saturating_sub(chunk)).step_by(r.stride.max(1)) {
            let (s, s2) = (state_at(ep, t), state_at(ep, t + chunk));
            let a = chunk_at(&ep.actions, t, chunk);
            if held {
                held_hand.push((bodies.clone(), s, a, s2));
                continue;
            }
            world::features(&s, &bodies, &a, &mut x);
            for (p, q) in s.poses.iter().zip(&s2.poses) {
                y.extend_from_slice(&world::delta(p, q));
            }
        }
        if ds.meta.episodes[i].success {
            let m = &ds.meta.episodes[i];
            for t in (0..ep.ticks).step_by(chunk) {
                kde.push((m.suite.task_id(m.task), chunk_at(&ep.actions, t, chunk)));
            }
        }
    }
    let classes = classes.expect("at least one episode");
    let fw = world::feature_width(classes, chunk);
    let (im, is) = stats(&x, fw);
    let (om, os) = stats(&y, 7);
    standardise(&mut x, &im, &is);
    standardise(&mut y, &om, &os);
    let widths: Vec<usize> = std::iter::once(fw).chain(r.hidden.iter().copied()).chain(std::iter::once(7)).collect();
    let rows = x.len() / fw;
    let (mlp, fit) = fit(&x, &y, &widths, Loss::Mse, r, seed, on_epoch)?;
    let mut model = LearnedWorld::new(mlp, [im, is, om, os], classes, chunk);
    // Held out: the hand's position error after one chunk, against "nothing moves".
    let (mut err, mut base) = (0.0f64, 0.0f64);
    for (bodies, s, a, s2) in &held_hand {
        let p = model.predict_states(bodies, &[s], a).remove(0);
        let h = bodies.hand;
        let d = |u: &[f32; 7], v: &[f32; 7]| ((u[0] - v[0]).powi(2) + (u[1] - v[1]).powi(2) + (u[2] - v[2]).powi(2)).sqrt();
        err += f64::from(d(&p.poses[h], &s2.poses[h]));
        base += f64::from(d(&s.poses[h], &s2.poses[h]));
    }
    let m = held_hand.len().max(1) as f64;
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    let training = serde_json::json!({ "command": command, "recipe": r, "seed": seed, "data": data.display().to_string(), "episodes": eps.len(), "rows": rows, "fit": fit });
    let file = model.to_file(training.clone());
    file.save(&out.join("world_model.bin"), Dtype::F16)?;
    // The KDE prior's points: a seeded subsample of the successful chunks, even over the tasks.
    let kf = kde_file(kde, r.kde_points, usize::MAX, chunk, seed, serde_json::json!({ "chunk": chunk, "training": training, "actions": "executed" }), data)?;
    kf.save(&out.join("kde.bin"), Dtype::F16)?;
    let parameters = file.parameters();
    Ok(Trained { episodes: eps.len(), rows, parameters, fits: vec![("world".into(), fit)], held_out: (err / m) as f32, baseline: (base / m) as f32, auc: None })
}

/// The KDE file of `chunks` (`(task id, chunk)`): each task's chunks shuffled (seeded) and cut to
/// `per_task`, then taken a round at a time, one per task, until `cap` points (so each task keeps
/// an equal share as far as it has chunks); tensors `points` `[n, chunk × 7]` and `task` `[n, 1]`.
fn kde_file(chunks: Vec<(usize, Vec<f32>)>, cap: usize, per_task: usize, chunk: usize, seed: u64, meta: serde_json::Value, data: &Path) -> Result<TensorFile> {
    let mut rng = Rng::new(seed).split(0x4DE);
    let mut by_task: Vec<Vec<Vec<f32>>> = vec![Vec::new(); crate::tasks::TASKS];
    for (t, c) in chunks {
        by_task[t].push(c);
    }
    for group in &mut by_task {
        for i in (1..group.len()).rev() {
            group.swap(i, rng.below(i as u64 + 1) as usize);
        }
        group.truncate(per_task);
    }
    // Round r takes every task's r-th chunk, until `cap` points.
    let rounds = by_task.iter().map(Vec::len).max().unwrap_or(0);
    let picked = (0..rounds).flat_map(|r| by_task.iter().enumerate().filter_map(move |(t, g)| g.get(r).map(|c| (t, c))));
    let (mut points, mut tasks) = (Vec::new(), Vec::new());
    for (t, c) in picked.take(cap.max(2)) {
        points.extend_from_slice(c);
        tasks.push(t as f32);
    }
    if tasks.len() < 2 {
        return Err(Error::Data { file: data.display().to_string(), reason: "fewer than 2 successful action chunks for the KDE prior".into() });
    }
    let n = tasks.len();
    Ok(TensorFile {
        kind: super::KDE_KIND.into(),
        meta,
        tensors: vec![super::file::Tensor { name: "points".into(), shape: [n, chunk * ACTION_DIM], data: points }, super::file::Tensor { name: "task".into(), shape: [n, 1], data: tasks }],
    })
}

/// `vla-lab train kde`: writes `out/kde.bin` from the nominal demonstrations' clean labels (the
/// expert's noiseless commands, what the policy is trained to propose), `chunk`-action chunks
/// every `chunk` ticks from an offset drawn per episode, `per_task` points per task at most.
/// Returns (points, episodes read).
pub fn train_kde(data: &Path, out: &Path, chunk: usize, per_task: usize, seed: u64, threads: usize, command: &str) -> Result<(usize, usize)> {
    let ds = Dataset::open(data)?;
    crate::dataset::check_held_out(&ds.meta, &data.join("dataset.json").display().to_string())?;
    let chosen = crate::dataset::demonstrations(&ds.meta, 0);
    if chosen.is_empty() {
        return Err(Error::Data { file: data.join("dataset.json").display().to_string(), reason: "no successful nominal demonstration to fit the KDE on".into() });
    }
    let mut rng = Rng::new(seed).split(0x4DF);
    let offsets: Vec<usize> = chosen.iter().map(|_| rng.below(chunk as u64) as usize).collect();
    let per_episode = crate::par::map_indexed(
        chosen.len(),
        threads,
        &|| Ok(()),
        &|_, i| {
            let ep = ds.episode(chosen[i])?;
            let m = &ds.meta.episodes[chosen[i]];
            Ok((offsets[i]..ep.ticks.saturating_sub(chunk)).step_by(chunk).map(|t| (m.suite.task_id(m.task), chunk_at(&ep.labels, t, chunk))).collect::<Vec<_>>())
        },
        &|_| {},
    )?;
    let chunks: Vec<(usize, Vec<f32>)> = per_episode.into_iter().flatten().collect();
    let meta = serde_json::json!({ "chunk": chunk, "actions": "clean labels", "training": { "command": command, "seed": seed, "data": data.display().to_string(), "episodes": chosen.len(), "per_task": per_task } });
    let kf = kde_file(chunks, usize::MAX, per_task, chunk, seed, meta, data)?;
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    kf.save(&out.join("kde.bin"), Dtype::F16)?;
    Ok((kf.tensors[1].shape[0], chosen.len()))
}

/// `vla-lab train value`: writes `out/value.bin`, its encoder taken from the policy `encoder`.
pub fn train_value(run: &Run<'_>, encoder: &Weights, on_epoch: &mut dyn FnMut(usize, f32)) -> Result<Trained> {
    let Run { data, out, recipe: r, seed, threads, command } = *run;
    let ds = Dataset::open(data)?;
    if ds.meta.image != [encoder.config.arch.image; 2] {
        return Err(Error::Data { file: data.join("dataset.json").display().to_string(), reason: format!("images {:?}, the encoder reads {}×{}", ds.meta.image, encoder.config.arch.image, encoder.config.arch.image) });
    }
    // Every episode is read: progress labels train on the successes, return labels on all; every
    // 10th episode is held out either way (the AUC compares successes with failures there).
    let chosen = pick(&ds, false, r);
    if !chosen.iter().any(|&i| ds.meta.episodes[i].success) {
        return Err(Error::Data { file: data.join("dataset.json").display().to_string(), reason: format!("no successful episode to learn from (--episodes {})", r.episodes.name()) });
    }
    // Only every stride-th agent image is read, so only those are kept (the rest, and the wrist
    // images, are dropped as each episode is read: on 2000 policy episodes the peak was 14.6 GB
    // before, 4.3 GB after, and the value file the old code wrote is the same bit for bit).
    let stride = r.stride.max(1);
    let read = |_: &mut (), i: usize| -> Result<Strided> {
        let ep = ds.episode(chosen[i])?;
        let frames: Vec<usize> = (0..ep.ticks).step_by(stride).collect();
        let oracle = if r.labels == ValueLabels::Oracle { oracle_labels(&ds, chosen[i], &ep, &frames)? } else { Vec::new() };
        Ok(Strided { ticks: ep.ticks, images: frames.iter().map(|&t| ep.image(t).to_vec()).collect(), oracle })
    };
    let eps = crate::par::map_indexed(chosen.len(), threads, &|| Ok(()), &read, &|_| {})?;
    let mut held_frames: Vec<(usize, bool)> = Vec::new(); // (tick, success) per held-out frame
    let mut held_trained: Vec<bool> = Vec::new(); // whether the frame is of the kind trained on
    let hidden = r.hidden.first().copied().unwrap_or(64);
    let enc = ValueModel::new(encoder, Mlp { layers: vec![], widths: vec![0, hidden, 1] }, Mlp { layers: vec![], widths: vec![0, hidden, BUCKETS] }, (vec![], vec![]))?;
    let fw = enc.feature_width();
    let (mut x, mut y, mut hx, mut hy) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (k, (ep, &i)) in eps.iter().zip(&chosen).enumerate() {
        let held = chosen.len() >= 10 && k % 10 == 9;
        let success = ds.meta.episodes[i].success;
        let trained = success || r.labels != ValueLabels::Progress;
        if !trained && !held {
            continue;
        }
        let frames: Vec<usize> = (0..ep.ticks).step_by(stride).collect();
        let m = frames.len();
        for (j, &t) in frames.iter().enumerate() {
            let label = match (r.labels, success) {
                (ValueLabels::Progress, _) => {
                    if m > 1 {
                        j as f32 / (m - 1) as f32
                    } else {
                        1.0
                    }
                }
                (ValueLabels::Return, true) => libm::pow(RETURN_GAMMA, (ep.ticks - 1 - t) as f64) as f32,
                (ValueLabels::Return | ValueLabels::Outcome, false) => 0.0,
                (ValueLabels::Outcome, true) => 1.0,
                (ValueLabels::Oracle, _) => ep.oracle[j],
            };
            if held {
                held_frames.push((t, success));
                held_trained.push(trained);
            }
            let (xs, ys) = if held { (&mut hx, &mut hy) } else { (&mut x, &mut y) };
            enc.features(&ep.images[j], &ds.meta.episodes[i].instruction, xs);
            ys.push(label);
        }
    }
    let rows = y.len();
    let (fm, fs) = stats(&x, fw);
    standardise(&mut x, &fm, &fs);
    let (vmlp, vfit) = fit(&x, &y, &[fw, hidden, 1], Loss::SigmoidMse, r, seed, on_epoch)?;
    let classes: Vec<f32> = y.iter().map(|&p| bucket_of(p) as f32).collect();
    let (tmlp, tfit) = fit(&x, &classes, &[fw, hidden, BUCKETS], Loss::CrossEntropy, r, seed.wrapping_add(1), on_epoch)?;
    let model = ValueModel::new(encoder, vmlp, tmlp, (fm, fs))?;
    let n = hy.len();
    let (mut err, mut base, mut counted) = (0.0f64, 0.0f64, 0usize);
    let mut auc = None;
    if n > 0 {
        let v = model.score(&hx, n, super::value::ValueHead::Image);
        for ((p, t), &tr) in v.iter().zip(&hy).zip(&held_trained) {
            if tr {
                err += f64::from((p - t).abs());
                base += f64::from((0.5 - t).abs());
                counted += 1;
            }
        }
        auc = equal_t_auc(&held_frames, &v);
    }
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    let training = serde_json::json!({ "command": command, "recipe": r, "seed": seed, "data": data.display().to_string(), "episodes": eps.len(), "rows": rows, "image_head": vfit, "token_head": tfit });
    let file = model.to_file(training);
    file.save(&out.join("value.bin"), Dtype::F16)?;
    Ok(Trained { episodes: eps.len(), rows, parameters: file.parameters(), fits: vec![("image".into(), vfit), ("token".into(), tfit)], held_out: (err / counted.max(1) as f64) as f32, baseline: (base / counted.max(1) as f64) as f32, auc })
}

/// An episode's length and its agent images every stride-th tick (what the value learns from),
/// and with `--value-labels oracle` those frames' oracle values.
struct Strided {
    ticks: usize,
    images: Vec<Vec<u8>>,
    oracle: Vec<f32>,
}

/// The oracle value of episode `i`'s stored state at each of `frames`, scaled by its first frame.
fn oracle_labels(ds: &Dataset, i: usize, ep: &Episode, frames: &[usize]) -> Result<Vec<f32>> {
    use super::search::Evaluator;
    let m = &ds.meta.episodes[i];
    let inst = crate::tasks::find(m.suite, m.task)?.any_instance(m.init)?;
    let (scene, bodies) = episode_scene(ds, i)?;
    let states: Vec<WorldState> = frames.iter().map(|&t| state_at(ep, t)).collect();
    let mut oracle = super::value::OracleValue::new(inst.goals);
    oracle.evaluate(&scene, &bodies, &m.instruction, &states.iter().collect::<Vec<_>>())
}

/// The probability that a success's frame scores above a failure's frame at the same tick (ties
/// count half), over every such pair of `frames` (`(tick, success)`, scored `values`); `None`
/// without a pair.
pub fn equal_t_auc(frames: &[(usize, bool)], values: &[f32]) -> Option<(f32, usize)> {
    let mut by_t: std::collections::BTreeMap<usize, (Vec<f32>, Vec<f32>)> = std::collections::BTreeMap::new();
    for (&(t, s), &v) in frames.iter().zip(values) {
        let e = by_t.entry(t).or_default();
        if s { e.0.push(v) } else { e.1.push(v) }
    }
    let (mut wins, mut pairs) = (0.0f64, 0usize);
    for (succ, fail) in by_t.values() {
        for a in succ {
            for b in fail {
                wins += if a > b { 1.0 } else if a == b { 0.5 } else { 0.0 };
                pairs += 1;
            }
        }
    }
    (pairs > 0).then(|| ((wins / pairs as f64) as f32, pairs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_equal_t_auc_compares_successes_with_failures_at_the_same_tick_only() {
        // Tick 0: success 0.9 vs failures 0.5 and 0.9 (one win, one tie); tick 4: success 0.2 vs
        // failure 0.3 (a loss). A failure at tick 8 has no success to meet. (1 + 0.5 + 0) / 3.
        let frames = [(0, true), (0, false), (0, false), (4, true), (4, false), (8, false)];
        let values = [0.9, 0.5, 0.9, 0.2, 0.3, 0.0];
        let (auc, pairs) = equal_t_auc(&frames, &values).unwrap();
        assert_eq!(pairs, 3);
        assert!((auc - 0.5).abs() < 1e-6, "{auc}");
        // A value that ranks every success above every failure at its tick: 1, whatever the ticks'
        // levels (a clock that rises with t would not help here).
        let frames = [(0, true), (0, false), (5, true), (5, false)];
        assert_eq!(equal_t_auc(&frames, &[0.2, 0.1, 0.9, 0.8]), Some((1.0, 2)));
        assert_eq!(equal_t_auc(&[(0, true), (1, false)], &[0.5, 0.5]), None);
        assert!(ValueLabels::parse("progress").is_ok() && ValueLabels::parse("outcome").is_ok());
        assert!(ValueLabels::parse("reward").unwrap_err().to_string().contains("progress, return, outcome or oracle"));
    }

    #[test]
    fn the_episode_set_takes_the_policy_episodes_apart_from_the_experts() {
        use crate::expert::Mode;
        let modes = [Mode::Nominal, Mode::Perturbed, Mode::EarlyRelease, Mode::WrongTarget, Mode::Policy];
        let taken = |set: EpisodeSet| modes.iter().filter(|&&m| set.takes(m)).count();
        assert_eq!((taken(EpisodeSet::All), taken(EpisodeSet::Policy), taken(EpisodeSet::Expert)), (5, 1, 4));
        assert!(EpisodeSet::Policy.takes(Mode::Policy) && !EpisodeSet::Expert.takes(Mode::Policy));
        for set in [EpisodeSet::All, EpisodeSet::Policy, EpisodeSet::Expert] {
            assert_eq!(EpisodeSet::parse(set.name()).unwrap(), set);
        }
        let e = EpisodeSet::parse("demos").unwrap_err().to_string();
        assert!(e.contains("--episodes") && e.contains("demos"), "{e}");
    }

    #[test]
    fn fitting_lowers_the_loss_of_each_kind() {
        let mut rng = Rng::new(1);
        let n = 256;
        let x: Vec<f32> = (0..n * 3).map(|_| rng.normal()).collect();
        let reg: Vec<f32> = x.chunks_exact(3).map(|r| r[0] - 0.5 * r[1] * r[2]).collect();
        let prob: Vec<f32> = x.chunks_exact(3).map(|r| 1.0 / (1.0 + (-2.0 * r[0]).exp())).collect();
        let cls: Vec<f32> = x.chunks_exact(3).map(|r| if r[0] + r[1] > 0.0 { 1.0 } else { 0.0 }).collect();
        let recipe = Recipe { epochs: 20, batch: 32, ..Recipe::value("tiny").unwrap() };
        for (y, widths, loss) in [(&reg, [3, 16, 1], Loss::Mse), (&prob, [3, 16, 1], Loss::SigmoidMse), (&cls, [3, 16, 2], Loss::CrossEntropy)] {
            let (mlp, f) = fit(&x, y, &widths, loss, &recipe, 3, &mut |_, _| {}).unwrap();
            assert!(f.last < 0.5 * f.initial, "{loss:?}: loss {} → {}", f.initial, f.last);
            assert_eq!(mlp.forward(&x[..3], 1).len(), widths[2]);
        }
        let e = fit(&x, &reg[..10], &[3, 4, 1], Loss::Mse, &recipe, 0, &mut |_, _| {}).unwrap_err().to_string();
        assert!(e.contains("do not pair up"), "{e}");
    }
}
