//! Neighbour search: a cell list builds a half Verlet list (pairs j < i within
//! r_i + r_j + skin, in the row of the higher index i), rebuilt only when some grain has
//! moved more than skin/2. A pair sits in its higher grain's row so that removing the
//! grains at the store's tail (the rim, sorted last: [`super::layout`]) touches only the
//! tail of the list, and the base (the lowest indices) is only ever a partner.
//!
//! The list is stored as CSR (`first`, `partner`) with, per pair, the tangential
//! contact history and a flag saying whether that history may be non-zero;
//! [`NeighbourList::reverse_index`] gives, per grain, the pairs in which it is the
//! partner, for sums gathered per grain in a fixed order (pile building). History is
//! carried across rebuilds (and grain removals) by keying it on the pair's stable ids. The base moves every step by at most its amplitude; instead
//! of rebuilding for that, base pairs are found from the base's rest position with the
//! amplitude added to the cut-off.

use super::codec::{CodecError, Dec, Enc};
use super::dim::{Dim, Quantity};
use super::grains::Grains;

/// Grains per parallel task when building; fixed so the output order is deterministic.
const BUILD_CHUNK: usize = 512;

/// History of one contact, keyed by the two stable ids (lower id first), with u oriented
/// as the lower-id grain relative to the higher-id grain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HistoryEntry<D: Dim> {
    /// (lower id) << 32 | (higher id).
    pub key: u64,
    /// Tangential displacement [d].
    pub u: D::V,
}

/// Half neighbour list with contact history.
#[derive(Clone, Debug)]
pub struct NeighbourList<D: Dim> {
    /// `first[i]..first[i+1]` are the pairs of grain i (as the lower index).
    pub first: Vec<u32>,
    /// Partner j < i of each pair.
    pub partner: Vec<u32>,
    /// Tangential displacement of each pair (i relative to j) [d].
    pub history: Vec<D::V>,
    /// Per pair, 1 when its history may be non-zero (it touched at the last force
    /// pass), 0 when the history is known to be zero: the force pass then needs to look
    /// at a pair only if it touches now or this is set.
    pub live: Vec<u8>,
    /// Positions at the last build, for the displacement check.
    pos_at_build: Vec<D::V>,
    /// Verlet skin [d].
    pub skin: f64,
    /// Extra cut-off for pairs with a driven base grain [d] (the drive amplitude).
    pub base_margin: f64,
    /// False when the list no longer matches the store (grains removed, margin changed).
    pub valid: bool,
    /// History saved when the store changed under a valid list, to be re-attached at
    /// the next build.
    pending: Option<Vec<HistoryEntry<D>>>,
    /// Number of builds so far.
    pub builds: u64,
    /// Reused scratch of the removal: new index of each grain, and of each pair.
    scratch_index: Vec<u32>,
    scratch_pair: Vec<u32>,
    /// Of the last removal: the first row that moved (the first removed grain).
    removal_from: usize,
    /// The list before the last build, kept for re-attaching the history row by row and
    /// reused as the next build's storage.
    prev: Rows<D>,
}

/// A list's per-row and per-pair arrays, as [`NeighbourList`] holds them.
#[derive(Clone, Debug)]
struct Rows<D: Dim> {
    first: Vec<u32>,
    partner: Vec<u32>,
    history: Vec<D::V>,
    live: Vec<u8>,
}

/// Where a removal moved the grains and pairs (see [`NeighbourList::remove_flagged`]).
pub struct RemovalMaps<'a> {
    grain: &'a [u32],
    pair: &'a [u32],
    /// Rows (grains) before this one kept their index.
    pub first_row: usize,
    /// Pairs before this one kept their index.
    pub first_pair: usize,
}

impl RemovalMaps<'_> {
    /// The new index of old grain `i` (`u32::MAX`: removed).
    #[inline]
    pub fn grain(&self, i: u32) -> u32 {
        if (i as usize) < self.first_row {
            i
        } else {
            self.grain[i as usize]
        }
    }

    /// The new index of old pair `k` (`u32::MAX`: removed).
    #[inline]
    pub fn pair(&self, k: u32) -> u32 {
        if (k as usize) < self.first_pair {
            k
        } else {
            self.pair[k as usize]
        }
    }
}

#[inline(always)]
fn pair_key(a: u32, b: u32) -> (u64, bool) {
    if a < b {
        (((a as u64) << 32) | b as u64, false)
    } else {
        (((b as u64) << 32) | a as u64, true)
    }
}

