//! The one place that builds worker thread pools, so that every command and node
//! counts threads the same way and fails with the same words.

/// A pool could not be started.
#[derive(Debug, thiserror::Error)]
#[error("starting {threads} worker thread(s): {source}")]
pub struct PoolError {
    /// Threads asked for (0: one per core).
    pub threads: usize,
    /// What rayon said.
    #[source]
    pub source: rayon::ThreadPoolBuildError,
}

/// A pool of `threads` workers (0: one per core, rayon's default).
pub fn pool(threads: usize) -> Result<rayon::ThreadPool, PoolError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|source| PoolError { threads, source })
}

/// Runs `f` on a pool of `threads` workers (0: one per core).
pub fn in_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> Result<R, PoolError> {
    Ok(pool(threads)?.install(f))
}
