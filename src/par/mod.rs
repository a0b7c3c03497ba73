//! Parallel execution that is not DEM-specific: the thread team and its disjoint-write
//! helpers ([`team`]), the one pool builder ([`pool`]), and the communication trait of a
//! run split over processes ([`comm`]).

pub mod comm;
pub mod pool;
pub mod team;
