//! The simulated instruments: the laser line profiler ([`laser`], the KEYENCE LJ-V7080
//! of the paper) and the DEM's time-averaged internal velocity profiles ([`velocity`],
//! paper Sec. IV B).

pub mod laser;
pub mod velocity;
