//! Criterion micro-benchmarks of the two hot kernels: the contact law (Eq. 2-8, one
//! pair, 2D and 3D, sliding and sticking) and the neighbour-list rebuild (cell list plus
//! Verlet skin) of a packed 2D and 3D block; and the NDT fit (Eq. 16) of 5 000 points,
//! the analysis node's refit. `cargo bench --bench kernels`; figures go in
//! docs/performance.md.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use heapflow::dem::contact::{ContactLaw, eta_for_restitution, evaluate};
use heapflow::dem::dim::{Dim, Dim2, Dim3};
use heapflow::dem::grains::{GrainInit, Grains, Kind};
use heapflow::dem::neighbours::NeighbourList;
use std::hint::black_box;

fn law() -> ContactLaw {
    ContactLaw {
        kn: 1e4,
        kt: 1e4 * 2.0 / 7.0,
        eta_n: eta_for_restitution(1e4, 0.8),
        mu: 0.8,
        variant: Default::default(),
    }
}

fn contact<D: Dim>(c: &mut Criterion, name: &str) {
    let law = law();
    let mut g = c.benchmark_group(format!("contact_{name}"));
    // Overlap 1e-3 d, approaching, with a tangential velocity: sticking (small u) and
    // sliding (u beyond the Coulomb limit).
    for (case, u0) in [("sticking", 1e-6), ("sliding", 1e-2)] {
        g.bench_function(case, |b| {
            let dx = D::vec(0.999, 0.0, 0.0);
            let dv = D::vec(-0.01, 0.0, 0.02);
            let w = D::ang(0.0, 0.1, 0.0);
            b.iter(|| {
                let mut u = D::vec(0.0, 0.0, u0);
                black_box(evaluate::<D>(
                    &law,
                    black_box(dx),
                    black_box(dv),
                    0.5,
                    0.5,
                    w,
                    w,
                    &mut u,
                    1e-3,
                ))
            })
        });
    }
    g.finish();
}

fn block<D: Dim>(n_side: usize, layers: usize, three_d: bool) -> Grains<D> {
    let mut init = Vec::new();
    let mut id = 0;
    for k in 0..layers {
        for i in 0..n_side {
            for j in 0..if three_d { n_side } else { 1 } {
                // Slightly jittered so cells are unevenly filled, as in a pile.
                let jit = ((id * 7919) % 97) as f64 * 1e-3;
                init.push(GrainInit {
                    id: id as u32,
                    pos: D::vec(i as f64 + jit, j as f64, 0.5 + k as f64 * 0.95),
                    vel: D::vec(0.0, 0.0, 0.0),
                    omega: D::ang(0.0, 0.0, 0.0),
                    diameter: 0.85 + jit,
                    kind: Kind::Free,
                });
                id += 1;
            }
        }
    }
    Grains::new(&init)
}

fn rebuild(c: &mut Criterion) {
    let mut g = c.benchmark_group("neighbour_rebuild");
    g.sample_size(20);
    let g2 = block::<Dim2>(160, 25, false);
    g.bench_with_input(BenchmarkId::new("2d", g2.len()), &g2, |b, grains| {
        let mut nl = NeighbourList::<Dim2>::new(0.1, 0.0);
        b.iter(|| nl.build(black_box(grains)))
    });
    let g3 = block::<Dim3>(40, 25, true);
    g.bench_with_input(BenchmarkId::new("3d", g3.len()), &g3, |b, grains| {
        let mut nl = NeighbourList::<Dim3>::new(0.1, 0.0);
        b.iter(|| nl.build(black_box(grains)))
    });
    g.finish();
}

fn contacts(c: &mut Criterion) {
    contact::<Dim2>(c, "2d");
    contact::<Dim3>(c, "3d");
}

/// The NDT fit with mu free over 5 000 points of Eq. (16) with 2 % scatter.
fn ndt_fit(c: &mut Criterion) {
    use heapflow::analysis::{MuMode, fit_ndt, ndt_velocity};
    let pts: Vec<(f64, f64)> = (0..5000)
        .map(|k| {
            let s = 0.05 + 0.27 * (k as f64 / 5000.0);
            let scatter = 1.0 + 0.02 * ((k * 7919 % 13) as f64 - 6.0) / 6.0;
            (s, ndt_velocity(s, 0.068, 0.35, 0.05) * scatter)
        })
        .collect();
    c.bench_function("ndt_fit/5000_points_mu_free", |b| {
        b.iter(|| fit_ndt(black_box(&pts), 0.05, MuMode::Free).unwrap())
    });
}

criterion_group!(benches, contacts, rebuild, ndt_fit);
criterion_main!(benches);
