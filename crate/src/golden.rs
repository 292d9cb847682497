//! The cross-platform golden files under `crate/tests/golden/`: what this build produces, bit for
//! bit, for the native and the wasm tests to compare against (so together they show native and
//! wasm give the same trajectories, images, searches and decisions). Generated here, not in the
//! domain modules they exercise; `vla-lab golden --write` regenerates all four.
//!
//! - `pick_hashes.txt` ([`pick_file`]): scripted pick rollouts, the policy's images (agent and
//!   wrist views), the tasks' initial states and one expert episode per suite;
//! - `reasoner.txt` ([`reasoner_file`]): one search over the committed reasoner files, learned and
//!   oracle world models;
//! - `policy_decisions.txt` ([`decisions_file`]): the committed hybrid's decisions in each CoT mode;
//! - `settings.json` ([`settings_file`]): the settings' defaults, bounds and choices, which the
//!   page's own copies (`web/params.js`, `index.html`'s controls) are tested against in node.

use crate::Result;
use crate::policy::infer::{CotMode, Engine, Inputs};
use crate::reasoner::search::Config;
use crate::reasoner::{Parts, Reasoner, Settings, WorldKind};
use crate::rng::Rng;
use crate::scene::hash::TrajectoryHash;
use crate::scene::scripted::{Scenario, rollout};
use crate::scene::{ACTION_DIM, Scene};
use crate::tasks::{INIT_STATES, Suite, find};

/// The files' paths, relative to the crate's directory.
pub const PICK_PATH: &str = "tests/golden/pick_hashes.txt";
/// See [`PICK_PATH`].
pub const REASONER_PATH: &str = "tests/golden/reasoner.txt";
/// See [`PICK_PATH`].
pub const DECISIONS_PATH: &str = "tests/golden/policy_decisions.txt";
/// See [`PICK_PATH`].
pub const SETTINGS_PATH: &str = "tests/golden/settings.json";

const REGENERATE: &str = "regenerate all four: cargo run -p vla-lab -- golden --write";

/// The (seed, ticks) pairs of the pick rollouts.
pub const PICK_RUNS: [(u64, u32); 3] = [(0, 200), (1, 200), (7, 120)];

/// Expert episodes: (suite, task, initial state), one per suite.
pub const EXPERT_EPISODES: [(Suite, usize, usize); 4] = [(Suite::Spatial, 0, 0), (Suite::Object, 3, 1), (Suite::Goal, 0, 2), (Suite::Long, 7, 3)];

/// The golden line of a golden file's text (its first line that is not a `#` comment).
pub fn line(text: &str) -> &str {
    text.lines().find(|l| !l.starts_with('#')).unwrap_or("")
}

/// The text of `pick_hashes.txt`: after a versioned header, the pick rollout's line for each of
/// [`PICK_RUNS`], a hash of the policy's first image (and the wrist view's, at the start and 20
/// ticks in) for each seed, the initial states' hash, and for each of [`EXPERT_EPISODES`] the
/// expert's outcome and trajectory hash (evaluation seed 0).
pub fn pick_file() -> Result<String> {
    let mut out = format!(
        "# vla-lab golden v3: scripted pick rollouts, policy images (agent and wrist views), the tasks' initial states and expert episodes, bit-exact (no tolerance)\n# {REGENERATE}\n"
    );
    for (seed, ticks) in PICK_RUNS {
        out.push_str(&format!("pick seed={seed} ticks={ticks} {}\n", rollout(Scenario::Pick, seed, ticks)?.line()));
    }
    let fnv = |img: &crate::observe::Image| {
        let mut h = TrajectoryHash::new();
        for chunk in img.rgb.chunks(4) {
            let mut b = [0u8; 4];
            b[..chunk.len()].copy_from_slice(chunk);
            h.add_u32(u32::from_le_bytes(b));
        }
        h.value()
    };
    for (seed, _) in PICK_RUNS {
        let img = crate::observe::Renderer::new(64, 64).render(&Scene::new(seed));
        out.push_str(&format!("image seed={seed} size=64 fnv={:016x}\n", fnv(&img)));
    }
    // The wrist view at the start, and after 20 ticks that lower, tilt and turn the hand (the
    // camera follows the measured TCP; the layouts' objects stay in view, so the seeds differ).
    let size = crate::observe::WRIST_SIZE;
    for (seed, _) in PICK_RUNS {
        let mut scene = Scene::new(seed);
        let mut wrist = crate::observe::Renderer::wrist(size);
        let start = fnv(&wrist.render(&scene));
        for _ in 0..20 {
            scene.step(&[0.1, -0.1, -0.6, 0.1, -0.05, 0.3, 1.0])?;
        }
        out.push_str(&format!("wrist seed={seed} size={size} ticks=0 fnv={start:016x} ticks=20 fnv={:016x}\n", fnv(&wrist.render(&scene))));
    }
    out.push_str(&format!("inits tasks=40 per_task={INIT_STATES} fnv={:016x}\n", crate::tasks::initial_states_hash()?));
    for (suite, task, init) in EXPERT_EPISODES {
        let inst = find(suite, task)?.instance(init)?;
        let mut p = crate::eval::make_policy("expert")?;
        let seed = crate::eval::episode_seed(0, suite, task, init);
        let r = crate::eval::run_episode(&inst, p.as_mut(), crate::scene::Perturbation::default(), seed, &mut |_| {});
        out.push_str(&format!("expert {} task={task} init={init} success={} steps={} hash={}\n", suite.name(), r.success, r.steps, r.hash));
    }
    Ok(out)
}

