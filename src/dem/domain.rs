//! Domain decomposition of a [`World`] over the ranks of a [`Comm`]: slabs along x.
//!
//! Each rank owns the free grains whose centre lies in its slab `[cuts[r], cuts[r+1])`
//! and keeps, as static grains after the scene's own (base, obstacles), copies of the
//! neighbours' grains within the ghost band of its slab: the ghosts. A ghost is a static
//! grain of kind `Fixed` whose position, velocity and spin are overwritten from its
//! owner after every drift ([`Slabs::after_drift`]), so the force stage sees the pairs
//! across the cut as the owner does and adds their force to the owned grain only (static
//! grains are never integrated, and static pairs are never listed).
//!
//! The ghost set and ownership change only at a repartition, which all ranks run
//! together whenever any rank's neighbour list needs a rebuild (the largest displacement
//! is reduced over the ranks, so no grain moves more than skin/2 between two). Grains
//! that left their slab then migrate to the neighbour with their contact history, keyed
//! by stable grain ids. A grain removed at the rim by its owner is parked on the other
//! ranks (radius 0: it touches nothing) until the next repartition drops it.
//!
//! The checks agree over the ranks: a blow-up found on any rank is sent to all
//! ([`Slabs::agree`]), the energy balance sums every rank's share (a pair with a ghost
//! counts half on each of its two ranks). The slabs are cut once, at the start, by the
//! free grains per 1 d column of x (the cost measure: the force stage's work follows the
//! grain count), so that a dense cone and its sparse rim share the work evenly.

use super::codec::{Dec, Enc, fnv1a};
use super::dim::{Dim, Quantity};
use super::grains::{Grains, Kind};
use super::neighbours::HistoryEntry;
use super::world::{BlowUp, BlowUpKind, World};
use crate::par::comm::Comm;
use std::time::{Duration, Instant};

/// Width of the columns whose free-grain counts cut the slabs [d].
pub const COLUMN: f64 = 1.0;

/// Extra band kept of the scene's static grains beyond the ghost band [d]: covers the
/// drive's reach, which the base pairs' cut-off adds (the scenes' amplitudes are below
/// 0.1 d).
pub const STATIC_EXTRA: f64 = 1.0;

/// What the decomposition's communication cost.
#[derive(Clone, Copy, Debug, Default)]
pub struct CommStats {
    /// Bytes this rank sent (halo, migration, reductions, gathers).
    pub bytes: u64,
    /// Wall time in the communication calls [s].
    pub time: Duration,
    /// Repartitions (migrations) run.
    pub repartitions: u64,
    /// Ghost refreshes (one per step).
    pub refreshes: u64,
}

/// One grain as sent between ranks.
#[derive(Clone, Copy, Debug)]
pub struct Rec<D: Dim> {
    /// Stable id.
    pub id: u32,
    /// Position [d].
    pub pos: D::V,
    /// Velocity [sqrt(g d)].
    pub vel: D::V,
    /// Angular velocity [sqrt(g/d)].
    pub omega: D::W,
    /// Force [m g].
    pub force: D::V,
    /// Torque [m g d].
    pub torque: D::W,
    /// Radius [d].
    pub radius: f64,
    /// Mass [m].
    pub mass: f64,
    /// 1 / mass.
    pub inv_mass: f64,
    /// 1 / moment of inertia.
    pub inv_inertia: f64,
}

impl<D: Dim> Rec<D> {
    fn of(g: &Grains<D>, i: usize) -> Self {
        Rec {
            id: g.id[i],
            pos: g.pos[i],
            vel: g.vel[i],
            omega: g.omega[i],
            force: g.force[i],
            torque: g.torque[i],
            radius: g.radius[i],
            mass: g.mass[i],
            inv_mass: g.inv_mass[i],
            inv_inertia: g.inv_inertia[i],
        }
    }

    fn put(&self, e: &mut Enc) {
        e.u32(self.id);
        e.v::<D>(&self.pos);
        e.v::<D>(&self.vel);
        e.w::<D>(&self.omega);
        e.v::<D>(&self.force);
        e.w::<D>(&self.torque);
        e.f64(self.radius);
        e.f64(self.mass);
        e.f64(self.inv_mass);
        e.f64(self.inv_inertia);
    }

