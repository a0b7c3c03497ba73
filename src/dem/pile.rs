//! Pile building (paper Sec. II B 2): grains of diameter uniform in [s d, d] are filled at
//! random into a triangle (2D) or cone (3D) above the base at a given packing fraction,
//! their overlaps removed geometrically, then gravity is switched on and the pile
//! settles until its kinetic energy per grain has decayed below a threshold.

use super::dim::{Dim, Quantity};
use super::grains::{GrainInit, Grains, Kind};
use super::neighbours::NeighbourList;
use super::world::{BlowUp, World};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;

/// What to fill, dimensionless (lengths in d).
#[derive(Clone, Copy, Debug)]
pub struct FillSpec {
    /// Radius of the triangle's base (2D half-width) or of the cone's base [d].
    pub radius: f64,
    /// Slope H / radius of the filled shape.
    pub slope: f64,
    /// Packing fraction of the fill (area fraction in 2D, volume fraction in 3D).
    pub packing_fraction: f64,
    /// Smallest / largest diameter.
    pub size_ratio: f64,
    /// Random seed.
    pub seed: u64,
}

/// Why a pile could not be made.
#[derive(Clone, Debug, PartialEq)]
pub enum PileError {
    /// The geometric overlap removal did not converge.
    Jammed {
        /// Packing fraction asked for.
        packing_fraction: f64,
        /// Largest overlap left [d].
        overlap: f64,
    },
    /// The pile did not come to rest in the allowed time.
    NotSettled {
        /// Kinetic energy per grain reached [m g d].
        ke_per_grain: f64,
        /// Threshold [m g d].
        threshold: f64,
        /// Time spent [sqrt(d/g)].
        time: f64,
    },
    /// Settling blew up.
    BlowUp(BlowUp),
}

/// Mean of d^k for d uniform in [s, 1].
fn mean_power(s: f64, k: i32) -> f64 {
    if (1.0 - s).abs() < 1e-12 {
        return 1.0;
    }
    (1.0 - s.powi(k + 1)) / ((k + 1) as f64 * (1.0 - s))
}

/// Number of grains that fill the shape at the packing fraction.
pub fn fill_count<D: Dim>(spec: &FillSpec) -> usize {
    let h = spec.slope * spec.radius;
    let (region, grain) = if D::D == 2 {
        (
            spec.radius * h,
            std::f64::consts::PI / 4.0 * mean_power(spec.size_ratio, 2),
        )
    } else {
        (
            std::f64::consts::PI * spec.radius * spec.radius * h / 3.0,
            std::f64::consts::PI / 6.0 * mean_power(spec.size_ratio, 3),
        )
    };
    (spec.packing_fraction * region / grain).round() as usize
}

/// Random grains in the shape, overlaps removed, at rest; ids from `first_id`.
pub fn random_fill<D: Dim>(spec: &FillSpec, first_id: u32) -> Result<Vec<GrainInit<D>>, PileError> {
    let n = fill_count::<D>(spec);
    let mut rng = Pcg64::seed_from_u64(spec.seed);
    let h = spec.slope * spec.radius;
    let mut grains = Vec::with_capacity(n);
    for k in 0..n {
        let d = spec.size_ratio + (1.0 - spec.size_ratio) * rng.random::<f64>();
        let pos = loop {
            let x = spec.radius * (2.0 * rng.random::<f64>() - 1.0);
            let y = if D::D == 3 {
                spec.radius * (2.0 * rng.random::<f64>() - 1.0)
            } else {
                0.0
            };
            let r = (x * x + y * y).sqrt();
            if r > spec.radius {
                continue;
            }
            let z = h * rng.random::<f64>();
            if z <= h * (1.0 - r / spec.radius) {
                break D::vec(x, y, z + 0.5 * d);
            }
        };
        grains.push(GrainInit {
            id: first_id + k as u32,
            pos,
            vel: D::V::zero(),
            omega: D::W::zero(),
            diameter: d,
            kind: Kind::Free,
        });
    }
    remove_overlaps::<D>(&mut grains, spec)?;
    Ok(grains)
}

