//! A seeded mutation fuzzer over every parser of outside bytes the crate has natively: the
//! policy weight file, the reasoner's tensor files (world model, value, KDE), the dataset's
//! episode files and `dataset.json`, and the evaluation report JSON. cargo-fuzz needs a nightly
//! toolchain and this machine has stable only, so this is a plain test: valid files as the
//! corpus, mutated (bit flips, interesting values over length and count fields, truncation,
//! duplicated and deleted ranges, splices of two files), the checksums re-sealed on most
//! mutants so the mutation reaches the parser behind them. Each mutant must be answered with a
//! value or an error — no panic, no input slower than a second, and no more than
//! [`ALLOC_LIMIT`] allocated for it (a limiting global allocator; past it the process aborts and
//! the input is left in the temporary directory): a header that claims 2^40 elements is refused
//! before anything is allocated for them. One test runs every target in turn, because the limit
//! is the process's.
//!
//! By default each target runs a fixed number of mutants ([`mutants`]: about a second's worth in
//! a debug build here), the same inputs on every machine; `VLA_FUZZ_SECONDS=600 cargo test
//! --release --test fuzz` runs each for ten minutes instead, `VLA_FUZZ_SEED` picks another
//! stream. A failing input is written to `crate/tests/fuzz/<target>-<hash>.bin`; committed there,
//! it is replayed first on every run (the regression corpus).

use cap::Cap;
use std::alloc::System;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use vla_lab::rng::Rng;
use vla_lab::scene::hash::TrajectoryHash;

/// The most a parser may allocate for one input of the corpus's sizes (the largest valid file
/// decodes to about 2 MB; a dataset episode's images to under 20 MB). An allocation past it
/// fails, and the process aborts with Rust's "memory allocation of N bytes failed"; the input
/// that did it is then in [`current_path`].
const ALLOC_LIMIT: usize = 256 << 20;

#[global_allocator]
static ALLOC: Cap<System> = Cap::new(System, usize::MAX);

/// Where each input is written before it is parsed, so an abort leaves it behind.
fn current_path(target: &str) -> PathBuf {
    std::env::temp_dir().join(format!("vla-lab-fuzz-{target}-current.bin"))
}

fn corpus_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz")
}

fn save_failure(target: &str, bytes: &[u8]) -> PathBuf {
    let mut h = TrajectoryHash::new();
    h.add_bytes(bytes);
    let p = corpus_dir().join(format!("{target}-{:016x}.bin", h.value()));
    let _ = std::fs::create_dir_all(corpus_dir());
    let _ = std::fs::write(&p, bytes);
    p
}

/// How a target's checksum is re-sealed on a mutant.
#[derive(Clone, Copy)]
enum Seal {
    /// The last 8 bytes hash everything before them (weight and reasoner files).
    Trailing,
    /// Bytes 56..64 hash everything from byte 64 (episode files).
    Episode,
    /// No checksum (JSON).
    None,
}

fn reseal(b: &mut [u8], seal: Seal) {
    match seal {
        Seal::Trailing if b.len() >= 8 => {
            let n = b.len() - 8;
            let mut h = TrajectoryHash::new();
            h.add_bytes(&b[..n]);
            b[n..].copy_from_slice(&h.value().to_le_bytes());
        }
        Seal::Episode if b.len() >= 64 => {
            let mut h = TrajectoryHash::new();
            h.add_bytes(&b[64..]);
            b[56..64].copy_from_slice(&h.value().to_le_bytes());
        }
        _ => {}
    }
}

const INTERESTING: [u64; 12] = [0, 1, 2, 7, 0x7f, 0xff, 0x7fff, 0xffff, 0x7fff_ffff, 0xffff_ffff, 1 << 40, u64::MAX];

/// One mutant of `corpus[pick]`.
fn mutate(rng: &mut Rng, corpus: &[Vec<u8>], seal: Seal) -> Vec<u8> {
    let mut b = corpus[rng.below(corpus.len() as u64) as usize].clone();
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        if b.is_empty() {
            b.push(0);
        }
        let at = rng.below(b.len() as u64) as usize;
        match rng.below(8) {
            0 => b[at] ^= 1 << rng.below(8),
            1 => b[at] = INTERESTING[rng.below(INTERESTING.len() as u64) as usize] as u8,
            // An interesting value over a length or count field (little-endian, 2, 4 or 8 bytes),
            // mostly in the header where those fields are.
            2 | 3 => {
                let w = [2usize, 4, 8][rng.below(3) as usize];
                let at = if rng.below(2) == 0 { rng.below(b.len().min(96) as u64) as usize } else { at };
                let v = INTERESTING[rng.below(INTERESTING.len() as u64) as usize].to_le_bytes();
                let n = w.min(b.len() - at);
                b[at..at + n].copy_from_slice(&v[..n]);
            }
            4 => b.truncate(at),
            5 => {
                let n = (rng.below(64) as usize).min(b.len() - at);
                let chunk = b[at..at + n].to_vec();
                b.splice(at..at, chunk);
            }
            6 => {
                let n = (rng.below(64) as usize).min(b.len() - at);
                b.drain(at..at + n);
            }
            _ => {
                // Splice: this file's head with another's tail.
                let other = &corpus[rng.below(corpus.len() as u64) as usize];
                let from = rng.below(other.len().max(1) as u64) as usize;
                b.truncate(at);
                b.extend_from_slice(&other[from.min(other.len())..]);
            }
        }
    }
    if rng.below(10) < 7 {
        reseal(&mut b, seal);
    }
    b
}

