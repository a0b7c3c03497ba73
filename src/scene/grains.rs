//! Explicit grains: the `grains:` list that replaces the random pile in validation
//! scenes (two-grain collisions, a grain on the base, obstacles).
//!
//! The list is a heapflow extension of the parameter file: ROS 2 parameters cannot be
//! lists of maps, so `grains` is read from the file only and is not a ROS parameter.
//! Its fields have their own small table, [`grain_fields`], which drives parsing and
//! the generated docs just as [`super::descriptors`] does for the scalar keys.

use super::params::{ParamKind, ParamValue, Slot};

/// One explicit grain, in physical units. Positions are of the centre; z = 0 is the
/// disk surface. In 2D the plane is x-z: `y_mm`, `vy_mm_s`, `wx_rad_s` and
/// `wz_rad_s` must be 0.
#[derive(Debug, Clone, PartialEq)]
pub struct GrainSpec {
    /// mm
    pub x_mm: f64,
    /// mm
    pub y_mm: f64,
    /// mm, height above the disk surface
    pub z_mm: f64,
    /// mm/s
    pub vx_mm_s: f64,
    /// mm/s
    pub vy_mm_s: f64,
    /// mm/s
    pub vz_mm_s: f64,
    /// rad/s
    pub wx_rad_s: f64,
    /// rad/s; the only rotation a 2D disk has
    pub wy_rad_s: f64,
    /// rad/s
    pub wz_rad_s: f64,
    /// mm, in (0, 10 d] with d = grain.diameter_mm
    pub diameter_mm: f64,
    /// An immobile obstacle: it never moves, whatever the forces on it.
    pub fixed: bool,
}

impl GrainSpec {
    /// A grain at rest at (x, 0, z).
    pub fn at(x_mm: f64, z_mm: f64, diameter_mm: f64) -> Self {
        GrainSpec {
            x_mm,
            y_mm: 0.0,
            z_mm,
            vx_mm_s: 0.0,
            vy_mm_s: 0.0,
            vz_mm_s: 0.0,
            wx_rad_s: 0.0,
            wy_rad_s: 0.0,
            wz_rad_s: 0.0,
            diameter_mm,
            fixed: false,
        }
    }
}

/// One field of a `grains:` entry.
#[derive(Clone, Copy)]
pub struct GrainField {
    pub name: &'static str,
    pub kind: ParamKind,
    pub unit: &'static str,
    /// Must be given; the others default to 0 / false.
    pub required: bool,
    /// Must be 0 in 2D (out of the x-z plane).
    pub planar_zero: bool,
    pub description: &'static str,
    pub(crate) get: fn(&GrainSpec) -> ParamValue,
    pub(crate) set: fn(&mut GrainSpec, &ParamValue),
}

impl std::fmt::Debug for GrainField {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrainField")
            .field("name", &self.name)
            .field("kind", &self.kind)
            .field("unit", &self.unit)
            .field("required", &self.required)
            .field("planar_zero", &self.planar_zero)
            .finish()
    }
}

impl GrainField {
    pub fn get(&self, g: &GrainSpec) -> ParamValue {
        (self.get)(g)
    }
}

macro_rules! field {
    ($name:ident, $kind:ident, $unit:literal, $required:literal, $planar_zero:literal,
     $desc:literal) => {
        GrainField {
            name: stringify!($name),
            kind: ParamKind::$kind,
            unit: $unit,
            required: $required,
            planar_zero: $planar_zero,
            description: $desc,
            get: |g| Slot::get(&g.$name),
            set: |g, v| Slot::put(&mut g.$name, v),
        }
    };
}

static GRAIN_FIELDS: &[GrainField] = &[
    field!(x_mm, Double, "mm", true, false, "centre x"),
    field!(y_mm, Double, "mm", false, true, "centre y (0 in 2D)"),
    field!(
        z_mm,
        Double,
        "mm",
        true,
        false,
        "centre height above the disk surface"
    ),
    field!(vx_mm_s, Double, "mm/s", false, false, "velocity x"),
    field!(vy_mm_s, Double, "mm/s", false, true, "velocity y (0 in 2D)"),
    field!(vz_mm_s, Double, "mm/s", false, false, "velocity z"),
    field!(
        wx_rad_s,
        Double,
        "rad/s",
        false,
        true,
        "angular velocity about x (0 in 2D)"
    ),
    field!(
        wy_rad_s,
        Double,
        "rad/s",
        false,
        false,
        "angular velocity about y (the 2D spin)"
    ),
    field!(
        wz_rad_s,
        Double,
        "rad/s",
        false,
        true,
        "angular velocity about z (0 in 2D)"
    ),
    field!(
        diameter_mm,
        Double,
        "mm",
        true,
        false,
        "diameter, in (0, 10 d]"
    ),
    field!(fixed, Bool, "", false, false, "immobile obstacle"),
];

/// The fields of a `grains:` entry, in the order `to_yaml` writes them.
pub fn grain_fields() -> &'static [GrainField] {
    GRAIN_FIELDS
}
