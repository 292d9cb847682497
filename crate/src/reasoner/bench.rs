//! The reasoner's benchmark (`vla-lab bench reasoner`, and the same in wasm), one thread:
//!
//! 1. decision latency with the reasoner (depth 2, k 4, the search's N and expansion: by default
//!    4 of the policy's own samples, 64 residuals before the thirteenth session of 2026-12-23;
//!    learned world model, image value) as a multiple of the policy's decision alone, on the same
//!    observations (target ≤ 3×);
//! 2. leaf evaluation batched vs one at a time: a node's k children through the world model and
//!    the value heads in one call each, vs k calls each (target ≥ 4×). The states' rendering and
//!    encoding are the same work either way and are timed apart, as `render_ms`;
//! 3. simulations (imagined states) per second of search;
//! 4. what the search proposes (issue 13, part 3): the root's candidates' mean distance to the
//!    policy's proposal (L2 over the chunk, action units) and their prior's spread (the largest
//!    visit-count prior over the smallest).
//!
//! And `vla-lab bench value` ([`ranking`]): whether a learned value orders the states a search
//! compares as the oracle value does (issue 13 part 4's sibling-ranking agreement).

use super::search::Config;
use super::state::{Bodies, WorldState};
use super::value::{ValueHead, ValueModel};
use super::{Parts, Reasoner, Settings};
use crate::Result;
use crate::observe::{DEFAULT_SIZE, Proprio, Renderer};
use crate::policy::infer::{CotMode, Engine, Inputs};
use crate::rng::Rng;
use crate::scene::{ACTION_DIM, Scene};

/// The benchmark's printed lines; the last is
/// `reasoner_over_policy=<r> batched_speedup=<s> sims_per_s=<n>`.
/// `search` sets the expansion, the KDE's scope and its bandwidth (depth 2 and k 4 always).
pub fn run(policy: &Engine, parts: &Parts, n: usize, where_: &str, search: Config) -> Result<Vec<String>> {
    let settings = settings(search);
    let mut reasoner = Reasoner::new(parts.clone(), settings)?;
    let scenes = scenes()?;
    let mut cameras = cameras();
    let mut rng = Rng::new(0);
    let mut m = Means::default();
    for i in 0..=n {
        let (scene, instr, task) = &scenes[i % scenes.len()];
        reasoner.set_task(*task)?;
        let t0 = crate::clock::now_ms();
        let ids = policy.weights().config.instr_vocab.encode(instr);
        let (proposal, dist) = propose(policy, (&mut cameras.0, &mut cameras.1), scene, &ids, &mut rng)?;
        let t1 = crate::clock::now_ms();
        reasoner.decide(scene, instr, &proposal, Some(&dist), &mut rng)?;
        let t2 = crate::clock::now_ms();
        // The first round warms caches and is not counted.
        if i > 0 {
            m.add(t1 - t0, t2 - t1, &reasoner.timing, &reasoner.tree, &proposal);
        }
    }
    let mut cpu = super::search::ModelsOnCpu { world: parts.world.clone(), value: parts.value.clone() };
    let mut world = parts.world.as_ref().clone();
    let value = super::ImageValue::new(parts.value.clone(), settings.value);
    let leaves = crate::par::ready(leaf_times(&mut cpu, &mut world, value, &scenes, &settings.search, n))?;
    Ok(lines(where_, parts, &settings, n, &m, &leaves))
}

/// The benchmark's settings: `search` at depth 2 and k 4.
pub fn settings(search: Config) -> Settings {
    Settings { search: Config { depth: 2, k: 4, ..search }, ..Settings::default() }
}

/// The benchmark's observations: the first frame of task 0 of each suite, a few ticks in, with
/// the instruction and the task id.
pub fn scenes() -> Result<Vec<(Scene, String, usize)>> {
    let mut scenes = Vec::new();
    for suite in crate::tasks::Suite::ALL {
        let inst = crate::tasks::find(suite, 0)?.instance(0)?;
        let mut scene = Scene::with_layout(inst.layout.clone());
        for _ in 0..4 {
            scene.step(&[0.2, 0.0, -0.2, 0.0, 0.0, 0.0, -1.0])?;
        }
        scenes.push((scene, inst.instruction.clone(), suite.task_id(0)));
    }
    Ok(scenes)
}

/// The policy's two cameras.
pub fn cameras() -> (Renderer, Renderer) {
    (Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE), Renderer::wrist(crate::observe::WRIST_SIZE))
}