impl<D: Dim> NeighbourList<D> {
    /// An empty list that will be built on first use.
    pub fn new(skin: f64, base_margin: f64) -> Self {
        NeighbourList {
            first: vec![0],
            partner: Vec::new(),
            history: Vec::new(),
            live: Vec::new(),
            pos_at_build: Vec::new(),
            skin,
            base_margin,
            valid: false,
            pending: None,
            builds: 0,
            scratch_index: Vec::new(),
            scratch_pair: Vec::new(),
            removal_from: 0,
            prev: Rows {
                first: Vec::new(),
                partner: Vec::new(),
                history: Vec::new(),
                live: Vec::new(),
            },
        }
    }

    /// Every listed pair as (i, j, pair index), in list order.
    pub fn pairs(&self) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        (0..self.first.len() - 1).flat_map(move |i| {
            (self.first[i] as usize..self.first[i + 1] as usize)
                .map(move |k| (i, self.partner[k] as usize, k))
        })
    }

    /// Number of pairs in the list.
    pub fn len(&self) -> usize {
        self.partner.len()
    }

    /// True when the list holds no pairs.
    pub fn is_empty(&self) -> bool {
        self.partner.is_empty()
    }

    /// Number of pairs currently touching (non-zero history or overlap is not tracked
    /// here, so this counts pairs with a non-zero tangential displacement).
    pub fn active_history(&self) -> usize {
        self.history.iter().filter(|u| u.norm2() > 0.0).count()
    }

    /// The contact history of the current list, keyed by stable ids, sorted by key.
    pub fn extract_history(&self, grains: &Grains<D>) -> Vec<HistoryEntry<D>> {
        if let Some(p) = &self.pending {
            return p.clone();
        }
        let mut out = Vec::new();
        if !self.valid {
            return out;
        }
        // Only a pair flagged live can have a history (see `live`).
        for (i, j, k) in self.pairs() {
            if self.live[k] == 0 {
                continue;
            }
            let u = self.history[k];
            if u.norm2() > 0.0 {
                let (key, flip) = pair_key(grains.id[i], grains.id[j]);
                out.push(HistoryEntry {
                    key,
                    u: if flip { -u } else { u },
                });
            }
        }
        out.sort_unstable_by_key(|h| h.key);
        out
    }

    /// Call before the store's indices change (grain removal, re-ordering): saves the
    /// history by id and marks the list for rebuild.
    pub fn invalidate(&mut self, grains: &Grains<D>) {
        if self.pending.is_none() {
            self.pending = Some(self.extract_history(grains));
        }
        self.valid = false;
    }

    /// Replaces the saved history (used when loading a saved pile).
    pub fn set_pending_history(&mut self, h: Vec<HistoryEntry<D>>) {
        let mut h = h;
        h.sort_unstable_by_key(|e| e.key);
        self.pending = Some(h);
        self.valid = false;
    }

    /// The saved history (see [`Self::invalidate`]), taken out: the decomposition
    /// sends a migrating grain's share along and puts the rest back.
    pub(crate) fn take_pending(&mut self) -> Vec<HistoryEntry<D>> {
        self.pending.take().unwrap_or_default()
    }

    /// Largest squared displacement of a free grain since the last build [d^2], while
    /// the list matches the store.
    pub(crate) fn measured_displacement2(
        &self,
        grains: &Grains<D>,
        per_task: usize,
    ) -> Option<f64> {
        (self.valid && self.pos_at_build.len() == grains.len())
            .then(|| self.max_displacement2(grains, per_task))
    }

    /// Largest squared displacement of a free grain since the last build [d^2].
    fn max_displacement2(&self, grains: &Grains<D>, per_task: usize) -> f64 {
        let (n0, n) = (grains.n_static, grains.len());
        let per_task = per_task.max(1);
        crate::par::team::fold_blocks(
            (n - n0).div_ceil(per_task),
            |b| {
                let r = n0 + b * per_task..(n0 + (b + 1) * per_task).min(n);
                max_moved2(&grains.pos[r.clone()], &self.pos_at_build[r])
            },
            0.0,
            f64::max,
        )
    }

    /// Rebuilds when the list is invalid or a grain moved more than skin/2. Returns true
    /// when it rebuilt.
    /// `per_task`: grains per parallel task in the displacement check.
    /// `measured`: the largest squared displacement [d^2] when the caller already
    /// measured it against [`Self::build_positions`] (the integrator does, while it
    /// moves the grains, to save a pass over them).
    pub fn update(&mut self, grains: &Grains<D>, per_task: usize, measured: Option<f64>) -> bool {
        if self.valid && self.pos_at_build.len() == grains.len() {
            let lim = 0.5 * self.skin;
            let d2 = measured.unwrap_or_else(|| self.max_displacement2(grains, per_task));
            if d2 <= lim * lim {
                return false;
            }
        }
        self.build(grains);
        true
    }

    /// Positions at the last build, while the list matches a store of `n` grains.
    pub fn build_positions(&self, n: usize) -> Option<&[D::V]> {
        (self.valid && self.pos_at_build.len() == n).then_some(&self.pos_at_build[..])
    }

    /// Position used for neighbour finding: the rest position for static grains, so the
    /// base's vibration never triggers a rebuild.
    #[inline(always)]
    fn search_pos(grains: &Grains<D>, i: usize) -> D::V {
        if i < grains.n_static {
            grains.home[i]
        } else {
            grains.pos[i]
        }
    }

    /// Reverse index: `(rev_first, rev_pair)` with `rev_pair[rev_first[j]..rev_first[j +
    /// 1]]` the pairs in which grain j is the partner, increasing.
    pub fn reverse_index(&self) -> (Vec<u32>, Vec<u32>) {
        let n = self.first.len() - 1;
        let mut rev_first = vec![0u32; n + 1];
        for &j in &self.partner {
            rev_first[j as usize + 1] += 1;
        }
        for j in 0..n {
            rev_first[j + 1] += rev_first[j];
        }
        let mut fill = rev_first.clone();
        let mut rev_pair = vec![0u32; self.partner.len()];
        for (k, &j) in self.partner.iter().enumerate() {
            rev_pair[fill[j as usize] as usize] = k as u32;
            fill[j as usize] += 1;
        }
        (rev_first, rev_pair)
    }

    /// Call before the store drops the grains flagged in `remove` (in order, as
    /// [`Grains::remove_flagged`] does): their pairs go, every other pair stays, with
    /// its history, re-indexed. The list stays valid, so grains leaving the disk (in 3D
    /// a few every hundred steps) cost no rebuild. Forces do not depend on it: the
    /// pairs in contact are all still listed, in the same order, and the others add
    /// nothing. A list that no longer matches the store is invalidated as before.
    ///
    /// Returns true when the list was compacted (false: invalidated); then
    /// [`Self::removal_maps`] tells where each grain and pair went.
    pub fn remove_flagged(&mut self, grains: &Grains<D>, remove: &[bool]) -> bool {
        let n = remove.len();
        if !self.valid
            || self.pending.is_some()
            || self.pos_at_build.len() != n
            || self.first.len() != n + 1
        {
            self.invalidate(grains);
            return false;
        }
        // In place: every write index trails its read index, and nothing is
        // allocated (a removal happens every few steps in 3D; fresh arrays of the list's
        // size would cost page faults each time). Only the rows from the first removed
        // grain on move; those before keep their place, partners and history.
        // Every pair of a removed grain is in its row or a later one (partners are
        // lower), and rows before the first removed grain keep their partners. Grains
        // before it keep their index too; only the later ones are mapped.
        let r0 = remove.iter().position(|&r| r).unwrap_or(n);
        let mut new_index = std::mem::take(&mut self.scratch_index);
        new_index.resize(n, u32::MAX);
        new_index[r0..].fill(u32::MAX);
        let mut kept = r0 as u32;
        for (i, &r) in remove.iter().enumerate().skip(r0) {
            if !r {
                new_index[i] = kept;
                kept += 1;
            }
        }
        let p0 = self.first[r0] as usize;
        let mut pair_index = std::mem::take(&mut self.scratch_pair);
        pair_index.resize(self.partner.len(), u32::MAX);
        pair_index[p0..].fill(u32::MAX);
        let (mut w, mut row, mut k0) = (p0, r0, p0);
        for i in r0..n {
            let k1 = self.first[i + 1] as usize;
            if !remove[i] {
                for (k, slot) in pair_index.iter_mut().enumerate().take(k1).skip(k0) {
                    let j = self.partner[k] as usize;
                    // The map is increasing, so each row stays sorted by partner.
                    if !remove[j] {
                        *slot = w as u32;
                        self.partner[w] = if j < r0 { j as u32 } else { new_index[j] };
                        self.history[w] = self.history[k];
                        self.live[w] = self.live[k];
                        w += 1;
                    }
                }
                self.pos_at_build[row] = self.pos_at_build[i];
                row += 1;
                self.first[row] = w as u32;
            }
            k0 = k1;
        }
        self.first.truncate(row + 1);
        self.partner.truncate(w);
        self.history.truncate(w);
        self.live.truncate(w);
        self.pos_at_build.truncate(row);
        self.scratch_index = new_index;
        self.scratch_pair = pair_index;
        self.removal_from = r0;
        true
    }

    /// After a compacting [`Self::remove_flagged`], where each grain and pair went.
    pub fn removal_maps(&self) -> RemovalMaps<'_> {
        // The rows before the first removed grain, and so their pairs, did not move.
        RemovalMaps {
            grain: &self.scratch_index,
            pair: &self.scratch_pair,
            first_row: self.removal_from,
            first_pair: self.first[self.removal_from] as usize,
        }
    }

    /// Copies the history of the old list's rows (`prev`, over the same grains) into
    /// the new list's `history` and `live` (zeroed): a contact keeps its history where
    /// its pair is still listed. Both rows are sorted by partner, so each row is one
    /// merge; rows are taken in chunks over the team.
    fn reattach_rows(&self, history: &mut [D::V], live: &mut [u8]) {
        let Rows {
            first: pf,
            partner: pp,
            history: ph,
            live: pl,
        } = &self.prev;
        let (first, partner) = (&self.first, &self.partner);
        let n = first.len() - 1;
        debug_assert_eq!(pf.len(), n + 1);
        let (hist, liv) = (
            crate::par::team::Disjoint::new(history),
            crate::par::team::Disjoint::new(live),
        );
        crate::par::team::for_blocks(n.div_ceil(BUILD_CHUNK), |c| {
            for i in c * BUILD_CHUNK..((c + 1) * BUILD_CHUNK).min(n) {
                let (b1, mut kb) = (first[i + 1] as usize, first[i] as usize);
                for ka in pf[i] as usize..pf[i + 1] as usize {
                    // Only a pair flagged live can have a history (see `live`).
                    if pl[ka] == 0 || ph[ka].norm2() == 0.0 {
                        continue;
                    }
                    let j = pp[ka];
                    while kb < b1 && partner[kb] < j {
                        kb += 1;
                    }
                    if kb < b1 && partner[kb] == j {
                        // SAFETY: kb is a pair of row i, which only this chunk writes,
                        // and within the arrays (np long).
                        unsafe {
                            *hist.at(kb) = ph[ka];
                            *liv.at(kb) = 1;
                        }
                    }
                }
            }
        });
    }

    /// Builds the list from scratch, re-attaching the contact history by id.
    pub fn build(&mut self, grains: &Grains<D>) {
        let n = grains.len();
        // On the same store (a rebuild for displacement) the grains kept their indices:
        // the old list's rows are re-attached to the new ones directly. Otherwise the
        // history goes by id.
        let same_store = self.valid
            && self.pending.is_none()
            && self.first.len() == n + 1
            && self.pos_at_build.len() == n;
        let old = if same_store {
            Vec::new()
        } else {
            self.extract_history(grains)
        };
        std::mem::swap(&mut self.first, &mut self.prev.first);
        std::mem::swap(&mut self.partner, &mut self.prev.partner);
        std::mem::swap(&mut self.history, &mut self.prev.history);
        std::mem::swap(&mut self.live, &mut self.prev.live);
        self.pending = None;
        let n_static = grains.n_static;
        let rmax = grains.max_radius();
        let reach = 2.0 * rmax + self.skin + self.base_margin;
        let cell = reach.max(1e-9);

        // Bounding box and cell grid. The grid is capped in size so that a few grains
        // flying far away cannot make it huge: they land in clamped edge cells, which is
        // still correct since every candidate is distance-checked.
        // (The passes over the grains below run in chunks over the team: on one thread
        // they took about a fifth of a rebuild, a share two threads could not split.)
        let chunks = n.div_ceil(BUILD_CHUNK);
        let rows = |c: usize| c * BUILD_CHUNK..((c + 1) * BUILD_CHUNK).min(n);
        let (lo, hi) = crate::par::team::fold_blocks(
            chunks,
            |c| {
                let mut lo = [f64::INFINITY; 3];
                let mut hi = [f64::NEG_INFINITY; 3];
                for i in rows(c) {
                    let p = Self::search_pos(grains, i);
                    for k in 0..D::D {
                        let c = D::comp(&p, k);
                        lo[k] = lo[k].min(c);
                        hi[k] = hi[k].max(c);
                    }
                }
                (lo, hi)
            },
            ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
            |(lo, hi), (l, h)| {
                (
                    std::array::from_fn(|k| lo[k].min(l[k])),
                    std::array::from_fn(|k| hi[k].max(h[k])),
                )
            },
        );
        let mut dims = [1usize; 3];
        let mut cell_size = [cell; 3];
        let max_cells = (4 * n).max(64);
        if n > 0 {
            let mut total = 1usize;
            for k in 0..D::D {
                let extent = (hi[k] - lo[k]).max(0.0);
                dims[k] = ((extent / cell).floor() as usize + 1).max(1);
                total = total.saturating_mul(dims[k]);
            }
            // Coarsen uniformly when the grid would be much larger than the grain count.
            while total > max_cells {
                total = 1;
                for k in 0..D::D {
                    cell_size[k] *= 1.5;
                    let extent = (hi[k] - lo[k]).max(0.0);
                    dims[k] = ((extent / cell_size[k]).floor() as usize + 1).max(1);
                    total *= dims[k];
                }
            }
        }
        let ncell: usize = dims[..D::D].iter().product();
        let cell_of = |p: &D::V| -> [usize; 3] {
            let mut c = [0usize; 3];
            for k in 0..D::D {
                let x = ((D::comp(p, k) - lo[k]) / cell_size[k]).floor();
                c[k] = (x.max(0.0) as usize).min(dims[k] - 1);
            }
            c
        };
        let flat = |c: [usize; 3]| c[0] + dims[0] * (c[1] + dims[1] * c[2]);

        // Counting sort of grain indices by cell (indices stay increasing in a cell).
        let mut cells = vec![0usize; n];
        crate::par::team::for_chunks_mut(&mut cells, BUILD_CHUNK, |c, out| {
            for (o, i) in out.iter_mut().zip(rows(c)) {
                *o = flat(cell_of(&Self::search_pos(grains, i)));
            }
        });
        let mut cell_start = vec![0u32; ncell + 1];
        for &c in &cells {
            cell_start[c + 1] += 1;
        }
        for c in 0..ncell {
            cell_start[c + 1] += cell_start[c];
        }
        let mut fill = cell_start.clone();
        let mut cell_items = vec![0u32; n];
        for (i, &c) in cells.iter().enumerate() {
            cell_items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }

        let skin = self.skin;
        let margin = self.base_margin;
        let (radius, static_kind) = (&grains.radius, &grains.static_kind);
        // Per grain, its radius plus the drive's reach for a base grain (a pair has at
        // most one: static pairs are not listed), so that the cut-off needs no branch.
        let ext = |j: usize| {
            let driven = j < n_static && static_kind[j] == super::grains::Kind::Base;
            radius[j] + if driven { margin } else { 0.0 }
        };
        // Cell-ordered copies, so that a cell's grains are read from consecutive memory.
        let mut cell_pos = vec![D::V::zero(); n];
        crate::par::team::for_chunks_mut(&mut cell_pos, BUILD_CHUNK, |c, out| {
            for (o, s) in out.iter_mut().zip(rows(c)) {
                *o = Self::search_pos(grains, cell_items[s] as usize);
            }
        });
        let mut cell_ext = vec![0.0; n];
        crate::par::team::for_chunks_mut(&mut cell_ext, BUILD_CHUNK, |c, out| {
            for (o, s) in out.iter_mut().zip(rows(c)) {
                *o = ext(cell_items[s] as usize);
            }
        });
        let found: Vec<(Vec<u32>, Vec<u32>)> = crate::par::team::map_blocks(chunks, |c| {
            let mut counts = Vec::with_capacity(rows(c).len());
            let mut js = Vec::new();
            let mut scratch: Vec<u32> = Vec::new();
            for i in rows(c) {
                let pi = Self::search_pos(grains, i);
                let ci = cell_of(&pi);
                let i_static = i < n_static;
                let ext_i = ext(i);
                let lo_c = |k: usize| ci[k].saturating_sub(1);
                let hi_c = |k: usize| {
                    if k < D::D {
                        (ci[k] + 1).min(dims[k] - 1)
                    } else {
                        0
                    }
                };
                let mut nn = 0usize;
                for cz in lo_c(2)..=hi_c(2) {
                    for cy in lo_c(1)..=hi_c(1) {
                        for cx in lo_c(0)..=hi_c(0) {
                            let c = flat([cx, cy, cz]);
                            let (a, b) = (cell_start[c] as usize, cell_start[c + 1] as usize);
                            if scratch.len() < nn + (b - a) {
                                scratch.resize(nn + (b - a), 0);
                            }
                            // Without branches: which candidates are kept is data.
                            for s in a..b {
                                let j = cell_items[s] as usize;
                                let cut = ext_i + cell_ext[s] + skin;
                                let d2 = (pi - cell_pos[s]).norm2();
                                let keep =
                                    (j < i) & !(i_static & (j < n_static)) & (d2 < cut * cut);
                                scratch[nn] = j as u32;
                                nn += usize::from(keep);
                            }
                        }
                    }
                }
                let row = &mut scratch[..nn];
                row.sort_unstable();
                counts.push(nn as u32);
                js.extend_from_slice(row);
            }
            (counts, js)
        });

        // The chunks' rows, put end to end.
        let mut at = Vec::with_capacity(chunks + 1);
        at.push(0usize);
        for (_, js) in &found {
            at.push(at.last().unwrap() + js.len());
        }
        let np = at[chunks];
        self.first.clear();
        self.first.resize(n + 1, 0);
        self.first[n] = np as u32;
        self.partner.clear();
        self.partner.resize(np, 0);
        let (first, partner) = (
            crate::par::team::Disjoint::new(&mut self.first),
            crate::par::team::Disjoint::new(&mut self.partner),
        );
        crate::par::team::for_blocks(chunks, |c| {
            let (counts, js) = &found[c];
            // SAFETY: chunk c writes its own rows of `first` and its own pairs.
            let (f, p) = unsafe { (first.slice(rows(c)), partner.slice(at[c]..at[c + 1])) };
            let mut k = at[c] as u32;
            for (f, &m) in f.iter_mut().zip(counts) {
                *f = k;
                k += m;
            }
            p.copy_from_slice(js);
        });

        // Re-attach the history by id: each saved contact finds its pair in the row of
        // its higher-index grain (rows are sorted by partner). A contact whose pair is
        // not listed any more has parted; one whose grains have just parted is cleared
        // by the next force pass, as it would have been without the rebuild.
        let mut history = std::mem::take(&mut self.history);
        history.resize(np, D::V::zero());
        crate::par::team::for_chunks_mut(&mut history, 16 * BUILD_CHUNK, |_, h| {
            h.fill(D::V::zero())
        });
        let mut live = std::mem::take(&mut self.live);
        live.resize(np, 0);
        crate::par::team::for_chunks_mut(&mut live, 16 * BUILD_CHUNK, |_, l| l.fill(0));
        if same_store {
            self.reattach_rows(&mut history, &mut live);
        } else if !old.is_empty() {
            let max_id = grains.id.iter().copied().max().unwrap_or(0) as usize;
            let mut index = vec![u32::MAX; max_id + 1];
            for (i, &id) in grains.id.iter().enumerate() {
                index[id as usize] = i as u32;
            }
            let at = |id: u64| index.get(id as usize).copied().filter(|&i| i != u32::MAX);
            for h in &old {
                let (Some(a), Some(b)) = (at(h.key >> 32), at(h.key & 0xffff_ffff)) else {
                    continue;
                };
                let (i, j) = (a.max(b) as usize, a.min(b));
                let row = &self.partner[self.first[i] as usize..self.first[i + 1] as usize];
                if let Ok(r) = row.binary_search(&j) {
                    let k = self.first[i] as usize + r;
                    // u is kept as the lower id relative to the higher; the pair holds
                    // it as the row's grain relative to its partner.
                    let (_, flip) = pair_key(grains.id[i], grains.id[j as usize]);
                    history[k] = if flip { -h.u } else { h.u };
                    live[k] = u8::from(h.u.norm2() != 0.0);
                }
            }
        }
        self.history = history;
        self.live = live;
        self.pos_at_build = grains.pos.clone();
        self.valid = true;
        self.builds += 1;
    }
}

