//! The scene parameter table: one [`ParamDescriptor`] per scalar scene key.
//!
//! This table is the single source of truth for parsing, validation, defaults, the
//! generated documentation (`docs/scene.md`) and the ROS 2 parameter services: a
//! key's dotted name here is its ROS 2 parameter name (`vibration.amplitude_mm`),
//! exactly as ROS 2 flattens nested maps under `ros__parameters`.
//!
//! Each descriptor also carries private accessors into [`Scene`], so adding a key is
//! one table row plus one struct field; nothing else names keys by string.

use std::fmt;
use std::ops::Bound;

use super::{Model, Scene};

/// The ROS 2 parameter types the scene uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    Bool,
    Integer,
    Double,
    String,
}

impl ParamKind {
    /// The ROS 2 type name (`bool`, `integer`, `double`, `string`).
    pub fn name(self) -> &'static str {
        match self {
            ParamKind::Bool => "bool",
            ParamKind::Integer => "integer",
            ParamKind::Double => "double",
            ParamKind::String => "string",
        }
    }

    pub(crate) fn expected(self) -> &'static str {
        match self {
            ParamKind::Bool => "a bool (true or false)",
            ParamKind::Integer => "an integer",
            ParamKind::Double => "a double (an integer is also accepted)",
            ParamKind::String => "a string",
        }
    }
}

/// A parameter value, typed as ROS 2 types it.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    Bool(bool),
    Integer(i64),
    Double(f64),
    String(String),
}

impl ParamValue {
    pub fn kind(&self) -> ParamKind {
        match self {
            ParamValue::Bool(_) => ParamKind::Bool,
            ParamValue::Integer(_) => ParamKind::Integer,
            ParamValue::Double(_) => ParamKind::Double,
            ParamValue::String(_) => ParamKind::String,
        }
    }

    /// The value as a double; integers convert, as they do for double parameters.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            ParamValue::Integer(i) => Some(*i as f64),
            ParamValue::Double(x) => Some(*x),
            _ => None,
        }
    }

    pub fn as_i64(&self) -> Option<i64> {
        match self {
            ParamValue::Integer(i) => Some(*i),
            _ => None,
        }
    }

    pub fn as_bool(&self) -> Option<bool> {
        match self {
            ParamValue::Bool(b) => Some(*b),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            ParamValue::String(s) => Some(s),
            _ => None,
        }
    }

    /// Parses command-line text as a value of `kind` (`true`, `42`, `1e4`, any text).
    /// Range checks are left to [`Scene::set_param`].
    pub fn parse_as(kind: ParamKind, text: &str) -> Result<ParamValue, String> {
        let t = text.trim();
        let bad = || format!("expected {}, got `{text}`", kind.expected());
        match kind {
            ParamKind::Bool => match t {
                "true" | "True" | "TRUE" => Ok(ParamValue::Bool(true)),
                "false" | "False" | "FALSE" => Ok(ParamValue::Bool(false)),
                _ => Err(bad()),
            },
            ParamKind::Integer => t.parse().map(ParamValue::Integer).map_err(|_| bad()),
            ParamKind::Double => match t.parse::<i64>() {
                Ok(i) => Ok(ParamValue::Integer(i)),
                Err(_) => t.parse().map(ParamValue::Double).map_err(|_| bad()),
            },
            ParamKind::String => Ok(ParamValue::String(text.to_string())),
        }
    }

    /// "double 2.5", "string \"1e4\"": how error messages show a value of the wrong type.
    pub(crate) fn describe(&self) -> String {
        match self {
            ParamValue::Bool(b) => format!("bool {b}"),
            ParamValue::Integer(i) => format!("integer {i}"),
            ParamValue::Double(x) => format!("double {x:?}"),
            ParamValue::String(s) => format!("string {s:?}"),
        }
    }
}

impl fmt::Display for ParamValue {
    /// YAML / ROS 2 spelling; doubles always carry a `.` or an exponent so that ROS 2
    /// reads them back as doubles, and print the shortest text that round-trips.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamValue::Bool(b) => write!(f, "{b}"),
            ParamValue::Integer(i) => write!(f, "{i}"),
            ParamValue::Double(x) => write!(f, "{x:?}"),
            ParamValue::String(s) => write!(f, "{s}"),
        }
    }
}

