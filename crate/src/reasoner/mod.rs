//! VLA-Reasoner (the reasoner issue): test-time search around the policy's proposal. So far only
//! its action prior, [`kde`]; the world model, value, search and injection are still to come.

pub mod kde;
