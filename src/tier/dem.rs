//! The DEM tier: a scene made runnable. Converts the scene's physical units to the
//! DEM's dimensionless ones, builds (or loads) the pile, and drives the world through
//! the vibration run, producing the outputs of the simulated instruments (profiles,
//! vibration state, clock, grains, velocity profiles) at their rates.
//!
//! This is the one place that knows both the scene and the DEM core; the bag writer,
//! the ROS 2 sim node and the studies only consume [`Output`]s.
use crate::dem::base::Drive;
use crate::dem::codec::{CodecError, Dec, Enc};
use crate::dem::dim::{Dim, Quantity};
use crate::dem::domain::Slabs;
use crate::dem::grains::{GrainInit, Grains, Kind};
use crate::dem::pile::{
    FillSpec, PileError, SettleOrigin, SettleReport, SettleSpec, Watch, random_fill, settle_watched,
};
use crate::dem::{BlowUp, BlowUpKind, World, base, snapshot};
use crate::instruments::laser;
use crate::instruments::laser::Profiler;
use crate::instruments::velocity::velocity_profile_positions;
use crate::instruments::velocity::{VelocityProfileSpec, VelocityProfiler};
use crate::io::atomic::Replace;
use crate::io::msgs::{Clock, GrainPoint, PointCloud2, VibrationState, grains_cloud};
use crate::scene::{Scene, SceneError};
use crate::tier::core::Output;
use crate::tier::core::Progress;
use crate::tier::core::Schedule;
use crate::tier::core::SimError;
use crate::tier::core::Start;
use crate::tier::core::Tier;
use crate::tier::time_step::TimeStep;
use crate::tier::time_step::time_step;
use crate::tier::warnings::scene_warnings;
use crate::units::Units;
use crate::units::header;
use crate::units::stamp;
use std::f64::consts::PI;
use std::path::Path;
use std::sync::{Mutex, MutexGuard};

/// Version of [`Simulation::encode_state`]'s encoding (the world's has its own,
/// [`crate::dem::state::WORLD_STATE_VERSION`]); bumped with any change to either.
pub const DEM_STATE_VERSION: u32 = 2;

/// A scene's simulation from the settled pile to the end of the vibration run.
pub struct Simulation<D: Dim> {
    /// The DEM world.
    pub world: World<D>,
    /// The scene (physical units).
    pub scene: Scene,
    /// Units of the world.
    pub units: Units,
    /// The time step chosen.
    pub step: TimeStep,
    /// Settling, when the pile was built here.
    pub settled: Option<SettleReport>,
    /// Warnings for the user ([`scene_warnings`]): the run goes on, but its physics
    /// may not be what the paper's analysis assumes.
    pub warnings: Vec<String>,
    profiler: Profiler,
    /// Steps per profile period (the step is aligned so profiles fall on steps).
    steps_per_scan: u64,
    removed_at_start: usize,
    vib_started: bool,
    total_steps: u64,
    profile: Option<Schedule>,
    vibration: Option<Schedule>,
    clock: Option<Schedule>,
    grains: Option<Schedule>,
    /// The velocity profiles being accumulated (none when the scene turns them off).
    velocity: Option<VelocityProfiler>,
    /// Whether the velocity profiles are wanted from the next profile frame on.
    velocity_wanted: bool,
    /// Whether they are being accumulated in the current frame interval (follows
    /// `velocity_wanted` at each profile frame, so every published profile averages a
    /// whole interval).
    velocity_active: bool,
    /// Under mpirun: this rank's share of the world and the link to the other ranks
    /// (`world` then holds the share only). In a lock so that the gathers of
    /// `&self` methods (states, piles) can use it.
    slabs: Option<Mutex<Slabs<D>>>,
}

impl<D: Dim> Tier for Simulation<D> {
    fn advance(&mut self) -> Result<Vec<Output>, SimError> {
        Simulation::advance(self)
    }
    fn finished(&self) -> bool {
        Simulation::finished(self)
    }
    fn bag_time_s(&self) -> f64 {
        Simulation::bag_time_s(self)
    }
    fn set_live(&mut self, key: &str, value: crate::scene::ParamValue) -> Result<(), SceneError> {
        Simulation::set_live(self, key, value)
    }
    fn warnings(&self) -> &[String] {
        &self.warnings
    }
    fn scene(&self) -> &Scene {
        &self.scene
    }
    fn want_velocity_profiles(&mut self, on: bool) {
        self.velocity_wanted = on;
    }
    fn encode_state(&self) -> Option<Vec<u8>> {
        Some(Simulation::encode_state(self))
    }
    fn ready(&self) -> String {
        format!(
            "{} grains ready ({}D)",
            self.grains_on_disk(),
            self.scene.dimension
        )
    }
}