/// Pushes overlapping grains apart (Jacobi iterations, each pair moved apart by part of
/// its overlap) while keeping them above the base plane and over the disk, until the
/// largest overlap is below 1e-3 d.
fn remove_overlaps<D: Dim>(init: &mut [GrainInit<D>], spec: &FillSpec) -> Result<(), PileError> {
    const TOL: f64 = 1e-3;
    const MAX_ITER: usize = 20_000;
    const RELAX: f64 = 0.6;
    if init.len() < 2 {
        return Ok(());
    }
    let mut g = Grains::<D>::new(init);
    let mut nl = NeighbourList::<D>::new(0.3, 0.0);
    let mut corr = vec![D::V::zero(); g.len()];
    let mut worst = f64::INFINITY;
    let mut rev: (Vec<u32>, Vec<u32>) = (Vec::new(), Vec::new());
    for _ in 0..MAX_ITER {
        // The reverse index changes only with the list.
        if nl.update(&g, 16_384, None) || rev.0.len() != g.len() + 1 {
            rev = nl.reverse_index();
        }
        let (first, partner) = (&nl.first, &nl.partner);
        let (pos, radius) = (&g.pos, &g.radius);
        // Per-pair push, then per-grain gather in a fixed order (thread-count invariant).
        let pushes: Vec<(D::V, f64)> = (0..partner.len())
            .into_par_iter()
            .with_min_len(2048)
            .map(|k| {
                let i = first.partition_point(|&f| f as usize <= k) - 1;
                let j = partner[k] as usize;
                let dx = pos[i] - pos[j];
                let d2 = dx.norm2();
                let rs = radius[i] + radius[j];
                if d2 >= rs * rs {
                    return (D::V::zero(), 0.0);
                }
                let dist = d2.sqrt();
                let n = if dist > 0.0 {
                    dx * (1.0 / dist)
                } else {
                    D::up()
                };
                let delta = rs - dist;
                (n * (0.5 * RELAX * delta), delta)
            })
            .collect();
        worst = pushes.iter().map(|p| p.1).fold(0.0, f64::max);
        if worst < TOL {
            break;
        }
        let (rev_first, rev_pair) = (&rev.0, &rev.1);
        corr.par_iter_mut().enumerate().for_each(|(i, c)| {
            let mut s = D::V::zero();
            for p in &pushes[first[i] as usize..first[i + 1] as usize] {
                s += p.0;
            }
            for &k in &rev_pair[rev_first[i] as usize..rev_first[i + 1] as usize] {
                s -= pushes[k as usize].0;
            }
            *c = s;
        });
        let rmax = spec.radius;
        g.pos
            .par_iter_mut()
            .zip(corr.par_iter())
            .zip(g.radius.par_iter())
            .for_each(|((p, c), &r)| {
                *p += *c;
                // Stay above the base plane and over the disk.
                let z = D::z(p);
                if z < r {
                    *p += D::up() * (r - z);
                }
                let rad = D::radial(p);
                let lim = (rmax - r).max(0.0);
                if rad > lim && rad > 0.0 {
                    let zc = D::z(p);
                    let horiz = *p - D::up() * zc;
                    *p = horiz * (lim / rad) + D::up() * zc;
                }
            });
    }
    if worst >= TOL {
        return Err(PileError::Jammed {
            packing_fraction: spec.packing_fraction,
            overlap: worst,
        });
    }
    for (gi, k) in init.iter_mut().zip(0..) {
        // `Grains::new` keeps free grains in order, so index k is grain gi.
        gi.pos = g.pos[k];
    }
    Ok(())
}

