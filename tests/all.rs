//! All integration tests, linked into one binary so that libtorch is linked once.
mod bench;
mod cli;
mod config;
mod crew;
mod env;
mod fuzz;
mod gae;
mod golden;
mod memory;
#[cfg(feature = "mpi")]
mod mpi;
mod policy;
mod ppo;
mod precision;
mod racetrack;
mod rrd;
mod tasks;
mod train;
mod urdf;
