//! Communication between the processes (ranks) of a run split into domains
//! ([`crate::dem::domain`]): the few collective operations the decomposition needs, as a
//! trait, so that the DEM core never sees MPI. [`Serial`] is the one-process case (every
//! operation a no-op or the identity); the MPI adapter (`ranks::mpi`, behind the cargo
//! feature `mpi`) implements it over OpenMPI.

/// The collective operations of a domain decomposition along one axis. Every rank must
/// call the same operations in the same order (they block until all have).
pub trait Comm: Send {
    /// This process's rank, 0-based.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// Sends `to_lower` to rank - 1 and `to_upper` to rank + 1, and returns what those
    /// two sent here: (from the lower rank, from the upper rank), empty where there is
    /// no such neighbour.
    fn shift(&mut self, to_lower: &[u8], to_upper: &[u8]) -> (Vec<u8>, Vec<u8>);
    /// Element-wise sum over the ranks, in place, the same on every rank.
    fn sum(&mut self, v: &mut [f64]);
    /// Element-wise maximum over the ranks, in place, the same on every rank.
    fn max(&mut self, v: &mut [f64]);
    /// Every rank's `mine`, on every rank, in rank order.
    fn all_gather(&mut self, mine: &[u8]) -> Vec<Vec<u8>>;
    /// Every rank's `mine` on rank 0, in rank order; empty on the other ranks.
    fn gather(&mut self, mine: &[u8]) -> Vec<Vec<u8>>;
}

/// One process: no neighbours, reductions are the identity.
#[derive(Clone, Copy, Debug, Default)]
pub struct Serial;

impl Comm for Serial {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn shift(&mut self, _: &[u8], _: &[u8]) -> (Vec<u8>, Vec<u8>) {
        (Vec::new(), Vec::new())
    }
    fn sum(&mut self, _: &mut [f64]) {}
    fn max(&mut self, _: &mut [f64]) {}
    fn all_gather(&mut self, mine: &[u8]) -> Vec<Vec<u8>> {
        vec![mine.to_vec()]
    }
    fn gather(&mut self, mine: &[u8]) -> Vec<Vec<u8>> {
        vec![mine.to_vec()]
    }
}
