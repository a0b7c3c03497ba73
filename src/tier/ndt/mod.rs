//! The continuum tier, `model: ndt`: instead of grains, the pile height h(r, t) evolved
//! by the NDT transport law (paper Eq. 1/16), dh/dt = -div(h v̄), v̄ = (c v_vib / mu^2)
//! |∇h| / (1 - (|∇h|/mu)^2) down-slope, planar (2D scenes) or axisymmetric (3D), with
//! free outflow at the disk edge ([`solver`]). It publishes what the DEM publishes
//! except grains: `/profile` through the same profiler model (pixels, pitch, rate,
//! noise, dropouts, range), `/vibration` from the same drive (ramp, live changes) and
//! `/clock`, on the same schedules; hundreds of times faster than real time.
//!
//! Initial state: the surface of the heap the DEM scene fills, h(r) = fill_slope
//! (fill_radius - r) for r < fill_radius (`pile.fill_slope`, `pile.fill_radius_mm`; the
//! packing fraction only sets how many grains the DEM puts under that surface). The
//! DEM fill is steeper than repose and collapses while it settles; here
//! [`solver::NdtPile::relax`] brings every slope below (1 - ε) mu first (what it pours
//! over the rim counts as outflow), then the ramp starts at bag time 0.
//!
//! c and mu: `ndt.c` / `ndt.mu` when given, else [`crate::scene::ndt_defaults::MEASURED_FITS`], heapflow's own DEM
//! fits for the same grains, else the paper's 2D values c = 0.068, mu = 0.28
//! ([`crate::scene::ndt_defaults::choose_c_mu`]); the run's notes say which and why.
//!
//! Time stepping is the tier's own (implicit, adaptive, at most `ndt.max_dt_s`, and
//! ending on every output stamp): the DEM keys `integrator.*`, `contact.*` and the
//! settling keys `pile.settle_ke`, `pile.*_settle_s` are accepted in the scene (files
//! are shared between tiers) but not used. See docs/continuum.md.

pub mod solver;

use crate::analysis::Geometry;
use crate::dem::base::Drive;
use crate::instruments::laser::Profiler;
use crate::io::msgs::{Clock, VibrationState};
use crate::scene::ndt_defaults::NdtChoice;
use crate::scene::{Model, ParamValue, Scene, SceneError};
use crate::tier::core::{Output, Schedule, SimError, Tier};
use crate::units::{header, stamp};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use solver::{NdtPile, RelaxReport};
use std::f64::consts::PI;
use std::time::{Duration, Instant};

/// [m] the initial surface of a scene's heap at `r` [m]: the DEM's fill shape.
pub fn initial_height(scene: &Scene, r: f64) -> f64 {
    (scene.pile.fill_slope * (scene.fill_radius_mm() * 1e-3 - r)).max(0.0)
}

/// A grain-scale texture carried by the flow: Gaussian bumps about one grain apart,
/// each moving at the local NDT velocity; gaps opening behind them are filled with new
/// bumps, so the surface stays textured.
#[derive(Clone, Debug)]
struct Texture {
    /// (x [m], amplitude [m]), sorted by x.
    bumps: Vec<(f64, f64)>,
    /// [m] Gaussian sigma of a bump.
    width: f64,
    /// [m] mean spacing (the grain diameter).
    spacing: f64,
    /// [m] scale of the amplitudes (set so that the texture's rms is as asked at t = 0).
    amplitude: f64,
    /// [m] the disk radius: bumps past it leave.
    radius: f64,
    rng: Pcg64,
}