    fn get(d: &mut Dec) -> Self {
        let bad = "a grain record from another rank";
        Rec {
            id: d.u32().expect(bad),
            pos: d.v::<D>().expect(bad),
            vel: d.v::<D>().expect(bad),
            omega: d.w::<D>().expect(bad),
            force: d.v::<D>().expect(bad),
            torque: d.w::<D>().expect(bad),
            radius: d.f64().expect(bad),
            mass: d.f64().expect(bad),
            inv_mass: d.f64().expect(bad),
            inv_inertia: d.f64().expect(bad),
        }
    }

    fn push(&self, g: &mut Grains<D>) {
        g.id.push(self.id);
        g.pos.push(self.pos);
        g.vel.push(self.vel);
        g.omega.push(self.omega);
        g.force.push(self.force);
        g.torque.push(self.torque);
        g.radius.push(self.radius);
        g.mass.push(self.mass);
        g.inv_mass.push(self.inv_mass);
        g.inv_inertia.push(self.inv_inertia);
    }
}

/// A scene static grain (base or obstacle) with its rest position and kind.
#[derive(Clone, Copy, Debug)]
struct StaticRec<D: Dim> {
    rec: Rec<D>,
    home: D::V,
    kind: Kind,
}

/// A world's share of the grains on this rank, and how to talk to the others.
pub struct Slabs<D: Dim> {
    comm: Box<dyn Comm>,
    rank: usize,
    size: usize,
    /// Rank r owns the free grains with `cuts[r] <= x < cuts[r + 1]` [d].
    pub cuts: Vec<f64>,
    /// Ghost band [d]: two largest radii and the Verlet skin, the pair cut-off.
    pub band: f64,
    /// The scene's static grains on this rank (indices `0..n_scene_static`).
    n_scene_static: usize,
    /// Ghosts from the lower and the upper neighbour, after the scene's statics.
    ghosts: (usize, usize),
    /// Ids of the owned grains sent as ghosts to the lower and to the upper neighbour.
    send: (Vec<u32>, Vec<u32>),
    /// Store index of each owned free grain by id (`u32::MAX`: not owned here), valid
    /// for the store layout and length in `index_stamp`.
    index: Vec<u32>,
    index_stamp: Option<(u64, usize)>,
    /// The neighbour list's build count expected after the last repartition: another
    /// means a rank rebuilt on its own, and the next step repartitions.
    builds_after: u64,
    /// Every static grain of the scene (for gathering the whole world on rank 0).
    all_statics: Vec<StaticRec<D>>,
    /// Rank 0's gathered copy of all grains for the instruments (statics, then the free
    /// grains by id).
    mirror: Option<Grains<D>>,
    /// Communication counters.
    pub stats: CommStats,
}

impl<D: Dim> std::fmt::Debug for Slabs<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Slabs")
            .field("rank", &self.rank)
            .field("size", &self.size)
            .field("cuts", &self.cuts)
            .field("band", &self.band)
            .finish()
    }
}

/// Whether `x` [d] is in `[lo, hi)`.
fn inside(x: f64, lo: f64, hi: f64) -> bool {
    x >= lo && x < hi
}

/// The x coordinate [d].
fn x_of<D: Dim>(v: &D::V) -> f64 {
    D::comp(v, 0)
}

/// Cuts `xs` [d] into `n` slabs of equal count by 1 d columns from `x0` [d]: the n - 1
/// inner cut positions [d].
pub fn cost_cuts(xs: &[f64], n: usize) -> Vec<f64> {
    let x0 = xs.iter().copied().fold(f64::INFINITY, f64::min).floor();
    let x1 = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if xs.is_empty() || n < 2 {
        return Vec::new();
    }
    let columns = (((x1 - x0) / COLUMN).floor() as usize + 1).max(1);
    let mut count = vec![0u64; columns];
    for &x in xs {
        count[(((x - x0) / COLUMN).floor() as usize).min(columns - 1)] += 1;
    }
    let total = xs.len() as f64;
    let mut cuts = Vec::with_capacity(n - 1);
    let mut sum = 0u64;
    for (c, &k) in count.iter().enumerate() {
        sum += k;
        // A cut after this column for every share of the total it completes.
        while cuts.len() < n - 1 && sum as f64 >= total * (cuts.len() + 1) as f64 / n as f64 {
            cuts.push(x0 + (c + 1) as f64 * COLUMN);
        }
    }
    cuts
}

