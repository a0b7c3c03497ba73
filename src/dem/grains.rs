//! The grain store: one flat array per field (structure of arrays), as the hot loops
//! want it.
//!
//! Static grains (the vibrating base and fixed obstacles) come first, at indices
//! `0..n_static`, and never move in the arrays; free grains follow. Every grain carries a
//! stable `id` that survives removals and re-orderings, so contact history and outputs
//! can refer to grains across neighbour-list rebuilds and re-orderings.
//! All quantities are in the model's dimensionless units (d = m = g = 1).

use super::dim::{Dim, Quantity};

/// How a grain moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Integrated by Newton's equations.
    Free,
    /// Part of the base: follows the prescribed vertical drive z_b(t).
    Base,
    /// An immobile obstacle.
    Fixed,
}

/// Initial state of one grain, for building a store.
#[derive(Clone, Copy, Debug)]
pub struct GrainInit<D: Dim> {
    /// Stable identifier.
    pub id: u32,
    /// Position of the centre [d].
    pub pos: D::V,
    /// Velocity [sqrt(g d)].
    pub vel: D::V,
    /// Angular velocity [sqrt(g/d)].
    pub omega: D::W,
    /// Diameter [d].
    pub diameter: f64,
    /// How it moves.
    pub kind: Kind,
}

/// All grains of a simulation, structure of arrays.
#[derive(Clone, Debug)]
pub struct Grains<D: Dim> {
    /// Stable identifiers.
    pub id: Vec<u32>,
    /// Centre positions [d].
    pub pos: Vec<D::V>,
    /// Velocities [sqrt(g d)].
    pub vel: Vec<D::V>,
    /// Angular velocities [sqrt(g/d)].
    pub omega: Vec<D::W>,
    /// Total force of the current step [m g].
    pub force: Vec<D::V>,
    /// Total torque of the current step [m g d].
    pub torque: Vec<D::W>,
    /// Radii [d].
    pub radius: Vec<f64>,
    /// Masses [m]; static grains carry the mass their size would give (unused).
    pub mass: Vec<f64>,
    /// 1 / mass, 0 for static grains.
    pub inv_mass: Vec<f64>,
    /// 1 / moment of inertia, 0 for static grains (and for free grains whose rotation a
    /// caller has locked).
    pub inv_inertia: Vec<f64>,
    /// Number of static grains (they occupy indices `0..n_static`).
    pub n_static: usize,
    /// Rest positions of the static grains (the base is displaced from these by z_b).
    pub home: Vec<D::V>,
    /// Kind of each static grain (Base or Fixed), indexed like `home`.
    pub static_kind: Vec<Kind>,
    /// Changes whenever grains move between indices (removal, re-ordering), so that a
    /// caller holding indices knows when to find its grains again.
    pub layout: u64,
}

/// Mass of a grain of diameter `d` (in units of the largest diameter) at constant density.
pub fn mass_of<D: Dim>(diameter: f64) -> f64 {
    diameter.powi(D::MASS_EXP)
}

/// How a grain's mass and moment of inertia follow from its diameter d [d]:
/// m = d^mass_exp [m], I = inertia m d^2 [m d^2].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Body {
    /// Mass exponent: 2 for a disk of constant areal density, 3 for a sphere.
    pub mass_exp: i32,
    /// Moment-of-inertia factor: 1/8 for a disk, 1/10 for a sphere.
    pub inertia: f64,
}

impl Body {
    /// The body of the dimension: a disk in 2D, a sphere in 3D.
    pub fn of<D: Dim>() -> Body {
        Body {
            mass_exp: D::MASS_EXP,
            inertia: D::INERTIA,
        }
    }

    /// A sphere moving in a plane (a 2D model's grains with a sphere's mass and inertia).
    pub const SPHERE: Body = Body {
        mass_exp: 3,
        inertia: 0.1,
    };
}