/// Error text of a blow-up in physical units; `law` names a contact-law reading that
/// creates energy by itself.
pub fn describe_blowup<D: Dim>(
    b: &BlowUp,
    units: &Units,
    t_start: f64,
    law: crate::dem::contact::LawVariant,
) -> String {
    let t = (b.time - t_start) * units.time_s;
    let what = match &b.kind {
        BlowUpKind::NonFinite => "position or velocity became NaN/infinite".to_string(),
        BlowUpKind::Overlap { overlap, other } => format!(
            "overlap of {:.1} % of d with grain {other} (limit 10 %): the contact springs are \
             too soft or the step too large for the impact speeds",
            overlap * 100.0
        ),
        BlowUpKind::EnergyGrowth {
            reference,
            input,
            now,
        } => {
            let cause = if law.slip == crate::dem::contact::SlipRule::Freeze {
                // A frozen spring is not unloaded when the slip reverses, so friction
                // pushes along the motion (dem::contact's reversed-slip test).
                "contact.slip_rule: freeze is creating energy (a tangential spring frozen \
                 beyond the Coulomb limit is not unloaded when the slip reverses, so \
                 friction pushes the grains along their motion; use rescale)"
            } else {
                "the time step is creating energy (too large for the contact stiffness; lower \
                 integrator.dt_over_tcol)"
            };
            format!(
                "mechanical energy grew from {reference:.6e} to {now:.6e} m g d, more than \
                 the {input:.6e} m g d the vibrating base put in: {cause}"
            )
        }
        BlowUpKind::Runaway { speed, limit } => format!(
            "speed {:.3} m/s, above the {:.3} m/s nothing in this scene can produce",
            speed * units.velocity_m_s(),
            limit * units.velocity_m_s()
        ),
    };
    let grain = match (b.grain, b.position) {
        (Some(id), Some(p)) => format!(
            ", grain {id} at ({:.3}, {:.3}, {:.3}) mm",
            p[0] * units.length_m * 1e3,
            p[1] * units.length_m * 1e3,
            p[2] * units.length_m * 1e3
        ),
        (Some(id), None) => format!(", grain {id}"),
        _ => String::new(),
    };
    format!(
        "numerical blow-up at t = {t:.6} s (step {}){grain}: {what}",
        b.step
    )
}

/// Saves a settling as it goes (`heapflow pile --checkpoint-every`), so that a killed
/// settling continues from its last save ([`Simulation::continue_settling`]).
pub trait SettleSaver {
    /// [s] simulated settling time between two saves.
    fn every_s(&self) -> f64;
    /// Saves `state` (a settling part way, for [`Simulation::continue_settling`]) after
    /// `settled_s` [s] of settling, with the kinetic energy per free grain then
    /// `ke_per_grain` [m g d]. `Ok(false)` stops the settling there.
    fn save(&mut self, state: Vec<u8>, settled_s: f64, ke_per_grain: f64)
    -> Result<bool, SimError>;
}

/// Version of a settling's saved state ([`SettleSaver::save`]); bumped with any change
/// to it or to the world's encoding.
pub const SETTLE_STATE_VERSION: u32 = 1;

/// The scene's random fill: `init` (the base grains) and the grains poured above it.
fn fill<D: Dim>(
    scene: &Scene,
    units: &Units,
    first_free: u32,
    mut init: Vec<GrainInit<D>>,
) -> Result<Grains<D>, SimError> {
    let len_mm = scene.grain.diameter_mm;
    let spec = FillSpec {
        radius: scene.fill_radius_mm() / len_mm,
        slope: scene.pile.fill_slope,
        packing_fraction: scene.packing_fraction(),
        size_ratio: scene.grain.size_ratio,
        seed: scene.seed,
    };
    init.extend(random_fill::<D>(&spec, first_free).map_err(|e| pile_error::<D>(e, units))?);
    Ok(Grains::new(&init))
}

/// Settles `w` from `origin` by the scene's criteria, saving it through `saver` every
/// `saver.every_s()`; `Ok(None)` when the saver stopped it.
fn settle_scene<D: Dim>(
    scene: &Scene,
    units: &Units,
    step: &TimeStep,
    mut w: World<D>,
    origin: SettleOrigin,
    progress: &mut dyn Progress,
    mut saver: Option<&mut dyn SettleSaver>,
) -> Result<Option<(World<D>, SettleReport)>, SimError> {
    let tau = units.time_s;
    let s = SettleSpec {
        ke_per_grain: scene.pile.settle_ke,
        min_time: scene.pile.min_settle_s / tau,
        max_time: scene.pile.max_settle_s / tau,
    };
    let max_s = scene.pile.max_settle_s;
    w.edge = scene
        .base
        .enabled
        .then(|| scene.base.radius_mm / scene.grain.diameter_mm);
    if w.steps == origin.steps {
        // The base rests while the pile settles. (A continued settling keeps the bound
        // it was saved with.)
        w.limits.max_speed = w.speed_bound(&Drive::off(), s.max_time);
    }
    // Saves fall on whole multiples of the interval since the origin, so a continued
    // settling saves where the uninterrupted one would.
    let every = saver.as_ref().map(|s| s.every_s() / tau);
    let mut next_save = every.map(|e| (((w.time - origin.time) / e).floor() + 1.0) * e);
    let mut failed = None;
    let report = settle_watched(
        &mut w,
        &s,
        origin,
        |t, ke| progress.settling(t * tau, ke, max_s),
        |w| {
            let (Some(saver), Some(at), Some(e)) = (saver.as_deref_mut(), next_save, every) else {
                return Watch::Go;
            };
            let t = w.time - origin.time;
            if t < at {
                return Watch::Go;
            }
            next_save = Some((t / e).floor() * e + e);
            let ke = w.grains.kinetic_energy() / w.grains.n_free().max(1) as f64;
            match saver.save(settling_state(w, &origin), t * tau, ke) {
                Ok(true) => Watch::Go,
                Ok(false) => Watch::Stop,
                Err(err) => {
                    failed = Some(err);
                    Watch::Stop
                }
            }
        },
    )
    .map_err(|e| match e {
        PileError::BlowUp(b) => SimError::BlowUp(format!(
            "while settling: {}",
            describe_blowup::<D>(&b, units, origin.time, step.law.variant)
        )),
        other => pile_error::<D>(other, units),
    })?;
    if let Some(err) = failed {
        return Err(err);
    }
    Ok(report.map(|r| (w, r)))
}

/// The scene's base grains (none without a base), ids from 0: the one place a scene's
/// `base.*` keys become grains, for a fresh run and for a pile being settled alike.
fn scene_base<D: Dim>(scene: &Scene) -> Vec<GrainInit<D>> {
    if !scene.base.enabled {
        return Vec::new();
    }
    base::base_grains_spaced::<D>(
        scene.base.radius_mm / scene.grain.diameter_mm,
        scene.base.grain_d,
        scene.base.spacing_d,
        0,
    )
}

