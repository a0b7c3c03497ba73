//! heapflow: a discrete-element (DEM) digital twin of a granular heap relaxing on a
//! vertically vibrated disk (Tsuji, Otsuki & Katsuragi, PRE 99, 062902, 2019).
//!
//! Layers, from the inside out:
//! - [`dem`]: the DEM core (grains, contacts, neighbours, integrator, base, piles). It
//!   works in the paper's dimensionless units (d = m = g = 1) and knows nothing of ROS.
//! - [`scene`]: scene files (YAML, ROS 2 parameter-file form, physical units) and their
//!   validation.
//! - [`profiler`]: the simulated KEYENCE laser line profiler and the paper's Eq. (13)
//!   smoothed profile.
//! - [`analysis`]: the paper's profile estimators (slope, flux, surface velocity, NDT
//!   fits) and their streaming driver, shared by the analysis node and offline tools.
//! - [`msgs`], [`cdr`], [`bag`]: the ROS 2 messages, their CDR encoding and rosbag2 MCAP
//!   bags.
//! - [`velprofile`]: the DEM's time-averaged internal velocity profiles (paper
//!   Sec. IV B); their Eq. (18)/(19) fits are in [`analysis::shear_band`].
//! - [`analyze`], [`plots`]: `heapflow analyze` (offline analysis of bags and profile
//!   CSV files, read by [`analysis::io`]) and its figures (PNG, SVG).
//! - [`continuum`]: the continuum tier (`model: ndt`), the pile height evolved by the NDT
//!   law, publishing the same profiles, vibration and clock as the DEM.
//! - [`run`]: drives a scene from pile to bag; [`bench`] times its vibration phase;
//!   [`tradeoff`] measures error against cost over the settings users trade on;
//!   the CLI in `main.rs` is a thin adapter.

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
