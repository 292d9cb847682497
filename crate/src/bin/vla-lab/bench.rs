//! `vla-lab bench ...`: benchmarks that print figures (never timed tests: the machines are
//! shared). Each one's last line is the interface other work reads.

use crate::args::{PolicyArgs, SearchArgs, at_least_one};
use vla_lab::{Error, Result};

#[derive(Debug, clap::Subcommand)]
pub enum Bench {
    /// milliseconds per control tick of the default scene; last line `ms_per_tick=<x> ticks_per_s=<y>`
    Physics {
        #[arg(long, value_name = "N", default_value_t = 2000)]
        ticks: u64,
    },
    /// the world of the scripted pick at several ticks, written as rapier.js snapshots for the
    /// benchmark against the official rapier.js build (`node tests-node/bench-physics-peer.mjs
    /// DIR`), with each state's body positions after `--ticks` held ticks natively
    PhysicsPeer {
        /// the output directory (`world_<tick>.bin` and `peer.json`)
        #[arg(long, value_name = "DIR")]
        out: std::path::PathBuf,
        #[arg(long, value_name = "S", default_value_t = 0)]
        seed: u64,
        /// the pick's ticks the states are taken at, comma-separated
        #[arg(long, value_name = "T,U", value_delimiter = ',', default_value = "0,40,80,120,160,200")]
        at: Vec<u64>,
        /// held ticks stepped from each state
        #[arg(long, value_name = "N", default_value_t = 40)]
        ticks: u64,
    },
    /// expert episodes per second natively (the cost later policies are stated against)
    Expert {
        #[arg(long, value_name = "N", default_value_t = 40)]
        episodes: usize,
    },
    /// latency of one decision: hybrid Mask/Full CoT, AR, AR-CoT (committed weights unless
    /// named); last line `mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>`
    Decode {
        #[arg(long, value_name = "N", default_value_t = 20)]
        decisions: usize,
        /// the hybrid's weights file (default: the committed one)
        #[arg(long, value_name = "FILE")]
        hybrid: Option<String>,
        /// the AR decoder's weights file (default: the committed one)
        #[arg(long, value_name = "FILE")]
        ar: Option<String>,
        /// the AR-CoT decoder's weights file (default: the committed one)
        #[arg(long = "ar-cot", value_name = "FILE")]
        ar_cot: Option<String>,
    },
    /// reasoner decision latency vs the policy's, batched vs one-at-a-time leaf evaluation,
    /// simulations per second; last line `reasoner_over_policy=<r> batched_speedup=<s> sims_per_s=<n>`
    Reasoner {
        #[arg(long, value_name = "N", default_value_t = 20)]
        decisions: usize,
        #[command(flatten)]
        search: SearchArgs,
    },
    /// how a value file ranks the policy-samples search's root children (the proposal and K draws
    /// of the policy, each simulated by the oracle world) against the oracle value, over the
    /// first STATES held-out states of every task; last line `pair_agreement=<a> best_found=<b>
    /// regret_over_random=<r>`
    Value {
        /// the value's file (default assets/reasoner/value.bin)
        #[arg(long, value_name = "FILE")]
        value_weights: Option<String>,
        /// the value head: image or token
        #[arg(long, value_name = "H", default_value = "image")]
        head: String,
        /// held-out initial states per task, from state 0
        #[arg(long, value_name = "N", default_value_t = 2)]
        states: usize,
        /// samples of the policy per search
        #[arg(long, value_name = "K", default_value_t = 4)]
        k: usize,
        #[arg(long, value_name = "S", default_value_t = 0)]
        seed: u64,
    },
    /// training samples per second of the default preset (committed model's shapes) and the same
    /// backend's 1024³ f32 matmul; last line `samples_per_s=<x> fraction_of_matmul_peak=<f>`
    Train {
        #[arg(long, value_name = "N", default_value_t = 20)]
        steps: usize,
        /// hybrid, ar or ar-cot
        #[arg(long, value_name = "D", default_value = "hybrid")]
        decoder: String,
        /// samples per step (default: the default preset's)
        #[arg(long, value_name = "B")]
        batch: Option<usize>,
        /// cpu (burn's flex backend, default) or wgpu (burn's wgpu backend); the matmul runs on
        /// the same one
        #[arg(long, value_name = "B", default_value = "cpu")]
        backend: String,
    },
    /// many episodes in one process on one policy stack (as the page's worker runs them): per
    /// tenth episodes/s, ticks/s and resident memory; last line `rss_growth=<g> slowdown=<s>
    /// episodes=<n> recorded=<k>`
    Soak {
        #[arg(long, value_name = "N", default_value_t = 10_000)]
        episodes: usize,
        #[command(flatten)]
        policy: PolicyArgs,
    },
}