impl Texture {
    fn new(rms: f64, grain: f64, radius: f64, seed: u64) -> Texture {
        let mut t = Texture {
            bumps: Vec::new(),
            width: grain / 3.0,
            spacing: grain,
            amplitude: 1.0,
            radius,
            rng: Pcg64::seed_from_u64(seed ^ 0x6a09_e667_f3bc_c909),
        };
        let mut x = -2.0 * grain;
        while x < radius + 2.0 * grain {
            let a = t.draw();
            t.bumps.push((x, a));
            x += grain * (0.5 + t.rng.random::<f64>());
        }
        // Normalise to the asked rms over the disk.
        let n = 4000;
        let ms = (0..n)
            .map(|k| t.height(radius * (k as f64 + 0.5) / n as f64).powi(2))
            .sum::<f64>()
            / n as f64;
        let scale = if ms > 0.0 { rms / ms.sqrt() } else { 0.0 };
        for b in &mut t.bumps {
            b.1 *= scale;
        }
        t.amplitude = scale;
        t
    }

    /// A new bump's amplitude: random sign, magnitude in [0.3, 1] times the scale.
    fn draw(&mut self) -> f64 {
        let m = 0.3 + 0.7 * self.rng.random::<f64>();
        self.amplitude * if self.rng.random::<bool>() { m } else { -m }
    }

    /// Moves the bumps by the pile's velocity over `dt` [s], drops those past the rim
    /// and fills gaps wider than 1.5 grains.
    fn advect(&mut self, pile: &NdtPile, dt: f64) {
        for b in &mut self.bumps {
            b.0 += pile.velocity_at(b.0) * dt;
        }
        let reach = self.radius + 2.0 * self.spacing;
        self.bumps.retain(|b| b.0 < reach);
        self.bumps.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut k = 0;
        while k + 1 < self.bumps.len() {
            if self.bumps[k + 1].0 - self.bumps[k].0 > 1.5 * self.spacing {
                let x = 0.5 * (self.bumps[k].0 + self.bumps[k + 1].0);
                let a = self.draw();
                self.bumps.insert(k + 1, (x, a));
            } else {
                k += 1;
            }
        }
        if self.bumps.last().is_some_and(|b| b.0 < self.radius) {
            let x = self.bumps.last().map_or(0.0, |b| b.0) + self.spacing;
            let a = self.draw();
            self.bumps.push((x, a));
        }
    }

    /// [m] the texture at `x` [m].
    fn height(&self, x: f64) -> f64 {
        let reach = 5.0 * self.width;
        let first = self.bumps.partition_point(|b| b.0 < x - reach);
        self.bumps[first..]
            .iter()
            .take_while(|b| b.0 <= x + reach)
            .map(|&(x0, a)| a * (-0.5 * ((x - x0) / self.width).powi(2)).exp())
            .sum()
    }
}

/// Wall time spent by the tier.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContinuumTimers {
    /// Solving the NDT law.
    pub solver: Duration,
    /// Texture, profiles, vibration states, clocks.
    pub output: Duration,
}

/// A scene's continuum simulation, from the relaxed heap to the end of the vibration run.
pub struct ContinuumSim {
    /// The scene (physical units).
    pub scene: Scene,
    /// The pile.
    pub pile: NdtPile,
    /// c and mu used, and why.
    pub choice: NdtChoice,
    /// What relaxing the initial heap did.
    pub relaxed: RelaxReport,
    /// Volume of the heap as filled, before relaxing (units of [`NdtPile::volume`]).
    pub volume_filled: f64,
    /// Warnings (Γ outside the paper's range).
    pub warnings: Vec<String>,
    /// What the user should know: the c and mu chosen and why, the relaxation, the DEM
    /// keys left unused.
    pub notes: Vec<String>,
    /// Wall time spent.
    pub timers: ContinuumTimers,
    drive: Drive,
    profiler: Profiler,
    texture: Option<Texture>,
    started: bool,
    /// Bag time [ns].
    now_ns: u64,
    /// Bag time the pile has been solved to [ns] (at most `now_ns`).
    pile_ns: u64,
    total_ns: u64,
    profile: Option<Schedule>,
    vibration: Option<Schedule>,
    clock: Option<Schedule>,
}

