//! The policy end to end on a tiny dataset: SFT lowers the loss, overfits its few episodes, resumes
//! from its checkpoint, and the weights it writes drive the evaluation harness; bad weight files
//! are refused by name.

use vla_lab::dataset::{self, Dataset, EpisodeJob};
use vla_lab::policy::infer::{CotMode, Engine, Inputs};
use vla_lab::policy::layout::Decoder;
use vla_lab::policy::train::{Backend, Job, Preset, train};
use vla_lab::policy::vla::PolicyChoice;
use vla_lab::policy::weights::Weights;
use vla_lab::rng::Rng;
use vla_lab::scene::ACTION_DIM;
use vla_lab::tasks::Suite;

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("vla-lab-policy-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn a_tiny_sft_run_lowers_the_loss_overfits_resumes_and_drives_an_episode() {
    let data = temp_dir("data");
    let jobs = [
        EpisodeJob::nominal(Suite::Goal, 1, 50, 1),
        EpisodeJob::nominal(Suite::Object, 0, 50, 2),
        EpisodeJob::nominal(Suite::Spatial, 0, 50, 3),
    ];
    dataset::write(&data, &jobs, 2, "test", &|_| {}).unwrap();
    let out = temp_dir("out");
    let preset = Preset::named("tiny").unwrap();
    let job = Job { data: &data, out: &out, decoder: Decoder::Hybrid, preset: &preset, seed: 0, threads: 2, command: "test", init: None, checkpoint_every: 0, backend: Backend::Cpu };
    let t = train(&job, &mut |_| {}).unwrap();
    assert!(t.last_epoch_loss < 0.5 * t.first_epoch_loss, "loss {} -> {}", t.first_epoch_loss, t.last_epoch_loss);
    assert!(out.join("weights.bin").exists() && out.join("config.json").exists() && out.join("train_log.csv").exists());
    // FiLM (the tiny preset has it): its tables start at zero and must have been trained.
    let film: Vec<_> = t.weights.specs().iter().zip(&t.weights.tensors).filter(|(s, _)| s.name.ends_with("film")).collect();
    assert_eq!(film.len(), 2, "a FiLM table per view");
    for (spec, v) in film {
        let largest = v.iter().fold(0.0f32, |a, x| a.max(x.abs()));
        assert!(largest > 1e-3, "{} stayed at zero (largest |value| {largest:e})", spec.name);
    }

    // Overfitting: on its own training frames the greedy chunk is mostly the demonstrated one.
    let engine = Engine::new(Weights::load(&out.join("weights.bin")).unwrap());
    let cfg = &engine.weights().config;
    let ds = Dataset::open(&data).unwrap();
    let (mut near, mut total) = (0usize, 0usize);
    for (i, m) in ds.meta.episodes.iter().enumerate().filter(|(_, m)| m.success) {
        let ep = ds.episode(i).unwrap();
        let instr = cfg.instr_vocab.encode(&m.instruction);
        for t in (0..ep.ticks).step_by(preset.frame_stride) {
            let mut p = [0.0; 8];
            p.copy_from_slice(&ep.proprio[t * 8..(t + 1) * 8]);
            let d = engine.decide(&Inputs { image: ep.image(t), wrist: engine.wrist_input(ep.wrist(t)), instr: &instr, proprio: p }, CotMode::Full, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
            for (j, &b) in d.bins.iter().enumerate() {
                let tt = (t + j / ACTION_DIM).min(ep.ticks - 1);
                let target = cfg.action_bins.bin(j % ACTION_DIM, ep.labels[tt * ACTION_DIM + j % ACTION_DIM]);
                near += usize::from(b.abs_diff(target) <= 8);
                total += 1;
            }
        }
    }
    let frac = near as f64 / total as f64;
    eprintln!("overfit: {:.0}%, loss {} -> {}", 100.0 * frac, t.first_epoch_loss, t.last_epoch_loss);
    assert!(frac > 0.6, "only {:.0}% of the training frames' action tokens within 8 of 256 bins", 100.0 * frac);

    // A rerun of the same command resumes from the last checkpoint: nothing left to do, same weights.
    let again = train(&job, &mut |_| {}).unwrap();
    assert_eq!(again.steps_run, 0);
    assert_eq!(again.weights.tensors, t.weights.tensors);
    assert_eq!(Weights::load(&out.join("weights.bin")).unwrap().tensors, t.weights.tensors, "the file holds the returned weights");

    // --init: a run started from these weights begins where they ended (its first epoch's loss
    // is below the fresh run's first epoch), and a mismatched file is refused by name.
    let out2 = temp_dir("out-init");
    let mut short = preset.clone();
    short.epochs = 2;
    let w = out.join("weights.bin");
    let warm = train(&Job { out: &out2, preset: &short, init: Some(&w), ..job }, &mut |_| {}).unwrap();
    assert!(warm.first_epoch_loss < 0.5 * t.first_epoch_loss, "warm start {} vs fresh {}", warm.first_epoch_loss, t.first_epoch_loss);
    // A run interrupted mid-way (here: a panic in the second epoch, after the first epoch's
    // checkpoint) and rerun ends with the uninterrupted run's weights bit for bit: the AdamW
    // state it saved is the one it resumes with.
    let out3 = temp_dir("out-interrupted");
    let job3 = Job { out: &out3, preset: &short, init: Some(&w), ..job };
    let cut_short = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        train(&job3, &mut |s| assert!(s.epoch < 1, "interrupted in epoch 2 (the test's deliberate stop)"))
    }));
    assert!(cut_short.is_err(), "the run should have been interrupted");
    let resumed = train(&job3, &mut |_| {}).unwrap();
    assert_eq!(2 * resumed.steps_run, warm.steps_run, "the rerun runs the second epoch only");
    assert_eq!(resumed.weights.tensors, warm.weights.tensors, "the resumed run differs from the uninterrupted one");
    let _ = std::fs::remove_dir_all(&out3);
    // Interrupted inside an epoch, after a mid-epoch checkpoint (one every step here): the rerun
    // skips the batches that epoch already took and again ends bit for bit as the uninterrupted run.
    let spe = warm.steps_run / 2;
    assert!(spe >= 2, "the test needs epochs of at least 2 steps, has {spe}");
    let out4 = temp_dir("out-mid-epoch");
    let job4 = Job { out: &out4, preset: &short, init: Some(&w), checkpoint_every: 1, ..job };
    let stop = spe + 1; // the first step of the second epoch, checkpointed before the stop
    let cut_short = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| train(&job4, &mut |s| assert!(s.step < stop, "interrupted mid-epoch (the test's deliberate stop)"))));
    assert!(cut_short.is_err(), "the run should have been interrupted");
    let resumed = train(&job4, &mut |_| {}).unwrap();
    assert_eq!(resumed.steps_run, 2 * spe - stop, "the rerun runs only the steps after the mid-epoch checkpoint");
    assert_eq!(resumed.weights.tensors, warm.weights.tensors, "the run resumed mid-epoch differs from the uninterrupted one");
    assert_eq!(resumed.last_epoch_loss, warm.last_epoch_loss, "the resumed epoch's mean loss counts the steps before the checkpoint");
    let log = std::fs::read_to_string(out4.join("train_log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 2 * spe, "one log line per step, none twice: {log}");
    let _ = std::fs::remove_dir_all(&out4);
    // A model without FiLM starts a run with it: the FiLM tables added at zero, every other
    // tensor the file's, so the first epoch starts where that model ended.
    let plain_dir = temp_dir("plain");
    std::fs::create_dir_all(&plain_dir).unwrap();
    let plain_file = plain_dir.join("weights.bin");
    let mut cfg = t.weights.config.clone();
    cfg.arch.film = false;
    let mut plain = Weights::init(cfg, &mut Rng::new(0)).unwrap();
    let names: Vec<String> = plain.specs().iter().map(|s| s.name.clone()).collect();
    for (name, v) in names.iter().zip(plain.tensors.iter_mut()) {
        *v = t.weights.tensors[t.weights.index(name)].clone();
    }
    assert!(plain.tensors.len() < t.weights.tensors.len(), "the plain copy has no FiLM tables");
    plain.save(&plain_file).unwrap();
    let mut one = preset.clone();
    one.epochs = 1;
    let out5 = temp_dir("out-add-film");
    let added = train(&Job { out: &out5, preset: &one, init: Some(&plain_file), ..job }, &mut |_| {}).unwrap();
    assert!(added.first_epoch_loss < 0.5 * t.first_epoch_loss, "with FiLM added {} vs fresh {}", added.first_epoch_loss, t.first_epoch_loss);
    let film = added.weights.tensors[added.weights.index("kpa.film")].iter().fold(0.0f32, |a, x| a.max(x.abs()));
    assert!(film > 0.0, "the added FiLM table was not trained");
    // The other way (a FiLM model into a run without it) is refused by name.
    let mut no_film = preset.clone();
    no_film.film = false;
    let e = train(&Job { out: &temp_dir("out-drop-film"), preset: &no_film, init: Some(&w), ..job }, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("--init"), "{e}");
    let _ = std::fs::remove_dir_all(&out5);
    let _ = std::fs::remove_dir_all(&plain_dir);
    let ar_out = temp_dir("out-init-ar");
    let e = train(&Job { out: &ar_out, decoder: Decoder::Ar, preset: &short, init: Some(&w), ..job }, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("weights.bin") && e.contains("--init"), "{e}");
    let _ = std::fs::remove_dir_all(&out2);
    let _ = std::fs::remove_dir_all(&ar_out);

    // The weights drive the evaluation harness through --policy/--weights.
    let choice = PolicyChoice::parse("hybrid", Some("mask"), w.to_str()).unwrap();
    let inst = vla_lab::tasks::find(Suite::Goal, 1).unwrap().instance(0).unwrap();
    let mut p = choice.make().unwrap();
    let r = vla_lab::eval::run_episode(&inst, p.as_mut(), Default::default(), 7, &mut |_| {});
    assert!(r.error.is_none() && r.steps > 0, "{r:?}");
    assert_eq!(p.name(), "hybrid-mask");

    // Bad weight files are refused with the file named.
    let bytes = std::fs::read(&w).unwrap();
    let cut = out.join("cut.bin");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = PolicyChoice::parse("hybrid", None, cut.to_str()).unwrap_err().to_string();
    assert!(e.contains("cut.bin") && e.contains("truncated"), "{e}");
    let e = PolicyChoice::parse("ar", None, w.to_str()).unwrap_err().to_string();
    assert!(e.contains("holds a `hybrid` model"), "{e}");
    let e = PolicyChoice::parse("hybrid", Some("sometimes"), w.to_str()).unwrap_err().to_string();
    assert!(e.contains("--cot") && e.contains("sometimes"), "{e}");
    let e = PolicyChoice::parse("expert", None, w.to_str()).unwrap_err().to_string();
    assert!(e.contains("--weights"), "{e}");
    let _ = std::fs::remove_dir_all(&data);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn the_committed_weights_load_and_decide() {
    for d in Decoder::ALL {
        let w = vla_lab::policy::vla::load_weights(d, None).unwrap_or_else(|e| panic!("{}: {e}", d.name()));
        assert!(w.to_bytes().len() <= 4 << 20, "{}: weights over 4 MB", d.name());
        let e = Engine::new(w);
        let a = &e.weights().config.arch;
        let img = vec![128u8; a.image * a.image * 3];
        let wrist = vec![128u8; a.wrist * a.wrist * 3];
        let instr = e.weights().config.instr_vocab.encode("open the top drawer of the cabinet");
        let dec = e.decide(&Inputs { image: &img, wrist: &wrist, instr: &instr, proprio: [0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 0.08] }, CotMode::Full, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
        assert_eq!(dec.bins.len(), a.chunk * ACTION_DIM);
        assert_eq!(d.has_cot(), !dec.cot.is_empty());
    }
    // The RL-aligned hybrid beside the SFT one: the same architecture, its GRPO record inside.
    let rl = vla_lab::policy::vla::load_weights(Decoder::Hybrid, Some(vla_lab::policy::vla::asset_path("assets/policy/hybrid-grpo/weights.bin").to_str().unwrap())).unwrap();
    assert!(rl.to_bytes().len() <= 4 << 20);
    assert!(rl.config.training["grpo"]["command"].as_str().unwrap().starts_with("vla-lab train grpo --init "), "{}", rl.config.training);
    let sft = vla_lab::policy::vla::load_weights(Decoder::Hybrid, Some(vla_lab::policy::vla::asset_path("assets/policy/hybrid-12ep/weights.bin").to_str().unwrap())).unwrap();
    assert_eq!(rl.config.arch, sft.config.arch);
    assert_ne!(rl.tensors, sft.tensors);
}

/// `train sft --backend wgpu`: burn's wgpu backend (here Mesa's lavapipe, a CPU Vulkan device,
/// which `.ci/setup` installs) trains the tiny preset as the CPU backend does: from the same
/// initial weights and batches every step's loss is the CPU run's within a thousandth (measured
/// on lavapipe: within 1e-6, the kernels' summation order), the loss falls, and the weights it
/// writes load and decide.
#[test]
fn the_wgpu_backend_trains_the_tiny_preset_as_the_cpu_backend_does() {
    let data = temp_dir("wgpu-data");
    let jobs = [
        EpisodeJob::nominal(Suite::Goal, 1, 50, 1),
        EpisodeJob::nominal(Suite::Object, 0, 50, 2),
    ];
    dataset::write(&data, &jobs, 2, "test", &|_| {}).unwrap();
    let preset = Preset { epochs: 4, ..Preset::named("tiny").unwrap() };
    let losses = |backend: Backend| {
        let out = temp_dir(&format!("wgpu-out-{}", backend.name()));
        let job = Job { data: &data, out: &out, decoder: Decoder::Hybrid, preset: &preset, seed: 0, threads: 2, command: "test", init: None, checkpoint_every: 0, backend };
        let mut steps = Vec::new();
        let t = train(&job, &mut |s| steps.push(s.loss)).unwrap_or_else(|e| panic!("{}: {e}", backend.name()));
        let w = Weights::load(&out.join("weights.bin")).unwrap();
        let _ = std::fs::remove_dir_all(&out);
        (steps, t, w)
    };
    let (cpu, cpu_run, _) = losses(Backend::Cpu);
    let (gpu, gpu_run, w) = losses(Backend::Wgpu);
    assert_eq!(cpu.len(), gpu.len());
    assert!(cpu.len() >= 8, "the test needs a few steps, has {}", cpu.len());
    for (k, (c, g)) in cpu.iter().zip(&gpu).enumerate() {
        assert!((c - g).abs() <= 1e-3 * c, "step {k}: cpu {c} wgpu {g} (cpu {cpu:?}, wgpu {gpu:?})");
    }
    assert!(gpu_run.last_epoch_loss < 0.8 * gpu_run.first_epoch_loss, "wgpu: loss {} -> {}", gpu_run.first_epoch_loss, gpu_run.last_epoch_loss);
    eprintln!("cpu {:?}\nwgpu {:?}\nepoch loss cpu {} -> {}, wgpu {} -> {}", cpu, gpu, cpu_run.first_epoch_loss, cpu_run.last_epoch_loss, gpu_run.first_epoch_loss, gpu_run.last_epoch_loss);
    let e = Engine::new(w);
    let a = &e.weights().config.arch;
    let (img, wrist) = (vec![128u8; a.image * a.image * 3], vec![128u8; a.wrist * a.wrist * 3]);
    let instr = e.weights().config.instr_vocab.encode("press the button");
    let d = e.decide(&Inputs { image: &img, wrist: &wrist, instr: &instr, proprio: [0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 0.08] }, CotMode::Full, 0.0, &mut Rng::new(0), &mut |_| {}).unwrap();
    assert_eq!(d.bins.len(), a.chunk * ACTION_DIM);
    let _ = std::fs::remove_dir_all(&data);
}
