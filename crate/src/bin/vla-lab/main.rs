//! The native command line, `vla-lab <command> [flags]`, on clap: one file per command group
//! beside this one (`scene`, `bench`, `eval`, `data`, `train`, `weights`), the shared flag groups in `args`.
//! A flag clap cannot parse, or a value the lab refuses, prints a message naming the flag and
//! exits with status 2; any other failure exits 1; nothing panics on user input.

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use std::process::ExitCode;
use vla_lab::{Error, Result};

/// mimalloc, told never to hand freed memory back to the kernel: a training step frees and
/// reallocates the same large tensors every step, and glibc's malloc (or mimalloc's default
/// purge) gave them back and paid a page fault per 4 KB to get them again, a fifth of the step
/// (README, *Training speed*). The process keeps its peak footprint instead.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc v3's mimalloc.h (the 16th option; libmimalloc-sys names no
/// constant for it). A test checks the index by its default, 1000 ms.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Turns mimalloc's purging off (`MIMALLOC_PURGE_DELAY=-1`, without needing the variable set).
#[allow(unsafe_code)]
fn keep_freed_memory() {
    // SAFETY: mi_option_set only stores an integer in mimalloc's option table; it is safe to call
    // at any time from any thread, and this runs first thing in main.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) };
}

mod args;
mod bench;
mod data;
mod eval;
mod scene;
mod train;
mod weights;

/// vla-lab: a small vision-language-action policy on a simulated tabletop arm, DeepThinkVLA's
/// hybrid decoder and VLA-Reasoner's test-time search; training, evaluation and benchmarks.
#[derive(Debug, Parser)]
#[command(name = "vla-lab", version, args_override_self = true, after_help = "Every command's figures and their costs: README.md.")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// run a scripted scenario; with --hash the last line is `hash=<hex> lifted=<true|false>`
    Scene(scene::SceneArgs),
    /// the cross-platform golden files the native and wasm tests check: prints the pick file;
    /// --write regenerates all four
    Golden(scene::GoldenArgs),
    /// the suites, tasks, instructions and step limits
    Tasks(scene::TasksArgs),
    /// benchmarks that print figures; each one's last line is `name=<value> ...`
    #[command(subcommand)]
    Bench(bench::Bench),
    /// one episode; the last line is `success=<bool> steps=<n> hash=<hex>`; --trace prints every tick
    Episode(eval::EpisodeArgs),
    /// run episodes on the fixed (held-out) initial states, or with --initial-states demonstration
    /// on the first demonstration states (training fit); prints the per-task table, writes the
    /// JSON report. --reasoner on wraps a trained decoder in VLA-Reasoner's search (defaults: α
    /// 0.6, depth 1, k 4 of N 4 samples of the policy's own distribution, the gate at 0, every 8
    /// ticks, c 1/√2, learned world model, image value; before the thirteenth session of
    /// 2026-12-23: depth 2, N 64, residual expansion ×0.3 of the task's KDE bandwidth, no gate)
    Eval(eval::EvalArgs),
    /// the policy alone and reasoner variants on the same episodes (paired): Fig. 5 and Fig. 6
    #[command(subcommand)]
    Sweep(eval::Sweep),
    /// join the reports of every shard of one evaluation into the report the unsharded run writes
    /// (refuses shards of other settings, a shard twice or a missing one); prints its table
    Merge(eval::MergeArgs),
    /// the paired difference of evaluation reports over the same episodes, by suite and over all
    /// (each report's rate with its Wilson interval, won and lost); --minus subtracts another
    /// pair's (a difference in differences), --split also compares within the episodes a third
    /// report succeeded in and within those it failed, --and pools more pairs (per episode and
    /// across the pairs); the last line is `delta=<pp> lo=<pp> hi=<pp> n=<episodes>`
    Compare(eval::CompareArgs),
    /// did a GRPO run raise the success of the rollouts it trained on? Its log read back: the
    /// rollouts' success by quarter of the updates, then task by task the second half against the
    /// first; the last line of each run is `trend=<pp> lo=<pp> hi=<pp> tasks=<k>`
    GrpoTrend(train::GrpoTrendArgs),
    /// write the demonstration dataset (expert episodes with both views, CoT, clean labels; failure
    /// rollouts) on the demonstration initial states, never the evaluation's; --noise is the σ
    /// added to the executed actions (DART)
    Demos(data::DemosArgs),
    /// a dataset: check it, probe a decoder on it, add takeover episodes to it
    #[command(subcommand)]
    Data(data::Data),
    /// train the policy (sft, grpo) or the reasoner's parts (world-model, value, kde)
    #[command(subcommand)]
    Train(train::Train),
    /// a decoder's weight file: convert it to another value type (the page's int8 copy)
    #[command(subcommand)]
    Weights(weights::WeightsCmd),
}