impl ContinuumSim {
    /// Builds the heap of a `model: ndt` scene and relaxes it.
    pub fn prepare(scene: &Scene) -> Result<ContinuumSim, SimError> {
        Self::prepare_with(scene, |r| initial_height(scene, r))
    }

    /// Builds a `model: ndt` scene's heap from the surface `surface` (r [m], h [m]),
    /// e.g. a DEM pile's settled smoothed profile, instead of the fill, and relaxes it
    /// as [`ContinuumSim::prepare`] does: linear between the points, the nearest point's
    /// height outside them, negative heights as 0. Needs at least 2 points, sorted by
    /// r, every value finite.
    pub fn prepare_from_surface(
        scene: &Scene,
        surface: &[(f64, f64)],
    ) -> Result<ContinuumSim, SimError> {
        let bad = |m: String| SimError::Pile(format!("model: ndt: initial surface: {m}"));
        if surface.len() < 2 {
            return Err(bad(format!("{} points, need at least 2", surface.len())));
        }
        if let Some(p) = surface
            .iter()
            .find(|p| !(p.0.is_finite() && p.1.is_finite()))
        {
            return Err(bad(format!("point {p:?} is not finite")));
        }
        if surface.windows(2).any(|w| w[1].0 <= w[0].0) {
            return Err(bad("points not sorted by increasing r".into()));
        }
        let h = |r: f64| {
            let k = surface.partition_point(|p| p.0 <= r);
            let v = if k == 0 {
                surface[0].1
            } else if k == surface.len() {
                surface[k - 1].1
            } else {
                let (a, b) = (surface[k - 1], surface[k]);
                a.1 + (b.1 - a.1) * (r - a.0) / (b.0 - a.0)
            };
            v.max(0.0)
        };
        Self::prepare_with(scene, h)
    }

    fn prepare_with(scene: &Scene, initial: impl Fn(f64) -> f64) -> Result<ContinuumSim, SimError> {
        if scene.model() != Model::Ndt {
            return Err(SimError::Scene(SceneError {
                key: Some("model".into()),
                message: format!("the continuum tier runs model: ndt, got {}", scene.model),
                origin: "scene".into(),
            }));
        }
        scene.validate()?;
        let choice = scene.ndt_c_mu();
        let geometry = if scene.dimension == 2 {
            Geometry::Planar
        } else {
            Geometry::Axisymmetric
        };
        let radius = scene.base.radius_mm * 1e-3;
        let cells = (radius / (scene.ndt.cell_um * 1e-6)).round() as usize;
        let bad = |e: solver::SynthError| SimError::Pile(format!("model: ndt: {e}"));
        let mut pile =
            NdtPile::from_profile(geometry, choice.c, choice.mu, 0.0, radius, cells, initial)
                .map_err(bad)?;
        pile.max_step = scene.ndt.max_dt_s;
        let volume_filled = pile.volume();
        let relaxed = pile.relax().map_err(bad)?;
        let v = &scene.vibration;
        let drive = Drive::new(
            v.amplitude_mm * 1e-3,
            2.0 * PI * v.frequency_hz,
            v.ramp_s,
            0.0,
        );
        let mut notes = vec![
            format!(
                "model: ndt, {} on {cells} cells of {} um: c = {}, mu = {} ({})",
                match geometry {
                    Geometry::Planar => "planar (2D)",
                    Geometry::Axisymmetric => "axisymmetric (3D)",
                },
                scene.ndt.cell_um,
                choice.c,
                choice.mu,
                choice.why
            ),
            "model: ndt steps implicitly (at most ndt.max_dt_s); the DEM keys contact.*, \
             integrator.*, pile.packing_fraction and pile.*settle* are not used"
                .to_string(),
        ];
        if relaxed.steps > 0 {
            notes.push(format!(
                "the heap as filled (slope {:.3}) is steeper than (1 - {}) mu = {:.4}: relaxed \
                 to slope {:.4} before the ramp, {:.1} % of its volume poured over the rim",
                relaxed.max_slope_before,
                solver::RELAX_MARGIN,
                (1.0 - solver::RELAX_MARGIN) * choice.mu,
                relaxed.max_slope_after,
                100.0 * relaxed.outflow / volume_filled
            ));
        }
        let texture = (scene.ndt.roughness_um > 0.0).then(|| {
            Texture::new(
                scene.ndt.roughness_um * 1e-6,
                scene.grain.diameter_mm * 1e-3,
                radius,
                scene.seed,
            )
        });
        Ok(ContinuumSim {
            scene: scene.clone(),
            pile,
            choice,
            relaxed,
            volume_filled,
            warnings: crate::tier::warnings::gamma_warning(scene)
                .into_iter()
                .collect(),
            notes,
            timers: ContinuumTimers::default(),
            drive,
            profiler: Profiler::new(scene),
            texture,
            started: false,
            now_ns: 0,
            pile_ns: 0,
            total_ns: ((v.ramp_s + scene.duration_s) * 1e9).round() as u64,
            profile: Schedule::new(scene.profiler.rate_hz),
            vibration: Schedule::new(scene.vibration_rate_hz),
            clock: Schedule::new(scene.clock_rate_hz),
        })
    }

