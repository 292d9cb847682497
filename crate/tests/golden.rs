//! The golden file is what this build produces: the wasm tests compare against the same file, so
//! together they show native and wasm give the same trajectories and images, bit for bit.
#![cfg(not(target_arch = "wasm32"))]

#[test]
fn native_matches_the_golden_file() {
    let want = include_str!("golden/pick_hashes.txt");
    let got = vla_lab::golden::pick_file().unwrap();
    for (i, (w, g)) in want.lines().zip(got.lines()).enumerate() {
        assert_eq!(w, g, "line {} differs; if the change is intended, regenerate with `cargo run -p vla-lab -- golden --write`", i + 1);
    }
    assert_eq!(want.lines().count(), got.lines().count());
}
