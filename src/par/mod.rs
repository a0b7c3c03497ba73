//! Parallel execution that is not DEM-specific: the thread team and its disjoint-write
//! helpers ([`team`]).

pub mod team;
