//! The vibrating base: a row (2D) or disk (3D) of fixed grains of diameter d placed
//! without gaps, their tops at z = 0, driven vertically as z_b(t) = ramp(t) A sin(2 pi f t)
//! with a linear amplitude ramp over T_a; and the disk's edge, past which grains fall
//! into the catch container and leave the simulation.

use super::dim::Dim;
use super::grains::{GrainInit, Kind};

/// Vertical drive of the base, dimensionless (lengths in d, times in sqrt(d/g)).
///
/// z_b(t) = ramp(s) A(t) sin(phi(t)), s the time since the start: the start-up ramp
/// brings the amplitude in linearly over `ramp`. A live change of amplitude or frequency
/// ([`Drive::retarget`]) moves A and the angular frequency linearly to their new values
/// over the same ramp time, with the phase integrated so that the base never jumps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drive {
    /// Amplitude A the drive is heading to (after the ramps) [d].
    pub amplitude: f64,
    /// Angular frequency 2 pi f it is heading to [1/sqrt(d/g)].
    pub omega: f64,
    /// Ramp duration T_a [sqrt(d/g)]; 0 = no ramp.
    pub ramp: f64,
    /// World time at which the start-up ramp starts; `None` while the base is at rest.
    pub start: Option<f64>,
    /// The last live change: from (time, phase, amplitude, omega) at that time.
    change: Option<Change>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Change {
    t0: f64,
    phase0: f64,
    a0: f64,
    w0: f64,
}

impl Drive {
    /// Writes the drive's state for a checkpoint (a live change under way included).
    pub fn encode(&self, e: &mut super::codec::Enc) {
        e.f64(self.amplitude);
        e.f64(self.omega);
        e.f64(self.ramp);
        e.opt(&self.start, |e, s| e.f64(*s));
        e.opt(&self.change, |e, c| {
            for x in [c.t0, c.phase0, c.a0, c.w0] {
                e.f64(x);
            }
        });
    }

    /// Reads a drive written by [`Self::encode`].
    pub fn decode(d: &mut super::codec::Dec) -> Result<Self, super::codec::CodecError> {
        Ok(Drive {
            amplitude: d.f64()?,
            omega: d.f64()?,
            ramp: d.f64()?,
            start: d.opt(|d| d.f64())?,
            change: d.opt(|d| {
                Ok(Change {
                    t0: d.f64()?,
                    phase0: d.f64()?,
                    a0: d.f64()?,
                    w0: d.f64()?,
                })
            })?,
        })
    }

    /// A base at rest.
    pub fn off() -> Self {
        Drive {
            amplitude: 0.0,
            omega: 0.0,
            ramp: 0.0,
            start: None,
            change: None,
        }
    }

    /// A drive that starts its ramp at world time `start`.
    pub fn new(amplitude: f64, omega: f64, ramp: f64, start: f64) -> Self {
        Drive {
            amplitude,
            omega,
            ramp,
            start: Some(start),
            change: None,
        }
    }

    /// Time since the start of the ramp at world time `t` (None while off).
    pub fn since_start(&self, t: f64) -> Option<f64> {
        self.start.map(|s| t - s)
    }

    /// Start-up ramp factor in [0, 1] at world time `t`.
    pub fn ramp_factor(&self, t: f64) -> f64 {
        match self.since_start(t) {
            None => 0.0,
            Some(_) if self.ramp <= 0.0 => 1.0,
            Some(s) if s <= 0.0 => 0.0,
            Some(s) if s >= self.ramp => 1.0,
            Some(s) => s / self.ramp,
        }
    }

    /// Progress in [0, 1] of the live change at `t`, and its rate [1/sqrt(d/g)].
    fn change_progress(&self, c: &Change, t: f64) -> (f64, f64) {
        let tau = t - c.t0;
        if self.ramp <= 0.0 || tau >= self.ramp {
            (1.0, 0.0)
        } else if tau <= 0.0 {
            (0.0, 0.0)
        } else {
            (tau / self.ramp, 1.0 / self.ramp)
        }
    }

    /// (amplitude A(t), dA/dt, angular frequency, phase) at world time `t`.
    fn state(&self, t: f64) -> (f64, f64, f64, f64) {
        let s = self.since_start(t).unwrap_or(0.0).max(0.0);
        match &self.change {
            None => (self.amplitude, 0.0, self.omega, self.omega * s),
            Some(c) => {
                let (p, rate) = self.change_progress(c, t);
                let a = c.a0 + (self.amplitude - c.a0) * p;
                let w = c.w0 + (self.omega - c.w0) * p;
                let tau = (t - c.t0).max(0.0);
                // Integral of the linearly changing frequency.
                let phase = if p < 1.0 {
                    c.phase0 + c.w0 * tau + (self.omega - c.w0) * tau * tau * rate / 2.0
                } else {
                    let tr = if self.ramp > 0.0 { self.ramp } else { 0.0 };
                    c.phase0 + 0.5 * (c.w0 + self.omega) * tr + self.omega * (tau - tr)
                };
                (a, (self.amplitude - c.a0) * rate, w, phase)
            }
        }
    }

