//! The ROS 2 messages heapflow publishes and records, as plain serde structs.
//!
//! Each struct lists its fields in the order of its `.msg` file, because that order
//! *is* the wire format: [`crate::io::cdr`] writes fields one after the other with no names
//! or tags. A struct here and its `.msg` text must therefore never drift apart; for
//! heapflow's own types (`heapflow_msgs`) the text is taken from `msg/msg/*.msg` with
//! `include_str!`, so the interface package a ROS 2 user builds with colcon and the
//! schema embedded in our bags are the same file.
//!
//! [`RosMessage`] ties a struct to its ROS type name, the full `ros2msg` definition text
//! (what rosbag2 embeds in an MCAP schema so readers need no installed package) and the
//! DDS type name used on the wire.
//!
//! Units are SI (REP 103) throughout.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// Why a [`Time`] could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimeError {
    /// heapflow's stamps are never negative; a negative time is a bug upstream, and
    /// clamping it to 0 would hide it.
    #[error("time {0} s is negative; heapflow stamps start at 0")]
    Negative(f64),
    /// NaN or infinite.
    #[error("time {0} s is not a finite number")]
    NotFinite(f64),
    /// `builtin_interfaces/Time.sec` is an int32: about 68 years.
    #[error("time {0} s does not fit builtin_interfaces/Time (sec is an int32)")]
    TooLarge(f64),
}

/// `builtin_interfaces/msg/Time`: a point in time, as whole seconds plus nanoseconds.
///
/// In heapflow this is simulated time on the bag's clock (0 at the start of the
/// vibration ramp), so it never goes below zero.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct Time {
    /// [s] whole seconds.
    pub sec: i32,
    /// [ns] nanoseconds to add to `sec`, in `0..1_000_000_000`.
    pub nanosec: u32,
}

impl Time {
    const NS_PER_S: u64 = 1_000_000_000;

    /// A time of `ns` nanoseconds; fails only past `i32::MAX` seconds (year 2038 of an
    /// epoch, far beyond any simulation).
    pub fn from_nanos(ns: u64) -> Result<Time, TimeError> {
        let sec = i32::try_from(ns / Self::NS_PER_S)
            .map_err(|_| TimeError::TooLarge(ns as f64 * 1e-9))?;
        Ok(Time {
            sec,
            nanosec: (ns % Self::NS_PER_S) as u32,
        })
    }

    /// A time of `t` seconds, rounded to the nearest nanosecond. Negative, NaN,
    /// infinite and too-large values are errors, never clamped.
    pub fn from_secs_f64(t: f64) -> Result<Time, TimeError> {
        if !t.is_finite() {
            return Err(TimeError::NotFinite(t));
        }
        if t < 0.0 {
            return Err(TimeError::Negative(t));
        }
        // Split before scaling: t * 1e9 as one product loses nanoseconds once t is
        // large, while the fraction alone keeps its full precision.
        let whole = t.floor();
        let mut sec = whole;
        let mut nanosec = ((t - whole) * 1e9).round();
        if nanosec >= 1e9 {
            sec += 1.0;
            nanosec -= 1e9;
        }
        if sec > f64::from(i32::MAX) {
            return Err(TimeError::TooLarge(t));
        }
        Ok(Time {
            sec: sec as i32,
            nanosec: nanosec as u32,
        })
    }

    /// [ns] this time as signed nanoseconds (messages from other programs may carry
    /// negative `sec`).
    pub fn to_nanos(self) -> i64 {
        i64::from(self.sec) * Self::NS_PER_S as i64 + i64::from(self.nanosec)
    }

    /// [s] this time as a float.
    pub fn as_secs_f64(self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `std_msgs/msg/Header`: when and in which frame a stamped message was taken.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Simulated time of the data.
    pub stamp: Time,
    /// Coordinate frame of the data, e.g. `"profiler"`.
    pub frame_id: String,
}

/// `rosgraph_msgs/msg/Clock`: the simulated time published on `/clock` for nodes that
/// run with `use_sim_time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    /// Current simulated time.
    pub clock: Time,
}

