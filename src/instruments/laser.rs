//! The simulated laser line profiler (KEYENCE LJ-V7080, paper Sec. II A) and the
//! paper's smoothed DEM profile, Eq. (13).
//!
//! A scan casts one vertical ray per pixel along the line y = 0 from the disk's centre
//! outward and reports the height of the first surface it meets: max over the grains the
//! ray passes through of z_i + sqrt(r_i^2 - (x_p - x_i)^2 - y_i^2). In 3D only the grains
//! the laser plane cuts are seen. Optional Gaussian height noise and dropouts (NaN) model
//! the real sensor; heights outside [z_min, z_max] are no return, as on the hardware.

use crate::dem::codec::{CodecError, Dec, Enc};
use crate::dem::dim::Dim;
use crate::dem::grains::Grains;
use crate::io::msgs::{Header, ProfileScan};
use crate::scene::Scene;
use crate::units::Units;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64;

/// Geometry and noise of the profiler, SI units.
#[derive(Clone, Debug)]
pub struct Profiler {
    /// Number of pixels.
    pub pixels: usize,
    /// Position of pixel 0 [m].
    pub x_min: f64,
    /// Pixel pitch [m].
    pub pitch: f64,
    /// Time between scans [s].
    pub scan_time: f64,
    /// RMS height noise [m].
    pub noise: f64,
    /// Probability of a dropout per pixel.
    pub dropout: f64,
    /// Measuring range [m].
    pub z_min: f64,
    /// Measuring range [m].
    pub z_max: f64,
    rng: Pcg64,
}

impl Profiler {
    /// The profiler of a scene; its noise stream is seeded from the scene's seed.
    pub fn new(scene: &Scene) -> Profiler {
        let p = &scene.profiler;
        Profiler {
            pixels: p.pixels,
            x_min: 0.0,
            pitch: p.pitch_um * 1e-6,
            scan_time: 1.0 / p.rate_hz,
            noise: p.noise_um * 1e-6,
            dropout: p.dropout_prob,
            z_min: p.z_min_mm * 1e-3,
            z_max: p.z_max_mm * 1e-3,
            // A stream of its own, so turning noise on does not change the pile.
            rng: Pcg64::seed_from_u64(scene.seed ^ 0x9e37_79b9_7f4a_7c15),
        }
    }

    /// Writes what a run changes of the profiler for a checkpoint: the noise stream's
    /// position, and the noise and dropout (live parameters).
    pub fn encode(&self, e: &mut Enc) {
        e.f64(self.noise);
        e.f64(self.dropout);
        e.str(&serde_json::to_string(&self.rng).expect("a PCG state is plain data"));
    }

    /// Restores what [`Self::encode`] wrote into the scene's profiler.
    pub fn restore(&mut self, d: &mut Dec) -> Result<(), CodecError> {
        self.noise = d.f64()?;
        self.dropout = d.f64()?;
        self.rng = serde_json::from_str(&d.str()?)
            .map_err(|e| CodecError(format!("profiler noise stream: {e}")))?;
        Ok(())
    }

    /// Noise-free heights [m] of the grains' surface at every pixel; NaN where no grain
    /// is hit.
    pub fn heights<D: Dim>(&self, grains: &Grains<D>, units: &Units) -> Vec<f64> {
        let l = units.length_m;
        let mut h = vec![f64::NEG_INFINITY; self.pixels];
        let (x0, pitch) = (self.x_min / l, self.pitch / l);
        let last = self.pixels as f64 - 1.0;
        for i in 0..grains.len() {
            let [x, y, z] = D::xyz(&grains.pos[i]);
            let r = grains.radius[i];
            // The circle the laser plane cuts from the grain.
            let c2 = r * r - y * y;
            if c2 <= 0.0 {
                continue;
            }
            let c = c2.sqrt();
            let p_lo = ((x - c - x0) / pitch).ceil().max(0.0);
            let p_hi = ((x + c - x0) / pitch).floor().min(last);
            if p_lo > p_hi {
                continue;
            }
            let p0 = p_lo as usize;
            for (k, hp) in h[p0..=p_hi as usize].iter_mut().enumerate() {
                let dx = x0 + (p0 + k) as f64 * pitch - x;
                let top = z + (c2 - dx * dx).max(0.0).sqrt();
                if top > *hp {
                    *hp = top;
                }
            }
        }
        h.into_iter()
            .map(|v| if v.is_finite() { v * l } else { f64::NAN })
            .collect()
    }

