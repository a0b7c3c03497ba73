//! Time-averaged internal velocity profiles of a DEM pile (paper Sec. IV B): the
//! down-slope (radial, outward positive) velocity of the free grains against the depth
//! z' = h - z below the surface, at the analysis positions, averaged over every
//! simulation step between two profile frames. The simulation feeds
//! [`VelocityProfiler::accumulate`] after each step and publishes
//! [`VelocityProfiler::take`] as `heapflow_msgs/msg/VelocityProfile` at the profile rate.
//!
//! Works on the DEM's grain store in its dimensionless units (d = g = 1) and converts to
//! SI only when a message is made; the DEM core itself knows nothing of this.
//!
//! What is sampled, per position r:
//! - **Column**: the free grains whose centre lies at |rho - r| < half_width, rho the
//!   horizontal distance from the disk axis (|x| in 2D, so both flanks of the planar pile
//!   count). In 3D only grains with |y| < half_width also count: a slab about the laser
//!   plane, so that the surface found here is the one the profiler (and the analysis of
//!   /profile, which supplies |grad h|) sees, not the highest grain of a whole annulus.
//! - **Surface**: the paper's Eq. (13) construction centred on r, on each flank (x < 0,
//!   x >= 0) of its own (the two flanks of a pile need not stand equally high, and the
//!   highest grain of both would favour the higher): the flank's column is cut into 1 d
//!   wide slots (round(2 half_width / d) of them, at least one), the highest grain top
//!   z_i + r_i of each occupied slot is taken, and a least-squares line through these
//!   maxima gives the local surface h(rho) = h_f + s_f (rho - r); h_f (the mean of the
//!   slot maxima for a symmetric column) is the flank's height at r, and the published
//!   height is the mean of h_f over the flanks that hold grains (the bare disk, h = 0,
//!   when none does). Taking the line rather than the column's highest grain matters on
//!   a slope: across a 5 d column at |grad h| = 0.35 the surface rises by 1.75 d, so the
//!   highest top would sit ~0.9 d above h(r), and every grain's depth would be measured
//!   from the wrong level. As in Eq. (13), a grain in flight is its slot's top.
//! - **Depth** of grain i: z'_i = h_f + s_f (rho_i - r) - z_i, below the local surface of
//!   its own flank (the surface moves by far less than a bin between frames, so this
//!   equals depth below the time-averaged surface to within a fraction of a bin). Bins have edges at integer
//!   multiples of the bin size b, z' = 0 is an edge; the first ceil(1 d / b) bins lie
//!   above the surface line and hold the grains protruding above it (centres of the
//!   topmost grains scatter about it); grains more than that above it are in flight and
//!   are not counted.
//! - **Velocity**: v_r = (x v_x + y v_y) / rho (sign(x) v_x in 2D), the lab-frame radial
//!   velocity, outward positive (down-slope on a heap).
//!
//! Velocities are summed at every step. Column membership, the surface lines and each
//! member's depth bin and outward direction are found anew every [`REFRESH_STEPS`] steps,
//! at the first step of every interval, and whenever grains have changed index (some
//! left the store, or it was re-sorted): grains move by ~1e-2 d in that many steps, and
//! a step then costs a few operations per column grain and nothing for the grains
//! outside the columns. The surface height enters the
//! average at every step with the line of the last refresh.
//!
//! Per bin the message carries the grain-weighted mean of v_r over all the steps of the
//! interval (sum of v_r over grains and steps, over the number of samples; NaN where
//! no grain came), and the occupancy (samples per step); the height is h_r averaged over
//! the steps.

use crate::dem::codec::{CodecError, Dec, Enc};
use crate::dem::dim::Dim;
use crate::dem::grains::Grains;
use crate::io::msgs::{Header, VelocityProfile};
use crate::scene::Scene;
use crate::units::Units;

/// Width of one surface slot [d] (Eq. 13 bins are 1 d wide).
const SLOT_D: f64 = 1.0;
/// Grains up to this far above the surface line are binned [d] (rounded up to whole bins).
const ABOVE_SURFACE_D: f64 = 1.0;