    /// [m/s] v_vib = A 2 pi f of the drive at bag time `t` [s], ramp included.
    pub fn v_vib_at(&self, t: f64) -> f64 {
        self.drive.ramp_factor(t) * self.drive.amplitude_at(t) * self.drive.omega_at(t)
    }

    /// Advances to the next output stamp and returns the outputs due there (the first
    /// call returns those at bag time 0). Returns an empty list once the run is over.
    pub fn advance(&mut self) -> Result<Vec<Output>, SimError> {
        if !self.started {
            self.started = true;
            return Ok(self.outputs_due());
        }
        if self.finished() {
            return Ok(Vec::new());
        }
        let next = [self.profile, self.vibration, self.clock]
            .iter()
            .flatten()
            .map(Schedule::next_ns)
            .min()
            .unwrap_or(u64::MAX)
            .min(self.total_ns);
        self.now_ns = next;
        // /vibration and /clock come from the drive's closed form: only a profile (or
        // the end) needs the pile, so the solver's steps are not cut at every 1 ms.
        let profile_due = self.profile.is_some_and(|p| p.next_ns() <= next);
        if profile_due || next >= self.total_ns {
            self.integrate_to(next)?;
        }
        Ok(self.outputs_due())
    }

    /// Solves the pile up to the current bag time. The tier solves it only at profile
    /// stamps and at the end (the other outputs do not need it); a caller that reads
    /// the pile at another output's stamp calls this first. It ends a solver step
    /// there, as a profile stamp does.
    pub fn solve_to_now(&mut self) -> Result<(), SimError> {
        self.integrate_to(self.now_ns)
    }

    /// Solves the pile up to bag time `t_ns` and moves the texture with the flow.
    fn integrate_to(&mut self, t_ns: u64) -> Result<(), SimError> {
        if t_ns <= self.pile_ns {
            return Ok(());
        }
        let t0 = Instant::now();
        let dt = (t_ns - self.pile_ns) as f64 * 1e-9;
        let drive = self.drive;
        let v_vib = |t: f64| drive.ramp_factor(t) * drive.amplitude_at(t) * drive.omega_at(t);
        self.pile.advance_with(dt, v_vib).map_err(|e| {
            SimError::BlowUp(format!(
                "model: ndt: at t = {:.6} s: {e}",
                self.pile_ns as f64 * 1e-9
            ))
        })?;
        self.pile_ns = t_ns;
        self.timers.solver += t0.elapsed();
        if let Some(tex) = &mut self.texture {
            let t1 = Instant::now();
            tex.advect(&self.pile, dt);
            self.timers.output += t1.elapsed();
        }
        Ok(())
    }

