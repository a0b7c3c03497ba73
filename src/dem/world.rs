//! The state of one DEM simulation and its step pipeline's configuration.
//!
//! A [`World`] owns the grain store, the neighbour list (with contact history), the
//! contact law, the base drive and the per-stage timers. [`World::step`] runs the
//! pipeline of [`super::step`], which holds no state of its own.

use super::base::Drive;
use super::contact::ContactLaw;
use super::dim::{Dim, Quantity};
use super::grains::Grains;
use super::neighbours::{NearList, NeighbourList};
use std::time::Duration;

/// Wall time spent in each stage of the step pipeline.
#[derive(Clone, Copy, Debug, Default)]
pub struct StageTimers {
    /// Both halves of the velocity-Verlet integration, base drive included.
    pub integrate: Duration,
    /// Displacement checks and neighbour-list rebuilds.
    pub neighbours: Duration,
    /// Contact forces (the blocks' pair sweeps and the shares set aside).
    pub forces: Duration,
    /// Boundary: grains leaving the disk.
    pub boundary: Duration,
    /// Blow-up checks.
    pub checks: Duration,
    /// A decomposed world's ghost refresh and repartitions (the communication
    /// included; zero in one process).
    pub exchange: Duration,
    /// Outputs (profiles, messages), accounted by the caller.
    pub output: Duration,
}

impl StageTimers {
    /// Sum of all stages.
    pub fn total(&self) -> Duration {
        self.integrate
            + self.neighbours
            + self.forces
            + self.boundary
            + self.checks
            + self.exchange
            + self.output
    }
}

/// Why a run was stopped.
#[derive(Clone, Debug, PartialEq)]
pub enum BlowUpKind {
    /// A position or velocity became NaN or infinite.
    NonFinite,
    /// Two grains overlap by more than the allowed fraction of d.
    Overlap {
        /// The overlap [d].
        overlap: f64,
        /// The other grain's id.
        other: u32,
    },
    /// The mechanical energy grew by more than the base's work put in (collisions and
    /// friction only dissipate, so the step is creating energy).
    EnergyGrowth {
        /// Energy at the reference check [m g d].
        reference: f64,
        /// Work the base did on the grains since then, less the energy of the grains
        /// that left over the edge [m g d].
        input: f64,
        /// Energy now [m g d].
        now: f64,
    },
    /// A grain moves faster than anything in the scene can make it.
    Runaway {
        /// Its speed [sqrt(g d)].
        speed: f64,
        /// The limit [sqrt(g d)].
        limit: f64,
    },
}

/// A numerical blow-up, with where and when it was seen.
#[derive(Clone, Debug, PartialEq)]
pub struct BlowUp {
    /// Step count at which it was detected.
    pub step: u64,
    /// World time [sqrt(d/g)].
    pub time: f64,
    /// Stable id of the grain concerned, if one is.
    pub grain: Option<u32>,
    /// Position of that grain [d], (x, y, z).
    pub position: Option<[f64; 3]>,
    /// What happened.
    pub kind: BlowUpKind,
}

/// Limits of the blow-up checks.
#[derive(Clone, Copy, Debug)]
pub struct CheckLimits {
    /// Largest overlap allowed [d] (0.1 = 10 % of d).
    pub max_overlap: f64,
    /// Steps between energy checks.
    pub energy_every: u64,
    /// Energy created that is tolerated, relative to the energy scale (the step's
    /// O(dt^2) error in the balance).
    pub energy_tolerance: f64,
    /// Speed no grain may exceed [sqrt(g d)].
    pub max_speed: f64,
}

impl Default for CheckLimits {
    fn default() -> Self {
        CheckLimits {
            max_overlap: 0.1,
            energy_every: 500,
            energy_tolerance: 1e-3,
            max_speed: 100.0,
        }
    }
}

/// How finely the per-grain passes outside the force blocks split their work over
/// threads (the neighbour list's displacement check when the half-step did not measure
/// it, the search for a grain that broke a check). Results never depend on it (every
/// reduction there is a maximum or a first index); only speed does. The integration and
/// force stages run in the force blocks ([`World::force_block`]), which are not a thread
/// setting: they fix the force stage's order of summation.
#[derive(Clone, Copy, Debug)]
pub struct Parallelism {
    /// Grains per parallel task in those passes.
    pub grains_per_task: usize,
}

impl Default for Parallelism {
    fn default() -> Self {
        Parallelism {
            grains_per_task: 4096,
        }
    }
}

