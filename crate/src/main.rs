//! The native command line: `vla-lab <command> [flags]`. Bad flags print a message naming the flag
//! and exit with status 2; nothing panics on user input.

use std::process::ExitCode;
use vla_lab::scene::scripted::{self, Scenario};
use vla_lab::{Error, Result};

const USAGE: &str = "\
usage:
  vla-lab scene --scenario pick [--seed S] [--ticks N] [--hash]
      run a scripted scenario; with --hash the last line is `hash=<hex> lifted=<true|false>`
  vla-lab golden [--out FILE]
      the cross-platform golden file (pick hashes, image hashes) the native and wasm tests check
  vla-lab bench physics [--ticks N]
      milliseconds per control tick of the default scene; last line `ms_per_tick=<x> ticks_per_s=<y>`
  vla-lab bench expert [--episodes N]
      expert episodes per second natively (the cost later policies are stated against)
  vla-lab episode --policy P [--cot C] [--weights FILE] [--execute M] [--action-decode argmax|mean] --suite S --task I --init J [--seed S] [--trace]
      one episode; the last line is `success=<bool> steps=<n> hash=<hex>`; --trace prints every tick
  vla-lab demos [--suite all] [--per-task 50] [--failures-per-task 6] [--noise 0.03] --out DIR [--seed S] [--threads N]
      write the demonstration dataset (expert episodes with both views, CoT, clean labels; failure
      rollouts) on the demonstration initial states, never the evaluation's; --noise is the σ
      added to the executed actions (DART)
  vla-lab data check DIR
      validate a dataset (every file, checksum and CoT schema) and print its counts
  vla-lab data probe --data DIR [--policy hybrid] [--weights FILE] [--episodes 40] [--stride 4]
      a trained decoder open loop on the dataset's frames: per phase (subtask verb), how often its
      first action has the clean label's sign, its mean error, the gripper's agreement
  vla-lab tasks [--json]
      the suites, tasks, instructions and step limits
  vla-lab train sft --data DIR --out DIR [--decoder hybrid|ar|ar-cot] [--preset tiny|default|long|film|aux|aux-long|wide] [--init WEIGHTS]
                    [--seed S] [--threads N] [--checkpoint-every STEPS]
      supervised fine-tuning on a demonstration dataset; writes DIR/weights.bin, DIR/config.json,
      DIR/train_log.csv and a checkpoint each epoch and every STEPS steps within one (default 500;
      0: per epoch only); a rerun of the same command resumes, mid-epoch too
  vla-lab train grpo --init WEIGHTS --out DIR [--preset tiny|default] [--suite S] [--task I,J] [--seed S] [--threads N]
                     [--updates U] [--groups K] [--group G] [--cot-temp T] [--action-temp T] [--beta B] [--lr LR]
                     [--decisions D] [--minibatch M] [--ppo-epochs E] [--clip-low E] [--clip-high E] [--alpha-s A] [--alpha-f A]
                     [--filter reward|success] [--pool-low 0.1] [--pool-high 0.9]
      DeepThinkVLA's RL stage: GRPO rollouts in the simulator from demonstration initial states,
      reward success + format, group-standardised advantages, clipped token-level surrogate; writes
      DIR/weights.bin, DIR/config.json, DIR/train_log.csv, DIR/grpo_log.jsonl and a checkpoint each
      update (a rerun resumes)
  vla-lab train world-model --data DIR [--out assets/reasoner] [--preset tiny|default] [--seed S] [--threads N]
      the reasoner's learned world model (all episodes, failure rollouts included) and its KDE
      action prior; writes DIR/world_model.bin and DIR/kde.bin
  vla-lab train value --data DIR [--out assets/reasoner] [--encoder FILE] [--preset tiny|default] [--seed S]
               [--value-labels progress|return|outcome]
      the reasoner's value (image head and token head) over the hybrid policy's frozen patch
      encoder, on linear progress (successes), Monte-Carlo returns or the outcome (successes and
      failures);
      writes DIR/value.bin
  vla-lab train kde --data DIR [--out assets/reasoner] [--per-task P] [--seed S] [--threads N]
      the reasoner's KDE action prior from the nominal demonstrations' clean labels, P chunks per
      task (default 51) with each point's task id (for --kde-scope task); writes DIR/kde.bin
  vla-lab bench reasoner [--decisions N]
      reasoner decision latency vs the policy's, batched vs one-at-a-time leaf evaluation,
      simulations per second; last line `reasoner_over_policy=<r> batched_speedup=<s> sims_per_s=<n>`
  vla-lab sweep alpha --values 1.0,0.8,0.6,0.4,0.2 [eval and reasoner flags] [--json OUT]
      the policy alone and the reasoner at each α on the same episodes (Fig. 5): a table per suite
  vla-lab sweep ablation [eval and reasoner flags] [--json OUT]
      the policy alone, the reasoner, and the reasoner with the other expansion (the paper's KDE
      at bandwidth 1; noise when the base is KDE), the token value head, the oracle world model
      (Fig. 6) on the same episodes
  vla-lab bench soak [--episodes 10000] [--policy hybrid] [--cot full] [--weights W]
  vla-lab bench train [--steps N] [--decoder hybrid|ar|ar-cot] [--batch B]
      training samples per second of the default preset (committed model's shapes) and the same
      backend's 1024³ f32 matmul; last line `samples_per_s=<x> fraction_of_matmul_peak=<f>`
  vla-lab bench decode [--decisions N]
      latency of one decision: hybrid Mask/Full CoT, AR, AR-CoT (committed weights); last line
      `mask_cot_over_ar=<r> full_cot_over_ar_cot=<r>`
  vla-lab eval --policy expert|random|noop|hybrid|ar|ar-cot [--cot full|mask|random] [--weights FILE] [--execute M] [--action-decode argmax|mean]
               [--suite spatial|object|goal|long|all] [--task I,J]
               [--episodes-per-task K] [--seed S] [--threads N] [--json OUT] [--initial-states evaluation|demonstration]
               [--video DIR [--video-episodes N]]
               [--joint-limit-scale F] [--mass-scale F] [--friction-scale F] [--action-noise F] [--camera-shift M]
               [--reasoner on|off] [--alpha A] [--depth D] [--k K] [--n N] [--every M] [--c C]
               [--world-model learned|oracle] [--expansion kde|residual|noise] [--kde-scope task|all] [--value image|token|oracle]
               [--bandwidth B] [--gripper vote|policy] [--gate off|inf|D]
               [--world-weights FILE] [--value-weights FILE] [--kde FILE] [--shard I/N]
      run episodes on the fixed (held-out) initial states, or with --initial-states demonstration on
      the first demonstration states (training fit); prints the per-task table, writes the JSON report;
      --reasoner on wraps a trained decoder in VLA-Reasoner's search (defaults: α 0.6, depth 2,
      k 4, N 64, every 8 ticks, c 1/√2, learned world model, residual expansion ×0.3 of the task's
      KDE bandwidth, image value, no gate);
      --shard I/N runs only shard I of N (counted from 0) of the episode list, for sharded runs
  vla-lab merge REPORT... [--json OUT]
      join the reports of every shard of one evaluation into the report the unsharded run writes
      (refuses shards of other settings, a shard twice or a missing one); prints its table";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ Error::InvalidArgument { .. }) => {
            eprintln!("vla-lab: {e}\n\n{USAGE}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("vla-lab: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(args: &[String]) -> Result<()> {
    let (cmd, rest) = args.split_first().ok_or_else(|| Error::invalid("command", "", "missing"))?;
    match cmd.as_str() {
        "scene" => scene(&Flags::parse(rest, &["--scenario", "--seed", "--ticks"], &["--hash"])?),
        "bench" => {
            let (what, rest) = rest.split_first().ok_or_else(|| Error::invalid("bench target", "", "missing; expected: physics, expert, decode, reasoner, train, soak"))?;
            match what.as_str() {
                "physics" => bench_physics(&Flags::parse(rest, &["--ticks"], &[])?),
                "expert" => bench_expert(&Flags::parse(rest, &["--episodes"], &[])?),
                "decode" => bench_decode(&Flags::parse(rest, &["--decisions"], &[])?),
                "reasoner" => bench_reasoner(&Flags::parse(rest, &["--decisions", "--expansion", "--kde-scope", "--bandwidth", "--n"], &[])?),
                "train" => bench_train(&Flags::parse(rest, &["--steps", "--decoder", "--batch"], &[])?),
                "soak" => bench_soak(&Flags::parse(rest, &["--episodes", "--policy", "--cot", "--weights"], &[])?),
                other => Err(Error::invalid("bench target", other, "expected: physics, expert, decode, reasoner, train, soak")),
            }
        }
        "train" => {
            let (what, rest) = rest.split_first().ok_or_else(|| Error::invalid("train stage", "", "missing; expected: sft, grpo, world-model, value, kde"))?;
            match what.as_str() {
                "sft" => train_sft(&Flags::parse(rest, &["--data", "--out", "--decoder", "--preset", "--epochs", "--seed", "--threads", "--init", "--checkpoint-every"], &[])?, args),
                "grpo" => train_grpo(
                    &Flags::parse(
                        rest,
                        &[
                            "--init", "--out", "--preset", "--suite", "--task", "--seed", "--threads", "--updates", "--groups", "--group", "--cot-temp", "--action-temp", "--beta", "--lr", "--decisions",
                            "--minibatch", "--ppo-epochs", "--clip-low", "--clip-high", "--alpha-s", "--alpha-f", "--filter", "--pool-low", "--pool-high",
                        ],
                        &[],
                    )?,
                    args,
                ),
                "world-model" => train_reasoner(&Flags::parse(rest, &["--data", "--out", "--preset", "--seed", "--threads"], &[])?, args, true),
                "value" => train_reasoner(&Flags::parse(rest, &["--data", "--out", "--encoder", "--preset", "--seed", "--threads", "--value-labels"], &[])?, args, false),
                "kde" => train_kde(&Flags::parse(rest, &["--data", "--out", "--per-task", "--seed", "--threads"], &[])?, args),
                other => Err(Error::invalid("train stage", other, "expected: sft, grpo, world-model, value, kde")),
            }
        }
        "tasks" => tasks(&Flags::parse(rest, &[], &["--json"])?),
        "eval" => eval(&Flags::parse(rest, &[EVAL_FLAGS, REASONER_FLAGS].concat(), &[])?),
        "sweep" => {
            let (what, rest) = rest.split_first().ok_or_else(|| Error::invalid("sweep", "", "missing; expected: alpha, ablation"))?;
            let mut allowed = [EVAL_FLAGS, REASONER_FLAGS].concat();
            allowed.retain(|f| !matches!(*f, "--video" | "--video-episodes" | "--reasoner" | "--shard"));
            match what.as_str() {
                "alpha" => {
                    allowed.push("--values");
                    sweep(&Flags::parse(rest, &allowed, &[])?, true)
                }
                "ablation" => sweep(&Flags::parse(rest, &allowed, &[])?, false),
                other => Err(Error::invalid("sweep", other, "expected: alpha, ablation")),
            }
        }
        "merge" => merge(rest),
        "demos" => demos(&Flags::parse(rest, &["--suite", "--per-task", "--failures-per-task", "--noise", "--out", "--seed", "--threads"], &[])?, args),
        "data" => {
            let (what, rest) = rest.split_first().ok_or_else(|| Error::invalid("data command", "", "missing; expected: check DIR"))?;
            match what.as_str() {
                "check" => data_check(rest),
                "probe" => data_probe(&Flags::parse(rest, &["--policy", "--weights", "--data", "--episodes", "--stride"], &[])?),
                "takeover" => data_takeover(
                    &Flags::parse(rest, &["--policy", "--cot", "--weights", "--data", "--out", "--suite", "--per-task", "--max-rollin", "--noise", "--seed", "--threads"], &[])?,
                    args,
                ),
                other => Err(Error::invalid("data command", other, "expected: check DIR, probe --data DIR, or takeover --data DIR --out DIR")),
            }
        }
        "episode" => episode(&Flags::parse(rest, &["--policy", "--cot", "--weights", "--execute", "--action-decode", "--suite", "--task", "--init", "--seed"], &["--trace"])?),
        "golden" => {
            let flags = Flags::parse(rest, &["--out"], &[])?;
            let text = scripted::golden_text()?;
            match flags.value("--out") {
                Some(path) => std::fs::write(path, &text).map_err(|e| Error::invalid("--out", path, format!("cannot write: {e}")))?,
                None => print!("{text}"),
            }
            Ok(())
        }
        "help" | "--help" | "-h" => {
            println!("{USAGE}");
            Ok(())
        }
        other => Err(Error::invalid("command", other, "expected one of: scene, bench, golden, tasks, eval, sweep, episode, demos, data, train, help")),
    }
}

fn scene(flags: &Flags) -> Result<()> {
    let scenario: Scenario = flags.value("--scenario").ok_or_else(|| Error::invalid("--scenario", "", "missing; expected: pick"))?.parse()?;
    let seed = flags.number::<u64>("--seed", 0)?;
    let ticks = flags.number::<u32>("--ticks", scripted::PICK_TICKS)?;
    let r = scripted::rollout(scenario, seed, ticks)?;
    if flags.has("--hash") {
        println!("{}", r.line());
    } else {
        println!("ticks={} lifted={}", r.ticks, r.lifted);
    }
    Ok(())
}

fn bench_physics(flags: &Flags) -> Result<()> {
    let ticks = flags.number::<u64>("--ticks", 2000)?;
    if ticks == 0 {
        return Err(Error::invalid("--ticks", 0, "must be at least 1"));
    }
    let b = vla_lab::bench::physics(ticks)?;
    println!("bench physics: {} ticks, {} sub-steps each, enhanced-determinism={}", b.ticks, vla_lab::scene::SUBSTEPS, b.enhanced_determinism);
    println!("real-time factor: {:.1}x", b.ticks_per_s / f64::from(vla_lab::scene::CONTROL_HZ));
    println!("{}", b.line());
    Ok(())
}

const EVAL_FLAGS: &[&str] = &[
    "--policy",
    "--cot",
    "--weights",
    "--execute",
    "--action-decode",
    "--initial-states",
    "--suite",
    "--task",
    "--episodes-per-task",
    "--seed",
    "--threads",
    "--json",
    "--video",
    "--video-episodes",
    "--joint-limit-scale",
    "--mass-scale",
    "--friction-scale",
    "--action-noise",
    "--camera-shift",
    "--shard",
];

fn tasks(flags: &Flags) -> Result<()> {
    let all = vla_lab::tasks::all_tasks();
    if flags.has("--json") {
        let rows: Vec<serde_json::Value> = all
            .iter()
            .map(|t| serde_json::json!({"suite": t.suite.name(), "task": t.index, "instruction": t.instruction, "max_steps": t.suite.max_steps()}))
            .collect();
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "tasks": rows })).expect("plain JSON values serialise"));
    } else {
        println!("{:<8} {:>4} {:>9}  instruction", "suite", "task", "max_steps");
        for t in &all {
            println!("{:<8} {:>4} {:>9}  {}", t.suite.name(), t.index, t.suite.max_steps(), t.instruction);
        }
        println!("{} tasks, {} fixed initial states each", all.len(), vla_lab::tasks::INIT_STATES);
    }
    Ok(())
}

