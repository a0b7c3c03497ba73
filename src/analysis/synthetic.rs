//! Synthetic profiles with known answers, to validate the estimators (and for offline
//! benchmarks): piles that relax exactly by the NDT model with given c and mu, and rough
//! surfaces translating at a given speed, sampled like the KEYENCE profiler (800 pixels,
//! 50 µm, 50 Hz, f32 heights in m, optional Gaussian noise and dropouts).
//!
//! [`NdtPile`] is the continuum tier's solver ([`crate::tier::ndt::solver`], re-exported
//! here): dh/dt = -div(h v) with v = V(s) down-slope, V from Eq. (1), by conservative
//! finite volumes with backward-Euler steps, so the flux across any face over a step
//! equals minus the change of volume inside it, the relation the flux estimator inverts.

use crate::io::msgs::{Header, ProfileScan, Time};
pub use crate::tier::ndt::solver::{NdtPile, SynthError};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64;

/// A grain-scale rough surface on a sloped base, its texture translating outward.
#[derive(Clone, Debug)]
pub struct RoughSurface {
    /// [m] base height at x = 0.
    pub h_centre: f64,
    /// [1] base slope (height falls outward).
    pub slope: f64,
    /// [m/s] speed of the texture (positive outward).
    pub speed: f64,
    /// [m] bump width (Gaussian sigma).
    pub width: f64,
    /// (x at t = 0 [m], amplitude [m]), sorted by x.
    bumps: Vec<(f64, f64)>,
}

impl RoughSurface {
    /// Bumps about one `grain` [m] apart (jittered) of amplitudes up to `amplitude` [m]
    /// (random sign), width grain / 3, covering the line for `duration` [s].
    pub fn new(
        h_centre: f64,
        slope: f64,
        speed: f64,
        grain: f64,
        amplitude: f64,
        duration: f64,
        seed: u64,
    ) -> RoughSurface {
        let mut rng = Pcg64::seed_from_u64(seed);
        let (lo, hi) = (
            -0.01 - speed.abs() * duration,
            0.06 + speed.abs() * duration,
        );
        let mut bumps = Vec::new();
        let mut x = lo;
        while x < hi {
            x += grain * (0.5 + rng.random::<f64>());
            let a = amplitude
                * (0.3 + 0.7 * rng.random::<f64>())
                * if rng.random::<bool>() { 1.0 } else { -1.0 };
            bumps.push((x, a));
        }
        RoughSurface {
            h_centre,
            slope,
            speed,
            width: grain / 3.0,
            bumps,
        }
    }

    /// [m] the height at `x` [m] and time `t` [s].
    pub fn height(&self, x: f64, t: f64) -> f64 {
        let u = x - self.speed * t;
        let reach = 5.0 * self.width;
        let first = self.bumps.partition_point(|b| b.0 < u - reach);
        let tex: f64 = self.bumps[first..]
            .iter()
            .take_while(|b| b.0 <= u + reach)
            .map(|&(x0, a)| a * (-0.5 * ((u - x0) / self.width).powi(2)).exp())
            .sum();
        self.h_centre - self.slope * x + tex
    }
}

/// Samples surfaces like the LJ-V7080: 800 pixels from x = 0 at 50 µm, f32 heights.
#[derive(Clone, Debug)]
pub struct Profiler {
    /// [1] pixels.
    pub pixels: usize,
    /// [m] pitch.
    pub pitch: f64,
    /// [m] Gaussian noise sigma (0: none).
    pub sigma: f64,
    /// [1] probability of a dropout per pixel.
    pub dropout: f64,
    /// [m] mean length of a dropout run (1 pixel: isolated dropouts).
    pub dropout_run: f64,
    rng: Pcg64,
}

impl Profiler {
    /// The paper's profiler, noiseless.
    pub fn new(seed: u64) -> Profiler {
        Profiler {
            pixels: 800,
            pitch: 50e-6,
            sigma: 0.0,
            dropout: 0.0,
            dropout_run: 50e-6,
            rng: Pcg64::seed_from_u64(seed),
        }
    }

    /// With Gaussian noise of `sigma` [m].
    pub fn with_noise(mut self, sigma: f64) -> Profiler {
        self.sigma = sigma;
        self
    }

    /// With dropout runs starting at a pixel with probability `p`, `run` [m] long on average.
    pub fn with_dropouts(mut self, p: f64, run: f64) -> Profiler {
        self.dropout = p;
        self.dropout_run = run;
        self
    }

    /// One scan of `h(x)` at time `t` [s].
    pub fn scan(&mut self, t: f64, h: impl Fn(f64) -> f64) -> ProfileScan {
        let normal = Normal::new(0.0, self.sigma.max(0.0)).expect("sigma >= 0");
        let mut heights: Vec<f32> = (0..self.pixels)
            .map(|p| {
                let noise = if self.sigma > 0.0 {
                    normal.sample(&mut self.rng)
                } else {
                    0.0
                };
                (h(p as f64 * self.pitch) + noise) as f32
            })
            .collect();
        if self.dropout > 0.0 {
            let run_px = (self.dropout_run / self.pitch).max(1.0);
            let mut p = 0;
            while p < heights.len() {
                if self.rng.random::<f64>() < self.dropout {
                    let len = (run_px * 2.0 * self.rng.random::<f64>()).ceil().max(1.0) as usize;
                    for v in heights.iter_mut().skip(p).take(len) {
                        *v = f32::NAN;
                    }
                    p += len;
                } else {
                    p += 1;
                }
            }
        }
        ProfileScan {
            header: Header {
                stamp: Time::from_secs_f64(t).expect("t >= 0"),
                frame_id: "profiler".into(),
            },
            x_min: 0.0,
            x_increment: self.pitch as f32,
            scan_time: 0.02,
            time_increment: 0.0,
            z_min: -0.01,
            z_max: 0.05,
            intensities: ProfileScan::return_intensities(&heights),
            heights,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_surface_texture_moves_at_its_speed() {
        let s = RoughSurface::new(0.01, 0.2, 0.005, 1e-3, 2e-4, 1.0, 1);
        let (a, b) = (
            s.height(0.02, 0.0) + 0.2 * 0.02,
            s.height(0.02 + 0.005 * 0.4, 0.4) + 0.2 * (0.02 + 0.002),
        );
        assert!((a - b).abs() < 1e-15, "{a} {b}");
    }

    #[test]
    fn the_profiler_samples_800_pixels_with_dropouts() {
        let mut p = Profiler::new(3).with_noise(2e-5).with_dropouts(0.01, 2e-4);
        let s = p.scan(0.02, |x| 0.01 - 0.3 * x);
        assert_eq!(s.heights.len(), 800);
        let nan = s.heights.iter().filter(|h| h.is_nan()).count();
        assert!(nan > 5 && nan < 200, "{nan}");
        assert_eq!(s.header.stamp.as_secs_f64(), 0.02);
    }
}