/// What near pairs were taken from besides positions: (Verlet builds, store layout,
/// grains, force block).
pub type NearStamp = (u64, u64, usize, usize);

/// Largest squared distance [d^2] between the positions `pos` and `at` of the same
/// grains (0 for none).
#[inline(always)]
pub(crate) fn max_moved2<V: Quantity>(pos: &[V], at: &[V]) -> f64 {
    // An indexed loop: in the half-step's sweep a zip and fold ran slower (3D bench,
    // integration 1.33-1.37 s against 1.16 s for 3 145 steps).
    let at = &at[..pos.len()];
    let mut m = 0.0f64;
    for k in 0..pos.len() {
        m = m.max((pos[k] - at[k]).norm2());
    }
    m
}

/// The pairs of the Verlet list closer than a second, thinner skin: the force stage
/// looks only at these, and goes back to the whole list only when a grain has moved
/// more than half of it.
///
/// Between two Verlet builds the grains of a dense pile move a few hundredths of d, so a
/// thin skin holds a quarter of the list's pairs for tens of steps: the force stage's
/// per-pair filter then runs over a quarter of the pairs on most steps. The pairs left
/// out cannot touch before the check sees a grain move half the thin skin, and have no
/// history, so they add nothing: forces are bit for bit those of the whole list, in the
/// same order. The pairs themselves are kept per force block ([`crate::dem::world::BlockScratch`]);
/// this holds what decides when they are stale.
#[derive(Clone, Debug)]
pub struct NearList<D: Dim> {
    /// Thin skin [d]; 0 turns the near list off (every step filters every pair).
    pub skin: f64,
    /// Positions of the free grains at the last near build (the base's rows use its
    /// rest position and the drive's reach, as the Verlet list does).
    pos_at_build: Vec<D::V>,
    /// What the near pairs were taken from; any change makes them stale.
    stamp: Option<NearStamp>,
    /// Number of near builds so far.
    pub builds: u64,
    /// Largest displacement of a free grain between the Verlet build and the near
    /// build [d] (`None`: not known).
    drift: Option<f64>,
    /// The thin skin the pairs were taken with [d] (a changed `skin` makes them stale).
    skin_at_build: f64,
}

