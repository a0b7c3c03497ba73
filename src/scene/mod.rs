//! Scenes: what to simulate, read from YAML files in ROS 2 parameter-file form, in the
//! paper's physical units (mm, s, Hz; `k_n` in m g/d).
//!
//! A scene file is
//!
//! ```yaml
//! heapflow_sim:
//!   ros__parameters:
//!     dimension: 2
//!     contact: {k_n: 1.0e4, friction: 0.8}
//! ```
//!
//! Nested keys are ROS 2 parameters with dotted names (`contact.k_n`). One table,
//! [`descriptors`], defines every key's type, default, unit, range, description and
//! whether it may change while running; parsing, [`Scene::set_param`], the defaults of
//! [`Scene::default`], [`markdown_table`] (docs/scene.md) and the ROS 2 parameter
//! services all read it. The explicit `grains:` list has its own field table,
//! [`grain_fields`].
//!
//! A [`Scene`] is always valid: every constructor and setter validates, and
//! [`Scene::validate`] re-checks one built by hand. The DEM core converts it to its
//! dimensionless units (d = m = g = 1) and checks what needs the collision time (the
//! `dt < t_col/20` rule); this module checks everything else.

pub(crate) mod fidelity;
mod grains;
mod identity;
pub mod ndt_defaults;
mod params;
mod yaml;

use std::fmt;
use std::path::Path;

pub use grains::{GrainField, GrainSpec, grain_fields};
pub use params::{
    DefaultValue, ParamDescriptor, ParamKind, ParamRange, ParamValue, descriptor, descriptors,
};
pub use yaml::{MAX_DEPTH, MAX_FILE_BYTES, node_params, read_document};

use params::fmt_num;

/// The node name scene files use, and the section picked from multi-node files.
pub const DEFAULT_NODE_NAME: &str = "heapflow_sim";

/// Grain material and size distribution.
#[derive(Debug, Clone, PartialEq)]
pub struct GrainCfg {
    /// Largest grain diameter d, mm: the DEM length unit.
    pub diameter_mm: f64,
    /// Smallest / largest diameter, in (0, 1]; pile diameters are uniform in
    /// [size_ratio d, d].
    pub size_ratio: f64,
    /// Material density, g/cm^3.
    pub density_g_cm3: f64,
    /// 2D grains' body: "disk" or "sphere" (mass and moment of inertia).
    pub body_2d: String,
}

/// Contact law, paper Eq. (2)-(12).
#[derive(Debug, Clone, PartialEq)]
pub struct ContactCfg {
    /// Normal spring constant, in m g/d (m: mass of a grain of diameter d).
    pub k_n: f64,
    /// k_t / k_n, dimensionless.
    pub kt_over_kn: f64,
    /// Coulomb friction mu_m, dimensionless.
    pub friction: f64,
    /// Normal restitution e of two largest grains, dimensionless.
    pub restitution: f64,
    /// The slip rule of Eq. (6): "rescale" or "freeze".
    pub slip_rule: String,
    /// The |f_n| of the Coulomb limit: "total" or "elastic".
    pub coulomb_normal: String,
    /// Keep Eq. (4)'s attraction at the end of a contact (else f_n >= 0).
    pub attraction: bool,
}

/// Time stepping.
#[derive(Debug, Clone, PartialEq)]
pub struct IntegratorCfg {
    /// dt / t_col (shortest collision time in the scene), in (0, 0.5].
    pub dt_over_tcol: f64,
    /// Accept dt_over_tcol > 0.05; the DEM core refuses it otherwise.
    pub allow_large_dt: bool,
    /// Verlet-list skin, in units of d.
    pub skin_d: f64,
}

/// The vibrated base (a row or disk of fixed grains of diameter d).
#[derive(Debug, Clone, PartialEq)]
pub struct BaseCfg {
    /// Whether there is a base; grains off it fall into the catch container.
    pub enabled: bool,
    /// Disk radius R, mm.
    pub radius_mm: f64,
    /// Diameter of the base grains, in d (the paper's: 1).
    pub grain_d: f64,
    /// Centre-to-centre spacing of the base grains on their row (2D) or square
    /// lattice (3D), in d (the paper's "without gaps": equal to `grain_d`).
    pub spacing_d: f64,
}

/// The random fill that settles into the initial pile.
#[derive(Debug, Clone, PartialEq)]
pub struct PileCfg {
    /// Slope of the fill triangle (2D) or cone (3D), dimensionless (rise over run).
    pub fill_slope: f64,
    /// Packing fraction of the fill; `None`: 0.75 in 2D, 0.55 in 3D. Read it through
    /// [`Scene::packing_fraction`].
    pub packing_fraction: Option<f64>,
    /// Fill radius, mm; `None`: base.radius_mm. Read it through
    /// [`Scene::fill_radius_mm`].
    pub fill_radius_mm: Option<f64>,
    /// Kinetic energy per grain below which the pile counts as settled, m g d.
    pub settle_ke: f64,
    /// Settling time after which an unsettled pile is an error, s.
    pub max_settle_s: f64,
    /// Shortest settling time, s.
    pub min_settle_s: f64,
}

