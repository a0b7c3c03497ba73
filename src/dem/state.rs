//! The complete state of a [`World`] as plain bytes, for checkpoints of a run: read
//! back, the world continues bit for bit as if it had never stopped.
//!
//! Everything a later step reads is written: the grain store in its order (Morton
//! layout and layout counter included), the Verlet list with its contact history and
//! build positions, the near list and each force block's near pairs, the drive (a live
//! change included), the clock and step count, the removed grains, the energy balance
//! and the flags the stages pass to the next step (`StepState` in world.rs). Left
//! out are what only speed or the wall clock depends on: stage timers, block costs,
//! scratch, the thread split of [`super::world::Parallelism`]. A world is encoded at a
//! step boundary with its velocities whole ([`World::sync_kick`]).
//!
//! The encoding is versioned by [`WORLD_STATE_VERSION`]; the file around it (magic,
//! identity, checksum, atomic write) is `io::checkpoint`'s.

use super::codec::{CodecError, Dec, Enc};
use super::contact::{ContactLaw, CoulombNormal, LawVariant, SlipRule};
use super::dim::Dim;
use super::grains::{Grains, Kind};
use super::neighbours::{NearList, NeighbourList};
use super::world::{BlockScratch, CheckLimits, StepState, World};

/// Version of the world's encoding; bumped with any change to it.
pub const WORLD_STATE_VERSION: u32 = 2;

fn encode_grains<D: Dim>(g: &Grains<D>, e: &mut Enc) {
    e.u32s(&g.id);
    e.vs::<D>(&g.pos);
    e.vs::<D>(&g.vel);
    e.ws::<D>(&g.omega);
    e.vs::<D>(&g.force);
    e.ws::<D>(&g.torque);
    e.f64s(&g.radius);
    e.f64s(&g.mass);
    e.f64s(&g.inv_mass);
    e.f64s(&g.inv_inertia);
    e.usize(g.n_static);
    e.vs::<D>(&g.home);
    e.seq(&g.static_kind, |e, k| {
        e.u8(match k {
            Kind::Free => 0,
            Kind::Base => 1,
            Kind::Fixed => 2,
        })
    });
    e.u64(g.layout);
}

fn decode_grains<D: Dim>(d: &mut Dec) -> Result<Grains<D>, CodecError> {
    let g = Grains {
        id: d.u32s()?,
        pos: d.vs::<D>()?,
        vel: d.vs::<D>()?,
        omega: d.ws::<D>()?,
        force: d.vs::<D>()?,
        torque: d.ws::<D>()?,
        radius: d.f64s()?,
        mass: d.f64s()?,
        inv_mass: d.f64s()?,
        inv_inertia: d.f64s()?,
        n_static: d.usize()?,
        home: d.vs::<D>()?,
        static_kind: d.seq(|d| match d.u8()? {
            0 => Ok(Kind::Free),
            1 => Ok(Kind::Base),
            2 => Ok(Kind::Fixed),
            k => Err(CodecError(format!("unknown grain kind {k}"))),
        })?,
        layout: d.u64()?,
    };
    let n = g.id.len();
    let lens = [
        g.pos.len(),
        g.vel.len(),
        g.omega.len(),
        g.force.len(),
        g.torque.len(),
        g.radius.len(),
        g.mass.len(),
        g.inv_mass.len(),
        g.inv_inertia.len(),
    ];
    if lens.iter().any(|&l| l != n)
        || g.n_static > n
        || g.home.len() != g.n_static
        || g.static_kind.len() != g.n_static
    {
        return Err(CodecError(
            "grain store: the arrays differ in length".into(),
        ));
    }
    Ok(g)
}