/// Settling criteria, dimensionless.
#[derive(Clone, Copy, Debug)]
pub struct SettleSpec {
    /// Kinetic energy per free grain below which the pile is at rest [m g d].
    pub ke_per_grain: f64,
    /// Settle at least this long [sqrt(d/g)].
    pub min_time: f64,
    /// Give up after this long [sqrt(d/g)].
    pub max_time: f64,
}

/// Outcome of settling.
#[derive(Clone, Copy, Debug)]
pub struct SettleReport {
    /// Time taken [sqrt(d/g)].
    pub time: f64,
    /// Steps taken.
    pub steps: u64,
    /// Kinetic energy per grain at the end [m g d].
    pub ke_per_grain: f64,
    /// Grains that fell off the disk while settling.
    pub lost: usize,
}

/// Where a settling began: the world's time, step count and removals then. A settling
/// continued from a saved world goes on with the origin it started with, so it ends
/// where and how the uninterrupted one would.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SettleOrigin {
    /// [sqrt(d/g)] `World::time` at the start.
    pub time: f64,
    /// `World::steps` at the start.
    pub steps: u64,
    /// `World::removed.len()` at the start.
    pub lost: usize,
}

impl SettleOrigin {
    /// The origin of a settling that starts with `w` as it is.
    pub fn of<D: Dim>(w: &World<D>) -> Self {
        SettleOrigin {
            time: w.time,
            steps: w.steps,
            lost: w.removed.len(),
        }
    }
}

/// What the watcher of a settling asks after a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Watch {
    /// Go on.
    Go,
    /// Stop here, unsettled; the world is at a step boundary.
    Stop,
}

/// Integrates `w` with the base at rest until the pile is at rest. `progress` is called
/// about every 1 % of `max_time` with (time, ke per grain).
pub fn settle<D: Dim>(
    w: &mut World<D>,
    spec: &SettleSpec,
    progress: impl FnMut(f64, f64),
) -> Result<SettleReport, PileError> {
    let origin = SettleOrigin::of(w);
    let r = settle_watched(w, spec, origin, progress, |_| Watch::Go)?;
    Ok(r.expect("an unwatched settling does not stop"))
}

/// [`settle`] from `origin` (the world may be one saved part way), with `watch` called
/// after every step; `Ok(None)` when `watch` stopped it. The world after each step
/// depends only on the world before it, so a settling stopped, saved and continued
/// from the same origin is the uninterrupted one.
pub fn settle_watched<D: Dim>(
    w: &mut World<D>,
    spec: &SettleSpec,
    origin: SettleOrigin,
    mut progress: impl FnMut(f64, f64),
    mut watch: impl FnMut(&World<D>) -> Watch,
) -> Result<Option<SettleReport>, PileError> {
    let (t0, s0, lost0) = (origin.time, origin.steps, origin.lost);
    let check_every = ((0.05 / w.dt).ceil() as u64).max(1);
    let report_every = ((0.01 * spec.max_time / w.dt).ceil() as u64).max(1);
    let ke = loop {
        w.step().map_err(PileError::BlowUp)?;
        let k = w.steps - s0;
        if k.is_multiple_of(check_every) || k.is_multiple_of(report_every) {
            let nf = w.grains.n_free().max(1) as f64;
            let ke = w.grains.kinetic_energy() / nf;
            if k.is_multiple_of(report_every) {
                progress(w.time - t0, ke);
            }
            let t = w.time - t0;
            if t >= spec.min_time && ke < spec.ke_per_grain {
                break ke;
            }
            if t >= spec.max_time {
                return Err(PileError::NotSettled {
                    ke_per_grain: ke,
                    threshold: spec.ke_per_grain,
                    time: t,
                });
            }
        }
        if watch(w) == Watch::Stop {
            return Ok(None);
        }
    };
    Ok(Some(SettleReport {
        time: w.time - t0,
        steps: w.steps - s0,
        ke_per_grain: ke,
        lost: w.removed.len() - lost0,
    }))
}
