//! The paper's analysis of surface profiles (Sec. III, IV and the Appendix), as a library
//! without ROS: the live analysis node and the offline `heapflow analyze` both drive it.
//!
//! One file per estimator:
//! - [`slope`]: local slope |grad h| and height h by least squares over r +- 5 mm;
//! - [`flux`]: volume flux q(r, t), Eq. (15), and the depth-averaged velocity q / h;
//! - [`surface`]: surface velocity v_t0 by profile pattern matching, Eqs. (A1)-(A4);
//! - [`ndt`]: least-squares fits of the NDT model, Eqs. (1) and (16);
//! - [`stream`]: [`FlowAnalyzer`] (scans in, `FlowEstimate`s out) and [`NdtAccumulator`];
//! - [`shear_band`]: the shear band of the velocity profiles, Eqs. (18) and (19);
//! - [`protocol`]: the paper's times t = 0.1·√2ⁿ s and fixed mu (0.28 in 2D, 0.35 in
//!   3D), which select the data its fits use;
//! - [`scene_defaults`]: the positions and windows of a heapflow scene's analysis;
//! - [`io`]: reading profile scans from bags and CSV files for offline analysis;
//! - [`synthetic`]: piles that relax exactly by the NDT model and rough surfaces moving
//!   at a known speed, sampled like the profiler, to validate all of the above.
//!
//! SI units throughout: [m], [s], [m/s].

pub mod flux;
pub mod io;
pub mod ndt;
pub mod protocol;
pub mod scene_defaults;
pub mod shear_band;
pub mod slope;
pub mod stream;
pub mod surface;
pub mod synthetic;

pub use flux::{FluxForm, FluxStencil, Geometry};
pub use ndt::{MuMode, NdtFitError, NdtParams, fit_ndt, ndt_velocity};
pub use protocol::{PAPER_MU_2D, PAPER_MU_3D, TimeSampling, paper_mu};
pub use slope::{
    DEM_POSITIONS_M, HALF_WINDOW_M, LAB_POSITIONS_M, LocalFit, flow_estimate, linear_fit, local_fit,
};
pub use stream::{FlowAnalyzer, FlowConfig, NdtAccumulator, NdtPoint, StreamStats};
pub use surface::TABLE_II;

use crate::io::msgs::ProfileScan;

/// What the analysis refuses, and where.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AnalysisError {
    /// A setting of [`FlowConfig`] (or a fit) is out of range.
    #[error("analysis setting `{name}`: {why}")]
    Config { name: &'static str, why: String },
    /// A scan whose pixel grid cannot be used or differs from the analysis's.
    #[error("scan at t = {t} s: {why}")]
    Scan { t: f64, why: String },
    /// Scans must arrive in strictly increasing stamp order.
    #[error("scan at t = {t} s arrived after the scan at t = {last} s (stamps must increase)")]
    OutOfOrder { t: f64, last: f64 },
    /// A text that names no known choice (geometry, flux form, ...).
    #[error("unknown {what} `{text}` (known: {known})")]
    Unknown {
        what: &'static str,
        text: String,
        known: &'static str,
    },
}

/// The pixel grid of a profiler line: pixel p lies at x0 + p dx.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    /// [m] position of pixel 0.
    pub x0: f64,
    /// [m] pixel pitch.
    pub dx: f64,
    /// [1] number of pixels.
    pub n: usize,
}

impl Grid {
    /// The LJ-V7080 line: 800 pixels at 50 µm from the disk centre.
    pub const KEYENCE: Grid = Grid {
        x0: 0.0,
        dx: 50e-6,
        n: 800,
    };
}

impl Grid {
    /// The grid of `scan`; a pitch that is not positive and finite, or no pixels, is an
    /// error.
    pub fn of(scan: &ProfileScan) -> Result<Grid, AnalysisError> {
        let t = scan.header.stamp.as_secs_f64();
        let (x0, dx) = (scan.x_min as f64, scan.x_increment as f64);
        if !(dx.is_finite() && dx > 0.0) {
            return Err(AnalysisError::Scan {
                t,
                why: format!("x_increment {dx} m is not a positive pitch"),
            });
        }
        if !x0.is_finite() {
            return Err(AnalysisError::Scan {
                t,
                why: format!("x_min {x0} m is not finite"),
            });
        }
        if scan.heights.len() < 2 {
            return Err(AnalysisError::Scan {
                t,
                why: format!("{} pixels, need at least 2", scan.heights.len()),
            });
        }
        Ok(Grid {
            x0,
            dx,
            n: scan.heights.len(),
        })
    }

    /// [m] position of pixel `p`.
    pub fn x(&self, p: usize) -> f64 {
        self.x0 + p as f64 * self.dx
    }

    /// The pixels within [r - half, r + half] that exist, as `lo..hi`, and how many the
    /// window would hold if the line were long enough. Edges that fall on a pixel
    /// include it, despite f32 pitch round-off.
    pub fn window(&self, r: f64, half: f64) -> (std::ops::Range<usize>, usize) {
        let lo = ((r - half - self.x0) / self.dx - 1e-3).ceil();
        let hi = ((r + half - self.x0) / self.dx + 1e-3).floor();
        let full = if hi >= lo { (hi - lo) as usize + 1 } else { 0 };
        let lo_c = lo.max(0.0);
        let hi_c = hi.min(self.n as f64 - 1.0);
        if hi_c < lo_c {
            return (0..0, full);
        }
        (lo_c as usize..hi_c as usize + 1, full)
    }
}
