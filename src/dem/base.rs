//! The vibrating base: a row (2D) or disk (3D) of fixed grains of diameter d placed
//! without gaps, their tops at z = 0, driven vertically as z_b(t) = ramp(t) A sin(2 pi f t)
//! with a linear amplitude ramp over T_a; and the disk's edge, past which grains fall
//! into the catch container and leave the simulation.

use super::dim::Dim;
use super::grains::{GrainInit, Kind};

/// Vertical drive of the base, dimensionless (lengths in d, times in sqrt(d/g)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drive {
    /// Amplitude A after the ramp [d].
    pub amplitude: f64,
    /// Angular frequency 2 pi f [1/sqrt(d/g)].
    pub omega: f64,
    /// Ramp duration T_a [sqrt(d/g)]; 0 = no ramp.
    pub ramp: f64,
    /// World time at which the ramp starts; `None` while the base is at rest.
    pub start: Option<f64>,
}

impl Drive {
    /// A base at rest.
    pub fn off() -> Self {
        Drive {
            amplitude: 0.0,
            omega: 0.0,
            ramp: 0.0,
            start: None,
        }
    }

    /// Time since the start of the ramp at world time `t` (None while off).
    pub fn since_start(&self, t: f64) -> Option<f64> {
        self.start.map(|s| t - s)
    }

    /// Ramp factor in [0, 1] at world time `t`.
    pub fn ramp_factor(&self, t: f64) -> f64 {
        match self.since_start(t) {
            None => 0.0,
            Some(_) if self.ramp <= 0.0 => 1.0,
            Some(s) if s <= 0.0 => 0.0,
            Some(s) if s >= self.ramp => 1.0,
            Some(s) => s / self.ramp,
        }
    }

    /// Base displacement z_b [d] at world time `t`.
    pub fn displacement(&self, t: f64) -> f64 {
        match self.since_start(t) {
            Some(s) if s > 0.0 => self.ramp_factor(t) * self.amplitude * (self.omega * s).sin(),
            _ => 0.0,
        }
    }

    /// Base velocity dz_b/dt [sqrt(g d)] at world time `t`, including the ramp's own
    /// contribution.
    pub fn velocity(&self, t: f64) -> f64 {
        match self.since_start(t) {
            Some(s) if s > 0.0 => {
                let ramp_rate = if self.ramp > 0.0 && s < self.ramp {
                    1.0 / self.ramp
                } else {
                    0.0
                };
                let (sn, cs) = (self.omega * s).sin_cos();
                ramp_rate * self.amplitude * sn
                    + self.ramp_factor(t) * self.amplitude * self.omega * cs
            }
            _ => 0.0,
        }
    }

    /// Largest |z_b| the drive can reach [d]; the neighbour list adds it to base cut-offs.
    pub fn reach(&self) -> f64 {
        self.amplitude.abs()
    }

    /// True while the base is being driven with a non-zero amplitude.
    pub fn active(&self, t: f64) -> bool {
        self.amplitude != 0.0 && self.omega != 0.0 && self.since_start(t).is_some_and(|s| s > 0.0)
    }
}

/// The base grains for a disk of radius `radius` [d]: diameter 1, centres at z = -1/2 on
/// a line (2D) or square lattice (3D) of spacing 1, centred on the axis. In 2D the row
/// spans exactly [-R, R]; in 3D every lattice site with its centre within R carries a
/// grain (as the LAMMPS decks' `region cylinder` does), so the jagged rim reaches R.
/// Ids start at `first_id`.
pub fn base_grains<D: Dim>(radius: f64, first_id: u32) -> Vec<GrainInit<D>> {
    let mut out = Vec::new();
    // Number of lattice sites across the disk; the row is centred on r = 0.
    let n = (2.0 * radius + 1e-9).floor() as i64;
    if n < 1 {
        return out;
    }
    let offset = -0.5 * (n as f64 - 1.0);
    let site = |k: i64| offset + k as f64;
    let mut id = first_id;
    let mut push = |x: f64, y: f64| {
        out.push(GrainInit {
            id,
            pos: D::vec(x, y, -0.5),
            vel: D::vec(0.0, 0.0, 0.0),
            omega: D::ang(0.0, 0.0, 0.0),
            diameter: 1.0,
            kind: Kind::Base,
        });
        id += 1;
    };
    if D::D == 2 {
        for k in 0..n {
            push(site(k), 0.0);
        }
    } else {
        for ky in 0..n {
            for kx in 0..n {
                let (x, y) = (site(kx), site(ky));
                if (x * x + y * y).sqrt() <= radius + 1e-9 {
                    push(x, y);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::dim::{Dim2, Dim3};

    #[test]
    fn base_row_covers_the_disk_without_gaps() {
        let b = base_grains::<Dim2>(80.0, 0);
        assert_eq!(b.len(), 160);
        assert!((b[0].pos.x + 79.5).abs() < 1e-12 && (b[159].pos.x - 79.5).abs() < 1e-12);
        let b3 = base_grains::<Dim3>(10.0, 0);
        // Area of the disk in unit cells, roughly.
        let expect = std::f64::consts::PI * 10.0f64.powi(2);
        assert!(
            (b3.len() as f64 - expect).abs() < 0.1 * expect,
            "{}",
            b3.len()
        );
    }

    #[test]
    fn drive_ramps_linearly_then_holds() {
        let d = Drive {
            amplitude: 0.08,
            omega: 2.0 * std::f64::consts::PI * 1.428_571,
            ramp: 35.0,
            start: Some(10.0),
        };
        assert_eq!(d.displacement(5.0), 0.0);
        assert!((d.ramp_factor(27.5) - 0.5).abs() < 1e-12);
        assert_eq!(d.ramp_factor(50.0), 1.0);
        // Velocity is the derivative of the displacement.
        let (t, h) = (52.3, 1e-6);
        let fd = (d.displacement(t + h) - d.displacement(t - h)) / (2.0 * h);
        assert!((fd - d.velocity(t)).abs() < 1e-6);
        let (t, h) = (20.0, 1e-6);
        let fd = (d.displacement(t + h) - d.displacement(t - h)) / (2.0 * h);
        assert!((fd - d.velocity(t)).abs() < 1e-6);
    }
}