/// Where and how finely the profiles are sampled, dimensionless (units of d).
#[derive(Clone, Debug, PartialEq)]
pub struct VelocityProfileSpec {
    /// Analysis positions r [d], horizontal distance from the disk axis.
    pub positions: Vec<f64>,
    /// Half width of each column in r (and of the 3D laser-plane slab) [d].
    pub half_width: f64,
    /// Depth bin size [d].
    pub bin: f64,
}

/// A spec that cannot be sampled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("velocity profile: {0}")]
pub struct SpecError(pub String);

/// Steps between two refreshes of the column membership, the surface lines and the
/// depth bins (velocities are summed at every step). Grains move by v dt ~ 1e-3 d per
/// step, so in this many steps by ~1e-2 d, a fiftieth of a 0.5 d bin.
pub const REFRESH_STEPS: u64 = 10;

/// Sums of one position over the current interval.
#[derive(Clone, Debug, Default)]
struct Column {
    /// Sum over steps of h_r [d].
    height_sum: f64,
    /// Per depth bin: (sum of v_r over samples [sqrt(g d)], number of samples).
    bins: Vec<(f64, u64)>,
    /// Per flank (x < 0, x >= 0): highest grain top per slot at the last refresh [d]
    /// (-inf: empty).
    slot_top: [Vec<f64>; 2],
    /// Per flank: the surface line (h_r [d], slope [1]) at the last refresh.
    line: [(f64, f64); 2],
    /// h_r at the last refresh: the mean over the flanks that hold grains [d].
    height: f64,
}

/// A grain in a column, as found at the last refresh.
#[derive(Clone, Copy, Debug)]
struct Member {
    /// Index in the grain store.
    index: u32,
    /// Its stable id (checked in debug builds: the store must not have changed since).
    id: u32,
    /// Column.
    column: u32,
    /// Depth bin.
    bin: u32,
    /// Horizontal unit vector away from the axis, (x, y) / rho.
    out: [f64; 2],
}

/// Accumulates the velocity profiles step by step and hands them out per interval.
#[derive(Clone, Debug)]
pub struct VelocityProfiler {
    spec: VelocityProfileSpec,
    columns: Vec<Column>,
    /// 1 / width of one surface slot [1/d].
    inv_slot_width: f64,
    /// Bins above the surface line.
    bins_above: usize,
    /// Grains with rho outside (lo, hi) are in no column [d].
    reach: (f64, f64),
    /// No two columns overlap: a grain is in one column at most.
    disjoint: bool,
    /// The column grains at the last refresh.
    members: Vec<Member>,
    /// (rho - r [d], flank) of each member at the last refresh (scratch).
    offsets: Vec<(f64, u8)>,
    /// The store's layout at the last refresh; `None`: refresh at the next step.
    refreshed_layout: Option<u64>,
    /// Steps since the last refresh.
    since_refresh: u64,
    /// Steps accumulated in the current interval.
    steps: u64,
}

impl VelocityProfiler {
    /// Writes the accumulation under way for a checkpoint: the columns' sums and
    /// surfaces, the grains found at the last refresh and when it was. (The rest
    /// follows from the spec, which the scene gives.)
    pub fn encode(&self, e: &mut Enc) {
        e.seq(&self.columns, |e, c| {
            e.f64(c.height_sum);
            e.seq(&c.bins, |e, (v, n)| {
                e.f64(*v);
                e.u64(*n);
            });
            for flank in 0..2 {
                e.f64s(&c.slot_top[flank]);
                e.f64(c.line[flank].0);
                e.f64(c.line[flank].1);
            }
            e.f64(c.height);
        });
        e.seq(&self.members, |e, m| {
            for x in [m.index, m.id, m.column, m.bin] {
                e.u32(x);
            }
            e.f64(m.out[0]);
            e.f64(m.out[1]);
        });
        e.seq(&self.offsets, |e, (x, f)| {
            e.f64(*x);
            e.u8(*f);
        });
        e.opt(&self.refreshed_layout, |e, l| e.u64(*l));
        e.u64(self.since_refresh);
        e.u64(self.steps);
    }

