//! The NDT transport law solved exactly: dh/dt = -div(h v) with v = V(s) down-slope,
//! V from Eq. (1)/(16), V(s) = (c v_vib / mu^2) s / (1 - (s/mu)^2), planar (2D) or
//! axisymmetric (3D), by conservative finite volumes on a uniform grid.
//!
//! Cells i = 0..N cover [i, i+1] dr of [0, R]. Face flux F_j = (h_{j-1} + h_j)/2
//! V((h_{j-1} - h_j)/dr), weighted by the face's r in the axisymmetric case. Centre
//! (r = 0): no flux by symmetry. Disk edge R: free outflow, F_N = h_{N-1} V(s) with the
//! slope of the last interior face: grains leave over the rim, and the volume they carry
//! is summed in [`NdtPile::outflow`], so that volume at the start = volume on the disk +
//! outflow holds to round-off ([`NdtPile::balance`]).
//!
//! Steps are backward Euler solved by Newton's method (the Jacobian is tridiagonal), so
//! the diffusivity h V'(s), which diverges as s -> mu, costs no tiny explicit steps. A
//! step whose Newton iteration fails, or whose iterates reach a slope mu, is retried
//! with half the step; successful steps grow by 1.5x up to [`NdtPile::max_step`].
//!
//! Slopes at or above mu (a pile filled steeper than repose, as the DEM fills at 0.6)
//! have no flux in the model. [`NdtPile::relax`] brings them below (1 - ε) mu first, the
//! continuum's counterpart of the DEM's settling: it runs the same conservative scheme
//! with the law continued linearly beyond s_cap = (1 - ε) mu (V(s) = V(s_cap) +
//! V'(s_cap)(s - s_cap), a finite flux of very large diffusivity), until no face is
//! steeper than s_cap. The NDT velocity is proportional to v_vib, so the relaxed pile
//! does not depend on the drive: the pass runs at v_vib = 1 m/s in a pseudo-time and
//! costs no bag time. Whatever it pours over the rim is counted as outflow. Below s_cap
//! the regularised law is the exact one.
//!
//! Heights a Newton iterate leaves a hair below zero (at most 1e-12 m, at the dry foot)
//! are set to 0, and the volume this adds is summed in [`NdtPile::clamped`], so that the
//! balance stays exact; a step going further below zero is retried with half the step.

use crate::analysis::Geometry;

/// Why a pile cannot be made or advanced.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SynthError {
    #[error("NDT pile: {0}")]
    Bad(String),
}

/// The margin ε of [`NdtPile::relax`]: slopes are brought to at most (1 - ε) mu.
pub const RELAX_MARGIN: f64 = 0.02;

/// Height below zero a Newton step may leave and have clamped to 0 [m].
const CLAMP_LIMIT: f64 = 1e-12;