fn perturbation(flags: &Flags) -> Result<vla_lab::scene::Perturbation> {
    let d = vla_lab::scene::Perturbation::default();
    let p = vla_lab::scene::Perturbation {
        joint_limit_scale: flags.float("--joint-limit-scale", d.joint_limit_scale)?,
        mass_scale: flags.float("--mass-scale", d.mass_scale)?,
        friction_scale: flags.float("--friction-scale", d.friction_scale)?,
        action_noise: flags.float("--action-noise", d.action_noise)?,
        camera_shift: flags.float("--camera-shift", d.camera_shift)?,
    };
    p.check().map_err(|e| e.renamed(as_flag))?;
    Ok(p)
}

fn threads(flags: &Flags) -> Result<usize> {
    let default = std::thread::available_parallelism().map_or(1, |n| n.get());
    let n = flags.number::<usize>("--threads", default)?;
    if n == 0 {
        return Err(Error::invalid("--threads", 0, "must be at least 1"));
    }
    Ok(n)
}

const REASONER_FLAGS: &[&str] = &[
    "--reasoner",
    "--alpha",
    "--depth",
    "--k",
    "--n",
    "--every",
    "--c",
    "--world-model",
    "--expansion",
    "--kde-scope",
    "--gripper",
    "--value",
    "--bandwidth",
    "--gate",
    "--world-weights",
    "--value-weights",
    "--kde",
];