/// `heapflow_msgs/msg/ProfileScan`: one scan of the laser line profiler. See
/// `msg/msg/ProfileScan.msg` for the geometry.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ProfileScan {
    /// Stamp: time of the scan; frame: `"profiler"`.
    pub header: Header,
    /// [m] position of pixel 0 along the line (0 = centre of the disk).
    pub x_min: f32,
    /// [m] pixel pitch (50e-6 for the LJ-V7080).
    pub x_increment: f32,
    /// [s] time between two scans (0.02 at 50 Hz).
    pub scan_time: f32,
    /// [s] time between two pixels of one scan (0: all at once).
    pub time_increment: f32,
    /// [m] lowest height the sensor reports; below is no return.
    pub z_min: f32,
    /// [m] highest height the sensor reports; above is no return.
    pub z_max: f32,
    /// [m] surface height above the disk per pixel; NaN = no return.
    pub heights: Vec<f32>,
    /// [1] return strength per pixel, 0..1 (0 where `heights` is NaN).
    pub intensities: Vec<f32>,
}

impl ProfileScan {
    /// The intensities of a profiler that reports only whether a pixel had a return
    /// (the simulated one, and profiles read from CSV): 1 where `heights` is a
    /// number, 0 where it is NaN.
    pub fn return_intensities(heights: &[f32]) -> Vec<f32> {
        heights
            .iter()
            .map(|h| if h.is_nan() { 0.0 } else { 1.0 })
            .collect()
    }
}

/// `heapflow_msgs/msg/VibrationState`: the state of the vibrating disk,
/// z_b(s) = ramp(s) A sin(2 pi f s), s = time since the start of the ramp. See
/// `msg/msg/VibrationState.msg`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VibrationState {
    /// Stamp: simulated time on the bag's clock (0 at the start of the ramp).
    pub header: Header,
    /// [s] the paper's time: 0 at the end of the ramp, negative during it.
    pub t: f64,
    /// [m] amplitude A the base is driven to after the ramp.
    pub amplitude: f64,
    /// [Hz] vibration frequency f.
    pub frequency: f64,
    /// [1] dimensionless acceleration A (2 pi f)^2 / g.
    pub gamma: f64,
    /// [m/s] maximum vibration velocity A 2 pi f.
    pub v_vib: f64,
    /// [1] ramp factor 0..1 applied to A (1 after the ramp).
    pub ramp: f64,
    /// [m] base displacement z_b(t).
    pub displacement: f64,
    /// [m/s] base velocity dz_b/dt.
    pub velocity: f64,
    /// [rad] vibration phase 2 pi f s (s: time since the ramp start), wrapped to [0, 2 pi).
    pub phase: f64,
    /// [1] free grains still on the disk.
    pub grains_on_disk: u32,
    /// [1] grains that left the disk (r > R) since the start of the run.
    pub grains_removed: u32,
}

/// `heapflow_msgs/msg/FlowEstimate`: flow estimates from one profile at the analysis
/// positions. See `msg/msg/FlowEstimate.msg` for units and meaning of every field.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FlowEstimate {
    /// Stamp: that of the profile analysed; frame `profiler`.
    pub header: Header,
    /// [m] analysis positions.
    pub r: Vec<f32>,
    /// [1] local slope dh/dr by least squares over r +- half_window.
    pub slope: Vec<f32>,
    /// [m] height at r from the same line.
    pub height: Vec<f32>,
    /// [m^2/s] volume flux q, Eq. (15).
    pub flux: Vec<f32>,
    /// [m/s] depth-averaged velocity q / h.
    pub v_mean: Vec<f32>,
    /// [m/s] surface velocity v_t0, Eq. (A4).
    pub v_surface: Vec<f32>,
    /// [1] highest cross-correlation peak among the lags.
    pub fcc: Vec<f32>,
    /// [1] lags that entered Eq. (A4).
    pub lags_used: Vec<u8>,
    /// [1] pixels used in each slope fit.
    pub n_points: Vec<u32>,
    /// Whether each slope fit had enough pixels.
    pub valid: Vec<bool>,
    /// Whether flux and v_mean could be computed.
    pub flux_valid: Vec<bool>,
    /// Whether v_surface could be computed.
    pub surface_valid: Vec<bool>,
    /// [m] half width of the fitting window.
    pub half_window: f32,
    /// [s] time between the two profiles of the flux.
    pub flux_lag: f32,
    /// [`FlowEstimate::GEOMETRY_PLANAR`] or [`FlowEstimate::GEOMETRY_AXISYMMETRIC`].
    pub geometry: u8,
}