impl<D: Dim> Slabs<D> {
    /// Splits the whole world `w`, the same on every rank, into this rank's share.
    /// `fingerprint` identifies the scene and options; ranks whose scene or pile differ
    /// are refused, as is a pile too narrow for the ranks (every slab between two
    /// others must be at least the ghost band wide).
    pub fn split(
        mut comm: Box<dyn Comm>,
        w: &mut World<D>,
        fingerprint: u64,
    ) -> Result<Self, String> {
        let (rank, size) = (comm.rank(), comm.size());
        let g = &w.grains;
        // The same scene on every rank: its fingerprint and the pile's state.
        let mut e = Enc::default();
        e.u64(fingerprint);
        e.u32s(&g.id);
        e.vs::<D>(&g.pos);
        e.f64s(&g.radius);
        let mine = fnv1a(&e.0);
        let all = comm.all_gather(&mine.to_le_bytes());
        let hash = |b: &Vec<u8>| u64::from_le_bytes(b[..8].try_into().expect("8 bytes"));
        if let Some((r, h)) = all
            .iter()
            .map(hash)
            .enumerate()
            .find(|&(_, h)| h != hash(&all[0]))
        {
            return Err(format!(
                "ranks disagree on the scene: rank {r}'s scene and pile (fingerprint \
                 {h:016x}) differ from rank 0's ({:016x}); start every rank with the same \
                 scene file, options and pile",
                hash(&all[0])
            ));
        }
        let n0 = g.n_static;
        let band = 2.0 * g.max_radius() + w.nlist.skin + 1e-9;
        let xs: Vec<f64> = g.pos[n0..].iter().map(x_of::<D>).collect();
        let inner = cost_cuts(&xs, size);
        let (x_lo, x_hi) = (
            xs.iter().copied().fold(f64::INFINITY, f64::min),
            xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
        let narrow = inner.len() != size - 1
            || inner.windows(2).any(|c| c[1] - c[0] < band)
            || inner.first().is_some_and(|&c| c - x_lo < band)
            || inner.last().is_some_and(|&c| x_hi - c < band);
        if narrow {
            return Err(format!(
                "the pile cannot be cut into {size} slabs along x: it is {:.1} d wide \
                 ({} free grains), and every slab must hold grains over at least the \
                 ghost band of {band:.2} d (two grain diameters and the Verlet skin); run \
                 on fewer ranks (mpirun -np)",
                x_hi - x_lo,
                xs.len()
            ));
        }
        let mut cuts = vec![f64::NEG_INFINITY];
        cuts.extend(inner);
        cuts.push(f64::INFINITY);
        let (lo, hi) = (cuts[rank], cuts[rank + 1]);
        let all_statics: Vec<StaticRec<D>> = (0..n0)
            .map(|i| StaticRec {
                rec: Rec::of(g, i),
                home: g.home[i],
                kind: g.static_kind[i],
            })
            .collect();
        let reach = band + STATIC_EXTRA.max(w.drive.reach());
        let statics: Vec<StaticRec<D>> = all_statics
            .iter()
            .filter(|s| inside(x_of::<D>(&s.home), lo - reach, hi + reach))
            .copied()
            .collect();
        let recs = |r: std::ops::Range<f64>| -> Vec<Rec<D>> {
            (n0..g.len())
                .filter(|&i| inside(x_of::<D>(&g.pos[i]), r.start, r.end))
                .map(|i| Rec::of(g, i))
                .collect()
        };
        let owned = recs(lo..hi);
        let below = if rank > 0 {
            recs(lo - band..lo)
        } else {
            Vec::new()
        };
        let above = if rank + 1 < size {
            recs(hi..hi + band)
        } else {
            Vec::new()
        };
        let id_cap = g.id.iter().copied().max().map_or(0, |m| m as usize + 1);
        let mut s = Slabs {
            comm,
            rank,
            size,
            cuts,
            band,
            n_scene_static: statics.len(),
            ghosts: (0, 0),
            send: (Vec::new(), Vec::new()),
            index: vec![u32::MAX; id_cap],
            index_stamp: None,
            builds_after: 0,
            all_statics,
            mirror: None,
            stats: CommStats::default(),
        };
        w.nlist.invalidate(&w.grains);
        s.send = s.sends(&owned);
        s.install(w, statics, &below, &above, owned);
        // Priming builds the list once; a loaded (primed) world builds at its first step.
        s.builds_after = w.nlist.builds + u64::from(!w.state.primed);
        Ok(s)
    }

    /// This rank.
    pub fn rank(&self) -> usize {
        self.rank
    }

    /// Number of ranks.
    pub fn size(&self) -> usize {
        self.size
    }

    /// The ghosts' index range in the store.
    pub fn ghost_range(&self) -> std::ops::Range<usize> {
        self.n_scene_static..self.n_scene_static + self.ghosts.0 + self.ghosts.1
    }

    /// Ids of the grains in `owned` that the neighbours need as ghosts: (lower, upper).
    fn sends(&self, owned: &[Rec<D>]) -> (Vec<u32>, Vec<u32>) {
        let (lo, hi) = (self.cuts[self.rank], self.cuts[self.rank + 1]);
        let pick = |f: &dyn Fn(f64) -> bool| -> Vec<u32> {
            owned
                .iter()
                .filter(|r| f(x_of::<D>(&r.pos)))
                .map(|r| r.id)
                .collect()
        };
        let lower = if self.rank > 0 {
            pick(&|x| x < lo + self.band)
        } else {
            Vec::new()
        };
        let upper = if self.rank + 1 < self.size {
            pick(&|x| x >= hi - self.band)
        } else {
            Vec::new()
        };
        (lower, upper)
    }

    /// Replaces the world's store by the scene statics, the ghosts and the owned grains;
    /// the contact history is carried by id (the caller invalidated the list).
    fn install(
        &mut self,
        w: &mut World<D>,
        statics: Vec<StaticRec<D>>,
        below: &[Rec<D>],
        above: &[Rec<D>],
        owned: Vec<Rec<D>>,
    ) {
        let mut g = Grains::<D>::new(&[]);
        g.layout = w.grains.layout + 1;
        for s in &statics {
            s.rec.push(&mut g);
            g.home.push(s.home);
            g.static_kind.push(s.kind);
        }
        for r in below.iter().chain(above) {
            let mut r = *r;
            r.inv_mass = 0.0;
            r.inv_inertia = 0.0;
            r.force = w.gravity * r.mass;
            r.torque = D::W::zero();
            r.push(&mut g);
            g.home.push(r.pos);
            g.static_kind.push(Kind::Fixed);
        }
        g.n_static = g.id.len();
        for r in &owned {
            r.push(&mut g);
        }
        self.n_scene_static = statics.len();
        self.ghosts = (below.len(), above.len());
        w.grains = g;
        self.index_stamp = None;
        // The stages' hand-overs refer to the old indices.
        w.state.moved2 = None;
        w.state.near_moved2 = None;
        w.state.near_stale = true;
        w.state.leaving = super::step::boundary::exits(w).and_then(|lim| {
            let g = &w.grains;
            (g.n_static..g.len()).find(|&i| super::step::boundary::past::<D>(&g.pos[i], lim))
        });
    }

    fn refresh_index(&mut self, g: &Grains<D>) {
        let stamp = (g.layout, g.len());
        if self.index_stamp == Some(stamp) {
            return;
        }
        self.index.fill(u32::MAX);
        for i in g.n_static..g.len() {
            self.index[g.id[i] as usize] = i as u32;
        }
        self.index_stamp = Some(stamp);
    }

    /// Runs `f` as communication: counts its time and the bytes sent.
    fn timed<T>(&mut self, bytes: usize, f: impl FnOnce(&mut dyn Comm) -> T) -> T {
        let t0 = Instant::now();
        let r = f(&mut *self.comm);
        self.stats.time += t0.elapsed();
        self.stats.bytes += bytes as u64;
        r
    }

    /// After the drift of a step: refreshes the ghosts from their owners, agrees on the
    /// neighbour check over the ranks, and repartitions (migrating grains with their
    /// history, taking new ghosts) when any rank needs its list rebuilt.
    pub fn after_drift(&mut self, w: &mut World<D>) {
        self.stats.refreshes += 1;
        self.refresh_index(&w.grains);
        let pack = |ids: &[u32], g: &Grains<D>, index: &[u32]| -> Vec<u8> {
            let mut e = Enc::default();
            for &id in ids {
                match index[id as usize] {
                    u32::MAX => e.u8(0),
                    i => {
                        let i = i as usize;
                        e.u8(1);
                        e.v::<D>(&g.pos[i]);
                        e.v::<D>(&g.vel[i]);
                        e.w::<D>(&g.omega[i]);
                    }
                }
            }
            e.0
        };
        let (to_lo, to_hi) = (
            pack(&self.send.0, &w.grains, &self.index),
            pack(&self.send.1, &w.grains, &self.index),
        );
        let bytes = to_lo.len() + to_hi.len();
        let (from_lo, from_hi) = self.timed(bytes, |c| c.shift(&to_lo, &to_hi));
        let n = w.grains.len();
        let first = self.n_scene_static;
        let g = &mut w.grains;
        let mut k = first;
        for (buf, count) in [(&from_lo, self.ghosts.0), (&from_hi, self.ghosts.1)] {
            let mut d = Dec::new(buf);
            for _ in 0..count {
                let bad = "a ghost update from another rank";
                if d.u8().expect(bad) == 1 {
                    g.pos[k] = d.v::<D>().expect(bad);
                    g.vel[k] = d.v::<D>().expect(bad);
                    g.omega[k] = d.w::<D>().expect(bad);
                    g.home[k] = g.pos[k];
                } else {
                    // Its owner removed it at the rim: it touches nothing from now on.
                    g.radius[k] = 0.0;
                    g.vel[k] = D::V::zero();
                    g.omega[k] = D::W::zero();
                }
                k += 1;
            }
        }
        // The ghosts' moves count in the checks of both lists, as the owned grains'.
        let ghosts = first..k;
        let moved_since = |at: Option<&[D::V]>| {
            at.map(|at| {
                ghosts
                    .clone()
                    .map(|i| (w.grains.pos[i] - at[i]).norm2())
                    .fold(0.0, f64::max)
            })
        };
        let ghost_verlet = moved_since(w.nlist.build_positions(n));
        let ghost_near = moved_since(w.near.build_positions(n));
        let near = w
            .state
            .near_moved2
            .or_else(|| w.near.max_displacement2(&w.grains));
        w.state.near_moved2 = near.map(|m| m.max(ghost_near.unwrap_or(0.0)));
        let own = w
            .state
            .moved2
            .or_else(|| near.and_then(|m| w.near.verlet_bound2(w.nlist.builds, m)))
            .or_else(|| {
                w.nlist
                    .measured_displacement2(&w.grains, w.par.grains_per_task)
            });
        let sort_due = w.sort_every > 0 && w.steps.is_multiple_of(w.sort_every);
        let rebuild_here = !w.nlist.valid || w.nlist.builds != self.builds_after || sort_due;
        let mut v = [
            own.unwrap_or(0.0).max(ghost_verlet.unwrap_or(0.0)),
            f64::from(u8::from(rebuild_here || own.is_none())),
        ];
        self.timed(16, |c| c.max(&mut v));
        let lim = 0.5 * w.nlist.skin;
        if v[1] > 0.0 || v[0] > lim * lim {
            self.repartition(w);
        } else {
            w.state.moved2 = Some(v[0]);
        }
    }

    /// Moves the grains that left this slab to the neighbours with their contact
    /// history, and takes the ghosts anew. All ranks call it together.
    fn repartition(&mut self, w: &mut World<D>) {
        self.stats.repartitions += 1;
        w.nlist.invalidate(&w.grains);
        let history = w.nlist.take_pending();
        let g = &w.grains;
        let (lo, hi) = (self.cuts[self.rank], self.cuts[self.rank + 1]);
        // Where each owned grain goes: 0 stays, 1 lower, 2 upper.
        let mut dest = vec![0u8; self.index.len()];
        let mut stay = Vec::with_capacity(g.n_free());
        let (mut out_lo, mut out_hi) = (Vec::new(), Vec::new());
        for i in g.n_static..g.len() {
            let x = x_of::<D>(&g.pos[i]);
            let r = Rec::of(g, i);
            if x < lo && self.rank > 0 {
                dest[r.id as usize] = 1;
                out_lo.push(r);
            } else if x >= hi && self.rank + 1 < self.size {
                dest[r.id as usize] = 2;
                out_hi.push(r);
            } else {
                stay.push(r);
            }
        }
        let pack = |recs: &[Rec<D>], to: u8| -> Vec<u8> {
            let mut e = Enc::default();
            e.usize(recs.len());
            recs.iter().for_each(|r| r.put(&mut e));
            let theirs: Vec<&HistoryEntry<D>> = history
                .iter()
                .filter(|h| {
                    dest[(h.key >> 32) as usize] == to || dest[(h.key & 0xffff_ffff) as usize] == to
                })
                .collect();
            e.usize(theirs.len());
            for h in theirs {
                e.u64(h.key);
                e.v::<D>(&h.u);
            }
            e.0
        };
        let (a, b) = (pack(&out_lo, 1), pack(&out_hi, 2));
        let (from_lo, from_hi) = self.timed(a.len() + b.len(), |c| c.shift(&a, &b));
        let mut owned = stay;
        let mut carried: Vec<HistoryEntry<D>> = Vec::new();
        for buf in [&from_lo, &from_hi] {
            if buf.is_empty() {
                continue;
            }
            let mut d = Dec::new(buf);
            let bad = "migrating grains from another rank";
            let n = d.usize().expect(bad);
            owned.extend((0..n).map(|_| Rec::<D>::get(&mut d)));
            let nh = d.usize().expect(bad);
            for _ in 0..nh {
                carried.push(HistoryEntry {
                    key: d.u64().expect(bad),
                    u: d.v::<D>().expect(bad),
                });
            }
        }
        // The ghosts of the new ownership.
        self.send = self.sends(&owned);
        self.refresh_index_of(&owned);
        let pack_ghosts = |ids: &[u32], index: &[u32]| -> Vec<u8> {
            let mut e = Enc::default();
            for &id in ids {
                owned[index[id as usize] as usize].put(&mut e);
            }
            e.0
        };
        let (a, b) = (
            pack_ghosts(&self.send.0, &self.index),
            pack_ghosts(&self.send.1, &self.index),
        );
        let (from_lo, from_hi) = self.timed(a.len() + b.len(), |c| c.shift(&a, &b));
        let unpack = |buf: &[u8]| -> Vec<Rec<D>> {
            let mut d = Dec::new(buf);
            let mut v = Vec::new();
            while d.position() < buf.len() {
                v.push(Rec::get(&mut d));
            }
            v
        };
        let (below, above) = (unpack(&from_lo), unpack(&from_hi));
        let statics: Vec<StaticRec<D>> = (0..self.n_scene_static)
            .map(|i| StaticRec {
                rec: Rec::of(&w.grains, i),
                home: w.grains.home[i],
                kind: w.grains.static_kind[i],
            })
            .collect();
        self.install(w, statics, &below, &above, owned);
        // The owner's history first: for a pair both ranks kept, both are the same.
        carried.extend(history);
        carried.sort_by_key(|h| h.key);
        carried.dedup_by_key(|h| h.key);
        w.nlist.set_pending_history(carried);
        self.builds_after = w.nlist.builds + 1;
    }

    /// Points `index` at positions in `owned` (scratch for packing the ghosts).
    fn refresh_index_of(&mut self, owned: &[Rec<D>]) {
        self.index.fill(u32::MAX);
        for (k, r) in owned.iter().enumerate() {
            self.index[r.id as usize] = k as u32;
        }
        self.index_stamp = None;
    }

    /// The same result on every rank: the blow-up of the lowest rank that saw one.
    pub fn agree(&mut self, r: Result<(), BlowUp>) -> Result<(), BlowUp> {
        // One reduction per step says whether any rank failed; only then the reports.
        let mut any = [f64::from(u8::from(r.is_err()))];
        self.max(&mut any);
        if any[0] == 0.0 {
            return Ok(());
        }
        let mut e = Enc::default();
        if let Err(b) = &r {
            encode_blowup(b, &mut e);
        }
        let n = e.0.len();
        let all = self.timed(n, |c| c.all_gather(&e.0));
        match all.iter().find(|b| !b.is_empty()) {
            None => Ok(()),
            Some(b) => Err(decode_blowup(&mut Dec::new(b))),
        }
    }

    /// Element-wise sums over the ranks, in place.
    pub fn sum(&mut self, v: &mut [f64]) {
        self.timed(8 * v.len(), |c| c.sum(v));
    }

    /// Element-wise maxima over the ranks, in place.
    pub fn max(&mut self, v: &mut [f64]) {
        self.timed(8 * v.len(), |c| c.max(v));
    }

    /// This rank's share of the mechanical energy [m g d]: its grains' kinetic and
    /// potential energy, the springs of its pairs, half of each pair with a ghost (the
    /// ghost's owner counts the other half).
    pub fn local_energy(&self, w: &World<D>) -> f64 {
        let gh = self.ghost_range();
        let springs: f64 = w
            .touching()
            .map(|(i, j, k, d)| {
                let e = w.spring_energy(k, d);
                if gh.contains(&i) || gh.contains(&j) {
                    0.5 * e
                } else {
                    e
                }
            })
            .sum();
        w.grains.kinetic_energy() + w.grains.potential_energy(&w.gravity) + springs
    }

    /// Every rank's owned grains on rank 0, by id (`None` on the other ranks).
    fn gather_free(&mut self, w: &World<D>) -> Option<Vec<Rec<D>>> {
        let g = &w.grains;
        let mut e = Enc::default();
        (g.n_static..g.len()).for_each(|i| Rec::of(g, i).put(&mut e));
        let n = e.0.len();
        let all = self.timed(n, |c| c.gather(&e.0));
        if self.rank != 0 {
            return None;
        }
        let mut recs = Vec::new();
        for b in &all {
            let mut d = Dec::new(b);
            while d.position() < b.len() {
                recs.push(Rec::get(&mut d));
            }
        }
        recs.sort_by_key(|r| r.id);
        Some(recs)
    }

    /// All grains on rank 0, for the instruments: the scene's statics, then every free
    /// grain by id, in a store that keeps its layout while the grains are the same ones
    /// (`None` on the other ranks). All ranks call it together.
    pub fn mirror(&mut self, w: &World<D>) -> Option<&Grains<D>> {
        let recs = self.gather_free(w)?;
        let same = self.mirror.as_ref().is_some_and(|m| {
            m.n_free() == recs.len()
                && m.id[m.n_static..]
                    .iter()
                    .zip(&recs)
                    .all(|(a, r)| *a == r.id)
        });
        if !same {
            let layout = self.mirror.as_ref().map_or(0, |m| m.layout + 1);
            let mut g = self.statics_store();
            recs.iter().for_each(|r| r.push(&mut g));
            g.layout = layout;
            self.mirror = Some(g);
        } else if let Some(m) = &mut self.mirror {
            let n0 = m.n_static;
            for (k, r) in recs.iter().enumerate() {
                m.pos[n0 + k] = r.pos;
                m.vel[n0 + k] = r.vel;
                m.omega[n0 + k] = r.omega;
            }
        }
        self.mirror.as_ref()
    }

    fn statics_store(&self) -> Grains<D> {
        let mut g = Grains::<D>::new(&[]);
        for s in &self.all_statics {
            s.rec.push(&mut g);
            g.home.push(s.home);
            g.static_kind.push(s.kind);
        }
        g.n_static = g.id.len();
        g
    }

    /// The whole world on rank 0, as one process would hold it (`None` elsewhere): all
    /// grains, the free ones in the spatial order of [`super::layout`], the contact
    /// history of every pair, the removals of all ranks by time and id, the summed energy
    /// balance. Its list is rebuilt at its first step. All ranks call it together.
    pub fn gather_world(&mut self, w: &World<D>) -> Option<World<D>> {
        let mut e = Enc::default();
        let h = w.nlist.extract_history(&w.grains);
        e.usize(h.len());
        for x in &h {
            e.u64(x.key);
            e.v::<D>(&x.u);
        }
        e.usize(w.removed.len());
        for &(id, t) in &w.removed {
            e.u32(id);
            e.f64(t);
        }
        let mut sums = [w.energy_input, w.base_power];
        self.sum(&mut sums);
        let n = e.0.len();
        let all = self.timed(n, |c| c.gather(&e.0));
        let recs = self.gather_free(w)?;
        let (mut history, mut removed) = (Vec::new(), Vec::new());
        for b in &all {
            let mut d = Dec::new(b);
            let bad = "a rank's history and removals";
            for _ in 0..d.usize().expect(bad) {
                history.push(HistoryEntry {
                    key: d.u64().expect(bad),
                    u: d.v::<D>().expect(bad),
                });
            }
            for _ in 0..d.usize().expect(bad) {
                removed.push((d.u32().expect(bad), d.f64().expect(bad)));
            }
        }
        let mut g = self.statics_store();
        recs.iter().for_each(|r| r.push(&mut g));
        if let Some(order) = super::layout::spatial_order(&g, w.edge) {
            g.permute_free(&order);
        }
        history.sort_by_key(|h| h.key);
        history.dedup_by_key(|h| h.key);
        removed.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        let mut whole = World::new(g, w.law, w.dt, w.nlist.skin);
        whole.nlist.base_margin = w.nlist.base_margin;
        whole.nlist.set_pending_history(history);
        whole.gravity = w.gravity;
        whole.drive = w.drive;
        whole.edge = w.edge;
        whole.time = w.time;
        whole.steps = w.steps;
        whole.removed = removed;
        whole.limits = w.limits;
        whole.par = w.par;
        whole.force_block = w.force_block;
        whole.sort_every = w.sort_every;
        whole.energy_ref = w.energy_ref;
        whole.energy_input = sums[0];
        whole.base_power = sums[1];
        // The forces of the gathered state are whole (every owner's).
        whole.state.primed = w.state.primed;
        Some(whole)
    }

    /// The number of free grains on all ranks (every rank gets it).
    pub fn grains_on_disk(&mut self, w: &World<D>) -> usize {
        let mut v = [w.grains.n_free() as f64];
        self.sum(&mut v);
        v[0] as usize
    }

    /// The sum of `x` over the ranks (every rank gets it).
    pub fn total(&mut self, x: f64) -> f64 {
        let mut v = [x];
        self.sum(&mut v);
        v[0]
    }
}

fn encode_blowup(b: &BlowUp, e: &mut Enc) {
    e.u64(b.step);
    e.f64(b.time);
    e.opt(&b.grain, |e, g| e.u32(*g));
    e.opt(&b.position, |e, p| e.f64s(p));
    match &b.kind {
        BlowUpKind::NonFinite => e.u8(0),
        BlowUpKind::Overlap { overlap, other } => {
            e.u8(1);
            e.f64(*overlap);
            e.u32(*other);
        }
        BlowUpKind::EnergyGrowth {
            reference,
            input,
            now,
        } => {
            e.u8(2);
            e.f64s(&[*reference, *input, *now]);
        }
        BlowUpKind::Runaway { speed, limit } => {
            e.u8(3);
            e.f64s(&[*speed, *limit]);
        }
    }
}

fn decode_blowup(d: &mut Dec) -> BlowUp {
    let bad = "a blow-up report from another rank";
    let step = d.u64().expect(bad);
    let time = d.f64().expect(bad);
    let grain = d.opt(|d| d.u32()).expect(bad);
    let position = d
        .opt(|d| {
            let v = d.f64s()?;
            Ok([v[0], v[1], v[2]])
        })
        .expect(bad);
    let kind = match d.u8().expect(bad) {
        0 => BlowUpKind::NonFinite,
        1 => BlowUpKind::Overlap {
            overlap: d.f64().expect(bad),
            other: d.u32().expect(bad),
        },
        2 => {
            let v = d.f64s().expect(bad);
            BlowUpKind::EnergyGrowth {
                reference: v[0],
                input: v[1],
                now: v[2],
            }
        }
        _ => {
            let v = d.f64s().expect(bad);
            BlowUpKind::Runaway {
                speed: v[0],
                limit: v[1],
            }
        }
    };
    BlowUp {
        step,
        time,
        grain,
        position,
        kind,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cost_cuts_follow_the_grain_count_not_the_width() {
        // A dense middle: 90 grains in [0, 1), 10 spread over [1, 10).
        let mut xs: Vec<f64> = (0..90).map(|k| k as f64 / 90.0).collect();
        xs.extend((0..10).map(|k| 1.0 + k as f64 * 0.9));
        assert_eq!(cost_cuts(&xs, 2), vec![1.0]);
        let even: Vec<f64> = (0..100).map(|k| k as f64 * 0.1).collect();
        assert_eq!(cost_cuts(&even, 2), vec![5.0]);
        assert!(cost_cuts(&even, 1).is_empty());
    }
}