/// A setting's field as the CLI flag that sets it (`camera_shift` → `--camera-shift`).
fn as_flag(what: &str) -> String {
    format!("--{}", what.replace('_', "-"))
}

/// The search's settings from whichever of its flags were given (defaults elsewhere), checked,
/// an out-of-range value named by its flag (`eval`/`sweep` and `bench reasoner` read them alike).
fn search_config(flags: &Flags) -> Result<vla_lab::reasoner::search::Config> {
    use vla_lab::reasoner::search::{Config, Expansion, Gripper, KdeScope};
    let d = Config::default();
    let mut c = Config {
        alpha: flags.float("--alpha", d.alpha)?,
        depth: flags.number("--depth", d.depth)?,
        k: flags.number("--k", d.k)?,
        n: flags.number("--n", d.n)?,
        every: flags.number("--every", d.every)?,
        c: flags.float("--c", d.c)?,
        bandwidth: flags.float("--bandwidth", d.bandwidth)?,
        ..d
    };
    if let Some(v) = flags.value("--gate") {
        c.gate = Config::parse_gate(v).map_err(|_| Error::invalid("--gate", v, "expected off, inf, or a margin ≥ 0"))?;
    }
    if let Some(v) = flags.value("--expansion") {
        c.expansion = Expansion::parse(v)?;
    }
    if let Some(v) = flags.value("--kde-scope") {
        c.scope = KdeScope::parse(v)?;
    }
    if let Some(v) = flags.value("--gripper") {
        c.gripper = Gripper::parse(v)?;
    }
    c.check().map_err(|e| e.renamed(as_flag))?;
    Ok(c)
}

/// The reasoner's settings from the flags (defaults where absent); `None` when `--reasoner` is
/// off (then no other reasoner flag may be given) unless `force`.
fn reasoner_settings(flags: &Flags, force: bool) -> Result<Option<(vla_lab::reasoner::Settings, vla_lab::reasoner::Parts)>> {
    use vla_lab::reasoner::{Parts, Settings, WorldKind, value::ValueHead};
    let on = match flags.value("--reasoner") {
        None => force,
        Some("on") => true,
        Some("off") => false,
        Some(v) => return Err(Error::invalid("--reasoner", v, "expected on or off")),
    };
    if !on {
        if let Some(f) = REASONER_FLAGS.iter().skip(1).find(|f| flags.value(f).is_some()) {
            return Err(Error::invalid(*f, flags.value(f).unwrap_or(""), "needs --reasoner on"));
        }
        return Ok(None);
    }
    let mut s = Settings { search: search_config(flags)?, ..Settings::default() };
    if let Some(v) = flags.value("--world-model") {
        s.world = WorldKind::parse(v)?;
    }
    if let Some(v) = flags.value("--value") {
        if v == "oracle" {
            s.oracle_value = true;
        } else {
            s.value = ValueHead::parse(v).map_err(|_| Error::invalid("--value", v, "expected image, token or oracle"))?;
        }
    }
    let parts = Parts::load(flags.value("--world-weights"), flags.value("--value-weights"), flags.value("--kde"))?;
    Ok(Some((s, parts)))
}

/// `--action-decode argmax|mean` (default argmax).
fn action_decode(flags: &Flags) -> Result<vla_lab::policy::vla::ActionDecode> {
    flags.value("--action-decode").map_or(Ok(vla_lab::policy::vla::ActionDecode::Argmax), vla_lab::policy::vla::ActionDecode::parse)
}

/// `--execute M`: actions executed per decision of a trained decoder, 1 to its chunk length h
/// (default [`vla_lab::policy::vla::DEFAULT_EXECUTE`], capped at h); `None` for the reference
/// policies, which it does not apply to.
fn execute_flag(flags: &Flags, choice: &vla_lab::policy::vla::PolicyChoice) -> Result<Option<usize>> {
    let given = match (choice.engine(), flags.value("--execute")) {
        (_, None) => None,
        // For a reference policy the flag is refused as it is, before it is read as a number.
        (None, Some(v)) => return Err(Error::invalid("--execute", v, "applies to the trained decoders (hybrid, ar, ar-cot), which predict action chunks")),
        (Some(_), Some(_)) => Some(flags.number::<usize>("--execute", 0)?),
    };
    vla_lab::run::Run::execute_for(choice, given)
}

/// The evaluation the flags ask for: the policy, the episodes, the perturbation.
fn eval_run(flags: &Flags) -> Result<vla_lab::run::Run> {
    let policy = flags.value("--policy").ok_or_else(|| Error::invalid("--policy", "", "missing; expected one of: expert, random, noop, hybrid, ar, ar-cot"))?;
    let choice = vla_lab::policy::vla::PolicyChoice::parse(policy, flags.value("--cot"), flags.value("--weights"))?.with_decode(action_decode(flags)?)?;
    let suites = vla_lab::tasks::parse_suites(flags.value("--suite").unwrap_or("all"))?;
    let task_filter = task_filter(flags)?;
    let k = flags.number::<usize>("--episodes-per-task", vla_lab::tasks::INIT_STATES)?;
    if k == 0 || k > vla_lab::tasks::INIT_STATES {
        return Err(Error::invalid("--episodes-per-task", k, format!("expected 1–{}", vla_lab::tasks::INIT_STATES)));
    }
    let seed = flags.number::<u64>("--seed", 0)?;
    let threads = threads(flags)?;
    let perturbation = perturbation(flags)?;
    let mut plan = vla_lab::eval::plan(&suites, task_filter.as_deref(), k, seed);
    let on_demos = match flags.value("--initial-states").unwrap_or("evaluation") {
        "evaluation" => false,
        "demonstration" => true,
        other => return Err(Error::invalid("--initial-states", other, "expected evaluation (the 50 held-out states, the default) or demonstration (the states the default dataset records)")),
    };
    if on_demos {
        plan = vla_lab::eval::on_demonstration_states(&plan, seed);
    }
    let execute = execute_flag(flags, &choice)?;
    let shard = flags.value("--shard").map(vla_lab::eval::report::Shard::parse).transpose()?;
    if let Some(s) = shard {
        plan = s.take_checked(&plan, "--shard")?;
    }
    Ok(vla_lab::run::Run { choice, execute, suites, plan, k, seed, threads, perturbation, shard })
}

/// Runs `run` on its threads with a progress bar labelled `label`; episodes that stopped early
/// are listed on stderr.
fn run_eval(run: &vla_lab::run::Run, reasoner: Option<&vla_lab::run::ReasonerStack>, label: &'static str) -> Result<vla_lab::eval::Report> {
    use vla_lab::eval;
    let probe = run.make(reasoner)?;
    let bar = Progress::new(label, run.plan.len());
    let t0 = std::time::Instant::now();
    let results = eval::run_all(&run.plan, &|| run.make(reasoner), run.perturbation, run.threads, &|n| bar.set(n))?;
    bar.finish();
    let report = eval::Report::new(results, run.settings(probe.as_ref(), reasoner.map(|(s, _)| s)), t0.elapsed().as_secs_f64());
    for e in report.per_episode.iter().filter(|e| e.error.is_some()) {
        eprintln!("episode {} task {} init {}: {}", e.suite.name(), e.task, e.init, e.error.as_deref().unwrap_or(""));
    }
    Ok(report)
}