/// `parse(bytes)` under the allocation limit, its panic caught, and how long it took.
fn guarded(target: &str, bytes: &[u8], parse: &dyn Fn(&[u8]) -> bool) -> (std::thread::Result<bool>, Duration) {
    std::fs::write(current_path(target), bytes).expect("the fuzz input's file is writable");
    let start = Instant::now();
    ALLOC.set_limit(ALLOC.allocated() + ALLOC_LIMIT).expect("the limit is above what is allocated");
    let r = catch_unwind(AssertUnwindSafe(|| parse(bytes)));
    ALLOC.set_limit(usize::MAX).expect("no limit");
    (r, start.elapsed())
}

/// Runs `parse` on `bytes`: whether it parsed (an `Err` from the parser is a pass); a panic or
/// a slow input is a failure (returned, with the input saved). An allocation over the limit
/// aborts the process.
fn run_one(target: &str, bytes: &[u8], parse: &dyn Fn(&[u8]) -> bool) -> Result<bool, String> {
    let (r, took) = guarded(target, bytes, parse);
    match r {
        Err(e) => {
            let msg = e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
            Err(format!("panicked ({msg}); input {}", save_failure(target, bytes).display()))
        }
        Ok(_) if took > Duration::from_secs(1) => Err(format!("took {took:?}; input {}", save_failure(target, bytes).display())),
        Ok(parsed) => Ok(parsed),
    }
}

/// How many mutants a target runs by default: about a second's worth in a debug build on this
/// machine. A fixed count, not a time, so that CI runs the inputs this machine ran: under the
/// one-second bound CI's faster machine reached a report mutant (an out-of-range `shard`) that
/// runs here had not (2026-12-23). Every stream's first [`mutants`] inputs are a prefix of what
/// a `VLA_FUZZ_SECONDS` run of the same seed tries.
fn mutants(target: &str) -> usize {
    match target {
        "weights" => 50,
        "reasoner-world" => 250,
        "reasoner-value" => 120,
        "reasoner-kde" => 40,
        "episode" => 600,
        "dataset-json" => 2000,
        _ => 3000,
    }
}

