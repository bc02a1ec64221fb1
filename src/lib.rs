//! gruppo: a recurrent PPO trainer for MuJoCo robots.
//!
//! Data flows model → [`sim`] → [`env`](mod@env) → [`vec_env`] → [`rollout`] → [`ppo`] →
//! [`checkpoint`]; [`train`] runs the loop and [`eval`] scores policies. See
//! docs/ARCHITECTURE.md.
pub mod adam;
pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod collada;
pub mod config;
pub mod crew;
pub mod dist;
pub mod env;
pub mod error;
pub mod eval;
pub mod export;
pub mod gru;
pub mod memory;
pub mod mesh;
pub mod normalizer;
pub mod onnx;
pub mod output;
pub mod plot;
pub mod policy;
pub mod ppo;
pub mod precision;
pub mod regress;
pub mod rollout;
pub mod rrd;
pub mod sim;
mod slices;
pub mod train;
pub mod urdf;
pub mod vec_env;
