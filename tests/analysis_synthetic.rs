//! Validation of the profile estimators (issue 4, part 4) on synthetic data with known
//! answers (`heapflow::analysis::synthetic`): NDT piles relaxing with known c and mu,
//! and rough surfaces translating at known speed, clean and with the profiler's noise.

use heapflow::analysis::synthetic::{NdtPile, Profiler, RoughSurface};
use heapflow::analysis::{
    FlowAnalyzer, FlowConfig, FluxForm, Geometry, MuMode, NdtAccumulator, fit_ndt,
};
use heapflow::msgs::FlowEstimate;

const C: f64 = 0.068;
const MU: f64 = 0.35;
const V_VIB: f64 = 0.05;
const FRAME: f64 = 0.02;

/// Scans of a relaxing NDT pile, every 20 ms over `duration` [s].
fn pile_scans(
    geometry: Geometry,
    duration: f64,
    mut profiler: Profiler,
) -> Vec<heapflow::msgs::ProfileScan> {
    let mut pile = NdtPile::cone(geometry, C, MU, V_VIB, 0.04, 0.012, 0.30, 1600).unwrap();
    let frames = (duration / FRAME).round() as usize;
    let mut out = Vec::with_capacity(frames + 1);
    for k in 0..=frames {
        if k > 0 {
            pile.advance(FRAME).unwrap();
        }
        out.push(profiler.scan(k as f64 * FRAME, |x| pile.height_at(x)));
    }
    out
}

fn analyse(cfg: FlowConfig, scans: &[heapflow::msgs::ProfileScan]) -> Vec<FlowEstimate> {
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

fn fit(est: &[FlowEstimate], t0: f64, mode: MuMode) -> heapflow::msgs::NdtFit {
    let mut acc = NdtAccumulator::new().with_time_window(t0, f64::INFINITY);
    for e in est {
        acc.add(e, e.header.stamp.as_secs_f64());
    }
    acc.fit(V_VIB, mode)
}

#[test]
fn explore() {
    for g in [Geometry::Planar, Geometry::Axisymmetric] {
        let t = std::time::Instant::now();
        let scans = pile_scans(g, 3.0, Profiler::new(1));
        eprintln!("{g:?}: synth {:?}", t.elapsed());
        for form in [FluxForm::Signed, FluxForm::Absolute] {
            let t = std::time::Instant::now();
            let est = analyse(cfg(g, form), &scans);
            eprintln!("  analyse {:?}", t.elapsed());
            for (i, e) in est.iter().enumerate().step_by(15) {
                let s: Vec<String> = (0..e.r.len())
                    .map(|k| {
                        format!(
                            "s={:.3} v={:.4} want={:.4}",
                            -e.slope[k],
                            e.v_mean[k],
                            heapflow::analysis::ndt_velocity(-e.slope[k] as f64, C, MU, V_VIB)
                        )
                    })
                    .collect();
                eprintln!("  {i} {:?}", s);
            }
            let f = fit(&est, 0.1, MuMode::Free);
            eprintln!(
                "{g:?} {form:?} free: c={:.4}±{:.4} mu={:.4}±{:.4} n={} s {:.3}..{:.3}",
                f.c, f.c_err, f.mu, f.mu_err, f.n_points, f.slope_min, f.slope_max
            );
            let f = fit(&est, 0.1, MuMode::Fixed(MU));
            eprintln!(
                "{g:?} {form:?} fixed: c={:.4}±{:.4} n={}",
                f.c, f.c_err, f.n_points
            );
        }
    }
    let _ = fit_ndt;
    let _ = RoughSurface::new;
}