/// Replays the committed failures of `target`, then fuzzes it: [`mutants`] inputs, or for
/// `VLA_FUZZ_SECONDS` where that is set. Returns (mutants run, of which parsed without error).
fn fuzz(target: &str, corpus: &[Vec<u8>], seal: Seal, parse: &dyn Fn(&[u8]) -> bool) -> (usize, usize) {
    for c in corpus {
        assert!(parse(c), "{target}: a corpus file does not parse");
    }
    let mut failures = Vec::new();
    if let Ok(dir) = std::fs::read_dir(corpus_dir()) {
        for e in dir.flatten().filter(|e| e.file_name().to_string_lossy().starts_with(&format!("{target}-"))) {
            let bytes = std::fs::read(e.path()).unwrap();
            if let Err(f) = run_one(target, &bytes, parse) {
                failures.push(format!("regression {}: {f}", e.path().display()));
            }
        }
    }
    let secs: Option<f64> = std::env::var("VLA_FUZZ_SECONDS").ok().and_then(|s| s.parse().ok());
    let more = |n: usize, start: Instant| secs.map_or(n < mutants(target), |s| start.elapsed().as_secs_f64() < s);
    let seed: u64 = std::env::var("VLA_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    let mut h = TrajectoryHash::new();
    h.add_bytes(target.as_bytes());
    let mut rng = Rng::new(seed).split(h.value());
    let (start, mut n, mut ok) = (Instant::now(), 0usize, 0usize);
    while more(n, start) && failures.len() < 5 {
        let b = mutate(&mut rng, corpus, seal);
        match run_one(target, &b, parse) {
            Ok(parsed) => ok += usize::from(parsed),
            Err(f) => failures.push(f),
        }
        n += 1;
    }
    eprintln!("fuzz {target}: {n} mutants in {:.1} s, {ok} parsed without error", start.elapsed().as_secs_f64());
    let _ = std::fs::remove_file(current_path(target));
    assert!(failures.is_empty(), "fuzz {target}:\n{}", failures.join("\n"));
    assert!(n > 0);
    (n, ok)
}

#[test]
fn every_parser_of_outside_bytes_survives_mutation() {
    weight_file();
    reasoner_files();
    dataset_files();
    report_json();
}

fn weight_file() {
    use vla_lab::policy::layout::Decoder;
    // The committed hybrid, AR and AR-CoT files.
    let corpus: Vec<Vec<u8>> = Decoder::ALL.iter().map(|&d| vla_lab::policy::vla::load_weights(d, None).unwrap().to_bytes()).collect();
    fuzz("weights", &corpus, Seal::Trailing, &|b| vla_lab::policy::weights::Weights::from_bytes(b, "fuzz").is_ok());
}

fn reasoner_files() {
    // Each of the committed three files mutated in turn, the other two valid, read as the
    // page and the CLI read them.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/reasoner");
    let files = ["world_model.bin", "value.bin", "kde.bin"].map(|f| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}")));
    for (k, kind) in ["world", "value", "kde"].iter().enumerate() {
        fuzz(&format!("reasoner-{kind}"), &[files[k].clone()], Seal::Trailing, &|b| {
            let mut parts = [files[0].as_slice(), files[1].as_slice(), files[2].as_slice()];
            parts[k] = b;
            vla_lab::reasoner::Parts::from_bytes(parts[0], parts[1], parts[2], ["w", "v", "k"]).is_ok()
        });
    }
}

/// A two-episode dataset written by the recorder (short: the goal suite's button task).
fn small_dataset() -> PathBuf {
    use vla_lab::dataset::EpisodeJob;
    let d = std::env::temp_dir().join(format!("vla-lab-fuzz-data-{}", std::process::id()));
    if !d.join("dataset.json").exists() {
        let jobs = [0u64, 1].map(|seed| EpisodeJob { suite: vla_lab::tasks::Suite::Goal, task: 1, init: 50 + seed as usize, mode: vla_lab::expert::Mode::Nominal, seed, noise: vla_lab::dataset::DEFAULT_NOISE });
        vla_lab::dataset::write(&d, &jobs, 2, "fuzz", &|_| {}).unwrap();
    }
    d
}

fn dataset_files() {
    let d = small_dataset();
    let ds = vla_lab::dataset::Dataset::open(&d).unwrap();
    let episodes: Vec<Vec<u8>> = ds.meta.episodes.iter().map(|e| std::fs::read(d.join("episodes").join(&e.file)).unwrap()).collect();
    fuzz("episode", &episodes, Seal::Episode, &|b| vla_lab::dataset::Episode::from_bytes(b, "fuzz").is_ok());
    // dataset.json: parsed as `Dataset::open` does, in a directory of its own.
    let json = std::fs::read(d.join("dataset.json")).unwrap();
    let dir = std::env::temp_dir().join(format!("vla-lab-fuzz-json-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("episodes")).unwrap();
    for e in &ds.meta.episodes {
        std::fs::copy(d.join("episodes").join(&e.file), dir.join("episodes").join(&e.file)).unwrap();
    }
    fuzz("dataset-json", &[json], Seal::None, &|b| {
        std::fs::write(dir.join("dataset.json"), b).unwrap();
        vla_lab::dataset::Dataset::open(&dir).and_then(|ds| vla_lab::dataset::check_held_out(&ds.meta, "fuzz")).is_ok()
    });
    let _ = std::fs::remove_dir_all(&dir);
}

fn report_json() {
    use vla_lab::eval::{self, Report, Settings, report::Shard};
    use vla_lab::tasks::Suite;
    // Two shards of a small expert evaluation and their merge.
    let plan = eval::plan(&[Suite::Goal], Some(&[1, 2]), 2, 0);
    let settings = |shard| Settings {
        policy: "expert".into(),
        privileged: true,
        suites: vec![Suite::Goal],
        episodes_per_task: 2,
        seed: 0,
        perturbation: Default::default(),
        threads: 1,
        version: "fuzz".into(),
        extra: Default::default(),
        shard,
    };
    let shards: Vec<Report> = (0..2)
        .map(|index| {
            let s = Shard { index, count: 2 };
            Report::new(eval::run_all(&s.take(&plan), &|| eval::make_policy("expert"), Default::default(), 1, &|_| {}).unwrap(), settings(Some(s)), 1.0)
        })
        .collect();
    let merged = Report::merge(&shards, &["0".into(), "1".into()]).unwrap();
    let corpus: Vec<Vec<u8>> = shards.iter().chain([&merged]).map(|r| serde_json::to_vec_pretty(r).unwrap()).collect();
    fuzz("report", &corpus, Seal::None, &|b| {
        let Ok(r) = serde_json::from_slice::<Report>(b) else { return false };
        // What `merge` does with loaded reports: check them against each other, then rebuild
        // the tables from their episodes.
        let _ = Report::merge(&[r.clone(), shards[1].clone()], &["a".into(), "b".into()]);
        let _ = r.table();
        true
    });
}