fn eval(flags: &Flags) -> Result<()> {
    let plan = eval_run(flags)?;
    let reasoner = reasoner_settings(flags, false)?;
    plan.make(reasoner.as_ref())?;
    // Check the output paths before spending minutes on episodes.
    if let Some(out) = flags.value("--json") {
        check_writable(out, "--json")?;
    }
    let video_episodes = flags.number::<usize>("--video-episodes", 1)?;
    if flags.value("--video-episodes").is_some() && flags.value("--video").is_none() {
        return Err(Error::invalid("--video-episodes", video_episodes, "needs --video DIR"));
    }
    if video_episodes == 0 {
        return Err(Error::invalid("--video-episodes", 0, "must be at least 1"));
    }
    let report = run_eval(&plan, reasoner.as_ref(), "eval")?;
    if let Some(dir) = flags.value("--video") {
        let n = vla_lab::video::write_report_videos(&report, &|| plan.make(reasoner.as_ref()), plan.perturbation, video_episodes, std::path::Path::new(dir))?;
        eprintln!("video: {n} episodes as PNG frames under {dir}");
    }
    print!("{}", report.table());
    if let Some(out) = flags.value("--json") {
        let text = serde_json::to_string_pretty(&report).expect("the report serialises");
        std::fs::write(out, text).map_err(|e| Error::invalid("--json", out, format!("cannot write: {e}")))?;
        println!("report: {out}");
    }
    Ok(())
}

/// `vla-lab merge REPORT... [--json OUT]`: the shards' reports joined into the whole run's.
fn merge(rest: &[String]) -> Result<()> {
    let (mut files, mut out) = (Vec::new(), None);
    let mut it = rest.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--json" => out = Some(it.next().ok_or_else(|| Error::invalid("--json", "", "needs a value"))?.clone()),
            f if f.starts_with("--") => return Err(Error::invalid("flag", f, "not known here; expected: --json")),
            f => files.push(f.to_string()),
        }
    }
    if files.is_empty() {
        return Err(Error::invalid("merge", "", "expected one report per shard: vla-lab merge REPORT... [--json OUT]"));
    }
    if let Some(o) = &out {
        check_writable(o, "--json")?;
    }
    let reports = files
        .iter()
        .map(|f| {
            let text = std::fs::read_to_string(f).map_err(|e| Error::Data { file: f.clone(), reason: format!("cannot read: {e}") })?;
            serde_json::from_str::<vla_lab::eval::Report>(&text).map_err(|e| Error::Data { file: f.clone(), reason: format!("not an evaluation report: {e}") })
        })
        .collect::<Result<Vec<_>>>()?;
    let report = vla_lab::eval::Report::merge(&reports, &files)?;
    print!("{}", report.table());
    if let Some(o) = out {
        let text = serde_json::to_string_pretty(&report).expect("the report serialises");
        std::fs::write(&o, text).map_err(|e| Error::invalid("--json", &o, format!("cannot write: {e}")))?;
        println!("report: {o}");
    }
    Ok(())
}

/// `vla-lab sweep alpha|ablation`: the policy alone and reasoner variants on the same episodes
/// (same initial states, same episode seeds), so the differences are paired.
fn sweep(flags: &Flags, alpha: bool) -> Result<()> {
    use vla_lab::eval::report::{paired_diff95, wilson95};
    use vla_lab::reasoner::{WorldKind, search::Expansion, value::ValueHead};
    let plan = eval_run(flags)?;
    let (base, parts) = reasoner_settings(flags, true)?.expect("forced on");
    plan.make(Some(&(base, parts.clone())))?;
    if let Some(out) = flags.value("--json") {
        check_writable(out, "--json")?;
    }
    let mut variants: Vec<(String, vla_lab::reasoner::Settings)> = Vec::new();
    if alpha {
        if flags.value("--alpha").is_some() {
            return Err(Error::invalid("--alpha", flags.value("--alpha").unwrap_or(""), "sweep alpha takes --values instead"));
        }
        let values = flags.value("--values").unwrap_or("1.0,0.8,0.6,0.4,0.2");
        for v in values.split(',') {
            let a = v.trim().parse::<f32>().ok().filter(|a| (0.0..=1.0).contains(a)).ok_or_else(|| Error::invalid("--values", values, "expected α values in [0, 1], comma-separated"))?;
            let mut s = base;
            s.search.alpha = a;
            variants.push((format!("α={a}"), s));
        }
    } else {
        variants.push(("reasoner".into(), base));
        let mut s = base;
        // Fig. 6's expansion row: the paper's KDE (at Scott's own width) against the base's
        // candidates, or noise against a KDE base.
        if base.search.expansion == Expansion::Kde {
            s.search.expansion = Expansion::Noise;
        } else {
            s.search.expansion = Expansion::Kde;
            s.search.bandwidth = 1.0;
        }
        variants.push((format!("expansion={}", s.search.expansion.name()), s));
        let mut s = base;
        s.value = if base.value == ValueHead::Image { ValueHead::Token } else { ValueHead::Image };
        variants.push((format!("value={}", s.value.name()), s));
        let mut s = base;
        s.world = if base.world == WorldKind::Learned { WorldKind::Oracle } else { WorldKind::Learned };
        variants.push((format!("world={}", s.world.name()), s));
    }
    eprintln!("sweep: {} episodes per run, {} runs", plan.plan.len(), variants.len() + 1);
    let alone = run_eval(&plan, None, "policy")?;
    let mut runs = vec![("policy".to_string(), None, alone)];
    for (name, s) in variants {
        let r = run_eval(&plan, Some(&(s, parts.clone())), "reasoner")?;
        runs.push((name, Some(s), r));
    }
    let wins = |r: &vla_lab::eval::Report| r.per_episode.iter().map(|e| e.success).collect::<Vec<bool>>();
    let base_wins = wins(&runs[0].2);
    let mut table = format!("{:<10}", "suite");
    for (name, _, _) in &runs {
        table.push_str(&format!(" {name:>16}"));
    }
    table.push('\n');
    for (i, suite) in plan.suites.iter().enumerate() {
        table.push_str(&format!("{:<10}", suite.name()));
        for (_, _, r) in &runs {
            table.push_str(&format!(" {:>15.1}%", r.per_suite.get(i).map_or(0.0, |s| s.pc_success)));
        }
        table.push('\n');
    }
    table.push_str(&format!("{:<10}", "average"));
    for (_, _, r) in &runs {
        let a = &r.aggregated;
        table.push_str(&format!(" {:>16}", format!("{:.1} ({:.1}–{:.1})", a.pc_success, a.ci95[0], a.ci95[1])));
    }
    table.push('\n');
    table.push_str(&format!("{:<10}", "Δ paired"));
    let mut json_runs = Vec::new();
    for (name, s, r) in &runs {
        let (d, ci) = paired_diff95(&base_wins, &wins(r));
        table.push_str(&format!(" {:>16}", if s.is_none() { "-".to_string() } else { format!("{d:+.1} ({:+.1}–{:+.1})", ci[0], ci[1]) }));
        let k = r.per_episode.iter().filter(|e| e.success).count();
        json_runs.push(serde_json::json!({
            "name": name,
            "settings": s,
            "per_suite": r.per_suite,
            "aggregated": r.aggregated,
            "ci95": wilson95(k, r.per_episode.len()),
            "paired_diff_pp": d,
            "paired_diff_ci95": ci,
            "successes": wins(r),
            "hashes": r.per_episode.iter().map(|e| e.hash.clone()).collect::<Vec<_>>(),
            "episode_errors": r.per_episode.iter().filter(|e| e.error.is_some()).count(),
        }));
    }
    table.push('\n');
    println!("sweep {} on {} ({} episodes per run, seed {}; Δ is each run minus the policy alone on the same episodes, percentage points, 95% CI)", if alpha { "alpha" } else { "ablation" }, plan.choice.make()?.name(), plan.plan.len(), plan.seed);
    print!("{table}");
    if let Some(out) = flags.value("--json") {
        let doc = serde_json::json!({ "sweep": if alpha { "alpha" } else { "ablation" }, "policy": plan.choice.make()?.name(), "episodes": plan.plan.len(), "seed": plan.seed, "episodes_per_task": plan.k, "runs": json_runs });
        std::fs::write(out, serde_json::to_string_pretty(&doc).expect("serialises")).map_err(|e| Error::invalid("--json", out, format!("cannot write: {e}")))?;
        println!("report: {out}");
    }
    Ok(())
}