    /// Restores what [`Self::encode`] wrote into a profiler of the same spec.
    pub fn restore(&mut self, d: &mut Dec) -> Result<(), CodecError> {
        let columns = d.seq(|d| {
            let height_sum = d.f64()?;
            let bins = d.seq(|d| Ok((d.f64()?, d.u64()?)))?;
            let mut c = Column {
                height_sum,
                bins,
                ..Column::default()
            };
            for flank in 0..2 {
                c.slot_top[flank] = d.f64s()?;
                c.line[flank] = (d.f64()?, d.f64()?);
            }
            c.height = d.f64()?;
            Ok(c)
        })?;
        if columns.len() != self.columns.len() {
            return Err(CodecError(format!(
                "velocity profiles: {} positions saved, the scene has {}",
                columns.len(),
                self.columns.len()
            )));
        }
        self.columns = columns;
        self.members = d.seq(|d| {
            Ok(Member {
                index: d.u32()?,
                id: d.u32()?,
                column: d.u32()?,
                bin: d.u32()?,
                out: [d.f64()?, d.f64()?],
            })
        })?;
        self.offsets = d.seq(|d| Ok((d.f64()?, d.u8()?)))?;
        self.refreshed_layout = d.opt(|d| d.u64())?;
        self.since_refresh = d.u64()?;
        self.steps = d.u64()?;
        Ok(())
    }

    /// A profiler for `spec`; refuses non-finite or non-positive sizes and negative
    /// positions.
    pub fn new(spec: VelocityProfileSpec) -> Result<VelocityProfiler, SpecError> {
        if !(spec.half_width.is_finite() && spec.half_width > 0.0) {
            return Err(SpecError(format!(
                "half width must be a positive length, got {} d",
                spec.half_width
            )));
        }
        if !(spec.bin.is_finite() && spec.bin > 0.0) {
            return Err(SpecError(format!(
                "bin size must be a positive length, got {} d",
                spec.bin
            )));
        }
        if spec.positions.is_empty() {
            return Err(SpecError("no analysis positions".into()));
        }
        if let Some(r) = spec
            .positions
            .iter()
            .find(|r| !(r.is_finite() && **r >= 0.0))
        {
            return Err(SpecError(format!(
                "position {r} d is not a distance from the axis"
            )));
        }
        let slots = ((2.0 * spec.half_width / SLOT_D).round() as usize).max(1);
        let columns = spec
            .positions
            .iter()
            .map(|_| Column {
                slot_top: [
                    vec![f64::NEG_INFINITY; slots],
                    vec![f64::NEG_INFINITY; slots],
                ],
                ..Column::default()
            })
            .collect();
        let lo = spec.positions.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = spec.positions.iter().copied().fold(0.0, f64::max);
        let mut sorted = spec.positions.clone();
        sorted.sort_by(f64::total_cmp);
        let disjoint = sorted
            .windows(2)
            .all(|w| w[1] - w[0] >= 2.0 * spec.half_width);
        Ok(VelocityProfiler {
            disjoint,
            inv_slot_width: slots as f64 / (2.0 * spec.half_width),
            bins_above: (ABOVE_SURFACE_D / spec.bin - 1e-9).ceil().max(0.0) as usize,
            reach: (lo - spec.half_width, hi + spec.half_width),
            columns,
            spec,
            members: Vec::new(),
            offsets: Vec::new(),
            refreshed_layout: None,
            since_refresh: 0,
            steps: 0,
        })
    }

    /// The spec.
    pub fn spec(&self) -> &VelocityProfileSpec {
        &self.spec
    }

    /// Steps accumulated since the last [`VelocityProfiler::take`].
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Adds the current state of the free grains as one step's sample: every column
    /// grain's radial velocity into its depth bin, and the surface height. Who is in
    /// which column and bin, and the surface lines, are found anew every
    /// [`REFRESH_STEPS`] steps (and whenever grains have changed index), so that a
    /// step costs a few operations per column grain and nothing for the others.
    pub fn accumulate<D: Dim>(&mut self, grains: &Grains<D>) {
        // Grains change index when some leave at the edge or the store is re-sorted;
        // either changes its layout count.
        if self.refreshed_layout != Some(grains.layout) || self.since_refresh >= REFRESH_STEPS {
            self.refresh(grains);
        }
        self.since_refresh += 1;
        for m in &self.members {
            debug_assert_eq!(grains.id[m.index as usize], m.id, "grain store reordered");
            let v = &grains.vel[m.index as usize];
            let vr = if D::D == 2 {
                m.out[0] * D::comp(v, 0)
            } else {
                m.out[0] * D::comp(v, 0) + m.out[1] * D::comp(v, 1)
            };
            let b = &mut self.columns[m.column as usize].bins[m.bin as usize];
            b.0 += vr;
            b.1 += 1;
        }
        for c in &mut self.columns {
            c.height_sum += c.height;
        }
        self.steps += 1;
    }