impl FlowEstimate {
    /// 2D pile: planar flux.
    pub const GEOMETRY_PLANAR: u8 = 0;
    /// 3D pile or laboratory: axisymmetric flux.
    pub const GEOMETRY_AXISYMMETRIC: u8 = 1;
}

/// `heapflow_msgs/msg/NdtFit`: the NDT model fitted to the flow estimates so far. See
/// `msg/msg/NdtFit.msg`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NdtFit {
    /// Stamp: that of the latest estimate included.
    pub header: Header,
    /// [1] bulk conversion efficiency c.
    pub c: f64,
    /// [1] standard error of c.
    pub c_err: f64,
    /// [1] friction coefficient of Eq. (1).
    pub mu: f64,
    /// [1] its standard error (0 when fixed).
    pub mu_err: f64,
    /// [1] surface conversion efficiency c0.
    pub c0: f64,
    /// [1] standard error of c0.
    pub c0_err: f64,
    /// [1] friction coefficient of Eq. (16).
    pub mu0: f64,
    /// [1] its standard error (0 when fixed).
    pub mu0_err: f64,
    /// Whether mu (and mu0) were held fixed.
    pub mu_fixed: bool,
    /// [1] points in the bulk fit.
    pub n_points: u32,
    /// [1] points in the surface fit.
    pub n_points_surface: u32,
    /// Bulk fit converged with enough points.
    pub valid: bool,
    /// Surface fit converged with enough points.
    pub surface_valid: bool,
    /// [m/s] v_vib used.
    pub v_vib: f64,
    /// [s] paper time of the first estimate included.
    pub t_start: f64,
    /// [s] paper time of the last estimate included.
    pub t_end: f64,
    /// [1] smallest |grad h| included.
    pub slope_min: f64,
    /// [1] largest |grad h| included.
    pub slope_max: f64,
}

/// `heapflow_msgs/msg/VelocityProfile`: time-averaged internal velocity profiles of a DEM
/// pile at the analysis positions. See `msg/msg/VelocityProfile.msg`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VelocityProfile {
    /// Stamp: simulated time at the end of the averaging interval.
    pub header: Header,
    /// [m] analysis positions.
    pub r: Vec<f32>,
    /// [m] surface height at each position.
    pub height: Vec<f32>,
    /// [m] half width in r of the sampled column.
    pub half_width: f32,
    /// [m] depth bin size.
    pub bin_size: f32,
    /// [1] bins per position.
    pub n_bins: u32,
    /// [m] depth z' of each bin centre (positions x bins).
    pub depth: Vec<f32>,
    /// [m/s] mean down-slope velocity per bin; NaN where empty.
    pub v_t: Vec<f32>,
    /// [1] mean grain centres per bin per step.
    pub occupancy: Vec<f32>,
    /// [s] simulated time averaged over.
    pub interval: f32,
    /// [1] steps averaged over.
    pub steps: u32,
}

/// `heapflow_msgs/msg/ShearBand`: Eq. (18) and Eq. (19) fits. See
/// `msg/msg/ShearBand.msg`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ShearBand {
    /// Stamp: that of the velocity profile fitted.
    pub header: Header,
    /// [m] analysis positions.
    pub r: Vec<f32>,
    /// [1] |grad h|.
    pub slope: Vec<f32>,
    /// [m] h.
    pub height: Vec<f32>,
    /// [m/s] v_t0 of Eq. (18).
    pub v_t0: Vec<f32>,
    /// [m] h_s of Eq. (18).
    pub h_s: Vec<f32>,
    /// [1] h_s / h.
    pub h_s_over_h: Vec<f32>,
    /// Whether each profile was fitted.
    pub valid: Vec<bool>,
    /// [1] a of Eq. (19).
    pub a: f64,
    /// [1] standard error of a.
    pub a_err: f64,
    /// [1] profiles in the Eq. (19) fit.
    pub n_points: u32,
}

/// `sensor_msgs/msg/PointField`: one named field of the points in a [`PointCloud2`].
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PointField {
    /// Field name, e.g. `"x"`.
    pub name: String,
    /// [bytes] offset of the field from the start of a point.
    pub offset: u32,
    /// One of the datatype constants ([`PointField::FLOAT32`], ...).
    pub datatype: u8,
    /// [1] number of elements in the field (1 for scalars).
    pub count: u32,
}