    /// Outputs whose stamp is now or earlier.
    fn outputs_due(&mut self) -> Vec<Output> {
        let t0 = Instant::now();
        let now = self.now_ns;
        let mut out = Vec::new();
        if let Some(t) = self.clock.as_mut().and_then(|s| s.take_due(now)) {
            out.push(Output::Clock(Clock { clock: stamp(t) }));
        }
        if let Some(t) = self.vibration.as_mut().and_then(|s| s.take_due(now)) {
            out.push(Output::Vibration(self.vibration_state(t)));
        }
        if let Some(t) = self.profile.as_mut().and_then(|s| s.take_due(now)) {
            let clean = self.surface();
            out.push(Output::Profile(
                self.profiler.scan_heights(clean, header(t, "profiler")),
            ));
        }
        self.timers.output += t0.elapsed();
        out
    }

    /// [m] the surface at the profiler's pixels: the pile plus its texture where there
    /// is material, the bare disk (0) where there is none, NaN beyond the disk.
    pub fn surface(&self) -> Vec<f64> {
        let p = &self.profiler;
        (0..p.pixels)
            .map(|k| {
                let x = p.x_min + k as f64 * p.pitch;
                if x.abs() > self.pile.radius {
                    return f64::NAN;
                }
                let h = self.pile.height_at(x);
                match &self.texture {
                    Some(t) if h > 0.0 => (h + t.height(x)).max(0.0),
                    _ => h,
                }
            })
            .collect()
    }

    /// The base's state at bag time `t_ns`, from the drive's closed form.
    fn vibration_state(&self, t_ns: u64) -> VibrationState {
        let t = t_ns as f64 * 1e-9;
        let d = &self.drive;
        let (a, w) = (d.amplitude_at(t), d.omega_at(t));
        VibrationState {
            header: header(t_ns, "base"),
            t: t - self.scene.vibration.ramp_s,
            amplitude: a,
            frequency: w / (2.0 * PI),
            gamma: a * w * w / self.scene.gravity_m_s2,
            v_vib: a * w,
            ramp: d.ramp_factor(t),
            displacement: d.displacement(t),
            velocity: d.velocity(t),
            phase: d.phase_at(t).rem_euclid(2.0 * PI),
            // No grains: the continuum has none to count.
            grains_on_disk: 0,
            grains_removed: 0,
        }
    }

    /// True when the run is over.
    pub fn finished(&self) -> bool {
        self.started && self.now_ns >= self.total_ns
    }

    /// Bag time [s]: 0 at the start of the ramp.
    pub fn bag_time_s(&self) -> f64 {
        self.now_ns as f64 * 1e-9
    }

    /// Applies a live parameter change, as [`crate::tier::dem::Simulation::set_live`] does:
    /// the drive is retargeted (ramped, phase continuous), the profiler's noise and the
    /// output rates change from the next output.
    pub fn set_live(&mut self, key: &str, value: ParamValue) -> Result<(), SceneError> {
        self.scene.set_param_live(key, value)?;
        let now = self.now_ns;
        // The change holds from now: the pile must have seen the old drive until then.
        if let Err(e) = self.integrate_to(now) {
            return Err(SceneError {
                key: Some(key.to_string()),
                message: format!("cannot apply the change: {e}"),
                origin: crate::scene::SET_PARAM_ORIGIN.into(),
            });
        }
        let v = &self.scene.vibration;
        match key {
            "vibration.amplitude_mm" | "vibration.frequency_hz" => self.drive.retarget(
                self.bag_time_s(),
                v.amplitude_mm * 1e-3,
                2.0 * PI * v.frequency_hz,
            ),
            "profiler.noise_um" => self.profiler.noise = self.scene.profiler.noise_um * 1e-6,
            "profiler.dropout_prob" => self.profiler.dropout = self.scene.profiler.dropout_prob,
            "vibration_rate_hz" => {
                self.vibration = Schedule::rerate(self.vibration, self.scene.vibration_rate_hz, now)
            }
            "clock_rate_hz" => {
                self.clock = Schedule::rerate(self.clock, self.scene.clock_rate_hz, now)
            }
            // Only 0 gets past the scene's checks: there is no /grains to turn off.
            _ => {}
        }
        Ok(())
    }
}