/// Base motion z_b(t) = ramp(t) A sin(2 pi f t).
#[derive(Debug, Clone, PartialEq)]
pub struct VibrationCfg {
    /// Amplitude A, mm.
    pub amplitude_mm: f64,
    /// Frequency f, Hz.
    pub frequency_hz: f64,
    /// Ramp-in time T_a before t = 0, s.
    pub ramp_s: f64,
}

/// The simulated laser line profiler.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfilerCfg {
    /// Number of pixels, from r = 0 outwards.
    pub pixels: usize,
    /// Pixel pitch, um.
    pub pitch_um: f64,
    /// Scan rate, Hz.
    pub rate_hz: f64,
    /// Rms height noise, um.
    pub noise_um: f64,
    /// Probability that a pixel reads NaN.
    pub dropout_prob: f64,
    /// Measuring range, mm, z = 0 at the disk surface; z_min_mm < z_max_mm.
    pub z_min_mm: f64,
    /// Measuring range upper end, mm.
    pub z_max_mm: f64,
    /// Also publish each scan as sensor_msgs/PointCloud2 on `/profile/points`.
    pub points: bool,
}

/// The time-averaged internal velocity profiles (`/velocity_profile`, paper Sec. IV B).
#[derive(Debug, Clone, PartialEq)]
pub struct VelocityProfileCfg {
    /// Whether the simulation accumulates and publishes them; `None`: for the DEM, in a
    /// recording (`heapflow sim --out`, the bench) always and in the ROS node while
    /// something subscribes to `/velocity_profile`; never for the continuum tier. Read
    /// it through [`Scene::velocity_profile_enabled`] (false: never made).
    pub enabled: Option<bool>,
    /// Half width of the sampled column in r (and, in 3D, of the slab about the laser
    /// plane), in units of d.
    pub half_width_d: f64,
    /// Depth bin size, in units of d.
    pub bin_d: f64,
}

/// Which simulation runs the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    /// The DEM of grains (`model: dem`).
    Dem,
    /// The continuum tier: the pile height evolved by the NDT law (`model: ndt`,
    /// [`crate::tier::ndt`]).
    Ndt,
}

impl Model {
    /// The accepted `model` values, in the order of [`Model::ALL`].
    pub const NAMES: [&'static str; 2] = ["dem", "ndt"];
    /// Every model.
    pub const ALL: [Model; 2] = [Model::Dem, Model::Ndt];

    /// The model a `model` value names (`dem`, `ndt`).
    pub fn parse(text: &str) -> Option<Model> {
        Self::ALL.into_iter().find(|m| m.name() == text)
    }

    /// The `model` value that names it.
    pub fn name(self) -> &'static str {
        match self {
            Model::Dem => "dem",
            Model::Ndt => "ndt",
        }
    }
}

impl fmt::Display for Model {
    /// The `model` value: `dem`, `ndt`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The continuum tier's parameters (`ndt.*`, used only with `model: ndt`).
#[derive(Debug, Clone, PartialEq)]
pub struct NdtCfg {
    /// Conversion efficiency c of Eq. (1), dimensionless; `None`: the default of
    /// [`crate::scene::ndt_defaults::choose_c_mu`]. Read it through [`Scene::ndt_c_mu`].
    pub c: Option<f64>,
    /// Friction coefficient mu of Eq. (1), dimensionless; `None`: as for `c`.
    pub mu: Option<f64>,
    /// Finite-volume cell, um.
    pub cell_um: f64,
    /// Longest implicit step, s.
    pub max_dt_s: f64,
    /// Rms of the synthetic surface texture on /profile, um; 0 = smooth.
    pub roughness_um: f64,
}

/// A validated scene, physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The top-level key of the file, normally "heapflow_sim".
    pub node_name: String,
    /// 2 (disks, x-z plane) or 3 (spheres).
    pub dimension: u8,
    /// Which simulation runs it (`model: dem` or `ndt`).
    pub model: Model,
    /// `custom`, a preset or a target error (`fidelity.rs`); expanded into the keys it
    /// sets when the scene is read.
    pub fidelity: String,
    /// What `fidelity` chose, with the error to expect (set when it was expanded).
    pub fidelity_note: Option<String>,
    pub seed: u64,
    /// Simulated time after the ramp, s.
    pub duration_s: f64,
    /// Gravity, m/s^2, along -z.
    pub gravity_m_s2: f64,
    pub grain: GrainCfg,
    pub contact: ContactCfg,
    pub integrator: IntegratorCfg,
    pub base: BaseCfg,
    pub pile: PileCfg,
    pub vibration: VibrationCfg,
    pub profiler: ProfilerCfg,
    pub velocity_profile: VelocityProfileCfg,
    pub ndt: NdtCfg,
    /// /grains rate, Hz; 0 = off.
    pub grains_topic_rate_hz: f64,
    /// /vibration rate, Hz.
    pub vibration_rate_hz: f64,
    /// /clock rate, Hz.
    pub clock_rate_hz: f64,
    /// Explicit grains instead of a pile (validation scenes).
    pub grains: Option<Vec<GrainSpec>>,
}