/// Block costs of the parallel stages (see `World::costs`).
#[derive(Clone, Debug, Default)]
pub struct StageCosts {
    /// The first half-step.
    pub(crate) half: crate::par::team::Costs,
    /// The force blocks' sweep.
    pub(crate) force: crate::par::team::Costs,
    /// The gathering of the shares kept aside.
    pub(crate) gather: crate::par::team::Costs,
    /// The final half-step.
    pub(crate) final_kick: crate::par::team::Costs,
}

/// A pair's share for a partner in an earlier force block, added after the blocks ran.
#[derive(Clone, Copy, Debug)]
pub struct Aside<D: Dim> {
    /// The partner's index.
    pub j: u32,
    /// Force on the row's grain; the partner gets minus it [m g].
    pub force: D::V,
    /// Torque on the partner [m g d].
    pub torque: D::W,
}

/// Reused scratch of one force block.
#[derive(Clone, Debug)]
pub struct BlockScratch<D: Dim> {
    /// Shares for partners in earlier blocks, grouped by the partner's block (in pair
    /// order within a group).
    pub aside: Vec<Aside<D>>,
    /// `aside[aside_first[c]..aside_first[c + 1]]` are the shares for block c.
    pub aside_first: Vec<u32>,
    /// The shares in pair order, before grouping (capacity reused).
    pub aside_unsorted: Vec<Aside<D>>,
    /// (grain, pair) of the pairs that touch or may carry history (capacity reused).
    pub cand: Vec<(u32, u32)>,
    /// (grain, pair) of the block's pairs within the near list's thin skin, in list
    /// order ([`NearList`]).
    pub near: Vec<(u32, u32)>,
}

impl<D: Dim> Default for BlockScratch<D> {
    fn default() -> Self {
        BlockScratch {
            aside: Vec::new(),
            aside_first: Vec::new(),
            aside_unsorted: Vec::new(),
            cand: Vec::new(),
            near: Vec::new(),
        }
    }
}

/// Grains per force block (see [`World::force_block`]).
pub const FORCE_BLOCK: usize = 2048;

/// Thin skin of the near list [d] (see [`NearList`]). In the 3D bench pile (Verlet skin
/// 0.3) it holds 93 000 of the 208 000 pairs and is taken afresh every 15 steps; 0.015,
/// 0.05 and 0.08 were slower or within noise.
pub const NEAR_SKIN: f64 = 0.03;

/// Steps between spatial re-sorts of the store (see [`World::sort_every`]).
pub const SORT_EVERY: u64 = 1000;

/// The flags and measurements the stages of the step pipeline pass to each other
/// within a step or to the next one: the pipeline itself keeps no state, so it lives
/// in the [`World`] (and a checkpoint of the world is one of the run).
#[derive(Clone, Debug)]
pub(crate) struct StepState {
    /// The base's power at the end of this step, as the force stage summed it over the
    /// base's grains (in force-block order) [m g d / sqrt(d/g)].
    pub(crate) base_power_now: f64,
    pub(crate) primed: bool,
    /// Largest squared displacement since the last neighbour build [d^2], measured by
    /// the half-step for the neighbour check that follows it.
    pub(crate) moved2: Option<f64>,
    /// Largest squared displacement since the last near build [d^2], measured by the
    /// half-step.
    pub(crate) near_moved2: Option<f64>,
    /// Set by the neighbour stage when the force stage must take the near pairs afresh
    /// from the whole list.
    pub(crate) near_stale: bool,
    /// Set by the final half-step when some grain is non-finite or too fast, so the
    /// checks only search for it then.
    pub(crate) suspect: bool,
    /// Set when the last step left out its final half-step (see
    /// [`World::step_deferring_kick`]): the free grains' velocities still lack the kick
    /// of the current forces, which the next step's first half-step gives them.
    pub(crate) kick_pending: bool,
    /// Set when a free grain's velocity failed the final half-step's check as the next
    /// half-step gave the deferred kick, for the checks to report.
    pub(crate) synced_bad: bool,
    /// Set by the half-step, which leaves the forces at gravity and the torques at zero
    /// once it has used them, so the force stage need not start them again.
    pub(crate) forces_reset: bool,
    /// Set by the half-step to the first free grain past the edge or below the base, so
    /// that the boundary stage searches for them only then, and only from there.
    pub(crate) leaving: Option<usize>,
}

impl Default for StepState {
    fn default() -> Self {
        StepState {
            base_power_now: 0.0,
            primed: false,
            moved2: None,
            near_moved2: None,
            near_stale: true,
            suspect: false,
            kick_pending: false,
            synced_bad: false,
            forces_reset: false,
            leaving: None,
        }
    }
}

