//! Stage 6: blow-up checks. A run whose numbers have gone wrong must stop and say where,
//! not keep producing plausible-looking output: non-finite states (every step), grains
//! faster than the scene can make them (every step), and the energy balance (every
//! `energy_every` steps): the mechanical energy may grow by at most the work the
//! vibrating base did on the grains, since collisions and friction only dissipate. The
//! speed limit comes from the same energy accounting, per grain ([`speed_bound`]).

use crate::dem::base::Drive;
use crate::dem::contact::{collision_time, restitution};
use crate::dem::dim::{Dim, Quantity};
use crate::dem::domain::Slabs;
use crate::dem::grains::Grains;
use crate::dem::world::{BlowUp, BlowUpKind, World};
use rayon::prelude::*;

/// Factor on the one-grain bound of [`speed_bound`]: collisions share energy between
/// grains, and a light grain struck head-on by a much heavier one leaves with up to
/// twice the striker's speed.
pub const SPEED_MARGIN: f64 = 2.0;

/// The speed no free grain of `w` can reach within `duration` [sqrt(d/g)] from now, with
/// the base driven by `drive` [sqrt(g d)]; a faster grain is a blow-up. What one grain
/// can have, times [`SPEED_MARGIN`]:
///
/// - its energy now as a speed: translation, rotation and the springs of its contacts
///   (the largest over the grains);
/// - the fall from the top of the highest grain to the lowest place a grain can reach:
///   the floor below the base where grains leave, or, with no edge, the lowest grain
///   falling freely for `duration`;
/// - the base's kicks: a bounce off a base moving at up to V adds at most (1 + e) V and
///   keeps e of the rest, so n bounces add (1 + e) V (1 - e^n) / (1 - e), with e the
///   restitution against a fixed grain of the heaviest free grain (the largest) and n
///   the bounces of the lightest (the shortest contact) in `duration`. (Clamping the
///   dashpot's pull, `LawVariant::no_attraction`, raises e by under 1 %: 0.8585 for
///   0.8542 at e = 0.8 between two grains, within the margin.)
pub fn speed_bound<D: Dim>(w: &World<D>, drive: &Drive, duration: f64) -> f64 {
    let g = &w.grains;
    let free = g.n_static..g.len();
    if free.is_empty() {
        return 0.0;
    }
    let mut spring = vec![0.0; g.len()];
    for (i, j, k, delta) in w.touching() {
        let e = w.spring_energy(k, delta);
        spring[i] += e;
        spring[j] += e;
    }
    let own2 = free
        .clone()
        .map(|i| 2.0 * (g.kinetic_energy_of(i) + spring[i]) / g.mass[i])
        .fold(0.0, f64::max);
    let gravity = w.gravity.norm2().sqrt();
    let top = free
        .clone()
        .map(|i| D::z(&g.pos[i]) + g.radius[i])
        .fold(f64::NEG_INFINITY, f64::max);
    let lowest = match w.edge {
        Some(_) => super::boundary::floor(drive.reach()),
        None => {
            let bottom = free
                .clone()
                .map(|i| D::z(&g.pos[i]) - g.radius[i])
                .fold(f64::INFINITY, f64::min);
            bottom - own2.sqrt() * duration - 0.5 * gravity * duration * duration
        }
    };
    let fall = (own2 + 2.0 * gravity * (top - lowest).max(0.0)).sqrt();

    let v_base = drive.max_speed();
    let kicks = if g.n_static > 0 && v_base > 0.0 {
        let masses = free.clone().map(|i| g.mass[i]);
        let m_max = masses.clone().fold(0.0, f64::max);
        let m_min = masses.fold(f64::INFINITY, f64::min);
        let (kn, eta) = (w.law.kn, w.law.eta_n);
        let e = restitution(kn, eta, m_max).unwrap_or(0.0).min(1.0);
        let t_col =
            collision_time(kn, eta, m_min).unwrap_or(std::f64::consts::PI * (m_min / kn).sqrt());
        let n = (duration / t_col).ceil().max(1.0);
        let series = if e < 1.0 {
            (1.0 - e.powf(n)) / (1.0 - e)
        } else {
            n
        };
        (1.0 + e) * v_base * series
    } else {
        0.0
    };
    SPEED_MARGIN * (fall + kicks)
}

/// Whether the energy balance is checked at the end of step number `step`.
pub(crate) fn energy_due<D: Dim>(w: &World<D>, step: u64) -> bool {
    w.limits.energy_every > 0 && step.is_multiple_of(w.limits.energy_every) && w.nlist.valid
}