/// The parser: every flag that takes a value takes a negative number too (so `--seed -1` is
/// refused by the seed's own parser, which names it, rather than read as an unknown flag), and a
/// command group given no command says so (rather than printing its help alone).
fn command() -> clap::Command {
    fn settle(c: clap::Command) -> clap::Command {
        let c = c.mut_args(|a| if a.get_action().takes_values() { a.allow_negative_numbers(true) } else { a });
        let c = if c.has_subcommands() { c.arg_required_else_help(false).subcommand_required(true) } else { c };
        c.mut_subcommands(settle)
    }
    settle(Cli::command())
}

fn run(command: &Command) -> Result<()> {
    match command {
        Command::Scene(a) => scene::scene(a),
        Command::Golden(a) => scene::golden(a),
        Command::Tasks(a) => scene::tasks(a),
        Command::Bench(b) => bench::run(b),
        Command::Episode(a) => eval::episode(a),
        Command::Eval(a) => eval::eval(a),
        Command::Sweep(s) => eval::sweep(s),
        Command::Merge(a) => eval::merge(a),
        Command::Compare(a) => eval::compare(a),
        Command::GrpoTrend(a) => train::grpo_trend(a),
        Command::Demos(a) => data::demos(a),
        Command::Data(d) => data::run(d),
        Command::Train(t) => train::run(t),
        Command::Weights(w) => weights::run(w),
    }
}

/// The usage line of the (sub)command `matches` ran, e.g. `Usage: vla-lab train sft [OPTIONS]`.
fn usage(cmd: &mut clap::Command, matches: &clap::ArgMatches) -> String {
    let (mut c, mut m) = (cmd, matches);
    while let Some((name, sub)) = m.subcommand() {
        if c.find_subcommand(name).is_none() {
            break;
        }
        c = c.find_subcommand_mut(name).expect("found just above");
        m = sub;
    }
    let path = c.get_bin_name().unwrap_or("vla-lab").to_string();
    format!("{}\n\nFor more information, try '{path} --help'.", c.render_usage())
}

fn main() -> ExitCode {
    keep_freed_memory();
    let mut cmd = command();
    cmd.build();
    let matches = cmd.clone().try_get_matches().unwrap_or_else(|e| e.exit());
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    match run(&cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ Error::InvalidArgument { .. }) => {
            eprintln!("vla-lab: {e}\n\n{}", usage(&mut cmd, &matches));
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("vla-lab: {e}");
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[allow(unsafe_code)]
    fn the_allocator_option_set_is_the_purge_delay_and_it_is_off() {
        // SAFETY: reading an option is an integer load from mimalloc's table.
        let get = || unsafe { libmimalloc_sys::mi_option_get(super::PURGE_DELAY) };
        assert_eq!(get(), 1000, "option {} is not mimalloc v3's purge delay (default 1000 ms)", super::PURGE_DELAY);
        super::keep_freed_memory();
        assert_eq!(get(), -1);
    }
}