pub fn run(b: &Bench) -> Result<()> {
    match b {
        Bench::Physics { ticks } => physics(*ticks),
        Bench::PhysicsPeer { out, seed, at, ticks } => physics_peer(out, *seed, at, *ticks),
        Bench::Expert { episodes } => expert(*episodes),
        Bench::Decode { decisions, hybrid, ar, ar_cot } => decode(*decisions, [hybrid.as_deref(), ar.as_deref(), ar_cot.as_deref()]),
        Bench::Reasoner { decisions, search } => reasoner(*decisions, search),
        Bench::Value { value_weights, head, states, k, seed } => value(value_weights.as_deref(), head, *states, *k, *seed),
        Bench::Train { steps, decoder, batch, backend } => train(*steps, decoder, *batch, backend),
        Bench::Soak { episodes, policy } => soak(*episodes, policy),
    }
}

fn physics(ticks: u64) -> Result<()> {
    if ticks == 0 {
        return Err(Error::invalid("--ticks", 0, "must be at least 1"));
    }
    let b = vla_lab::bench::physics(ticks)?;
    println!("bench physics: {} ticks, {} sub-steps each, enhanced-determinism={}", b.ticks, vla_lab::scene::SUBSTEPS, b.enhanced_determinism);
    println!("real-time factor: {:.1}x", b.ticks_per_s / f64::from(vla_lab::scene::CONTROL_HZ));
    println!("{}", b.line());
    Ok(())
}

fn physics_peer(out: &std::path::Path, seed: u64, at: &[u64], ticks: u64) -> Result<()> {
    let ticks = at_least_one("--ticks", ticks as usize)? as u64;
    if at.is_empty() || at.windows(2).any(|w| w[0] >= w[1]) {
        return Err(Error::invalid("--at", format!("{at:?}"), "expected increasing ticks, comma-separated"));
    }
    let io = |e: std::io::Error| Error::Data { file: out.display().to_string(), reason: e.to_string() };
    std::fs::create_dir_all(out).map_err(io)?;
    let mut states = Vec::new();
    for &t in at {
        let mut scene = vla_lab::bench::pick_state(seed, t)?;
        let file = format!("world_{t}.bin");
        std::fs::write(out.join(&file), scene.rapier_js_snapshot()?).map_err(io)?;
        let (ms, positions) = vla_lab::bench::held(&mut scene, ticks)?;
        println!("tick {t}: {} bodies, {ms:.4} ms per held tick natively", positions.len());
        states.push(serde_json::json!({"at": t, "file": file, "ms_per_tick": ms, "positions": positions}));
    }
    let peer = serde_json::json!({"seed": seed, "ticks": ticks, "substeps": vla_lab::scene::SUBSTEPS, "enhanced_determinism": cfg!(feature = "determinism"), "states": states});
    let path = out.join("peer.json");
    std::fs::write(&path, serde_json::to_string_pretty(&peer).map_err(|e| Error::invalid("peer.json", "", e.to_string()))?).map_err(io)?;
    println!("wrote {} states to {}", at.len(), out.display());
    Ok(())
}