impl From<bool> for ParamValue {
    fn from(b: bool) -> Self {
        ParamValue::Bool(b)
    }
}
impl From<i64> for ParamValue {
    fn from(i: i64) -> Self {
        ParamValue::Integer(i)
    }
}
impl From<f64> for ParamValue {
    fn from(x: f64) -> Self {
        ParamValue::Double(x)
    }
}
impl From<&str> for ParamValue {
    fn from(s: &str) -> Self {
        ParamValue::String(s.to_string())
    }
}
impl From<String> for ParamValue {
    fn from(s: String) -> Self {
        ParamValue::String(s)
    }
}

/// A parameter's default as the table states it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DefaultValue {
    Bool(bool),
    Integer(i64),
    Double(f64),
    String(&'static str),
    /// Resolved from other keys when not given; the text says how (for the docs).
    Derived(&'static str),
}

impl DefaultValue {
    /// The fixed default, or `None` for a derived one.
    pub fn value(&self) -> Option<ParamValue> {
        match *self {
            DefaultValue::Bool(b) => Some(ParamValue::Bool(b)),
            DefaultValue::Integer(i) => Some(ParamValue::Integer(i)),
            DefaultValue::Double(x) => Some(ParamValue::Double(x)),
            DefaultValue::String(s) => Some(ParamValue::String(s.to_string())),
            DefaultValue::Derived(_) => None,
        }
    }
}

impl fmt::Display for DefaultValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            DefaultValue::Bool(b) => write!(f, "{b}"),
            DefaultValue::Integer(i) => write!(f, "{i}"),
            DefaultValue::Double(x) => f.write_str(&fmt_num(x)),
            DefaultValue::String(s) => write!(f, "{s:?}"),
            DefaultValue::Derived(s) => f.write_str(s),
        }
    }
}

/// Accepted values of a numeric parameter, each end inclusive, exclusive or open.
/// Integer parameters use the same bounds (exact below 2^53).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamRange {
    pub min: Bound<f64>,
    pub max: Bound<f64>,
}

impl ParamRange {
    /// No bounds (bools, strings).
    pub const ANY: ParamRange = ParamRange {
        min: Bound::Unbounded,
        max: Bound::Unbounded,
    };

    /// `[a, b]`
    pub const fn closed(a: f64, b: f64) -> Self {
        ParamRange {
            min: Bound::Included(a),
            max: Bound::Included(b),
        }
    }

    /// `(a, b]`
    pub const fn open_closed(a: f64, b: f64) -> Self {
        ParamRange {
            min: Bound::Excluded(a),
            max: Bound::Included(b),
        }
    }

    /// `(a, b)`
    pub const fn open(a: f64, b: f64) -> Self {
        ParamRange {
            min: Bound::Excluded(a),
            max: Bound::Excluded(b),
        }
    }

    /// `[a, inf)`
    pub const fn at_least(a: f64) -> Self {
        ParamRange {
            min: Bound::Included(a),
            max: Bound::Unbounded,
        }
    }

    pub fn contains(&self, x: f64) -> bool {
        let lo = match self.min {
            Bound::Included(a) => x >= a,
            Bound::Excluded(a) => x > a,
            Bound::Unbounded => true,
        };
        let hi = match self.max {
            Bound::Included(b) => x <= b,
            Bound::Excluded(b) => x < b,
            Bound::Unbounded => true,
        };
        lo && hi
    }

    pub fn is_unbounded(&self) -> bool {
        matches!((self.min, self.max), (Bound::Unbounded, Bound::Unbounded))
    }
}

impl fmt::Display for ParamRange {
    /// Interval notation: `[100, 1e8]`, `(0, 1]`, `[0, inf)`, `any`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_unbounded() {
            return f.write_str("any");
        }
        match self.min {
            Bound::Included(a) => write!(f, "[{}", fmt_num(a))?,
            Bound::Excluded(a) => write!(f, "({}", fmt_num(a))?,
            Bound::Unbounded => f.write_str("(-inf")?,
        }
        match self.max {
            Bound::Included(b) => write!(f, ", {}]", fmt_num(b)),
            Bound::Excluded(b) => write!(f, ", {})", fmt_num(b)),
            Bound::Unbounded => f.write_str(", inf)"),
        }
    }
}

