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
      milliseconds per control tick of the default scene; last line `ms_per_tick=<x> ticks_per_s=<y>`";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("vla-lab: {e}\n\n{USAGE}");
            ExitCode::from(2)
        }
    }
}

fn run(args: &[String]) -> Result<()> {
    let (cmd, rest) = args.split_first().ok_or_else(|| Error::invalid("command", "", "missing"))?;
    match cmd.as_str() {
        "scene" => scene(&Flags::parse(rest, &["--scenario", "--seed", "--ticks"], &["--hash"])?),
        "bench" => {
            let (what, rest) = rest.split_first().ok_or_else(|| Error::invalid("bench target", "", "missing; expected: physics"))?;
            let flags = Flags::parse(rest, &["--ticks"], &[])?;
            match what.as_str() {
                "physics" => bench_physics(&flags),
                other => Err(Error::invalid("bench target", other, "expected: physics")),
            }
        }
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
        other => Err(Error::invalid("command", other, "expected one of: scene, bench, golden, help")),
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

    fn number<T: std::str::FromStr>(&self, name: &str, default: T) -> Result<T> {
        match self.value(name) {
            None => Ok(default),
            Some(v) => v.parse().map_err(|_| Error::invalid(name, v, "expected a non-negative whole number")),
        }
    }
}
