//! The processes of a run that `mpirun` started: whether this build can take part, and
//! the communicator the decomposition ([`crate::dem::domain`]) talks through.
//!
//! A build without the cargo feature `mpi` refuses to run as one of several ranks
//! (`OMPI_COMM_WORLD_SIZE` or `PMI_SIZE` above 1), since each rank would then simulate
//! the whole pile on its own and write the same bag. With the feature, [`init`] starts
//! MPI when there are several ranks; a single process never touches MPI, so the MPI
//! build on one rank runs as the threaded build does.

#[cfg(feature = "mpi")]
mod mpi;

use crate::par::comm::Comm;
use std::sync::OnceLock;

/// (rank, size) of this process once [`init`] ran.
static WORLD: OnceLock<(usize, usize)> = OnceLock::new();

/// The number of ranks `mpirun` (or another launcher) started, from its environment;
/// 1 without one.
pub fn launched_size() -> usize {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE"]
        .iter()
        .find_map(|k| std::env::var(k).ok()?.trim().parse().ok())
        .unwrap_or(1)
}

/// Keeps MPI up while it lives (finalized when dropped).
pub struct Guard {
    #[cfg(feature = "mpi")]
    _universe: Option<::mpi::environment::Universe>,
}

/// Joins the run's ranks: starts MPI when several were launched (MPI build), refuses
/// them in a build without MPI. Call once, at the start of `main`.
pub fn init() -> Result<Guard, String> {
    let n = launched_size();
    #[cfg(not(feature = "mpi"))]
    {
        if n > 1 {
            return Err(format!(
                "built without MPI support: cargo build --features mpi (this process is one \
                 of {n} that mpirun started, and would simulate the whole pile alone)"
            ));
        }
        let _ = WORLD.set((0, 1));
        Ok(Guard {})
    }
    #[cfg(feature = "mpi")]
    {
        if n <= 1 {
            let _ = WORLD.set((0, 1));
            return Ok(Guard { _universe: None });
        }
        let (universe, rank, size) = mpi::start()?;
        let _ = WORLD.set((rank, size));
        Ok(Guard {
            _universe: Some(universe),
        })
    }
}

/// This process's rank (0 before [`init`] or in one process).
pub fn rank() -> usize {
    WORLD.get().map_or(0, |w| w.0)
}

/// Number of ranks (1 before [`init`] or in one process).
pub fn size() -> usize {
    WORLD.get().map_or(1, |w| w.1)
}

/// Whether this process writes the outputs (rank 0).
pub fn is_root() -> bool {
    rank() == 0
}

/// The communicator of all ranks, when there are several.
pub fn comm() -> Option<Box<dyn Comm>> {
    if size() <= 1 {
        return None;
    }
    #[cfg(feature = "mpi")]
    {
        Some(Box::new(mpi::World::new()))
    }
    #[cfg(not(feature = "mpi"))]
    {
        None
    }
}

/// Ends every rank at once after an error on this one (others may wait in a collective
/// operation that this one will never join); returns in one process.
pub fn abort_others(code: i32) {
    #[cfg(feature = "mpi")]
    if size() > 1 {
        mpi::abort(code);
    }
    let _ = code;
}