/// `g` with the masses and inertias the scene asks for, when they are not the
/// dimension's own.
fn scene_body<D: Dim>(scene: &Scene, g: Grains<D>) -> Grains<D> {
    let b = scene.body::<D>();
    if b == crate::dem::grains::Body::of::<D>() {
        g
    } else {
        g.with_body(b)
    }
}

/// A settling part way: its version, the world and the origin it started from.
fn settling_state<D: Dim>(w: &World<D>, origin: &SettleOrigin) -> Vec<u8> {
    let mut e = Enc::default();
    e.u32(SETTLE_STATE_VERSION);
    crate::dem::state::encode(w, &mut e);
    e.f64(origin.time);
    e.u64(origin.steps);
    e.usize(origin.lost);
    e.0
}

impl<D: Dim> Simulation<D> {
    /// Prepares the scene: time step, grains (built and settled, explicit, or loaded).
    pub fn prepare(
        scene: &Scene,
        start: Start,
        progress: &mut dyn Progress,
    ) -> Result<Self, SimError> {
        assert_eq!(
            scene.dimension as usize,
            D::D,
            "scene dimension and Simulation<D> differ"
        );
        if scene.model() != crate::scene::Model::Dem {
            return Err(SimError::Scene(SceneError {
                key: Some("model".into()),
                message: format!(
                    "the DEM runs model: dem scenes, got model: {} (the continuum tier has no \
                     grains to build, settle or load)",
                    scene.model
                ),
                origin: "scene".into(),
            }));
        }
        let (units, step, steps_per_scan, dt) = timing(scene)?;
        let len_mm = scene.grain.diameter_mm;
        let tau = units.time_s;

        let edge = scene.base.enabled.then(|| scene.base.radius_mm / len_mm);
        let body = |g: Grains<D>| scene_body(scene, g);
        let mut settled = None;
        let world = match start {
            Start::Load(path) => {
                let (grains, history) = snapshot::load::<D>(path, &pile_fingerprint(scene))?;
                let mut w = World::new(body(grains), step.law, dt, scene.integrator.skin_d);
                w.nlist.set_pending_history(history);
                // The saved forces are those of the saved state: priming again would
                // advance the contact history by one extra step.
                w.state.primed = true;
                w
            }
            Start::Build => {
                let mut init = scene_base::<D>(scene);
                let first_free = init.len() as u32;
                match &scene.grains {
                    Some(list) => {
                        let (v, w) = (units.velocity_m_s() * 1e3, 1.0 / tau);
                        for (k, g) in list.iter().enumerate() {
                            init.push(GrainInit {
                                id: first_free + k as u32,
                                pos: D::vec(g.x_mm / len_mm, g.y_mm / len_mm, g.z_mm / len_mm),
                                vel: D::vec(g.vx_mm_s / v, g.vy_mm_s / v, g.vz_mm_s / v),
                                omega: D::ang(g.wx_rad_s / w, g.wy_rad_s / w, g.wz_rad_s / w),
                                diameter: g.diameter_mm / len_mm,
                                kind: if g.fixed { Kind::Fixed } else { Kind::Free },
                            });
                        }
                        let mut w = World::new(
                            body(Grains::new(&init)),
                            step.law,
                            dt,
                            scene.integrator.skin_d,
                        );
                        w.edge = edge;
                        refuse_initial_overlaps(&mut w, first_free)?;
                        w
                    }
                    None => {
                        let w = World::new(
                            body(fill(scene, &units, first_free, init)?),
                            step.law,
                            dt,
                            scene.integrator.skin_d,
                        );
                        let origin = SettleOrigin::of(&w);
                        let (w, report) =
                            settle_scene(scene, &units, &step, w, origin, progress, None)?
                                .expect("an unsaved settling does not stop");
                        settled = Some(report);
                        w
                    }
                }
            }
        };
        let mut world = world;
        world.edge = edge;
        Self::assemble(scene, units, step, steps_per_scan, world, settled)
    }

    /// Builds the scene's pile and settles it like [`Self::prepare`] with
    /// [`Start::Build`], saving the settling through `saver` as it goes. `Ok(None)` when
    /// the saver stopped it.
    pub fn build_settling(
        scene: &Scene,
        saver: &mut dyn SettleSaver,
        progress: &mut dyn Progress,
    ) -> Result<Option<Self>, SimError> {
        let (units, step, steps_per_scan, dt) = timing(scene)?;
        if scene.grains.is_some() {
            return Err(SimError::Pile(
                "this scene places explicit grains (`grains:`); it has no pile to settle".into(),
            ));
        }
        let init = scene_base::<D>(scene);
        let first_free = init.len() as u32;
        let grains = scene_body(scene, fill(scene, &units, first_free, init)?);
        let w = World::new(grains, step.law, dt, scene.integrator.skin_d);
        let origin = SettleOrigin::of(&w);
        let Some((w, r)) = settle_scene(scene, &units, &step, w, origin, progress, Some(saver))?
        else {
            return Ok(None);
        };
        Self::assemble(scene, units, step, steps_per_scan, w, Some(r)).map(Some)
    }