    /// Base displacement z_b [d] at world time `t`.
    pub fn displacement(&self, t: f64) -> f64 {
        match self.since_start(t) {
            Some(s) if s > 0.0 => {
                let (a, _, _, phase) = self.state(t);
                self.ramp_factor(t) * a * phase.sin()
            }
            _ => 0.0,
        }
    }

    /// Base velocity dz_b/dt [sqrt(g d)] at world time `t`, including the ramps' own
    /// contributions.
    pub fn velocity(&self, t: f64) -> f64 {
        match self.since_start(t) {
            Some(s) if s > 0.0 => {
                let ramp_rate = if self.ramp > 0.0 && s < self.ramp {
                    1.0 / self.ramp
                } else {
                    0.0
                };
                let (a, da, w, phase) = self.state(t);
                let (sn, cs) = phase.sin_cos();
                let r = self.ramp_factor(t);
                ramp_rate * a * sn + r * da * sn + r * a * w * cs
            }
            _ => 0.0,
        }
    }

    /// Amplitude A(t) now, without the start-up ramp [d].
    pub fn amplitude_at(&self, t: f64) -> f64 {
        self.state(t).0
    }

    /// Angular frequency now [1/sqrt(d/g)].
    pub fn omega_at(&self, t: f64) -> f64 {
        self.state(t).2
    }

    /// Phase phi(t) [rad], unwrapped.
    pub fn phase_at(&self, t: f64) -> f64 {
        self.state(t).3
    }

    /// Changes amplitude and angular frequency live at world time `t`: both move
    /// linearly to the new values over the ramp time, the phase stays continuous.
    pub fn retarget(&mut self, t: f64, amplitude: f64, omega: f64) {
        let (a0, _, w0, phase0) = self.state(t);
        self.change = Some(Change {
            t0: t,
            phase0,
            a0,
            w0,
        });
        self.amplitude = amplitude;
        self.omega = omega;
    }

    /// Largest |z_b| the drive can reach [d]; the neighbour list adds it to base cut-offs.
    pub fn reach(&self) -> f64 {
        let a0 = self.change.map_or(0.0, |c| c.a0.abs());
        self.amplitude.abs().max(a0)
    }

    /// Largest base speed |dz_b/dt| the drive can reach [sqrt(g d)]: A omega at the
    /// largest amplitude and frequency it has or heads to, plus what the ramps add to
    /// [`Self::velocity`] (A / T_a for the start-up ramp, |A - A_0| / T_a <= 2 A / T_a
    /// for a live change).
    pub fn max_speed(&self) -> f64 {
        let omega = self
            .change
            .map_or(0.0, |c| c.w0.abs())
            .max(self.omega.abs());
        let ramps = if self.ramp > 0.0 {
            3.0 * self.reach() / self.ramp
        } else {
            0.0
        };
        self.reach() * omega + ramps
    }

    /// True while the base is being driven with a non-zero amplitude.
    pub fn active(&self, t: f64) -> bool {
        self.reach() != 0.0
            && (self.omega != 0.0 || self.change.is_some_and(|c| c.w0 != 0.0))
            && self.since_start(t).is_some_and(|s| s > 0.0)
    }
}

/// The base grains for a disk of radius `radius` [d] as the paper places them:
/// diameter 1, without gaps ([`base_grains_spaced`] with diameter and spacing 1).
pub fn base_grains<D: Dim>(radius: f64, first_id: u32) -> Vec<GrainInit<D>> {
    base_grains_spaced(radius, 1.0, 1.0, first_id)
}

