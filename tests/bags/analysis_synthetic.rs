//! Validation of the profile estimators (issue 4, part 4) on synthetic data with known
//! answers (`heapflow::analysis::synthetic`): piles relaxing exactly by the NDT model
//! with known c and mu, and rough surfaces translating at known speeds, clean and with
//! the profiler's noise (sigma = 20 and 50 µm) and dropouts. The noise tests print the
//! measured biases and assert on bounds set from those measurements with margin, so
//! that a regression fails. About 40 s in release on 2 cores.

use heapflow::analysis::synthetic::{NdtPile, Profiler, RoughSurface};
use heapflow::analysis::{FlowAnalyzer, FlowConfig, FluxForm, Geometry, MuMode, NdtAccumulator};
use heapflow::io::msgs::{FlowEstimate, NdtFit, ProfileScan};

const C: f64 = 0.068;
const MU: f64 = 0.35;
const V_VIB: f64 = 0.05;
const FRAME: f64 = 0.02;
/// [s] relaxation analysed; the fit uses t >= T_FIT (the apex rounds off first).
const DURATION: f64 = 3.0;
const T_FIT: f64 = 0.1;

/// Scans of a cone (h = 12 mm at the centre, slope 0.30) relaxing by the NDT model on a
/// disk of R = 40 mm, every 20 ms.
fn pile_scans(geometry: Geometry, mut profiler: Profiler) -> Vec<ProfileScan> {
    let mut pile = NdtPile::cone(geometry, C, MU, V_VIB, 0.04, 0.012, 0.30, 1600).unwrap();
    let frames = (DURATION / FRAME).round() as usize;
    (0..=frames)
        .map(|k| {
            if k > 0 {
                pile.advance(FRAME).unwrap();
            }
            profiler.scan(k as f64 * FRAME, |x| pile.height_at(x))
        })
        .collect()
}

fn analyse(cfg: FlowConfig, scans: &[ProfileScan]) -> Vec<FlowEstimate> {
    let mut a = FlowAnalyzer::new(cfg).unwrap();
    let mut out = Vec::new();
    for s in scans {
        out.extend(a.push(s).unwrap());
    }
    out.extend(a.finish());
    assert_eq!(out.len(), scans.len());
    out
}

fn cfg(geometry: Geometry, form: FluxForm) -> FlowConfig {
    FlowConfig {
        geometry,
        flux_form: form,
        ..FlowConfig::default()
    }
}

fn fit(est: &[FlowEstimate], mode: MuMode) -> NdtFit {
    let mut acc = NdtAccumulator::new().with_time_window(T_FIT, f64::INFINITY);
    for e in est {
        acc.add(e, e.header.stamp.as_secs_f64());
    }
    acc.fit(V_VIB, mode)
}

fn rel(x: f64, truth: f64) -> f64 {
    x / truth - 1.0
}

/// Mean relative difference of `field` between `noisy` and `clean` over the points valid
/// in both with t >= T_FIT.
fn mean_rel_bias(
    noisy: &[FlowEstimate],
    clean: &[FlowEstimate],
    field: fn(&FlowEstimate, usize) -> Option<f64>,
) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (a, b) in noisy.iter().zip(clean) {
        if a.header.stamp.as_secs_f64() < T_FIT {
            continue;
        }
        for k in 0..a.r.len() {
            if let (Some(x), Some(y)) = (field(a, k), field(b, k)) {
                sum += x / y - 1.0;
                n += 1;
            }
        }
    }
    assert!(n > 100, "only {n} points valid in both");
    sum / n as f64
}

fn v_mean(e: &FlowEstimate, k: usize) -> Option<f64> {
    (e.flux_valid[k] && e.valid[k]).then_some(e.v_mean[k] as f64)
}

fn flux(e: &FlowEstimate, k: usize) -> Option<f64> {
    e.flux_valid[k].then_some(e.flux[k] as f64)
}