/// One DEM simulation.
#[derive(Clone, Debug)]
pub struct World<D: Dim> {
    /// The grains.
    pub grains: Grains<D>,
    /// Neighbour list and contact history.
    pub nlist: NeighbourList<D>,
    /// The Verlet list's pairs within a thinner skin, which the force stage sweeps.
    pub near: NearList<D>,
    /// Contact constants.
    pub law: ContactLaw,
    /// Time step [sqrt(d/g)].
    pub dt: f64,
    /// Gravity [g]; (0, .., -1) in every scene, tilted in some tests.
    pub gravity: D::V,
    /// The base's vertical drive.
    pub drive: Drive,
    /// Grains whose horizontal distance from the axis exceeds this [d] leave the
    /// simulation (the disk's edge); `None`: no edge.
    pub edge: Option<f64>,
    /// World time [sqrt(d/g)].
    pub time: f64,
    /// Steps taken.
    pub steps: u64,
    /// Ids of grains removed at the edge, in order of removal, with the removal time.
    pub removed: Vec<(u32, f64)>,
    /// Blow-up check limits.
    pub limits: CheckLimits,
    /// Stage timers.
    pub timers: StageTimers,
    /// Work splitting over threads.
    pub par: Parallelism,
    /// Grains per block of the force stage, which runs its blocks in parallel (the
    /// integration runs in the same blocks, so that a thread moves the grains whose
    /// forces it computed). Part of the order of summation, like the time step part of the trajectory: results are
    /// the same for any thread count, and change (by rounding) with this.
    pub force_block: usize,
    /// Steps between spatial re-sorts of the free grains (0: never). Re-sorting on a
    /// fixed schedule of step counts, rather than at neighbour rebuilds, keeps the layout
    /// a function of the state, so a loaded state continues bit for bit.
    pub sort_every: u64,
    /// Largest overlap seen in the last force pass [d].
    pub last_max_overlap: f64,
    /// Energy reference of the energy balance: (time, energy) [sqrt(d/g)], [m g d].
    pub energy_ref: Option<(f64, f64)>,
    /// Since the reference: work the base did on the grains, less the energy the
    /// grains that left over the edge took along [m g d].
    pub energy_input: f64,
    /// Power the base delivered at the end of the last step [m g d / sqrt(d/g)] (the
    /// balance integrates it by the trapezoidal rule, second order as the integrator).
    pub(crate) base_power: f64,
    /// Per force block, its scratch.
    pub(crate) blocks: Vec<BlockScratch<D>>,
    /// Reused scratch for re-splitting the near pairs after a removal.
    pub(crate) near_scratch: Vec<(u32, u32)>,
    /// What the blocks of each parallel stage cost the last times, for cutting the
    /// team's runs (speed only: see [`crate::par::team::Costs`]).
    pub(crate) costs: StageCosts,
    /// What one stage of the step pipeline tells a later one ([`StepState`]).
    pub(crate) state: StepState,
}

impl<D: Dim> World<D> {
    /// A world at time 0 with forces not yet computed.
    pub fn new(grains: Grains<D>, law: ContactLaw, dt: f64, skin: f64) -> Self {
        let mut g = D::V::zero();
        g -= D::up();
        World {
            grains,
            nlist: NeighbourList::new(skin, 0.0),
            near: NearList::new(NEAR_SKIN.min(skin)),
            law,
            dt,
            gravity: g,
            drive: Drive::off(),
            edge: None,
            time: 0.0,
            steps: 0,
            removed: Vec::new(),
            limits: CheckLimits::default(),
            timers: StageTimers::default(),
            par: Parallelism::default(),
            force_block: FORCE_BLOCK,
            sort_every: SORT_EVERY,
            last_max_overlap: 0.0,
            energy_ref: None,
            energy_input: 0.0,
            state: StepState::default(),
            base_power: 0.0,
            costs: StageCosts::default(),
            blocks: Vec::new(),
            near_scratch: Vec::new(),
        }
    }

    /// Starts the base drive now: the world's clock and step count restart at 0 with the
    /// ramp, so a run depends only on the state it starts from (a freshly settled pile
    /// and the same pile loaded from a file continue identically).
    pub fn start_drive(&mut self, amplitude: f64, omega: f64, ramp: f64) {
        self.time = 0.0;
        self.steps = 0;
        self.drive = Drive::new(amplitude, omega, ramp, 0.0);
        if (self.nlist.base_margin - self.drive.reach()).abs() > 0.0 {
            self.nlist.base_margin = self.drive.reach();
            self.nlist.invalidate(&self.grains);
        }
        self.energy_ref = None;
        self.energy_input = 0.0;
        self.base_power = 0.0;
    }