/// A scene that failed to load or validate.
///
/// Displays as `<origin>: scene key `contact.k_n`: must be in [100, 1e8], got -5`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneError {
    /// The full dotted key (`contact.k_n`, `grains[3].vy_mm_s`), when one is to blame.
    pub key: Option<String>,
    pub message: String,
    /// Where the scene came from: a file name, `set_param`, ...
    pub origin: String,
}

impl SceneError {
    pub(crate) fn new(origin: &str, key: Option<&str>, message: impl Into<String>) -> Self {
        SceneError {
            key: key.map(str::to_string),
            message: message.into(),
            origin: origin.to_string(),
        }
    }

    pub(crate) fn at(origin: &str, key: &str, message: impl Into<String>) -> Self {
        Self::new(origin, Some(key), message)
    }
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.key {
            Some(k) => write!(f, "{}: scene key `{}`: {}", self.origin, k, self.message),
            None => write!(f, "{}: {}", self.origin, self.message),
        }
    }
}

impl std::error::Error for SceneError {}

/// Origin of errors from [`Scene::set_param`]; callers may overwrite it (`--duration`).
pub const SET_PARAM_ORIGIN: &str = "set_param";

impl Default for Scene {
    /// The paper's default 2D scene (R = 40 mm pile, A = 0.04 mm, f = 200 Hz), built
    /// from the table's defaults.
    fn default() -> Self {
        let mut s = Scene::blank();
        for d in descriptors() {
            if let Some(v) = d.default.value() {
                (d.set)(&mut s, &v);
            }
        }
        s
    }
}

macro_rules! default_from_scene {
    ($($t:ident . $f:ident),*) => {$(
        impl Default for $t {
            /// The table defaults.
            fn default() -> Self {
                Scene::default().$f
            }
        }
    )*};
}
default_from_scene!(
    GrainCfg.grain,
    ContactCfg.contact,
    IntegratorCfg.integrator,
    BaseCfg.base,
    PileCfg.pile,
    VibrationCfg.vibration,
    ProfilerCfg.profiler,
    VelocityProfileCfg.velocity_profile,
    NdtCfg.ndt
);

impl Scene {
    /// Zeros everywhere: only a canvas for the table's defaults, never valid itself.
    fn blank() -> Self {
        Scene {
            node_name: DEFAULT_NODE_NAME.to_string(),
            dimension: 0,
            model: Model::Dem,
            fidelity: String::new(),
            fidelity_note: None,
            seed: 0,
            duration_s: 0.0,
            gravity_m_s2: 0.0,
            grain: GrainCfg {
                diameter_mm: 0.0,
                size_ratio: 0.0,
                density_g_cm3: 0.0,
                body_2d: String::new(),
            },
            contact: ContactCfg {
                k_n: 0.0,
                kt_over_kn: 0.0,
                friction: 0.0,
                restitution: 0.0,
                slip_rule: String::new(),
                coulomb_normal: String::new(),
                attraction: true,
            },
            integrator: IntegratorCfg {
                dt_over_tcol: 0.0,
                allow_large_dt: false,
                skin_d: 0.0,
            },
            base: BaseCfg {
                enabled: false,
                radius_mm: 0.0,
                grain_d: 0.0,
                spacing_d: 0.0,
            },
            pile: PileCfg {
                fill_slope: 0.0,
                packing_fraction: None,
                fill_radius_mm: None,
                settle_ke: 0.0,
                max_settle_s: 0.0,
                min_settle_s: 0.0,
            },
            vibration: VibrationCfg {
                amplitude_mm: 0.0,
                frequency_hz: 0.0,
                ramp_s: 0.0,
            },
            profiler: ProfilerCfg {
                pixels: 0,
                pitch_um: 0.0,
                rate_hz: 0.0,
                noise_um: 0.0,
                dropout_prob: 0.0,
                z_min_mm: 0.0,
                z_max_mm: 0.0,
                points: false,
            },
            velocity_profile: VelocityProfileCfg {
                enabled: None,
                half_width_d: 0.0,
                bin_d: 0.0,
            },
            ndt: NdtCfg {
                c: None,
                mu: None,
                cell_um: 0.0,
                max_dt_s: 0.0,
                roughness_um: 0.0,
            },
            grains_topic_rate_hz: 0.0,
            vibration_rate_hz: 0.0,
            clock_rate_hz: 0.0,
            grains: None,
        }
    }