    /// Continues a settling saved by [`Self::build_settling`] (`state`, for the same
    /// scene: the caller checks that), saving it on through `saver`; it ends as the
    /// uninterrupted settling would, bit for bit.
    pub fn continue_settling(
        scene: &Scene,
        state: &[u8],
        saver: &mut dyn SettleSaver,
        progress: &mut dyn Progress,
    ) -> Result<Option<Self>, SimError> {
        let bad = |e: CodecError| SimError::State(format!("the settling state: {e}"));
        let (units, step, steps_per_scan, dt) = timing(scene)?;
        let mut d = Dec::new(state);
        let version = d.u32().map_err(bad)?;
        if version != SETTLE_STATE_VERSION {
            return Err(SimError::State(format!(
                "the settling state is of version {version}, this heapflow reads version \
                 {SETTLE_STATE_VERSION}"
            )));
        }
        let w = crate::dem::state::decode::<D>(&mut d).map_err(bad)?;
        let origin = SettleOrigin {
            time: d.f64().map_err(bad)?,
            steps: d.u64().map_err(bad)?,
            lost: d.usize().map_err(bad)?,
        };
        d.end().map_err(bad)?;
        if w.dt.to_bits() != dt.to_bits() {
            return Err(SimError::State(format!(
                "the saved time step {:e} differs from this scene's {dt:e}",
                w.dt
            )));
        }
        let Some((w, r)) = settle_scene(scene, &units, &step, w, origin, progress, Some(saver))?
        else {
            return Ok(None);
        };
        Self::assemble(scene, units, step, steps_per_scan, w, Some(r)).map(Some)
    }

    /// The simulation of `scene` around a prepared `world`, before the vibration run.
    fn assemble(
        scene: &Scene,
        units: Units,
        step: TimeStep,
        steps_per_scan: u64,
        mut world: World<D>,
        settled: Option<SettleReport>,
    ) -> Result<Self, SimError> {
        let (tau, dt) = (units.time_s, world.dt);
        let total = scene.vibration.ramp_s + scene.duration_s;
        let total_steps = (total / tau / dt).round() as u64;
        let drive = scene_drive(scene, &units);
        world.limits.max_speed = world.speed_bound(&drive, total_steps as f64 * dt);
        // Under mpirun every rank has built the same whole world: each keeps its slab.
        let slabs = match crate::ranks::comm() {
            Some(comm) => {
                let fingerprint = crate::dem::codec::fnv1a(scene.to_yaml().as_bytes());
                Some(Mutex::new(
                    Slabs::split(comm, &mut world, fingerprint).map_err(SimError::Pile)?,
                ))
            }
            None => None,
        };
        Ok(Simulation {
            slabs,
            world,
            scene: scene.clone(),
            units,
            warnings: scene_warnings(scene, &step),
            step,
            settled,
            profiler: Profiler::new(scene),
            steps_per_scan,
            removed_at_start: 0,
            vib_started: false,
            total_steps,
            profile: Schedule::new(scene.profiler.rate_hz),
            vibration: Schedule::new(scene.vibration_rate_hz),
            clock: Schedule::new(scene.clock_rate_hz),
            grains: Schedule::new(scene.grains_topic_rate_hz),
            velocity: velocity_profiler(scene, &units)?,
            velocity_wanted: true,
            velocity_active: true,
        })
    }

    /// The run's complete state, at a step boundary between two [`Self::advance`]
    /// calls, as plain bytes for a checkpoint: the world ([`crate::dem::state`]), the
    /// output schedules, the profiler's noise stream, the velocity profiles under way,
    /// the counters and the warnings. [`Self::resume`] continues from it bit for bit.
    /// Under mpirun the world is gathered to rank 0 first (in the one-process order,
    /// [`Slabs::gather_world`]), so a state saved on any number of ranks resumes on any
    /// other; the other ranks get the state of their share, which nobody writes.
    pub fn encode_state(&self) -> Vec<u8> {
        let mut e = Enc::default();
        e.u32(DEM_STATE_VERSION);
        let whole = self.slabs().and_then(|mut s| s.gather_world(&self.world));
        crate::dem::state::encode(whole.as_ref().unwrap_or(&self.world), &mut e);
        e.opt(&self.settled, |e, s| {
            e.f64(s.time);
            e.u64(s.steps);
            e.f64(s.ke_per_grain);
            e.usize(s.lost);
        });
        e.seq(&self.warnings, |e, w| e.str(w));
        e.u64(self.steps_per_scan);
        e.usize(self.removed_at_start);
        e.bool(self.vib_started);
        e.u64(self.total_steps);
        for s in [&self.profile, &self.vibration, &self.clock, &self.grains] {
            Schedule::encode(s, &mut e);
        }
        self.profiler.encode(&mut e);
        e.opt(&self.velocity, |e, v| v.encode(e));
        e.bool(self.velocity_wanted);
        e.bool(self.velocity_active);
        e.0
    }

    /// The run of `scene` continued from a state written by [`Self::encode_state`]
    /// (for the same scene; the caller checks that). Refuses a state that does not fit
    /// the scene: another dimension, time step or run length.
    pub fn resume(scene: &Scene, state: &[u8]) -> Result<Self, SimError> {
        let bad = |e: CodecError| SimError::State(format!("the DEM state: {e}"));
        let (units, step, steps_per_scan, dt) = timing(scene)?;
        let mut d = Dec::new(state);
        let version = d.u32().map_err(bad)?;
        if version != DEM_STATE_VERSION {
            return Err(SimError::State(format!(
                "the DEM state is of version {version}, this heapflow reads version \
                 {DEM_STATE_VERSION}"
            )));
        }
        let world = crate::dem::state::decode::<D>(&mut d).map_err(bad)?;
        if world.dt.to_bits() != dt.to_bits() {
            return Err(SimError::State(format!(
                "the saved time step {:e} differs from this scene's {dt:e}",
                world.dt
            )));
        }
        let (edge, limits) = (world.edge, world.limits);
        let settled = d
            .opt(|d| {
                Ok(SettleReport {
                    time: d.f64()?,
                    steps: d.u64()?,
                    ke_per_grain: d.f64()?,
                    lost: d.usize()?,
                })
            })
            .map_err(bad)?;
        let mut sim = Self::assemble(scene, units, step, steps_per_scan, world, settled)?;
        sim.world.edge = edge;
        sim.world.limits = limits;
        let mut restore = |sim: &mut Self| -> Result<(), CodecError> {
            sim.warnings = d.seq(|d| d.str())?;
            let (sps, removed, started, total) = (d.u64()?, d.usize()?, d.bool()?, d.u64()?);
            if (sps, total) != (sim.steps_per_scan, sim.total_steps) {
                return Err(CodecError(format!(
                    "{sps} steps per scan and {total} steps in all saved, this scene has {} \
                     and {}",
                    sim.steps_per_scan, sim.total_steps
                )));
            }
            sim.removed_at_start = removed;
            sim.vib_started = started;
            sim.profile = Schedule::decode(&mut d)?;
            sim.vibration = Schedule::decode(&mut d)?;
            sim.clock = Schedule::decode(&mut d)?;
            sim.grains = Schedule::decode(&mut d)?;
            sim.profiler.restore(&mut d)?;
            let has_velocity = d.bool()?;
            match (&mut sim.velocity, has_velocity) {
                (Some(v), true) => v.restore(&mut d)?,
                (None, false) => {}
                _ => {
                    return Err(CodecError(
                        "velocity profiles are on in one of the state and the scene only".into(),
                    ));
                }
            }
            sim.velocity_wanted = d.bool()?;
            sim.velocity_active = d.bool()?;
            d.end()
        };
        restore(&mut sim).map_err(bad)?;
        Ok(sim)
    }

