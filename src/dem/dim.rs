//! What differs between the 2D (disks in the x-z plane) and the 3D (spheres) model.
//!
//! Everything else in the DEM core is written once, generic over [`Dim`]. Positions and
//! velocities are nalgebra vectors; angular velocity is a scalar in 2D (the rotation
//! about the y axis, so that the 2D model is the y = 0 slice of the 3D one) and a vector
//! in 3D. The last component of a position is always the vertical z.

use nalgebra::{Vector2, Vector3};
use std::fmt::Debug;
use std::ops::{Add, AddAssign, Mul, Neg, Sub, SubAssign};

/// Arithmetic every per-grain quantity (position, velocity, angular velocity) supports.
pub trait Quantity:
    Copy
    + Debug
    + PartialEq
    + Send
    + Sync
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Neg<Output = Self>
    + Mul<f64, Output = Self>
    + AddAssign
    + SubAssign
{
    /// The zero value.
    fn zero() -> Self;
    /// Scalar product.
    fn dot(&self, other: &Self) -> f64;
    /// Squared Euclidean norm.
    fn norm2(&self) -> f64 {
        self.dot(self)
    }
    /// True when every component is finite.
    fn is_finite(&self) -> bool;
}

impl Quantity for f64 {
    #[inline(always)]
    fn zero() -> Self {
        0.0
    }
    #[inline(always)]
    fn dot(&self, other: &Self) -> f64 {
        self * other
    }
    #[inline(always)]
    fn is_finite(&self) -> bool {
        f64::is_finite(*self)
    }
}

impl Quantity for Vector2<f64> {
    #[inline(always)]
    fn zero() -> Self {
        Vector2::zeros()
    }
    #[inline(always)]
    fn dot(&self, other: &Self) -> f64 {
        self.x * other.x + self.y * other.y
    }
    #[inline(always)]
    fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

impl Quantity for Vector3<f64> {
    #[inline(always)]
    fn zero() -> Self {
        Vector3::zeros()
    }
    #[inline(always)]
    fn dot(&self, other: &Self) -> f64 {
        self.x * other.x + self.y * other.y + self.z * other.z
    }
    #[inline(always)]
    fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

/// The dimension of the model: [`Dim2`] or [`Dim3`].
pub trait Dim: Copy + Debug + Send + Sync + 'static {
    /// Number of spatial dimensions.
    const D: usize;
    /// Position, velocity and force vectors.
    type V: Quantity;
    /// Angular velocity and torque: a scalar (about y) in 2D, a vector in 3D.
    type W: Quantity;

    /// Moment of inertia factor: I = INERTIA * m * d^2 (disk 1/8, sphere 1/10).
    const INERTIA: f64;
    /// Mass scales as d^MASS_EXP at constant density.
    const MASS_EXP: i32;

    /// w x v (velocity of a point at lever arm v of a body spinning at w).
    fn cross_wv(w: Self::W, v: Self::V) -> Self::V;
    /// a x b (torque of force b at lever arm a).
    fn cross_vv(a: Self::V, b: Self::V) -> Self::W;
    /// Vector from physical coordinates; `y` is ignored in 2D.
    fn vec(x: f64, y: f64, z: f64) -> Self::V;
    /// Angular velocity from its physical components; only `wy` is kept in 2D.
    fn ang(wx: f64, wy: f64, wz: f64) -> Self::W;
    /// The components (x, y, z) of a vector; y = 0 in 2D.
    fn xyz(v: &Self::V) -> [f64; 3];
    /// Vertical component z.
    fn z(v: &Self::V) -> f64;
    /// Horizontal distance from the vertical axis through the origin: |x| in 2D,
    /// sqrt(x^2 + y^2) in 3D.
    fn radial(v: &Self::V) -> f64;
    /// Its square, x^2 in 2D and x^2 + y^2 in 3D (no square root in per-step checks).
    fn radial2(v: &Self::V) -> f64;
    /// Unit vertical vector (0, .., 1).
    fn up() -> Self::V;
    /// Component `k` (0 = x; the last is z).
    fn comp(v: &Self::V, k: usize) -> f64;
    /// The components (wx, wy, wz) of an angular velocity, bit for bit; wx = wz = 0 in
    /// 2D.
    fn ang_xyz(w: &Self::W) -> [f64; 3];
}

/// Disks in the x-z plane; angular velocity is the scalar rotation rate about y.
#[derive(Clone, Copy, Debug, Default)]
pub struct Dim2;

/// Spheres in 3D.
#[derive(Clone, Copy, Debug, Default)]
pub struct Dim3;

impl Dim for Dim2 {
    const D: usize = 2;
    type V = Vector2<f64>;
    type W = f64;
    const INERTIA: f64 = 1.0 / 8.0;
    const MASS_EXP: i32 = 2;