    /// Reads the only node section of a scene file, or the `heapflow_sim` section of a
    /// file with several nodes. `origin` (the file name) prefixes error messages.
    pub fn from_yaml_str(text: &str, origin: &str) -> Result<Scene, SceneError> {
        yaml::parse(text, origin, None)
    }

    /// Reads the section of node `node_name` from a file that may hold several nodes'
    /// sections (a launch file's parameters). A leading `/` on the file's key is
    /// accepted, as ROS 2 does.
    pub fn from_yaml_section(
        text: &str,
        origin: &str,
        node_name: &str,
    ) -> Result<Scene, SceneError> {
        yaml::parse(text, origin, Some(node_name))
    }

    /// [`Scene::from_yaml_str`] on a parameter file already read as YAML (a launch
    /// file, read once for all its nodes).
    pub fn from_yaml_value(doc: serde_yaml_ng::Value, origin: &str) -> Result<Scene, SceneError> {
        yaml::parse_value(doc, origin, None)
    }

    /// Reads a scene file; errors carry the path as origin.
    pub fn from_file(path: &Path) -> Result<Scene, SceneError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| SceneError::new(&origin, None, format!("cannot read the file: {e}")))?;
        Self::from_yaml_str(&text, &origin)
    }

    /// The scene in ROS 2 parameter-file form; [`Scene::from_yaml_str`] reads it back
    /// to an equal scene. Derived defaults that were never set stay out, so they keep
    /// following the keys they derive from.
    pub fn to_yaml(&self) -> String {
        yaml::emit(self)
    }

    /// Sets one parameter by dotted name, with the validation a file gets (type,
    /// range, cross-checks); on error the scene is unchanged. Fixed parameters are
    /// accepted too: this is for command-line overrides before the start. Errors have
    /// origin [`SET_PARAM_ORIGIN`].
    pub fn set_param(&mut self, dotted: &str, value: ParamValue) -> Result<(), SceneError> {
        let d = lookup(dotted, SET_PARAM_ORIGIN)?;
        let v = d
            .check(&value)
            .map_err(|m| SceneError::at(SET_PARAM_ORIGIN, d.name, m))?;
        let mut next = self.clone();
        (d.set)(&mut next, &v);
        if d.name == "fidelity" {
            // Set on its own, the preset sets its keys (nothing was written to contradict).
            next.fidelity_note =
                fidelity::apply(&mut next, SET_PARAM_ORIGIN, &|_| false)?.map(|c| c.note);
        }
        next.check(SET_PARAM_ORIGIN)?;
        *self = next;
        Ok(())
    }

    /// [`Scene::set_param`] for a running simulation: refuses parameters that are
    /// fixed at start, saying so.
    pub fn set_param_live(&mut self, dotted: &str, value: ParamValue) -> Result<(), SceneError> {
        let d = lookup(dotted, SET_PARAM_ORIGIN)?;
        if !d.live {
            let live: Vec<&str> = descriptors()
                .iter()
                .filter(|d| d.live)
                .map(|d| d.name)
                .collect();
            return Err(SceneError::at(
                SET_PARAM_ORIGIN,
                d.name,
                format!(
                    "is fixed at start and cannot change while running (restart with the new \
                     value); live parameters: {}",
                    live.join(", ")
                ),
            ));
        }
        self.set_param(dotted, value)
    }

    /// [`Scene::set_param`] from command-line text (`1e4`, `true`), parsed as the
    /// parameter's type.
    pub fn set_param_str(&mut self, dotted: &str, text: &str) -> Result<(), SceneError> {
        let d = lookup(dotted, SET_PARAM_ORIGIN)?;
        let v = ParamValue::parse_as(d.kind, text)
            .map_err(|m| SceneError::at(SET_PARAM_ORIGIN, d.name, m))?;
        self.set_param(dotted, v)
    }

    /// Current values of all parameters, dotted names, table order; derived defaults
    /// show their effective value.
    pub fn params(&self) -> Vec<(String, ParamValue)> {
        descriptors()
            .iter()
            .map(|d| (d.name.to_string(), (d.get)(self)))
            .collect()
    }

    /// One parameter's current value.
    pub fn param(&self, dotted: &str) -> Option<ParamValue> {
        descriptor(dotted).map(|d| (d.get)(self))
    }

    /// Packing fraction of the fill: the given one, else 0.75 (2D) / 0.55 (3D).
    pub fn packing_fraction(&self) -> f64 {
        self.pile
            .packing_fraction
            .unwrap_or(if self.dimension == 3 { 0.55 } else { 0.75 })
    }

    /// Fill radius, mm: the given one, else base.radius_mm.
    pub fn fill_radius_mm(&self) -> f64 {
        self.pile.fill_radius_mm.unwrap_or(self.base.radius_mm)
    }

    /// The model that runs the scene: the `model` field.
    pub fn model(&self) -> Model {
        self.model
    }

    /// Whether /velocity_profile can be made at all: the given value, else true for the
    /// DEM and false for the continuum tier (which has no grains to profile). Unset, the
    /// ROS node makes them only while they have a subscriber.
    pub fn velocity_profile_enabled(&self) -> bool {
        self.velocity_profile
            .enabled
            .unwrap_or(self.model() == Model::Dem)
    }

    /// Re-checks every value and cross-check; for scenes built or edited in code.
    /// The contact law's readings of the paper's open details (the `contact.slip_rule`,
    /// `contact.coulomb_normal` and `contact.attraction` keys).
    pub fn law_variant(&self) -> crate::dem::contact::LawVariant {
        use crate::dem::contact::{CoulombNormal, LawVariant, SlipRule};
        let c = &self.contact;
        LawVariant {
            slip: if c.slip_rule == "freeze" {
                SlipRule::Freeze
            } else {
                SlipRule::Rescale
            },
            coulomb: if c.coulomb_normal == "elastic" {
                CoulombNormal::Elastic
            } else {
                CoulombNormal::Total
            },
            no_attraction: !c.attraction,
        }
    }

    /// The grains' body (mass and moment of inertia from the diameter) of a
    /// `D`-dimensional run of this scene.
    pub fn body<D: crate::dem::dim::Dim>(&self) -> crate::dem::grains::Body {
        use crate::dem::grains::Body;
        if D::D == 2 && self.grain.body_2d == "sphere" {
            Body::SPHERE
        } else {
            Body::of::<D>()
        }
    }

    pub fn validate(&self) -> Result<(), SceneError> {
        self.check("scene")
    }

    pub(crate) fn check(&self, origin: &str) -> Result<(), SceneError> {
        if !valid_node_name(&self.node_name) {
            return Err(SceneError::new(
                origin,
                None,
                format!(
                    "node name {:?} is not a ROS 2 node name (letters, digits, `_`, `/`)",
                    self.node_name
                ),
            ));
        }
        for d in descriptors() {
            d.check(&(d.get)(self))
                .map_err(|m| SceneError::at(origin, d.name, m))?;
        }
        fidelity::resolve(&self.fidelity).map_err(|m| SceneError::at(origin, "fidelity", m))?;
        if self.model == Model::Ndt {
            self.check_ndt(origin)?;
        }
        if self.dimension == 3 && self.grain.body_2d != "disk" {
            return Err(SceneError::at(
                origin,
                "grain.body_2d",
                format!(
                    "applies to 2D scenes only (3D grains are spheres), got {:?} with dimension 3",
                    self.grain.body_2d
                ),
            ));
        }
        let p = &self.profiler;
        if p.z_min_mm >= p.z_max_mm {
            return Err(SceneError::at(
                origin,
                "profiler.z_min_mm",
                format!(
                    "must be below profiler.z_max_mm ({}), got {}",
                    fmt_num(p.z_max_mm),
                    fmt_num(p.z_min_mm)
                ),
            ));
        }
        if self.base.spacing_d < self.base.grain_d {
            return Err(SceneError::at(
                origin,
                "base.spacing_d",
                format!(
                    "must be at least base.grain_diameter_d ({} d): base grains do \
                     not overlap, got {} d",
                    fmt_num(self.base.grain_d),
                    fmt_num(self.base.spacing_d)
                ),
            ));
        }
        // The widest opening between base grains: between two on the row (2D), across
        // the diagonal of a lattice square (3D).
        let lattice = if self.dimension == 3 {
            2f64.sqrt()
        } else {
            1.0
        };
        let gap = lattice * self.base.spacing_d - self.base.grain_d;
        if gap >= self.grain.size_ratio {
            return Err(SceneError::at(
                origin,
                "base.spacing_d",
                format!(
                    "leaves openings of {} d between base grains, through which the \
                     smallest grains (grain.size_ratio = {} d) fall",
                    fmt_num((gap * 1e4).round() / 1e4),
                    fmt_num(self.grain.size_ratio)
                ),
            ));
        }
        match &self.grains {
            // The pile keys only matter when there is a pile to build.
            None => {
                if self.pile.min_settle_s > self.pile.max_settle_s {
                    return Err(SceneError::at(
                        origin,
                        "pile.min_settle_s",
                        format!(
                            "must not exceed pile.max_settle_s ({}), got {}",
                            fmt_num(self.pile.max_settle_s),
                            fmt_num(self.pile.min_settle_s)
                        ),
                    ));
                }
                if self.base.enabled && self.fill_radius_mm() > self.base.radius_mm {
                    return Err(SceneError::at(
                        origin,
                        "pile.fill_radius_mm",
                        format!(
                            "must not exceed base.radius_mm ({}) when the base is enabled, got {}",
                            fmt_num(self.base.radius_mm),
                            fmt_num(self.fill_radius_mm())
                        ),
                    ));
                }
            }
            Some(list) => self.check_grains(list, origin)?,
        }
        Ok(())
    }

    /// What the continuum tier cannot do, refused by key rather than ignored.
    fn check_ndt(&self, origin: &str) -> Result<(), SceneError> {
        const NO_GRAINS: &str = "model: ndt evolves the pile height, it has no grains";
        if self.grains.is_some() {
            return Err(SceneError::at(
                origin,
                "grains",
                format!("{NO_GRAINS}; explicit grains need model: dem"),
            ));
        }
        if self.grains_topic_rate_hz > 0.0 {
            return Err(SceneError::at(
                origin,
                "grains_topic_rate_hz",
                format!(
                    "{NO_GRAINS} to publish on /grains; set it to 0 or use model: dem (got {})",
                    fmt_num(self.grains_topic_rate_hz)
                ),
            ));
        }
        if self.velocity_profile.enabled == Some(true) {
            return Err(SceneError::at(
                origin,
                "velocity_profile.enabled",
                format!(
                    "{NO_GRAINS} and no depth profile of velocity; leave it out (false with \
                     model: ndt) or use model: dem"
                ),
            ));
        }
        if !self.base.enabled {
            return Err(SceneError::at(
                origin,
                "base.enabled",
                "model: ndt needs the disk: the pile flows on it and leaves over its edge",
            ));
        }
        let cells = self.base.radius_mm * 1e3 / self.ndt.cell_um;
        if !(8.0..=1e6).contains(&cells) {
            return Err(SceneError::at(
                origin,
                "ndt.cell_um",
                format!(
                    "gives {cells:.1} cells over base.radius_mm = {} mm; the tier needs 8 to 1e6",
                    fmt_num(self.base.radius_mm)
                ),
            ));
        }
        Ok(())
    }

    fn check_grains(&self, list: &[GrainSpec], origin: &str) -> Result<(), SceneError> {
        if list.is_empty() {
            return Err(SceneError::at(
                origin,
                "grains",
                "the list is empty; give at least one grain, or leave `grains` out to build a pile",
            ));
        }
        let d = self.grain.diameter_mm;
        for (i, g) in list.iter().enumerate() {
            for f in grain_fields() {
                let key = || format!("grains[{i}].{}", f.name);
                if let ParamValue::Double(x) = (f.get)(g) {
                    if !x.is_finite() {
                        return Err(SceneError::at(
                            origin,
                            &key(),
                            format!("must be a finite number, got {x}"),
                        ));
                    }
                    if self.dimension == 2 && f.planar_zero && x != 0.0 {
                        return Err(SceneError::at(
                            origin,
                            &key(),
                            format!(
                                "must be 0 in 2D (grains move in the x-z plane; of the \
                                 rotations only wy_rad_s may be non-zero), got {}",
                                fmt_num(x)
                            ),
                        ));
                    }
                }
            }
            if !(g.diameter_mm > 0.0 && g.diameter_mm <= 10.0 * d) {
                return Err(SceneError::at(
                    origin,
                    &format!("grains[{i}].diameter_mm"),
                    format!(
                        "must be in (0, {}] (10 d, d = grain.diameter_mm), got {}",
                        fmt_num(10.0 * d),
                        fmt_num(g.diameter_mm)
                    ),
                ));
            }
        }
        Ok(())
    }
}

