//! The c and mu of the continuum tier when a scene does not give them: heapflow's own
//! measured DEM fits ([`MEASURED_FITS`]), else the paper's 2D values (Sec. IV C).

use crate::scene::Scene;

/// The paper's 2D values (Sec. IV C): the fallback c and mu.
pub const PAPER_C: f64 = 0.068;
/// The paper's 2D mu (Sec. IV C).
pub const PAPER_MU: f64 = 0.28;

/// An NDT fit heapflow measured on its own DEM, and the grains and contacts it holds for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredFit {
    /// 2 or 3.
    pub dimension: u8,
    /// [mm] grain.diameter_mm.
    pub diameter_mm: f64,
    /// [1] grain.size_ratio.
    pub size_ratio: f64,
    /// [m g/d] contact.k_n.
    pub k_n: f64,
    /// [1] contact.kt_over_kn.
    pub kt_over_kn: f64,
    /// [1] contact.friction.
    pub friction: f64,
    /// [1] contact.restitution.
    pub restitution: f64,
    /// [1] fitted c (signed flux, mu free).
    pub c: f64,
    /// [1] fitted mu.
    pub mu: f64,
    /// Where it was measured.
    pub source: &'static str,
}

/// heapflow's measured DEM fits. One entry: launch_configs/paper_2d.yaml (A = 0.04 mm,
/// f = 200 Hz, R = 40 mm, 3516 disks, 5 s after the ramp), analysed with the signed
/// flux and mu free: c = 0.048 ± 0.006, mu = 0.318 ± 0.011 (docs/analysis.md, "The
/// paper's 2D pile", measured 2026-12-13).
// 0.7071 is the size ratio the scene files write (not 1/sqrt 2), 0.318 a measured mu
// (not 1/pi).
#[allow(clippy::approx_constant)]
pub const MEASURED_FITS: &[MeasuredFit] = &[MeasuredFit {
    dimension: 2,
    diameter_mm: 0.5,
    size_ratio: 0.7071,
    k_n: 1e4,
    kt_over_kn: 0.2857,
    friction: 0.8,
    restitution: 0.8,
    c: 0.048,
    mu: 0.318,
    source: "heapflow's DEM fit of launch_configs/paper_2d.yaml (docs/analysis.md: \
             c = 0.048 ± 0.006, mu = 0.318 ± 0.011)",
}];

impl MeasuredFit {
    /// Whether the scene's grains and contacts are those of the fit.
    pub fn matches(&self, scene: &Scene) -> bool {
        let same = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs();
        let (g, c) = (&scene.grain, &scene.contact);
        scene.dimension == self.dimension
            && same(g.diameter_mm, self.diameter_mm)
            && same(g.size_ratio, self.size_ratio)
            && same(c.k_n, self.k_n)
            && same(c.kt_over_kn, self.kt_over_kn)
            && same(c.friction, self.friction)
            && same(c.restitution, self.restitution)
    }
}

/// The c and mu a scene's continuum tier uses, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct NdtChoice {
    /// [1] c.
    pub c: f64,
    /// [1] mu.
    pub mu: f64,
    /// Where c and mu come from, in words.
    pub why: String,
}

/// `ndt.c` and `ndt.mu` when given; otherwise the measured fit for the scene's grains
/// ([`MEASURED_FITS`]), else the paper's c = 0.068 and mu = 0.28.
pub fn choose_c_mu(scene: &Scene) -> NdtChoice {
    let fit = MEASURED_FITS.iter().find(|f| f.matches(scene));
    let (dc, dmu, dwhy) = match fit {
        Some(f) => (f.c, f.mu, f.source.to_string()),
        None => (
            PAPER_C,
            PAPER_MU,
            "the paper's 2D values (Sec. IV C; heapflow has no DEM fit measured for these \
             grains and contacts)"
                .to_string(),
        ),
    };
    let why = match (scene.ndt.c, scene.ndt.mu) {
        (Some(_), Some(_)) => "ndt.c and ndt.mu as given".to_string(),
        (Some(_), None) => format!("ndt.c as given, mu from {dwhy}"),
        (None, Some(_)) => format!("ndt.mu as given, c from {dwhy}"),
        (None, None) => format!("c and mu from {dwhy}"),
    };
    NdtChoice {
        c: scene.ndt.c.unwrap_or(dc),
        mu: scene.ndt.mu.unwrap_or(dmu),
        why,
    }
}

impl Scene {
    /// The continuum tier's c and mu: the given ones, else the defaults for the scene's
    /// grains, and where each came from.
    pub fn ndt_c_mu(&self) -> NdtChoice {
        choose_c_mu(self)
    }
}