impl<D: Dim> NearList<D> {
    /// A near list of thin skin `skin` [d], built on first use.
    pub fn new(skin: f64) -> Self {
        NearList {
            skin,
            pos_at_build: Vec::new(),
            stamp: None,
            builds: 0,
            drift: None,
            skin_at_build: 0.0,
        }
    }

    /// Positions at the last near build while it may still be current for a store of `n`
    /// grains, for the half-step's displacement measure.
    pub fn build_positions(&self, n: usize) -> Option<&[D::V]> {
        (self.skin > 0.0 && self.stamp.is_some() && self.pos_at_build.len() == n)
            .then_some(&self.pos_at_build[..])
    }

    /// Whether the near pairs taken under `stamp` are still good: same list and store,
    /// and no free grain moved more than skin/2 since (`moved2` [d^2], measured against
    /// [`Self::build_positions`]; `None` when it was not measured).
    pub fn current(&self, stamp: NearStamp, moved2: Option<f64>) -> bool {
        let lim = 0.5 * self.skin;
        self.skin > 0.0
            && self.skin == self.skin_at_build
            && self.stamp == Some(stamp)
            && moved2.is_some_and(|m| m <= lim * lim)
    }

    /// Where a near build over `n` grains records their positions (the force stage's
    /// blocks copy theirs in as they take their pairs); then [`Self::built`].
    pub fn positions_for_build(&mut self, n: usize) -> &mut [D::V] {
        self.pos_at_build.resize(n, D::V::zero());
        &mut self.pos_at_build
    }