/// The energy balance after a step (the velocities were checked before): the base's
/// work is integrated every step, the balance checked every `energy_every` steps. With
/// a decomposition `dom`, the energies, the work and the grain count are summed over
/// the ranks, so that every rank takes the same decision.
pub fn balance<D: Dim>(w: &mut World<D>, mut dom: Option<&mut Slabs<D>>) -> Result<(), BlowUp> {
    // The energy balance: the base's power at the end of this step (the force stage
    // summed it), integrated over the step.
    let power = w.state.base_power_now;
    w.energy_input += 0.5 * (power + w.base_power) * w.dt;
    w.base_power = power;

    // (Right after a removal the list is stale and the elastic energy cannot be
    // counted; the check waits for the rebuild, on every rank.)
    let (e, input, n_free) = match dom.as_deref_mut() {
        None => {
            if !energy_due(w, w.steps) {
                return Ok(());
            }
            (
                w.mechanical_energy(),
                w.energy_input,
                w.grains.n_free() as f64,
            )
        }
        Some(d) => {
            let every = w.limits.energy_every;
            if every == 0 || !w.steps.is_multiple_of(every) {
                return Ok(());
            }
            let valid = w.nlist.valid;
            let mut v = [
                f64::from(u8::from(!valid)),
                if valid { d.local_energy(w) } else { 0.0 },
                w.energy_input,
                w.grains.n_free() as f64,
            ];
            d.sum(&mut v);
            if v[0] > 0.0 {
                return Ok(());
            }
            (v[1], v[2], v[3])
        }
    };
    let g = &w.grains;
    match w.energy_ref {
        None => {
            w.energy_ref = Some((w.time, e));
            w.energy_input = 0.0;
        }
        Some((_, e_ref)) => {
            let allowed = e_ref + input;
            // Tolerance relative to the energy scale, with a floor of one thousandth
            // of m g d per grain so a pile at rest is not flagged for round-off.
            let scale = e_ref.abs() + input.abs() + n_free;
            if e > allowed + w.limits.energy_tolerance * scale {
                let i = fastest(g);
                let b = BlowUp {
                    step: w.steps,
                    time: w.time,
                    grain: i.map(|i| g.id[i]),
                    position: i.map(|i| D::xyz(&g.pos[i])),
                    kind: BlowUpKind::EnergyGrowth {
                        reference: e_ref,
                        input,
                        now: e,
                    },
                };
                // Every rank found it: the report is the lowest rank's.
                return match dom {
                    Some(d) => d.agree(Err(b)),
                    None => Err(b),
                };
            }
            // Dissipation: growth is measured from the lowest balance reached.
            if e < allowed {
                w.energy_ref = Some((w.time, e));
                w.energy_input = 0.0;
            }
        }
    }
    Ok(())
}

/// The check of the final half-step's velocities (and of the half-step's positions):
/// reports the first free grain, by index, that is non-finite or faster than the limit,
/// when the integrator flagged one.
pub(crate) fn velocities<D: Dim>(w: &World<D>) -> Result<(), BlowUp> {
    let g = &w.grains;
    let n0 = g.n_static;
    let vmax2 = w.limits.max_speed * w.limits.max_speed;
    let bad_at = |i: usize| {
        let v2 = g.vel[i].norm2();
        v2.is_nan() || v2 > vmax2 || !g.pos[i].is_finite() || !g.omega[i].is_finite()
    };
    // The first offending grain by index, so the report does not depend on threads;
    // searched for only when the final half-step saw one.
    let per_task = w.par.grains_per_task;
    let bad = if !w.state.suspect {
        None
    } else if g.len() - n0 < 4 * per_task {
        (n0..g.len()).find(|&i| bad_at(i))
    } else {
        (n0..g.len())
            .into_par_iter()
            .with_min_len(per_task)
            .find_first(|&i| bad_at(i))
    };
    // A grain that failed as the next half-step gave a deferred final kick is found as
    // it is now, half a step on; should it have slowed below the limit meanwhile, the
    // fastest grain is the one reported.
    let bad = bad.or_else(|| w.state.synced_bad.then(|| fastest(g)).flatten());
    if let Some(i) = bad {
        let v2 = g.vel[i].norm2();
        let kind = if g.pos[i].is_finite() && v2.is_finite() && g.omega[i].is_finite() {
            BlowUpKind::Runaway {
                speed: v2.sqrt(),
                limit: w.limits.max_speed,
            }
        } else {
            BlowUpKind::NonFinite
        };
        return Err(BlowUp {
            step: w.steps,
            time: w.time,
            grain: Some(g.id[i]),
            position: Some(D::xyz(&g.pos[i])),
            kind,
        });
    }
    Ok(())
}

/// The fastest free grain, if there is one.
fn fastest<D: Dim>(g: &Grains<D>) -> Option<usize> {
    let (i, _) = (g.n_static..g.len())
        .map(|i| (i, g.vel[i].norm2()))
        .fold((usize::MAX, -1.0), |a, b| if b.1 > a.1 { b } else { a });
    (i != usize::MAX).then_some(i)
}
