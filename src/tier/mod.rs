//! The tiers: what turns a scene into the outputs of the simulated instruments, at
//! their rates. [`core`] is the contract the adapters drive ([`core::Tier`], its
//! [`core::Output`]s and errors); [`dem`] is the DEM tier ([`dem::Simulation`]), [`ndt`]
//! the continuum tier; `select::tier_for` picks one for a scene.

pub mod core;
pub mod dem;
pub mod ndt;
pub(crate) mod select;
pub mod time_step;
pub mod warnings;