fn expert(n: usize) -> Result<()> {
    use vla_lab::eval;
    let n = at_least_one("--episodes", n)?;
    // One episode per task in turn (initial states 0, 1, ...), on one thread: the cost of one
    // decision stream, comparable with a learned policy's.
    let all = eval::plan(&vla_lab::tasks::Suite::ALL, None, vla_lab::tasks::INIT_STATES, 0);
    let per_task: Vec<Vec<eval::EpisodeSpec>> = (0..40).map(|t| all.iter().filter(|e| e.suite as usize * 10 + e.task == t).copied().collect()).collect();
    let plan: Vec<eval::EpisodeSpec> = (0..n).map(|i| per_task[i % 40][(i / 40) % vla_lab::tasks::INIT_STATES]).collect();
    let t0 = std::time::Instant::now();
    let results = eval::run_all(&plan, &|| eval::make_policy("expert"), Default::default(), 1, &|_| {})?;
    let s = t0.elapsed().as_secs_f64();
    let ticks: u64 = results.iter().map(|r| u64::from(r.steps)).sum();
    let ok = results.iter().filter(|r| r.success).count();
    println!("bench expert: {n} episodes on one thread, {ticks} ticks, {ok} successes");
    println!("episodes_per_s={:.3} ticks_per_s={:.0} ms_per_episode={:.1}", n as f64 / s, ticks as f64 / s, 1000.0 * s / n as f64);
    Ok(())
}

/// `files`: the hybrid's, AR's and AR-CoT's weights (`None`: the committed ones); a file holding
/// another decoder is refused by name.
fn decode(n: usize, [hybrid, ar, ar_cot]: [Option<&str>; 3]) -> Result<()> {
    use vla_lab::policy::{infer::Engine, layout::Decoder, vla};
    let n = at_least_one("--decisions", n)?;
    let load = |d: Decoder, file: Option<&str>| vla::load_weights(d, file).map(Engine::new);
    let (h, ar, ar_cot) = (load(Decoder::Hybrid, hybrid)?, load(Decoder::Ar, ar)?, load(Decoder::ArCot, ar_cot)?);
    for line in vla_lab::policy::bench::run(&h, &ar, &ar_cot, n, "native")? {
        println!("{line}");
    }
    Ok(())
}

fn reasoner(n: usize, search: &SearchArgs) -> Result<()> {
    use vla_lab::policy::{infer::Engine, layout::Decoder, vla};
    let n = at_least_one("--decisions", n)?;
    let config = search.config()?;
    let policy = Engine::new(vla::load_weights(Decoder::Hybrid, None)?);
    let parts = vla_lab::reasoner::Parts::load(None, None, None)?;
    for line in vla_lab::reasoner::bench::run(&policy, &parts, n, "native", config)? {
        println!("{line}");
    }
    Ok(())
}

fn value(file: Option<&str>, head: &str, states: usize, k: usize, seed: u64) -> Result<()> {
    use vla_lab::policy::{infer::Engine, layout::Decoder, vla};
    let states = at_least_one("--states", states)?;
    if states > vla_lab::tasks::INIT_STATES {
        return Err(Error::invalid("--states", states, format!("expected 1 to {} (the held-out initial states)", vla_lab::tasks::INIT_STATES)));
    }
    let head = vla_lab::reasoner::value::ValueHead::parse(head)?;
    let policy = Engine::new(vla::load_weights(Decoder::Hybrid, None)?);
    let parts = vla_lab::reasoner::Parts::load(None, file, None)?;
    let episodes: Vec<_> = vla_lab::tasks::Suite::ALL.iter().flat_map(|&s| (0..vla_lab::tasks::TASKS_PER_SUITE).flat_map(move |t| (0..states).map(move |i| (s, t, i)))).collect();
    let t0 = std::time::Instant::now();
    let r = vla_lab::reasoner::bench::ranking(&policy, &parts, &episodes, head, k, seed)?;
    println!("bench value ({}, {} head): the policy-samples search, k {k}, oracle world; {} episodes (states 0–{} of every task), {:.0} s", file.unwrap_or("assets/reasoner/value.bin"), head.name(), episodes.len(), states - 1, t0.elapsed().as_secs_f64());
    for line in r.lines() {
        println!("{line}");
    }
    Ok(())
}

