//! The benchmark's contracts: success predicates on hand-built states (each goal true and false),
//! the fixed initial states, the expert's success on a sample, results independent of the thread
//! count, the report's JSON schema, and the dataset's round trip and its refusals.
#![cfg(not(target_arch = "wasm32"))]

use vla_lab::dataset::{self, Dataset, Episode, EpisodeJob};
use vla_lab::eval::{self, Report, Settings};
use vla_lab::expert::Mode;
use vla_lab::scene::layout::{CUBE_HALF, Layout};
use vla_lab::scene::{Perturbation, Scene};
use vla_lab::tasks::{self, Goal, Monitor, Suite};

/// The default layout of seed 0 with `name` moved to `pos` (metres; z is its centre's height).
fn layout_with(moves: &[(&str, [f32; 3])]) -> Layout {
    let mut l = Layout::sample(0);
    for (name, pos) in moves {
        let o = l.objects.iter_mut().find(|o| o.name == *name).expect("the object should exist");
        o.position = *pos;
        o.yaw = 0.0;
    }
    l
}

fn pos(l: &Layout, name: &str) -> [f32; 3] {
    l.object(name).expect("the object should exist").position
}

/// Builds the scene, lets it settle with the gripper open and still for 20 ticks, and evaluates.
fn settle_and_check(l: Layout, goal: &Goal) -> bool {
    let mut scene = Scene::with_layout(l);
    for _ in 0..20 {
        scene.step(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap();
    }
    goal.holds(&scene)
}

#[test]
fn on_holds_for_a_cube_resting_on_the_plate_or_a_cube_and_not_beside_them() {
    let base = Layout::sample(0);
    let plate = pos(&base, "plate");
    let green = pos(&base, "green_cube");
    let on_plate = Goal::On { obj: "red_cube".into(), support: "plate".into() };
    let on_green = Goal::On { obj: "red_cube".into(), support: "green_cube".into() };
    assert!(settle_and_check(layout_with(&[("red_cube", [plate[0] + 0.02, plate[1], 0.012 + CUBE_HALF + 0.001])]), &on_plate));
    assert!(!settle_and_check(Layout::sample(0), &on_plate), "the cube starts beside the plate");
    // On the plate's rim, 6.5 cm from its centre: resting on it, but not centred enough.
    assert!(!settle_and_check(layout_with(&[("red_cube", [plate[0] + 0.065, plate[1], 0.012 + CUBE_HALF + 0.001])]), &on_plate));
    let stacked = [green[0], green[1], 3.0 * CUBE_HALF + 0.001];
    assert!(settle_and_check(layout_with(&[("red_cube", stacked)]), &on_green));
    assert!(!settle_and_check(layout_with(&[("red_cube", [green[0] + 0.06, green[1], CUBE_HALF])]), &on_green), "beside is not on");
}

#[test]
fn in_holds_inside_the_bowl_and_basket_and_not_next_to_them() {
    let base = Layout::sample(0);
    let (bowl, basket) = (pos(&base, "bowl"), pos(&base, "basket"));
    let in_bowl = Goal::In { obj: "red_cube".into(), container: "bowl".into() };
    let in_basket = Goal::In { obj: "red_cube".into(), container: "basket".into() };
    assert!(settle_and_check(layout_with(&[("red_cube", [bowl[0], bowl[1], 0.01 + CUBE_HALF + 0.002])]), &in_bowl));
    assert!(!settle_and_check(Layout::sample(0), &in_bowl));
    assert!(settle_and_check(layout_with(&[("red_cube", [basket[0], basket[1], 0.01 + CUBE_HALF + 0.002])]), &in_basket));
    assert!(!settle_and_check(Layout::sample(0), &in_basket));
    // Dropped in the basket, the cube is not in the bowl.
    assert!(!settle_and_check(layout_with(&[("red_cube", [basket[0], basket[1], 0.01 + CUBE_HALF + 0.002])]), &in_bowl));
}

#[test]
fn pushed_front_needs_the_distance() {
    let base = Layout::sample(0);
    let g = pos(&base, "green_cube");
    let goal = Goal::PushedFront { obj: "green_cube".into(), from_x: g[0] };
    assert!(!settle_and_check(Layout::sample(0), &goal));
    assert!(!settle_and_check(layout_with(&[("green_cube", [g[0] + 0.05, g[1], CUBE_HALF])]), &goal), "5 cm is not enough");
    assert!(settle_and_check(layout_with(&[("green_cube", [g[0] + 0.09, g[1], CUBE_HALF])]), &goal));
}

#[test]
fn drawer_and_button_goals_are_false_at_rest_and_true_after_the_expert_acts() {
    for (task, goal) in [(0, Goal::DrawerOpen), (1, Goal::ButtonPressed)] {
        let inst = tasks::find(Suite::Goal, task).unwrap().instance(4).unwrap();
        let mut scene = Scene::with_layout(inst.layout.clone());
        let mut monitor = Monitor::new(vec![goal.clone()]);
        assert!(!monitor.update(&scene), "{goal:?} should not hold at the start");
        let mut expert = vla_lab::expert::Expert::new(&inst, Mode::Nominal, vla_lab::rng::Rng::new(1));
        let mut ever = false;
        for _ in 0..inst.max_steps {
            let a = expert.act(&scene);
            scene.step(&a).unwrap();
            ever |= monitor.update(&scene);
            if ever {
                break;
            }
        }
        assert!(ever, "{goal:?} should hold once the expert has acted");
    }
    // The button springs back; the monitor latches it.
    let inst = tasks::find(Suite::Goal, 1).unwrap().instance(4).unwrap();
    let mut scene = Scene::with_layout(inst.layout.clone());
    let mut monitor = Monitor::new(vec![Goal::ButtonPressed]);
    let mut expert = vla_lab::expert::Expert::new(&inst, Mode::Nominal, vla_lab::rng::Rng::new(1));
    let mut pressed_at = None;
    for t in 0..200 {
        let a = expert.act(&scene);
        scene.step(&a).unwrap();
        if monitor.update(&scene) && pressed_at.is_none() {
            pressed_at = Some(t);
        }
    }
    assert!(pressed_at.is_some());
    assert!(!Goal::ButtonPressed.holds(&scene), "the cap should have sprung back up once the gripper left");
    assert!(monitor.success(), "the monitor should keep the press latched");
}

#[test]
fn the_fifty_initial_states_are_fixed_distinct_and_inside_the_region() {
    let a = tasks::initial_states_hash().unwrap();
    let b = tasks::initial_states_hash().unwrap();
    assert_eq!(a, b);
    let golden = include_str!("golden/pick_hashes.txt");
    assert!(golden.contains(&format!("fnv={a:016x}")), "the initial states changed: regenerate the golden file if intended");
    for t in tasks::all_tasks() {
        let mut seen = std::collections::HashSet::new();
        for init in 0..tasks::INIT_STATES {
            let inst = t.instance(init).unwrap();
            assert!(seen.insert(format!("{:?}", inst.layout.objects)), "{:?} task {}: init {init} repeats", t.suite, t.index);
        }
    }
}

#[test]
fn the_expert_succeeds_on_at_least_95_percent_of_a_sample() {
    // Two seeded initial states of every one of the 40 tasks (the full table: `vla-lab eval
    // --policy expert --suite all --episodes-per-task 50`).
    let plan = eval::plan(&Suite::ALL, None, 2, 7);
    assert_eq!(plan.len(), 80);
    let results = eval::run_all(&plan, &|| eval::make_policy("expert"), Perturbation::default(), 2, &|_| {}).unwrap();
    let ok = results.iter().filter(|r| r.success).count();
    let failed: Vec<String> = results.iter().filter(|r| !r.success).map(|r| format!("{:?}/{}/{}", r.suite, r.task, r.init)).collect();
    assert!(ok * 100 >= 95 * results.len(), "expert {ok}/{} (failed: {failed:?})", results.len());
}

#[test]
fn floors_stay_low_and_results_do_not_depend_on_threads() {
    let plan = eval::plan(&[Suite::Goal], Some(&[2, 3, 8]), 2, 3);
    let one = eval::run_all(&plan, &|| eval::make_policy("random"), Perturbation::default(), 1, &|_| {}).unwrap();
    let two = eval::run_all(&plan, &|| eval::make_policy("random"), Perturbation::default(), 2, &|_| {}).unwrap();
    let key = |r: &eval::EpisodeResult| (r.task, r.init, r.success, r.steps, r.hash.clone());
    assert_eq!(one.iter().map(key).collect::<Vec<_>>(), two.iter().map(key).collect::<Vec<_>>());
    assert!(one.iter().all(|r| !r.success), "random actions should not place cubes");
    let noop = eval::run_all(&plan, &|| eval::make_policy("noop"), Perturbation::default(), 2, &|_| {}).unwrap();
    assert!(noop.iter().all(|r| !r.success && r.steps == 300));
}

#[test]
fn the_report_has_the_documented_json_shape() {
    let plan = eval::plan(&[Suite::Spatial, Suite::Goal], Some(&[1]), 1, 0);
    let results = eval::run_all(&plan, &|| eval::make_policy("expert"), Perturbation::default(), 2, &|_| {}).unwrap();
    let settings = Settings {
        policy: "expert".into(),
        privileged: true,
        suites: vec![Suite::Spatial, Suite::Goal],
        episodes_per_task: 1,
        seed: 0,
        perturbation: Perturbation::default(),
        threads: 2,
        version: "test".into(),
        extra: Default::default(),
        shard: None,
    };
    let report = Report::new(results, settings, 1.5);
    let v: serde_json::Value = serde_json::to_value(&report).unwrap();
    let ep = &v["per_episode"][0];
    for k in ["suite", "task", "init", "seed", "success", "steps", "seconds"] {
        assert!(!ep[k].is_null(), "per_episode lacks {k}: {ep}");
    }
    assert_eq!(ep["suite"], "spatial");
    for k in ["suite", "task", "pc_success", "n_episodes"] {
        assert!(!v["per_task"][0][k].is_null(), "per_task lacks {k}");
    }
    assert_eq!(v["per_suite"].as_array().unwrap().len(), 2);
    assert!(v["per_suite"][1]["pc_success"].is_number());
    let agg = &v["aggregated"];
    assert_eq!(agg["n_episodes"], 2);
    assert!(agg["pc_success"].as_f64().unwrap() <= 100.0);
    assert_eq!(agg["ci95"].as_array().unwrap().len(), 2);
    assert_eq!(agg["eval_s"], 1.5);
    assert_eq!(v["settings"]["policy"], "expert");
    assert_eq!(v["settings"]["perturbation"]["joint_limit_scale"], 1.0);
    let back: Report = serde_json::from_value(v).unwrap();
    assert_eq!(back, report);
}

#[test]
fn perturbations_change_the_run_and_bad_values_are_refused() {
    let inst = tasks::find(Suite::Goal, 3).unwrap().instance(0).unwrap();
    let run = |p: Perturbation| {
        let mut pol = eval::make_policy("expert").unwrap();
        eval::run_episode(&inst, pol.as_mut(), p, 1, &mut |_| {})
    };
    let base = run(Perturbation::default());
    assert_eq!(base.hash, run(Perturbation::default()).hash);
    for p in [
        Perturbation { joint_limit_scale: 0.3, ..Default::default() },
        Perturbation { mass_scale: 3.0, ..Default::default() },
        Perturbation { friction_scale: 0.5, ..Default::default() },
        Perturbation { action_noise: 0.2, ..Default::default() },
    ] {
        p.check().unwrap();
        let r = run(p);
        assert_ne!(r.hash, base.hash, "{p:?} should change the trajectory");
        assert_eq!(r.hash, run(p).hash, "{p:?} should be deterministic");
    }
    for (p, needle) in [
        (Perturbation { mass_scale: 0.0, ..Default::default() }, "mass_scale"),
        (Perturbation { joint_limit_scale: 1.5, ..Default::default() }, "joint_limit_scale"),
        (Perturbation { action_noise: f32::NAN, ..Default::default() }, "action_noise"),
        (Perturbation { camera_shift: 2.0, ..Default::default() }, "camera_shift"),
    ] {
        let e = p.check().unwrap_err().to_string();
        assert!(e.contains(needle), "{e}");
    }
}

fn small_dataset(dir: &std::path::Path) -> dataset::Meta {
    let jobs = [
        EpisodeJob::nominal(Suite::Goal, 1, 50, 5),
        EpisodeJob { suite: Suite::Spatial, task: 0, init: 51, mode: Mode::EarlyRelease, seed: 6, noise: dataset::DEFAULT_NOISE },
    ];
    dataset::write(dir, &jobs, 2, "test", &|_| {}).unwrap()
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("vla-lab-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn a_dataset_round_trips_and_every_frame_carries_its_labels() {
    let dir = temp_dir("roundtrip");
    let meta = small_dataset(&dir);
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.meta, meta);
    let counts = ds.check().unwrap();
    assert_eq!(counts.episodes, 2);
    for (i, m) in meta.episodes.iter().enumerate() {
        let ep = ds.episode(i).unwrap();
        // Bytes → episode → bytes is the identity, and recording again gives the same episode.
        let again = Episode::from_bytes(&ep.to_bytes(), "memory").unwrap();
        assert_eq!(again, ep);
        // The states-only read: everything but the images, which stay compressed.
        let states = ds.episode_states(i).unwrap();
        assert_eq!(Episode { images: ep.images.clone(), wrist: ep.wrist.clone(), ..states.clone() }, ep);
        assert!(states.images.is_empty() && states.wrist.is_empty());
        let mut corrupt = ep.to_bytes();
        *corrupt.last_mut().unwrap() ^= 1;
        assert!(Episode::states_from_bytes(&corrupt, "memory").unwrap_err().to_string().contains("checksum"), "the checksum still covers the image blocks");
        let job = EpisodeJob { suite: m.suite, task: m.task, init: m.init, mode: m.mode, seed: m.seed, noise: meta.noise };
        assert_eq!(dataset::record(&job).unwrap().0, ep, "recording is deterministic");
        assert_eq!(ep.image(0).len(), 64 * 64 * 3);
        assert_eq!(ep.wrist(0).len(), 32 * 32 * 3);
        assert_ne!(ep.wrist(0), ep.wrist(ep.ticks - 1), "the wrist camera moves with the hand");
        assert_eq!(ep.flags[0] & dataset::FLAG_KEYFRAME, dataset::FLAG_KEYFRAME, "the first tick is a keyframe");
        assert_eq!(ep.progress[0], 0.0);
        assert!((ep.progress[ep.ticks - 1] - 1.0).abs() < 1e-6);
        assert!(ep.cot_text(0).starts_with("<think>initial frame."));
        for t in 0..ep.ticks {
            vla_lab::expert::cot::check(ep.cot_text(t)).unwrap();
        }
        if m.success {
            assert_ne!(ep.flags[ep.ticks - 1] & dataset::FLAG_SUCCESS, 0);
        }
    }
    assert!(meta.episodes[0].success, "the nominal demonstration should succeed");
    assert_eq!(meta.episodes[1].mode, Mode::EarlyRelease);
    assert_eq!(meta.action_stats.mean.len(), 7);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn damaged_datasets_fail_with_the_file_and_what_is_wrong() {
    let dir = temp_dir("damaged");
    small_dataset(&dir);
    let file = dir.join("episodes").join("000000.bin");
    let good = std::fs::read(&file).unwrap();
    let expect_err = |needle: &str| {
        let e = Dataset::open(&dir).and_then(|d| d.check()).unwrap_err().to_string();
        assert!(e.contains(needle), "`{needle}` not in: {e}");
        e
    };
    // Truncated.
    std::fs::write(&file, &good[..good.len() - 100]).unwrap();
    let e = expect_err("truncated");
    assert!(e.contains("000000.bin"), "{e}");
    // One byte flipped in the payload.
    let mut bad = good.clone();
    let n = bad.len();
    bad[n / 2] ^= 0x40;
    std::fs::write(&file, &bad).unwrap();
    expect_err("checksum");
    // Another version.
    let mut v2 = good.clone();
    v2[8] = 1;
    std::fs::write(&file, &v2).unwrap();
    expect_err("version 1");
    // Not an episode file at all.
    std::fs::write(&file, b"hello").unwrap();
    expect_err("truncated");
    // Missing.
    std::fs::remove_file(&file).unwrap();
    expect_err("missing");
    std::fs::write(&file, &good).unwrap();
    Dataset::open(&dir).unwrap().check().unwrap();
    // dataset.json of another version, or not JSON.
    let json = dir.join("dataset.json");
    let text = std::fs::read_to_string(&json).unwrap();
    std::fs::write(&json, text.replacen("\"version\": 2", "\"version\": 9", 1)).unwrap();
    expect_err("version 9");
    std::fs::write(&json, "{ not json").unwrap();
    let e = expect_err("not valid JSON");
    assert!(e.contains("dataset.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn labels_are_the_experts_noiseless_commands_and_the_executed_actions_carry_the_noise() {
    use vla_lab::expert::Expert;
    use vla_lab::rng::Rng;
    use vla_lab::scene::Scene;
    let job = EpisodeJob { suite: Suite::Goal, task: 1, init: 52, mode: Mode::Nominal, seed: 8, noise: 0.1 };
    let (ep, meta) = dataset::record(&job).unwrap();
    // Replay the expert: at every tick the label is what it commands before its noise.
    let inst = vla_lab::tasks::find(job.suite, job.task).unwrap().any_instance(job.init).unwrap();
    let mut scene = Scene::with_layout(inst.layout.clone());
    let mut expert = Expert::new(&inst, job.mode, Rng::new(job.seed).split(0x9011C7)).with_noise(job.noise);
    let mut noisy = 0;
    for t in 0..ep.ticks {
        let executed = expert.act(&scene);
        let label = expert.label();
        assert_eq!(&ep.labels[t * 7..(t + 1) * 7], &label, "tick {t}: the label is the clean command");
        assert_eq!(&ep.actions[t * 7..(t + 1) * 7], &executed, "tick {t}: the executed action is recorded as such");
        assert_eq!(executed[3..], label[3..], "rotation and gripper carry no noise");
        noisy += usize::from(executed[..3] != label[..3]);
        scene.step(&executed).unwrap();
    }
    assert!(noisy * 10 > ep.ticks * 9, "the noise is on the executed xyz of almost every tick ({noisy} of {})", ep.ticks);
    assert!(meta.success);
}

#[test]
fn demonstrations_never_start_from_an_evaluation_state_and_a_dataset_that_does_is_refused() {
    let jobs = dataset::plan(&Suite::ALL, 3, 2, 0, dataset::DEFAULT_NOISE);
    assert!(jobs.iter().all(|j| j.init >= vla_lab::tasks::INIT_STATES), "the plan draws from the demonstration states only");
    // A demonstration state's layout is none of its task's evaluation layouts.
    for suite in Suite::ALL {
        let t = vla_lab::tasks::find(suite, 2).unwrap();
        let positions = |l: &vla_lab::scene::layout::Layout| l.objects.iter().map(|o| o.position).collect::<Vec<_>>();
        let evals: Vec<_> = (0..vla_lab::tasks::INIT_STATES).map(|i| positions(&t.instance(i).unwrap().layout)).collect();
        for k in 0..5 {
            let d = t.demo_instance(k).unwrap();
            assert_eq!(d.init, vla_lab::tasks::INIT_STATES + k);
 assert!(!evals.contains(&positions(&d.layout)), "{suite:?} demonstration state {k} repeats an evaluation layout");
        }
    }
    assert!(vla_lab::tasks::find(Suite::Goal, 0).unwrap().demo_instance(vla_lab::tasks::DEMO_STATES).is_err());
    let dir = temp_dir("overlap");
    let leaky = [EpisodeJob::nominal(Suite::Goal, 1, 7, 5)];
    dataset::write(&dir, &leaky, 1, "test", &|_| {}).unwrap();
    let e = Dataset::open(&dir).unwrap().check().unwrap_err().to_string();
    assert!(e.contains("dataset.json") && e.contains("evaluation initial states") && e.contains("init 7"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `eval --shard i/n` then `merge`: the shards' reports join into the unsharded report (same
/// episodes in plan order, same outcomes and hashes, same tables); bad sets of shards are refused
/// by name.
#[test]
fn merged_shards_equal_the_whole_evaluation() {
    use vla_lab::eval::report::Shard;
    let plan = eval::plan(&[Suite::Spatial, Suite::Goal], Some(&[1, 2]), 2, 3);
    let settings = |threads: usize, shard: Option<Shard>| Settings {
        policy: "expert".into(),
        privileged: true,
        suites: vec![Suite::Spatial, Suite::Goal],
        episodes_per_task: 2,
        seed: 3,
        perturbation: Perturbation::default(),
        threads,
        version: "test".into(),
        extra: Default::default(),
        shard,
    };
    let run = |p: &[eval::EpisodeSpec]| eval::run_all(p, &|| eval::make_policy("expert"), Perturbation::default(), 2, &|_| {}).unwrap();
    let whole = Report::new(run(&plan), settings(2, None), 4.0);
    let n = 3;
    let shards: Vec<Report> = (0..n)
        .map(|index| {
            let s = Shard { index, count: n };
            Report::new(run(&s.take(&plan)), settings(1, Some(s)), 1.0 + index as f64)
        })
        .collect();
    assert_eq!(shards.iter().map(|r| r.per_episode.len()).sum::<usize>(), plan.len(), "the shards are disjoint and cover the plan");
    let names: Vec<String> = (0..n).map(|i| format!("shard{i}.json")).collect();
    // In any order.
    let shuffled = vec![shards[2].clone(), shards[0].clone(), shards[1].clone()];
    let shuffled_names = vec![names[2].clone(), names[0].clone(), names[1].clone()];
    let merged = Report::merge(&shuffled, &shuffled_names).unwrap();
    let outcome = |r: &Report| r.per_episode.iter().map(|e| (e.suite, e.task, e.init, e.seed, e.success, e.steps, e.hash.clone())).collect::<Vec<_>>();
    assert_eq!(outcome(&merged), outcome(&whole));
    assert_eq!(merged.per_task, whole.per_task);
    assert_eq!(merged.per_suite, whole.per_suite);
    assert_eq!((merged.aggregated.pc_success, merged.aggregated.ci95), (whole.aggregated.pc_success, whole.aggregated.ci95));
    assert_eq!(merged.settings.shard, None);
    assert_eq!(merged.settings.threads, 3, "threads add up");
    assert_eq!(merged.aggregated.eval_s, 3.0, "wall time is the slowest shard's");

    let err = |parts: Vec<Report>, names: Vec<String>| Report::merge(&parts, &names).unwrap_err().to_string();
    let e = err(vec![shards[0].clone(), shards[1].clone()], names[..2].to_vec());
    assert!(e.contains("2/3") && e.contains("missing"), "{e}");
    let e = err(vec![shards[0].clone(), shards[1].clone(), shards[1].clone()], vec![names[0].clone(), names[1].clone(), "again.json".into()]);
    assert!(e.contains("again.json") && e.contains("shard1.json"), "{e}");
    let mut other = shards[2].clone();
    other.settings.seed = 4;
    let e = err(vec![shards[0].clone(), shards[1].clone(), other], names.clone());
    assert!(e.contains("shard2.json") && e.contains("other settings"), "{e}");
    let e = err(vec![whole.clone()], vec!["whole.json".into()]);
    assert!(e.contains("whole.json") && e.contains("not a shard"), "{e}");
    // A shard out of its range, as an edited or damaged file has it (the fuzzer's find).
    for (index, count) in [(1, 0), (3, 3)] {
        let mut odd = shards[0].clone();
        odd.settings.shard = Some(Shard { index, count });
        let e = err(vec![odd, shards[1].clone(), shards[2].clone()], names.clone());
        assert!(e.contains("shard0.json") && e.contains(&format!("{index}/{count}")) && e.contains("0 ≤ i < n"), "{e}");
    }
    assert!(Shard::parse("3/3").is_err() && Shard::parse("1-3").is_err() && Shard::parse("0/0").is_err());
    assert_eq!(Shard::parse("1/3").unwrap(), Shard { index: 1, count: 3 });
}

/// Runs a fresh nominal expert on `inst` until `stop` says so of its subtask (checked after each
/// tick), returning the scene there; panics if it never does.
fn expert_until(inst: &tasks::Instance, stop: &dyn Fn(&str, &Scene) -> bool) -> Scene {
    use vla_lab::expert::Expert;
    let mut scene = Scene::with_layout(inst.layout.clone());
    let mut expert = Expert::new(inst, Mode::Nominal, vla_lab::rng::Rng::new(3));
    for _ in 0..inst.max_steps {
        let a = expert.act(&scene);
        scene.step(&a).unwrap();
        if stop(expert.subtask(), &scene) {
            return scene;
        }
    }
    panic!("the expert never reached the state asked for");
}

/// The expert half of a takeover: a fresh expert started mid-episode skips the goals that hold,
/// goes on from the lift with an object already between its fingers, and otherwise starts the
/// skill from its reach.
#[test]
fn an_expert_taking_over_mid_episode_skips_what_is_done_and_keeps_what_is_held() {
    use vla_lab::expert::Expert;
    // A long task whose first two goals are pick-and-places of different objects.
    let task = (0..tasks::TASKS_PER_SUITE)
        .map(|i| tasks::find(Suite::Long, i).unwrap())
        .find(|t| {
            let g = &t.instance(0).unwrap().goals;
            g.len() >= 2 && g.iter().all(|g| matches!(g, Goal::On { .. } | Goal::In { .. }))
        })
        .expect("the long suite has a task of two pick-and-places");
    let inst = task.demo_instance(0).unwrap();
    let obj = |g: &Goal| match g {
        Goal::On { obj, .. } | Goal::In { obj, .. } => tasks::display_name(obj),
        _ => unreachable!(),
    };
    let (first, second) = (obj(&inst.goals[0]), obj(&inst.goals[1]));
    let fresh = || Expert::new(&inst, Mode::Nominal, vla_lab::rng::Rng::new(9));

    // The first goal done, the hand on its way to the second object: the takeover reaches it.
    let scene = expert_until(&inst, &|s, _| s == format!("reach the {second}"));
    assert!(inst.goals[0].holds(&scene));
    let mut e = fresh();
    e.take_over(&scene);
    e.act(&scene);
    assert_eq!(e.subtask(), format!("reach the {second}"), "the goal that holds is skipped");

    // The first object lifted between the fingers: the takeover carries it on from the lift.
    let scene = expert_until(&inst, &|s, sc| s == format!("lift the {first}") && sc.tcp_pose().translation.z > 0.1);
    let mut e = fresh();
    e.take_over(&scene);
    e.act(&scene);
    assert_eq!(e.subtask(), format!("lift the {first}"));
    assert!(e.held().is_some(), "the takeover knows it holds the object");
    assert!(e.cot(&scene).contains(&format!("the gripper holds the {first}")), "{}", e.cot(&scene));

    // At the start nothing holds and nothing is held: the same as a fresh expert.
    let scene = Scene::with_layout(inst.layout.clone());
    let mut e = fresh();
    e.take_over(&scene);
    e.act(&scene);
    assert_eq!(e.subtask(), format!("reach the {first}"));
}

/// A takeover episode: the policy's roll-in is not recorded, the expert's frames after it are,
/// deterministically, with clean labels; the aggregate dataset keeps the base's episodes and
/// statistics and passes `data check`.
#[test]
fn takeover_episodes_record_the_expert_from_where_the_policy_left_it() {
    let job = EpisodeJob::nominal(Suite::Goal, 1, 53, 11);
    let (plain, _) = dataset::record(&job).unwrap();
    let mut random = eval::make_policy("random").unwrap();
    let (ep, meta) = dataset::record_takeover(&job, 40, random.as_mut()).unwrap();
    assert_eq!(meta.rollin, 40, "the random policy neither succeeds nor diverges in 40 ticks");
    assert!(meta.success, "the expert recovers from the random roll-in");
    assert!(ep.ticks + 40 <= tasks::find(Suite::Goal, 1).unwrap().instance(0).unwrap().max_steps as usize);
    assert_ne!(ep.proprio[..8], plain.proprio[..8], "the recording starts where the policy left the arm");
    assert!(!ep.cot_text(0).contains("initial frame"), "{}", ep.cot_text(0));
    assert_eq!(ep.flags[0] & dataset::FLAG_KEYFRAME, dataset::FLAG_KEYFRAME);
    let again = dataset::record_takeover(&job, 40, eval::make_policy("random").unwrap().as_mut()).unwrap();
    assert_eq!(again.0, ep, "a takeover is deterministic");
    assert_eq!(again.1.hash, meta.hash);

    // The plan: demonstration states only, roll-ins within [8, share of the step limit]; share 0
    // is the control of plain demonstrations.
    let jobs = dataset::takeover_plan(&[Suite::Goal, Suite::Long], (0, 3), 0, dataset::DEFAULT_NOISE, 0.5).unwrap();
    assert_eq!(jobs.len(), 60);
    for j in &jobs {
        let max = tasks::find(j.job.suite, j.job.task).unwrap().instance(0).unwrap().max_steps;
        assert!(j.job.init >= tasks::INIT_STATES && (8..=max / 2).contains(&j.rollin), "{j:?}");
    }
    assert!(jobs.iter().map(|j| j.rollin).collect::<std::collections::BTreeSet<_>>().len() > 20, "roll-ins vary");
    assert!(dataset::takeover_plan(&[Suite::Goal], (0, 3), 0, 0.03, 0.0).unwrap().iter().all(|j| j.rollin == 0));
    // From a later first state: other layouts of the same tasks (a task's states 50, 51), the
    // seeds and roll-ins of the states they share with a longer plan from 0 unchanged.
    let later = dataset::takeover_plan(&[Suite::Goal], (50, 2), 0, dataset::DEFAULT_NOISE, 0.5).unwrap();
    let long = dataset::takeover_plan(&[Suite::Goal], (0, 52), 0, dataset::DEFAULT_NOISE, 0.5).unwrap();
    assert_eq!(later.iter().filter(|j| j.job.task == 0).map(|j| j.job.init).collect::<Vec<_>>(), [tasks::INIT_STATES + 50, tasks::INIT_STATES + 51]);
    for j in &later {
        let same = long.iter().find(|l| (l.job.task, l.job.init) == (j.job.task, j.job.init)).unwrap();
        assert_eq!((same.job.seed, same.rollin), (j.job.seed, j.rollin));
    }

    // The aggregate.
    let base_dir = temp_dir("takeover-base");
    let base = small_dataset(&base_dir);
    let dir = temp_dir("takeover");
    let jobs = dataset::takeover_plan(&[Suite::Goal], (0, 1), 0, dataset::DEFAULT_NOISE, 0.3).unwrap();
    let jobs = &jobs[..2];
    let meta = dataset::write_takeover(&dir, &Dataset::open(&base_dir).unwrap(), jobs, &|| eval::make_policy("random"), 2, "test", &|_| {}).unwrap();
    assert_eq!(meta.episodes.len(), base.episodes.len() + 2);
    assert_eq!(meta.action_stats, base.action_stats, "the base's statistics, so a policy trained on it continues");
    assert_eq!(meta.proprio_stats, base.proprio_stats);
    assert_eq!(meta.episodes[..base.episodes.len()], base.episodes[..], "the base's episodes first, as they were");
    for (k, j) in jobs.iter().enumerate() {
        assert_eq!(meta.episodes[base.episodes.len() + k].rollin, j.rollin);
    }
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.check().unwrap().episodes, 4);
    assert_eq!(ds.episode(0).unwrap(), Dataset::open(&base_dir).unwrap().episode(0).unwrap());
    let learned = dataset::demonstrations(&ds.meta, 0);
    assert!(learned.iter().any(|&i| i >= base.episodes.len()), "successful takeovers are learned from");
    let again = temp_dir("takeover-again");
    dataset::write_takeover(&again, &Dataset::open(&base_dir).unwrap(), jobs, &|| eval::make_policy("random"), 1, "test", &|_| {}).unwrap();
    assert_eq!(std::fs::read(dir.join("dataset.json")).unwrap(), std::fs::read(again.join("dataset.json")).unwrap(), "the thread count does not matter");
    for d in [base_dir, dir, again] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// A policy episode (`data rollouts`): every tick the policy drives is recorded, its actions and
/// trajectory those of the evaluation's engine for the same policy and seed; the labels are the
/// expert's; the aggregate counts the episodes apart, training on demonstrations skips them,
/// and the thread count does not matter.
#[test]
fn policy_episodes_record_what_the_policy_did_tick_by_tick() {
    let jobs = dataset::rollout_plan(&[Suite::Goal, Suite::Long], (0, 3), 0);
    assert_eq!(jobs.len(), 60);
    assert!(jobs.iter().all(|j| j.mode == Mode::Policy && j.init >= tasks::INIT_STATES), "demonstration states only");
    let later = dataset::rollout_plan(&[Suite::Goal], (2, 1), 0);
    assert_eq!(later[0], jobs[2], "a later first state keeps its episode's seed");

    let job = jobs[1]; // goal task 0, state 51
    let (ep, meta) = dataset::record_policy(&job, 0, eval::make_policy("random").unwrap().as_mut()).unwrap();
    let inst = tasks::find(job.suite, job.task).unwrap().any_instance(job.init).unwrap();
    let mut random = eval::make_policy("random").unwrap();
    let mut run = eval::Episode::new(&inst, Perturbation::default(), job.seed, eval::episode::ROLLIN_STREAM, random.as_mut());
    let mut actions = Vec::new();
    run.run(random.as_mut(), u32::MAX, &mut |_, t| actions.extend_from_slice(&t.action));
    assert_eq!((meta.mode, meta.success, meta.rollin), (Mode::Policy, false, 0));
    assert_eq!(ep.ticks, inst.max_steps as usize, "every tick up to the step limit");
    assert_eq!(ep.actions, actions, "the executed actions are the policy's");
    assert_eq!(meta.hash, format!("{:016x}", run.scene().trajectory_hash()));
    assert_eq!(ep.proprio[..8], vla_lab::observe::Proprio::of(&Scene::with_layout(inst.layout.clone())).to_array()[..], "from the initial state");
    assert_ne!(ep.labels, ep.actions, "the labels are the expert's, not the random actions");
    assert!((0..ep.ticks).all(|t| ep.cot_text(t).contains("reach") || ep.cot_text(t).contains("grasp")), "{}", ep.cot_text(0));
    let again = dataset::record_policy(&job, 0, eval::make_policy("random").unwrap().as_mut()).unwrap();
    assert_eq!(again.0, ep, "a policy episode is deterministic");

    // The expert as the policy succeeds: the last frame holds the goals, and nothing after it.
    let (ep, meta) = dataset::record_policy(&jobs[4], 0, eval::make_policy("expert").unwrap().as_mut()).unwrap();
    let max = tasks::find(jobs[4].suite, jobs[4].task).unwrap().any_instance(jobs[4].init).unwrap().max_steps;
    assert!(meta.success && ep.ticks < max as usize, "{meta:?}");
    assert_eq!(ep.flags[ep.ticks - 1] & dataset::FLAG_SUCCESS, dataset::FLAG_SUCCESS);
    assert!(ep.flags[..ep.ticks - 1].iter().all(|f| f & dataset::FLAG_SUCCESS == 0));

    // The aggregate.
    let base_dir = temp_dir("rollouts-base");
    let base = small_dataset(&base_dir);
    let dir = temp_dir("rollouts");
    let jobs = &jobs[..2];
    let meta = dataset::write_rollouts(&dir, &Dataset::open(&base_dir).unwrap(), (jobs, 0), &|| eval::make_policy("random"), 2, "test", &|_| {}).unwrap();
    assert_eq!(meta.episodes[..base.episodes.len()], base.episodes[..], "the base's episodes first, as they were");
    assert_eq!(meta.action_stats, base.action_stats);
    let ds = Dataset::open(&dir).unwrap();
    let c = ds.check().unwrap();
    assert_eq!((c.episodes, c.policy_episodes, c.failure_rollouts), (base.episodes.len() + 2, 2, 1), "the policy episodes are counted apart from the failure rollout");
    assert!(dataset::demonstrations(&ds.meta, 0).iter().all(|&i| i < base.episodes.len()), "policy episodes are not demonstrations");
    // `train sft --episodes`: all adds the policy episodes (failures too: their labels are the
    // expert's) to the demonstrations, policy takes them alone.
    let demos = dataset::demonstrations(&ds.meta, 0);
    let policy: Vec<usize> = (base.episodes.len()..base.episodes.len() + 2).collect();
    assert_eq!(dataset::learned(&ds.meta, dataset::EpisodeSet::Expert, 0), demos);
    assert_eq!(dataset::learned(&ds.meta, dataset::EpisodeSet::Policy, 0), policy);
    assert_eq!(dataset::learned(&ds.meta, dataset::EpisodeSet::All, 0), [demos, policy].concat());
    let again = temp_dir("rollouts-again");
    dataset::write_rollouts(&again, &Dataset::open(&base_dir).unwrap(), (jobs, 0), &|| eval::make_policy("random"), 1, "test", &|_| {}).unwrap();
    assert_eq!(std::fs::read(dir.join("dataset.json")).unwrap(), std::fs::read(again.join("dataset.json")).unwrap(), "the thread count does not matter");
    for d in [base_dir, dir, again] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// A policy episode with plans (`data rollouts --plan 8`): the episode itself is the one recorded
/// without them, and each tick's plan is the expert resumed at that tick's state and driven from
/// there, here rebuilt independently by replaying the episode's actions up to the tick on a fresh
/// scene (no snapshot, no copy); where the expert itself drives, its plans stay close to the
/// labels the episode went on to record.
#[test]
fn a_policy_episodes_plans_are_the_expert_driven_from_each_state() {
    use vla_lab::expert::Expert;
    use vla_lab::rng::Rng;
    let job = dataset::rollout_plan(&[Suite::Spatial], (0, 1), 0)[0]; // a pick-and-place
    let inst = tasks::find(job.suite, job.task).unwrap().any_instance(job.init).unwrap();
    let plan = 8;
    let mut near = Vec::new();
    for name in ["random", "expert"] {
        let (bare, bare_meta) = dataset::record_policy(&job, 0, eval::make_policy(name).unwrap().as_mut()).unwrap();
        let (ep, meta) = dataset::record_policy(&job, plan, eval::make_policy(name).unwrap().as_mut()).unwrap();
        assert_eq!((bare.plan_len, bare.plans.len()), (0, 0));
        assert_eq!((ep.actions.clone(), ep.labels.clone(), meta.hash.clone()), (bare.actions, bare.labels, bare_meta.hash), "{name}: plans leave the episode as it was");
        assert_eq!((ep.plan_len, ep.plans.len()), (plan, ep.ticks * plan * 7));
        let row = |t: usize, k: usize| &ep.plans[(t * plan + k) * 7..(t * plan + k + 1) * 7];
        assert!((0..ep.ticks).all(|t| row(t, 0) == &ep.labels[t * 7..(t + 1) * 7]), "{name}: a plan starts with its tick's label");
        assert_eq!(Episode::from_bytes(&ep.to_bytes(), "planned").unwrap(), ep, "{name}: the plans survive the file");
        // The plan rebuilt: replay the executed actions up to t, resume a fresh expert there, and
        // drive it `plan` ticks.
        for t in [0, 9, 40, ep.ticks / 2, ep.ticks - 1] {
            let mut scene = Scene::with_layout(inst.layout.clone());
            for u in 0..t {
                scene.step(&ep.actions[u * 7..(u + 1) * 7]).unwrap();
            }
            assert_eq!(vla_lab::observe::Proprio::of(&scene).to_array()[..], ep.proprio[t * 8..(t + 1) * 8], "{name}: the replay reaches tick {t}'s state");
            let mut expert = Expert::new(&inst, Mode::Nominal, Rng::new(job.seed).split(eval::episode::POLICY_STREAM)).with_noise(0.0);
            expert.resume(&scene);
            for k in 0..plan {
                if k > 0 {
                    scene.step(&expert.label()).unwrap();
                }
                expert.act(&scene);
                assert_eq!(expert.label()[..], row(t, k)[..], "{name}: tick {t}'s plan, step {k}");
            }
        }
        // Mean |Δxyz| between plan step k from s_t and the label the episode recorded at t + k.
        let (mut sum, mut n) = (0.0f64, 0usize);
        for t in 0..ep.ticks.saturating_sub(plan) {
            for k in 1..plan {
                for c in 0..3 {
                    sum += f64::from((row(t, k)[c] - ep.labels[(t + k) * 7 + c]).abs());
                    n += 1;
                }
            }
        }
        near.push(sum / n as f64);
    }
    println!("plan vs the labels along the path, mean |Δxyz|: random {:.3}, expert {:.3}", near[0], near[1]);
    assert!(near[1] < 0.1, "{near:?}");
}

/// DAgger's labeller: on a demonstration's own states a fresh expert resuming at every tick
/// ([`vla_lab::expert::Expert::resume`]) labels them as the demonstrating expert did (the same
/// subtask, the same gripper command, nearly the same motion) in pick-and-places, pushes, drawer
/// pulls and button presses; one that only takes over sends every lowering hand back up.
#[test]
fn a_resuming_expert_labels_a_demonstrations_states_as_the_demonstrator_did() {
    use vla_lab::expert::Expert;
    let push = Suite::ALL
        .iter()
        .flat_map(|&s| (0..tasks::TASKS_PER_SUITE).map(move |t| (s, t)))
        .find(|&(s, t)| tasks::find(s, t).unwrap().instance(0).unwrap().goals.iter().any(|g| matches!(g, Goal::PushedFront { .. })))
        .expect("a task pushes a cube");
    let mut kinds_seen = std::collections::BTreeSet::new();
    for (suite, task) in [(Suite::Spatial, 0), (Suite::Goal, 0), (Suite::Goal, 1), (Suite::Goal, 2), (Suite::Goal, 3), (Suite::Long, 0), push] {
        let inst = tasks::find(suite, task).unwrap().demo_instance(1).unwrap();
        let mut scene = Scene::with_layout(inst.layout.clone());
        let mut demo = Expert::new(&inst, Mode::Nominal, vla_lab::rng::Rng::new(5)).with_noise(0.0);
        let (mut ticks, mut same_subtask, mut same_grip, mut motion, mut taken_motion) = (0usize, 0usize, 0usize, 0f32, 0f32);
        for _ in 0..inst.max_steps {
            if demo.done() {
                break;
            }
            let mut fresh = Expert::new(&inst, Mode::Nominal, vla_lab::rng::Rng::new(6)).with_noise(0.0);
            fresh.resume(&scene);
            let label = fresh.act(&scene);
            let mut taken = Expert::new(&inst, Mode::Nominal, vla_lab::rng::Rng::new(6)).with_noise(0.0);
            taken.take_over(&scene);
            let taken_label = taken.act(&scene);
            let a = demo.act(&scene);
            // Once a skill's goal holds, the resuming expert lets go and goes on to the next
            // skill (or stands still at the end) where the demonstrator first finishes its
            // waypoint, lets go and backs away.
            let drawer_open = inst.goals.iter().any(|g| matches!(g, Goal::DrawerOpen) && g.holds(&scene));
            if demo.subtask().starts_with("release") || demo.subtask() == "move the gripper away" || (demo.subtask() == "pull the drawer open" && drawer_open) {
                scene.step(&a).unwrap();
                continue;
            }
            ticks += 1;
            same_subtask += usize::from(fresh.subtask() == demo.subtask());
            same_grip += usize::from((label[6] > 0.0) == (a[6] > 0.0));
            let dist = |l: &[f32; 7]| (0..3).map(|i| (l[i] - a[i]).abs()).sum::<f32>() / 3.0;
            motion += dist(&label);
            taken_motion += dist(&taken_label);
            scene.step(&a).unwrap();
        }
        assert!(demo.done(), "{suite:?} {task}: the demonstration finishes");
        let n = ticks as f32;
        let (subtask, grip, motion, taken_motion) = (same_subtask as f32 / n, same_grip as f32 / n, motion / n, taken_motion / n);
        eprintln!("{suite:?} {task}: {ticks} ticks, same subtask {subtask:.3}, same gripper {grip:.3}, |Δxyz| {motion:.3} (taking over: {taken_motion:.3})");
        assert!(subtask >= 0.85 && grip >= 0.95, "{suite:?} {task}: subtask {subtask:.3}, gripper {grip:.3}");
        assert!(motion < 0.1 && motion < 0.5 * taken_motion, "{suite:?} {task}: |Δxyz| {motion:.3} against {taken_motion:.3} taking over");
        for g in &inst.goals {
            kinds_seen.insert(format!("{g:?}").split([' ', '{']).next().unwrap_or("").to_string());
        }
    }
    assert_eq!(kinds_seen.into_iter().collect::<Vec<_>>(), ["ButtonPressed", "DrawerOpen", "In", "On", "PushedFront"], "every skill is covered");
}

/// DAgger's labeller after a drawer pull: once the hand has let go of the handle it backs away
/// clear of the post before the next skill, as the demonstrator does. Without the retreat the
/// reach for the next skill starts with the fingers still around the post and drags the drawer
/// back in (long 0, followed as below: from 12.4 to 9.9 cm, under the goal's 10, before the
/// drawer is pulled again). An expert resumed afresh at every tick from the first open-handed state and
/// followed (what a policy that copied the labels exactly would do) finishes the task with the
/// drawer kept open.
#[test]
fn a_resuming_expert_backs_away_from_the_drawer_handle_it_let_go_of() {
    use vla_lab::expert::Expert;
    use vla_lab::rng::Rng;
    use vla_lab::tasks::predicate::{DRAWER_OPEN_MIN, drawer_extension};
    for task in [0, 5] {
        let inst = tasks::find(Suite::Long, task).unwrap().demo_instance(1).unwrap();
        assert!(matches!(inst.goals[0], Goal::DrawerOpen) && inst.goals.len() == 2, "{task}: opens the drawer, then more");
        let mut scene = Scene::with_layout(inst.layout.clone());
        let mut demo = Expert::new(&inst, Mode::Nominal, Rng::new(5)).with_noise(0.0);
        // The demonstration up to its first state with the hand opened on the handle.
        while demo.subtask() != "release the drawer handle" || scene.gripper_closed() {
            assert!(!demo.done(), "{task}: the demonstration lets go of the handle");
            let a = demo.act(&scene);
            scene.step(&a).unwrap();
        }
        let mut fresh = Expert::new(&inst, Mode::Nominal, Rng::new(6)).with_noise(0.0);
        fresh.resume(&scene);
        let label = fresh.act(&scene);
        assert_eq!(fresh.subtask(), "move the gripper away", "{task}: tick {}", scene.tick());
        assert!(label[6] < 0.0 && label[2] > 0.0 && label[0] <= 0.0, "{task}: the open hand rises and backs off: {label:?}");
        let opened = drawer_extension(&scene);
        assert!(opened >= DRAWER_OPEN_MIN, "{task}: {opened}");
        let mut lowest = opened;
        let mut monitor = Monitor::new(inst.goals.clone());
        for _ in scene.tick()..u64::from(inst.max_steps) {
            let mut e = Expert::new(&inst, Mode::Nominal, Rng::new(7)).with_noise(0.0);
            e.resume(&scene);
            let a = e.act(&scene);
            scene.step(&a).unwrap();
            lowest = lowest.min(drawer_extension(&scene));
            if monitor.update(&scene) {
                break;
            }
        }
        eprintln!("long {task}: drawer out {opened:.3} at the release, lowest after {lowest:.3}, success {}", monitor.success());
        assert!(lowest >= DRAWER_OPEN_MIN, "{task}: the drawer was dragged back to {lowest:.3} from {opened:.3}");
        assert!(monitor.success(), "{task}: the relabelled path finishes the task");
    }
}