impl PointField {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;
}

/// `sensor_msgs/msg/PointCloud2`: a cloud of points with arbitrary fields, packed in
/// `data`. heapflow uses it for the grains (see [`grains_cloud`]) and for the profile
/// as standard viewers show it (see [`profile_points`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PointCloud2 {
    /// Stamp: time of the snapshot; frame of the point coordinates.
    pub header: Header,
    /// [1] rows (1 for an unordered cloud).
    pub height: u32,
    /// [1] points per row.
    pub width: u32,
    /// Layout of one point.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// [bytes] size of one point.
    pub point_step: u32,
    /// [bytes] size of one row.
    pub row_step: u32,
    /// The points, `row_step * height` bytes.
    #[serde(with = "crate::io::cdr::bytes")]
    pub data: Vec<u8>,
    /// True if no point has an invalid (NaN/inf) coordinate.
    pub is_dense: bool,
}

/// One grain as a point of the `/grains` cloud built by [`grains_cloud`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GrainPoint {
    /// [m] position.
    pub x: f32,
    /// [m] position.
    pub y: f32,
    /// [m] position.
    pub z: f32,
    /// [m/s] velocity.
    pub vx: f32,
    /// [m/s] velocity.
    pub vy: f32,
    /// [m/s] velocity.
    pub vz: f32,
    /// [m] grain diameter.
    pub diameter: f32,
    /// Grain id, stable over a run.
    pub id: u32,
}

/// [bytes] size of one grain point in the cloud built by [`grains_cloud`].
pub const GRAIN_POINT_STEP: u32 = 32;

/// The `/grains` cloud: an unordered (height 1), little-endian PointCloud2 with float32
/// fields x, y, z, vx, vy, vz, diameter and a uint32 id, 32 bytes a point.
///
/// `is_dense` is true unless some grain has a non-finite coordinate, so viewers that
/// trust the flag never meet a NaN they were promised would not be there.
///
/// # Panics
/// With more than `u32::MAX / 32` (134 million) grains, which a PointCloud2 cannot
/// describe.
pub fn grains_cloud(header: Header, grains: &[GrainPoint]) -> PointCloud2 {
    let mut fields = f32_fields(&["x", "y", "z", "vx", "vy", "vz", "diameter"]);
    fields.push(PointField {
        name: "id".to_string(),
        offset: 28,
        datatype: PointField::UINT32,
        count: 1,
    });
    let mut data = Vec::with_capacity(grains.len() * GRAIN_POINT_STEP as usize);
    for g in grains {
        for v in [g.x, g.y, g.z, g.vx, g.vy, g.vz, g.diameter] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&g.id.to_le_bytes());
    }
    let dense = grains
        .iter()
        .all(|g| g.x.is_finite() && g.y.is_finite() && g.z.is_finite());
    unordered_cloud(header, fields, GRAIN_POINT_STEP, data, dense)
}

/// [bytes] size of one point of the `/profile/points` cloud built by [`profile_points`].
pub const PROFILE_POINT_STEP: u32 = 12;