/// The training loop's speed against the machine's matmul peak, on the committed model's shapes.
fn train(steps: usize, decoder: &str, batch: Option<usize>, backend: &str) -> Result<()> {
    use vla_lab::policy::{layout::Decoder, train, vla};
    let steps = at_least_one("--steps", steps)?;
    let decoder = Decoder::parse(decoder).ok_or_else(|| Error::invalid("--decoder", decoder, "expected hybrid, ar or ar-cot"))?;
    let config = vla::load_weights(decoder, None)?.config;
    let mut preset = train::Preset::named("default")?;
    preset.batch = at_least_one("--batch", batch.unwrap_or(preset.batch))?;
    let backend = crate::args::backend(backend)?;
    for line in train::bench(&config, &preset, steps, backend)? {
        println!("{line}");
    }
    Ok(())
}

/// Resident memory of this process, bytes (Linux `/proc/self/statm`; 0 where it cannot be read).
fn rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/statm").ok().and_then(|s| s.split_whitespace().nth(1).and_then(|p| p.parse::<u64>().ok())).map_or(0, |pages| pages * 4096)
}

/// Many episodes in one process on one policy stack (as the page's worker runs them), the plan
/// cycling through every task and initial state (then the next evaluation seed). Per tenth:
/// episodes/s, control ticks/s and resident memory. The last line's `rss_growth` is the RSS's
/// growth from the end of the first tenth (the warm-up) to the end; `slowdown` the last tenth's
/// ticks/s over the second tenth's (ticks, since the tenths hold different tasks, whose episodes
/// differ in length). A bench, not a test.
fn soak(n: usize, policy: &PolicyArgs) -> Result<()> {
    use vla_lab::eval;
    if n < 10 {
        return Err(Error::invalid("--episodes", n, "must be at least 10 (the report is per tenth)"));
    }
    let choice = policy.choice(Some("hybrid"))?;
    let per_seed = eval::plan(&vla_lab::tasks::Suite::ALL, None, vla_lab::tasks::INIT_STATES, 0).len();
    let mut plan = Vec::with_capacity(n);
    for seed in 0.. {
        if plan.len() >= n {
            break;
        }
        plan.extend(eval::plan(&vla_lab::tasks::Suite::ALL, None, vla_lab::tasks::INIT_STATES, seed).into_iter().take(n - plan.len()));
    }
    // One policy stack stepped through the plan: the page worker's loop (`run::Stepper`).
    let run = vla_lab::run::Run { choice, execute: None, ensemble: None, suites: vla_lab::tasks::Suite::ALL.to_vec(), plan, k: vla_lab::tasks::INIT_STATES, seed: 0, threads: 1, perturbation: Default::default(), shard: None };
    let mut stepper = vla_lab::run::Stepper::new(run, None)?;
    println!("bench soak: {n} episodes of `{}` in one process on one thread ({per_seed} per evaluation seed)", stepper.report().settings.policy);
    println!("{:>5} {:>9} {:>11} {:>9} {:>8} {:>9}", "tenth", "episodes", "episodes/s", "ticks/s", "rss_MB", "successes");
    let tenth = n / 10;
    let (mut rates, mut rss, mut recorded, mut ok, mut ticks) = (Vec::new(), Vec::new(), 0usize, 0usize, 0u64);
    let mut t0 = std::time::Instant::now();
    for i in 0..n {
        let spec = *stepper.next_spec().expect("n episodes planned");
        let r = stepper.step().expect("n episodes planned");
        recorded += usize::from(r.suite == spec.suite && r.task == spec.task && r.init == spec.init && !r.hash.is_empty());
        ok += usize::from(r.success);
        ticks += u64::from(r.steps);
        if (i + 1) % tenth == 0 && rates.len() < 10 {
            let s = t0.elapsed().as_secs_f64();
            rates.push(ticks as f64 / s);
            rss.push(rss_bytes());
            println!("{:>5} {:>9} {:>11.2} {:>9.0} {:>8.1} {:>9}", rates.len(), i + 1, tenth as f64 / s, rates[rates.len() - 1], rss[rss.len() - 1] as f64 / 1e6, ok);
            t0 = std::time::Instant::now();
            ticks = 0;
        }
    }
    let growth = if rss[0] > 0 { (rss[9] as f64 - rss[0] as f64) / rss[0] as f64 } else { f64::NAN };
    println!("rss_growth={growth:.4} slowdown={:.3} episodes={n} recorded={recorded}", rates[9] / rates[1]);
    Ok(())
}
