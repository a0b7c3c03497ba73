//! Synthetic profiles with known answers, to validate the estimators (and for offline
//! benchmarks): piles that relax exactly by the NDT model with given c and mu, and rough
//! surfaces translating at a given speed, sampled like the KEYENCE profiler (800 pixels,
//! 50 µm, 50 Hz, f32 heights in m, optional Gaussian noise and dropouts).
//!
//! [`NdtPile`] solves dh/dt = -div(h v) with v = V(s) down-slope, V from Eq. (1), by
//! finite volumes on a fine grid (25 µm cells by default) with backward-Euler steps
//! solved by Newton's method (tridiagonal), so the large effective diffusivity near
//! s -> mu costs no tiny explicit steps. Face flux: F = (h_l + h_r)/2 V((h_l - h_r)/dr).
//! The scheme is conservative, so the flux across any face over a step equals minus the
//! change of volume inside it, the relation the flux estimator inverts. Centre (r = 0):
//! no flux by symmetry. Disk edge R: free outflow, F = h_N V(s) with the slope of the last
//! interior face, grains leaving over the rim. A step whose Newton iteration fails, or
//! would push a slope to mu or a height below 0, is retried with half the step.

use super::Geometry;
use crate::msgs::{Header, ProfileScan, Time};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64;

/// Why a synthetic pile cannot be made or advanced.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SynthError {
    #[error("synthetic pile: {0}")]
    Bad(String),
}

/// A pile relaxing exactly by the NDT model.
#[derive(Clone, Debug)]
pub struct NdtPile {
    pub geometry: Geometry,
    /// [1] conversion efficiency of Eq. (1).
    pub c: f64,
    /// [1] friction coefficient of Eq. (1).
    pub mu: f64,
    /// [m/s] maximum vibration velocity.
    pub v_vib: f64,
    /// [m] disk radius (half width of a planar heap).
    pub radius: f64,
    /// [m] cell heights, cell i covering [i, i+1] dr.
    pub h: Vec<f64>,
    /// [s] time since the start.
    pub t: f64,
    /// [s] longest time step.
    pub max_step: f64,
    dr: f64,
}