    /// Finds the column grains, the surface lines and every grain's depth bin.
    fn refresh<D: Dim>(&mut self, grains: &Grains<D>) {
        let hw = self.spec.half_width;
        let (lo, hi) = self.reach;
        for c in &mut self.columns {
            for f in &mut c.slot_top {
                f.fill(f64::NEG_INFINITY);
            }
        }
        self.members.clear();
        // Pass 1: membership and the highest top per slot.
        let mut offsets = std::mem::take(&mut self.offsets);
        offsets.clear();
        for i in grains.n_static..grains.len() {
            let p = &grains.pos[i];
            if D::D == 3 && D::comp(p, 1).abs() >= hw {
                continue;
            }
            let rho = D::radial(p);
            if rho <= lo || rho >= hi {
                continue;
            }
            for (k, &r) in self.spec.positions.iter().enumerate() {
                let u = rho - r;
                if u.abs() >= hw {
                    continue;
                }
                let flank = usize::from(D::comp(p, 0) >= 0.0);
                let slots = &mut self.columns[k].slot_top[flank];
                let s = (((u + hw) * self.inv_slot_width) as usize).min(slots.len() - 1);
                let top = D::z(p) + grains.radius[i];
                if top > slots[s] {
                    slots[s] = top;
                }
                let out = if rho > 0.0 {
                    [
                        D::comp(p, 0) / rho,
                        if D::D == 3 { D::comp(p, 1) / rho } else { 0.0 },
                    ]
                } else {
                    // On the axis no direction is outward.
                    [0.0, 0.0]
                };
                self.members.push(Member {
                    index: i as u32,
                    id: grains.id[i],
                    column: k as u32,
                    bin: 0,
                    out,
                });
                offsets.push((u, flank as u8));
                if self.disjoint {
                    break;
                }
            }
        }
        let width = 1.0 / self.inv_slot_width;
        for c in &mut self.columns {
            let (mut sum, mut n) = (0.0, 0.0);
            for f in 0..2 {
                c.line[f] = match surface_line(&c.slot_top[f], hw, width) {
                    Some(line) => {
                        sum += line.0;
                        n += 1.0;
                        line
                    }
                    None => (0.0, 0.0),
                };
            }
            // No grain on either flank: the bare disk.
            c.height = if n > 0.0 { sum / n } else { 0.0 };
        }
        // Pass 2: depth bins below this refresh's surface lines; grains in flight (more
        // than the bins above the surface allow) leave the member list.
        let inv_bin = 1.0 / self.spec.bin;
        let above = self.bins_above as f64 * self.spec.bin;
        let mut kept = 0;
        for (m, &(u, flank)) in offsets.iter().enumerate() {
            let mut member = self.members[m];
            let c = &mut self.columns[member.column as usize];
            let (h, slope) = c.line[flank as usize];
            let z = D::z(&grains.pos[member.index as usize]);
            let j = (h + slope * u - z + above) * inv_bin;
            if j < 0.0 {
                continue;
            }
            let j = j as usize;
            if c.bins.len() <= j {
                c.bins.resize(j + 1, (0.0, 0));
            }
            member.bin = j as u32;
            self.members[kept] = member;
            kept += 1;
        }
        self.members.truncate(kept);
        self.offsets = offsets;
        self.refreshed_layout = Some(grains.layout);
        self.since_refresh = 0;
    }

