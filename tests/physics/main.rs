//! The `physics` test binary: what the tiers compute. The DEM core's analytic
//! invariants, the settled pile's angle of repose, regressions, every scene parameter
//! at the ends of its range, the continuum (`ndt`) tier, and `/velocity_profile`.
//!
//! Each module was a test binary of its own; run one with a filter on its name, e.g.
//! `cargo test --release --test physics -- extremes::`. The slow ones are `#[ignore]`d:
//! `cargo test --release --test physics -- --ignored extremes::` (README.md lists them).

#[path = "../common/mod.rs"]
mod common;

use heapflow::dem::contact::{ContactLaw, eta_for_restitution};

mod analytic;
mod continuum;
mod extremes;
mod pile;
mod regressions;
mod velocity_profile;

/// The contact law of the DEM-core tests (analytic, regressions), in the simulation's
/// units: k_n = 1e4 m g/d, k_t = 2/7 k_n, restitution `e`, friction `mu`.
fn law(e: f64, mu: f64) -> ContactLaw {
    let kn = 1e4;
    ContactLaw {
        kn,
        kt: 2.0 / 7.0 * kn,
        eta_n: eta_for_restitution(kn, e),
        mu,
        variant: Default::default(),
    }
}