/// One search with `parts` and the residual search's settings ([`Config::RESIDUAL`]: the KDE,
/// two levels of the world model and the value; the default's policy samples need a policy's
/// distribution, which the page-against-CLI episodes cover), learned and oracle world models, on
/// task 1 of the goal suite (initial state 0, four ticks in) around a fixed proposal:
/// `learned=<tree digest> oracle=<tree digest> action=<hash of the executed chunk>`.
pub fn reasoner_line(parts: &Parts) -> Result<String> {
    let inst = find(Suite::Goal, 1)?.instance(0)?;
    let mut scene = Scene::with_layout(inst.layout.clone());
    for _ in 0..4 {
        scene.step(&[0.3, 0.1, -0.2, 0.0, 0.0, 0.0, -1.0])?;
    }
    let proposal: Vec<f32> = (0..parts.chunk * ACTION_DIM).map(|i| ((i * 37 % 19) as f32 - 9.0) / 10.0).collect();
    let mut out = Vec::new();
    let mut action = TrajectoryHash::new();
    for world in [WorldKind::Learned, WorldKind::Oracle] {
        let mut r = Reasoner::new(parts.clone(), Settings { world, search: Config::RESIDUAL, ..Settings::default() })?;
        r.set_task(inst.suite.task_id(inst.task))?;
        let a = r.decide(&scene, &inst.instruction, &proposal, None, &mut Rng::new(11))?;
        for v in a {
            action.add_bytes(&v.to_le_bytes());
        }
        out.push(format!("{}={:016x}", world.name(), r.tree.digest()));
    }
    out.push(format!("action={:016x}", action.value()));
    Ok(out.join(" "))
}

/// The text of `reasoner.txt`: a header and [`reasoner_line`] over the committed files.
pub fn reasoner_file(parts: &Parts) -> Result<String> {
    Ok(format!("# vla_lab::golden::reasoner_line over assets/reasoner/*.bin ({REGENERATE}); wasm_node checks the same line\n{}\n", reasoner_line(parts)?))
}

/// A digest of `e`'s decisions (CoT ids, action bins, and every probability's bits) in each CoT
/// mode on [`crate::policy::bench::observations`].
pub fn decisions_line(e: &Engine) -> Result<String> {
    let mut h = TrajectoryHash::new();
    for (img, wrist, instr, proprio) in crate::policy::bench::observations()? {
        let ids = e.weights().config.instr_vocab.encode(&instr);
        for mode in [CotMode::Full, CotMode::Mask, CotMode::Random] {
            let d = e.decide(&Inputs { image: &img, wrist: e.wrist_input(&wrist), instr: &ids, proprio }, mode, 0.0, &mut Rng::new(3), &mut |_| {})?;
            for v in d.cot.iter().chain(&d.bins) {
                h.add_bytes(&v.to_le_bytes());
            }
            for p in &d.probs {
                h.add_bytes(&p.to_le_bytes());
            }
        }
    }
    Ok(format!("{}={:016x}", e.decoder().name(), h.value()))
}

