//! [`Comm`] over MPI's world communicator (rsmpi). MPI is finalized when the communicator is
//! dropped, at the end of training.
use mpi::collective::SystemOperation;
use mpi::datatype::PartitionMut;
use mpi::environment::Universe;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use mpi::Count;

use super::Comm;

/// MPI's world, and the universe whose drop finalizes MPI.
pub struct MpiComm {
    world: SimpleCommunicator,
    _universe: Universe,
}

impl MpiComm {
    /// Initializes MPI (once per process).
    pub fn init() -> anyhow::Result<Box<dyn Comm>> {
        let universe =
            ::mpi::initialize().ok_or_else(|| anyhow::anyhow!("MPI was already initialized"))?;
        Ok(Box::new(Self {
            world: universe.world(),
            _universe: universe,
        }))
    }

    fn reduce(&self, buf: &mut [f64], op: SystemOperation) {
        let send = buf.to_vec();
        self.world.all_reduce_into(&send[..], buf, op);
    }
}

impl Comm for MpiComm {
    fn rank(&self) -> usize {
        self.world.rank() as usize
    }
    fn size(&self) -> usize {
        self.world.size() as usize
    }
    fn allreduce_sum(&self, buf: &mut [f64]) {
        self.reduce(buf, SystemOperation::sum());
    }
    fn allreduce_max(&self, buf: &mut [f64]) {
        self.reduce(buf, SystemOperation::max());
    }
    fn broadcast(&self, buf: &mut [f32]) {
        self.world.process_at_rank(0).broadcast_into(buf);
    }
    fn gather_bytes(&self, bytes: &[u8]) -> Vec<Vec<u8>> {
        let root = self.world.process_at_rank(0);
        let len = bytes.len() as Count;
        if self.rank() != 0 {
            root.gather_into(&len);
            root.gather_varcount_into(bytes);
            return Vec::new();
        }
        let mut counts = vec![0 as Count; self.size()];
        root.gather_into_root(&len, &mut counts[..]);
        let displs: Vec<Count> = counts
            .iter()
            .scan(0, |acc, &c| {
                let d = *acc;
                *acc += c;
                Some(d)
            })
            .collect();
        let mut all = vec![0u8; counts.iter().sum::<Count>() as usize];
        {
            let mut part = PartitionMut::new(&mut all[..], &counts[..], &displs[..]);
            root.gather_varcount_into_root(bytes, &mut part);
        }
        counts
            .iter()
            .zip(&displs)
            .map(|(&c, &d)| all[d as usize..(d + c) as usize].to_vec())
            .collect()
    }
    fn allgather_u64(&self, x: u64) -> Vec<u64> {
        let mut all = vec![0u64; self.size()];
        self.world.all_gather_into(&x, &mut all[..]);
        all
    }
    fn abort(&self, code: i32) -> ! {
        self.world.abort(code)
    }
}
