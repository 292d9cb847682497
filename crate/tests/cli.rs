//! The command line's interface: the lines other work relies on, and bad input answered with a
//! message naming it and exit status 2, never a panic.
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
        (&["scene", "--scenario", "pick", "--seed", "-1"][..], "invalid --seed `-1`"),
        (&["scene", "--scenario", "pick", "--ticks", "ten"][..], "invalid --ticks `ten`"),
        (&["scene", "--scenario", "pick", "--colour", "red"][..], "invalid flag `--colour`"),
        (&["scene", "--seed", "3"][..], "invalid --scenario"),
        (&["scene", "--scenario"][..], "needs a value"),
        (&["fly"][..], "invalid command `fly`"),
        (&["bench", "gpu"][..], "invalid bench target `gpu`"),
        (&["bench", "physics", "--ticks", "0"][..], "must be at least 1"),
    ] {
        let (code, _, stderr) = run(args);
        assert_eq!(code, 2, "{args:?} exited {code}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: `{needle}` not in: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    }
}