/// Sums over the counted decisions.
#[derive(Debug, Clone, Default)]
pub struct Means {
    policy_ms: f64,
    /// Search wall time, milliseconds, summed.
    pub search_ms: f64,
    sims: u64,
    world_ms: f64,
    value_ms: f64,
    distance: f64,
    spread: f64,
}

impl Means {
    /// One decision: the policy's and the search's milliseconds, the search's timings and tree,
    /// and the proposal it searched around.
    pub fn add(&mut self, policy_ms: f64, search_ms: f64, timing: &super::search::Timing, t: &super::search::Tree, proposal: &[f32]) {
        self.policy_ms += policy_ms;
        self.search_ms += search_ms;
        self.sims += u64::from(timing.simulations);
        self.world_ms += timing.world_ms;
        self.value_ms += timing.value_ms;
        let kids: Vec<usize> = t.children_of(super::search::ROOT).filter(|&c| Some(c) != t.proposal_child).collect();
        self.distance += kids.iter().map(|&c| f64::from(t.action_of(c).iter().zip(proposal).map(|(a, b)| (a - b).powi(2)).sum::<f32>().sqrt())).sum::<f64>() / kids.len() as f64;
        let (lo, hi) = kids.iter().fold((f32::INFINITY, 0.0f32), |(lo, hi), &c| (lo.min(t.prior[c]), hi.max(t.prior[c])));
        self.spread += f64::from(hi / lo.max(1e-12));
    }
}

/// The leaf evaluation timed batched and one at a time, milliseconds summed over `reps`.
#[derive(Debug, Clone, Default)]
pub struct LeafTimes {
    batched: f64,
    single: f64,
    render_ms: f64,
    reps: usize,
    children: usize,
}

/// The leaf evaluation of the root's expansion of the benchmark's search, batched as the search
/// runs it (one world-model call over the root's children: k candidates, and the proposal where
/// the gate scores it; one value-head call over those states and the root's) vs one call per
/// child and per state, on `heads`. The states' rendering and encoding are the same work either
/// way and timed apart. Both ways must give the same states and values.
pub async fn leaf_times<H: super::search::Heads>(heads: &mut H, world: &mut super::world::LearnedWorld, mut value: super::ImageValue, scenes: &[(Scene, String, usize)], cfg: &Config, n: usize) -> Result<LeafTimes> {
    let kids = cfg.k + usize::from(cfg.gate.is_some());
    let a = world.chunk * ACTION_DIM;
    let head = value.head;
    let reps = n.max(1) * 4;
    let mut t = LeafTimes { reps, children: kids, ..LeafTimes::default() };
    for r in 0..reps {
        let (scene, instr, _) = &scenes[r % scenes.len()];
        let bodies = Bodies::of(scene);
        let root = WorldState::of(scene, &bodies);
        let acts: Vec<f32> = (0..kids * a).map(|j| ((j * 7919 + r) % 200) as f32 / 100.0 - 1.0).collect();
        let now = super::search::Present { scene, bodies: &bodies, instruction: instr, proposal: &acts[..a], dist: None };
        let t0 = crate::clock::now_ms();
        let states = super::search::predict_on(heads, world, &bodies, &vec![&root; kids], &acts).await?;
        let t1 = crate::clock::now_ms();
        let scored: Vec<&WorldState> = std::iter::once(&root).chain(&states).collect();
        let x = value.encode(now.scene, now.bodies, now.instruction, &scored);
        let t2 = crate::clock::now_ms();
        let v = ValueModel::squash(head, &heads.forward(super::search::Net::Value(head), &x, scored.len()).await?);
        let t3 = crate::clock::now_ms();
        let mut one = Vec::new();
        for c in 0..kids {
            one.extend(super::search::predict_on(heads, world, &bodies, &[&root], &acts[c * a..(c + 1) * a]).await?);
        }
        let t4 = crate::clock::now_ms();
        let fw = x.len() / scored.len();
        let mut v1 = Vec::new();
        for row in x.chunks_exact(fw) {
            v1.extend(ValueModel::squash(head, &heads.forward(super::search::Net::Value(head), row, 1).await?));
        }
        let t5 = crate::clock::now_ms();
        if one != states || v1.len() != v.len() || v1.iter().zip(&v).any(|(x, y)| (x - y).abs() > 1e-5) {
            return Err(crate::Error::invalid("bench", "batched leaf evaluation", "differs from one-at-a-time evaluation"));
        }
        t.batched += (t1 - t0) + (t3 - t2);
        t.single += (t4 - t3) + (t5 - t4);
        t.render_ms += t2 - t1;
    }
    Ok(t)
}