    // Vectors are (x, z); w is the y component of the 3D angular velocity, so
    // (0, w, 0) x (vx, 0, vz) = (w vz, 0, -w vx).
    #[inline(always)]
    fn cross_wv(w: f64, v: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(w * v.y, -w * v.x)
    }
    #[inline(always)]
    fn cross_vv(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
        a.y * b.x - a.x * b.y
    }
    fn vec(x: f64, _y: f64, z: f64) -> Vector2<f64> {
        Vector2::new(x, z)
    }
    fn ang(_wx: f64, wy: f64, _wz: f64) -> f64 {
        wy
    }
    fn ang_xyz(w: &f64) -> [f64; 3] {
        [0.0, *w, 0.0]
    }
    fn xyz(v: &Vector2<f64>) -> [f64; 3] {
        [v.x, 0.0, v.y]
    }
    #[inline(always)]
    fn z(v: &Vector2<f64>) -> f64 {
        v.y
    }
    #[inline(always)]
    fn radial(v: &Vector2<f64>) -> f64 {
        v.x.abs()
    }
    #[inline(always)]
    fn radial2(v: &Vector2<f64>) -> f64 {
        v.x * v.x
    }
    fn up() -> Vector2<f64> {
        Vector2::new(0.0, 1.0)
    }
    #[inline(always)]
    fn comp(v: &Vector2<f64>, k: usize) -> f64 {
        v[k]
    }
}

impl Dim for Dim3 {
    const D: usize = 3;
    type V = Vector3<f64>;
    type W = Vector3<f64>;
    const INERTIA: f64 = 1.0 / 10.0;
    const MASS_EXP: i32 = 3;

    #[inline(always)]
    fn cross_wv(w: Vector3<f64>, v: Vector3<f64>) -> Vector3<f64> {
        w.cross(&v)
    }
    #[inline(always)]
    fn cross_vv(a: Vector3<f64>, b: Vector3<f64>) -> Vector3<f64> {
        a.cross(&b)
    }
    fn vec(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }
    fn ang(wx: f64, wy: f64, wz: f64) -> Vector3<f64> {
        Vector3::new(wx, wy, wz)
    }
    fn ang_xyz(w: &Vector3<f64>) -> [f64; 3] {
        [w.x, w.y, w.z]
    }
    fn xyz(v: &Vector3<f64>) -> [f64; 3] {
        [v.x, v.y, v.z]
    }
    #[inline(always)]
    fn z(v: &Vector3<f64>) -> f64 {
        v.z
    }
    #[inline(always)]
    fn radial(v: &Vector3<f64>) -> f64 {
        (v.x * v.x + v.y * v.y).sqrt()
    }
    #[inline(always)]
    fn radial2(v: &Vector3<f64>) -> f64 {
        v.x * v.x + v.y * v.y
    }
    fn up() -> Vector3<f64> {
        Vector3::new(0.0, 0.0, 1.0)
    }
    #[inline(always)]
    fn comp(v: &Vector3<f64>, k: usize) -> f64 {
        v[k]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 2D model must be the y = 0 slice of the 3D one, or torques and tangential
    /// velocities would have opposite signs between the two.
    #[test]
    fn two_d_cross_products_match_the_3d_slice() {
        let (w, v) = (0.7, Vector2::new(0.3, -1.1));
        let w3 = Vector3::new(0.0, w, 0.0);
        let v3 = Vector3::new(v.x, 0.0, v.y);
        let c3 = w3.cross(&v3);
        let c2 = Dim2::cross_wv(w, v);
        assert!((c2.x - c3.x).abs() < 1e-15 && (c2.y - c3.z).abs() < 1e-15 && c3.y == 0.0);
        let (a, b) = (Vector2::new(0.2, 0.9), Vector2::new(-0.4, 0.5));
        let t3 = Vector3::new(a.x, 0.0, a.y).cross(&Vector3::new(b.x, 0.0, b.y));
        assert!((Dim2::cross_vv(a, b) - t3.y).abs() < 1e-15);
    }
}