fn valid_node_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
}

/// The descriptor of `dotted`, or an unknown-key error with a suggestion.
pub(crate) fn lookup(dotted: &str, origin: &str) -> Result<&'static ParamDescriptor, SceneError> {
    if dotted == "grains" {
        return Err(SceneError::at(
            origin,
            "grains",
            "is a list read from the scene file, not a parameter",
        ));
    }
    descriptor(dotted).ok_or_else(|| SceneError::at(origin, dotted, unknown_key_message(dotted)))
}

/// "unknown key; did you mean `contact.friction`?", or the section's keys when
/// nothing is close.
pub(crate) fn unknown_key_message(dotted: &str) -> String {
    let names: Vec<&str> = descriptors()
        .iter()
        .map(|d| d.name)
        .chain(["grains"])
        .collect();
    if let Some(best) = closest(dotted, &names) {
        return format!("unknown key; did you mean `{best}`?");
    }
    let section = dotted.rsplit_once('.').map_or("", |(s, _)| s);
    let in_section: Vec<&str> = descriptors()
        .iter()
        .filter(|d| !section.is_empty() && d.section() == section)
        .map(|d| &d.name[section.len() + 1..])
        .collect();
    if in_section.is_empty() {
        "unknown key (docs/scene.md lists the keys)".to_string()
    } else {
        format!(
            "unknown key; the keys of `{section}` are {}",
            in_section.join(", ")
        )
    }
}