/// A profiler scan as the `/profile/points` cloud, for viewers that know only standard
/// types (RViz2, Foxglove's 3D panel): an unordered (height 1), little-endian
/// PointCloud2 with float32 fields x, y, z, 12 bytes a point, one point per pixel with
/// a return, in pixel order. x [m] is the pixel's position along the laser line,
/// `x_min + p x_increment`; y = 0 (the laser plane); z [m] its height. Pixels without
/// a return (NaN heights) are left out, so `is_dense` is true for any scan whose
/// positions are finite. The header (stamp, frame `profiler`) is the scan's.
///
/// # Panics
/// With more than `u32::MAX / 12` pixels, which a PointCloud2 cannot describe.
pub fn profile_points(scan: &ProfileScan) -> PointCloud2 {
    let mut data = Vec::with_capacity(scan.heights.len() * PROFILE_POINT_STEP as usize);
    let mut dense = true;
    for (p, &z) in scan.heights.iter().enumerate() {
        if z.is_nan() {
            continue;
        }
        // In f64, then rounded once: what a reader computing x_min + p x_increment
        // from the scan's own float32 fields gets.
        let x = (f64::from(scan.x_min) + p as f64 * f64::from(scan.x_increment)) as f32;
        dense &= x.is_finite() && z.is_finite();
        for v in [x, 0.0, z] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    unordered_cloud(
        scan.header.clone(),
        f32_fields(&["x", "y", "z"]),
        PROFILE_POINT_STEP,
        data,
        dense,
    )
}

/// Scalar float32 fields named `names`, packed 4 bytes apart from offset 0.
fn f32_fields(names: &[&str]) -> Vec<PointField> {
    names
        .iter()
        .zip((0u32..).step_by(4))
        .map(|(name, offset)| PointField {
            name: (*name).to_string(),
            offset,
            datatype: PointField::FLOAT32,
            count: 1,
        })
        .collect()
}

/// An unordered (height 1), little-endian cloud of the points packed in `data`,
/// `point_step` bytes each.
///
/// # Panics
/// When the points do not fit a PointCloud2's uint32 width and row_step.
fn unordered_cloud(
    header: Header,
    fields: Vec<PointField>,
    point_step: u32,
    data: Vec<u8>,
    is_dense: bool,
) -> PointCloud2 {
    let row_step = u32::try_from(data.len()).expect("too many points for one PointCloud2");
    PointCloud2 {
        header,
        height: 1,
        width: row_step / point_step,
        fields,
        is_bigendian: false,
        point_step,
        row_step,
        data,
        is_dense,
    }
}

/// The definition of one ROS 2 message type: its own `.msg` text and the message
/// types it uses, so the full schema text can be assembled the way rosbag2 does.
#[derive(Debug)]
pub struct MsgDef {
    /// `pkg/msg/Type`.
    pub type_name: &'static str,
    /// The type's `.msg` text (comments may be stripped for standard types).
    pub text: &'static str,
    /// Every non-primitive type the text refers to, each once.
    pub deps: &'static [&'static MsgDef],
}

const DELIMITER: &str =
    "================================================================================\n";

impl MsgDef {
    /// `pkg/Type`: the name as `.msg` files and the `MSG:` lines of a schema write it.
    pub fn short_name(&self) -> String {
        self.type_name.replacen("/msg/", "/", 1)
    }

    /// The full `ros2msg` schema text, byte for byte as rosbag2's local message
    /// definition source builds it: the type's text, then depth-first for each
    /// dependency not yet written (in sorted order of `pkg/Type`), a newline, a line
    /// of 80 `=`, `MSG: pkg/Type` and that type's text.
    pub fn full_text(&self) -> String {
        fn append(def: &MsgDef, seen: &mut BTreeSet<&'static str>, out: &mut String) {
            out.push_str(def.text);
            let mut deps: Vec<&MsgDef> = def.deps.to_vec();
            deps.sort_by_key(|d| d.short_name());
            for dep in deps {
                if seen.insert(dep.type_name) {
                    out.push('\n');
                    out.push_str(DELIMITER);
                    out.push_str("MSG: ");
                    out.push_str(&dep.short_name());
                    out.push('\n');
                    append(dep, seen, out);
                }
            }
        }
        let mut out = String::new();
        append(self, &mut BTreeSet::new(), &mut out);
        out
    }

    /// `pkg::msg::dds_::Type_`: the type name on the DDS wire.
    pub fn dds_type_name(&self) -> String {
        match self.type_name.split('/').collect::<Vec<_>>().as_slice() {
            [pkg, kind, name] => format!("{pkg}::{kind}::dds_::{name}_"),
            _ => self.type_name.replace('/', "::"),
        }
    }
}

/// A struct that is a ROS 2 message: CDR-serialisable, with a type name and schema.
pub trait RosMessage: Serialize + DeserializeOwned {
    /// The type's definition.
    const DEF: &'static MsgDef;
    /// `pkg/msg/Type`, e.g. `"heapflow_msgs/msg/ProfileScan"`.
    const TYPE_NAME: &'static str = Self::DEF.type_name;

    /// The full `ros2msg` schema text (see [`MsgDef::full_text`]).
    fn definition() -> String {
        Self::DEF.full_text()
    }

    /// The DDS type name, e.g. `"heapflow_msgs::msg::dds_::ProfileScan_"`.
    fn dds_type_name() -> String {
        Self::DEF.dds_type_name()
    }
}

/// Definitions of every message type in this module.
pub mod defs {
    use super::MsgDef;