#[test]
fn clean_ndt_piles_give_back_c_and_mu() {
    for g in [Geometry::Planar, Geometry::Axisymmetric] {
        let scans = pile_scans(g, Profiler::new(1));
        let signed = analyse(cfg(g, FluxForm::Signed), &scans);
        let free = fit(&signed, MuMode::Free);
        let fixed = fit(&signed, MuMode::Fixed(MU));
        eprintln!(
            "{g:?} signed: free c = {:.5} ± {:.5} ({:+.2} %), mu = {:.5} ± {:.5} ({:+.2} %), n = {}, \
             slopes {:.3}..{:.3}, t {:.2}..{:.2} s; fixed mu: c = {:.5} ({:+.2} %)",
            free.c,
            free.c_err,
            100.0 * rel(free.c, C),
            free.mu,
            free.mu_err,
            100.0 * rel(free.mu, MU),
            free.n_points,
            free.slope_min,
            free.slope_max,
            free.t_start,
            free.t_end,
            fixed.c,
            100.0 * rel(fixed.c, C)
        );
        assert!(free.valid && fixed.valid && free.n_points > 300);
        assert!(
            rel(free.c, C).abs() < 0.05 && rel(free.mu, MU).abs() < 0.05,
            "{free:?}"
        );
        assert!(rel(fixed.c, C).abs() < 0.05, "{fixed:?}");
        assert!(
            free.slope_max > 0.25 && free.slope_min < 0.05,
            "a good range of slopes: {free:?}"
        );
        assert!(!free.mu_fixed && fixed.mu_fixed && fixed.mu == MU);

        // The paper's |dh| form on the same scans.
        let abs = analyse(cfg(g, FluxForm::Absolute), &scans);
        let afree = fit(&abs, MuMode::Free);
        let afixed = fit(&abs, MuMode::Fixed(MU));
        let vbias = mean_rel_bias(&abs, &signed, v_mean);
        eprintln!(
            "{g:?} absolute (paper Eq. 15): v_mean {:+.2} % against signed; free c {:+.2} %, mu {:+.2} %; fixed c {:+.2} %",
            100.0 * vbias,
            100.0 * rel(afree.c, C),
            100.0 * rel(afree.mu, MU),
            100.0 * rel(afixed.c, C)
        );
        // |dh| >= -dh pointwise, so the absolute flux is never below the signed one.
        assert!(vbias >= 0.0);
        match g {
            // The axisymmetric foot rises only outside r ~ h0/(2 s): small excess
            // (measured: c -2.9 %, mu -1.5 % free; c +1.3 % fixed).
            Geometry::Axisymmetric => {
                assert!(
                    rel(afree.c, C).abs() < 0.05 && rel(afree.mu, MU).abs() < 0.05,
                    "{afree:?}"
                );
                assert!(rel(afixed.c, C).abs() < 0.05, "{afixed:?}");
            }
            // A planar heap rises everywhere but at its apex: |dh| counts the foot's
            // gain as flux (measured: c -24 %, mu -10 % free; c +11 % fixed).
            // Mean excess of v_mean +1.2 %, but concentrated at the early, steep points
            // that decide the fit.
            Geometry::Planar => {
                assert!(vbias > 0.005, "{vbias}");
                assert!(
                    rel(afixed.c, C) > 0.05 && rel(afree.c, C) < -0.1,
                    "{afixed:?} {afree:?}"
                );
            }
        }
    }
}

/// Bounds on the noise biases, relative to the clean analysis of the same pile:
/// (sigma [m], |q and v_mean| signed, |q and v_mean| absolute, |free c|, |free mu|,
/// |fixed c|). Measured, in % (axisymmetric signed, absolute / planar signed, absolute):
/// - 20 µm: q +0.09, +0.09 / +0.06, +0.10; free c +0.03, -0.48 / +0.06, +0.38;
///   free mu +0.01, -0.19 / +0.02, +0.08; fixed c +0.00, +0.06 / -0.01, +0.03;
/// - 50 µm: q +0.02, +0.22 / +0.03, +0.68; free c -2.37, -1.88 / -1.86, +0.03;
///   free mu -0.95, -0.81 / -0.68, -0.22; fixed c +0.28, +0.40 / +0.30, +0.65.
///
/// The absolute (paper) form's |noise| excess stays below 1 % thanks to the 1 mm
/// smoothing and the 0.08 s lag; the free fit's drift at 50 µm (2 fit errors) comes
/// from noise in the slopes near the divergence (errors in the variables).
const NOISE_BOUNDS: [(f64, f64, f64, f64, f64, f64); 2] = [
    (20e-6, 0.005, 0.005, 0.02, 0.01, 0.01),
    (50e-6, 0.005, 0.015, 0.05, 0.02, 0.015),
];

#[test]
fn noise_biases_of_flux_velocity_and_fit() {
    for g in [Geometry::Axisymmetric, Geometry::Planar] {
        let clean = pile_scans(g, Profiler::new(1));
        let forms = [FluxForm::Signed, FluxForm::Absolute];
        let clean_est = forms.map(|f| analyse(cfg(g, f), &clean));
        let clean_free = clean_est.clone().map(|e| fit(&e, MuMode::Free));
        let clean_fixed = clean_est.clone().map(|e| fit(&e, MuMode::Fixed(MU)));
        for (n, &(sigma, q_signed, q_abs, c_free, mu_free, c_fixed)) in
            NOISE_BOUNDS.iter().enumerate()
        {
            let noisy = pile_scans(g, Profiler::new(2 + n as u64).with_noise(sigma));
            for (i, form) in forms.into_iter().enumerate() {
                let est = analyse(cfg(g, form), &noisy);
                let qb = mean_rel_bias(&est, &clean_est[i], flux);
                let vb = mean_rel_bias(&est, &clean_est[i], v_mean);
                let free = fit(&est, MuMode::Free);
                let fixed = fit(&est, MuMode::Fixed(MU));
                let (cb, mb) = (rel(free.c, clean_free[i].c), rel(free.mu, clean_free[i].mu));
                let fb = rel(fixed.c, clean_fixed[i].c);
                eprintln!(
                    "{g:?}, sigma {:.0} µm, {form:?}: bias of q {:+.2} %, v_mean {:+.2} %; free c {:+.2} % \
                     (fit error {:.2} %), mu {:+.2} % ({:.2} %); fixed-mu c {:+.2} %",
                    sigma * 1e6,
                    100.0 * qb,
                    100.0 * vb,
                    100.0 * cb,
                    100.0 * free.c_err / free.c,
                    100.0 * mb,
                    100.0 * free.mu_err / free.mu,
                    100.0 * fb
                );
                let qbound = if form == FluxForm::Signed {
                    q_signed
                } else {
                    q_abs
                };
                assert!(
                    qb.abs() < qbound && vb.abs() < qbound,
                    "{g:?} {sigma} {form:?}: q {qb}, v {vb}"
                );
                assert!(
                    cb.abs() < c_free && mb.abs() < mu_free,
                    "{g:?} {sigma} {form:?}: {free:?}"
                );
                assert!(fb.abs() < c_fixed, "{g:?} {sigma} {form:?}: {fixed:?}");
            }
        }
    }
}

