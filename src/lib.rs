//! heapflow: a discrete-element (DEM) digital twin of a granular heap relaxing on a
//! vertically vibrated disk (Tsuji, Otsuki & Katsuragi, PRE 99, 062902, 2019).
//!
//! # Using the library
//!
//! The names a user needs are re-exported here:
//!
//! - a scene: [`Scene`] (read with [`Scene::from_file`], edited with
//!   [`Scene::set_param`]), its [`Model`], [`ParamValue`] and [`SceneError`];
//! - running it: [`run_to_bag`] with [`RunOptions`], giving a [`RunReport`] (the scene
//!   into a rosbag2 MCAP bag), or stepping a tier yourself: [`Simulation`] (the DEM,
//!   over [`Dim2`] or [`Dim3`]) and [`ContinuumSim`] (the NDT continuum), both
//!   [`Tier`]s yielding [`Output`]s, started from a [`Start`]; [`Units`] converts the
//!   DEM's dimensionless units (d = m = g = 1) into SI;
//! - bags: [`BagWriter`], [`BagReader`], and the message types in [`msgs`]
//!   ([`ProfileScan`], [`VibrationState`], [`VelocityProfile`], [`FlowEstimate`], ...);
//! - the analysis: [`analyze`] (a bag or CSV into flux and NDT fits, `heapflow
//!   analyze`), and its streaming parts [`FlowAnalyzer`] / [`FlowConfig`] and
//!   [`fit_ndt`];
//! - the ROS 2 nodes: [`ros`].
//!
//! ```no_run
//! use heapflow::{RunOptions, Scene, run_to_bag};
//!
//! let scene = Scene::from_file("launch_configs/default.yaml".as_ref())?;
//! let report = run_to_bag(&scene, "out/bag".as_ref(), &RunOptions::default())?;
//! println!("{} messages", report.bag.message_count);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # The layers
//!
//! From the inside out; a file imports only from its own layer or one further in
//! (`tests/cli/architecture.rs` checks there is no import circle, and that the DEM core
//! imports nothing outside `dem/` and `par/`; docs/architecture.md):
//!
//! - `par`: the thread team and the one pool builder, not DEM-specific.
//! - `dem`: the DEM core (grains, contacts, neighbours, the step pipeline, base, piles)
//!   in the paper's dimensionless units (d = m = g = 1). It knows nothing of scenes,
//!   files, ROS or the CLI.
//! - [`units`]: the dimensionless units in physical ones, Γ and v_vib, stamps.
//! - [`scene`]: scene files (YAML, ROS 2 parameter-file form, physical units), their
//!   keys (unit, default, range) and validation.
//! - `instruments`: the simulated laser profiler and the velocity profiles.
//! - [`tier`]: a scene made runnable: the [`Tier`] contract, the DEM tier, the
//!   continuum tier and `tier::select::tier_for`, the one place that picks between
//!   them.
//! - [`io`]: what crosses the process boundary: messages, CDR, bags, topics, the pile
//!   cache.
//! - [`analysis`]: the paper's profile estimators and NDT fits, shared by the analysis
//!   node and `heapflow analyze`.
//! - [`run`] (a scene into a bag, offline) and [`ros`] (the nodes on the ROS 2 graph):
//!   the two adapters that drive a tier.
//! - `studies`: analyze, bench, tradeoff, compare-tiers, their shared measurements,
//!   the one report writer and the figures.
//! - The CLI, `src/bin/heapflow/`, is a thin adapter over all of these.
//!
//! # What is public, and why
//!
//! The modules listed with links above are the documented surface. Four more are `pub`
//! but `#[doc(hidden)]`, because code outside the library crate needs their insides
//! and they are not an interface to keep stable:
//!
//! - `dem`: the physics tests (`tests/physics/`: contact law, analytic collisions,
//!   regressions, pile, extremes) and `benches/kernels.rs` drive the DEM core directly
//!   (`World`, `Grains`, `ContactLaw`, `NeighbourList`, the force block sizes);
//! - `par`: `tests/physics/regressions.rs` builds pools of several sizes to show that
//!   the thread count does not change results;
//! - `instruments`: `tests/physics/pile.rs` fits the slope with the profiler's own fit;
//! - `studies`: the binary's commands (bench, tradeoff, compare-tiers, plots) and their
//!   tests (`tests/cli/`); `analyze` is re-exported here.
//!
//! Inside the documented modules, what nothing outside the crate needs is `pub(crate)`:
//! `tier::select` (callers go through [`run_to_bag`] or a tier), `ros::param_services`
//! (the parameter services) and `scene::fidelity` (applied when a scene
//! is read). The hidden modules keep their inner modules `pub`: they are hidden whole.

// The doc comments give units in brackets (`[m]`, `[s]`, `[1]`, about 350 of them),
// which rustdoc reads as links it cannot resolve; real links are written as paths.
#![allow(rustdoc::broken_intra_doc_links)]

pub mod analysis;
#[doc(hidden)]
pub mod dem;
#[doc(hidden)]
pub mod instruments;
pub mod io;
#[doc(hidden)]
pub mod par;
pub mod ranks;
pub mod ros;
pub mod run;
pub mod scene;
#[doc(hidden)]
pub mod studies;
pub mod tier;
pub mod units;

pub use analysis::{FlowAnalyzer, FlowConfig, Geometry, MuMode, fit_ndt};
#[doc(inline)]
pub use dem::{Dim, Dim2, Dim3};
pub use io::bag::{BagReader, BagSummary, BagWriter};
pub use io::msgs;
pub use io::msgs::{
    Clock, FlowEstimate, NdtFit, PointCloud2, ProfileScan, ShearBand, VelocityProfile,
    VibrationState,
};
pub use run::{RunError, RunOptions, RunReport, run_to_bag};
pub use scene::{Model, ParamValue, Scene, SceneError};
#[doc(inline)]
pub use studies::analyze::{AnalyzeOptions, AnalyzeReport, analyze};
pub use tier::core::{Output, SimError, Start, Tier};
pub use tier::dem::Simulation;
pub use tier::ndt::ContinuumSim;
pub use units::Units;