/// The printed lines of a run over `n` decisions.
pub fn lines(where_: &str, parts: &Parts, settings: &Settings, n: usize, m: &Means, leaves: &LeafTimes) -> Vec<String> {
    let (p, s) = (m.policy_ms / n as f64, m.search_ms / n as f64);
    let speedup = leaves.single / leaves.batched.max(1e-9);
    let sims_per_s = m.sims as f64 / (m.search_ms / 1e3).max(1e-9);
    let (reps, kids) = (leaves.reps as f64, leaves.children);
    vec![
        format!(
            "bench reasoner ({where_}, one thread): {n} decisions; depth 2, k 4, N {}, learned world model, image value; {} expansion, KDE over {} ({} points in the file), bandwidth ×{}",
            settings.search.n,
            settings.search.expansion.name(),
            if settings.search.scope == super::search::KdeScope::Task { "the task's chunks" } else { "all tasks' chunks" },
            parts.kde_points.len() / (parts.chunk * ACTION_DIM),
            settings.search.bandwidth
        ),
        format!("root candidates: {:.3} from the proposal (L2 over the chunk, action units), prior spread max/min {:.3}", m.distance / n as f64, m.spread / n as f64),
        format!("policy (hybrid full-cot, with its render): {p:.2} ms/decision"),
        format!("reasoner search: {s:.2} ms/decision (world model {:.2}, value {:.2} incl. rendering, the rest {:.2})", m.world_ms / n as f64, m.value_ms / n as f64, s - (m.world_ms + m.value_ms) / n as f64),
        format!(
            "leaf evaluation of the root's {kids} children and {} states: batched {:.4} ms, one at a time {:.4} ms; rendering + encoding the {} states {:.3} ms either way",
            kids + 1,
            leaves.batched / reps,
            leaves.single / reps,
            kids + 1,
            leaves.render_ms / reps
        ),
        format!("reasoner_over_policy={:.3} batched_speedup={speedup:.2} sims_per_s={sims_per_s:.0}", (p + s) / p),
    ]
}

/// The greedy Full-CoT decision of `policy` in `scene` (its two views rendered with `cameras`):
/// the proposal, one chunk flattened, and the distribution it was decoded from.
fn propose(policy: &Engine, cameras: (&mut Renderer, &mut Renderer), scene: &Scene, ids: &[u32], rng: &mut Rng) -> Result<(Vec<f32>, crate::eval::policy::ActionDistribution)> {
    let (img, w) = (cameras.0.render(scene), cameras.1.render(scene));
    let d = policy.decide(&Inputs { image: &img.rgb, wrist: policy.wrist_input(&w.rgb), instr: ids, proprio: Proprio::of(scene).to_array() }, CotMode::Full, 0.0, rng, &mut |_| {})?;
    Ok(proposal_of(policy, d))
}

/// The greedy decision `d` as the search's proposal: one chunk flattened, and the
/// distribution it was decoded from.
pub fn proposal_of(policy: &Engine, d: crate::policy::infer::Decision) -> (Vec<f32>, crate::eval::policy::ActionDistribution) {
    let bins = &policy.weights().config.action_bins;
    let proposal = d.bins.chunks_exact(ACTION_DIM).flat_map(|b| bins.decode(b)).collect();
    (proposal, crate::eval::policy::ActionDistribution::of(bins, d.probs))
}

/// What `vla-lab bench value` measured: how a learned value ranks the root children of the
/// policy-samples search (the proposal and k draws of the policy's own distribution, each
/// simulated by the oracle world), against the oracle value's ranking of the same states (issue
/// 13 part 4's sibling-ranking agreement).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ranking {
    /// Searches scored.
    pub decisions: usize,
    /// Sibling pairs whose oracle values differ (by more than 10⁻³).
    pub pairs: usize,
    /// Of those, the pairs the learned value orders as the oracle does.
    pub agreeing: usize,
    /// Searches with such a pair: those where the choice matters.
    pub contested: usize,
    /// Of those, the searches where the learned value's best child is an oracle-best one.
    pub best_found: usize,
    /// The oracle value given up by choosing the learned value's best over the oracle's, summed
    /// over the contested searches.
    pub regret: f64,
    /// The same for a choice at random among the children (the mean child), summed.
    pub random_regret: f64,
}

