//! The MPI adapter of [`Comm`] (cargo feature `mpi`, rsmpi over OpenMPI): neighbour
//! exchanges by blocking sends ordered by rank parity (no deadlock along the chain of
//! slabs), reductions and gathers as MPI collectives. Every buffer goes with one leading
//! byte: an empty Rust slice points at address 1, which OpenMPI reads as
//! `MPI_IN_PLACE`.

use crate::par::comm::Comm;
use ::mpi::Count;
use ::mpi::collective::SystemOperation;
use ::mpi::datatype::PartitionMut;
use ::mpi::environment::Universe;
use ::mpi::topology::SimpleCommunicator;
use ::mpi::traits::*;

/// Starts MPI (serialized threading: one thread at a time calls it) and returns the
/// universe with this process's rank and the number of ranks.
pub(super) fn start() -> Result<(Universe, usize, usize), String> {
    let (universe, _) = ::mpi::initialize_with_threading(::mpi::Threading::Serialized)
        .ok_or_else(|| "MPI was already started in this process".to_string())?;
    let w = universe.world();
    let (rank, size) = (w.rank() as usize, w.size() as usize);
    Ok((universe, rank, size))
}

/// Aborts every rank with `code`.
pub(super) fn abort(code: i32) {
    SimpleCommunicator::world().abort(code);
}

/// `MPI_COMM_WORLD` as a [`Comm`].
pub(super) struct World {
    comm: SimpleCommunicator,
}

// SAFETY: MPI runs with `Threading::Serialized`, and a `World` is used by one thread at a
// time (it lives in the simulation, whose steps run on one thread).
unsafe impl Send for World {}

impl World {
    pub(super) fn new() -> Self {
        World {
            comm: SimpleCommunicator::world(),
        }
    }

    /// Sends `buf` to `to` and receives from `from` along the chain, the even ranks
    /// sending first, the odd ones receiving first.
    fn pass(&self, buf: &[u8], to: Option<usize>, from: Option<usize>) -> Vec<u8> {
        let buf = padded(buf);
        let send = |to: usize| self.comm.process_at_rank(to as i32).send(&buf[..]);
        let recv = |from: usize| {
            let mut v = self.comm.process_at_rank(from as i32).receive_vec::<u8>().0;
            v.remove(0);
            v
        };
        if self.comm.rank() % 2 == 0 {
            if let Some(t) = to {
                send(t);
            }
            from.map(recv).unwrap_or_default()
        } else {
            let got = from.map(recv).unwrap_or_default();
            if let Some(t) = to {
                send(t);
            }
            got
        }
    }

    fn counts(&self, n: usize) -> Vec<Count> {
        let mut counts = vec![0 as Count; self.comm.size() as usize];
        self.comm.all_gather_into(&(n as Count), &mut counts[..]);
        counts
    }
}

/// `buf` after one leading byte.
fn padded(buf: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(buf.len() + 1);
    v.push(0);
    v.extend_from_slice(buf);
    v
}

/// The padded buffers of `flat`, `counts` long, without their leading bytes.
fn split(flat: Vec<u8>, counts: &[Count]) -> Vec<Vec<u8>> {
    let mut out = Vec::with_capacity(counts.len());
    let mut at = 0usize;
    for &c in counts {
        out.push(flat[at + 1..at + c as usize].to_vec());
        at += c as usize;
    }
    out
}

fn displacements(counts: &[Count]) -> Vec<Count> {
    counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect()
}

impl Comm for World {
    fn rank(&self) -> usize {
        self.comm.rank() as usize
    }

    fn size(&self) -> usize {
        self.comm.size() as usize
    }

    fn shift(&mut self, to_lower: &[u8], to_upper: &[u8]) -> (Vec<u8>, Vec<u8>) {
        let (r, n) = (self.rank(), self.size());
        let lower = r.checked_sub(1);
        let upper = (r + 1 < n).then_some(r + 1);
        let from_lower = self.pass(to_upper, upper, lower);
        let from_upper = self.pass(to_lower, lower, upper);
        (from_lower, from_upper)
    }

    fn sum(&mut self, v: &mut [f64]) {
        let mine = v.to_vec();
        self.comm
            .all_reduce_into(&mine[..], v, SystemOperation::sum());
    }

    fn max(&mut self, v: &mut [f64]) {
        let mine = v.to_vec();
        self.comm
            .all_reduce_into(&mine[..], v, SystemOperation::max());
    }

    fn all_gather(&mut self, mine: &[u8]) -> Vec<Vec<u8>> {
        let mine = &padded(mine)[..];
        let counts = self.counts(mine.len());
        let displs = displacements(&counts);
        let mut flat = vec![0u8; counts.iter().sum::<Count>() as usize];
        let mut part = PartitionMut::new(&mut flat[..], &counts[..], &displs[..]);
        self.comm.all_gather_varcount_into(mine, &mut part);
        split(flat, &counts)
    }

    fn gather(&mut self, mine: &[u8]) -> Vec<Vec<u8>> {
        let mine = &padded(mine)[..];
        let root = self.comm.process_at_rank(0);
        if self.comm.rank() != 0 {
            root.gather_into(&(mine.len() as Count));
            root.gather_varcount_into(mine);
            return Vec::new();
        }
        let mut counts = vec![0 as Count; self.comm.size() as usize];
        root.gather_into_root(&(mine.len() as Count), &mut counts[..]);
        let displs = displacements(&counts);
        let mut flat = vec![0u8; counts.iter().sum::<Count>() as usize];
        let mut part = PartitionMut::new(&mut flat[..], &counts[..], &displs[..]);
        root.gather_varcount_into_root(mine, &mut part);
        split(flat, &counts)
    }
}
