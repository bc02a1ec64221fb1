//! All integration tests, linked into one binary so that libtorch is linked once.
mod bench;
mod cli;
mod config;
mod crew;
mod env;
mod export;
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

/// The path of `rel` in this repository, read at run time: a test binary that another
/// checkout built into a shared target dir (and that cargo then finds fresh) would otherwise
/// look in that checkout, which may be gone.
/// Leaked, so that it stands where a `concat!` literal stood (a few short strings per run).
pub fn repo(rel: &str) -> &'static str {
    let root = std::env::var("CARGO_MANIFEST_DIR")
        .unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string());
    format!("{root}/{rel}").leak()
}