/// Numbers for people: `100`, `0.7071`, `1e8`, `1e-5` (shortest round-trip digits).
pub(crate) fn fmt_num(x: f64) -> String {
    if x == 0.0 {
        return "0".to_string();
    }
    if !x.is_finite() {
        return format!("{x}");
    }
    let a = x.abs();
    if (1e-3..1e6).contains(&a) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// One scalar scene key. Public fields describe it; private accessors tie it to its
/// [`Scene`] field.
#[derive(Clone, Copy)]
pub struct ParamDescriptor {
    /// Dotted name, the ROS 2 parameter name (`contact.k_n`).
    pub name: &'static str,
    pub kind: ParamKind,
    pub default: DefaultValue,
    /// Physical unit; empty for dimensionless keys. `d` is `grain.diameter_mm`,
    /// `m` the mass of a grain of diameter d, `g` gravity.
    pub unit: &'static str,
    pub range: ParamRange,
    /// The values a string parameter accepts; empty: any string (or one its own rule
    /// checks, as `fidelity`'s).
    pub allowed: &'static [&'static str],
    /// One line, for the docs and the ROS 2 parameter descriptor.
    pub description: &'static str,
    /// May change while the simulation runs; all others are fixed at start.
    pub live: bool,
    pub(crate) get: fn(&Scene) -> ParamValue,
    pub(crate) set: fn(&mut Scene, &ParamValue),
    /// False while the value is derived from other keys (so `to_yaml` leaves it out).
    pub(crate) explicit: fn(&Scene) -> bool,
}

impl fmt::Debug for ParamDescriptor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ParamDescriptor")
            .field("name", &self.name)
            .field("kind", &self.kind)
            .field("default", &self.default)
            .field("unit", &self.unit)
            .field("range", &self.range)
            .field("allowed", &self.allowed)
            .field("description", &self.description)
            .field("live", &self.live)
            .finish()
    }
}

impl ParamDescriptor {
    /// The section (`contact` for `contact.k_n`; empty for top-level keys).
    pub fn section(&self) -> &'static str {
        self.name.rsplit_once('.').map_or("", |(s, _)| s)
    }

    /// Checks a value against type, finiteness, range and the allowed values,
    /// converting an integer given for a double. The error text names the accepted
    /// range or values and the value.
    pub fn check(&self, value: &ParamValue) -> Result<ParamValue, String> {
        let v = check_value(self.kind, self.range, value)?;
        match v.as_str() {
            Some(s) if !self.allowed.is_empty() && !self.allowed.contains(&s) => Err(format!(
                "must be one of {}, got {s:?}",
                self.allowed.join(", ")
            )),
            _ => Ok(v),
        }
    }

    /// The value in `scene` (the effective one for derived defaults).
    pub fn get(&self, scene: &Scene) -> ParamValue {
        (self.get)(scene)
    }
}

pub(crate) fn check_value(
    kind: ParamKind,
    range: ParamRange,
    value: &ParamValue,
) -> Result<ParamValue, String> {
    let wrong = || format!("expected {}, got {}", kind.expected(), value.describe());
    match (kind, value) {
        (ParamKind::Bool, ParamValue::Bool(_)) | (ParamKind::String, ParamValue::String(_)) => {
            Ok(value.clone())
        }
        (ParamKind::Integer, ParamValue::Integer(i)) => {
            if range.contains(*i as f64) {
                Ok(value.clone())
            } else {
                Err(format!("must be in {range}, got {i}"))
            }
        }
        (ParamKind::Integer, ParamValue::Double(x)) if x.fract() == 0.0 => {
            Err(format!("{} (write it without a decimal point)", wrong()))
        }
        (ParamKind::Double, ParamValue::Integer(_) | ParamValue::Double(_)) => {
            let x = value.as_f64().unwrap_or(f64::NAN);
            if !x.is_finite() {
                Err(format!("must be a finite number, got {x}"))
            } else if !range.contains(x) {
                Err(format!("must be in {range}, got {}", fmt_num(x)))
            } else {
                Ok(ParamValue::Double(x))
            }
        }
        // YAML 1.2 reads `nan` and `inf` as strings; the user meant a number.
        (ParamKind::Double, ParamValue::String(s))
            if s.trim().parse::<f64>().is_ok_and(|x| !x.is_finite()) =>
        {
            Err(format!("must be a finite number, got {s}"))
        }
        _ => Err(wrong()),
    }
}