    /// Saves the current (settled) pile so later runs can start from it; `replace`
    /// says whether a file already at `path` may be replaced.
    /// Under mpirun all ranks call it: the pile is gathered, and rank 0 writes it in the
    /// one-process form.
    pub fn save_pile(&self, path: &Path, replace: Replace) -> Result<(), SimError> {
        let whole = match self.slabs() {
            Some(mut s) => match s.gather_world(&self.world) {
                Some(w) => Some(w),
                None => return Ok(()),
            },
            None => None,
        };
        let world = whole.as_ref().unwrap_or(&self.world);
        let bytes = snapshot::encode(world, &pile_fingerprint(&self.scene));
        crate::io::atomic::write_file(path, &bytes, replace).map_err(|error| {
            snapshot::SnapshotError::Io {
                path: path.display().to_string(),
                error,
            }
        })?;
        Ok(())
    }

    /// This rank's share of a decomposed world, under mpirun.
    fn slabs(&self) -> Option<MutexGuard<'_, Slabs<D>>> {
        self.slabs
            .as_ref()
            .map(|m| m.lock().unwrap_or_else(|p| p.into_inner()))
    }

    /// Whether this process writes the outputs: rank 0 under mpirun, always in one
    /// process.
    pub fn is_root(&self) -> bool {
        self.slabs().is_none_or(|s| s.rank() == 0)
    }

    /// Free grains on the disk, over all ranks (under mpirun all ranks call it
    /// together).
    pub fn grains_on_disk(&self) -> usize {
        match self.slabs() {
            Some(mut s) => s.grains_on_disk(&self.world),
            None => self.world.grains.n_free(),
        }
    }

    /// Grains removed at the rim since the vibration started, over all ranks.
    fn removed_since_start(&self) -> usize {
        let here = self.world.removed.len() - self.removed_at_start;
        match self.slabs() {
            Some(mut s) => s.total(here as f64) as usize,
            None => here,
        }
    }

    /// The decomposition's communication counters, under mpirun.
    pub fn comm_stats(&self) -> Option<crate::dem::domain::CommStats> {
        self.slabs().map(|s| s.stats)
    }

    /// Steps of the vibration run (ramp + duration).
    pub fn total_steps(&self) -> u64 {
        self.total_steps
    }

    /// Steps per profile scan.
    pub fn steps_per_scan(&self) -> u64 {
        self.steps_per_scan
    }

    /// Steps taken in the vibration run so far.
    pub fn run_steps(&self) -> u64 {
        if self.vib_started {
            self.world.steps
        } else {
            0
        }
    }

    /// Bag time [s]: 0 at the start of the ramp.
    pub fn bag_time_s(&self) -> f64 {
        self.run_steps() as f64 * self.world.dt * self.units.time_s
    }

    /// True when the run is over.
    pub fn finished(&self) -> bool {
        self.vib_started && self.run_steps() >= self.total_steps
    }

    fn start(&mut self) {
        let d = scene_drive(&self.scene, &self.units);
        self.world.start_drive(d.amplitude, d.omega, d.ramp);
        self.removed_at_start = self.world.removed.len();
        self.vib_started = true;
    }

    /// Advances to the next step at which some output is due and returns the outputs of
    /// that step (the first call returns those at bag time 0 without stepping). Returns
    /// an empty list once the run is finished.
    pub fn advance(&mut self) -> Result<Vec<Output>, SimError> {
        if !self.vib_started {
            self.start();
            return Ok(self.outputs_due().0);
        }
        let steps_before = self.world.steps;
        let r = self.advance_steps();
        // Whatever ends the run of steps, the velocities are whole again before anyone
        // sees the state. (Under mpirun the ranks agree on it when they stepped: all
        // or none did.)
        let synced = self.world.sync_kick();
        let synced = match self.slabs.as_mut() {
            Some(s) if self.world.steps != steps_before => {
                s.get_mut().unwrap_or_else(|p| p.into_inner()).agree(synced)
            }
            _ => synced,
        };
        let out = r?;
        synced.map_err(|b| self.blowup(&b))?;
        Ok(out)
    }

    /// The steps of [`Self::advance`]. Between outputs nothing reads the free grains'
    /// velocities unless the velocity profiles are being measured or the grains are
    /// published, so then each step's final kick is left to the next step's first sweep
    /// ([`crate::dem::World::step_deferring_kick`]: the same numbers, one sweep over the
    /// grains less).
    fn advance_steps(&mut self) -> Result<Vec<Output>, SimError> {
        while !self.finished() {
            let velocities_read =
                (self.velocity.is_some() && self.velocity_active) || self.grains.is_some();
            let slabs = self
                .slabs
                .as_mut()
                .map(|m| m.get_mut().unwrap_or_else(|p| p.into_inner()));
            let stepped = match (slabs, velocities_read) {
                (Some(s), _) => self.world.step_in(!velocities_read, s),
                (None, true) => self.world.step(),
                (None, false) => self.world.step_deferring_kick(),
            };
            stepped.map_err(|b| self.blowup(&b))?;
            if let Some(v) = &mut self.velocity
                && self.velocity_active
            {
                let t0 = std::time::Instant::now();
                match self.slabs.as_mut() {
                    // Rank 0 accumulates over the gathered grains.
                    Some(m) => {
                        let s = m.get_mut().unwrap_or_else(|p| p.into_inner());
                        if let Some(g) = s.mirror(&self.world) {
                            v.accumulate(g);
                        }
                    }
                    None => v.accumulate(&self.world.grains),
                }
                self.world.timers.output += t0.elapsed();
            }
            // Every rank stops where some output is due, whether or not it produces
            // one (only rank 0 makes profiles and clouds): the ranks' steps and
            // collectives stay in lockstep.
            let (out, due) = self.outputs_due();
            if due {
                return Ok(out);
            }
        }
        Ok(Vec::new())
    }

    /// A blow-up in the user's units, with the time from the start of the vibration.
    fn blowup(&self, b: &crate::dem::BlowUp) -> SimError {
        let t0 = self.world.drive.start.unwrap_or(0.0);
        SimError::BlowUp(describe_blowup::<D>(
            b,
            &self.units,
            t0,
            self.world.law.variant,
        ))
    }

    /// Outputs whose nominal time is at most half a step from now, and whether any
    /// schedule was due: under mpirun the ranks other than 0 produce no profiles or
    /// clouds, so an empty list does not tell them that rank 0 stops here.
    fn outputs_due(&mut self) -> (Vec<Output>, bool) {
        let t0 = std::time::Instant::now();
        let step_ns = self.world.dt * self.units.time_s * 1e9;
        let now_ns = self.run_steps() as f64 * step_ns;
        let end_ns = self.total_steps as f64 * step_ns + 0.5 * step_ns;
        let mut out = Vec::new();
        let mut any = false;
        let mut due = |s: &mut Option<Schedule>| -> Option<u64> {
            let s = s.as_mut()?;
            let t = s.stamp_ns(s.next);
            if (t as f64) <= now_ns + 0.5 * step_ns && (t as f64) <= end_ns {
                s.next += 1;
                any = true;
                Some(t)
            } else {
                None
            }
        };
        if let Some(t) = due(&mut self.clock) {
            out.push(Output::Clock(Clock { clock: stamp(t) }));
        }
        if let Some(t) = due(&mut self.vibration) {
            let counts = (self.grains_on_disk(), self.removed_since_start());
            out.push(Output::Vibration(self.vibration_state(t, counts)));
        }
        // Under mpirun the instruments see the grains gathered on rank 0; the other
        // ranks produce no outputs.
        let root = self.is_root();
        let mut mirror = self
            .slabs
            .as_mut()
            .map(|m| m.get_mut().unwrap_or_else(|p| p.into_inner()));
        if let Some(t) = due(&mut self.profile) {
            let grains = match mirror.as_mut() {
                Some(s) => s.mirror(&self.world),
                None => Some(&self.world.grains),
            };
            if let Some(g) = grains {
                let scan = self.profiler.scan(g, &self.units, header(t, "profiler"));
                out.push(Output::Profile(scan));
            }
            // Averaged over the steps since the previous frame; at the first frame no
            // step has been taken and there is nothing to publish.
            let dt_s = self.world.dt * self.units.time_s;
            if let Some(v) = &mut self.velocity
                && root
                && let Some(m) = v.take(header(t, "disk"), &self.units, dt_s)
            {
                out.push(Output::VelocityProfile(m));
            }
            self.velocity_active = self.velocity_wanted;
        }
        if let Some(t) = due(&mut self.grains) {
            let grains = match mirror.as_mut() {
                Some(s) => s.mirror(&self.world),
                None => Some(&self.world.grains),
            };
            if let Some(g) = grains {
                out.push(Output::Grains(grains_cloud_of::<D>(g, &self.units, t)));
            }
        }
        self.world.timers.output += t0.elapsed();
        (out, any)
    }

    /// Applies a live parameter change (one the scene accepts as live): the vibration
    /// is retargeted (ramped over `vibration.ramp_s`, phase continuous) from the next
    /// step, the profiler's noise and the output rates change from the next output.
    pub fn set_live(
        &mut self,
        key: &str,
        value: crate::scene::ParamValue,
    ) -> Result<(), SceneError> {
        self.scene.set_param_live(key, value)?;
        let (l, tau) = (self.units.length_m, self.units.time_s);
        let v = &self.scene.vibration;
        let now_ns = (self.bag_time_s() * 1e9).round() as u64;
        match key {
            "vibration.amplitude_mm" | "vibration.frequency_hz" if self.vib_started => {
                let (a, w) = (v.amplitude_mm * 1e-3 / l, 2.0 * PI * v.frequency_hz * tau);
                self.world.retarget_drive(a, w);
                let left = self.total_steps.saturating_sub(self.run_steps()) as f64 * self.world.dt;
                let mut bound = self.world.speed_bound(&self.world.drive, left);
                if let Some(mut s) = self.slabs() {
                    let mut v = [bound];
                    s.max(&mut v);
                    bound = v[0];
                }
                self.world.limits.max_speed = self.world.limits.max_speed.max(bound);
            }
            "profiler.noise_um" => self.profiler.noise = self.scene.profiler.noise_um * 1e-6,
            "profiler.dropout_prob" => self.profiler.dropout = self.scene.profiler.dropout_prob,
            "vibration_rate_hz" => {
                self.vibration =
                    Schedule::rerate(self.vibration, self.scene.vibration_rate_hz, now_ns)
            }
            "clock_rate_hz" => {
                self.clock = Schedule::rerate(self.clock, self.scene.clock_rate_hz, now_ns)
            }
            "grains_topic_rate_hz" => {
                self.grains = Schedule::rerate(self.grains, self.scene.grains_topic_rate_hz, now_ns)
            }
            _ => {}
        }
        Ok(())
    }

    /// The base's state at bag time `t_ns`, from the drive's closed form (exact at the
    /// stamp even if it falls between steps).
    /// `counts`: the grains on the disk and those removed since the start, over all
    /// ranks.
    fn vibration_state(&self, t_ns: u64, counts: (usize, usize)) -> VibrationState {
        let (l, tau) = (self.units.length_m, self.units.time_s);
        let tb = t_ns as f64 * 1e-9;
        let drive = &self.world.drive;
        let tw = drive.start.unwrap_or(0.0) + tb / tau;
        let a = drive.amplitude_at(tw) * l;
        let w = drive.omega_at(tw) / tau;
        VibrationState {
            header: header(t_ns, "base"),
            t: tb - self.scene.vibration.ramp_s,
            amplitude: a,
            frequency: w / (2.0 * PI),
            gamma: a * w * w / self.units.gravity_m_s2,
            v_vib: a * w,
            ramp: drive.ramp_factor(tw),
            displacement: drive.displacement(tw) * l,
            velocity: drive.velocity(tw) * l / tau,
            phase: drive.phase_at(tw).rem_euclid(2.0 * PI),
            grains_on_disk: counts.0 as u32,
            grains_removed: counts.1 as u32,
        }
    }

    /// The Eq. (13) smoothed profile of the current state: (r [m], h [m]) per 1 d bin.
    /// Under mpirun all ranks call it together; the others get rank 0's bins empty.
    pub fn smoothed_profile(&self) -> Vec<(f64, f64)> {
        let mut slabs = self.slabs();
        let g = match slabs.as_mut() {
            Some(s) => match s.mirror(&self.world) {
                Some(g) => g,
                None => return Vec::new(),
            },
            None => &self.world.grains,
        };
        let l = self.units.length_m;
        let r_max = self.scene.base.radius_mm / self.scene.grain.diameter_mm;
        let tops =
            (g.n_static..g.len()).map(|i| (D::radial(&g.pos[i]), D::z(&g.pos[i]) + g.radius[i]));
        laser::smoothed_profile(tops, r_max)
            .into_iter()
            .enumerate()
            .map(|(k, h)| ((k as f64 + 0.5) * l, h * l))
            .collect()
    }
}

