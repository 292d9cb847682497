//! The reasoner end to end on a tiny dataset: world-model and value training lower their losses and
//! write files that load; with α = 1 the reasoner executes exactly the policy's trajectory; with
//! α < 1 it changes it; the committed files load; bad files are refused by name.

use vla_lab::dataset::{self, EpisodeJob};
use vla_lab::eval::{Chunk, Observation, Policy, run_episode};
use vla_lab::policy::layout::Decoder;
use vla_lab::reasoner::search::Config;
use vla_lab::reasoner::train::{Recipe, Run, train_value, train_world};
use vla_lab::reasoner::{Parts, ReasonerPolicy, Settings, WorldKind};
use vla_lab::rng::Rng;
use vla_lab::scene::{ACTION_DIM, Scene};
use vla_lab::tasks::{Instance, Suite, find};

/// The residual search ([`Config::RESIDUAL`], the default before the thirteenth session of
/// 2026-12-23): the tests' fake proposers give no action distribution for the default's policy
/// samples.
fn residual() -> Settings {
    Settings { search: Config::RESIDUAL, ..Settings::default() }
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("vla-lab-reasoner-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A deterministic non-learned proposer of 8-action chunks: moves toward a fixed point, gripper
/// open, with a seeded wobble.
struct Proposer {
    rng: Rng,
}

impl Policy for Proposer {
    fn name(&self) -> String {
        "proposer".into()
    }
    fn needs_image(&self) -> bool {
        false
    }
    fn reset(&mut self, _instance: &Instance, rng: Rng) {
        self.rng = rng;
    }
    fn act(&mut self, obs: &Observation<'_>, _scene: Option<&Scene>) -> Chunk {
        let p = obs.proprio.ee_pos;
        let target = [0.45, 0.05, 0.12];
        let actions = (0..8)
            .map(|_| {
                let mut a = [0.0; ACTION_DIM];
                for i in 0..3 {
                    a[i] = ((target[i] - p[i]) * 8.0).clamp(-1.0, 1.0) + 0.05 * self.rng.normal();
                }
                a[6] = -1.0;
                a
            })
            .collect();
        Chunk { actions, dist: None }
    }
}

#[test]
fn tiny_training_lowers_losses_and_alpha_one_is_the_policys_trajectory() {
    let data = temp_dir("data");
    let jobs = [
        EpisodeJob::nominal(Suite::Goal, 1, 50, 1),
        EpisodeJob::nominal(Suite::Object, 0, 50, 2),
        EpisodeJob::nominal(Suite::Spatial, 0, 50, 3),
    ];
    dataset::write(&data, &jobs, 2, "test", &|_| {}).unwrap();
    let out = temp_dir("out");
    let (wr, vr) = (Recipe::world("tiny").unwrap(), Recipe::value("tiny").unwrap());
    let run = |recipe| Run { data: &data, out: &out, recipe, seed: 0, threads: 2, command: "test" };
    let w = train_world(&run(&wr), 8, &mut |_, _| {}).unwrap();
    let f = &w.fits[0].1;
    assert!(f.last < 0.5 * f.initial, "world model loss {} -> {}", f.initial, f.last);
    let encoder = vla_lab::policy::vla::load_weights(Decoder::Hybrid, None).unwrap();
    let v = train_value(&run(&vr), &encoder, &mut |_, _| {}).unwrap();
    for (name, f) in &v.fits {
        assert!(f.last < 0.8 * f.initial, "{name} head loss {} -> {}", f.initial, f.last);
    }
    // Distilled from the oracle value (the ablation): every frame labelled, the loss lowered.
    let oracle_out = temp_dir("oracle-value");
    let or = Recipe { labels: vla_lab::reasoner::train::ValueLabels::Oracle, ..Recipe::value("tiny").unwrap() };
    let o = train_value(&Run { data: &data, out: &oracle_out, recipe: &or, seed: 0, threads: 2, command: "test" }, &encoder, &mut |_, _| {}).unwrap();
    assert_eq!(o.rows, v.rows, "every successful episode's frames, as the progress labels take");
    assert!(o.fits[0].1.last < o.fits[0].1.initial && o.held_out.is_finite(), "{:?}", o.fits[0].1);
    let _ = std::fs::remove_dir_all(&oracle_out);
    let paths = ["world_model.bin", "value.bin", "kde.bin"].map(|n| out.join(n).display().to_string());
    let parts = Parts::load(Some(&paths[0]), Some(&paths[1]), Some(&paths[2])).unwrap();
    let ids: Vec<usize> = jobs.iter().map(|j| j.suite.task_id(j.task)).collect();
    let tasks = parts.kde_tasks.as_ref().expect("train world-model writes each point's task");
    assert!(tasks.iter().all(|t| ids.contains(&usize::from(*t))), "{tasks:?}");

    // `train kde`: the clean labels of the nominal demonstrations, each task's share capped.
    let kde_out = temp_dir("kde");
    let (points, episodes) = vla_lab::reasoner::train::train_kde(&data, &kde_out, 8, 5, 0, 2, "test").unwrap();
    assert_eq!((points, episodes), (15, 3), "5 chunks of each of the 3 tasks");
    let k = Parts::load(Some(&paths[0]), Some(&paths[1]), Some(kde_out.join("kde.bin").to_str().unwrap())).unwrap();
    let kt = k.kde_tasks.as_ref().unwrap();
    for id in &ids {
        assert_eq!(kt.iter().filter(|t| usize::from(**t) == *id).count(), 5, "task {id}");
    }
    // Every point is a run of 8 consecutive clean labels of that task's demonstration.
    let ds = dataset::Dataset::open(&data).unwrap();
    for (c, t) in k.kde_points.chunks_exact(8 * ACTION_DIM).zip(kt.iter()) {
        let e = ds.meta.episodes.iter().position(|m| m.suite.task_id(m.task) == usize::from(*t)).unwrap();
        let ep = ds.episode(e).unwrap();
        let found = (0..ep.ticks - 8).any(|s| ep.labels[s * ACTION_DIM..(s + 8) * ACTION_DIM].iter().zip(c).all(|(a, b)| (a - b).abs() < 2e-3));
        assert!(found, "a KDE point of task {t} is not 8 clean labels of its demonstration");
    }

    // α = 1: the executed actions are the policy's, bit for bit, though the search runs.
    let inst = find(Suite::Object, 0).unwrap().instance(4).unwrap();
    let base: Box<dyn Policy> = Box::new(Proposer { rng: Rng::new(0) });
    let mut s = residual();
    s.search.alpha = 1.0;
    let mut with = ReasonerPolicy::new(base, parts.clone(), s).unwrap();
    let b = run_episode(&inst, &mut with, Default::default(), 9, &mut |_| {});
    assert!(with.schedule.searches > 0 && with.schedule.error.is_none(), "searches {} error {:?}", with.schedule.searches, with.schedule.error);
    assert_eq!(with.reasoner.tree.len(), s.search.nodes());
    // The policy alone, seeded the same (the reasoner draws from a stream split off, so the
    // policy's own draws do not change).
    let mut alone = Proposer { rng: Rng::new(0) };
    let c = run_episode(&inst, &mut alone, Default::default(), 9, &mut |_| {});
    assert_eq!(c.hash, b.hash, "α = 1 must execute exactly the policy's actions");

    // --gate inf at the default α: the search runs with the proposal as a child, and never
    // injects: the policy's trajectory again, hash for hash.
    let mut s = residual();
    s.search.gate = Some(f32::INFINITY);
    let mut gated = ReasonerPolicy::new(Box::new(Proposer { rng: Rng::new(0) }), parts.clone(), s).unwrap();
    let g = run_episode(&inst, &mut gated, Default::default(), 9, &mut |_| {});
    assert!(gated.schedule.searches > 0 && gated.schedule.error.is_none(), "{:?}", gated.schedule.error);
    let t = &gated.reasoner.tree;
    assert_eq!(t.len(), s.search.nodes());
    assert_eq!((t.proposal_child.is_some(), t.injected), (true, Some(false)));
    assert_eq!(g.hash, c.hash, "--gate inf must execute exactly the policy's actions");

    // α = 0.2 with the oracle: a different trajectory.
    let mut s2 = Settings { world: WorldKind::Oracle, ..residual() };
    s2.search.alpha = 0.2;
    let mut other = ReasonerPolicy::new(Box::new(Proposer { rng: Rng::new(0) }), parts.clone(), s2).unwrap();
    let d = run_episode(&inst, &mut other, Default::default(), 9, &mut |_| {});
    assert!(other.schedule.searches > 0 && other.schedule.error.is_none(), "{:?}", other.schedule.error);
    assert_ne!(d.hash, b.hash);

    // Bad files are refused by name: swapped, corrupted, truncated.
    let err = |p: [&str; 3]| Parts::load(Some(p[0]), Some(p[1]), Some(p[2])).unwrap_err().to_string();
    let e = err([&paths[1], &paths[0], &paths[2]]);
    assert!(e.contains("value.bin") && e.contains("a value file where a world-model file was expected"), "{e}");
    let mut bytes = std::fs::read(&paths[1]).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    let bad = out.join("bad_value.bin");
    std::fs::write(&bad, &bytes).unwrap();
    let e = err([&paths[0], bad.to_str().unwrap(), &paths[2]]);
    assert!(e.contains("bad_value.bin") && e.contains("corrupted or truncated"), "{e}");
    let wb = std::fs::read(&paths[0]).unwrap();
    std::fs::write(&bad, &wb[..wb.len() - 100]).unwrap();
    let e = err([bad.to_str().unwrap(), &paths[1], &paths[2]]);
    assert!(e.contains("corrupted or truncated"), "{e}");
    let e = err([&paths[0], &paths[1], "/nonexistent/kde.bin"]);
    assert!(e.contains("/nonexistent/kde.bin"), "{e}");
}

#[test]
fn the_committed_reasoner_files_load_and_search_around_the_hybrid_policy() {
    let parts = Parts::load(None, None, None).unwrap();
    assert_eq!(parts.chunk, 8);
    let choice = vla_lab::policy::vla::PolicyChoice::parse("hybrid", Some("mask"), None).unwrap();
    let mut p = ReasonerPolicy::new(choice.make().unwrap(), parts, Settings::default()).unwrap();
    let inst = find(Suite::Goal, 1).unwrap().instance(0).unwrap();
    let mut ticks = 0;
    let r = run_episode(&inst, &mut p, Default::default(), 3, &mut |_| ticks += 1);
    assert!(r.error.is_none() && p.schedule.error.is_none(), "{r:?} {:?}", p.schedule.error);
    assert!(p.schedule.searches as usize >= ticks / 8, "{} searches in {ticks} ticks", p.schedule.searches);
    let t = &p.reasoner.tree;
    assert!(t.value.iter().chain(&t.q).all(|v| (0.0..=1.0).contains(v)));
    assert!(p.schedule.latency.policy_ms > 0.0);
}

#[test]
fn with_the_gate_the_proposal_child_under_the_oracle_is_the_policys_own_outcome() {
    use vla_lab::reasoner::Reasoner;
    use vla_lab::reasoner::state::{Bodies, WorldState};
    let parts = Parts::load(None, None, None).unwrap();
    let inst = find(Suite::Object, 2).unwrap().instance(3).unwrap();
    let mut scene = Scene::with_layout(inst.layout.clone());
    for _ in 0..5 {
        scene.step(&[0.4, -0.2, -0.3, 0.0, 0.0, 0.0, 1.0]).unwrap();
    }
    let proposal: Vec<f32> = (0..parts.chunk * ACTION_DIM).map(|i| if i % ACTION_DIM == ACTION_DIM - 1 { 1.0 } else { ((i * 13 % 11) as f32 - 5.0) / 8.0 }).collect();
    for gate in [0.0, 0.05, f32::INFINITY] {
        let mut s = Settings { world: WorldKind::Oracle, ..residual() };
        s.search.gate = Some(gate);
        let mut r = Reasoner::new(parts.clone(), s).unwrap();
        r.set_task(inst.suite.task_id(inst.task)).unwrap();
        let executed = r.decide(&scene, &inst.instruction, &proposal, None, &mut Rng::new(5)).unwrap();
        let t = &r.tree;
        let p = t.proposal_child.expect("the proposal is a child of the root");
        assert_eq!(t.parent[p], 0);
        assert_eq!(t.action_of(p), &proposal[..]);
        assert_eq!(t.children_of(0).len(), s.search.k + 1);
        // The proposal child's imagined state is what the simulator gives for the proposal.
        let mut real = Scene::with_layout(inst.layout.clone());
        real.restore(&scene.snapshot());
        for a in proposal.chunks_exact(ACTION_DIM) {
            real.step(a).unwrap();
        }
        assert_eq!(t.state[p], WorldState::of(&real, &Bodies::of(&real)));
        // The verdict: the blend only when the best child beats the proposal by the margin.
        let best = t.chosen.unwrap();
        let inject = best != p && t.q[best] > t.q[p] + gate;
        assert_eq!(t.injected, Some(inject), "gate {gate}");
        if inject {
            assert_eq!(executed, s.search.inject(&proposal, t.action_of(best)));
        } else {
            assert_eq!(executed, proposal);
        }
        // Every other root child was simulated as its blend with the proposal.
        for c in t.children_of(0).filter(|&c| c != p) {
            let blend = s.search.inject(&proposal, t.action_of(c));
            let mut sim = Scene::with_layout(inst.layout.clone());
            sim.restore(&scene.snapshot());
            for a in blend.chunks_exact(ACTION_DIM) {
                sim.step(a).unwrap();
            }
            assert_eq!(t.state[c], WorldState::of(&sim, &Bodies::of(&sim)), "child {c}");
        }
    }
    // Out of range, named.
    assert!(vla_lab::reasoner::search::Config::parse_gate("-1").unwrap_err().to_string().contains("gate"));
    assert_eq!(vla_lab::reasoner::search::Config::parse_gate("off").unwrap(), None);
}

#[test]
fn the_random_judge_scores_each_imagined_state_by_its_hash_and_is_named_in_the_report() {
    use vla_lab::reasoner::value::RandomValue;
    use vla_lab::reasoner::{Changes, Judge, Reasoner};
    let parts = Parts::load(None, None, None).unwrap();
    let inst = find(Suite::Spatial, 1).unwrap().instance(2).unwrap();
    let scene = Scene::with_layout(inst.layout.clone());
    let proposal: Vec<f32> = (0..parts.chunk * ACTION_DIM).map(|i| if i % ACTION_DIM == ACTION_DIM - 1 { 1.0 } else { ((i * 7 % 9) as f32 - 4.0) / 6.0 }).collect();
    let base = Settings { world: WorldKind::Oracle, ..residual() };
    let s = base.with(&Changes { value: Some("random".into()), ..Changes::default() }).unwrap();
    assert_eq!(s.judge, Judge::Random);
    assert!(s.report().contains(&("value".into(), "random".into())));
    // Back to a learned head: the judge follows.
    assert_eq!(s.with(&Changes { value: Some("token".into()), ..Changes::default() }).unwrap().judge, Judge::Learned);
    let e = base.with(&Changes { value: Some("coin".into()), ..Changes::default() }).unwrap_err().to_string();
    assert!(e.contains("value") && e.contains("coin") && e.contains("random"), "{e}");
    let run = || {
        let mut r = Reasoner::new(parts.clone(), s).unwrap();
        r.set_task(inst.suite.task_id(inst.task)).unwrap();
        let executed = r.decide(&scene, &inst.instruction, &proposal, None, &mut Rng::new(9)).unwrap();
        (executed, r.tree)
    };
    let (executed, t) = run();
    for c in t.children_of(0) {
        assert_eq!(t.value[c], RandomValue::of(&t.state[c]), "child {c}: its hash");
    }
    assert_eq!(run().0, executed, "the same seed, the same chunk");
}

#[test]
fn a_search_with_the_committed_files_matches_the_golden_file() {
    let got = vla_lab::golden::reasoner_line(&Parts::load(None, None, None).unwrap()).unwrap();
    let want = include_str!("golden/reasoner.txt");
    assert_eq!(got, vla_lab::golden::line(want), "the search changed; if on purpose (new files or search), regenerate with `cargo run -p vla-lab -- golden --write`");
}

#[test]
fn the_hybrid_policys_decisions_match_the_golden_file() {
    let e = vla_lab::policy::infer::Engine::new(vla_lab::policy::vla::load_weights(Decoder::Hybrid, None).unwrap());
    let got = vla_lab::golden::decisions_line(&e).unwrap();
    let want = include_str!("golden/policy_decisions.txt");
    assert_eq!(got, vla_lab::golden::line(want), "the decisions changed; if on purpose (new weights), regenerate with `cargo run -p vla-lab -- golden --write`");
}

#[test]
fn the_oracle_value_is_one_when_the_goal_holds_and_grows_with_each_term() {
    use vla_lab::reasoner::search::Evaluator;
    use vla_lab::reasoner::state::{Bodies, WorldState};
    use vla_lab::reasoner::value::OracleValue;
    // "pick up the red cube and place it on the plate" on a held-out layout.
    let inst = find(Suite::Object, 5).unwrap().instance(0).unwrap();
    let scene = Scene::with_layout(inst.layout.clone());
    let bodies = Bodies::of(&scene);
    let names: Vec<String> = scene.named_bodies().iter().filter(|b| b.name != "table").map(|b| b.name.clone()).collect();
    let idx = |n: &str| names.iter().position(|m| m == n).unwrap();
    let (cube, plate) = (idx("red_cube"), idx("plate"));
    let s0 = WorldState::of(&scene, &bodies);
    let mut v = OracleValue::new(inst.goals.clone());
    let value = |v: &mut OracleValue, s: &WorldState| v.evaluate(&scene, &bodies, &inst.instruction, &[s]).unwrap()[0];
    assert_eq!(value(&mut v, &s0), 0.0, "the first state sets the scales");
    let lerp = |a: [f32; 7], b: [f32; 7], t: f32| {
        let mut p = a;
        for k in 0..3 {
            p[k] = a[k] + t * (b[k] - a[k]);
        }
        p
    };
    // The hand halfway to the cube: the reach term alone, ¼.
    let mut s1 = s0.clone();
    s1.poses[bodies.hand] = lerp(s0.poses[bodies.hand], s0.poses[cube], 0.5);
    let v1 = value(&mut v, &s1);
    assert!((v1 - 0.25).abs() < 0.02, "{v1}");
    // The hand at the cube, the cube carried halfway to the plate (both moved): ¾.
    let mut s2 = s0.clone();
    s2.poses[cube] = lerp(s0.poses[cube], s0.poses[plate], 0.5);
    s2.poses[cube][2] = 0.15;
    s2.poses[bodies.hand] = s2.poses[cube];
    let v2 = value(&mut v, &s2);
    assert!(v2 > v1 && (v2 - 0.75).abs() < 0.02, "{v2}");
    // On the plate (centred, above it): 1; just outside the plate's tolerance: below 1.
    let mut s3 = s0.clone();
    s3.poses[cube] = s0.poses[plate];
    s3.poses[cube][2] = s0.poses[plate][2] + 0.03;
    assert_eq!(value(&mut v, &s3), 1.0);
    s3.poses[cube][0] += 0.065;
    s3.poses[bodies.hand] = s3.poses[cube];
    let v3 = value(&mut v, &s3);
    assert!(v3 < 1.0 && v3 > v2, "{v3} vs {v2}");

    // The drawer: open past the threshold is 1, half way is between.
    let inst = find(Suite::Goal, 0).unwrap().instance(0).unwrap();
    let scene = Scene::with_layout(inst.layout.clone());
    let bodies = Bodies::of(&scene);
    let names: Vec<String> = scene.named_bodies().iter().filter(|b| b.name != "table").map(|b| b.name.clone()).collect();
    let drawer = names.iter().position(|m| m == "drawer").unwrap();
    let s0 = WorldState::of(&scene, &bodies);
    let mut v = OracleValue::new(inst.goals.clone());
    assert_eq!(v.evaluate(&scene, &bodies, &inst.instruction, &[&s0]).unwrap()[0], 0.0);
    let mut half = s0.clone();
    half.poses[drawer][0] -= vla_lab::tasks::predicate::DRAWER_OPEN_MIN / 2.0;
    let mut open = s0.clone();
    open.poses[drawer][0] -= vla_lab::tasks::predicate::DRAWER_OPEN_MIN + 0.005;
    let got = v.evaluate(&scene, &bodies, &inst.instruction, &[&half, &open]).unwrap();
    assert!(got[0] > 0.0 && got[0] < 1.0 && got[1] == 1.0, "{got:?}");
    // Without goals it refuses, by name.
    let e = OracleValue::default().evaluate(&scene, &bodies, &inst.instruction, &[&s0]).unwrap_err().to_string();
    assert!(e.contains("oracle value"), "{e}");
}

#[test]
fn the_task_scoped_kde_never_proposes_a_chunk_of_another_task() {
    use vla_lab::reasoner::Reasoner;
    use vla_lab::reasoner::search::{Expansion, KdeScope};
    let mut parts = Parts::load(None, None, None).unwrap();
    let dim = parts.chunk * ACTION_DIM;
    // Task a's chunks all about +0.5, task b's about −0.5 (20 each, a little spread).
    let (a, b) = (Suite::Goal.task_id(1), Suite::Goal.task_id(2));
    let mut rng = Rng::new(3);
    let (mut pts, mut ids) = (Vec::new(), Vec::new());
    for i in 0..40 {
        let (centre, id) = if i % 2 == 0 { (0.5, a) } else { (-0.5, b) };
        pts.extend((0..dim).map(|_| centre + 0.05 * rng.normal()));
        ids.push(id as u16);
    }
    parts.kde_points = std::sync::Arc::new(pts);
    parts.kde_tasks = Some(std::sync::Arc::new(ids));
    let inst = find(Suite::Goal, 1).unwrap().instance(0).unwrap();
    let scene = Scene::with_layout(inst.layout.clone());
    // The proposal sits by task b's chunks: the pooled prior's nearest candidates are b's, the
    // task's prior (task a) offers only a's.
    let proposal = vec![-0.4f32; dim];
    for (scope, near) in [(KdeScope::Task, 0.5f32), (KdeScope::All, -0.5)] {
        let mut s = residual();
        s.search.scope = scope;
        s.search.expansion = Expansion::Kde;
        let mut r = Reasoner::new(parts.clone(), s).unwrap();
        r.set_task(a).unwrap();
        for seed in 0..5 {
            r.decide(&scene, &inst.instruction, &proposal, None, &mut Rng::new(seed)).unwrap();
            let t = &r.tree;
            for c in 1..t.len() {
                let mean = t.action_of(c).iter().sum::<f32>() / dim as f32;
                // The task's chunks are tight (σ 0.05); the pooled kernel spans both groups, so
                // its candidates are only on b's side of zero.
                let ok = if scope == KdeScope::Task { (mean - near).abs() < 0.15 } else { mean < 0.0 };
                assert!(ok, "{scope:?} seed {seed} node {c}: mean action {mean}, expected about {near}");
            }
        }
    }
    // A task the file has no chunks of, and a file without task ids, are named; the pooled
    // scope still works with the latter.
    let mut r = Reasoner::new(parts.clone(), residual()).unwrap();
    let e = r.set_task(Suite::Long.task_id(3)).unwrap_err().to_string();
    assert!(e.contains("0 chunks of task 33"), "{e}");
    parts.kde_tasks = None;
    let mut r = Reasoner::new(parts.clone(), residual()).unwrap();
    let e = r.set_task(a).unwrap_err().to_string();
    assert!(e.contains("no task ids") && e.contains("vla-lab train kde"), "{e}");
    let e = r.decide(&scene, &inst.instruction, &proposal, None, &mut Rng::new(0)).unwrap_err().to_string();
    assert!(e.contains("no task ids"), "{e}");
    let mut s = residual();
    s.search.scope = KdeScope::All;
    let mut r = Reasoner::new(parts, s).unwrap();
    r.decide(&scene, &inst.instruction, &proposal, None, &mut Rng::new(0)).unwrap();
}

#[test]
fn residual_candidates_are_the_proposal_moved_by_one_offset_per_chunk() {
    use vla_lab::reasoner::Reasoner;
    use vla_lab::reasoner::search::Expansion;
    let parts = Parts::load(None, None, None).unwrap();
    let inst = find(Suite::Spatial, 4).unwrap().instance(1).unwrap();
    let scene = Scene::with_layout(inst.layout.clone());
    let proposal: Vec<f32> = (0..parts.chunk * ACTION_DIM).map(|i| ((i % ACTION_DIM) as f32 - 3.0) / 10.0).collect();
    let mut s = residual();
    s.search.expansion = Expansion::Residual;
    s.search.bandwidth = 0.3;
    let mut r = Reasoner::new(parts, s).unwrap();
    r.set_task(inst.suite.task_id(inst.task)).unwrap();
    r.decide(&scene, &inst.instruction, &proposal, None, &mut Rng::new(2)).unwrap();
    let t = &r.tree;
    for c in t.children_of(0) {
        let a = t.action_of(c);
        let first: Vec<f32> = (0..ACTION_DIM).map(|d| a[d] - proposal[d]).collect();
        assert!(first.iter().any(|v| v.abs() > 1e-4), "child {c} moved");
        // Every tick is offset alike (in units of its dimension's bandwidth, which differs by tick).
        for tick in 1..8 {
            for d in 0..ACTION_DIM {
                let (x, y) = (a[tick * ACTION_DIM + d] - proposal[tick * ACTION_DIM + d], first[d]);
                assert!(x.signum() == y.signum() || x.abs() < 1e-4, "child {c} tick {tick} dim {d}: {x} vs {y}");
            }
        }
    }
}

/// `bench value`: the counts hang together, a second run is the same, and the printed figures
/// are the counts' ratios.
#[test]
fn the_value_ranking_bench_counts_sibling_pairs_and_is_deterministic() {
    use vla_lab::reasoner::bench::{Ranking, ranking};
    use vla_lab::reasoner::value::ValueHead;
    let parts = Parts::load(None, None, None).unwrap();
    let policy = vla_lab::policy::infer::Engine::new(vla_lab::policy::vla::load_weights(Decoder::Hybrid, None).unwrap());
    let episodes = [(Suite::Goal, 1, 0)];
    let r = ranking(&policy, &parts, &episodes, ValueHead::Image, 4, 0).unwrap();
    assert!(r.decisions >= 2 && r.contested >= 1, "{r:?}");
    assert!(r.agreeing <= r.pairs && r.contested <= r.decisions && r.best_found <= r.contested, "{r:?}");
    assert!(r.pairs <= r.contested * 10, "at most 10 pairs among 5 children: {r:?}");
    assert!(r.regret >= 0.0 && r.random_regret > 0.0, "{r:?}");
    assert_eq!(ranking(&policy, &parts, &episodes, ValueHead::Image, 4, 0).unwrap(), r);

    let hand = Ranking { decisions: 10, pairs: 40, agreeing: 30, contested: 8, best_found: 6, regret: 0.4, random_regret: 1.6 };
    let lines = hand.lines();
    assert_eq!(lines.last().unwrap(), "pair_agreement=0.750 best_found=0.750 regret_over_random=0.250");
    assert!(lines[1].contains("learned choice 0.0500, random choice 0.2000"), "{}", lines[1]);
}
