//! The command line's interface: the lines other work relies on, and bad input answered with a
//! message naming it and exit status 2, never a panic (clap's messages for what it parses: an
//! unknown flag, a missing one, a value of the wrong type; the lab's for the values it checks).
#![cfg(not(target_arch = "wasm32"))]

use std::process::Command;

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_vla-lab")).args(args).output().expect("the binary should run");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn scene_prints_the_hash_line_that_the_golden_file_holds() {
    let (code, stdout, _) = run(&["scene", "--scenario", "pick", "--seed", "1", "--ticks", "200", "--hash"]);
    assert_eq!(code, 0);
    let last = stdout.lines().last().unwrap_or_default().to_string();
    let golden = include_str!("golden/pick_hashes.txt");
    assert!(golden.contains(&format!("pick seed=1 ticks=200 {last}")), "`{last}` is not the golden line for seed 1");
    assert!(last.starts_with("hash=") && last.contains(" lifted="), "{last}");
}

#[test]
fn bad_input_exits_2_with_a_message_that_names_it() {
    for (args, needle) in [
        (&["scene", "--scenario", "juggle"][..], "invalid scenario `juggle`"),
        (&["scene", "--scenario", "pick", "--seed", "-1"][..], "invalid value '-1' for '--seed"),
        (&["scene", "--scenario", "pick", "--ticks", "ten"][..], "invalid value 'ten' for '--ticks"),
        (&["scene", "--scenario", "pick", "--colour", "red"][..], "unexpected argument '--colour'"),
        (&["scene", "--seed", "3"][..], "required arguments were not provided:\n  --scenario"),
        (&["scene", "--scenario"][..], "a value is required for '--scenario"),
        (&["fly"][..], "unrecognized subcommand 'fly'"),
        (&["bench", "gpu"][..], "unrecognized subcommand 'gpu'"),
        (&["bench", "physics", "--ticks", "0"][..], "must be at least 1"),
        (&["bench", "soak", "--episodes", "5"][..], "must be at least 10"),
        (&["bench", "soak", "--episodes", "10", "--policy", "wizard"][..], "invalid --policy `wizard`"),
    ] {
        let (code, _, stderr) = run(args);
        assert_eq!(code, 2, "{args:?} exited {code}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: `{needle}` not in: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    }
}

#[test]
fn tasks_json_lists_forty_tasks_with_their_limits() {
    let (code, stdout, _) = run(&["tasks", "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("tasks --json should print JSON");
    let tasks = v["tasks"].as_array().expect("a `tasks` array");
    assert_eq!(tasks.len(), 40);
    for (suite, steps) in [("spatial", 220), ("object", 280), ("goal", 300), ("long", 520)] {
        let in_suite: Vec<_> = tasks.iter().filter(|t| t["suite"] == suite).collect();
        assert_eq!(in_suite.len(), 10, "{suite}");
        for (i, t) in in_suite.iter().enumerate() {
            assert_eq!(t["task"], i);
            assert_eq!(t["max_steps"], steps);
            assert!(t["instruction"].as_str().is_some_and(|s| !s.is_empty()));
        }
    }
}

#[test]
fn eval_writes_the_report_and_prints_the_table() {
    let out = std::env::temp_dir().join(format!("vla-lab-cli-eval-{}.json", std::process::id()));
    let out_s = out.to_str().unwrap();
    let (code, stdout, stderr) =
        run(&["eval", "--policy", "expert", "--suite", "goal", "--task", "1", "--episodes-per-task", "2", "--seed", "4", "--json", out_s]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("press the button") && stdout.contains("average "), "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(v["aggregated"]["n_episodes"], 2);
    assert_eq!(v["settings"]["seed"], 4);
    // The same seed chooses the same initial states.
    let inits: Vec<_> = v["per_episode"].as_array().unwrap().iter().map(|e| e["init"].clone()).collect();
    // --failures: the same report, and how the two held-still episodes failed (task 1 presses
    // the button, a fixture goal).
    let (code, stdout, stderr) = run(&["eval", "--policy", "noop", "--suite", "goal", "--task", "1", "--episodes-per-task", "2", "--seed", "4", "--json", out_s, "--failures"]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("failures goal     2 of 2: wrong object grasped 0, another object reached 0, above its object, not lowered 0, above another object 0, no object reached 0, reached, not grasped 0, grasped, not lifted 0, lifted, still held at the end 0, lifted, released at another destination 0, lifted, dropped away from any destination 0, lifted, released at its target, not placed 0, placed then undone 0, drawer/button/push not done 2, error 0; at a later goal 0"), "{stdout}");
    let with_failures = std::fs::read_to_string(&out).unwrap();
    run(&["eval", "--policy", "noop", "--suite", "goal", "--task", "1", "--episodes-per-task", "2", "--seed", "4", "--json", out_s]);
    let w: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let v2: serde_json::Value = serde_json::from_str(&with_failures).unwrap();
    assert_eq!(v2["per_episode"].as_array().unwrap().iter().map(|e| e["hash"].clone()).collect::<Vec<_>>(), w["per_episode"].as_array().unwrap().iter().map(|e| e["hash"].clone()).collect::<Vec<_>>());
    let inits_noop: Vec<_> = w["per_episode"].as_array().unwrap().iter().map(|e| e["init"].clone()).collect();
    assert_eq!(inits, inits_noop);
    assert_eq!(w["aggregated"]["pc_success"], 0.0);
    let _ = std::fs::remove_file(&out);
}

#[test]
fn episode_on_a_demonstration_state_replays_the_episode_eval_plays_there() {
    let out = std::env::temp_dir().join(format!("vla-lab-cli-demo-state-{}.json", std::process::id()));
    let out_s = out.to_str().unwrap();
    let (code, _, stderr) = run(&[
        "eval", "--policy", "expert", "--suite", "goal", "--task", "1", "--episodes-per-task", "1", "--seed", "2", "--initial-states", "demonstration", "--json", out_s,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let e = &v["per_episode"][0];
    let index = e["init"].as_u64().unwrap();
    assert!(index >= 50, "a demonstration state's index follows the 50 evaluation ones: {index}");
    let j = (index - 50).to_string();
    let (code, stdout, stderr) = run(&["episode", "--policy", "expert", "--suite", "goal", "--task", "1", "--init", &j, "--seed", "2", "--initial-states", "demonstration"]);
    assert_eq!(code, 0, "{stderr}");
    let last = stdout.lines().last().unwrap_or_default();
    assert_eq!(last, format!("success={} steps={} hash={}", e["success"], e["steps"], e["hash"].as_str().unwrap()));
    assert!(stdout.starts_with(&format!("goal / task 1 / init {index}:")), "{stdout}");
    // The held-out state of the same number is another episode.
    let (_, held_out, _) = run(&["episode", "--policy", "expert", "--suite", "goal", "--task", "1", "--init", &j, "--seed", "2"]);
    assert_ne!(held_out.lines().last().unwrap_or_default(), last);
    let _ = std::fs::remove_file(&out);
}

#[test]
fn the_keypoint_probe_names_an_object_for_every_agent_view_keypoint() {
    let (code, stdout, stderr) = run(&["data", "probe", "--first-frames", "evaluation", "--states", "1", "--keypoints"]);
    assert_eq!(code, 0, "{stderr}");
    let rows: Vec<&str> = stdout.lines().skip(1).collect();
    assert_eq!(rows.len(), 16, "the default's 16 agent-view keypoints: {stdout}");
    for (c, row) in rows.iter().enumerate() {
        assert!(row.starts_with(&format!("keypoint {c:>2}  nearest ")) && row.contains(" of 10 "), "10 object-suite scenes: {row}");
    }
    let (code, _, stderr) = run(&["data", "probe", "--keypoints"]);
    assert_ne!(code, 0);
    assert!(stderr.contains("--first-frames"), "{stderr}");
}

#[test]
fn the_first_frame_probe_counts_every_task_of_every_suite() {
    let (code, stdout, stderr) = run(&["data", "probe", "--first-frames", "demonstration", "--states", "1"]);
    assert_eq!(code, 0, "{stderr}");
    let rows: Vec<&str> = stdout.lines().skip(1).take(4).collect();
    assert_eq!(stdout.lines().count(), 6, "{stdout}");
    for (row, suite) in rows.iter().zip(["spatial", "object", "goal", "long"]) {
        assert!(row.starts_with(suite) && row.matches(" of 10").count() == 2, "10 tasks × 1 state: {row}");
    }
    // The swap asks each of the object suite's 10 scenes with 5 instructions; its counts of
    // scenes by distinct zones add up to the 10 scenes.
    let swap = stdout.lines().last().unwrap_or_default();
    assert!(swap.starts_with("instruction swap") && swap.ends_with(" of 50"), "{swap}");
    let counts: Vec<usize> = swap.split(';').take(2).map(|part| part.split(", ").filter_map(|c| c.rsplit(": ").next()?.trim().parse::<usize>().ok()).sum()).collect();
    assert_eq!(counts, [10, 10], "{swap}");
}

#[test]
fn eval_demos_and_data_refuse_bad_input_by_name() {
    for (args, needle) in [
        (&["eval"][..], "invalid --policy"),
        (&["eval", "--policy", "oracle"][..], "invalid --policy `oracle`"),
        (&["eval", "--policy", "expert", "--suite", "kitchen"][..], "invalid suite `kitchen`"),
        (&["eval", "--policy", "expert", "--episodes-per-task", "51"][..], "invalid --episodes-per-task `51`"),
        (&["eval", "--policy", "expert", "--task", "12"][..], "invalid --task `12`"),
        (&["eval", "--policy", "expert", "--threads", "0"][..], "invalid --threads `0`"),
        (&["eval", "--policy", "expert", "--mass-scale", "-1"][..], "invalid --mass-scale `-1`"),
        (&["eval", "--policy", "expert", "--joint-limit-scale", "x"][..], "invalid value 'x' for '--joint-limit-scale"),
        (&["eval", "--policy", "expert", "--json", "/no/such/dir/r.json"][..], "does not exist"),
        (&["eval", "--policy", "expert", "--video-episodes", "2"][..], "needs --video DIR"),
        (&["eval", "--policy", "expert", "--video", "/tmp/v", "--video-episodes", "0"][..], "invalid --video-episodes `0`"),
        (&["demos", "--per-task", "3"][..], "required arguments were not provided:\n  --out"),
        (&["demos", "--per-task", "1001", "--out", "/tmp/x"][..], "invalid --per-task `1001`"),
        (&["demos", "--per-task", "1", "--noise", "2", "--out", "/tmp/x"][..], "invalid --noise `2`"),
        (&["data", "takeover", "--out", "/tmp/x"][..], "required arguments were not provided:\n  --data"),
        (&["data", "takeover", "--data", "/tmp/x"][..], "required arguments were not provided:\n  --out"),
        (&["data", "takeover", "--data", "/tmp/x", "--out", "/tmp/y", "--per-task", "0"][..], "invalid --per-task `0`"),
        (&["data", "takeover", "--data", "/tmp/x", "--out", "/tmp/y", "--max-rollin", "2"][..], "invalid --max-rollin `2`"),
        (&["data", "takeover", "--data", "/tmp/x", "--out", "/tmp/y", "--per-task", "50", "--first-state", "951"][..], "invalid --first-state `951`"),
        (&["data", "takeover", "--data", "/tmp/x", "--out", "/tmp/y", "--rollin", "3"][..], "unexpected argument '--rollin'"),
        (&["train", "sft", "--epochs", "0"][..], "invalid --epochs `0`"),
        (&["train", "sft", "--episodes", "demos"][..], "invalid --episodes `demos`"),
        (&["train", "sft", "--lr", "0"][..], "invalid --lr `0`"),
        (&["train", "sft", "--lr", "2"][..], "above 0 and at most 1"),
        (&["train", "sft", "--lr", "nan"][..], "invalid value 'nan' for '--lr"),
        (&["train", "sft", "--tag-weight", "0.5"][..], "invalid --tag-weight `0.5`"),
        (&["train", "sft", "--tag-weight", "101"][..], "from 1 to 100"),
        (&["train", "sft", "--initial-oversample", "51"][..], "invalid --initial-oversample `51`"),
        (&["train", "sft", "--backend", "cuda"][..], "invalid --backend `cuda`: expected cpu or wgpu"),
        (&["bench", "train", "--steps", "1", "--backend", "metal"][..], "invalid --backend `metal`: expected cpu or wgpu"),
        (&["train", "sft", "--keypoint-weight", "101"][..], "invalid --keypoint-weight `101`"),
        (&["train", "sft", "--keypoint-weight", "5", "--preset", "tiny"][..], "preset `tiny` has 4 keypoints per view, fewer than the 8"),
        (&["data", "probe"][..], "required arguments were not provided:\n  --data"),
        (&["data", "probe", "--first-frames", "training"][..], "invalid --first-frames `training`"),
        (&["data", "probe", "--first-frames", "evaluation", "--states", "51"][..], "invalid --states `51`"),
        (&["data", "probe", "--first-frames", "evaluation", "--first-state", "45"][..], "states 45–54 are past the last of the 50 evaluation states"),
        (&["data", "probe", "--first-frames", "demonstration", "--first-state", "995"][..], "invalid --first-state `995`"),
        (&["episode", "--policy", "expert", "--suite", "goal", "--initial-states", "training"][..], "invalid --initial-states `training`"),
        (&["episode", "--policy", "expert", "--suite", "goal", "--initial-states", "demonstration", "--init", "1000"][..], "invalid demonstration state `1000`"),
        (&["train", "grpo", "--out", "/tmp/g"][..], "required arguments were not provided:\n  --init"),
        (&["train", "grpo", "--init", "w.bin"][..], "required arguments were not provided:\n  --out"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--preset", "huge"][..], "invalid --preset `huge`"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--group", "1"][..], "invalid --group `1`"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--updates", "0"][..], "invalid --updates `0`"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--action-temp", "0"][..], "invalid --action-temp `0`"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--cot-temp", "hot"][..], "invalid value 'hot' for '--cot-temp"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--beta", "-1"][..], "invalid --beta `-1`"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--clip-high", "1.5"][..], "invalid --clip-high `1.5`"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--task", "12"][..], "invalid --task `12`"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--kl", "0.1"][..], "unexpected argument '--kl'"),
        (&["train", "grpo", "--init", "w.bin", "--out", "/tmp/g", "--filter", "none"][..], "invalid --filter `none`"),
        (&["train", "sft", "--epochs", "many"][..], "invalid value 'many' for '--epochs"),
        (&["eval", "--policy", "expert", "--execute", "2"][..], "invalid --execute `2`"),
        (&["eval", "--policy", "hybrid", "--execute", "0"][..], "invalid --execute `0`"),
        (&["eval", "--policy", "hybrid", "--execute", "9"][..], "expected 1–8"),
        (&["episode", "--policy", "hybrid", "--suite", "goal", "--execute", "x"][..], "invalid value 'x' for '--execute"),
        (&["eval", "--policy", "hybrid", "--ensemble", "0.5"][..], "give --execute below 8"),
        (&["eval", "--policy", "hybrid", "--execute", "8", "--ensemble", "0.5"][..], "with 8 of 8 actions executed per decision none overlap"),
        (&["eval", "--policy", "hybrid", "--execute", "1", "--ensemble", "-1"][..], "invalid --ensemble `-1`"),
        (&["episode", "--policy", "expert", "--suite", "goal", "--ensemble", "0"][..], "invalid --ensemble `0`"),
        (&["eval", "--policy", "hybrid", "--action-decode", "median"][..], "expected argmax, mean, local or mean-bin"),
        (&["eval", "--policy", "expert", "--action-decode", "local"][..], "invalid --action-decode `local`"),
        (&["eval", "--policy", "hybrid", "--temperature", "11"][..], "invalid --temperature `11`"),
        (&["eval", "--policy", "hybrid", "--temperature", "nan"][..], "invalid value 'nan' for '--temperature"),
        (&["episode", "--policy", "expert", "--suite", "goal", "--temperature", "1"][..], "applies to a trained decoder, not `expert`"),
        (&["data"][..], "'vla-lab data' requires a subcommand"),
        (&["data", "check"][..], "required arguments were not provided:\n  <DIR>"),
    ] {
        let (code, _, stderr) = run(args);
        assert_eq!(code, 2, "{args:?} exited {code}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: `{needle}` not in: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    }
    // GRPO reads its starting weights before it writes anything, and names the file it cannot use.
    let (code, _, stderr) = run(&["train", "grpo", "--init", "/no/such/weights.bin", "--out", "/no/such/out"]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("/no/such/weights.bin") && !std::path::Path::new("/no/such/out").exists(), "{stderr}");
    let (code, _, stderr) = run(&["data", "check", "/no/such/dataset"]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("/no/such/dataset/dataset.json") && stderr.contains("cannot read"), "{stderr}");
}

#[test]
fn demos_then_data_check_counts_what_was_written() {
    let dir = std::env::temp_dir().join(format!("vla-lab-cli-demos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let (code, stdout, stderr) = run(&["demos", "--suite", "goal", "--per-task", "1", "--failures-per-task", "1", "--out", d]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("demos: 20 episodes"), "{stdout}");
    let (code, stdout, stderr) = run(&["data", "check", d]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("episodes=20 ") && stdout.contains("failure_rollouts=10"), "{stdout}");
    let (code, _, stderr) = run(&["demos", "--suite", "goal", "--per-task", "1", "--out", d]);
    assert_eq!(code, 2);
    assert!(stderr.contains("already holds a dataset"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_decode_takes_named_weights_and_refuses_another_decoders_file_by_name() {
    let hybrid = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/policy/hybrid/weights.bin");
    let (code, _, stderr) = run(&["bench", "decode", "--decisions", "1", "--ar", hybrid]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("hybrid/weights.bin") && stderr.contains("holds a `hybrid` model, not `ar`"), "{stderr}");
    // The like-for-like set (the keypoint stem on all three) runs and prints the ratios last.
    let kp = |d: &str| format!("{}/../assets/policy/{d}/weights.bin", env!("CARGO_MANIFEST_DIR"));
    let (code, stdout, stderr) = run(&["bench", "decode", "--decisions", "1", "--hybrid", &kp("hybrid-long"), "--ar", &kp("ar-kp"), "--ar-cot", &kp("ar-cot-kp")]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.lines().last().is_some_and(|l| l.starts_with("mask_cot_over_ar=")), "{stdout}");
}

#[test]
fn eval_video_writes_png_frames_with_the_replayed_episode() {
    let dir = std::env::temp_dir().join(format!("vla-lab-cli-video-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let (code, _, stderr) = run(&["eval", "--policy", "expert", "--suite", "goal", "--task", "1", "--episodes-per-task", "1", "--video", d]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stderr.contains("video: 1 episodes"), "{stderr}");
    let sub: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
    assert_eq!(sub.len(), 1);
    let frames: Vec<_> = std::fs::read_dir(sub[0].path()).unwrap().flatten().collect();
    assert!(frames.len() > 20, "only {} frames", frames.len());
    let png = std::fs::read(sub[0].path().join("frame_0000.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 320);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_soak_reports_every_tenth_and_records_every_episode() {
    let (code, stdout, stderr) = run(&["bench", "soak", "--episodes", "10", "--policy", "expert"]);
    assert_eq!(code, 0, "{stderr}");
    let rows = stdout.lines().filter(|l| l.split_whitespace().next().is_some_and(|w| w.parse::<u32>().is_ok())).count();
    assert_eq!(rows, 10, "one row per tenth:\n{stdout}");
    let last = stdout.lines().last().unwrap_or_default();
    assert!(last.starts_with("rss_growth=") && last.contains(" slowdown=") && last.ends_with(" episodes=10 recorded=10"), "{last}");
}

#[test]
fn weights_convert_writes_an_int8_copy_that_loads_and_refuses_bad_input() {
    let input = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/policy/hybrid-takeover-long/weights.bin");
    let dir = std::env::temp_dir().join(format!("vla-convert-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("i8.bin");
    let (code, stdout, stderr) = run(&["weights", "convert", input, "--out", out.to_str().unwrap(), "--dtype", "i8"]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("largest change") && stdout.contains("bytes"), "{stdout}");
    let (f16, i8) = (std::fs::metadata(input).unwrap().len(), std::fs::metadata(&out).unwrap().len());
    assert!(i8 * 10 < f16 * 6, "the int8 copy is {i8} bytes of the f16 file's {f16}");
    let (a, b) = (vla_lab::policy::weights::Weights::load(std::path::Path::new(input)).unwrap(), vla_lab::policy::weights::Weights::load(&out).unwrap());
    assert_eq!(a.config, b.config, "the copy keeps the config");
    assert_ne!(a.tensors, b.tensors, "int8 rounds the values");
    // --keep-f16: the named tensors as the f16 file holds them, the rest as the int8 copy.
    let mixed = dir.join("mixed.bin");
    let (code, stdout, stderr) = run(&["weights", "convert", input, "--out", mixed.to_str().unwrap(), "--dtype", "i8", "--keep-f16", "patch.,l0.ff"]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("kept in f16: 7 tensors"), "patch.w, .b, .pos and l0's four ff tensors:\n{stdout}");
    let m = vla_lab::policy::weights::Weights::load(&mixed).unwrap();
    let i8_size = std::fs::metadata(&out).unwrap().len();
    assert!(std::fs::metadata(&mixed).unwrap().len() > i8_size, "the kept tensors cost bytes");
    for name in ["patch.w", "l0.ff1.w", "l0.ff2.b"] {
        assert_eq!(m.get(name), a.get(name), "{name} is kept as the f16 file's");
    }
    for name in ["l0.qkv.w", "l1.ff1.w", "act.head.w"] {
        assert_eq!(m.get(name), b.get(name), "{name} is the int8 copy's");
    }
    // --draw: the page's default is the plain conversion (draw 0) of its f16 file, byte for byte;
    // draw 1 is another rounding of the same file, as large.
    let (f16_default, page_default) = (concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/policy/hybrid-wide-16ep-ct8s/weights.bin"), concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/policy/hybrid/weights.bin"));
    let (drawn0, drawn1) = (dir.join("draw0.bin"), dir.join("draw1.bin"));
    for (path, seed) in [(&drawn0, "0"), (&drawn1, "1")] {
        let (code, _, stderr) = run(&["weights", "convert", f16_default, "--out", path.to_str().unwrap(), "--dtype", "i8", "--draw", seed]);
        assert_eq!(code, 0, "{stderr}");
    }
    let (d0, d1) = (std::fs::read(&drawn0).unwrap(), std::fs::read(&drawn1).unwrap());
    assert!(d0 == std::fs::read(page_default).unwrap(), "draw 0 of hybrid-wide-16ep-ct8s is the committed hybrid/weights.bin");
    assert!(d1 != d0 && d1.len() == d0.len(), "draw 1 is another rounding, as large");
    vla_lab::policy::weights::Weights::load(&drawn1).unwrap();
    // A reasoner part: the page's value and world model are the int8 copies of the files trained
    // on the default policy's rollouts, byte for byte; the copy keeps the kind and the header.
    let parts = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/");
    for (name, kind) in [("value", "value"), ("world_model", "world-model")] {
        let (from, page) = (format!("{parts}reasoner-rollouts-ct4/{name}.bin"), format!("{parts}reasoner/{name}.bin"));
        let copy = dir.join(format!("{name}.bin"));
        let (code, stdout, stderr) = run(&["weights", "convert", &from, "--out", copy.to_str().unwrap(), "--dtype", "i8"]);
        assert_eq!(code, 0, "{stderr}");
        assert!(stdout.contains(&format!("({kind} file)")) && stdout.contains("largest change 0.00"), "{stdout}");
        let bytes = std::fs::read(&copy).unwrap();
        assert!(bytes == std::fs::read(&page).unwrap(), "the int8 copy of {from} is the committed {page}");
        let (a, b) = (vla_lab::reasoner::file::TensorFile::load(from.as_ref(), kind).unwrap(), vla_lab::reasoner::file::TensorFile::load(&copy, kind).unwrap());
        assert_eq!((a.meta, a.tensors.len()), (b.meta, b.tensors.len()), "the copy keeps the header and every tensor");
        let (code, _, stderr) = run(&["weights", "convert", &from, "--out", copy.to_str().unwrap(), "--dtype", "i8", "--draw", "1"]);
        assert_eq!(code, 2, "{stderr}");
        assert!(stderr.contains("invalid --draw `1`: applies to a decoder's weight file"), "{stderr}");
    }
    for (args, needle) in [
        (vec!["weights", "convert", input, "--out", out.to_str().unwrap(), "--dtype", "f16", "--draw", "2"], "invalid --draw `2`: only applies with --dtype i8"),
        (vec!["weights", "convert", input, "--out", mixed.to_str().unwrap(), "--dtype", "i8", "--keep-f16", "patch.,kq"], "invalid --keep-f16 `patch.,kq`: no tensor's name starts with `kq`"),
        (vec!["weights", "convert", input, "--out", mixed.to_str().unwrap(), "--dtype", "f16", "--keep-f16", "patch."], "invalid --keep-f16 `patch.`: only applies with --dtype i8"),
        (vec!["weights", "convert", input, "--out", mixed.to_str().unwrap(), "--dtype", "i8", "--keep-f16", "patch.,"], "no tensor's name starts with ``"),
        (vec!["weights", "convert", input, "--out", out.to_str().unwrap(), "--dtype", "f8"], "invalid --dtype `f8`: expected f32, f16 or i8"),
        (vec!["weights", "convert", input, "--out", input, "--dtype", "i8"], "is the input file"),
        (vec!["weights", "convert", input, "--dtype", "i8"], "required arguments were not provided:\n  --out"),
    ] {
        let (code, _, stderr) = run(&args);
        assert_eq!(code, 2, "{args:?} exited {code}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: `{needle}` not in: {stderr}");
    }
    let (code, _, stderr) = run(&["weights", "convert", "/no/such/w.bin", "--out", out.to_str().unwrap(), "--dtype", "i8"]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("/no/such/w.bin"), "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn compare_pairs_committed_reports_and_refuses_other_episodes() {
    let r = |f: &str| format!("{}/../results/{f}", env!("CARGO_MANIFEST_DIR"));
    let (sft, rl, sft_jl, rl_jl, expert_jl) = (r("eval_hybrid-wide-16ep-ct4-i8_full.json"), r("page/eval_hybrid-wide-16ep-ct4-grpo-i8_full.json"), r("eval_hybrid-wide-16ep-ct4-i8_full_jl07.json"), r("eval_hybrid-wide-16ep-ct4-grpo-i8_full_jl07.json"), r("eval_expert_jl07.json"));
    // The README's RL-over-SFT figure on the 400: 44.2 against 38.2, +6.0 (+0.8…+11.2), 68 won.
    let (code, stdout, stderr) = run(&["compare", &sft, &rl]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(stdout.lines().last(), Some("delta=+6.0 lo=+0.8 hi=+11.2 n=400"), "{stdout}");
    assert!(stdout.lines().any(|l| l.starts_with("all") && l.contains(" all ") && l.contains("38.2") && l.contains("44.2") && l.ends_with("68 / 44")), "{stdout}");
    // Table 3's difference in differences (RL's drop minus SFT's, −0.5 (−4.3…+3.3)), and split by
    // the expert's outcome under the same joint limits: 301 episodes it still solves.
    let (code, stdout, stderr) = run(&["compare", &rl, &rl_jl, "--minus", &sft, &sft_jl, "--split", &expert_jl]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(stdout.lines().last(), Some("delta=-0.5 lo=-4.3 hi=+3.3 n=400"), "{stdout}");
    let row = |group: &str| stdout.lines().find(|l| l.starts_with(group) && l.contains(" all ")).unwrap_or_default().to_string();
    assert!(row("where").contains(" 301 ") && row("where").contains("+0.3 (-3.4…+4.1)"), "{stdout}");
    // Reports of other episodes (the 500 spatial ones against the 400) are refused by name.
    let (code, _, stderr) = run(&["compare", &sft, &r("eval_hybrid-wide-16ep-ct4-i8-draw1_spatial.json")]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("draw1_spatial.json") && stderr.contains("lacks the episode object task 0"), "{stderr}");
    // --shared pairs on the episodes both hold: the 100 spatial ones of the 400 with the 500.
    let (code, stdout, stderr) = run(&["compare", &sft, &r("eval_hybrid-wide-16ep-ct4-i8-draw1_spatial.json"), "--shared"]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.lines().next().is_some_and(|l| l.starts_with("shared episodes: 100; left out 300 of") && l.contains("400 of")), "{stdout}");
    assert!(stdout.lines().last().is_some_and(|l| l.ends_with(" n=100")), "{stdout}");
    for (args, needle) in [(vec!["compare", sft.as_str(), rl.as_str(), "--minus", sft.as_str()], "--minus <BASE2> <OTHER2>"), (vec!["compare", sft.as_str()], "<OTHER>")] {
        let (code, _, stderr) = run(&args);
        assert_eq!(code, 2, "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: `{needle}` not in {stderr}");
    }
    let (code, _, stderr) = run(&["compare", &sft, "/no/such/report.json"]);
    assert!(code == 1 && stderr.contains("/no/such/report.json") && stderr.contains("cannot read"), "{stderr}");
}

#[test]
fn compare_pools_pairs_per_episode_and_across_runs() {
    let r = |f: &str| format!("{}/../results/eval_hybrid-wide-16ep-{f}_full_2000.json", env!("CARGO_MANIFEST_DIR"));
    let (sft, s0, s1) = (r("ct4s-i8"), r("ct4s-grpo-i8"), r("ct4s-grpo-s1-i8"));
    // The README's two GRPO seeds from `ct4s` over the 2000: +0.2 and +1.9, pooled per episode
    // +1.1 (−0.7…+2.9); across the two runs t(1) = 12.71 times sd 1.20 over √2.
    let (code, stdout, stderr) = run(&["compare", &sft, &s0, "--and", &sft, &s1]);
    assert_eq!(code, 0, "{stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(lines.iter().any(|l| l.starts_with("   1 ") && l.contains("+0.2 (-1.9…+2.4)") && l.contains("240 / 235")), "{stdout}");
    assert!(lines.iter().any(|l| l.starts_with("   2 ") && l.contains("+1.9 (-0.2…+4.1)") && l.contains("262 / 223")), "{stdout}");
    assert!(lines.iter().any(|l| l.trim_start().starts_with("long") && l.contains(" 500 ")), "{stdout}");
    assert_eq!(lines.last(), Some(&"delta=+1.1 lo=-0.7 hi=+2.9 n=2000 pairs=2"), "{stdout}");
    assert!(lines.contains(&"across=+1.1 lo=-9.7 hi=+11.9 sd=1.2 pairs=2"), "{stdout}");
    // Q = (1.65 / 1.095)² / 2 on one degree of freedom: the two seeds scatter as their errors allow.
    assert!(lines.iter().any(|l| l.starts_with("heterogeneity: Cochran's Q 1.2 on 1 degrees of freedom, p 0.272")), "{stdout}");
    // One report pooled with itself: no difference, no spread.
    let (code, stdout, stderr) = run(&["compare", &sft, &s0, "--and", &sft, &s0, "--and", &sft, &s0]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("across=+0.2 lo=+0.2 hi=+0.2 sd=0.0 pairs=3") && stdout.contains("Cochran's Q 0.0 on 2 degrees of freedom, p 1.000"), "{stdout}");
    // A pair of other episodes is refused by name; --and needs two reports and excludes --minus.
    let spatial = format!("{}/../results/eval_hybrid-wide-16ep-ct4s-grpo-g8_spatial_500.json", env!("CARGO_MANIFEST_DIR"));
    let (code, _, stderr) = run(&["compare", &sft, &s0, "--and", &sft, &spatial]);
    assert!(code == 1 && stderr.contains("g8_spatial_500.json") && stderr.contains("lacks the episode"), "{stderr}");
    for (args, needle) in [(vec!["compare", &sft, &s0, "--and", &sft], "--and <BASE2> <OTHER2>"), (vec!["compare", &sft, &s0, "--and", &sft, &s1, "--minus", &sft, &s1], "--minus")] {
        let (code, _, stderr) = run(&args);
        assert_eq!(code, 2, "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: `{needle}` not in {stderr}");
    }
}

#[test]
fn every_command_has_help_and_flags_parse_as_documented() {
    // Every command and command group answers --help with its usage (exit 0).
    for path in [
        &["scene"][..], &["golden"], &["tasks"], &["episode"], &["eval"], &["merge"], &["compare"], &["grpo-trend"], &["demos"],
        &["bench", "physics"], &["bench", "expert"], &["bench", "decode"], &["bench", "reasoner"], &["bench", "train"], &["bench", "soak"],
        &["sweep", "alpha"], &["sweep", "ablation"], &["data", "check"], &["data", "probe"], &["data", "takeover"],
        &["train", "sft"], &["train", "grpo"], &["train", "world-model"], &["train", "value"], &["train", "kde"],
        &["weights", "convert"],
    ] {
        let args: Vec<&str> = path.iter().copied().chain(["--help"]).collect();
        let (code, stdout, stderr) = run(&args);
        assert_eq!(code, 0, "{args:?}: {stderr}");
        assert!(stdout.contains(&format!("Usage: vla-lab {}", path.join(" "))), "{args:?}:\n{stdout}");
    }
    // `--flag=value` is the same flag; a flag given twice keeps the last value.
    let (code, stdout, stderr) = run(&["scene", "--scenario=pick", "--seed", "9", "--seed=1", "--ticks=200", "--hash"]);
    assert_eq!(code, 0, "{stderr}");
    let golden = include_str!("golden/pick_hashes.txt");
    assert!(golden.contains(&format!("pick seed=1 ticks=200 {}", stdout.lines().last().unwrap_or_default())), "{stdout}");
    // The reasoner's flags need it on, and sweep alpha takes --values, not --alpha: both named.
    for (args, needle) in [
        (&["eval", "--policy", "hybrid", "--depth", "3"][..], "invalid --depth `3`: needs --reasoner on"),
        (&["eval", "--policy", "hybrid", "--reasoner", "maybe"][..], "invalid --reasoner `maybe`"),
        (&["eval", "--policy", "hybrid", "--reasoner", "on", "--sims", "65"][..], "invalid --sims `65`: expected off (one pass) or 1 to 64"),
        (&["eval", "--policy", "hybrid", "--sims", "8"][..], "invalid --sims `8`: needs --reasoner on"),
        // The reasoner's settings are read by the page's own reading (Settings::with), the error
        // renamed to the flag: `world` is `--world-model`, `kde_scope` `--kde-scope`.
        (&["eval", "--policy", "hybrid", "--reasoner", "on", "--world-model", "dream"][..], "invalid --world-model `dream`"),
        (&["eval", "--policy", "hybrid", "--reasoner", "on", "--kde-scope", "x"][..], "invalid --kde-scope `x`"),
        (&["eval", "--policy", "hybrid", "--reasoner", "on", "--n", "2"][..], "invalid --n `2`: must be at least k (4)"),
        (&["sweep", "alpha", "--policy", "hybrid", "--alpha", "0.5"][..], "invalid --alpha `0.5`: sweep alpha takes --values instead"),
        (&["sweep", "alpha", "--policy", "hybrid", "--values", "0.5,2"][..], "invalid --values `0.5,2`"),
        (&["bench", "reasoner", "--expansion", "lasso"][..], "lasso"),
        (&["train", "value", "--data", "/tmp/x", "--value-labels", "vibes"][..], "vibes"),
    ] {
        let (code, _, stderr) = run(args);
        assert_eq!(code, 2, "{args:?} exited {code}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: `{needle}` not in: {stderr}");
    }
}

#[test]
fn grpo_trend_reads_a_runs_log_task_by_task_and_names_a_bad_one() {
    let dir = std::env::temp_dir().join(format!("vla-lab-trend-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Two updates, two groups of four on spatial task 0 in each (1 and 0 successes, then 3 and 2),
    // and object task 1 in the first half only (left out). Rates 0.125 → 0.625: +50.0; each half's
    // variance (0.125² · 2 / 1) / 2 = 0.015625, the weights equal: ±1.96 · √0.03125 = ±34.6.
    let g = |suite: &str, task: usize, s: [bool; 4]| format!(r#"{{"suite":"{suite}","task":{task},"success":{s:?},"init":60,"rewards":[]}}"#);
    let log = format!(
        "{{\"update\":1,\"groups\":[{},{},{}]}}\n{{\"update\":2,\"groups\":[{},{}]}}\n",
        g("spatial", 0, [true, false, false, false]),
        g("spatial", 0, [false; 4]),
        g("object", 1, [true; 4]),
        g("spatial", 0, [true, true, true, false]),
        g("spatial", 0, [true, true, false, false]),
    );
    std::fs::write(dir.join("grpo_log.jsonl"), log).unwrap();
    let (code, stdout, stderr) = run(&["grpo-trend", dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("2 updates, 20 rollouts in 5 groups; their success by quarter of the updates 41.7, –, 62.5, – %"), "{stdout}");
    assert!(stdout.contains("(1 of 2 tasks drawn in both halves): +50.0 (+15.4…+84.6) points"), "{stdout}");
    assert_eq!(stdout.lines().last(), Some("trend=+50.0 lo=+15.4 hi=+84.6 tasks=1"), "{stdout}");
    // A committed run's log: the fifth start's sampled success, task by task, did not rise.
    let committed = format!("{}/../assets/policy/hybrid-wide-16ep-ct8s-grpo/grpo_log.jsonl", env!("CARGO_MANIFEST_DIR"));
    let (code, stdout, stderr) = run(&["grpo-trend", &committed]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(stdout.lines().last(), Some("trend=-5.8 lo=-14.2 hi=+2.6 tasks=29"), "{stdout}");
    // A malformed line is named with its number; a missing file by its path; one update is refused.
    std::fs::write(dir.join("bad.jsonl"), "{\"update\":1,\"groups\":[]}\n{\"update\":2}\n").unwrap();
    let (code, _, stderr) = run(&["grpo-trend", dir.join("bad.jsonl").to_str().unwrap()]);
    assert!(code == 1 && stderr.contains("bad.jsonl") && stderr.contains("line 2 is not a GRPO log line") && stderr.contains("groups"), "{stderr}");
    std::fs::write(dir.join("zero.jsonl"), "{\"update\":0,\"groups\":[]}\n{\"update\":2,\"groups\":[]}\n").unwrap();
    let (code, _, stderr) = run(&["grpo-trend", dir.join("zero.jsonl").to_str().unwrap()]);
    assert!(code == 1 && stderr.contains("zero.jsonl") && stderr.contains("line 1 is not a GRPO log line: its update is 0"), "{stderr}");
    let (code, _, stderr) = run(&["grpo-trend", "/no/such/run"]);
    assert!(code == 1 && stderr.contains("/no/such/run") && stderr.contains("cannot read"), "{stderr}");
    std::fs::write(dir.join("one.jsonl"), "{\"update\":1,\"groups\":[]}\n").unwrap();
    let (code, _, stderr) = run(&["grpo-trend", dir.join("one.jsonl").to_str().unwrap()]);
    assert!(code == 1 && stderr.contains("a trend needs two"), "{stderr}");
    let (code, _, stderr) = run(&["grpo-trend"]);
    assert!(code == 2 && stderr.contains("<RUN>"), "{stderr}");
    std::fs::remove_dir_all(&dir).ok();
}