impl<D: Dim> Grains<D> {
    /// Builds a store; static grains are moved to the front, free grains keep their order.
    pub fn new(grains: &[GrainInit<D>]) -> Self {
        let mut g = Grains {
            id: Vec::new(),
            pos: Vec::new(),
            vel: Vec::new(),
            omega: Vec::new(),
            force: Vec::new(),
            torque: Vec::new(),
            radius: Vec::new(),
            mass: Vec::new(),
            inv_mass: Vec::new(),
            inv_inertia: Vec::new(),
            n_static: 0,
            home: Vec::new(),
            static_kind: Vec::new(),
            layout: 0,
        };
        let statics = grains.iter().filter(|gi| gi.kind != Kind::Free);
        let frees = grains.iter().filter(|gi| gi.kind == Kind::Free);
        for gi in statics.chain(frees) {
            let r = 0.5 * gi.diameter;
            let m = mass_of::<D>(gi.diameter);
            let free = gi.kind == Kind::Free;
            g.id.push(gi.id);
            g.pos.push(gi.pos);
            g.vel.push(if free { gi.vel } else { D::V::zero() });
            g.omega.push(if free { gi.omega } else { D::W::zero() });
            g.force.push(D::V::zero());
            g.torque.push(D::W::zero());
            g.radius.push(r);
            g.mass.push(m);
            g.inv_mass.push(if free { 1.0 / m } else { 0.0 });
            g.inv_inertia.push(if free {
                1.0 / (D::INERTIA * m * gi.diameter * gi.diameter)
            } else {
                0.0
            });
            if !free {
                g.n_static += 1;
                g.home.push(gi.pos);
                g.static_kind.push(gi.kind);
            }
        }
        g
    }

    /// Why this store, read from a file, cannot be simulated: a repeated id, a
    /// diameter that is not finite and positive, or a position, velocity, angular
    /// velocity, force or torque that is not finite. `Ok` when none is.
    pub fn check(&self) -> Result<(), String> {
        let mut ids: Vec<(u32, usize)> = self.id.iter().copied().zip(0..).collect();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(format!(
                "grain id {} is used twice (grains {} and {})",
                w[0].0, w[0].1, w[1].1
            ));
        }
        for i in 0..self.len() {
            let d = 2.0 * self.radius[i];
            if !(d.is_finite() && d > 0.0) {
                return Err(format!(
                    "grain {} (id {}) has diameter {d}, not a finite positive number",
                    i, self.id[i]
                ));
            }
            let fields = [
                ("position", self.pos[i].is_finite()),
                ("velocity", self.vel[i].is_finite()),
                ("angular velocity", self.omega[i].is_finite()),
                ("force", self.force[i].is_finite()),
                ("torque", self.torque[i].is_finite()),
            ];
            if let Some((what, _)) = fields.iter().find(|(_, ok)| !ok) {
                return Err(format!(
                    "grain {} (id {}) has a {what} that is not finite",
                    i, self.id[i]
                ));
            }
        }
        Ok(())
    }

    /// The store with masses and moments of inertia of another [`Body`] (the same
    /// arithmetic as [`Grains::new`] for `Body::of::<D>()`).
    pub fn with_body(mut self, body: Body) -> Self {
        for i in 0..self.len() {
            let d = 2.0 * self.radius[i];
            let m = d.powi(body.mass_exp);
            let free = i >= self.n_static;
            self.mass[i] = m;
            self.inv_mass[i] = if free { 1.0 / m } else { 0.0 };
            self.inv_inertia[i] = if free {
                1.0 / (body.inertia * m * d * d)
            } else {
                0.0
            };
        }
        self
    }

    /// Number of grains, static included.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True when there are no grains at all.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Number of free (moving) grains.
    pub fn n_free(&self) -> usize {
        self.len() - self.n_static
    }

    /// Largest radius present [d] (0 when empty).
    pub fn max_radius(&self) -> f64 {
        self.radius.iter().copied().fold(0.0, f64::max)
    }

    /// Drops the free grains whose index is flagged in `remove` (indexed like the
    /// store); order is kept. Returns the number removed.
    pub fn remove_flagged(&mut self, remove: &[bool]) -> usize {
        debug_assert_eq!(remove.len(), self.len());
        debug_assert!(remove[..self.n_static].iter().all(|r| !r));
        let before = self.len();
        let Some(from) = remove.iter().position(|&r| r) else {
            return 0;
        };
        per_grain_field!(self, compact(remove, from));
        self.layout += 1;
        before - self.len()
    }

    /// Re-orders the free grains: the free grain at index `n_static + k` afterwards is
    /// the one at `order[k]` before. `order` is a permutation of `n_static..len()`.
    pub fn permute_free(&mut self, order: &[u32]) {
        let n0 = self.n_static;
        assert_eq!(
            order.len(),
            self.len() - n0,
            "not a permutation of the free grains"
        );
        fn gather<T: Copy>(v: &mut [T], n0: usize, order: &[u32]) {
            let moved: Vec<T> = order.iter().map(|&i| v[i as usize]).collect();
            v[n0..].copy_from_slice(&moved);
        }
        per_grain_field!(self, gather(n0, order));
        self.layout += 1;
    }

    /// Kinetic energy (translational + rotational) of the free grains [m g d], summed in
    /// a fixed order so that it does not depend on the thread count.
    pub fn kinetic_energy(&self) -> f64 {
        (self.n_static..self.len())
            .map(|i| self.kinetic_energy_of(i))
            .sum()
    }

    /// Kinetic energy of grain `i`, translation and rotation [m g d].
    pub fn kinetic_energy_of(&self, i: usize) -> f64 {
        let mut e = 0.5 * self.mass[i] * self.vel[i].norm2();
        if self.inv_inertia[i] > 0.0 {
            e += 0.5 * self.omega[i].norm2() / self.inv_inertia[i];
        }
        e
    }

    /// Gravitational potential energy of the free grains relative to z = 0 [m g d] for
    /// gravity `g` (a vector in units of g).
    pub fn potential_energy(&self, g: &D::V) -> f64 {
        let mut e = 0.0;
        for i in self.n_static..self.len() {
            e -= self.mass[i] * self.pos[i].dot(g);
        }
        e
    }
}

