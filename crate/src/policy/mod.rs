//! The VLA policy (the policy issue builds the model here). For now: its discrete inputs and
//! outputs, which need no network: the word vocabularies of the instructions and the chains of
//! thought, and the quantisation of actions into bins ([`tokens`]).

pub mod tokens;