    /// One scan of the grains: heights with noise, dropouts and range limits applied.
    pub fn scan<D: Dim>(
        &mut self,
        grains: &Grains<D>,
        units: &Units,
        header: Header,
    ) -> ProfileScan {
        let clean = self.heights(grains, units);
        self.scan_heights(clean, header)
    }

    /// One scan of noise-free surface heights [m] at the pixels (NaN: no surface), with
    /// noise, dropouts and range limits applied: what a continuum surface is scanned by.
    pub fn scan_heights(&mut self, clean: Vec<f64>, header: Header) -> ProfileScan {
        let normal = Normal::new(0.0, self.noise.max(0.0)).expect("noise is finite and >= 0");
        let mut heights = Vec::with_capacity(self.pixels);
        for h in clean {
            let mut v = h;
            if self.noise > 0.0 {
                v += normal.sample(&mut self.rng);
            }
            if self.dropout > 0.0 && self.rng.random::<f64>() < self.dropout {
                v = f64::NAN;
            }
            if !(v >= self.z_min && v <= self.z_max) {
                v = f64::NAN;
            }
            heights.push(v as f32);
        }
        ProfileScan {
            header,
            x_min: self.x_min as f32,
            x_increment: self.pitch as f32,
            scan_time: self.scan_time as f32,
            time_increment: 0.0,
            z_min: self.z_min as f32,
            z_max: self.z_max as f32,
            intensities: ProfileScan::return_intensities(&heights),
            heights,
        }
    }
}

/// The paper's smoothed profile, Eq. (13), in units of d: `tops` are (r, top height) of
/// the grains (r the horizontal distance from the axis, top = z + radius); the height of
/// each 1 d bin over r in [0, r_max) is that of its highest grain (0, the disk surface,
/// where a bin is empty), then a moving average over 5 bins (fewer at the ends).
pub fn smoothed_profile(tops: impl Iterator<Item = (f64, f64)>, r_max: f64) -> Vec<f64> {
    let n = r_max.ceil().max(0.0) as usize;
    let mut act = vec![0.0f64; n];
    for (r, top) in tops {
        if r >= 0.0 && r < r_max {
            let b = (r.floor() as usize).min(n - 1);
            act[b] = act[b].max(top);
        }
    }
    (0..n)
        .map(|k| {
            let lo = k.saturating_sub(2);
            let hi = (k + 2).min(n - 1);
            act[lo..=hi].iter().sum::<f64>() / (hi - lo + 1) as f64
        })
        .collect()
}