/// Field types a descriptor may point at.
pub(crate) trait Slot {
    fn get(&self) -> ParamValue;
    /// Stores an already checked value; values of another type are ignored because
    /// [`ParamDescriptor::check`] ran first.
    fn put(&mut self, v: &ParamValue);
}

impl Slot for f64 {
    fn get(&self) -> ParamValue {
        ParamValue::Double(*self)
    }
    fn put(&mut self, v: &ParamValue) {
        if let Some(x) = v.as_f64() {
            *self = x;
        }
    }
}

impl Slot for bool {
    fn get(&self) -> ParamValue {
        ParamValue::Bool(*self)
    }
    fn put(&mut self, v: &ParamValue) {
        if let Some(b) = v.as_bool() {
            *self = b;
        }
    }
}

impl Slot for String {
    fn get(&self) -> ParamValue {
        ParamValue::String(self.clone())
    }
    fn put(&mut self, v: &ParamValue) {
        if let Some(t) = v.as_str() {
            *self = t.to_string();
        }
    }
}

impl Slot for Model {
    fn get(&self) -> ParamValue {
        ParamValue::String(self.name().to_string())
    }
    fn put(&mut self, v: &ParamValue) {
        if let Some(m) = v.as_str().and_then(Model::parse) {
            *self = m;
        }
    }
}

macro_rules! int_slot {
    ($($t:ty),*) => {$(
        impl Slot for $t {
            fn get(&self) -> ParamValue {
                ParamValue::Integer(i64::try_from(*self).unwrap_or(i64::MAX))
            }
            fn put(&mut self, v: &ParamValue) {
                if let Some(i) = v.as_i64().and_then(|i| <$t>::try_from(i).ok()) {
                    *self = i;
                }
            }
        }
    )*};
}
int_slot!(u8, u64, usize);

/// A table row for a plain field: `param!("contact.k_n", Double(1e4), "m g/d",
/// ParamRange::closed(1e2, 1e8), false, "…", |s| s.contact.k_n)`.
macro_rules! param {
    ($name:literal, $kind:ident($default:expr), $unit:literal, $range:expr, $live:expr,
     $desc:literal, |$s:ident| $field:expr) => {
        ParamDescriptor {
            name: $name,
            kind: ParamKind::$kind,
            default: DefaultValue::$kind($default),
            unit: $unit,
            range: $range,
            allowed: &[],
            description: $desc,
            live: $live,
            get: |$s| Slot::get(&$field),
            set: |$s, v| Slot::put(&mut $field, v),
            explicit: |_| true,
        }
    };
}

/// A table row for a text field with a list of allowed values.
macro_rules! choice {
    ($name:literal, $default:literal, $allowed:expr, $desc:literal, |$s:ident| $field:expr) => {
        ParamDescriptor {
            name: $name,
            kind: ParamKind::String,
            default: DefaultValue::String($default),
            unit: "",
            range: ParamRange::ANY,
            allowed: $allowed,
            description: $desc,
            live: FIXED,
            get: |$s| Slot::get(&$field),
            set: |$s, v| Slot::put(&mut $field, v),
            explicit: |_| true,
        }
    };
}

const LIVE: bool = true;
const FIXED: bool = false;