impl Tier for ContinuumSim {
    fn advance(&mut self) -> Result<Vec<Output>, SimError> {
        ContinuumSim::advance(self)
    }
    fn finished(&self) -> bool {
        ContinuumSim::finished(self)
    }
    fn bag_time_s(&self) -> f64 {
        ContinuumSim::bag_time_s(self)
    }
    fn set_live(&mut self, key: &str, value: ParamValue) -> Result<(), SceneError> {
        ContinuumSim::set_live(self, key, value)
    }
    fn warnings(&self) -> &[String] {
        &self.warnings
    }
    fn notes(&self) -> &[String] {
        &self.notes
    }
    fn scene(&self) -> &Scene {
        &self.scene
    }
    fn ready(&self) -> String {
        format!(
            "continuum NDT pile ready ({}D, {} cells, c = {}, mu = {})",
            self.scene.dimension,
            self.pile.h.len(),
            self.choice.c,
            self.choice.mu
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(roughness_um: f64) -> Scene {
        let mut s = Scene::default();
        s.set_param("model", "ndt".into()).unwrap();
        s.set_param("ndt.roughness_um", roughness_um.into())
            .unwrap();
        s
    }

    /// The texture has the asked rms at the start and moves outward with the flow.
    #[test]
    fn the_texture_has_its_rms_and_moves_with_the_flow() {
        let smooth = ContinuumSim::prepare(&scene(0.0)).unwrap();
        let mut rough = ContinuumSim::prepare(&scene(30.0)).unwrap();
        let (a, b) = (smooth.surface(), rough.surface());
        let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| y - x).collect();
        let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
        assert!((rms / 30e-6 - 1.0).abs() < 0.1, "rms {rms}");
        let tex = rough.texture.clone().unwrap();
        let x0: Vec<f64> = tex.bumps.iter().map(|b| b.0).collect();
        // 1 s of flow: bumps in the middle of the slope move outward, none inward.
        while rough.bag_time_s() < 1.25 {
            rough.advance().unwrap();
        }
        let tex1 = rough.texture.as_ref().unwrap();
        let near = |x: f64| {
            tex1.bumps
                .iter()
                .map(|b| b.0 - x)
                .filter(|d| d.abs() < 1e-3)
                .count()
        };
        assert!(near(0.0) > 0, "the texture keeps covering the centre");
        let moved: Vec<f64> = tex
            .bumps
            .iter()
            .zip(&x0)
            .filter(|(_, x)| (0.015..0.025).contains(*x))
            .map(|(b, x)| {
                // The bump of the same amplitude now, nearest downstream.
                tex1.bumps
                    .iter()
                    .filter(|c| c.1 == b.1)
                    .map(|c| c.0 - x)
                    .fold(f64::INFINITY, |m, d| if d.abs() < m.abs() { d } else { m })
            })
            .collect();
        assert!(!moved.is_empty());
        for d in &moved {
            assert!(*d > 1e-5 && *d < 0.02, "moved {d} m in 1.25 s");
        }
        // Over one profile period each bump moves by the local velocity x the period.
        // (The pile and its texture are solved to each profile stamp.)
        let to_next_profile = |sim: &mut ContinuumSim| {
            while !sim
                .advance()
                .unwrap()
                .iter()
                .any(|o| matches!(o, Output::Profile(_)))
            {}
            sim.bag_time_s()
        };
        let t0 = to_next_profile(&mut rough);
        let before = rough.texture.clone().unwrap();
        let dt = to_next_profile(&mut rough) - t0;
        assert!((dt - 0.02).abs() < 1e-9);
        let after = rough.texture.as_ref().unwrap();
        let mut checked = 0;
        for b in before.bumps.iter().filter(|b| (0.005..0.03).contains(&b.0)) {
            let v = rough.pile.velocity_at(b.0);
            let c = after.bumps.iter().find(|c| c.1 == b.1).unwrap();
            assert!(
                v > 0.0 && ((c.0 - b.0) - v * dt).abs() < 1e-12,
                "{b:?} {c:?} {v}"
            );
            checked += 1;
        }
        assert!(checked > 30, "{checked}");
    }

    /// A pile built from a given surface holds that surface (below mu nothing is
    /// relaxed) and refuses a surface it cannot read.
    #[test]
    fn a_pile_from_a_surface() {
        let s = scene(0.0);
        let r = s.base.radius_mm * 1e-3;
        // h = 5 mm - 0.2 r on 1 mm points: slope 0.2, below mu.
        let pts: Vec<(f64, f64)> = (0..=40)
            .map(|k| {
                let x = k as f64 * 1e-3 * r / 0.04;
                (x, 5e-3 - 0.2 * x)
            })
            .collect();
        let sim = ContinuumSim::prepare_from_surface(&s, &pts).unwrap();
        assert_eq!(sim.relaxed.steps, 0);
        for x in [0.001, 0.01 * r / 0.04, 0.5 * r] {
            assert!(
                (sim.pile.height_at(x) - (5e-3 - 0.2 * x)).abs() < 1e-9,
                "{x}"
            );
        }
        for bad in [
            &pts[..1],
            &[(0.0, 1e-3), (0.0, 2e-3)][..],
            &[(0.0, f64::NAN), (1e-3, 0.0)][..],
        ] {
            assert!(
                ContinuumSim::prepare_from_surface(&s, bad).is_err(),
                "{bad:?}"
            );
        }
    }

    /// A live change of the drive is ramped in as for the DEM and slows the flow; one to
    /// /grains is refused by key.
    #[test]
    fn live_changes_retarget_the_drive_and_the_rates() {
        let mut a = ContinuumSim::prepare(&scene(0.0)).unwrap();
        let mut b = ContinuumSim::prepare(&scene(0.0)).unwrap();
        for sim in [&mut a, &mut b] {
            while sim.bag_time_s() < 0.5 {
                sim.advance().unwrap();
            }
        }
        b.set_live("vibration.amplitude_mm", 0.02.into()).unwrap();
        b.set_live("clock_rate_hz", 10.0.into()).unwrap();
        assert!(b.set_live("grains_topic_rate_hz", 1.0.into()).is_err());
        let mut last_vib = None;
        let mut clocks = Vec::new();
        while b.bag_time_s() < 1.0 {
            for o in b.advance().unwrap() {
                match o {
                    Output::Vibration(v) => last_vib = Some(v),
                    Output::Clock(c) => clocks.push(c.clock.to_nanos()),
                    _ => {}
                }
            }
        }
        while a.bag_time_s() < 1.0 {
            a.advance().unwrap();
        }
        let v = last_vib.unwrap();
        // Ramped over vibration.ramp_s = 0.25 s: fully at half the speed by t = 0.75 s.
        assert!((v.v_vib - 0.5 * a.v_vib_at(1.0)).abs() < 1e-12, "{v:?}");
        assert!((b.v_vib_at(0.5) - a.v_vib_at(0.5)).abs() < 1e-15);
        assert!(
            clocks.windows(2).all(|w| w[1] - w[0] == 100_000_000),
            "{clocks:?}"
        );
        // Half the drive, less flow: more left on the disk.
        assert!(b.pile.volume() > a.pile.volume());
        assert!((b.pile.balance() / b.volume_filled - 1.0).abs() < 1e-12);
    }
}
