//! heapflow: a discrete-element (DEM) digital twin of a granular heap relaxing on a
//! vertically vibrated disk (Tsuji, Otsuki & Katsuragi, PRE 99, 062902, 2019).
//!
//! The layers, from the inside out (a file imports only from its own layer or one
//! further in; `tests/cli/architecture.rs` checks there is no import circle, and that the
//! DEM core imports nothing outside `dem/` and `par/`; docs/architecture.md):
//! - [`par`]: the thread team and the one pool builder, not DEM-specific.
//! - [`dem`]: the DEM core (grains, contacts, neighbours, the step pipeline, base,
//!   piles) in the paper's dimensionless units (d = m = g = 1). It knows nothing of
//!   scenes, files, ROS or the CLI.
//! - [`units`]: the dimensionless units in physical ones, Γ and v_vib, stamps.
//! - [`scene`]: scene files (YAML, ROS 2 parameter-file form, physical units), their
//!   keys (unit, default, range) and validation.
//! - [`instruments`]: the simulated laser profiler and the velocity profiles.
//! - [`tier`]: a scene made runnable: the [`tier::core::Tier`] contract, the DEM tier
//!   ([`tier::dem`]), the continuum tier ([`tier::ndt`]) and [`tier::select::tier_for`],
//!   the one place that picks between them.
//! - [`io`]: what crosses the process boundary: messages, CDR, bags, topics, the pile
//!   cache.
//! - [`analysis`]: the paper's profile estimators and NDT fits, shared by the analysis
//!   node and `heapflow analyze`.
//! - [`run`] (a scene into a bag, offline) and [`ros`] (the nodes on the ROS 2 graph):
//!   the two adapters that drive a tier.
//! - [`studies`]: analyze, bench, tradeoff, compare-tiers, their shared measurements,
//!   the one report writer and the figures.
//! - The CLI, `src/bin/heapflow/`, is a thin adapter over all of these.

pub mod analysis;
pub mod dem;
pub mod instruments;
pub mod io;
pub mod par;
pub mod ros;
pub mod run;
pub mod scene;
pub mod studies;
pub mod tier;
pub mod units;
