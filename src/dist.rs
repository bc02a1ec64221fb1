//! Data-parallel training across processes: the few collective operations the trainer needs,
//! behind one small trait. A run without MPI uses [`Single`], whose collectives are no-ops;
//! with the `mpi` feature and a launch under `mpirun`, [`world`] returns an MPI communicator.
//! Every rank must call the same collectives in the same order, or the job hangs; the trainer
//! keeps every decision that gates a collective (skips, early stops, signals) identical on all
//! ranks by computing it from reduced values.
#[cfg(feature = "mpi")]
mod mpi;

/// The collectives of one group of ranks.
pub trait Comm {
    /// This process's rank, from 0.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// Replaces `buf` on every rank by its element-wise sum over all ranks.
    fn allreduce_sum(&self, buf: &mut [f64]);
    /// Replaces `buf` on every rank by its element-wise maximum over all ranks.
    fn allreduce_max(&self, buf: &mut [f64]);
    /// Copies rank 0's `buf` into every other rank's (same length on all ranks).
    fn broadcast(&self, buf: &mut [f32]);
    /// Rank 0 gets every rank's bytes, in rank order; the other ranks get an empty list.
    fn gather_bytes(&self, bytes: &[u8]) -> Vec<Vec<u8>>;
    /// Every rank's `x`, in rank order, on every rank.
    fn allgather_u64(&self, x: u64) -> Vec<u64>;
    /// Ends every rank of the job with exit code `code`.
    fn abort(&self, code: i32) -> !;
}

/// The one-process group: every collective is the identity.
pub struct Single;

impl Comm for Single {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn allreduce_sum(&self, _buf: &mut [f64]) {}
    fn allreduce_max(&self, _buf: &mut [f64]) {}
    fn broadcast(&self, _buf: &mut [f32]) {}
    fn gather_bytes(&self, bytes: &[u8]) -> Vec<Vec<u8>> {
        vec![bytes.to_vec()]
    }
    fn allgather_u64(&self, x: u64) -> Vec<u64> {
        vec![x]
    }
    fn abort(&self, code: i32) -> ! {
        std::process::exit(code)
    }
}

/// How many ranks of `comm` run on this machine, this one included: those on the same
/// kernel (by its boot id, which containers on one host share), else with the same host
/// name. A collective: every rank must call it.
pub fn ranks_on_this_machine(comm: &dyn Comm) -> usize {
    if comm.size() == 1 {
        return 1;
    }
    let id = std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .or_else(|_| std::fs::read_to_string("/proc/sys/kernel/hostname"))
        .unwrap_or_default();
    // The same binary on every rank, so std's hasher (fixed keys) agrees across them.
    let mut hasher = std::hash::DefaultHasher::new();
    std::hash::Hash::hash(id.trim(), &mut hasher);
    let key = std::hash::Hasher::finish(&hasher);
    comm.allgather_u64(key)
        .iter()
        .filter(|&&k| k == key)
        .count()
}

/// The number of ranks an MPI launcher (OpenMPI or MPICH) started, when it started this
/// process.
pub fn launched_ranks() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE"]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.parse().ok())
}

/// The communicator of this process: MPI's world under `mpirun` with the `mpi` feature,
/// otherwise [`Single`]. Started under `mpirun` without the feature, it is an error, since
/// each rank would silently train its own copy.
pub fn world() -> anyhow::Result<Box<dyn Comm>> {
    if launched_ranks().unwrap_or(1) <= 1 {
        return Ok(Box::new(Single));
    }
    #[cfg(feature = "mpi")]
    {
        mpi::MpiComm::init()
    }
    #[cfg(not(feature = "mpi"))]
    {
        Err(crate::error::input_error(
            "started by mpirun, but this gruppo was built without the `mpi` feature \
             (build it with `make deps MPI=1 build`)",
        ))
    }
}
