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

/// The settings file the page's copies are tested against (`tests-node/web.test.mjs`) says what
/// this build accepts: its defaults and bounds are the Rust ones, and each bound is where
/// [`vla_lab::reasoner::Settings::with`] starts refusing.
#[test]
fn the_settings_file_is_what_the_reasoner_accepts() {
    use vla_lab::reasoner::{Changes, Settings};
    let want = include_str!("golden/settings.json");
    let chunk = vla_lab::policy::vla::load_weights(vla_lab::policy::layout::Decoder::Hybrid, None).unwrap().config.arch.chunk;
    assert_eq!(want, vla_lab::golden::settings_file(chunk), "regenerate with `cargo run -p vla-lab -- golden --write`");
    let file: serde_json::Value = serde_json::from_str(want).unwrap();
    let limits = &file["reasoner"]["limits"];
    let base = Settings::default();
    for key in ["depth", "k", "n", "every"] {
        let [lo, hi] = [0, 1].map(|i| limits[key][i].as_u64().unwrap() as usize);
        let at = |v: usize| {
            let mut c = Changes { k: Some(1), ..Changes::default() };
            match key {
                "depth" => c.depth = Some(v),
                "k" => c.k = Some(v),
                "n" => c.n = Some(v),
                _ => c.every = Some(v as u32),
            }
            if key == "k" {
                c.n = Some(4096);
            }
            base.with(&c)
        };
        assert!(at(lo).is_ok() && at(hi).is_ok(), "{key}: {lo} and {hi} are accepted");
        assert!(at(hi + 1).is_err(), "{key}: {} is refused", hi + 1);
        if lo > 0 {
            assert!(at(lo - 1).is_err(), "{key}: {} is refused", lo - 1);
        }
    }
    let sims_hi = limits["sims"][1].as_u64().unwrap();
    assert!(base.with(&Changes { sims: Some(sims_hi.into()), ..Changes::default() }).is_ok());
    assert!(base.with(&Changes { sims: Some((sims_hi + 1).into()), ..Changes::default() }).is_err());
    for choice in ["world", "expansion", "scope", "value"] {
        for v in file["reasoner"]["choices"][choice].as_array().unwrap() {
            let v = v.as_str().map(str::to_string);
            let c = match choice {
                "world" => Changes { world: v, ..Changes::default() },
                "expansion" => Changes { expansion: v, ..Changes::default() },
                "scope" => Changes { kde_scope: v, ..Changes::default() },
                _ => Changes { value: v, ..Changes::default() },
            };
            assert!(base.with(&c).is_ok(), "{choice} {c:?} is accepted");
        }
    }
}