    /// The profiles averaged over the steps since the last call, in SI units, stamped
    /// `header`; `dt_s` is the simulation step [s]. Starts a new interval. `None` when
    /// no step was accumulated (there is nothing to average).
    pub fn take(&mut self, header: Header, units: &Units, dt_s: f64) -> Option<VelocityProfile> {
        if self.steps == 0 {
            return None;
        }
        let (l, v) = (units.length_m, units.velocity_m_s());
        let steps = self.steps as f64;
        let n_bins = self.columns.iter().map(|c| c.bins.len()).max().unwrap_or(0);
        let positions = self.columns.len();
        let mut msg = VelocityProfile {
            header,
            r: self.spec.positions.iter().map(|r| (r * l) as f32).collect(),
            height: Vec::with_capacity(positions),
            half_width: (self.spec.half_width * l) as f32,
            bin_size: (self.spec.bin * l) as f32,
            n_bins: n_bins as u32,
            depth: Vec::with_capacity(positions * n_bins),
            v_t: Vec::with_capacity(positions * n_bins),
            occupancy: Vec::with_capacity(positions * n_bins),
            interval: (steps * dt_s) as f32,
            steps: self.steps as u32,
        };
        for c in &mut self.columns {
            msg.height.push((c.height_sum / steps * l) as f32);
            for j in 0..n_bins {
                let depth = (j as f64 + 0.5 - self.bins_above as f64) * self.spec.bin;
                let (sum, n) = c.bins.get(j).copied().unwrap_or((0.0, 0));
                msg.depth.push((depth * l) as f32);
                msg.v_t.push(if n > 0 {
                    (sum / n as f64 * v) as f32
                } else {
                    f32::NAN
                });
                msg.occupancy.push((n as f64 / steps) as f32);
            }
            c.height_sum = 0.0;
            c.bins.clear();
        }
        // The bins start empty: members find theirs again at the next step.
        self.refreshed_layout = None;
        self.steps = 0;
        Some(msg)
    }
}

/// The least-squares line through the occupied slots' maxima: (height at the column
/// centre, slope) [d], [1]. One occupied slot: flat at its top; none: `None`.
fn surface_line(slot_top: &[f64], hw: f64, width: f64) -> Option<(f64, f64)> {
    let pts = || {
        slot_top
            .iter()
            .enumerate()
            .map(move |(s, &t)| (-hw + (s as f64 + 0.5) * width, t))
    };
    match crate::analysis::linear_fit(pts()) {
        // The line's value at u = 0.
        Some((b, a, _)) => Some((a, b)),
        // One occupied slot: flat at its top.
        None => pts().find(|p| p.1.is_finite()).map(|p| (p.1, 0.0)),
    }
}