    /// Changes the drive's amplitude and angular frequency live (ramped, phase
    /// continuous, see [`Drive::retarget`]); takes effect from the next step.
    pub fn retarget_drive(&mut self, amplitude: f64, omega: f64) {
        self.drive.retarget(self.time, amplitude, omega);
        if self.drive.reach() > self.nlist.base_margin {
            // Base pairs are found with the amplitude added to the cut-off.
            self.nlist.base_margin = self.drive.reach();
            self.nlist.invalidate(&self.grains);
        }
    }

    /// Advances one step (see [`super::step`]).
    pub fn step(&mut self) -> Result<(), BlowUp> {
        super::step::run(self, false, None)
    }

    /// [`Self::step`] (`defer`: [`Self::step_deferring_kick`]) of this rank's share of a
    /// decomposed world, `dom` (see [`super::domain`]); every rank calls it together.
    pub fn step_in(
        &mut self,
        defer: bool,
        dom: &mut super::domain::Slabs<D>,
    ) -> Result<(), BlowUp> {
        super::step::run(self, defer, Some(dom))
    }

    /// Advances one step but leaves out its final half-step (the kick of the new
    /// forces), which the next step's first half-step then gives in the same sweep over
    /// the grains as its own: one sweep less per step, the same numbers to the last bit.
    /// Until then the free grains' velocities lag half a step: call [`Self::sync_kick`]
    /// (or [`Self::step`] for the last step) before anything reads them. A step on which
    /// the energy balance is checked gives its final half-step anyway.
    pub fn step_deferring_kick(&mut self) -> Result<(), BlowUp> {
        super::step::run(self, true, None)
    }

    /// Gives a deferred final half-step now ([`Self::step_deferring_kick`]), and checks
    /// the velocities as that half-step's checks would have.
    pub fn sync_kick(&mut self) -> Result<(), BlowUp> {
        if !self.state.kick_pending {
            return Ok(());
        }
        self.state.kick_pending = false;
        super::step::integrate::final_step(self);
        super::step::checks::velocities(self)
    }

    /// Whether the velocities lack a deferred kick ([`Self::step_deferring_kick`]).
    pub fn kick_pending(&self) -> bool {
        self.state.kick_pending
    }

    /// Mechanical energy: kinetic + gravitational + elastic [m g d].
    pub fn mechanical_energy(&self) -> f64 {
        self.grains.kinetic_energy()
            + self.grains.potential_energy(&self.gravity)
            + self.elastic_energy()
    }

    /// Every listed pair that touches, as (grain i, grain j, pair index, overlap delta
    /// [d]).
    pub(crate) fn touching(&self) -> impl Iterator<Item = (usize, usize, usize, f64)> + '_ {
        let g = &self.grains;
        let nl = &self.nlist;
        // A stale list (right after a removal) no longer matches the store.
        let pairs = nl.valid.then(|| nl.pairs()).into_iter().flatten();
        pairs.filter_map(move |(i, j, k)| {
            let delta = g.radius[i] + g.radius[j] - (g.pos[i] - g.pos[j]).norm2().sqrt();
            (delta > 0.0).then_some((i, j, k, delta))
        })
    }

    /// Energy stored in the contact springs [m g d].
    pub fn elastic_energy(&self) -> f64 {
        self.touching()
            .map(|(_, _, k, d)| self.spring_energy(k, d))
            .sum()
    }

    /// Energy in the springs of listed pair `k` at overlap `delta` [m g d].
    pub(crate) fn spring_energy(&self, k: usize, delta: f64) -> f64 {
        0.5 * self.law.kn * delta * delta + 0.5 * self.law.kt * self.nlist.history[k].norm2()
    }

    /// The speed no free grain can reach within `duration` [sqrt(d/g)] from now with the
    /// base driven by `drive` [sqrt(g d)] (see [`super::step::checks::speed_bound`]).
    pub fn speed_bound(&self, drive: &Drive, duration: f64) -> f64 {
        super::step::checks::speed_bound(self, drive, duration)
    }

    /// Pairs the force stage's near list holds now (all force blocks).
    pub fn near_pairs(&self) -> usize {
        self.blocks.iter().map(|b| b.near.len()).sum()
    }

    /// Number of pairs currently in contact (overlapping).
    pub fn contact_count(&self) -> usize {
        self.touching().count()
    }
}