    // Standard types: the field and constant lines of the ROS 2 Jazzy files, comments
    // stripped (readers only need the fields).
    pub static TIME: MsgDef = MsgDef {
        type_name: "builtin_interfaces/msg/Time",
        text: "int32 sec\nuint32 nanosec\n",
        deps: &[],
    };
    pub static HEADER: MsgDef = MsgDef {
        type_name: "std_msgs/msg/Header",
        text: "builtin_interfaces/Time stamp\nstring frame_id\n",
        deps: &[&TIME],
    };
    pub static CLOCK: MsgDef = MsgDef {
        type_name: "rosgraph_msgs/msg/Clock",
        text: "builtin_interfaces/Time clock\n",
        deps: &[&TIME],
    };
    pub static POINT_FIELD: MsgDef = MsgDef {
        type_name: "sensor_msgs/msg/PointField",
        text: "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\nuint8 UINT16  = 4\n\
               uint8 INT32   = 5\nuint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n\
               string name\nuint32 offset\nuint8  datatype\nuint32 count\n",
        deps: &[],
    };
    pub static POINT_CLOUD2: MsgDef = MsgDef {
        type_name: "sensor_msgs/msg/PointCloud2",
        text: "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n\
               bool    is_bigendian\nuint32  point_step\nuint32  row_step\nuint8[] data\n\
               bool is_dense\n",
        deps: &[&HEADER, &POINT_FIELD],
    };
    // heapflow's own types: the interface package's files are the single source.
    pub static PROFILE_SCAN: MsgDef = MsgDef {
        type_name: "heapflow_msgs/msg/ProfileScan",
        text: include_str!("../../msg/msg/ProfileScan.msg"),
        deps: &[&HEADER],
    };
    pub static VIBRATION_STATE: MsgDef = MsgDef {
        type_name: "heapflow_msgs/msg/VibrationState",
        text: include_str!("../../msg/msg/VibrationState.msg"),
        deps: &[&HEADER],
    };

    pub static FLOW_ESTIMATE: MsgDef = MsgDef {
        type_name: "heapflow_msgs/msg/FlowEstimate",
        text: include_str!("../../msg/msg/FlowEstimate.msg"),
        deps: &[&HEADER],
    };

    pub static NDT_FIT: MsgDef = MsgDef {
        type_name: "heapflow_msgs/msg/NdtFit",
        text: include_str!("../../msg/msg/NdtFit.msg"),
        deps: &[&HEADER],
    };
    pub static VELOCITY_PROFILE: MsgDef = MsgDef {
        type_name: "heapflow_msgs/msg/VelocityProfile",
        text: include_str!("../../msg/msg/VelocityProfile.msg"),
        deps: &[&HEADER],
    };
    pub static SHEAR_BAND: MsgDef = MsgDef {
        type_name: "heapflow_msgs/msg/ShearBand",
        text: include_str!("../../msg/msg/ShearBand.msg"),
        deps: &[&HEADER],
    };

    /// All of the above, for checks that must cover every type.
    pub static ALL: [&MsgDef; 11] = [
        &TIME,
        &HEADER,
        &CLOCK,
        &POINT_FIELD,
        &POINT_CLOUD2,
        &PROFILE_SCAN,
        &VIBRATION_STATE,
        &FLOW_ESTIMATE,
        &NDT_FIT,
        &VELOCITY_PROFILE,
        &SHEAR_BAND,
    ];
}

