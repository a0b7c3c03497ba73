//! The `physics` test binary: what the tiers compute. The DEM core's analytic
//! invariants, the settled pile's angle of repose, regressions, every scene parameter
//! at the ends of its range, the continuum (`ndt`) tier, and `/velocity_profile`.
//!
//! Each module was a test binary of its own; run one with a filter on its name, e.g.
//! `cargo test --release --test physics -- extremes::`. The slow ones are `#[ignore]`d:
//! `cargo test --release --test physics -- --ignored extremes::` (README.md lists them).

#[path = "../common/mod.rs"]
mod common;

mod analytic;
mod continuum;
mod extremes;
mod pile;
mod regressions;
mod velocity_profile;