/// The grains topic's cloud of the free grains of `g` at bag time `t_ns`.
fn grains_cloud_of<D: Dim>(g: &Grains<D>, units: &Units, t_ns: u64) -> PointCloud2 {
    let (l, v) = (units.length_m, units.velocity_m_s());
    let pts: Vec<GrainPoint> = (g.n_static..g.len())
        .map(|i| {
            let p = D::xyz(&g.pos[i]);
            let u = D::xyz(&g.vel[i]);
            GrainPoint {
                x: (p[0] * l) as f32,
                y: (p[1] * l) as f32,
                z: (p[2] * l) as f32,
                vx: (u[0] * v) as f32,
                vy: (u[1] * v) as f32,
                vz: (u[2] * v) as f32,
                diameter: (2.0 * g.radius[i] * l) as f32,
                id: g.id[i],
            }
        })
        .collect();
    grains_cloud(header(t_ns, "disk"), &pts)
}

/// The scene's units, time step, steps per profile period and the step aligned to it
/// [sqrt(d/g)]: a profile period is a whole number of steps, so scans come exactly
/// every 1/rate, as from the hardware.
fn timing(scene: &Scene) -> Result<(Units, TimeStep, u64, f64), SimError> {
    let units = Units::of(scene);
    let step = time_step(scene)?;
    let scan_period = 1.0 / scene.profiler.rate_hz / units.time_s;
    let steps_per_scan = (scan_period / step.dt).ceil().max(1.0) as u64;
    let dt = scan_period / steps_per_scan as f64;
    Ok((units, step, steps_per_scan, dt))
}

