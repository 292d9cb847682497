//! vla-lab: a browser lab in which a small vision-language-action policy drives a simulated arm on a
//! rapier3d tabletop, and test-time reasoning methods can be switched, tuned and measured.
//!
//! The same crate builds natively (CLI: scenes, benchmarks, later training and evaluation) and to
//! wasm (the page, headless tests). `web` is the only module that knows about JavaScript.
//!
//! Modules, in the order of one control tick (`../shared/DESIGN.md`):
//! - [`scene`]: the rapier3d world (table, 7-joint arm with a parallel-jaw gripper, objects), the
//!   7-D action interface and its inverse kinematics, snapshots and trajectory hashes;
//! - [`observe`]: what the policy sees: a deterministic CPU renderer and proprioception;
//! - [`tasks`]: the four LIBERO-like suites, their success predicates and fixed initial states;
//! - [`expert`]: the scripted demonstrator and its chain of thought;
//! - [`eval`]: the `Policy` trait, the evaluation harness and its JSON report;
//! - [`policy`]: the trained decoders (DeepThinkVLA's hybrid, AR, AR-CoT): burn training, the CPU
//!   engine, the page's WebGPU kernels;
//! - [`reasoner`]: VLA-Reasoner's search around a policy (KDE prior, world models, value, MCTS,
//!   injection);
//! - [`run`]: one evaluation run (policy stack, episodes, report settings), shared by the CLI and
//!   the page's evaluation worker;
//! - [`dataset`]: the demonstration dataset's on-disk format;
//! - [`video`]: rollout frames as PNG with the instruction and the chain of thought;
//! - [`bench`]: figures for the physics benchmark, shared by the CLI and the wasm build;
//! - [`numeric`] and [`mathx`]: what the policy and the reasoner share (the sealed tensor file,
//!   half precision, activations, image patches) and the platform-independent transcendentals.

// The library has no unsafe code and may not gain any (the workspace only denies it, for the
// binary's one allocator option).
#![forbid(unsafe_code)]

#[cfg(not(any(feature = "determinism", feature = "allow-nondeterminism")))]
compile_error!(
    "vla-lab needs rapier's enhanced-determinism (the default feature `determinism`): the same seed \
     must give the same trajectory natively and in wasm. Only the benchmark that measures its cost \
     may build without it, with `--no-default-features --features allow-nondeterminism`."
);

pub mod bench;
pub mod clock;
// Native only: files on disk (the page neither writes datasets nor videos).
#[cfg(not(target_arch = "wasm32"))]
pub mod dataset;
pub mod error;
pub mod eval;
pub mod expert;
pub mod golden;
pub mod mathx;
pub mod numeric;
pub mod observe;
pub mod par;
pub mod policy;
pub mod reasoner;
pub mod rng;
pub mod run;
pub mod scene;
pub mod tasks;
#[cfg(not(target_arch = "wasm32"))]
pub mod video;

#[cfg(target_arch = "wasm32")]
pub mod viewer;
#[cfg(target_arch = "wasm32")]
mod web;

pub use error::{Error, Result};