/// Appends the world's state to `e`.
pub fn encode<D: Dim>(w: &World<D>, e: &mut Enc) {
    assert!(
        !w.kick_pending(),
        "a world is checkpointed with its velocities whole (World::sync_kick)"
    );
    e.u32(WORLD_STATE_VERSION);
    e.u32(D::D as u32);
    encode_grains(&w.grains, e);
    w.nlist.encode(e);
    w.near.encode(e);
    for x in [w.law.kn, w.law.kt, w.law.eta_n, w.law.mu, w.dt] {
        e.f64(x);
    }
    let v = w.law.variant;
    e.bool(v.slip == SlipRule::Freeze);
    e.bool(v.coulomb == CoulombNormal::Elastic);
    e.bool(v.no_attraction);
    e.v::<D>(&w.gravity);
    w.drive.encode(e);
    e.opt(&w.edge, |e, x| e.f64(*x));
    e.f64(w.time);
    e.u64(w.steps);
    e.seq(&w.removed, |e, (id, t)| {
        e.u32(*id);
        e.f64(*t);
    });
    let l = &w.limits;
    e.f64(l.max_overlap);
    e.u64(l.energy_every);
    e.f64(l.energy_tolerance);
    e.f64(l.max_speed);
    e.usize(w.force_block);
    e.u64(w.sort_every);
    e.f64(w.last_max_overlap);
    e.opt(&w.energy_ref, |e, (t, en)| {
        e.f64(*t);
        e.f64(*en);
    });
    e.f64(w.energy_input);
    e.f64(w.base_power);
    e.seq(&w.blocks, |e, b| {
        e.seq(&b.near, |e, (i, k)| {
            e.u32(*i);
            e.u32(*k);
        })
    });
    let s = &w.state;
    e.f64(s.base_power_now);
    e.bool(s.primed);
    e.opt(&s.moved2, |e, x| e.f64(*x));
    e.opt(&s.near_moved2, |e, x| e.f64(*x));
    for f in [
        s.near_stale,
        s.suspect,
        s.kick_pending,
        s.synced_bad,
        s.forces_reset,
    ] {
        e.bool(f);
    }
    e.opt(&s.leaving, |e, x| e.usize(*x));
}

