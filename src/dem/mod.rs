//! The DEM core: grains, contacts, neighbours, integrator, base and pile building, in
//! the paper's dimensionless units (largest grain diameter d = 1, its mass m = 1,
//! gravity g = 1, time unit sqrt(d/g)). It knows nothing of ROS, scenes or bags; the
//! adapters around it convert units and carry the outputs.

pub mod base;
pub mod codec;
pub mod contact;
pub mod dim;
pub mod domain;
pub mod grains;
pub mod layout;
pub mod neighbours;
pub mod pile;
pub mod snapshot;
pub mod state;
pub mod step;
pub mod world;

pub use dim::{Dim, Dim2, Dim3};
pub use grains::{GrainInit, Grains, Kind};
pub use world::{BlowUp, BlowUpKind, World};
