//! Parallel execution that is not DEM-specific: the thread team and its disjoint-write
//! helpers ([`team`]), and the one pool builder ([`pool`]).

pub mod pool;
pub mod team;