/// Reads a world written by [`encode`] for dimension `D`.
pub fn decode<D: Dim>(d: &mut Dec) -> Result<World<D>, CodecError> {
    let version = d.u32()?;
    if version != WORLD_STATE_VERSION {
        return Err(CodecError(format!(
            "world state version {version}, this heapflow reads version {WORLD_STATE_VERSION}"
        )));
    }
    let dim = d.u32()?;
    if dim as usize != D::D {
        return Err(CodecError(format!(
            "the state is of a {dim}D world, the scene is {}D",
            D::D
        )));
    }
    let grains = decode_grains::<D>(d)?;
    grains.check().map_err(CodecError)?;
    let nlist = NeighbourList::<D>::decode(d)?;
    let near = NearList::<D>::decode(d)?;
    let mut law = ContactLaw {
        kn: d.f64()?,
        kt: d.f64()?,
        eta_n: d.f64()?,
        mu: d.f64()?,
        variant: LawVariant::default(),
    };
    let dt = d.f64()?;
    if d.bool()? {
        law.variant.slip = SlipRule::Freeze;
    }
    if d.bool()? {
        law.variant.coulomb = CoulombNormal::Elastic;
    }
    law.variant.no_attraction = d.bool()?;
    let mut w = World::new(grains, law, dt, nlist.skin);
    w.nlist = nlist;
    w.near = near;
    w.gravity = d.v::<D>()?;
    w.drive = super::base::Drive::decode(d)?;
    w.edge = d.opt(|d| d.f64())?;
    w.time = d.f64()?;
    w.steps = d.u64()?;
    w.removed = d.seq(|d| Ok((d.u32()?, d.f64()?)))?;
    w.limits = CheckLimits {
        max_overlap: d.f64()?,
        energy_every: d.u64()?,
        energy_tolerance: d.f64()?,
        max_speed: d.f64()?,
    };
    w.force_block = d.usize()?;
    w.sort_every = d.u64()?;
    w.last_max_overlap = d.f64()?;
    w.energy_ref = d.opt(|d| Ok((d.f64()?, d.f64()?)))?;
    w.energy_input = d.f64()?;
    w.base_power = d.f64()?;
    w.blocks = d.seq(|d| {
        Ok(BlockScratch {
            near: d.seq(|d| Ok((d.u32()?, d.u32()?)))?,
            ..BlockScratch::default()
        })
    })?;
    w.state = StepState {
        base_power_now: d.f64()?,
        primed: d.bool()?,
        moved2: d.opt(|d| d.f64())?,
        near_moved2: d.opt(|d| d.f64())?,
        near_stale: d.bool()?,
        suspect: d.bool()?,
        kick_pending: d.bool()?,
        synced_bad: d.bool()?,
        forces_reset: d.bool()?,
        leaving: d.opt(|d| d.usize())?,
    };
    Ok(w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::dim::{Dim2, Dim3, Quantity};
    use crate::dem::grains::GrainInit;

    /// A small heap on a driven base, stepped `n` steps.
    fn heap<D: Dim>(n: u64) -> World<D> {
        let mut init = crate::dem::base::base_grains::<D>(6.0, 0);
        let first = init.len() as u32;
        let mut k = 0;
        for a in 0..8 {
            for b in 0..(if D::D == 3 { 3 } else { 1 }) {
                for c in 0..4 {
                    init.push(GrainInit {
                        id: first + k,
                        pos: D::vec(
                            -3.0 + 0.9 * a as f64 + 0.05 * c as f64,
                            -1.0 + 0.95 * b as f64,
                            0.8 + 0.97 * c as f64,
                        ),
                        vel: D::V::zero(),
                        omega: D::W::zero(),
                        diameter: 0.8 + 0.02 * (k % 7) as f64,
                        kind: Kind::Free,
                    });
                    k += 1;
                }
            }
        }
        let law = ContactLaw {
            kn: 2e5,
            kt: 2e5 * 2.0 / 7.0,
            eta_n: 30.0,
            mu: 0.5,
            variant: Default::default(),
        };
        let mut w = World::new(Grains::new(&init), law, 1e-3, 0.3);
        w.edge = Some(5.0);
        w.sort_every = 37;
        w.start_drive(0.05, 2.0 * std::f64::consts::PI * 3.0, 0.1);
        for _ in 0..n {
            w.step_deferring_kick().unwrap();
        }
        w.sync_kick().unwrap();
        w
    }

    fn bits<D: Dim>(w: &World<D>) -> Vec<u8> {
        let mut e = Enc::default();
        encode(w, &mut e);
        e.0
    }

    fn continues_bit_for_bit<D: Dim>() {
        let mut a = heap::<D>(300);
        let bytes = bits(&a);
        let mut d = Dec::new(&bytes);
        let mut b = decode::<D>(&mut d).unwrap();
        d.end().unwrap();
        assert_eq!(bits(&b), bytes, "decode then encode gives the same bytes");
        for _ in 0..700 {
            a.step_deferring_kick().unwrap();
            b.step_deferring_kick().unwrap();
        }
        a.sync_kick().unwrap();
        b.sync_kick().unwrap();
        assert!(
            a.steps == 1000 && a.nlist.builds > 1,
            "the lists were rebuilt"
        );
        assert_eq!(
            bits(&a),
            bits(&b),
            "{}D: the worlds differ after 700 steps",
            D::D
        );
    }

    #[test]
    fn a_decoded_world_continues_bit_for_bit_2d() {
        continues_bit_for_bit::<Dim2>();
    }

    #[test]
    fn a_decoded_world_continues_bit_for_bit_3d() {
        continues_bit_for_bit::<Dim3>();
    }

    #[test]
    fn truncated_or_other_dimension_state_is_refused() {
        let bytes = bits(&heap::<Dim2>(10));
        let err = decode::<Dim2>(&mut Dec::new(&bytes[..bytes.len() - 3])).unwrap_err();
        assert!(err.0.contains("truncated"), "{err}");
        let err = decode::<Dim3>(&mut Dec::new(&bytes)).unwrap_err();
        assert!(err.0.contains("2D world"), "{err}");
    }

    #[test]
    fn a_state_with_an_impossible_grain_is_refused() {
        let good = heap::<Dim2>(10);
        let refused = |edit: &dyn Fn(&mut World<Dim2>)| {
            let mut w = good.clone();
            edit(&mut w);
            decode::<Dim2>(&mut Dec::new(&bits(&w))).unwrap_err().0
        };
        let n = good.grains.n_static + 1;
        assert!(refused(&|w| w.grains.radius[n] = -0.4).contains("diameter -0.8"));
        assert!(refused(&|w| w.grains.radius[n] = 0.0).contains("diameter 0"));
        assert!(refused(&|w| w.grains.id[n] = w.grains.id[n + 1]).contains("used twice"));
        assert!(
            refused(&|w| w.grains.pos[n].x = f64::INFINITY).contains("position that is not finite")
        );
        // A length field that claims more than the rest of the state holds.
        let mut bytes = bits(&good);
        bytes[8..16].copy_from_slice(&(1u64 << 62).to_le_bytes());
        let err = decode::<Dim2>(&mut Dec::new(&bytes)).unwrap_err().0;
        assert!(err.contains("exceeds the"), "{err}");
    }
}