    /// Records a near build under `stamp`, whose positions were written into
    /// [`Self::positions_for_build`]. `drift2`: the largest squared displacement of a
    /// free grain between the Verlet build and this one [d^2], when known.
    pub fn built(&mut self, stamp: NearStamp, drift2: Option<f64>) {
        self.stamp = Some(stamp);
        self.skin_at_build = self.skin;
        self.builds += 1;
        self.drift = drift2.map(f64::sqrt);
    }

    /// A bound on the largest displacement of a free grain since the Verlet build
    /// `verlet_builds` [d^2], from the displacement since the near build (`moved2`
    /// [d^2]): the half-step then measures one displacement instead of two. `None` when
    /// the near build is older than that Verlet build.
    pub fn verlet_bound2(&self, verlet_builds: u64, moved2: f64) -> Option<f64> {
        let drift = self.drift?;
        (self.stamp?.0 == verlet_builds).then(|| (moved2.sqrt() + drift).powi(2))
    }

    /// Whether [`Self::verlet_bound2`] will give a bound for the Verlet build
    /// `verlet_builds`.
    pub fn bounds_verlet(&self, verlet_builds: u64) -> bool {
        self.skin > 0.0 && self.verlet_bound2(verlet_builds, 0.0).is_some()
    }

    /// Follows a removal of the grains flagged in `remove` when the near pairs were
    /// current under the old store: the build positions are compacted as the store is,
    /// and the pairs (re-indexed by the caller) are current under `stamp`.
    pub fn after_removal(&mut self, remove: &[bool], stamp: NearStamp) {
        super::grains::compact_flagged(&mut self.pos_at_build, remove);
        self.stamp = Some(stamp);
    }