#[test]
fn dropouts_are_bridged_without_losing_the_fit() {
    // 20 µm noise and dropout runs (0.5 % of pixels start one, 0.2 mm long on average).
    let g = Geometry::Axisymmetric;
    let scans = pile_scans(
        g,
        Profiler::new(5)
            .with_noise(20e-6)
            .with_dropouts(0.005, 2e-4),
    );
    let est = analyse(cfg(g, FluxForm::Signed), &scans);
    let valid = est
        .iter()
        .flat_map(|e| e.flux_valid.iter())
        .filter(|v| **v)
        .count();
    let total = est.len() * 3;
    let free = fit(&est, MuMode::Free);
    eprintln!(
        "dropouts: {valid} of {total} fluxes valid; free c {:+.2} %, mu {:+.2} %",
        100.0 * rel(free.c, C),
        100.0 * rel(free.mu, MU)
    );
    assert!(valid as f64 > 0.9 * total as f64, "{valid} of {total}");
    assert!(
        rel(free.c, C).abs() < 0.05 && rel(free.mu, MU).abs() < 0.05,
        "{free:?}"
    );
}

/// Bounds on |relative bias| of v_t0 by position (5, 15, 25, 35 mm), per noise level.
/// Measured, in % (2 mm/s; 5 mm/s):
/// - clean: +0.00, +0.02, -0.03, -0.83; -0.00, -0.01, +0.01, -0.28;
/// - 20 µm: -0.00, -0.14, +0.03, -0.90; +0.14, -0.15, -0.06, -0.54;
/// - 50 µm: +0.17, -0.69, -1.70, -9.28; +0.20, +0.60, -0.23, -1.16.
///
/// At 35 mm the window is cut by the end of the line (40 mm) and Δt_0 = 0, so the
/// shortest lags move the texture by a pixel or two, where 50 µm of noise pulls the
/// sub-pixel peak towards zero.
const SURFACE_BOUNDS: [(f64, [f64; 4]); 3] = [
    (0.0, [0.03; 4]),
    (20e-6, [0.03; 4]),
    (50e-6, [0.03, 0.03, 0.04, 0.15]),
];

#[test]
fn rough_surfaces_give_their_speed() {
    for speed in [0.002, 0.005] {
        for (n, &(sigma, bounds)) in SURFACE_BOUNDS.iter().enumerate() {
            let seed = 11 + n as u64;
            let surf = RoughSurface::new(0.012, 0.25, speed, 1e-3, 2e-4, 2.0, seed);
            let mut prof = Profiler::new(seed).with_noise(sigma);
            let scans: Vec<ProfileScan> = (0..60)
                .map(|k| {
                    let t = k as f64 * FRAME;
                    prof.scan(t, |x| surf.height(x, t))
                })
                .collect();
            let c = FlowConfig {
                positions: heapflow::analysis::LAB_POSITIONS_M.to_vec(),
                ..FlowConfig::default()
            };
            let est = analyse(c, &scans);
            let mut per_pos = Vec::new();
            for k in 0..4 {
                // Estimates with all six lags inside the 1.2 s of data.
                let v: Vec<f64> = est
                    .iter()
                    .filter(|e| e.lags_used[k] == 6)
                    .map(|e| e.v_surface[k] as f64)
                    .collect();
                assert!(v.len() > 40, "{k}: {} estimates with six lags", v.len());
                per_pos.push(rel(v.iter().sum::<f64>() / v.len() as f64, speed));
            }
            eprintln!(
                "v_t0 {} mm/s, sigma {:.0} µm: relative bias at 5, 15, 25, 35 mm: {}",
                speed * 1e3,
                sigma * 1e6,
                per_pos
                    .iter()
                    .map(|b| format!("{:+.2} %", 100.0 * b))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            for k in 0..4 {
                assert!(
                    per_pos[k].abs() < bounds[k],
                    "{speed} m/s, {sigma} m, position {k}: {}",
                    per_pos[k]
                );
            }
        }
    }
}