impl RosMessage for Time {
    const DEF: &'static MsgDef = &defs::TIME;
}
impl RosMessage for Header {
    const DEF: &'static MsgDef = &defs::HEADER;
}
impl RosMessage for Clock {
    const DEF: &'static MsgDef = &defs::CLOCK;
}
impl RosMessage for PointField {
    const DEF: &'static MsgDef = &defs::POINT_FIELD;
}
impl RosMessage for PointCloud2 {
    const DEF: &'static MsgDef = &defs::POINT_CLOUD2;
}
impl RosMessage for ProfileScan {
    const DEF: &'static MsgDef = &defs::PROFILE_SCAN;
}
impl RosMessage for VibrationState {
    const DEF: &'static MsgDef = &defs::VIBRATION_STATE;
}
impl RosMessage for FlowEstimate {
    const DEF: &'static MsgDef = &defs::FLOW_ESTIMATE;
}
impl RosMessage for NdtFit {
    const DEF: &'static MsgDef = &defs::NDT_FIT;
}
impl RosMessage for VelocityProfile {
    const DEF: &'static MsgDef = &defs::VELOCITY_PROFILE;
}
impl RosMessage for ShearBand {
    const DEF: &'static MsgDef = &defs::SHEAR_BAND;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Field type names as rosbag2 finds them: the first token of every line that
    /// starts with a type (comments start with '#'), bare names in the own package.
    fn parsed_deps(def: &MsgDef) -> BTreeSet<String> {
        const PRIMITIVES: [&str; 15] = [
            "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
            "int32", "uint32", "int64", "uint64", "string", "wstring",
        ];
        let pkg = def.type_name.split('/').next().unwrap();
        def.text
            .lines()
            .filter_map(|line| {
                let tok: String = line
                    .trim_start()
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '/')
                    .collect();
                (!tok.is_empty()).then_some(tok)
            })
            .filter(|t| !PRIMITIVES.contains(&t.as_str()))
            .map(|t| {
                if t.contains('/') {
                    t
                } else {
                    format!("{pkg}/{t}")
                }
            })
            .collect()
    }

    #[test]
    fn declared_dependencies_match_the_text() {
        for def in defs::ALL {
            let declared: BTreeSet<String> = def.deps.iter().map(|d| d.short_name()).collect();
            assert_eq!(declared, parsed_deps(def), "{}", def.type_name);
        }
    }

    #[test]
    fn profile_scan_definition_is_the_msg_file_then_header_then_time() {
        let bar = "=".repeat(80);
        let expected = format!(
            "{}\n{bar}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
             \n{bar}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
            include_str!("../../msg/msg/ProfileScan.msg")
        );
        assert_eq!(ProfileScan::definition(), expected);
        assert_eq!(ProfileScan::TYPE_NAME, "heapflow_msgs/msg/ProfileScan");
        assert_eq!(
            ProfileScan::dds_type_name(),
            "heapflow_msgs::msg::dds_::ProfileScan_"
        );
    }

    #[test]
    fn point_cloud2_definition_lists_each_nested_type_once_in_sorted_order() {
        let text = PointCloud2::definition();
        let msg_lines: Vec<&str> = text.lines().filter(|l| l.starts_with("MSG: ")).collect();
        assert_eq!(
            msg_lines,
            [
                "MSG: sensor_msgs/PointField",
                "MSG: std_msgs/Header",
                "MSG: builtin_interfaces/Time"
            ]
        );
        assert_eq!(text.matches(&"=".repeat(80)).count(), 3);
        assert_eq!(Clock::dds_type_name(), "rosgraph_msgs::msg::dds_::Clock_");
    }

    #[test]
    fn time_from_secs_rounds_to_nearest_nanosecond() {
        assert_eq!(
            Time::from_secs_f64(0.02 * 3.0).unwrap(),
            Time {
                sec: 0,
                nanosec: 60_000_000
            }
        );
        assert_eq!(
            Time::from_secs_f64(1.999_999_999_6).unwrap(),
            Time { sec: 2, nanosec: 0 }
        );
        assert_eq!(
            Time::from_secs_f64(12_345.000_000_001).unwrap(),
            Time {
                sec: 12345,
                nanosec: 1
            }
        );
        assert_eq!(Time::from_secs_f64(-0.0).unwrap(), Time::default());
    }

    #[test]
    fn time_rejects_what_it_cannot_represent() {
        assert_eq!(Time::from_secs_f64(-1e-9), Err(TimeError::Negative(-1e-9)));
        assert!(matches!(
            Time::from_secs_f64(f64::NAN),
            Err(TimeError::NotFinite(_))
        ));
        assert!(matches!(
            Time::from_secs_f64(f64::INFINITY),
            Err(TimeError::NotFinite(_))
        ));
        assert!(matches!(
            Time::from_secs_f64(3e9),
            Err(TimeError::TooLarge(_))
        ));
        assert!(matches!(
            Time::from_nanos(u64::MAX),
            Err(TimeError::TooLarge(_))
        ));
    }

    #[test]
    fn time_nanos_round_trip() {
        let t = Time::from_nanos(3_020_000_001).unwrap();
        assert_eq!(
            t,
            Time {
                sec: 3,
                nanosec: 20_000_001
            }
        );
        assert_eq!(t.to_nanos(), 3_020_000_001);
        assert!((t.as_secs_f64() - 3.020_000_001).abs() < 1e-12);
        let max = Time::from_nanos(i32::MAX as u64 * 1_000_000_000 + 999_999_999).unwrap();
        assert_eq!(max.sec, i32::MAX);
    }

    #[test]
    fn grains_cloud_packs_32_byte_little_endian_points() {
        let g = [
            GrainPoint {
                x: 1.0,
                y: 2.0,
                z: 3.0,
                vx: -1.0,
                vy: 0.5,
                vz: 0.25,
                diameter: 0.002,
                id: 7,
            },
            GrainPoint {
                id: 0xDEAD_BEEF,
                ..Default::default()
            },
        ];
        let c = grains_cloud(Header::default(), &g);
        assert_eq!(
            (c.height, c.width, c.point_step, c.row_step),
            (1, 2, 32, 64)
        );
        assert_eq!(c.data.len(), 64);
        assert!(!c.is_bigendian && c.is_dense);
        let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x", "y", "z", "vx", "vy", "vz", "diameter", "id"]);
        let f = |name: &str| c.fields.iter().find(|f| f.name == name).unwrap();
        assert_eq!(
            (f("vz").offset, f("vz").datatype),
            (20, PointField::FLOAT32)
        );
        assert_eq!((f("id").offset, f("id").datatype), (28, PointField::UINT32));
        let at = |p: usize, off: usize| &c.data[p * 32 + off..p * 32 + off + 4];
        assert_eq!(at(0, 12), (-1.0f32).to_le_bytes());
        assert_eq!(at(0, 24), 0.002f32.to_le_bytes());
        assert_eq!(at(0, 28), 7u32.to_le_bytes());
        assert_eq!(at(1, 28), 0xDEAD_BEEFu32.to_le_bytes());
    }

    #[test]
    fn grains_cloud_is_not_dense_with_a_nan_position() {
        let g = [GrainPoint {
            z: f32::NAN,
            ..Default::default()
        }];
        assert!(!grains_cloud(Header::default(), &g).is_dense);
        assert!(grains_cloud(Header::default(), &[]).is_dense);
    }

    #[test]
    fn profile_points_are_the_pixels_with_a_return_at_x_and_their_height() {
        let heights = vec![1e-3, f32::NAN, -2e-5, f32::NAN, 4.5e-3];
        let scan = ProfileScan {
            header: Header {
                stamp: Time {
                    sec: 3,
                    nanosec: 20_000_000,
                },
                frame_id: "profiler".into(),
            },
            x_min: 1e-3,
            x_increment: 50e-6,
            intensities: ProfileScan::return_intensities(&heights),
            heights,
            ..Default::default()
        };
        let c = profile_points(&scan);
        assert_eq!(c.header, scan.header);
        assert_eq!(
            (c.height, c.width, c.point_step, c.row_step),
            (1, 3, 12, 36)
        );
        assert!(!c.is_bigendian && c.is_dense);
        let fields: Vec<(&str, u32, u8, u32)> = c
            .fields
            .iter()
            .map(|f| (f.name.as_str(), f.offset, f.datatype, f.count))
            .collect();
        assert_eq!(
            fields,
            [
                ("x", 0, PointField::FLOAT32, 1),
                ("y", 4, PointField::FLOAT32, 1),
                ("z", 8, PointField::FLOAT32, 1)
            ]
        );
        let f = |k: usize| f32::from_le_bytes(c.data[4 * k..4 * k + 4].try_into().unwrap());
        let points: Vec<[f32; 3]> = (0..3)
            .map(|i| [f(3 * i), f(3 * i + 1), f(3 * i + 2)])
            .collect();
        let x = |p: f64| (1e-3f32 as f64 + p * 50e-6f32 as f64) as f32;
        assert_eq!(
            points,
            [
                [x(0.0), 0.0, 1e-3],
                [x(2.0), 0.0, -2e-5],
                [x(4.0), 0.0, 4.5e-3]
            ]
        );
    }

    #[test]
    fn profile_points_of_a_scan_without_returns_is_empty_and_dense() {
        let scan = ProfileScan {
            heights: vec![f32::NAN; 4],
            ..Default::default()
        };
        let c = profile_points(&scan);
        assert_eq!((c.width, c.row_step, c.data.len()), (0, 0, 0));
        assert!(c.is_dense);
    }
}