    /// The stamp the near pairs were last taken under.
    pub fn stamp(&self) -> Option<NearStamp> {
        self.stamp
    }

    /// Largest squared displacement of a free grain since the last near build [d^2],
    /// when the store still has its size.
    pub fn max_displacement2(&self, grains: &Grains<D>) -> Option<f64> {
        let at = self.build_positions(grains.len())?;
        let n0 = grains.n_static;
        Some(max_moved2(&grains.pos[n0..], &at[n0..]))
    }
}

impl<D: Dim> NeighbourList<D> {
    /// Writes the list's state for a checkpoint: pairs, history, live flags, the
    /// positions of the last build and what is pending. Left out: the storage of the
    /// previous build and a removal's maps, which no step reads across steps.
    pub fn encode(&self, e: &mut Enc) {
        e.u32s(&self.first);
        e.u32s(&self.partner);
        e.vs::<D>(&self.history);
        e.bytes(&self.live);
        e.vs::<D>(&self.pos_at_build);
        e.f64(self.skin);
        e.f64(self.base_margin);
        e.bool(self.valid);
        e.opt(&self.pending, |e, p| {
            e.seq(p, |e, h| {
                e.u64(h.key);
                e.v::<D>(&h.u);
            })
        });
        e.u64(self.builds);
    }