impl Ranking {
    /// The printed lines; the last is `pair_agreement=<a> best_found=<b> regret_over_random=<r>`.
    pub fn lines(&self) -> Vec<String> {
        let c = self.contested.max(1) as f64;
        let agree = self.agreeing as f64 / self.pairs.max(1) as f64;
        vec![
            format!("{} searches, {} with siblings the oracle value tells apart ({} pairs)", self.decisions, self.contested, self.pairs),
            format!("mean oracle value given up per contested search: learned choice {:.4}, random choice {:.4}", self.regret / c, self.random_regret / c),
            format!("pair_agreement={agree:.3} best_found={:.3} regret_over_random={:.3}", self.best_found as f64 / c, self.regret / self.random_regret.max(1e-12)),
        ]
    }
}

/// Runs the greedy policy (Full CoT) on `episodes` (suite, task, initial state); at each chunk the
/// reasoner searches its proposal and `k` samples of its distribution one chunk ahead with the
/// oracle world and the learned value of `parts` (head `head`), and each root child's state is
/// also scored by the oracle value. The proposal then runs, so the states are the policy's own.
/// One thread; deterministic for a seed.
pub fn ranking(policy: &Engine, parts: &Parts, episodes: &[(crate::tasks::Suite, usize, usize)], head: ValueHead, k: usize, seed: u64) -> Result<Ranking> {
    use super::search::{Evaluator, Expansion, ROOT};
    let search = Config { alpha: 0.0, depth: 1, k, n: k, expansion: Expansion::Policy, gate: Some(0.0), ..Config::default() };
    let settings = Settings { search, world: super::WorldKind::Oracle, value: head, judge: super::Judge::Learned };
    let mut reasoner = Reasoner::new(parts.clone(), settings)?;
    let mut renderer = Renderer::new(DEFAULT_SIZE, DEFAULT_SIZE);
    let mut wrist = Renderer::wrist(crate::observe::WRIST_SIZE);
    let mut out = Ranking::default();
    for (e, &(suite, task, init)) in episodes.iter().enumerate() {
        let inst = crate::tasks::find(suite, task)?.instance(init)?;
        reasoner.set_instance(&inst)?;
        let mut oracle = super::value::OracleValue::new(inst.goals.clone());
        let mut rng = Rng::new(seed).split(e as u64);
        let mut scene = Scene::with_layout(inst.layout.clone());
        let mut monitor = crate::tasks::Monitor::new(inst.goals.clone());
        let ids = policy.weights().config.instr_vocab.encode(&inst.instruction);
        let bodies = Bodies::of(&scene);
        // The oracle value's scales are set by the episode's first state, as in a search.
        oracle.evaluate(&scene, &bodies, &inst.instruction, &[&WorldState::of(&scene, &bodies)])?;
        let mut steps = 0;
        'episode: while steps < inst.max_steps {
            let (proposal, dist) = propose(policy, (&mut renderer, &mut wrist), &scene, &ids, &mut rng)?;
            reasoner.decide(&scene, &inst.instruction, &proposal, Some(&dist), &mut rng)?;
            let t = &reasoner.tree;
            let kids: Vec<usize> = t.children_of(ROOT).collect();
            let learned: Vec<f32> = kids.iter().map(|&c| t.value[c]).collect();
            let truth = oracle.evaluate(&scene, &bodies, &inst.instruction, &kids.iter().map(|&c| &t.state[c]).collect::<Vec<_>>())?;
            out.decisions += 1;
            let mut pairs = 0;
            for i in 0..kids.len() {
                for j in i + 1..kids.len() {
                    let dt = truth[i] - truth[j];
                    if dt.abs() > 1e-3 {
                        pairs += 1;
                        out.agreeing += usize::from((learned[i] - learned[j]) * dt > 0.0);
                    }
                }
            }
            if pairs > 0 {
                out.pairs += pairs;
                out.contested += 1;
                let best = truth.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let pick = (0..kids.len()).fold(0, |b, i| if learned[i] > learned[b] { i } else { b });
                out.best_found += usize::from(truth[pick] >= best - 1e-3);
                out.regret += f64::from(best - truth[pick]);
                out.random_regret += f64::from(best) - truth.iter().map(|&v| f64::from(v)).sum::<f64>() / truth.len() as f64;
            }
            for a in proposal.chunks_exact(ACTION_DIM) {
                scene.step(a)?;
                steps += 1;
                if monitor.update(&scene) || steps >= inst.max_steps {
                    break 'episode;
                }
            }
        }
    }
    Ok(out)
}