/// The positions of `/velocity_profile` for a scene [m]:
/// [`crate::analysis::DEM_POSITIONS_M`] x R / 40 mm (r = 10, 20, 30 mm on the paper's
/// R = 40 mm disk).
pub fn velocity_profile_positions(scene: &Scene) -> Vec<f64> {
    let scale = scene.base.radius_mm * 1e-3 / crate::analysis::slope::PAPER_RADIUS_M;
    crate::analysis::DEM_POSITIONS_M
        .iter()
        .map(|r| r * scale)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::dim::{Dim2, Dim3};
    use crate::dem::grains::{GrainInit, Kind};

    /// The paper's grains: d = 0.5 mm, g = 9.8 m/s^2.
    fn units() -> Units {
        Units::of(&crate::scene::Scene::default())
    }

    fn spec(positions: Vec<f64>) -> VelocityProfileSpec {
        VelocityProfileSpec {
            positions,
            half_width: 2.5,
            bin: 0.5,
        }
    }

    fn free<D: Dim>(id: u32, pos: D::V, vel: D::V) -> GrainInit<D> {
        GrainInit {
            id,
            pos,
            vel,
            omega: D::ang(0.0, 0.0, 0.0),
            diameter: 1.0,
            kind: Kind::Free,
        }
    }

    #[test]
    fn bad_specs_are_refused_saying_what() {
        for (s, what) in [
            (
                VelocityProfileSpec {
                    half_width: 0.0,
                    ..spec(vec![20.0])
                },
                "half width",
            ),
            (
                VelocityProfileSpec {
                    bin: f64::NAN,
                    ..spec(vec![20.0])
                },
                "bin size",
            ),
            (spec(vec![]), "no analysis positions"),
            (spec(vec![-1.0]), "position -1"),
        ] {
            let e = VelocityProfiler::new(s).unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        }
    }

    #[test]
    fn surface_line_recovers_a_tilted_surface() {
        // Tops on h = 10 - 0.35 u at the five slot centres u = -2, -1, 0, 1, 2.
        let tops: Vec<f64> = (0..5).map(|s| 10.0 - 0.35 * (s as f64 - 2.0)).collect();
        let (h, b) = surface_line(&tops, 2.5, 1.0).unwrap();
        assert!(
            (h - 10.0).abs() < 1e-12 && (b + 0.35).abs() < 1e-12,
            "{h} {b}"
        );
        let mut one = vec![f64::NEG_INFINITY; 5];
        one[3] = 4.0;
        assert_eq!(surface_line(&one, 2.5, 1.0), Some((4.0, 0.0)));
        assert_eq!(surface_line(&[f64::NEG_INFINITY; 5], 2.5, 1.0), None);
    }

    /// A 2D block of grains 5 columns wide on both flanks at r = 20 d, moving outward at
    /// a known speed: every occupied bin gives exactly that speed, the steps counter is
    /// the steps taken, and the depths are measured from the block's top.
    #[test]
    fn a_block_moving_outward_gives_its_speed_in_every_occupied_bin() {
        let (speed, vz) = (0.3, -0.1);
        let mut init = Vec::new();
        let mut id = 0;
        for side in [-1.0f64, 1.0] {
            for col in 0..5 {
                for row in 0..8 {
                    let x = side * (18.0 + col as f64);
                    // Rows of centres at z = 0.5, 1.5, ...: the top is at 8.
                    let z = 0.5 + row as f64;
                    init.push(free::<Dim2>(
                        id,
                        Dim2::vec(x, 0.0, z),
                        Dim2::vec(side * speed, 0.0, vz),
                    ));
                    id += 1;
                }
            }
        }
        let g = Grains::new(&init);
        // A bin size that puts no centre on a bin edge.
        let bin = 0.4;
        let mut p = VelocityProfiler::new(VelocityProfileSpec {
            bin,
            ..spec(vec![20.0])
        })
        .unwrap();
        for _ in 0..7 {
            p.accumulate(&g);
        }
        assert_eq!(p.steps(), 7);
        let m = p.take(Header::default(), &units(), 1e-5).unwrap();
        assert_eq!(p.steps(), 0, "take starts a new interval");
        assert_eq!(m.steps, 7);
        assert!((m.interval as f64 - 7e-5).abs() < 1e-11, "{}", m.interval);
        let l = 5e-4;
        assert!(
            (m.height[0] as f64 - 8.0 * l).abs() < 1e-9,
            "{:?}",
            m.height
        );
        assert!((m.bin_size as f64 - bin * l).abs() < 1e-10);
        let n = m.n_bins as usize;
        assert_eq!((m.depth.len(), m.v_t.len(), m.occupancy.len()), (n, n, n));
        // Depths of the rows of centres below the top: 7.5, 6.5, ..., 0.5 d, 10 grains
        // each (5 columns x 2 flanks).
        let rows: Vec<f64> = (0..8).map(|r| 7.5 - r as f64).collect();
        let v_si = speed * units().velocity_m_s();
        let mut occupied = 0;
        for j in 0..n {
            let z = m.depth[j] as f64 / l;
            if j > 0 {
                let dz = (m.depth[j] - m.depth[j - 1]) as f64 / l;
                assert!((dz - bin).abs() < 1e-5, "bins are {bin} d apart: {dz}");
            }
            if rows.iter().any(|&d| (d - z).abs() < 0.5 * bin) {
                assert!(
                    (m.v_t[j] as f64 - v_si).abs() < 1e-6 * v_si,
                    "bin {j} (z' = {z} d): {}",
                    m.v_t[j]
                );
                assert_eq!(m.occupancy[j], 10.0, "bin {j}");
                occupied += 1;
            } else {
                assert!(m.v_t[j].is_nan() && m.occupancy[j] == 0.0, "bin {j} z' {z}");
            }
        }
        assert_eq!(occupied, 8);
        // The deepest bin is the one holding the bottom row.
        assert!((m.depth[n - 1] as f64 / l - 7.5).abs() < 0.5 * bin);
        // Nothing accumulated since: no message.
        assert!(p.take(Header::default(), &units(), 1e-5).is_none());
    }

    /// Inward-moving grains give a negative v_t; the mean over steps is a mean, not the
    /// last snapshot.
    #[test]
    fn the_mean_is_over_steps_not_the_last_snapshot() {
        let mut g = Grains::new(&[free::<Dim2>(
            0,
            Dim2::vec(20.0, 0.0, 0.5),
            Dim2::vec(-0.2, 0.0, 0.0),
        )]);
        let mut p = VelocityProfiler::new(spec(vec![20.0])).unwrap();
        p.accumulate(&g);
        g.vel[0] = Dim2::vec(0.6, 0.0, 0.0);
        p.accumulate(&g);
        p.accumulate(&g);
        let m = p.take(Header::default(), &units(), 1.0).unwrap();
        let want = (-0.2 + 0.6 + 0.6) / 3.0 * units().velocity_m_s();
        let j = m.v_t.iter().position(|v| v.is_finite()).unwrap();
        assert!((m.v_t[j] as f64 - want).abs() < 1e-6, "{:?}", m.v_t);
        assert!((m.occupancy[j] - 1.0).abs() < 1e-7);
    }

    /// 3D: radial velocity in any direction of the horizontal plane, the slab about the
    /// laser plane, and the column edges.
    #[test]
    fn three_d_uses_the_radial_direction_and_the_laser_plane_slab() {
        let s = 0.25;
        let grains = Grains::new(&[
            // On the laser plane, x < 0 side, moving outward (towards -x).
            free::<Dim3>(0, Dim3::vec(-20.0, 0.0, 0.5), Dim3::vec(-s, 0.0, 0.0)),
            // Off the plane by more than the half width: not sampled, whatever it does.
            free::<Dim3>(1, Dim3::vec(0.0, 20.0, 0.5), Dim3::vec(0.0, 9.0, 0.0)),
            // Outside the column in r.
            free::<Dim3>(2, Dim3::vec(23.0, 0.0, 0.5), Dim3::vec(9.0, 0.0, 0.0)),
            // rho = 20 on a diagonal inside the slab, moving tangentially and outward.
            free::<Dim3>(3, Dim3::vec(19.9, 2.0, 0.5), {
                let (x, y) = (19.9f64, 2.0f64);
                let rho = (x * x + y * y).sqrt();
                // Outward s plus a tangential 0.7 that must not count.
                Dim3::vec(
                    s * x / rho - 0.7 * y / rho,
                    s * y / rho + 0.7 * x / rho,
                    0.0,
                )
            }),
        ]);
        let mut p = VelocityProfiler::new(spec(vec![20.0])).unwrap();
        p.accumulate(&grains);
        let m = p.take(Header::default(), &units(), 1.0).unwrap();
        let occ: f32 = m.occupancy.iter().sum();
        assert_eq!(occ, 2.0, "{:?}", m.occupancy);
        let vs: Vec<f64> = m
            .v_t
            .iter()
            .filter(|v| v.is_finite())
            .map(|&v| v as f64)
            .collect();
        assert_eq!(vs.len(), 1);
        assert!((vs[0] - s * units().velocity_m_s()).abs() < 1e-6, "{vs:?}");
    }

    #[test]
    fn static_and_flying_grains_are_not_counted_and_an_empty_column_is_bare_disk() {
        let mut init = vec![GrainInit {
            kind: Kind::Base,
            ..free::<Dim2>(0, Dim2::vec(20.0, 0.0, -0.5), Dim2::vec(0.0, 0.0, 0.0))
        }];
        // One layer at x = 18..22 d.
        for k in 0..5 {
            init.push(free::<Dim2>(
                1 + k,
                Dim2::vec(18.0 + k as f64, 0.0, 0.5),
                Dim2::vec(0.1, 0.0, 0.0),
            ));
        }
        // A grain in flight 6 d above the middle of the layer.
        init.push(free::<Dim2>(
            9,
            Dim2::vec(20.0, 0.0, 6.5),
            Dim2::vec(5.0, 0.0, 0.0),
        ));
        let grains = Grains::new(&init);
        let mut p = VelocityProfiler::new(spec(vec![20.0, 40.0])).unwrap();
        p.accumulate(&grains);
        let m = p.take(Header::default(), &units(), 1.0).unwrap();
        let n = m.n_bins as usize;
        // As in Eq. (13), the flier is its slot's highest top: the surface is the mean of
        // four tops at 1 d and one at 7 d.
        let l = 5e-4;
        assert!(
            (m.height[0] as f64 / l - 2.2).abs() < 1e-5,
            "{:?}",
            m.height
        );
        let speeds: Vec<f32> = m.v_t[..n]
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .collect();
        let v = 0.1 * units().velocity_m_s();
        assert!(
            !speeds.is_empty() && speeds.iter().all(|&s| (s as f64 - v).abs() < 1e-6),
            "the flying grain and the base are not in any bin: {speeds:?}"
        );
        assert_eq!(m.occupancy[..n].iter().sum::<f32>(), 5.0);
        // Position 40 d has no grain: the bare disk, every bin empty.
        assert_eq!(m.height[1], 0.0);
        assert!(m.v_t[n..].iter().all(|v| v.is_nan()));
        assert!(m.occupancy[n..].iter().all(|&o| o == 0.0));
    }

    /// Grains leaving the store between steps (at the disk's edge) are noticed at once:
    /// the next step samples the grains that are left, by their new indices.
    #[test]
    fn grains_removed_between_steps_are_not_sampled_after() {
        let mut g = Grains::new(&[
            free::<Dim2>(0, Dim2::vec(19.0, 0.0, 0.5), Dim2::vec(0.1, 0.0, 0.0)),
            free::<Dim2>(1, Dim2::vec(20.0, 0.0, 0.5), Dim2::vec(0.3, 0.0, 0.0)),
            free::<Dim2>(2, Dim2::vec(21.0, 0.0, 0.5), Dim2::vec(0.5, 0.0, 0.0)),
        ]);
        let mut p = VelocityProfiler::new(spec(vec![20.0])).unwrap();
        p.accumulate(&g);
        g.remove_flagged(&[true, false, false]);
        p.accumulate(&g);
        let m = p.take(Header::default(), &units(), 1.0).unwrap();
        let (sum, n): (f64, f32) = m
            .v_t
            .iter()
            .zip(&m.occupancy)
            .filter(|(v, _)| v.is_finite())
            .fold((0.0, 0.0), |(s, n), (&v, &o)| {
                (s + v as f64 * o as f64, n + o)
            });
        assert_eq!(n, 2.5, "3 grains, then 2, over 2 steps");
        let want = (0.1 + 0.3 + 0.5 + 0.3 + 0.5) / 2.0 * units().velocity_m_s();
        assert!((sum - want).abs() < 1e-6, "{sum} {want}");
    }

    /// Flanks of unequal height: each grain's depth is measured from its own flank's
    /// surface, and the height is the mean of the two.
    #[test]
    fn each_flank_has_its_own_surface() {
        let mut init = Vec::new();
        let mut id = 0;
        for (side, rows) in [(-1.0f64, 8), (1.0, 4)] {
            for col in 0..5 {
                for row in 0..rows {
                    init.push(free::<Dim2>(
                        id,
                        Dim2::vec(side * (18.0 + col as f64), 0.0, 0.5 + row as f64),
                        Dim2::vec(side * 0.2, 0.0, 0.0),
                    ));
                    id += 1;
                }
            }
        }
        let g = Grains::new(&init);
        let mut p = VelocityProfiler::new(VelocityProfileSpec {
            bin: 0.4,
            ..spec(vec![20.0])
        })
        .unwrap();
        p.accumulate(&g);
        let m = p.take(Header::default(), &units(), 1.0).unwrap();
        let l = 5e-4;
        assert!(
            (m.height[0] as f64 / l - 6.0).abs() < 1e-5,
            "{:?}",
            m.height
        );
        // The four rows below each flank's own surface (z' = 0.5 .. 3.5 d) hold both
        // flanks' grains (5 + 5); the deeper ones only the high flank's.
        let occ = |z: f64| -> f32 {
            (0..m.n_bins as usize)
                .filter(|&j| ((m.depth[j] as f64 / l) - z).abs() < 0.2)
                .map(|j| m.occupancy[j])
                .sum()
        };
        for row in 0..8 {
            let z = 0.5 + row as f64;
            assert_eq!(occ(z), if row < 4 { 10.0 } else { 5.0 }, "z' = {z} d");
        }
        assert_eq!(m.occupancy.iter().sum::<f32>(), 60.0);
    }
}
