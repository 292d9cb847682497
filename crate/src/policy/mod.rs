//! The VLA policy: DeepThinkVLA's hybrid-attention decoder and its autoregressive baselines.
//!
//! - [`tokens`]: word vocabularies (instructions, CoT) and action bins.
//! - [`layout`]: the token sequence and the attention mask of each decoder.
//! - [`weights`]: the configuration and the weight file (all targets).
//! - `gpu` (wasm only): the same forward pass on WebGPU compute kernels of our own, in the page.
//! - [`infer`]: the CPU inference engine with a KV cache (natively and in the page).
//! - `fused` (native only): softmax and SiLU fused, with their backward, for training on the CPU.
//! - `model`, `train` and `grpo` (native only): the same network in burn, supervised fine-tuning,
//!   and the RL stage (GRPO in the simulator).
//! - [`vla`]: the evaluation harness's `Policy` for the trained models.
//! - [`bench`]: the decoding benchmark, natively and in wasm.

pub mod bench;
#[cfg(not(target_arch = "wasm32"))]
pub mod fused;
#[cfg(target_arch = "wasm32")]
pub mod gpu;
#[cfg(not(target_arch = "wasm32"))]
pub mod grpo;
pub mod infer;
pub mod layout;
#[cfg(not(target_arch = "wasm32"))]
pub mod model;
#[cfg(not(target_arch = "wasm32"))]
pub mod probe;
pub mod tokens;
#[cfg(not(target_arch = "wasm32"))]
pub mod train;
pub mod vla;
pub mod weights;