/// A training command's `--data` (a dataset directory, checked) and `--out` (created; `default`
/// where the flag may be left out).
fn training_dirs<'a>(flags: &'a Flags, default_out: Option<&'a str>) -> Result<(&'a str, &'a str)> {
    let data = flags.value("--data").ok_or_else(|| Error::invalid("--data", "", "missing: the dataset directory (vla-lab demos --out DIR)"))?;
    let out = flags.value("--out").or(default_out).ok_or_else(|| Error::invalid("--out", "", "missing: the output directory, e.g. assets/policy/hybrid"))?;
    if !std::path::Path::new(data).join("dataset.json").exists() {
        return Err(Error::invalid("--data", data, "no dataset.json there (make one with `vla-lab demos --out DIR`)"));
    }
    std::fs::create_dir_all(out).map_err(|e| Error::invalid("--out", out, format!("cannot create: {e}")))?;
    Ok((data, out))
}

fn train_reasoner(flags: &Flags, args: &[String], world: bool) -> Result<()> {
    use vla_lab::reasoner::train;
    let preset = flags.value("--preset").unwrap_or("default");
    let mut recipe = if world { train::Recipe::world(preset)? } else { train::Recipe::value(preset)? };
    if let Some(v) = flags.value("--value-labels") {
        recipe.labels = train::ValueLabels::parse(v)?;
    }
    let seed = flags.number::<u64>("--seed", 0)?;
    let threads = threads(flags)?;
    let (data, out) = training_dirs(flags, Some("assets/reasoner"))?;
    let command = format!("vla-lab {}", args.join(" "));
    let t0 = std::time::Instant::now();
    let mut on_epoch = |e: usize, l: f32| eprintln!("epoch {} of {}: loss {l:.5} ({:.0} s)", e + 1, recipe.epochs, t0.elapsed().as_secs_f64());
    let (dp, op) = (std::path::Path::new(data), std::path::Path::new(out));
    let job = train::Run { data: dp, out: op, recipe: &recipe, seed, threads, command: &command };
    let t = if world {
        train::train_world(&job, 8, &mut on_epoch)?
    } else {
        let enc = flags.value("--encoder");
        let w = vla_lab::policy::vla::load_weights(vla_lab::policy::layout::Decoder::Hybrid, enc)?;
        train::train_value(&job, &w, &mut on_epoch)?
    };
    for (name, f) in &t.fits {
        println!("{name} head: loss {:.5} -> {:.5} over {} epochs", f.initial, f.last, f.epochs.len());
    }
    if world {
        println!("held out: hand position error after one chunk {:.4} m (no-motion baseline {:.4} m)", t.held_out, t.baseline);
        println!("trained world model ({} parameters) on {} episodes, {} rows, in {:.0} s: {out}/world_model.bin, {out}/kde.bin", t.parameters, t.episodes, t.rows, t0.elapsed().as_secs_f64());
    } else {
        println!("held out: mean absolute error {:.4} against its {:?} labels (constant-0.5 baseline {:.4})", t.held_out, recipe.labels, t.baseline);
        match t.auc {
            Some((a, pairs)) => println!("held out: success-vs-failure AUC at equal t {a:.3} over {pairs} frame pairs"),
            None => println!("held out: no success and failure frames at the same tick to compare"),
        }
        println!("trained value ({} values, frozen encoder included) on {} episodes, {} frames, in {:.0} s: {out}/value.bin", t.parameters, t.episodes, t.rows, t0.elapsed().as_secs_f64());
    }
    Ok(())
}

fn train_kde(flags: &Flags, args: &[String]) -> Result<()> {
    let (data, out) = training_dirs(flags, Some("assets/reasoner"))?;
    let per_task = flags.number::<usize>("--per-task", 51)?;
    if !(1..=1000).contains(&per_task) {
        return Err(Error::invalid("--per-task", per_task, "must be 1 to 1000 chunks per task"));
    }
    let seed = flags.number::<u64>("--seed", 0)?;
    let threads = threads(flags)?;
    let t0 = std::time::Instant::now();
    let command = format!("vla-lab {}", args.join(" "));
    let (points, episodes) = vla_lab::reasoner::train::train_kde(std::path::Path::new(data), std::path::Path::new(out), 8, per_task, seed, threads, &command)?;
    println!("KDE prior: {points} chunks (at most {per_task} per task, with task ids) from {episodes} demonstrations' clean labels, in {:.0} s: {out}/kde.bin", t0.elapsed().as_secs_f64());
    Ok(())
}

fn bench_reasoner(flags: &Flags) -> Result<()> {
    use vla_lab::policy::{infer::Engine, layout::Decoder, vla};
    let n = flags.number::<usize>("--decisions", 20)?;
    if n == 0 {
        return Err(Error::invalid("--decisions", 0, "must be at least 1"));
    }
    let policy = Engine::new(vla::load_weights(Decoder::Hybrid, None)?);
    let parts = vla_lab::reasoner::Parts::load(None, None, None)?;
    for line in vla_lab::reasoner::bench::run(&policy, &parts, n, "native", search_config(flags)?)? {
        println!("{line}");
    }
    Ok(())
}

fn episode(flags: &Flags) -> Result<()> {
    use vla_lab::eval;
    let policy = flags.value("--policy").unwrap_or("expert");
    let choice = vla_lab::policy::vla::PolicyChoice::parse(policy, flags.value("--cot"), flags.value("--weights"))?.with_decode(action_decode(flags)?)?;
    let mut p = choice.make()?;
    if let Some(m) = execute_flag(flags, &choice)? {
        p = Box::new(eval::Execute::new(p, m)?);
    }
    let suite = vla_lab::tasks::Suite::parse(flags.value("--suite").ok_or_else(|| Error::invalid("--suite", "", "missing"))?)?;
    let task = vla_lab::tasks::find(suite, flags.number::<usize>("--task", 0)?)?;
    let init = flags.number::<usize>("--init", 0)?;
    let instance = task.instance(init)?;
    let seed = eval::episode_seed(flags.number::<u64>("--seed", 0)?, suite, task.index, init);
    let trace = flags.has("--trace");
    println!("{} / task {} / init {}: {}", suite.name(), task.index, init, instance.instruction);
    let r = eval::run_episode(&instance, p.as_mut(), Default::default(), seed, &mut |v| {
        if trace {
            let t = v.scene.tcp_pose().translation;
            let a = v.action;
            let named = v.scene.named_bodies();
            let mut touching = Vec::new();
            for x in named.iter().filter(|b| b.name.starts_with("link") || b.name.starts_with("finger")) {
                for y in named.iter().filter(|b| b.kind.is_some() || b.name == "table") {
                    if v.scene.touching(x.handle, y.handle) {
                        touching.push(format!("{}-{}", x.name, y.name));
                    }
                }
            }
            if !touching.is_empty() {
                println!("     contacts: {}", touching.join(" "));
            }
            let objs: Vec<String> = named
                .iter()
                .filter(|b| matches!(b.kind, Some(vla_lab::scene::layout::ObjectKind::Cube | vla_lab::scene::layout::ObjectKind::Can)))
                .map(|b| {
                    let p = v.scene.bodies()[b.handle].translation();
                    format!("{}=({:.3},{:.3},{:.3})", b.name, p.x, p.y, p.z)
                })
                .collect();
            println!("     objects: {}", objs.join(" "));
            let goals: Vec<String> = instance.goals.iter().map(|g| format!("{}={}", g.describe(), g.holds(v.scene))).collect();
            println!("     goals: {}", goals.join(", "));
            println!(
                "{:>4} cmd=({:.3},{:.3},{:.3}) tcp=({:.3},{:.3},{:.3}) a=({:+.2},{:+.2},{:+.2},{:+.0}) w={:.3} drawer={:.3} button={:.4} ok={} {}",
                v.scene.tick(), v.scene.commanded_tcp().translation.x, v.scene.commanded_tcp().translation.y, v.scene.commanded_tcp().translation.z, t.x, t.y, t.z, a[0], a[1], a[2], a[6],
                v.scene.finger_positions().iter().sum::<f32>(),
                vla_lab::tasks::predicate::drawer_extension(v.scene),
                vla_lab::tasks::predicate::button_depth(v.scene),
                v.success, v.cot.and_then(|c| c.split("<subtask>").nth(1)).unwrap_or("")
            );
        }
    });
    if let Some(e) = &r.error {
        println!("error: {e}");
    }

    println!("success={} steps={} hash={}", r.success, r.steps, r.hash);
    Ok(())
}