    /// Reads a list written by [`Self::encode`].
    pub fn decode(d: &mut Dec) -> Result<Self, CodecError> {
        let mut l = NeighbourList::new(0.0, 0.0);
        l.first = d.u32s()?;
        l.partner = d.u32s()?;
        l.history = d.vs::<D>()?;
        l.live = d.bytes()?.to_vec();
        l.pos_at_build = d.vs::<D>()?;
        l.skin = d.f64()?;
        l.base_margin = d.f64()?;
        l.valid = d.bool()?;
        l.pending = d.opt(|d| {
            d.seq(|d| {
                Ok(HistoryEntry {
                    key: d.u64()?,
                    u: d.v::<D>()?,
                })
            })
        })?;
        l.builds = d.u64()?;
        let np = l.partner.len();
        if l.first.is_empty()
            || l.history.len() != np
            || l.live.len() != np
            || l.first.last().is_some_and(|&f| f as usize != np && l.valid)
        {
            return Err(CodecError(
                "neighbour list: rows, pairs and history do not agree".into(),
            ));
        }
        Ok(l)
    }
}

impl<D: Dim> NearList<D> {
    /// Writes the near list's state for a checkpoint.
    pub fn encode(&self, e: &mut Enc) {
        e.f64(self.skin);
        e.vs::<D>(&self.pos_at_build);
        e.opt(&self.stamp, |e, s| {
            e.u64(s.0);
            e.u64(s.1);
            e.usize(s.2);
            e.usize(s.3);
        });
        e.u64(self.builds);
        e.opt(&self.drift, |e, x| e.f64(*x));
        e.f64(self.skin_at_build);
    }

    /// Reads a near list written by [`Self::encode`].
    pub fn decode(d: &mut Dec) -> Result<Self, CodecError> {
        Ok(NearList {
            skin: d.f64()?,
            pos_at_build: d.vs::<D>()?,
            stamp: d.opt(|d| Ok((d.u64()?, d.u64()?, d.u64()? as usize, d.u64()? as usize)))?,
            builds: d.u64()?,
            drift: d.opt(|d| d.f64())?,
            skin_at_build: d.f64()?,
        })
    }
}