/// The drive of a scene's vibration run, dimensionless, from the start of its ramp.
fn scene_drive(scene: &Scene, units: &Units) -> Drive {
    let v = &scene.vibration;
    Drive::new(
        v.amplitude_mm * 1e-3 / units.length_m,
        2.0 * PI * v.frequency_hz * units.time_s,
        v.ramp_s / units.time_s,
        0.0,
    )
}

/// Refuses explicit grains placed overlapping each other or the base by more than the
/// blow-up limit: the run would stop at its first step with a blow-up that blames the
/// springs, while the cause is the scene's placement. Smaller overlaps are accepted and
/// pushed apart by the contact springs. `first_free`: id of `grains[0]`.
fn refuse_initial_overlaps<D: Dim>(w: &mut World<D>, first_free: u32) -> Result<(), SimError> {
    w.nlist.build(&w.grains);
    let g = &w.grains;
    let limit = w.limits.max_overlap;
    let worst = w
        .nlist
        .pairs()
        .map(|(i, j, _)| {
            let delta = g.radius[i] + g.radius[j] - (g.pos[i] - g.pos[j]).norm2().sqrt();
            (delta, i, j)
        })
        .fold((0.0, 0, 0), |a, b| if b.0 > a.0 { b } else { a });
    if worst.0 <= limit {
        return Ok(());
    }
    // Base grains take the ids below `first_free`.
    let name = |i: usize| match g.id[i].checked_sub(first_free) {
        Some(k) => format!("grains[{k}]"),
        None => "the base".to_string(),
    };
    let (a, b) = if g.id[worst.1] >= first_free {
        (worst.1, worst.2)
    } else {
        (worst.2, worst.1)
    };
    Err(SimError::Scene(SceneError {
        key: Some(name(a)),
        message: format!(
            "starts overlapping {} by {:.1} % of d (the run stops at overlaps above {:.0} %); \
             move the grains apart (smaller overlaps are pushed apart by the contact \
             springs)",
            name(b),
            worst.0 * 100.0,
            limit * 100.0
        ),
        origin: "scene".into(),
    }))
}