fn demos(flags: &Flags, args: &[String]) -> Result<()> {
    let suites = vla_lab::tasks::parse_suites(flags.value("--suite").unwrap_or("all"))?;
    let per_task = flags.number::<usize>("--per-task", vla_lab::tasks::INIT_STATES)?;
    if per_task > vla_lab::tasks::DEMO_STATES {
        return Err(Error::invalid("--per-task", per_task, format!("at most {} (the demonstration initial states)", vla_lab::tasks::DEMO_STATES)));
    }
    let noise = noise_flag(flags)?;
    let failures = flags.number::<usize>("--failures-per-task", 6)?;
    if per_task + failures == 0 {
        return Err(Error::invalid("--per-task", 0, "nothing to record (and --failures-per-task is 0)"));
    }
    let out = flags.value("--out").ok_or_else(|| Error::invalid("--out", "", "missing; the directory to write the dataset to"))?;
    let dir = fresh_dataset_dir(out)?;
    let seed = flags.number::<u64>("--seed", 0)?;
    let threads = threads(flags)?;
    let jobs = vla_lab::dataset::plan(&suites, per_task, failures, seed, noise);
    let bar = Progress::new("demos", jobs.len());
    let t0 = std::time::Instant::now();
    let generator = format!("vla-lab {} ({})", args.join(" "), env!("CARGO_PKG_VERSION"));
    let meta = vla_lab::dataset::write(dir, &jobs, threads, &generator, &|n| bar.set(n))?;
    bar.finish();
    let ok = meta.episodes.iter().filter(|e| e.success).count();
    let nominal = meta.episodes.iter().filter(|e| e.mode == vla_lab::expert::Mode::Nominal).count();
    let nominal_ok = meta.episodes.iter().filter(|e| e.mode == vla_lab::expert::Mode::Nominal && e.success).count();
    let ticks: usize = meta.episodes.iter().map(|e| e.ticks).sum();
    let bytes = dir_bytes(dir);
    println!(
        "demos: {} episodes ({nominal_ok}/{nominal} demonstrations succeeded, {} failure rollouts), {ticks} frames, {:.1} MB, {:.0} s",
        meta.episodes.len(),
        meta.episodes.len() - nominal,
        bytes as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
    for e in meta.episodes.iter().filter(|e| e.error.is_some()) {
        eprintln!("episode {} ({} task {} init {}, {}): {}", e.file, e.suite.name(), e.task, e.init, e.mode.name(), e.error.as_deref().unwrap_or(""));
    }
    println!("dataset: {out} ({ok} successful episodes)");
    Ok(())
}

/// `--noise`: σ of the executed actions' noise, action units, 0 to 1.
fn noise_flag(flags: &Flags) -> Result<f32> {
    let noise = flags.float("--noise", vla_lab::dataset::DEFAULT_NOISE)?;
    if !(0.0..=1.0).contains(&noise) {
        return Err(Error::invalid("--noise", noise, "expected a σ in action units from 0 to 1"));
    }
    Ok(noise)
}

/// `--out` of a command that writes a dataset: refused if it already holds one.
fn fresh_dataset_dir(out: &str) -> Result<&std::path::Path> {
    let dir = std::path::Path::new(out);
    if dir.join("dataset.json").exists() {
        return Err(Error::invalid("--out", out, "already holds a dataset (dataset.json); choose an empty directory"));
    }
    Ok(dir)
}

fn dir_bytes(dir: &std::path::Path) -> u64 {
    let mut n = std::fs::metadata(dir.join("dataset.json")).map(|m| m.len()).unwrap_or(0);
    if let Ok(rd) = std::fs::read_dir(dir.join("episodes")) {
        for e in rd.flatten() {
            n += e.metadata().map(|m| m.len()).unwrap_or(0);
        }
    }
    n
}

/// `data takeover`: the base dataset plus takeover episodes (a policy drives, the expert takes
/// over and is recorded), for DAgger-style training on the states the policy drifts into.
fn data_takeover(flags: &Flags, args: &[String]) -> Result<()> {
    let data = flags.value("--data").ok_or_else(|| Error::invalid("--data", "", "missing: the dataset the takeover episodes are added to"))?;
    let out = flags.value("--out").ok_or_else(|| Error::invalid("--out", "", "missing: the directory to write the aggregate dataset to"))?;
    let dir = fresh_dataset_dir(out)?;
    let suites = vla_lab::tasks::parse_suites(flags.value("--suite").unwrap_or("all"))?;
    let per_task = flags.number::<usize>("--per-task", 25)?;
    if !(1..=vla_lab::tasks::DEMO_STATES).contains(&per_task) {
        return Err(Error::invalid("--per-task", per_task, format!("expected 1 to {} (the demonstration initial states)", vla_lab::tasks::DEMO_STATES)));
    }
    let max_rollin = flags.float("--max-rollin", 0.5)?;
    if !(0.0..=1.0).contains(&max_rollin) {
        return Err(Error::invalid("--max-rollin", max_rollin, "expected the longest roll-in as a share of the task's step limit, 0 to 1"));
    }
    let noise = noise_flag(flags)?;
    let seed = flags.number::<u64>("--seed", 0)?;
    let threads = threads(flags)?;
    let policy = flags.value("--policy").unwrap_or("hybrid");
    let choice = vla_lab::policy::vla::PolicyChoice::parse(policy, flags.value("--cot"), flags.value("--weights"))?;
    let base = vla_lab::dataset::Dataset::open(std::path::Path::new(data))?;
    let jobs = vla_lab::dataset::takeover_plan(&suites, per_task, seed, noise, max_rollin)?;
    let bar = Progress::new("takeover", jobs.len());
    let t0 = std::time::Instant::now();
    let generator = format!("vla-lab {} ({}); the episodes of {data} first", args.join(" "), env!("CARGO_PKG_VERSION"));
    let meta = vla_lab::dataset::write_takeover(dir, &base, &jobs, &|| choice.make(), threads, &generator, &|n| bar.set(n))?;
    bar.finish();
    let new = &meta.episodes[base.meta.episodes.len()..];
    let ok = new.iter().filter(|e| e.success).count();
    let by_policy = new.iter().filter(|e| e.success && e.ticks <= 1).count();
    let ticks: usize = new.iter().map(|e| e.ticks).sum();
    let rollin: u64 = new.iter().map(|e| u64::from(e.rollin)).sum();
    println!(
        "takeover: {} episodes ({ok} succeeded, {by_policy} of them already done by the policy), {rollin} policy ticks unrecorded, {ticks} expert frames recorded, {:.0} s",
        new.len(),
        t0.elapsed().as_secs_f64()
    );
    for e in new.iter().filter(|e| e.error.is_some()) {
        eprintln!("episode {} ({} task {} init {}): {}", e.file, e.suite.name(), e.task, e.init, e.error.as_deref().unwrap_or(""));
    }
    let what = if rollin == 0 { "plain demonstrations (no roll-in: the control)" } else { "takeovers" };
    println!("dataset: {out} ({} episodes: {} from {data}, {} {what})", meta.episodes.len(), base.meta.episodes.len(), new.len());
    Ok(())
}

/// `data probe`: the open-loop fit of a trained decoder on a dataset's frames, by phase.
fn data_probe(flags: &Flags) -> Result<()> {
    use vla_lab::policy::layout::Decoder;
    let policy = flags.value("--policy").unwrap_or("hybrid");
    let decoder = Decoder::parse(policy).ok_or_else(|| Error::invalid("--policy", policy, "expected a trained decoder: hybrid, ar or ar-cot"))?;
    let data = flags.value("--data").ok_or_else(|| Error::invalid("--data", "", "missing: the dataset directory"))?;
    let w = vla_lab::policy::vla::load_weights(decoder, flags.value("--weights"))?;
    let ds = vla_lab::dataset::Dataset::open(std::path::Path::new(data))?;
    let episodes = flags.number::<usize>("--episodes", 40)?;
    let stride = flags.number::<usize>("--stride", 4)?;
    if episodes == 0 || stride == 0 {
        return Err(Error::invalid(if episodes == 0 { "--episodes" } else { "--stride" }, 0, "must be at least 1"));
    }
    let engine = vla_lab::policy::infer::Engine::new(w);
    let rows = vla_lab::policy::probe::open_loop(&engine, &ds, episodes, stride)?;
    println!("open loop on {data}: {episodes} demonstrations, every {stride}th frame; first action vs the clean label (sign where |label| > {})", vla_lab::policy::probe::SIGN_MIN);
    for r in &rows {
        println!("{}", vla_lab::policy::probe::line(r));
    }
    Ok(())
}

fn data_check(rest: &[String]) -> Result<()> {
    let [dir] = rest else {
        return Err(Error::invalid("data check", rest.join(" "), "expected exactly one directory"));
    };
    let ds = vla_lab::dataset::Dataset::open(std::path::Path::new(dir))?;
    let bar = Progress::new("check", ds.meta.episodes.len());
    let c = ds.check()?;
    bar.finish();
    println!("dataset {dir}: format {} v{}, {}x{} images", ds.meta.format, ds.meta.version, ds.meta.image[0], ds.meta.image[1]);
    for suite in vla_lab::tasks::Suite::ALL {
        let eps: Vec<_> = ds.meta.episodes.iter().filter(|e| e.suite == suite).collect();
        if !eps.is_empty() {
            let ok = eps.iter().filter(|e| e.success).count();
            println!("  {:<8} {} episodes, {ok} successful", suite.name(), eps.len());
        }
    }
    println!(
        "episodes={} successes={} failures={} failure_rollouts={} frames={} keyframes={} bytes={}",
        c.episodes, c.successes, c.failures, c.failure_rollouts, c.ticks, c.keyframes, c.bytes
    );
    Ok(())
}

fn check_writable(path: &str, flag: &str) -> Result<()> {
    let p = std::path::Path::new(path);
    let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    if !dir.is_dir() {
        return Err(Error::invalid(flag, path, format!("directory `{}` does not exist", dir.display())));
    }
    Ok(())
}

fn bench_expert(flags: &Flags) -> Result<()> {
    use vla_lab::eval;
    let n = flags.number::<usize>("--episodes", 40)?;
    if n == 0 {
        return Err(Error::invalid("--episodes", 0, "must be at least 1"));
    }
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

/// Resident memory of this process, bytes (Linux `/proc/self/statm`; 0 where it cannot be read).
fn rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/statm").ok().and_then(|s| s.split_whitespace().nth(1).and_then(|p| p.parse::<u64>().ok())).map_or(0, |pages| pages * 4096)
}

/// `vla-lab bench soak [--episodes 10000] [--policy hybrid] [--cot full] [--weights W]`: many
/// episodes in one process on one policy stack (as the page's worker runs them), the plan cycling
/// through every task and initial state (then the next evaluation seed). Per tenth: episodes/s,
/// control ticks/s and resident memory. Last line: `rss_growth=<g> slowdown=<s> episodes=<n>
/// recorded=<k>` (growth of the RSS from the end of the first tenth, the warm-up, to the end; the
/// last tenth's ticks/s over the second tenth's: ticks, since the tenths hold different tasks, whose
/// episodes differ in length). A bench, not a test.
fn bench_soak(flags: &Flags) -> Result<()> {
    use vla_lab::eval;
    let n = flags.number::<usize>("--episodes", 10_000)?;
    if n < 10 {
        return Err(Error::invalid("--episodes", n, "must be at least 10 (the report is per tenth)"));
    }
    let policy = flags.value("--policy").unwrap_or("hybrid");
    let choice = vla_lab::policy::vla::PolicyChoice::parse(policy, flags.value("--cot"), flags.value("--weights"))?;
    let per_seed = eval::plan(&vla_lab::tasks::Suite::ALL, None, vla_lab::tasks::INIT_STATES, 0).len();
    let mut plan = Vec::with_capacity(n);
    for seed in 0.. {
        if plan.len() >= n {
            break;
        }
        plan.extend(eval::plan(&vla_lab::tasks::Suite::ALL, None, vla_lab::tasks::INIT_STATES, seed).into_iter().take(n - plan.len()));
    }
    // One policy stack stepped through the plan: the page worker's loop (`run::Stepper`).
    let run = vla_lab::run::Run { choice, execute: None, suites: vla_lab::tasks::Suite::ALL.to_vec(), plan, k: vla_lab::tasks::INIT_STATES, seed: 0, threads: 1, perturbation: Default::default(), shard: None };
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

/// `--task I,J`: task indices within each suite, or `None` for all.
fn task_filter(flags: &Flags) -> Result<Option<Vec<usize>>> {
    let Some(v) = flags.value("--task") else { return Ok(None) };
    v.split(',')
        .map(|t| t.trim().parse::<usize>().ok().filter(|&i| i < vla_lab::tasks::TASKS_PER_SUITE).ok_or_else(|| Error::invalid("--task", v, "expected task indices 0–9, comma-separated")))
        .collect::<Result<Vec<usize>>>()
        .map(Some)
}

fn train_grpo(flags: &Flags, args: &[String]) -> Result<()> {
    use vla_lab::policy::grpo;
    let init = flags.value("--init").ok_or_else(|| Error::invalid("--init", "", "missing: the SFT weights to start from, e.g. assets/policy/hybrid/weights.bin"))?;
    let out = flags.value("--out").ok_or_else(|| Error::invalid("--out", "", "missing: the output directory, e.g. assets/policy/hybrid-grpo"))?;
    let mut p = grpo::Preset::named(flags.value("--preset").unwrap_or("default"))?;
    p.updates = flags.number("--updates", p.updates)?;
    p.groups = flags.number("--groups", p.groups)?;
    p.group = flags.number("--group", p.group)?;
    p.decisions = flags.number("--decisions", p.decisions)?;
    p.minibatch = flags.number("--minibatch", p.minibatch)?;
    p.ppo_epochs = flags.number("--ppo-epochs", p.ppo_epochs)?;
    p.cot_temp = flags.float("--cot-temp", p.cot_temp)?;
    p.action_temp = flags.float("--action-temp", p.action_temp)?;
    p.beta = flags.float("--beta", p.beta)?;
    p.lr = f64::from(flags.float("--lr", p.lr as f32)?);
    p.clip_low = flags.float("--clip-low", p.clip_low)?;
    p.clip_high = flags.float("--clip-high", p.clip_high)?;
    p.alpha_s = flags.float("--alpha-s", p.alpha_s)?;
    p.alpha_f = flags.float("--alpha-f", p.alpha_f)?;
    p.pool_low = flags.float("--pool-low", p.pool_low)?;
    p.pool_high = flags.float("--pool-high", p.pool_high)?;
    if let Some(f) = flags.value("--filter") {
        p.filter = f.to_string();
    }
    p.check()?;
    let suites = vla_lab::tasks::parse_suites(flags.value("--suite").unwrap_or("all"))?;
    let filter = task_filter(flags)?;
    let tasks: Vec<(vla_lab::tasks::Suite, usize)> =
        suites.iter().flat_map(|&s| (0..vla_lab::tasks::TASKS_PER_SUITE).filter(|i| filter.as_ref().is_none_or(|f| f.contains(i))).map(move |i| (s, i))).collect();
    let seed = flags.number::<u64>("--seed", 0)?;
    let threads = threads(flags)?;
    // The weights are read (and refused by name) before anything is written.
    let w = vla_lab::policy::weights::Weights::load(std::path::Path::new(init))?;
    if !w.config.arch.decoder.has_cot() {
        eprintln!("note: the {} decoder writes no chain of thought: the format reward is 0 for every rollout", w.config.arch.decoder.name());
    }
    std::fs::create_dir_all(out).map_err(|e| Error::invalid("--out", out, format!("cannot create: {e}")))?;
    let command = format!("vla-lab {}", args.join(" "));
    let t0 = std::time::Instant::now();
    let job = grpo::Job { init: std::path::Path::new(init), out: std::path::Path::new(out), preset: &p, tasks: &tasks, seed, threads, command: &command };
    let trained = grpo::train(&job, &mut |s| {
        println!(
            "update {}/{} reward {:.3} success {:.3} format {:.3} groups kept {} dropped {} decisions {} loss {:.4} clip {:.3} kl {:.4} entropy {:.3} rollouts {:.0} s train {:.0} s pool {}",
            s.update, p.updates, s.reward, s.success, s.format, s.kept, s.dropped, s.decisions, s.loss, s.clip_frac, s.kl, s.entropy, s.rollout_s, s.train_s, s.pool
        );
    })?;
    let h = &trained.history;
    let rollouts: usize = h.len() * p.groups * p.group;
    let (kept, dropped): (usize, usize) = h.iter().fold((0, 0), |(k, d), s| (k + s.kept, d + s.dropped));
    println!(
        "trained grpo ({} updates run, {} in all, {rollouts} rollouts, groups kept {kept} dropped {dropped}) in {:.0} s",
        trained.updates_run,
        h.len(),
        t0.elapsed().as_secs_f64()
    );
    println!("weights: {out}/weights.bin");
    Ok(())
}

fn train_sft(flags: &Flags, args: &[String]) -> Result<()> {
    use vla_lab::policy::{layout::Decoder, train};
    let decoder_name = flags.value("--decoder").unwrap_or("hybrid");
    let decoder = Decoder::parse(decoder_name).ok_or_else(|| Error::invalid("--decoder", decoder_name, "expected hybrid, ar or ar-cot"))?;
    let mut preset = train::Preset::named(flags.value("--preset").unwrap_or("default"))?;
    if flags.value("--epochs").is_some() {
        let epochs = flags.number::<usize>("--epochs", preset.epochs)?;
        if !(1..=1000).contains(&epochs) {
            return Err(Error::invalid("--epochs", epochs, "expected 1 to 1000 passes over the samples"));
        }
        preset.epochs = epochs;
    }
    let seed = flags.number::<u64>("--seed", 0)?;
    let threads = threads(flags)?;
    let (data, out) = training_dirs(flags, None)?;
    let command = format!("vla-lab {}", args.join(" "));
    let t0 = std::time::Instant::now();
    let mut bar: Option<Progress> = None;
    let mut last_print = std::time::Instant::now();
    // Mid-epoch checkpoints (default every 500 steps: 6–12 minutes of two cores), so a run on a
    // shared machine keeps its progress when a session ends inside an epoch.
    let checkpoint_every = flags.number::<usize>("--checkpoint-every", 500)?;
    let job = train::Job { data: std::path::Path::new(data), out: std::path::Path::new(out), decoder, preset: &preset, seed, threads, command: &command, init: flags.value("--init").map(std::path::Path::new), checkpoint_every };
    let trained = train::train(&job, &mut |s| {
        let b = bar.get_or_insert_with(|| Progress::new("train", s.total));
        b.set_with(s.step, &format!("loss {:.3} (cot {:.3}, action {:.3}) epoch {}", s.loss, s.cot, s.act, s.epoch + 1));
        if !b.on && last_print.elapsed().as_secs() >= 30 {
            eprintln!("step {}/{} epoch {} loss {:.4} (cot {:.4}, action {:.4})", s.step, s.total, s.epoch + 1, s.loss, s.cot, s.act);
            last_print = std::time::Instant::now();
        }
    })?;
    if let Some(b) = bar {
        b.finish();
    }
    println!(
        "trained {} ({} parameters, {} samples per epoch, {} steps run) in {:.0} s: epoch loss {:.4} -> {:.4}",
        decoder.name(),
        trained.weights.parameters(),
        trained.samples,
        trained.steps_run,
        t0.elapsed().as_secs_f64(),
        trained.first_epoch_loss,
        trained.last_epoch_loss
    );
    println!("weights: {out}/weights.bin");
    Ok(())
}

/// `vla-lab bench train [--steps N] [--decoder D]`: the training loop's speed against the
/// machine's matmul peak, on the committed model's shapes.
fn bench_train(flags: &Flags) -> Result<()> {
    use vla_lab::policy::{layout::Decoder, train, vla};
    let steps = flags.number::<usize>("--steps", 20)?;
    if steps == 0 {
        return Err(Error::invalid("--steps", 0, "must be at least 1"));
    }
    let name = flags.value("--decoder").unwrap_or("hybrid");
    let decoder = Decoder::parse(name).ok_or_else(|| Error::invalid("--decoder", name, "expected hybrid, ar or ar-cot"))?;
    let config = vla::load_weights(decoder, None)?.config;
    let mut preset = train::Preset::named("default")?;
    preset.batch = flags.number::<usize>("--batch", preset.batch)?;
    if preset.batch == 0 {
        return Err(Error::invalid("--batch", 0, "must be at least 1"));
    }
    for line in train::bench(&config, &preset, steps)? {
        println!("{line}");
    }
    Ok(())
}

fn bench_decode(flags: &Flags) -> Result<()> {
    use vla_lab::policy::{infer::Engine, layout::Decoder, vla};
    let n = flags.number::<usize>("--decisions", 20)?;
    if n == 0 {
        return Err(Error::invalid("--decisions", 0, "must be at least 1"));
    }
    let load = |d: Decoder| vla::load_weights(d, None).map(Engine::new);
    let (h, ar, ar_cot) = (load(Decoder::Hybrid)?, load(Decoder::Ar)?, load(Decoder::ArCot)?);
    for line in vla_lab::policy::bench::run(&h, &ar, &ar_cot, n, "native")? {
        println!("{line}");
    }
    Ok(())
}

/// A one-line progress bar on stderr (only when stderr is a terminal or `VLA_PROGRESS=1`).
struct Progress {
    label: &'static str,
    total: usize,
    t0: std::time::Instant,
    on: bool,
}

impl Progress {
    fn new(label: &'static str, total: usize) -> Self {
        use std::io::IsTerminal;
        let on = std::io::stderr().is_terminal() || std::env::var_os("VLA_PROGRESS").is_some();
        Self { label, total, t0: std::time::Instant::now(), on }
    }

    fn set(&self, n: usize) {
        self.set_with(n, "");
    }

    fn set_with(&self, n: usize, note: &str) {
        if !self.on {
            return;
        }
        let frac = n as f64 / self.total.max(1) as f64;
        let width = 30;
        let filled = (frac * width as f64) as usize;
        let el = self.t0.elapsed().as_secs_f64();
        let eta = if n > 0 { el / n as f64 * (self.total - n) as f64 } else { 0.0 };
        eprint!("\r{} [{}{}] {n}/{} {:.0}s elapsed, ~{:.0}s left {note} ", self.label, "#".repeat(filled), ".".repeat(width - filled), self.total, el, eta);
    }

    fn finish(&self) {
        if self.on {
            eprintln!();
        }
    }
}

/// Parsed `--flag value` pairs and bare switches; unknown flags are errors.
#[derive(Debug)]
struct Flags {
    values: Vec<(String, String)>,
    switches: Vec<String>,
}

impl Flags {
    fn parse(args: &[String], valued: &[&str], switches: &[&str]) -> Result<Self> {
        let mut out = Self { values: Vec::new(), switches: Vec::new() };
        let mut it = args.iter();
        while let Some(a) = it.next() {
            let (name, inline) = match a.split_once('=') {
                Some((n, v)) if n.starts_with("--") => (n, Some(v.to_string())),
                _ => (a.as_str(), None),
            };
            if valued.contains(&name) {
                let v = match inline {
                    Some(v) => v,
                    None => it.next().cloned().ok_or_else(|| Error::invalid(name, "", "needs a value"))?,
                };
                out.values.push((name.to_string(), v));
            } else if switches.contains(&name) && inline.is_none() {
                out.switches.push(name.to_string());
            } else {
                let known: Vec<&str> = valued.iter().chain(switches).copied().collect();
                return Err(Error::invalid("flag", a, format!("not known here; expected: {}", known.join(", "))));
            }
        }
        Ok(out)
    }

    fn value(&self, name: &str) -> Option<&str> {
        self.values.iter().rev().find(|(n, _)| n == name).map(|(_, v)| v.as_str())
    }

    fn has(&self, name: &str) -> bool {
        self.switches.iter().any(|s| s == name)
    }

    fn float(&self, name: &str, default: f32) -> Result<f32> {
        match self.value(name) {
            None => Ok(default),
            Some(v) => v.parse::<f32>().ok().filter(|x| x.is_finite()).ok_or_else(|| Error::invalid(name, v, "expected a number")),
        }
    }

    fn number<T: std::str::FromStr>(&self, name: &str, default: T) -> Result<T> {
        match self.value(name) {
            None => Ok(default),
            Some(v) => v.parse().map_err(|_| Error::invalid(name, v, "expected a non-negative whole number")),
        }
    }
}