/// Least-squares slope dh/dr of the points with r in [r_lo, r_hi].
pub fn fit_slope(points: &[(f64, f64)], r_lo: f64, r_hi: f64) -> Option<f64> {
    let sel = points
        .iter()
        .copied()
        .filter(|p| p.0 >= r_lo && p.0 <= r_hi);
    crate::analysis::linear_fit(sel).map(|(b, _, _)| b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::dim::{Dim2, Dim3};
    use crate::dem::grains::{GrainInit, Kind};

    /// The paper's grains: d = 0.5 mm, g = 9.8 m/s^2.
    fn units() -> Units {
        Units::of(&crate::scene::Scene::default())
    }

    /// One grain of diameter d at x = 10 d, centre 3 d above the disk.
    fn grain_at_10d() -> Grains<Dim2> {
        Grains::new(&[GrainInit {
            id: 0,
            pos: Dim2::vec(10.0, 0.0, 3.0),
            vel: Dim2::vec(0.0, 0.0, 0.0),
            omega: 0.0,
            diameter: 1.0,
            kind: Kind::Free,
        }])
    }

    #[test]
    fn ray_cast_sees_the_top_of_a_grain_and_nothing_beside_it() {
        let scene = Scene::default();
        let p = Profiler::new(&scene);
        let g = grain_at_10d();
        let h = p.heights(&g, &units());
        // Pixel at x = 10 d = 5 mm = pixel 100: top of the grain, 3.5 d = 1.75 mm.
        assert!((h[100] - 1.75e-3).abs() < 1e-12, "{}", h[100]);
        // 0.2 d off centre: z + sqrt(0.25 - 0.04).
        let off = 3.0 + (0.25f64 - 0.04).sqrt();
        assert!((h[102] - off * 5e-4).abs() < 1e-12);
        assert!(h[110].is_nan() && h[0].is_nan());
    }

    #[test]
    fn three_d_scan_sees_only_grains_cut_by_the_laser_plane() {
        let scene = Scene::default();
        let p = Profiler::new(&scene);
        let mk = |y: f64| GrainInit::<Dim3> {
            id: 0,
            pos: Dim3::vec(10.0, y, 3.0),
            vel: Dim3::vec(0.0, 0.0, 0.0),
            omega: Dim3::ang(0.0, 0.0, 0.0),
            diameter: 1.0,
            kind: Kind::Free,
        };
        let h = p.heights(&Grains::new(&[mk(0.6)]), &units());
        assert!(h[100].is_nan(), "a grain beside the plane is invisible");
        let h = p.heights(&Grains::new(&[mk(0.3)]), &units());
        let expect = (3.0 + (0.25f64 - 0.09).sqrt()) * 5e-4;
        assert!((h[100] - expect).abs() < 1e-12);
    }

    #[test]
    fn smoothed_profile_is_a_five_bin_average_of_bin_maxima() {
        let tops = [
            (0.5, 10.0),
            (0.7, 12.0),
            (1.5, 11.0),
            (2.2, 9.0),
            (3.9, 8.0),
            (4.1, 7.0),
        ];
        let h = smoothed_profile(tops.into_iter(), 6.0);
        assert_eq!(h.len(), 6);
        // Bins: [12, 11, 9, 8, 7, 0].
        assert!((h[2] - (12.0 + 11.0 + 9.0 + 8.0 + 7.0) / 5.0).abs() < 1e-12);
        assert!((h[0] - (12.0 + 11.0 + 9.0) / 3.0).abs() < 1e-12);
        assert!((h[5] - (8.0 + 7.0 + 0.0) / 3.0).abs() < 1e-12);
    }

    #[test]
    fn noise_and_dropouts_have_the_configured_statistics() {
        let mut scene = Scene::default();
        scene.profiler.noise_um = 20.0;
        scene.profiler.dropout_prob = 0.1;
        let mut p = Profiler::new(&scene);
        let base = Grains::<Dim2>::new(&crate::dem::base::base_grains::<Dim2>(80.0, 0));
        let u = units();
        let clean = p.heights(&base, &u);
        let (mut n, mut nan, mut s2) = (0usize, 0usize, 0.0f64);
        for _ in 0..50 {
            let scan = p.scan(&base, &u, Header::default());
            for (h, c) in scan.heights.iter().zip(&clean) {
                n += 1;
                if h.is_nan() {
                    nan += 1;
                } else {
                    s2 += (*h as f64 - c).powi(2);
                }
            }
            assert!(
                scan.heights
                    .iter()
                    .zip(&scan.intensities)
                    .all(|(h, i)| h.is_nan() == (*i == 0.0))
            );
        }
        let sigma = (s2 / (n - nan) as f64).sqrt();
        assert!((sigma - 20e-6).abs() < 1e-6, "sigma = {sigma}");
        let frac = nan as f64 / n as f64;
        assert!((frac - 0.1).abs() < 0.01, "dropout fraction {frac}");
    }

    #[test]
    fn heights_outside_the_measuring_range_are_no_return() {
        let mut scene = Scene::default();
        scene.profiler.z_max_mm = 1.0;
        let mut p = Profiler::new(&scene);
        let g = grain_at_10d();
        let scan = p.scan(&g, &units(), Header::default());
        assert!(scan.heights[100].is_nan(), "1.75 mm is above z_max = 1 mm");
        assert_eq!(scan.heights.len(), 800);
        assert_eq!(scan.x_increment, 50e-6);
    }

    #[test]
    fn slope_fit_recovers_a_line() {
        let pts: Vec<(f64, f64)> = (0..50)
            .map(|k| (k as f64, 30.0 - 0.35 * k as f64))
            .collect();
        assert!((fit_slope(&pts, 10.0, 40.0).unwrap() + 0.35).abs() < 1e-12);
    }
}