/// Keeps the elements whose `remove` flag is false, in order.
/// Calls `f(&mut field, args..)` on every per-grain array of the store (static and free
/// grains), so that removal and re-ordering cannot miss one.
macro_rules! per_grain_field {
    ($g:expr, $f:ident($($arg:expr),*)) => {
        $f(&mut $g.id, $($arg),*);
        $f(&mut $g.pos, $($arg),*);
        $f(&mut $g.vel, $($arg),*);
        $f(&mut $g.omega, $($arg),*);
        $f(&mut $g.force, $($arg),*);
        $f(&mut $g.torque, $($arg),*);
        $f(&mut $g.radius, $($arg),*);
        $f(&mut $g.mass, $($arg),*);
        $f(&mut $g.inv_mass, $($arg),*);
        $f(&mut $g.inv_inertia, $($arg),*);
    };
}
use per_grain_field;

/// Drops the elements flagged in `remove` (indexed like `v`), keeping the order; only
/// the tail from the first flagged one moves.
pub(crate) fn compact_flagged<T: Copy>(v: &mut Vec<T>, remove: &[bool]) {
    if let Some(from) = remove.iter().position(|&r| r) {
        compact(v, remove, from);
    }
}

/// Drops the elements flagged in `remove`, none of which is before `from`: only the tail
/// moves (a grain leaving the disk sits anywhere in the spatial order).
fn compact<T: Copy>(v: &mut Vec<T>, remove: &[bool], from: usize) {
    let mut w = from;
    for r in from..v.len() {
        if !remove[r] {
            v[w] = v[r];
            w += 1;
        }
    }
    v.truncate(w);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::dim::Dim2;

    #[test]
    fn a_sphere_body_in_2d_has_a_spheres_mass_and_inertia() {
        let init = [GrainInit::<Dim2> {
            id: 0,
            pos: Dim2::vec(0.0, 0.0, 1.0),
            vel: Dim2::vec(0.0, 0.0, 0.0),
            omega: 0.0,
            diameter: 0.8,
            kind: Kind::Free,
        }];
        let disk = Grains::new(&init);
        assert_eq!(
            Grains::new(&init).with_body(Body::of::<Dim2>()).mass,
            disk.mass
        );
        assert!((disk.mass[0] - 0.64).abs() < 1e-15);
        let g = Grains::new(&init).with_body(Body::SPHERE);
        assert!((g.mass[0] - 0.512).abs() < 1e-15);
        assert!((1.0 / g.inv_inertia[0] - 0.1 * 0.512 * 0.64).abs() < 1e-15);
    }
}
