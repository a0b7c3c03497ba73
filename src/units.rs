//! The paper's units and the conversions every layer shares: the DEM's dimensionless
//! units (d = m = g = 1) in physical ones ([`Units`]), the drive's Γ and v_vib, and the
//! ROS stamps of bag time.

use crate::io::msgs::{Header, Time};
use crate::scene::Scene;
use std::f64::consts::PI;

/// Γ = A(2πf)²/g of a scene's drive [1].
pub fn gamma(scene: &Scene) -> f64 {
    let v = &scene.vibration;
    let w = 2.0 * PI * v.frequency_hz;
    v.amplitude_mm * 1e-3 * w * w / scene.gravity_m_s2
}

/// Physical units of the dimensionless model: d = grain.diameter_mm, g = gravity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Units {
    /// Length unit d [m].
    pub length_m: f64,
    /// Time unit sqrt(d/g) [s].
    pub time_s: f64,
    /// Gravity [m/s^2].
    pub gravity_m_s2: f64,
}

impl Units {
    /// The scene's units.
    pub fn of(scene: &Scene) -> Units {
        let l = scene.grain.diameter_mm * 1e-3;
        Units {
            length_m: l,
            time_s: (l / scene.gravity_m_s2).sqrt(),
            gravity_m_s2: scene.gravity_m_s2,
        }
    }
    /// Velocity unit sqrt(g d) [m/s].
    pub fn velocity_m_s(&self) -> f64 {
        self.length_m / self.time_s
    }
}

/// Stamp from integer nanoseconds on the bag clock (never negative by construction).
pub(crate) fn stamp(t_ns: u64) -> Time {
    Time::from_nanos(t_ns).expect("bag stamps fit a ROS time")
}

pub(crate) fn header(t_ns: u64, frame: &str) -> Header {
    Header {
        stamp: stamp(t_ns),
        frame_id: frame.to_string(),
    }
}

/// v_vib = A·2πf of a scene's drive at full amplitude [m/s] (the paper's velocity
/// scale, Sec. IV).
pub fn v_vib_m_s(scene: &Scene) -> f64 {
    let v = &scene.vibration;
    v.amplitude_mm * 2.0 * PI * v.frequency_hz * 1e-3
}
