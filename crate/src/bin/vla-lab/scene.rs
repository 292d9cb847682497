//! `vla-lab scene`, `golden` and `tasks`: the scripted scene, the cross-platform golden file, the
//! benchmark's task list.

use vla_lab::Result;
use vla_lab::scene::scripted::{self, Scenario};

/// `vla-lab scene --scenario pick [--seed S] [--ticks N] [--hash]`.
#[derive(Debug, clap::Args)]
pub struct SceneArgs {
    /// the scripted scenario: pick
    #[arg(long, value_name = "NAME", required = true)]
    scenario: String,
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// control ticks to run
    #[arg(long, value_name = "N", default_value_t = scripted::PICK_TICKS)]
    ticks: u32,
    /// print the last line as `hash=<hex> lifted=<true|false>`
    #[arg(long)]
    hash: bool,
}

pub fn scene(a: &SceneArgs) -> Result<()> {
    let scenario: Scenario = a.scenario.parse()?;
    let r = scripted::rollout(scenario, a.seed, a.ticks)?;
    if a.hash {
        println!("{}", r.line());
    } else {
        println!("ticks={} lifted={}", r.ticks, r.lifted);
    }
    Ok(())
}

/// `vla-lab golden [--out FILE] [--write]`.
#[derive(Debug, clap::Args)]
pub struct GoldenArgs {
    /// write the pick file here instead of stdout
    #[arg(long, value_name = "FILE", conflicts_with = "write")]
    out: Option<String>,
    /// regenerate all four golden files under crate/tests/golden/ (pick hashes, the reasoner's
    /// search, the hybrid's decisions, the settings' bounds) from the committed weights
    #[arg(long)]
    write: bool,
}

pub fn golden(a: &GoldenArgs) -> Result<()> {
    if a.write {
        for path in vla_lab::golden::write_all(std::path::Path::new(env!("CARGO_MANIFEST_DIR")))? {
            println!("wrote {}", path.display());
        }
        return Ok(());
    }
    let text = vla_lab::golden::pick_file()?;
    match &a.out {
        Some(path) => crate::args::write_out(path, "--out", &text)?,
        None => print!("{text}"),
    }
    Ok(())
}

/// `vla-lab tasks [--json]`.
#[derive(Debug, clap::Args)]
pub struct TasksArgs {
    /// print `{"tasks": [{suite, task, instruction, max_steps}, ...]}`
    #[arg(long)]
    json: bool,
}

pub fn tasks(a: &TasksArgs) -> Result<()> {
    let all = vla_lab::tasks::all_tasks();
    if a.json {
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