/// The scene's velocity profiler, dimensionless, or `None` when turned off.
fn velocity_profiler(scene: &Scene, units: &Units) -> Result<Option<VelocityProfiler>, SimError> {
    let v = &scene.velocity_profile;
    if !scene.velocity_profile_enabled() {
        return Ok(None);
    }
    let spec = VelocityProfileSpec {
        positions: velocity_profile_positions(scene)
            .iter()
            .map(|r| r / units.length_m)
            .collect(),
        half_width: v.half_width_d,
        bin: v.bin_d,
    };
    VelocityProfiler::new(spec).map(Some).map_err(|e| {
        SimError::Scene(SceneError {
            key: Some("velocity_profile".into()),
            message: e.to_string(),
            origin: "scene".into(),
        })
    })
}

fn pile_error<D: Dim>(e: PileError, units: &Units) -> SimError {
    SimError::Pile(match e {
        PileError::Jammed {
            packing_fraction,
            overlap,
        } => format!(
            "scene key `pile.packing_fraction`: the random fill at {packing_fraction} could not \
             be freed of overlaps (largest left {overlap:.3} d); use a lower packing fraction"
        ),
        PileError::NotSettled {
            ke_per_grain,
            threshold,
            time,
        } => format!(
            "the pile did not settle: kinetic energy per grain {ke_per_grain:.3e} m g d after \
             {time:.0} time units, threshold `pile.settle_ke` = {threshold:.3e}; raise \
             `pile.max_settle_s` or `pile.settle_ke`"
        ),
        PileError::BlowUp(b) => format!(
            "while filling: {}",
            describe_blowup::<D>(&b, units, 0.0, Default::default())
        ),
    })
}

/// What building a scene's world would take, estimated from its keys before anything
/// is allocated ([`footprint`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// [1] grains: the fill (or the `grains` list) and the base.
    pub grains: f64,
    /// [bytes] estimated peak memory of building and running them.
    pub bytes: f64,
    /// The scene key that sets the grain count.
    pub key: &'static str,
}

/// [bytes] peak memory per grain, measured (`/usr/bin/time -f %M heapflow pile`, one
/// thread): 2D, 177 and 3 837 grains (R = 8 and 40 mm) peaked at 7 700 and 10 764 kB,
/// 0.85 kB a grain beyond a 7.5 MB base; 3D, 752 grains (R = 4 mm) at 8 336 kB.
const BYTES_PER_GRAIN: [f64; 2] = [850.0, 1100.0];
/// [bytes] what a run takes whatever its size (the 2D fit above at no grains).
const BASE_BYTES: f64 = 7.5e6;

/// The grains and memory of `scene`'s world: its fill ([`crate::dem::pile::fill_count`],
/// as built) or `grains` list, and its base (a row of 2R/d grains in 2D, a square
/// lattice of about pi (R/d)^2 in 3D).
pub fn footprint(scene: &Scene) -> Footprint {
    let d = scene.grain.diameter_mm;
    let three = scene.dimension == 3;
    let base_r = scene.base.radius_mm / d;
    let base = match (scene.base.enabled, three) {
        (false, _) => 0.0,
        (true, false) => (2.0 * base_r).floor(),
        (true, true) => std::f64::consts::PI * base_r * base_r,
    };
    let (free, key) = match &scene.grains {
        Some(list) => (list.len() as f64, "grains"),
        None => {
            let spec = FillSpec {
                radius: scene.fill_radius_mm() / d,
                slope: scene.pile.fill_slope,
                packing_fraction: scene.packing_fraction(),
                size_ratio: scene.grain.size_ratio,
                seed: scene.seed,
            };
            let n = if three {
                crate::dem::pile::fill_count::<crate::dem::dim::Dim3>(&spec)
            } else {
                crate::dem::pile::fill_count::<crate::dem::dim::Dim2>(&spec)
            };
            let key = if scene.pile.fill_radius_mm.is_some() {
                "pile.fill_radius_mm"
            } else {
                "base.radius_mm"
            };
            (n as f64, key)
        }
    };
    let grains = free + base;
    Footprint {
        grains,
        bytes: BASE_BYTES + grains * BYTES_PER_GRAIN[usize::from(three)],
        key,
    }
}

/// The scene keys a settled pile depends on, as (key, value) text: a saved pile is only
/// reused by a scene that agrees on all of them.
pub fn pile_fingerprint(scene: &Scene) -> Vec<(String, String)> {
    let keys = |k: &str| {
        k == "dimension"
            || k == "seed"
            || k == "gravity_m_s2"
            || k.starts_with("grain.")
            || k.starts_with("contact.")
            || k.starts_with("base.")
            || k.starts_with("pile.")
    };
    let mut out: Vec<(String, String)> = scene
        .identity_params()
        .into_iter()
        .filter(|(k, _)| keys(k))
        .map(|(k, v)| (k, v.to_string()))
        .collect();
    // Resolved defaults matter, not whether they were written out.
    out.push((
        "pile.packing_fraction (resolved)".into(),
        format!("{}", scene.packing_fraction()),
    ));
    out.push((
        "pile.fill_radius_mm (resolved)".into(),
        format!("{}", scene.fill_radius_mm()),
    ));
    if let Some(g) = &scene.grains {
        out.push(("grains".into(), format!("{g:?}")));
    }
    out
}