/// Sections are contiguous and in the order `to_yaml` writes them.
// grain.size_ratio defaults to 0.7071, the value scene files write, rather than the
// exact 1/sqrt 2 (a 1e-5 relative difference no observable resolves), so that the
// shipped files equal the defaults.
#[allow(clippy::approx_constant)]
static DESCRIPTORS: &[ParamDescriptor] = &[
    param!(
        "dimension",
        Integer(2),
        "",
        ParamRange::closed(2.0, 3.0),
        FIXED,
        "2: disks in the x-z plane; 3: spheres",
        |s| s.dimension
    ),
    ParamDescriptor {
        name: "model",
        kind: ParamKind::String,
        default: DefaultValue::String("dem"),
        unit: "",
        range: ParamRange::ANY,
        allowed: &Model::NAMES,
        description: "dem: the DEM of grains; ndt: the continuum tier, the pile height evolved \
                      by the NDT law Eq. (1) (docs/continuum.md)",
        live: FIXED,
        get: |s| Slot::get(&s.model),
        set: |s, v| Slot::put(&mut s.model, v),
        explicit: |_| true,
    },
    param!(
        "fidelity",
        String("custom"),
        "",
        ParamRange::ANY,
        FIXED,
        "the speed/accuracy choice in one line: custom (the keys as written), fast (the NDT \
         tier), balanced (DEM, dt = t_col/10), paper (DEM, k_n = 1e4, dt = t_col/20), or a \
         target error such as \"10%\" (the cheapest measured setting within it; refused if \
         none is); sets model, contact.k_n and integrator.* from the table measured on \
         paper_2d.yaml (docs/tradeoff.md) and prints the error to expect",
        |s| s.fidelity
    ),
    param!(
        "seed",
        Integer(1),
        "",
        ParamRange::at_least(0.0),
        FIXED,
        "seed of the random pile fill and of the profiler noise",
        |s| s.seed
    ),
    param!(
        "duration_s",
        Double(5.0),
        "s",
        ParamRange::closed(0.0, 1e6),
        FIXED,
        "simulated time after the ramp (t = 0 is the end of the ramp)",
        |s| s.duration_s
    ),
    param!(
        "gravity_m_s2",
        Double(9.8),
        "m/s^2",
        ParamRange::open_closed(0.0, 1e3),
        FIXED,
        "gravity g, along -z; with d it sets the time unit sqrt(d/g)",
        |s| s.gravity_m_s2
    ),
    param!(
        "grain.diameter_mm",
        Double(0.5),
        "mm",
        ParamRange::open_closed(0.0, 100.0),
        FIXED,
        "largest grain diameter d, the length unit of the DEM",
        |s| s.grain.diameter_mm
    ),
    param!(
        "grain.size_ratio",
        Double(0.7071),
        "",
        ParamRange::open_closed(0.0, 1.0),
        FIXED,
        "smallest / largest diameter; pile diameters are uniform in [size_ratio d, d]",
        |s| s.grain.size_ratio
    ),
    param!(
        "grain.density_g_cm3",
        Double(3.9),
        "g/cm^3",
        ParamRange::open_closed(0.0, 100.0),
        FIXED,
        "grain material density; with d it fixes the mass unit m",
        |s| s.grain.density_g_cm3
    ),
    choice!(
        "grain.body_2d",
        "disk",
        &["disk", "sphere"],
        "2D only: disk (m proportional to d^2, I = m d^2/8) or sphere (a sphere moving in \
         the plane: m proportional to d^3, I = m d^2/10); the paper does not say which",
        |s| s.grain.body_2d
    ),
    param!(
        "contact.k_n",
        Double(1e4),
        "m g/d",
        ParamRange::closed(1e2, 1e8),
        FIXED,
        "normal spring constant k_n, Eq. (2)",
        |s| s.contact.k_n
    ),
    param!(
        "contact.kt_over_kn",
        Double(0.2857),
        "",
        ParamRange::closed(0.0, 1.0),
        FIXED,
        "tangential spring k_t / k_n, Eq. (5) (2/7 in the paper)",
        |s| s.contact.kt_over_kn
    ),
    param!(
        "contact.friction",
        Double(0.8),
        "",
        ParamRange::closed(0.0, 10.0),
        FIXED,
        "Coulomb friction coefficient mu_m, Eq. (7)",
        |s| s.contact.friction
    ),
    param!(
        "contact.restitution",
        Double(0.8),
        "",
        ParamRange::closed(0.01, 1.0),
        FIXED,
        "normal restitution e of two largest grains; sets the dashpot eta_n, Eq. (11)-(12)",
        |s| s.contact.restitution
    ),
    choice!(
        "contact.slip_rule",
        "rescale",
        &["rescale", "freeze"],
        "the tangential spring u while a contact slips, Eq. (6): rescale (u reset to the \
         Coulomb limit each step, as LAMMPS does) or freeze (u not integrated while k_t |u| \
         >= mu |f_n|, Eq. (6) read literally)",
        |s| s.contact.slip_rule
    ),
    choice!(
        "contact.coulomb_normal",
        "total",
        &["total", "elastic"],
        "the |f_n| of the Coulomb limit mu |f_n|, Eq. (7): total (spring and dashpot, \
         |k_n delta - eta_n v_n|) or elastic (k_n delta)",
        |s| s.contact.coulomb_normal
    ),
    param!(
        "contact.attraction",
        Bool(true),
        "",
        ParamRange::ANY,
        FIXED,
        "keep Eq. (4)'s f_n = k_n delta - eta_n v_n when the dashpot makes it negative (an \
         attraction at the end of a contact), or clamp f_n at 0 (false)",
        |s| s.contact.attraction
    ),
    param!(
        "integrator.dt_over_tcol",
        Double(0.05),
        "",
        ParamRange::open_closed(0.0, 0.5),
        FIXED,
        "time step over the shortest collision time t_col; above 0.05 needs allow_large_dt",
        |s| s.integrator.dt_over_tcol
    ),
    param!(
        "integrator.allow_large_dt",
        Bool(false),
        "",
        ParamRange::ANY,
        FIXED,
        "accept dt_over_tcol > 0.05 (the paper's dt < t_col/20), for speed studies",
        |s| s.integrator.allow_large_dt
    ),
    param!(
        "integrator.skin_d",
        Double(0.3),
        "d",
        ParamRange::open_closed(0.0, 2.0),
        FIXED,
        "Verlet neighbour-list skin",
        |s| s.integrator.skin_d
    ),
    param!(
        "base.enabled",
        Bool(true),
        "",
        ParamRange::ANY,
        FIXED,
        "vibrated base of fixed grains; defaults to false when `grains` is given",
        |s| s.base.enabled
    ),
    param!(
        "base.radius_mm",
        Double(40.0),
        "mm",
        ParamRange::open_closed(0.0, 1000.0),
        FIXED,
        "disk radius R; grains that leave r > R fall off and are removed",
        |s| s.base.radius_mm
    ),
    param!(
        "base.grain_diameter_d",
        Double(1.0),
        "d",
        ParamRange::closed(0.25, 2.0),
        FIXED,
        "diameter of the fixed base grains (the paper: d); their tops stay at z = 0",
        |s| s.base.grain_d
    ),
    param!(
        "base.spacing_d",
        Double(1.0),
        "d",
        ParamRange::closed(0.25, 4.0),
        FIXED,
        "centre spacing of the base grains on their row (2D) or square lattice (3D); at least base.grain_diameter_d, with gaps narrower than the smallest grain (the paper: no gaps, 1 d)",
        |s| s.base.spacing_d
    ),
    param!(
        "pile.fill_slope",
        Double(0.6),
        "",
        ParamRange::open_closed(0.0, 3.0),
        FIXED,
        "slope of the random fill triangle (2D) or cone (3D), steeper than repose",
        |s| s.pile.fill_slope
    ),
    ParamDescriptor {
        name: "pile.packing_fraction",
        kind: ParamKind::Double,
        default: DefaultValue::Derived("0.75 (2D), 0.55 (3D)"),
        unit: "",
        range: ParamRange::open(0.0, 0.9),
        allowed: &[],
        description: "area (2D) or volume (3D) fraction of the random fill",
        live: FIXED,
        get: |s| ParamValue::Double(s.packing_fraction()),
        set: |s, v| s.pile.packing_fraction = v.as_f64(),
        explicit: |s| s.pile.packing_fraction.is_some(),
    },
    ParamDescriptor {
        name: "pile.fill_radius_mm",
        kind: ParamKind::Double,
        default: DefaultValue::Derived("base.radius_mm"),
        unit: "mm",
        range: ParamRange::open_closed(0.0, 1000.0),
        allowed: &[],
        description: "radius of the fill; at most base.radius_mm when the base is enabled",
        live: FIXED,
        get: |s| ParamValue::Double(s.fill_radius_mm()),
        set: |s, v| s.pile.fill_radius_mm = v.as_f64(),
        explicit: |s| s.pile.fill_radius_mm.is_some(),
    },
    param!(
        "pile.settle_ke",
        Double(1e-5),
        "m g d",
        ParamRange::open_closed(0.0, 1.0),
        FIXED,
        "kinetic energy per grain below which the pile counts as settled",
        |s| s.pile.settle_ke
    ),
    param!(
        "pile.max_settle_s",
        Double(5.0),
        "s",
        ParamRange::open_closed(0.0, 1e4),
        FIXED,
        "settling that has not reached settle_ke by then is an error",
        |s| s.pile.max_settle_s
    ),
    param!(
        "pile.min_settle_s",
        Double(0.2),
        "s",
        ParamRange::closed(0.0, 1e4),
        FIXED,
        "settle at least this long, whatever the kinetic energy",
        |s| s.pile.min_settle_s
    ),
    param!(
        "vibration.amplitude_mm",
        Double(0.04),
        "mm",
        ParamRange::closed(0.0, 10.0),
        LIVE,
        "base amplitude A, z_b = A sin(2 pi f t)",
        |s| s.vibration.amplitude_mm
    ),
    param!(
        "vibration.frequency_hz",
        Double(200.0),
        "Hz",
        ParamRange::open_closed(0.0, 1e4),
        LIVE,
        "base frequency f",
        |s| s.vibration.frequency_hz
    ),
    param!(
        "vibration.ramp_s",
        Double(0.25),
        "s",
        ParamRange::closed(0.0, 100.0),
        FIXED,
        "time over which the amplitude ramps in before t = 0",
        |s| s.vibration.ramp_s
    ),
    param!(
        "profiler.pixels",
        Integer(800),
        "",
        ParamRange::closed(1.0, 1e5),
        FIXED,
        "pixels of the laser line, from r = 0 outwards",
        |s| s.profiler.pixels
    ),
    param!(
        "profiler.pitch_um",
        Double(50.0),
        "um",
        ParamRange::open_closed(0.0, 1e5),
        FIXED,
        "pixel pitch along x",
        |s| s.profiler.pitch_um
    ),
    param!(
        "profiler.rate_hz",
        Double(50.0),
        "Hz",
        ParamRange::open_closed(0.0, 1e4),
        FIXED,
        "scan rate of /profile",
        |s| s.profiler.rate_hz
    ),
    param!(
        "profiler.noise_um",
        Double(0.0),
        "um",
        ParamRange::closed(0.0, 1e4),
        LIVE,
        "rms Gaussian height noise added to each pixel",
        |s| s.profiler.noise_um
    ),
    param!(
        "profiler.dropout_prob",
        Double(0.0),
        "",
        ParamRange::closed(0.0, 1.0),
        LIVE,
        "probability that a pixel reads NaN (no return)",
        |s| s.profiler.dropout_prob
    ),
    param!(
        "profiler.z_min_mm",
        Double(-5.0),
        "mm",
        ParamRange::closed(-1e4, 1e4),
        FIXED,
        "lower end of the measuring range (z = 0 at the disk surface)",
        |s| s.profiler.z_min_mm
    ),
    param!(
        "profiler.z_max_mm",
        Double(100.0),
        "mm",
        ParamRange::closed(-1e4, 1e4),
        FIXED,
        "upper end of the measuring range, above z_min_mm",
        |s| s.profiler.z_max_mm
    ),
    param!(
        "profiler.points",
        Bool(false),
        "",
        ParamRange::ANY,
        FIXED,
        "also publish each scan as sensor_msgs/PointCloud2 on /profile/points (x along the \
         laser line and z the height, in m; y = 0; frame profiler; pixels without a return \
         left out), which RViz2 and Foxglove show without heapflow_msgs; recorded in the bag \
         when on",
        |s| s.profiler.points
    ),
    ParamDescriptor {
        name: "velocity_profile.enabled",
        kind: ParamKind::Bool,
        default: DefaultValue::Derived(
            "unset: model dem: made in recordings (sim --out, bench) and, in the ROS \
             node, only while /velocity_profile has a subscriber (the analysis node, a \
             recorder, ros2 topic echo), which saves their cost otherwise; model ndt: \
             never",
        ),
        unit: "",
        range: ParamRange::ANY,
        allowed: &[],
        description: "publish /velocity_profile: down-slope grain velocity against depth at r = \
                      (10, 20, 30 mm) x R / 40 mm, averaged over every step between profile \
                      frames (paper Sec. IV B); the DEM only",
        live: FIXED,
        get: |s| ParamValue::Bool(s.velocity_profile_enabled()),
        set: |s, v| s.velocity_profile.enabled = v.as_bool(),
        explicit: |s| s.velocity_profile.enabled.is_some(),
    },
    param!(
        "velocity_profile.half_width_d",
        Double(2.5),
        "d",
        ParamRange::open_closed(0.0, 20.0),
        FIXED,
        "half width in r of the column sampled at each position (2.5 d: the 5 d window of \
         Eq. 13); in 3D also the half width of the slab about the laser plane y = 0",
        |s| s.velocity_profile.half_width_d
    ),
    param!(
        "velocity_profile.bin_d",
        Double(0.5),
        "d",
        ParamRange::open_closed(0.0, 10.0),
        FIXED,
        "depth bin size of /velocity_profile",
        |s| s.velocity_profile.bin_d
    ),
    ParamDescriptor {
        name: "ndt.c",
        kind: ParamKind::Double,
        default: DefaultValue::Derived(
            "heapflow's DEM fit for the scene's grains if measured, else 0.068 (paper, 2D)",
        ),
        unit: "",
        range: ParamRange::open_closed(0.0, 10.0),
        allowed: &[],
        description: "conversion efficiency c of Eq. (1), model: ndt only",
        live: FIXED,
        get: |s| ParamValue::Double(s.ndt_c_mu().c),
        set: |s, v| s.ndt.c = v.as_f64(),
        explicit: |s| s.ndt.c.is_some(),
    },
    ParamDescriptor {
        name: "ndt.mu",
        kind: ParamKind::Double,
        default: DefaultValue::Derived(
            "heapflow's DEM fit for the scene's grains if measured, else 0.28 (paper, 2D)",
        ),
        unit: "",
        range: ParamRange::closed(0.01, 2.0),
        allowed: &[],
        description: "friction coefficient mu of Eq. (1) (the flux diverges as the slope \
                      approaches it), model: ndt only",
        live: FIXED,
        get: |s| ParamValue::Double(s.ndt_c_mu().mu),
        set: |s, v| s.ndt.mu = v.as_f64(),
        explicit: |s| s.ndt.mu.is_some(),
    },
    param!(
        "ndt.cell_um",
        Double(25.0),
        "um",
        ParamRange::closed(1.0, 1e4),
        FIXED,
        "finite-volume cell of the continuum tier (at least 8 cells over base.radius_mm)",
        |s| s.ndt.cell_um
    ),
    param!(
        "ndt.max_dt_s",
        Double(1e-3),
        "s",
        ParamRange::open_closed(0.0, 1.0),
        FIXED,
        "longest implicit step of the continuum tier (steps also end at every output)",
        |s| s.ndt.max_dt_s
    ),
    param!(
        "ndt.roughness_um",
        Double(0.0),
        "um",
        ParamRange::closed(0.0, 1e4),
        FIXED,
        "rms of a synthetic grain-scale texture (bumps d apart) carried by the flow on the \
         continuum's /profile, for the surface velocity estimator; 0 = smooth",
        |s| s.ndt.roughness_um
    ),
    param!(
        "grains_topic_rate_hz",
        Double(0.0),
        "Hz",
        ParamRange::closed(0.0, 1e4),
        LIVE,
        "rate of /grains (PointCloud2 of all grains); 0 = off",
        |s| s.grains_topic_rate_hz
    ),
    param!(
        "vibration_rate_hz",
        Double(1000.0),
        "Hz",
        ParamRange::open_closed(0.0, 1e5),
        LIVE,
        "rate of /vibration (well above the drive frequency, so the base motion is resolved)",
        |s| s.vibration_rate_hz
    ),
    param!(
        "clock_rate_hz",
        Double(100.0),
        "Hz",
        ParamRange::open_closed(0.0, 1e5),
        LIVE,
        "rate of /clock",
        |s| s.clock_rate_hz
    ),
];

/// The scene parameter table, in file order.
pub fn descriptors() -> &'static [ParamDescriptor] {
    DESCRIPTORS
}

/// The descriptor of a dotted name.
pub fn descriptor(name: &str) -> Option<&'static ParamDescriptor> {
    DESCRIPTORS.iter().find(|d| d.name == name)
}