/// The candidate closest to `name` by edit distance on the whole dotted name or on its
/// last segment (so `friction` at the top level finds `contact.friction`), or one
/// whose last segment starts with `name`'s (`amplitude` finds
/// `vibration.amplitude_mm`); `None` when nothing is plausibly meant.
pub(crate) fn closest<'a>(name: &str, candidates: &[&'a str]) -> Option<&'a str> {
    let leaf = |s: &'a str| -> &'a str { s.rsplit_once('.').map_or(s, |(_, l)| l) };
    let name_leaf = name.rsplit_once('.').map_or(name, |(_, l)| l);
    let limit = (name_leaf.chars().count() / 3).max(2);
    let mut best: Option<(usize, &'a str)> = None;
    for &c in candidates {
        let c_leaf = leaf(c);
        let mut score = levenshtein(name, c).min(levenshtein(name_leaf, c_leaf) + 1);
        if name_leaf.len() >= 4 && c_leaf.starts_with(name_leaf) {
            score = score.min(2);
        }
        if score <= limit + 1 && best.is_none_or(|(b, _)| score < b) {
            best = Some((score, c));
        }
    }
    best.map(|(_, c)| c)
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, &cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// Marks the generated block in docs/scene.md.
pub const DOC_BEGIN: &str =
    "<!-- BEGIN GENERATED by heapflow::scene::markdown_table(); do not edit -->";
/// End of the generated block in docs/scene.md.
pub const DOC_END: &str = "<!-- END GENERATED -->";

/// The reference tables of docs/scene.md: every parameter, then the fields of a
/// `grains:` entry, generated from the tables so the docs cannot go stale.
pub fn markdown_table() -> String {
    let mut out = String::new();
    out.push_str("| key | type | unit | default | range | live | description |\n");
    out.push_str("| --- | --- | --- | --- | --- | --- | --- |\n");
    for d in descriptors() {
        let range = if !d.allowed.is_empty() {
            d.allowed.join(", ")
        } else if d.range.is_unbounded() {
            "–".to_string()
        } else {
            d.range.to_string()
        };
        out.push_str(&format!(
            "| `{}` | {} | {} | {} | {} | {} | {} |\n",
            d.name,
            d.kind.name(),
            if d.unit.is_empty() { "–" } else { d.unit },
            d.default,
            range,
            if d.live { "live" } else { "fixed" },
            d.description
        ));
    }
    out.push_str("\nFields of each `grains:` entry:\n\n");
    out.push_str("| field | type | unit | default | description |\n");
    out.push_str("| --- | --- | --- | --- | --- |\n");
    for f in grain_fields() {
        let default = match (f.required, f.kind) {
            (true, _) => "required",
            (false, ParamKind::Bool) => "false",
            (false, _) => "0",
        };
        out.push_str(&format!(
            "| `{}` | {} | {} | {} | {} |\n",
            f.name,
            f.kind.name(),
            if f.unit.is_empty() { "–" } else { f.unit },
            default,
            f.description
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_the_table_and_validate() {
        let s = Scene::default();
        s.validate().unwrap();
        for d in descriptors() {
            let v = (d.get)(&s);
            assert_eq!(
                v.kind(),
                d.kind,
                "{}: field type differs from the table",
                d.name
            );
            if let Some(def) = d.default.value() {
                assert_eq!(v, def, "{}", d.name);
                d.check(&def)
                    .unwrap_or_else(|e| panic!("{}: default {e}", d.name));
            }
        }
        assert_eq!(s.packing_fraction(), 0.75);
        assert_eq!(s.fill_radius_mm(), 40.0);
    }

    #[test]
    fn names_are_unique_and_sections_contiguous() {
        let mut seen_sections: Vec<&str> = Vec::new();
        let mut last = "";
        for (i, d) in descriptors().iter().enumerate() {
            assert!(
                descriptors()[..i].iter().all(|e| e.name != d.name),
                "duplicate {}",
                d.name
            );
            let sec = d.section();
            if sec != last && !sec.is_empty() {
                assert!(!seen_sections.contains(&sec), "section {sec} split");
                seen_sections.push(sec);
            }
            last = sec;
            // A key may not also be a section (`a` and `a.b`).
            assert!(!descriptors().iter().any(|e| e.section() == d.name));
        }
    }

    #[test]
    fn each_setter_writes_its_own_field() {
        // Setting one key to another in-range value changes that key only, so no two
        // rows point at the same field.
        for d in descriptors() {
            let mut s = Scene::default();
            let before = s.params();
            let v = match d.kind {
                ParamKind::Bool => ParamValue::Bool(!(d.get)(&s).as_bool().unwrap()),
                ParamKind::Integer => ParamValue::Integer((d.get)(&s).as_i64().unwrap() + 1),
                ParamKind::Double => {
                    let x = (d.get)(&s).as_f64().unwrap();
                    ParamValue::Double(if x == 0.0 { 1e-3 } else { x * 0.999 })
                }
                ParamKind::String => {
                    // Another allowed value where there is a list, else any text.
                    let now = (d.get)(&s);
                    let other = d.allowed.iter().find(|a| now.as_str() != Some(**a));
                    ParamValue::String(other.map_or("x", |a| *a).into())
                }
            };
            (d.set)(&mut s, &v);
            let after = s.params();
            let changed: Vec<&str> = before
                .iter()
                .zip(&after)
                .filter(|(a, b)| a != b)
                .map(|(a, _)| a.0.as_str())
                .collect();
            assert!(changed.contains(&d.name), "{} did not change", d.name);
            for c in changed {
                // Derived keys follow their source.
                let derived = c == "pile.fill_radius_mm" && d.name == "base.radius_mm"
                    || c == "pile.packing_fraction" && d.name == "dimension"
                    // The continuum's c and mu default to a DEM fit for the grains.
                    || (c == "ndt.c" || c == "ndt.mu")
                        && (d.name == "dimension"
                            || d.name.starts_with("grain.")
                            || d.name.starts_with("contact."))
                    || c == "velocity_profile.enabled" && d.name == "model";
                assert!(c == d.name || derived, "setting {} changed {c}", d.name);
            }
        }
    }

    #[test]
    fn model_names_round_trip() {
        assert_eq!(Model::ALL.map(Model::name), Model::NAMES);
        for m in Model::ALL {
            assert_eq!(Model::parse(m.name()), Some(m));
        }
        assert_eq!(Model::parse("fem"), None);
        let e = descriptor("model")
            .unwrap()
            .check(&"fem".into())
            .unwrap_err();
        assert_eq!(e, "must be one of dem, ndt, got \"fem\"");
    }

    #[test]
    fn range_display() {
        assert_eq!(ParamRange::closed(1e2, 1e8).to_string(), "[100, 1e8]");
        assert_eq!(ParamRange::open_closed(0.0, 1.0).to_string(), "(0, 1]");
        assert_eq!(ParamRange::open(0.0, 0.9).to_string(), "(0, 0.9)");
        assert_eq!(ParamRange::at_least(0.0).to_string(), "[0, inf)");
        assert_eq!(fmt_num(1e-5), "1e-5");
        assert_eq!(fmt_num(-5.0), "-5");
    }

    #[test]
    fn deep_or_huge_yaml_is_refused_before_parsing() {
        let t = std::time::Instant::now();
        let nested = "{a: ".repeat(100_000);
        let e = Scene::from_yaml_str(&nested, "deep.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("deep.yaml") && e.contains("limited to 64 levels"),
            "{e}"
        );
        let mut block = String::new();
        for k in 0..70 {
            block.push_str(&format!("{}k{k}:\n", " ".repeat(k)));
        }
        let e = Scene::from_yaml_str(&block, "block.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 65: nesting 65 deep"), "{e}");
        let e = crate::ros::launch_file::LaunchFile::parse(&nested, "l.yaml", Path::new("."))
            .unwrap_err();
        assert!(format!("{e:#}").contains("limited to 64 levels"), "{e:#}");
        let huge = format!("# {}\n", "x".repeat(MAX_FILE_BYTES));
        let e = Scene::from_yaml_str(&huge, "huge.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("limited to 67108864"), "{e}");
        assert!(t.elapsed().as_secs_f64() < 1.0, "took {:?}", t.elapsed());
        // Quoted brackets and comments do not count; 64 levels are read.
        let ok = "heapflow_sim:\n  ros__parameters: {seed: 3} # {{{{\n";
        Scene::from_yaml_str(ok, "ok.yaml").unwrap();
        let flow64 = format!("{}1{}", "[".repeat(63), "]".repeat(63));
        assert!(read_document(&flow64, "x").is_ok());
    }

    #[test]
    fn suggestions() {
        let names: Vec<&str> = descriptors().iter().map(|d| d.name).collect();
        assert_eq!(
            closest("contact.friciton", &names),
            Some("contact.friction")
        );
        assert_eq!(closest("friction", &names), Some("contact.friction"));
        assert_eq!(
            closest("vibration.amplitude", &names),
            Some("vibration.amplitude_mm")
        );
        assert_eq!(closest("contcat.k_n", &names), Some("contact.k_n"));
        assert_eq!(closest("zzzzzzzz.qqqq", &names), None);
    }

    #[test]
    fn integers_accepted_for_doubles_not_the_reverse() {
        let d = descriptor("duration_s").unwrap();
        assert_eq!(
            d.check(&ParamValue::Integer(3)),
            Ok(ParamValue::Double(3.0))
        );
        let d = descriptor("dimension").unwrap();
        assert!(d.check(&ParamValue::Double(3.0)).is_err());
    }
}