/// What [`NdtPile::relax`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RelaxReport {
    /// [1] steepest face slope before.
    pub max_slope_before: f64,
    /// [1] steepest face slope after (at most (1 - ε) mu).
    pub max_slope_after: f64,
    /// Implicit steps taken (0 when nothing was steeper than (1 - ε) mu).
    pub steps: u64,
    /// [m^2] (planar, per unit width) or [m^3 per radian] poured over the rim.
    pub outflow: f64,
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
    /// [m^2] (planar) or [m^3 per radian] (axisymmetric) that has left over the rim.
    pub outflow: f64,
    /// Volume added by clamping heights of at most 1e-12 m below zero to 0 (units of
    /// [`NdtPile::volume`]).
    pub clamped: f64,
    /// Implicit steps taken by [`NdtPile::advance`].
    pub steps: u64,
    /// Steps retried with half the step.
    pub retries: u64,
    /// Newton iterations over all steps tried.
    pub newton_iterations: u64,
    dr: f64,
    /// The step the controller will try next [s].
    next_step: f64,
    /// Slope beyond which the law is continued linearly ([`NdtPile::relax`] only).
    cap: Option<f64>,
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
        for (name, v) in [("h_centre", h_centre), ("slope", slope)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SynthError::Bad(format!("{name} = {v} must be positive")));
            }
        }
        if slope >= mu {
            return Err(SynthError::Bad(format!(
                "slope {slope} >= mu {mu}: the model diverges (NdtPile::from_heights and \
                 relax take such piles)"
            )));
        }
        NdtPile::from_profile(geometry, c, mu, v_vib, radius, cells, |r| {
            (h_centre - slope * r).max(0.0)
        })
    }

    /// A pile of surface height `h(r)` [m] (r in [0, radius]), each cell holding the
    /// average of `h` over it (Simpson's rule, planar weight: the r weight changes it at
    /// O(dr^2) only). Any slope is accepted; run [`NdtPile::relax`] before advancing a
    /// pile steeper than mu.
    pub fn from_profile(
        geometry: Geometry,
        c: f64,
        mu: f64,
        v_vib: f64,
        radius: f64,
        cells: usize,
        h: impl Fn(f64) -> f64,
    ) -> Result<NdtPile, SynthError> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(SynthError::Bad(format!(
                "radius = {radius} must be positive"
            )));
        }
        let dr = radius / cells.max(1) as f64;
        let heights = (0..cells)
            .map(|i| {
                let (a, b) = (i as f64 * dr, (i + 1) as f64 * dr);
                (h(a) + 4.0 * h(0.5 * (a + b)) + h(b)) / 6.0
            })
            .collect();
        NdtPile::from_heights(geometry, c, mu, v_vib, radius, heights)
    }

    /// A pile of the given cell heights [m] over [0, radius] [m].
    pub fn from_heights(
        geometry: Geometry,
        c: f64,
        mu: f64,
        v_vib: f64,
        radius: f64,
        h: Vec<f64>,
    ) -> Result<NdtPile, SynthError> {
        for (name, v) in [("c", c), ("mu", mu), ("radius", radius)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SynthError::Bad(format!("{name} = {v} must be positive")));
            }
        }
        if !(v_vib.is_finite() && v_vib >= 0.0) {
            return Err(SynthError::Bad(format!(
                "v_vib = {v_vib} must be at least 0"
            )));
        }
        if h.len() < 4 {
            return Err(SynthError::Bad(format!(
                "{} cells, need at least 4",
                h.len()
            )));
        }
        if let Some((i, x)) = h
            .iter()
            .enumerate()
            .find(|(_, x)| !(x.is_finite() && **x >= 0.0))
        {
            return Err(SynthError::Bad(format!(
                "height {x} m of cell {i} must be finite and at least 0"
            )));
        }
        let dr = radius / h.len() as f64;
        Ok(NdtPile {
            geometry,
            c,
            mu,
            v_vib,
            radius,
            h,
            t: 0.0,
            max_step: 1e-3,
            outflow: 0.0,
            clamped: 0.0,
            steps: 0,
            retries: 0,
            newton_iterations: 0,
            dr,
            next_step: 1e-3,
            cap: None,
        })
    }

    /// [m] the cell width.
    pub fn dr(&self) -> f64 {
        self.dr
    }

    /// [m/s] V(s) and dV/ds, odd in s; continued linearly beyond the cap when one is set.
    fn vel(&self, s: f64) -> (f64, f64) {
        let a = self.c * self.v_vib / (self.mu * self.mu);
        let exact = |s: f64| {
            let x = s / self.mu;
            let d = 1.0 - x * x;
            (a * s / d, a * (1.0 + x * x) / (d * d))
        };
        match self.cap {
            Some(cap) if s.abs() > cap => {
                let (v, dv) = exact(cap);
                (s.signum() * v + dv * (s - s.signum() * cap), dv)
            }
            _ => exact(s),
        }
    }

    /// [m/s] the NDT velocity V at face j (1..N; N is the rim), from the current heights.
    pub fn face_velocity(&self, j: usize) -> f64 {
        let n = self.h.len();
        let j = j.clamp(1, n);
        let (l, r) = if j == n { (n - 2, n - 1) } else { (j - 1, j) };
        self.vel((self.h[l] - self.h[r]) / self.dr).0
    }

    /// [m/s] the NDT velocity at `r` [m] (linear between faces; 0 at the centre and
    /// beyond the rim).
    pub fn velocity_at(&self, r: f64) -> f64 {
        let r = r.abs();
        if r >= self.radius {
            return 0.0;
        }
        let u = r / self.dr;
        let j = u.floor() as usize;
        let w = u - j as f64;
        let f = |j: usize| {
            if j == 0 { 0.0 } else { self.face_velocity(j) }
        };
        (1.0 - w) * f(j) + w * f(j + 1)
    }

    /// [1] the steepest |slope| over the interior faces.
    pub fn max_slope(&self) -> f64 {
        self.h
            .windows(2)
            .map(|w| ((w[0] - w[1]) / self.dr).abs())
            .fold(0.0, f64::max)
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

    /// Volume on the disk + outflow - clamped: constant over the pile's life, up to
    /// round-off (units of [`NdtPile::volume`]).
    pub fn balance(&self) -> f64 {
        self.volume() + self.outflow - self.clamped
    }

    /// Advances by `dt` [s] at the current `v_vib`.
    pub fn advance(&mut self, dt: f64) -> Result<(), SynthError> {
        let v = self.v_vib;
        self.advance_with(dt, |_| v)
    }

    /// Advances by `dt` [s], `v_vib(t)` [m/s] taken at the end of each step (backward
    /// Euler).
    pub fn advance_with(&mut self, dt: f64, v_vib: impl Fn(f64) -> f64) -> Result<(), SynthError> {
        if !(dt.is_finite() && dt >= 0.0) {
            return Err(SynthError::Bad(format!("step {dt} s must be at least 0")));
        }
        let end = self.t + dt;
        let mut step = self.next_step.min(self.max_step);
        while self.t < end - 1e-15 {
            let h = step.min(end - self.t);
            self.v_vib = v_vib(self.t + h);
            match self.implicit_step(h) {
                Some(next) => {
                    self.accept(next, h);
                    self.t += h;
                    self.steps += 1;
                    // A step cut short by the end of the interval says nothing of the
                    // step the controller may try next.
                    if h >= step {
                        step = (step * 1.5).min(self.max_step);
                    }
                }
                None => {
                    self.retries += 1;
                    step = 0.5 * h;
                    if step < 1e-12 {
                        return Err(SynthError::Bad(format!(
                            "no step converges at t = {} s (max slope {:.6} against mu = {})",
                            self.t,
                            self.max_slope(),
                            self.mu
                        )));
                    }
                }
            }
        }
        self.next_step = step;
        Ok(())
    }

    /// Takes the converged heights of a step of `dt` [s]: the rim flux at the new state
    /// (the one the Newton residual balanced) is the outflow; near-zero negatives are
    /// clamped and counted.
    fn accept(&mut self, next: Vec<f64>, dt: f64) {
        let n = next.len();
        let (wf, vol) = self.weights();
        self.h = next;
        let s = (self.h[n - 2] - self.h[n - 1]) / self.dr;
        self.outflow += dt * wf[n] * self.h[n - 1] * self.vel(s).0;
        for (h, v) in self.h.iter_mut().zip(&vol) {
            if *h < 0.0 {
                self.clamped += -*h * v;
                *h = 0.0;
            }
        }
    }

    /// Brings every face slope to at most (1 - [`RELAX_MARGIN`]) mu, conserving volume
    /// (what pours over the rim joins [`NdtPile::outflow`]); see the module header. Time,
    /// `v_vib` and the step controller are left as they were.
    pub fn relax(&mut self) -> Result<RelaxReport, SynthError> {
        let cap = (1.0 - RELAX_MARGIN) * self.mu;
        let before = self.max_slope();
        let mut report = RelaxReport {
            max_slope_before: before,
            max_slope_after: before,
            steps: 0,
            outflow: 0.0,
        };
        if before <= cap {
            return Ok(report);
        }
        let saved = (self.t, self.v_vib, self.steps, self.next_step);
        let out0 = self.outflow;
        self.cap = Some(cap);
        self.v_vib = 1.0;
        // Pseudo-time at v_vib = 1 m/s: the steepest parts relax over about dr / V(cap).
        let mut step = 1e-3 * self.dr / self.vel(cap).0;
        let mut result = Ok(());
        while self.max_slope() > cap {
            if report.steps > 1_000_000 {
                result = Err(SynthError::Bad(format!(
                    "relaxing slopes above {cap:.4} (mu = {}) did not end in 1e6 steps; max \
                     slope still {:.4}",
                    self.mu,
                    self.max_slope()
                )));
                break;
            }
            match self.implicit_step(step) {
                Some(next) => {
                    self.accept(next, step);
                    report.steps += 1;
                    step *= 1.5;
                }
                None => {
                    step *= 0.5;
                    if step < 1e-18 {
                        result = Err(SynthError::Bad(format!(
                            "relaxing slopes above {cap:.4}: no step converges (max slope \
                             {:.4})",
                            self.max_slope()
                        )));
                        break;
                    }
                }
            }
        }
        self.cap = None;
        (self.t, self.v_vib, self.steps, self.next_step) = saved;
        result?;
        report.max_slope_after = self.max_slope();
        report.outflow = self.outflow - out0;
        Ok(report)
    }

    /// One backward-Euler step by Newton's method; None if it fails.
    fn implicit_step(&mut self, dt: f64) -> Option<Vec<f64>> {
        let (h, iterations) = self.newton(dt);
        self.newton_iterations += iterations;
        h
    }

    /// Newton's iteration of a step: the new heights (None if it fails) and the
    /// iterations it took.
    fn newton(&self, dt: f64) -> (Option<Vec<f64>>, u64) {
        let n = self.h.len();
        let (wf, vol) = self.weights();
        let old = &self.h;
        let mut h = old.clone();
        let (mut f, mut dl, mut dr_) = (vec![0.0; n + 1], vec![0.0; n + 1], vec![0.0; n + 1]);
        let mut res = vec![0.0; n];
        let (mut a, mut b, mut cc) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for it in 1..=30 {
            // Face fluxes and their derivatives wrt the left and right cells.
            for j in 1..n {
                let s = (h[j - 1] - h[j]) / self.dr;
                if self.cap.is_none() && s.abs() >= self.mu {
                    return (None, it);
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
            for i in 0..n {
                res[i] = (h[i] - old[i]) * vol[i] + dt * (wf[i + 1] * f[i + 1] - wf[i] * f[i]);
                b[i] = vol[i] + dt * (wf[i + 1] * dl[i + 1] - wf[i] * dr_[i]);
                a[i] = if i > 0 { -dt * wf[i] * dl[i] } else { 0.0 };
                cc[i] = if i + 1 < n {
                    dt * wf[i + 1] * dr_[i + 1]
                } else {
                    0.0
                };
            }
            b[n - 1] = vol[n - 1] + dt * (wf[n] * d_out_last - wf[n - 1] * dr_[n - 1]);
            a[n - 1] += dt * wf[n] * d_out_prev;
            let Some(delta) = thomas(&a, &b, &cc, &res) else {
                return (None, it);
            };
            let mut big = 0.0f64;
            for i in 0..n {
                h[i] -= delta[i];
                big = big.max(delta[i].abs());
            }
            if !big.is_finite() {
                return (None, it);
            }
            if big < 1e-13 {
                if self.cap.is_none()
                    && h.windows(2)
                        .any(|w| (w[0] - w[1]).abs() >= self.mu * self.dr)
                {
                    return (None, it);
                }
                return (h.iter().all(|&x| x >= -CLAMP_LIMIT).then_some(h), it);
            }
        }
        (None, 30)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// |balance - initial| / initial.
    fn drift(p: &NdtPile, v0: f64) -> f64 {
        (p.balance() - v0).abs() / v0
    }

    #[test]
    fn the_pile_conserves_volume_minus_the_outflow_and_flattens() {
        for g in [Geometry::Planar, Geometry::Axisymmetric] {
            let mut p = NdtPile::cone(g, 0.068, 0.35, 0.05, 0.04, 0.012, 0.3, 800).unwrap();
            let v0 = p.volume();
            p.advance(0.5).unwrap();
            let v1 = p.volume();
            assert!(v1 < v0 && v1 > 0.3 * v0, "{g:?}: {v0} -> {v1}");
            assert!(p.height_at(0.0) < 0.012, "{g:?}");
            // Exact balance: what is gone left over the rim.
            assert!(
                p.outflow > 0.0 && drift(&p, v0) < 1e-12,
                "{g:?}: {}",
                drift(&p, v0)
            );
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

    /// A pile filled at slope 0.6 (the DEM's fill) with mu = 0.3: relaxed below
    /// (1 - ε) mu, then run, conserving volume exactly, for a steep pile (slope 1.5 mu)
    /// and one a hair below mu (0.99 mu, relaxed too), with steps as large as 50 ms.
    #[test]
    fn slopes_above_mu_are_relaxed_and_the_balance_stays_exact() {
        let mu = 0.3;
        for g in [Geometry::Planar, Geometry::Axisymmetric] {
            for (slope, max_step) in [(0.6, 1e-3), (1.5 * mu, 0.05), (0.99 * mu, 0.05)] {
                let r = 0.04;
                let mut p = NdtPile::from_profile(g, 0.048, mu, 0.05, r, 1600, |x| {
                    (slope * (r - x)).max(0.0)
                })
                .unwrap();
                p.max_step = max_step;
                let v0 = p.volume();
                let rep = p.relax().unwrap();
                assert!(rep.max_slope_before > 0.98 * mu && rep.steps > 0, "{rep:?}");
                assert!(rep.max_slope_after <= (1.0 - RELAX_MARGIN) * mu, "{rep:?}");
                assert!(drift(&p, v0) < 1e-12, "{g:?} {slope}: {}", drift(&p, v0));
                assert_eq!(p.t, 0.0);
                p.advance(1.0).unwrap();
                let d = drift(&p, v0);
                eprintln!(
                    "{g:?} slope {slope:.3}: relaxed in {} steps ({:.1} % poured off), then \
                     {} steps ({} retries) to 1 s; max slope {:.4}, left {:.1} %, balance \
                     drift {d:.2e}, clamped {:.2e}",
                    rep.steps,
                    100.0 * rep.outflow / v0,
                    p.steps,
                    p.retries,
                    p.max_slope(),
                    100.0 * p.volume() / v0,
                    p.clamped / v0
                );
                assert!(d < 1e-12, "{g:?} {slope}: {d}");
                assert!(p.h.iter().all(|h| h.is_finite() && *h >= 0.0));
                assert!(p.max_slope() < mu && p.outflow > rep.outflow);
            }
        }
    }

    #[test]
    fn bad_piles_are_refused() {
        let g = Geometry::Planar;
        assert!(NdtPile::from_heights(g, 0.05, 0.3, 0.05, 0.04, vec![0.0; 3]).is_err());
        assert!(NdtPile::from_heights(g, 0.05, 0.3, 0.05, 0.04, vec![f64::NAN; 8]).is_err());
        assert!(NdtPile::from_heights(g, -0.05, 0.3, 0.05, 0.04, vec![0.0; 8]).is_err());
        assert!(NdtPile::cone(g, 0.05, 0.3, 0.05, 0.04, 0.01, 0.3, 100).is_err());
    }
}