impl NdtPile {
    /// A cone (planar: a triangle) of height `h_centre` [m] and slope `slope` [1] (cut at
    /// h = 0), on `cells` cells over [0, radius].
    #[allow(clippy::too_many_arguments)]
    pub fn cone(
        geometry: Geometry,
        c: f64,
        mu: f64,
        v_vib: f64,
        radius: f64,
        h_centre: f64,
        slope: f64,
        cells: usize,
    ) -> Result<NdtPile, SynthError> {
        for (name, v) in [
            ("c", c),
            ("mu", mu),
            ("v_vib", v_vib),
            ("radius", radius),
            ("h_centre", h_centre),
            ("slope", slope),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SynthError::Bad(format!("{name} = {v} must be positive")));
            }
        }
        if slope >= mu {
            return Err(SynthError::Bad(format!(
                "slope {slope} >= mu {mu}: the model diverges"
            )));
        }
        if cells < 4 {
            return Err(SynthError::Bad(format!("{cells} cells, need at least 4")));
        }
        let dr = radius / cells as f64;
        let h = (0..cells)
            .map(|i| {
                // Cell average of max(h_centre - slope r, 0) (planar weight; the r weight
                // changes it at O(dr^2) only).
                let (a, b) = (i as f64 * dr, (i + 1) as f64 * dr);
                let f = |r: f64| (h_centre - slope * r).max(0.0);
                (f(a) + 4.0 * f(0.5 * (a + b)) + f(b)) / 6.0
            })
            .collect();
        Ok(NdtPile {
            geometry,
            c,
            mu,
            v_vib,
            radius,
            h,
            t: 0.0,
            max_step: 1e-3,
            dr,
        })
    }

    /// [m/s] V(s), odd in s.
    fn vel(&self, s: f64) -> (f64, f64) {
        let a = self.c * self.v_vib / (self.mu * self.mu);
        let x = s / self.mu;
        let d = 1.0 - x * x;
        (a * s / d, a * (1.0 + x * x) / (d * d))
    }

    /// Face weight (r of the face, or 1) and cell volume per unit (angle or length).
    fn weights(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.h.len();
        match self.geometry {
            Geometry::Planar => (vec![1.0; n + 1], vec![self.dr; n]),
            Geometry::Axisymmetric => (
                (0..=n).map(|j| j as f64 * self.dr).collect(),
                (0..n)
                    .map(|i| (i as f64 + 0.5) * self.dr * self.dr)
                    .collect(),
            ),
        }
    }

    /// [m^3 per radian] or [m^2]: the volume on the disk.
    pub fn volume(&self) -> f64 {
        let (_, vol) = self.weights();
        self.h.iter().zip(&vol).map(|(h, v)| h * v).sum()
    }

    /// Advances by `dt` [s].
    pub fn advance(&mut self, dt: f64) -> Result<(), SynthError> {
        let end = self.t + dt;
        let mut step = self.max_step;
        while self.t < end - 1e-15 {
            let h = step.min(end - self.t);
            match self.implicit_step(h) {
                Some(next) => {
                    self.h = next;
                    self.t += h;
                    step = (step * 1.5).min(self.max_step);
                }
                None => {
                    step *= 0.5;
                    if step < 1e-12 {
                        return Err(SynthError::Bad(format!(
                            "no step converges at t = {} s (slopes near mu?)",
                            self.t
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// One backward-Euler step by Newton's method; None if it fails.
    fn implicit_step(&self, dt: f64) -> Option<Vec<f64>> {
        let n = self.h.len();
        let (wf, vol) = self.weights();
        let old = &self.h;
        let mut h = old.clone();
        for _ in 0..30 {
            // Face fluxes and their derivatives wrt the left and right cells.
            let mut f = vec![0.0; n + 1];
            let mut dl = vec![0.0; n + 1];
            let mut dr_ = vec![0.0; n + 1];
            for j in 1..n {
                let s = (h[j - 1] - h[j]) / self.dr;
                if s.abs() >= self.mu {
                    return None;
                }
                let (v, dv) = self.vel(s);
                let hm = 0.5 * (h[j - 1] + h[j]);
                f[j] = hm * v;
                dl[j] = 0.5 * v + hm * dv / self.dr;
                dr_[j] = 0.5 * v - hm * dv / self.dr;
            }
            // Outflow at the rim: F = h_N V(s_{N-1/2}).
            let s = (h[n - 2] - h[n - 1]) / self.dr;
            let (v, dv) = self.vel(s);
            f[n] = h[n - 1] * v;
            let d_out_last = v - h[n - 1] * dv / self.dr;
            let d_out_prev = h[n - 1] * dv / self.dr;
            // Residual R_i = (h_i - old_i) vol_i + dt (w_{i+1} F_{i+1} - w_i F_i).
            let mut res = vec![0.0; n];
            let (mut a, mut b, mut cc) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            for i in 0..n {
                res[i] = (h[i] - old[i]) * vol[i] + dt * (wf[i + 1] * f[i + 1] - wf[i] * f[i]);
                b[i] = vol[i] + dt * (wf[i + 1] * dl[i + 1] - wf[i] * dr_[i]);
                if i > 0 {
                    a[i] = -dt * wf[i] * dl[i];
                }
                if i + 1 < n {
                    cc[i] = dt * wf[i + 1] * dr_[i + 1];
                }
            }
            b[n - 1] = vol[n - 1] + dt * (wf[n] * d_out_last - wf[n - 1] * dr_[n - 1]);
            a[n - 1] += dt * wf[n] * d_out_prev;
            let delta = thomas(&a, &b, &cc, &res)?;
            let mut big = 0.0f64;
            for i in 0..n {
                h[i] -= delta[i];
                big = big.max(delta[i].abs());
            }
            if !big.is_finite() {
                return None;
            }
            if big < 1e-13 {
                return h
                    .iter()
                    .all(|&x| x >= -1e-12)
                    .then(|| h.iter().map(|x| x.max(0.0)).collect());
            }
        }
        None
    }

    /// [m] the surface height at `x` [m] (|x| for the mirror half), linear between cell
    /// centres, flat inside the first half cell, extrapolated to the rim, 0 beyond it.
    pub fn height_at(&self, x: f64) -> f64 {
        let x = x.abs();
        if x > self.radius {
            return 0.0;
        }
        let u = x / self.dr - 0.5;
        let n = self.h.len();
        if u <= 0.0 {
            return self.h[0];
        }
        let i = (u.floor() as usize).min(n - 2);
        let w = u - i as f64;
        (self.h[i] + w * (self.h[i + 1] - self.h[i])).max(0.0)
    }
}

/// Solves the tridiagonal system (sub a, diagonal b, super c) x = d.
fn thomas(a: &[f64], b: &[f64], c: &[f64], d: &[f64]) -> Option<Vec<f64>> {
    let n = b.len();
    let mut cp = vec![0.0; n];
    let mut dp = vec![0.0; n];
    let mut den = b[0];
    if den == 0.0 {
        return None;
    }
    cp[0] = c[0] / den;
    dp[0] = d[0] / den;
    for i in 1..n {
        den = b[i] - a[i] * cp[i - 1];
        if den == 0.0 || !den.is_finite() {
            return None;
        }
        cp[i] = c[i] / den;
        dp[i] = (d[i] - a[i] * dp[i - 1]) / den;
    }
    let mut x = vec![0.0; n];
    x[n - 1] = dp[n - 1];
    for i in (0..n - 1).rev() {
        x[i] = dp[i] - cp[i] * x[i + 1];
    }
    Some(x)
}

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
    fn the_pile_conserves_volume_minus_the_outflow_and_flattens() {
        for g in [Geometry::Planar, Geometry::Axisymmetric] {
            let mut p = NdtPile::cone(g, 0.068, 0.35, 0.05, 0.04, 0.012, 0.3, 800).unwrap();
            let v0 = p.volume();
            p.advance(0.5).unwrap();
            let v1 = p.volume();
            assert!(v1 < v0 && v1 > 0.3 * v0, "{g:?}: {v0} -> {v1}");
            assert!(p.height_at(0.0) < 0.012, "{g:?}");
            // No flux out when nothing reaches the rim: a small pile keeps its volume.
            let mut p = NdtPile::cone(g, 0.068, 0.35, 0.05, 0.04, 0.003, 0.3, 800).unwrap();
            let v0 = p.volume();
            p.advance(0.2).unwrap();
            assert!(
                (p.volume() / v0 - 1.0).abs() < 1e-9,
                "{g:?}: {} vs {v0}",
                p.volume()
            );
        }
    }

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