/// The base grains for a disk of radius `radius` [d]: diameter `diameter` [d], centres at
/// z = -diameter/2 (tops at z = 0) on a line (2D) or square lattice (3D) of spacing
/// `spacing` [d], centred on the axis. In 2D the row is the longest that fits in
/// [-R, R]; in 3D every lattice site of that row's span with its centre within R
/// carries a grain (as the LAMMPS decks' `region cylinder` does), so the jagged rim
/// reaches R. Ids start at `first_id`.
pub fn base_grains_spaced<D: Dim>(
    radius: f64,
    diameter: f64,
    spacing: f64,
    first_id: u32,
) -> Vec<GrainInit<D>> {
    let mut out = Vec::new();
    if 2.0 * radius + 1e-9 < diameter {
        return out;
    }
    // Number of lattice sites across the disk; the row is centred on r = 0.
    let n = ((2.0 * radius - diameter) / spacing + 1e-9).floor() as i64 + 1;
    let offset = -0.5 * (n as f64 - 1.0) * spacing;
    let site = |k: i64| offset + k as f64 * spacing;
    let mut id = first_id;
    let mut push = |x: f64, y: f64| {
        out.push(GrainInit {
            id,
            pos: D::vec(x, y, -0.5 * diameter),
            vel: D::vec(0.0, 0.0, 0.0),
            omega: D::ang(0.0, 0.0, 0.0),
            diameter,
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

    /// The paper's base as the rule stood before the layout keys: floor(2R) sites
    /// 1 d apart across the disk, centred, unit grains with tops at z = 0 (in 3D the
    /// square lattice's sites within R).
    fn papers_rule<D: Dim>(radius: f64) -> Vec<(f64, f64)> {
        let n = (2.0 * radius + 1e-9).floor() as i64;
        let site = |k: i64| -0.5 * (n as f64 - 1.0) + k as f64;
        let mut out = Vec::new();
        for ky in 0..if D::D == 2 { n.min(1) } else { n } {
            for kx in 0..n {
                let (x, y) = (site(kx), if D::D == 2 { 0.0 } else { site(ky) });
                if D::D == 2 || (x * x + y * y).sqrt() <= radius + 1e-9 {
                    out.push((x, y));
                }
            }
        }
        out
    }

    fn assert_papers_rule<D: Dim>(radius: f64) {
        let got = base_grains::<D>(radius, 3);
        let want = papers_rule::<D>(radius);
        assert_eq!(got.len(), want.len(), "R = {radius}, {}D", D::D);
        for (k, (g, (x, y))) in got.iter().zip(want).enumerate() {
            assert_eq!(g.id, 3 + k as u32);
            assert_eq!(g.pos, D::vec(x, y, -0.5), "R = {radius}, {}D", D::D);
            assert_eq!((g.diameter, g.kind), (1.0, Kind::Base));
        }
    }

    /// The default layout keys give the paper's base, grain for grain and bit for bit.
    #[test]
    fn the_default_layout_is_the_papers_base() {
        for r in [0.3, 0.5, 6.0, 6.3, 10.0, 20.25, 80.0] {
            assert_papers_rule::<Dim2>(r);
            assert_papers_rule::<Dim3>(r);
        }
        assert_eq!(base_grains::<Dim2>(6.3, 0).len(), 12);
        assert_eq!(base_grains::<Dim2>(0.3, 0).len(), 0);
    }

    #[test]
    fn a_spaced_base_keeps_its_tops_at_zero_and_fits_the_disk() {
        let b = base_grains_spaced::<Dim2>(40.0, 0.7, 1.2, 0);
        // (80 - 0.7) / 1.2 = 66.08: 67 sites, spanning 79.9 d with the end radii.
        assert_eq!(b.len(), 67);
        let last = b.last().unwrap().pos.x;
        assert!((b[0].pos.x + last).abs() < 1e-12, "centred");
        assert!(last + 0.35 <= 40.0 + 1e-9, "inside the disk: {last}");
        for g in &b {
            // A 2D position is (x, z).
            assert!((g.pos.y + 0.35).abs() < 1e-12 && g.diameter == 0.7);
        }
        for w in b.windows(2) {
            assert!((w[1].pos.x - w[0].pos.x - 1.2).abs() < 1e-12);
        }
    }

    #[test]
    fn drive_ramps_linearly_then_holds() {
        let d = Drive::new(0.08, 2.0 * std::f64::consts::PI * 1.428_571, 35.0, 10.0);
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

    #[test]
    fn a_live_change_is_continuous_and_reaches_its_target() {
        let w = 2.0 * std::f64::consts::PI * 1.428_571;
        let mut d = Drive::new(0.08, w, 35.0, 0.0);
        let t0 = 100.3;
        let (z0, v0) = (d.displacement(t0), d.velocity(t0));
        d.retarget(t0, 0.16, 1.5 * w);
        assert!(
            (d.displacement(t0) - z0).abs() < 1e-12,
            "no jump in position"
        );
        assert!((d.velocity(t0) - v0).abs() < 1e-9, "no jump in velocity");
        // The velocity stays the derivative of the displacement through the change.
        for t in [t0 + 1.0, t0 + 17.5, t0 + 34.9, t0 + 36.0, t0 + 80.0] {
            let h = 1e-6;
            let fd = (d.displacement(t + h) - d.displacement(t - h)) / (2.0 * h);
            assert!(
                (fd - d.velocity(t)).abs() < 1e-5,
                "t = {t}: {fd} vs {}",
                d.velocity(t)
            );
        }
        assert!((d.amplitude_at(t0 + 17.5) - 0.12).abs() < 1e-12);
        assert_eq!(d.amplitude_at(t0 + 40.0), 0.16);
        assert_eq!(d.omega_at(t0 + 40.0), 1.5 * w);
        assert_eq!(d.reach(), 0.16);
    }
}