/// The text of `policy_decisions.txt`: a header and [`decisions_line`] of the committed hybrid.
pub fn decisions_file(e: &Engine) -> Result<String> {
    Ok(format!("# vla_lab::golden::decisions_line over assets/policy/hybrid ({REGENERATE}); wasm_node checks the same line\n{}\n", decisions_line(e)?))
}

/// The text of `settings.json`: what the CLI and the Lab accept, for the page's copies to be
/// checked against (`tests-node/web.test.mjs`): the reasoner's defaults ([`Settings::default`]),
/// the bounds [`crate::reasoner::search::Config::check`] enforces, every named choice, and the
/// policy's `execute` range (0 for the whole chunk, up to `chunk`, the committed hybrid's) and
/// `ensemble`'s.
pub fn settings_file(chunk: usize) -> String {
    use crate::reasoner::search::{self, Expansion, Gripper, KdeScope};
    use crate::reasoner::Judge;
    let d = Settings::default();
    let s = &d.search;
    let names = |v: &[&str]| v.iter().map(|n| serde_json::Value::from(*n)).collect::<Vec<_>>();
    let json = serde_json::json!({
        "comment": format!("vla_lab::golden::settings_file ({REGENERATE}); the page's copies are tested against it"),
        "reasoner": {
            "defaults": {
                "alpha": s.alpha.to_string().parse::<f64>().expect("a number"), "depth": s.depth, "k": s.k, "n": s.n, "every": s.every,
                "world": d.world.name(), "expansion": s.expansion.name(), "scope": s.scope.name(),
                "gripper": s.gripper.name(), "gate": s.gate_name(), "sims": s.sims_name(), "value": d.value_name(),
            },
            "limits": { "alpha": [0.0, 1.0], "depth": search::DEPTH, "k": search::K, "n": search::N, "every": search::EVERY, "sims": [1, search::MAX_SIMS] },
            "choices": {
                "world": names(&WorldKind::ALL.map(WorldKind::name)),
                "expansion": names(&Expansion::ALL.map(Expansion::name)),
                "scope": names(&KdeScope::ALL.map(KdeScope::name)),
                "gripper": names(&Gripper::ALL.map(Gripper::name)),
                "value": names(&Judge::names()),
            },
        },
        "policy": {
            "decoders": names(&crate::policy::layout::Decoder::ALL.map(crate::policy::layout::Decoder::name)),
            "cot": names(&CotMode::ALL.map(CotMode::name)),
            "execute": [0, chunk],
            "ensemble": [0.0, crate::eval::policy::MAX_ENSEMBLE],
        },
        "tasks": { "suites": names(&Suite::ALL.map(Suite::name)), "tasks_per_suite": crate::tasks::TASKS_PER_SUITE, "init_states": INIT_STATES },
    });
    serde_json::to_string_pretty(&json).expect("plain JSON") + "\n"
}

/// Writes all four files under `crate_dir` (the crate's directory) from the committed weights
/// and reasoner files; returns the paths written.
#[cfg(not(target_arch = "wasm32"))]
pub fn write_all(crate_dir: &std::path::Path) -> Result<Vec<std::path::PathBuf>> {
    let engine = Engine::new(crate::policy::vla::load_weights(crate::policy::layout::Decoder::Hybrid, None)?);
    let parts = Parts::load(None, None, None)?;
    let settings = settings_file(engine.weights().config.arch.chunk);
    let files = [(PICK_PATH, pick_file()?), (REASONER_PATH, reasoner_file(&parts)?), (DECISIONS_PATH, decisions_file(&engine)?), (SETTINGS_PATH, settings)];
    files
        .into_iter()
        .map(|(rel, text)| {
            let path = crate_dir.join(rel);
            std::fs::write(&path, text).map_err(|e| crate::Error::Data { file: path.display().to_string(), reason: format!("cannot write: {e}") })?;
            Ok(path)
        })
        .collect()
}
