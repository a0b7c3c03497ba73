//! Neighbour search: a cell list builds a half Verlet list (pairs i < j within
//! r_i + r_j + skin), rebuilt only when some grain has moved more than skin/2.
//!
//! The list is stored as CSR (`first`, `partner`) with, per pair, the tangential
//! contact history and a flag saying whether that history may be non-zero;
//! [`NeighbourList::reverse_index`] gives, per grain, the pairs in which it is the
//! partner, for sums gathered per grain in a fixed order (pile building). History is
//! carried across rebuilds (and grain removals) by keying it on the pair's stable ids. The base moves every step by at most its amplitude; instead
//! of rebuilding for that, base pairs are found from the base's rest position with the
//! amplitude added to the cut-off.

use super::dim::{Dim, Quantity};
use super::grains::Grains;
use rayon::prelude::*;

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
    /// Partner j > i of each pair.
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
    /// Reused scratch of the removal.
    scratch_index: Vec<u32>,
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
        for (i, j, k) in self.pairs() {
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

    /// Largest squared displacement of a free grain since the last build [d^2].
    fn max_displacement2(&self, grains: &Grains<D>, per_task: usize) -> f64 {
        let n0 = grains.n_static;
        grains.pos[n0..]
            .par_iter()
            .zip(self.pos_at_build[n0..].par_iter())
            .with_min_len(per_task)
            .map(|(p, q)| (*p - *q).norm2())
            .reduce(|| 0.0, f64::max)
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
    pub fn remove_flagged(&mut self, grains: &Grains<D>, remove: &[bool]) {
        let n = remove.len();
        if !self.valid
            || self.pending.is_some()
            || self.pos_at_build.len() != n
            || self.first.len() != n + 1
        {
            self.invalidate(grains);
            return;
        }
        // In place: every write index trails its read index, and nothing is
        // allocated (a removal happens every few steps in 3D; fresh arrays of the list's
        // size would cost page faults each time).
        let mut new_index = std::mem::take(&mut self.scratch_index);
        new_index.clear();
        new_index.resize(n, u32::MAX);
        let mut kept = 0u32;
        for (i, &r) in remove.iter().enumerate() {
            if !r {
                new_index[i] = kept;
                kept += 1;
            }
        }
        let mut w = 0usize;
        let mut row = 0usize;
        let mut k0 = self.first[0] as usize;
        for i in 0..n {
            let k1 = self.first[i + 1] as usize;
            if !remove[i] {
                for k in k0..k1 {
                    let j = self.partner[k] as usize;
                    // The map is increasing, so each row stays sorted by partner.
                    if !remove[j] {
                        self.partner[w] = new_index[j];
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
    }

    /// Builds the list from scratch, re-attaching the contact history by id.
    pub fn build(&mut self, grains: &Grains<D>) {
        let old = self.extract_history(grains);
        self.pending = None;
        let n = grains.len();
        let n_static = grains.n_static;
        let rmax = grains.max_radius();
        let reach = 2.0 * rmax + self.skin + self.base_margin;
        let cell = reach.max(1e-9);

        // Bounding box and cell grid. The grid is capped in size so that a few grains
        // flying far away cannot make it huge: they land in clamped edge cells, which is
        // still correct since every candidate is distance-checked.
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for i in 0..n {
            let p = Self::search_pos(grains, i);
            for k in 0..D::D {
                let c = D::comp(&p, k);
                lo[k] = lo[k].min(c);
                hi[k] = hi[k].max(c);
            }
        }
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
        let cells: Vec<usize> = (0..n)
            .map(|i| flat(cell_of(&Self::search_pos(grains, i))))
            .collect();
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
        let radius = &grains.radius;
        let static_kind = &grains.static_kind;
        let chunks: Vec<(Vec<u32>, Vec<u32>)> = (0..n)
            .into_par_iter()
            .step_by(BUILD_CHUNK)
            .map(|start| {
                let end = (start + BUILD_CHUNK).min(n);
                let mut counts = Vec::with_capacity(end - start);
                let mut js = Vec::new();
                let mut scratch: Vec<u32> = Vec::new();
                for i in start..end {
                    scratch.clear();
                    let pi = Self::search_pos(grains, i);
                    let ci = cell_of(&pi);
                    let i_static = i < n_static;
                    let lo_c = |k: usize| ci[k].saturating_sub(1);
                    let hi_c = |k: usize| {
                        if k < D::D {
                            (ci[k] + 1).min(dims[k] - 1)
                        } else {
                            0
                        }
                    };
                    for cz in lo_c(2)..=hi_c(2) {
                        for cy in lo_c(1)..=hi_c(1) {
                            for cx in lo_c(0)..=hi_c(0) {
                                let c = flat([cx, cy, cz]);
                                for &j in
                                    &cell_items[cell_start[c] as usize..cell_start[c + 1] as usize]
                                {
                                    let j = j as usize;
                                    if j <= i || (i_static && j < n_static) {
                                        continue;
                                    }
                                    let mut cut = radius[i] + radius[j] + skin;
                                    let driven = (i_static
                                        && static_kind[i] == super::grains::Kind::Base)
                                        || (j < n_static
                                            && static_kind[j] == super::grains::Kind::Base);
                                    if driven {
                                        cut += margin;
                                    }
                                    let d2 = (pi - Self::search_pos(grains, j)).norm2();
                                    if d2 < cut * cut {
                                        scratch.push(j as u32);
                                    }
                                }
                            }
                        }
                    }
                    scratch.sort_unstable();
                    counts.push(scratch.len() as u32);
                    js.extend_from_slice(&scratch);
                }
                (counts, js)
            })
            .collect();

        self.first.clear();
        self.first.push(0);
        self.partner.clear();
        for (counts, js) in chunks {
            for c in counts {
                let last = *self.first.last().unwrap();
                self.first.push(last + c);
            }
            self.partner.extend_from_slice(&js);
        }

        // Re-attach history by id.
        let ids = &grains.id;
        let (pos, radius) = (&grains.pos, &grains.radius);
        let first = &self.first;
        let partner = &self.partner;
        self.history = (0..n)
            .into_par_iter()
            .with_min_len(1024)
            .flat_map_iter(|i| {
                let old = &old;
                (first[i] as usize..first[i + 1] as usize).map(move |k| {
                    let j = partner[k] as usize;
                    // Only a pair in contact has a history (it is cleared when the
                    // grains part), so the others need no search.
                    let rs = radius[i] + radius[j];
                    if old.is_empty() || (pos[i] - pos[j]).norm2() >= rs * rs {
                        return D::V::zero();
                    }
                    let (key, flip) = pair_key(ids[i], ids[j]);
                    match old.binary_search_by_key(&key, |h| h.key) {
                        Ok(pos) => {
                            let u = old[pos].u;
                            if flip { -u } else { u }
                        }
                        Err(_) => D::V::zero(),
                    }
                })
            })
            .collect();

        self.live = self
            .history
            .iter()
            .map(|u| u8::from(u.norm2() != 0.0))
            .collect();
        self.pos_at_build = grains.pos.clone();
        self.valid = true;
        self.builds += 1;
    }
}
