//! The contract between a tier and the adapters that drive it: [`Tier`], the
//! [`Output`]s it yields on the bag's clock, the output `Schedule`, where the initial
//! state comes from ([`Start`]), [`Progress`] reports and [`SimError`].

use crate::dem::codec::{CodecError, Dec, Enc};
use crate::dem::snapshot;
use crate::io::msgs::{Clock, PointCloud2, ProfileScan, VelocityProfile, VibrationState};
use crate::scene::{Scene, SceneError};
use std::path::Path;

/// Why a run stopped early.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scene is not usable.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// The pile could not be built or did not settle.
    #[error("{0}")]
    Pile(String),
    /// The numbers blew up.
    #[error("{0}")]
    BlowUp(String),
    /// A saved pile could not be used.
    #[error(transparent)]
    Snapshot(#[from] snapshot::SnapshotError),
    /// A checkpoint's state does not fit this scene or build.
    #[error("{0}")]
    State(String),
}

/// One output of the simulated instruments, stamped on the bag's clock.
#[derive(Clone, Debug)]
pub enum Output {
    /// `/profile`.
    Profile(ProfileScan),
    /// `/vibration`.
    Vibration(VibrationState),
    /// `/clock`.
    Clock(Clock),
    /// `/grains`.
    Grains(PointCloud2),
    /// `/velocity_profile`.
    VelocityProfile(VelocityProfile),
}

/// A periodic output: event k is due at k * period_ns on the bag's clock.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Schedule {
    rate_hz: f64,
    /// Stamp of event 0 [ns]: 0, or the last event before a rate change.
    origin_ns: u64,
    pub(crate) next: u64,
}

impl Schedule {
    pub(crate) fn new(rate_hz: f64) -> Option<Schedule> {
        (rate_hz > 0.0).then_some(Schedule {
            rate_hz,
            origin_ns: 0,
            next: 0,
        })
    }
    pub(crate) fn stamp_ns(&self, k: u64) -> u64 {
        self.origin_ns + (k as f64 * 1e9 / self.rate_hz).round() as u64
    }
    /// Writes the schedule for a checkpoint.
    pub(crate) fn encode(s: &Option<Schedule>, e: &mut Enc) {
        e.opt(s, |e, s| {
            e.f64(s.rate_hz);
            e.u64(s.origin_ns);
            e.u64(s.next);
        });
    }
    /// Reads a schedule written by [`Self::encode`].
    pub(crate) fn decode(d: &mut Dec) -> Result<Option<Schedule>, CodecError> {
        d.opt(|d| {
            Ok(Schedule {
                rate_hz: d.f64()?,
                origin_ns: d.u64()?,
                next: d.u64()?,
            })
        })
    }
    /// Stamp of the next event [ns].
    pub(crate) fn next_ns(&self) -> u64 {
        self.stamp_ns(self.next)
    }
    /// The next event if it is due at `t_ns` or before; counts it as done.
    pub(crate) fn take_due(&mut self, t_ns: u64) -> Option<u64> {
        let t = self.next_ns();
        (t <= t_ns).then(|| {
            self.next += 1;
            t
        })
    }
    /// The same stream at a new rate: the next event comes one new period after the
    /// last one (or now, when the stream was off).
    pub(crate) fn rerate(old: Option<Schedule>, rate_hz: f64, now_ns: u64) -> Option<Schedule> {
        if rate_hz <= 0.0 {
            return None;
        }
        Some(match old {
            Some(s) if s.next > 0 => Schedule {
                rate_hz,
                origin_ns: s.stamp_ns(s.next - 1),
                next: 1,
            },
            _ => Schedule {
                rate_hz,
                origin_ns: now_ns,
                next: 0,
            },
        })
    }
}

/// Where the initial state comes from.
#[derive(Clone, Copy, Debug)]
pub enum Start<'a> {
    /// Build and settle the scene's pile (or place its explicit grains).
    Build,
    /// Load a pile saved by [`crate::tier::dem::Simulation::save_pile`].
    Load(&'a Path),
}

impl<'a> Start<'a> {
    /// Load `pile` when there is one, else build.
    pub fn from_pile(pile: Option<&'a Path>) -> Start<'a> {
        pile.map_or(Start::Build, Start::Load)
    }
}

/// Progress reports while preparing and running.
pub trait Progress {
    /// Settling: time settled [s], kinetic energy per grain [m g d], max settling [s].
    fn settling(&mut self, _t_s: f64, _ke: f64, _max_s: f64) {}
    /// Running: bag time [s] out of `total` [s].
    fn running(&mut self, _t_s: f64, _total_s: f64) {}
}

/// No progress reports.
pub struct Quiet;
impl Progress for Quiet {}

/// What the callers (the bag recorder, the ROS node, the bench) drive: the DEM
/// [`crate::tier::dem::Simulation`] or the continuum tier ([`crate::tier::ndt::ContinuumSim`]).
pub trait Tier {
    /// Advances to the next output and returns the outputs due then (the first call
    /// returns those at bag time 0); empty once the run is finished.
    fn advance(&mut self) -> Result<Vec<Output>, SimError>;
    /// True when the run is over.
    fn finished(&self) -> bool;
    /// Bag time [s]: 0 at the start of the ramp.
    fn bag_time_s(&self) -> f64;
    /// Applies a live parameter change.
    fn set_live(&mut self, key: &str, value: crate::scene::ParamValue) -> Result<(), SceneError>;
    /// Warnings for the user before the run.
    fn warnings(&self) -> &[String];
    /// Information for the user before the run (what was chosen and why).
    fn notes(&self) -> &[String] {
        &[]
    }
    /// The scene as it is now (live changes included).
    fn scene(&self) -> &Scene;
    /// One line saying what is ready to run.
    fn ready(&self) -> String;
    /// Asks for `/velocity_profile` (or stops asking): from the next profile frame on
    /// the profiles are accumulated and published, or no longer (the interval under way
    /// is completed either way). A tier without velocity profiles ignores it.
    fn want_velocity_profiles(&mut self, _on: bool) {}
    /// The run's complete state for a checkpoint, between two [`Tier::advance`] calls;
    /// `None` for a tier that cannot be checkpointed (the continuum tier).
    fn encode_state(&self) -> Option<Vec<u8>> {
        None
    }
}
