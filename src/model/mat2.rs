//! Two-vectors and 2×2 matrices over any [`Scalar`], so that the arm model and the control law are
//! written once and evaluate in `f64`, in dual numbers (directional derivatives) and in
//! second-order jets (exact time derivatives along the flow).
//!
//! nalgebra's fixed-size types need `RealField`, which num-dual only offers behind its nalgebra
//! feature and at a cost in genericity; the arm is planar with two joints, so these few operations are
//! all the law needs.

use num_dual::DualNum;
use std::ops::{Add, Index, IndexMut, Mul, Neg, Sub};

/// A real number or a (nested) dual number whose innermost field is `f64`.
pub trait Scalar: DualNum<Primitive = f64> + Copy {}
impl<S: DualNum<Primitive = f64> + Copy> Scalar for S {}

/// Lifts a constant into any scalar type.
#[inline]
pub fn c<S: Scalar>(x: f64) -> S {
    S::from(x)
}

/// A column 2-vector (joint space or workspace).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vec2<S>(pub [S; 2]);

/// A 2×2 matrix, row-major.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mat2<S>(pub [[S; 2]; 2]);

impl<S: Scalar> Vec2<S> {
    pub fn new(a: S, b: S) -> Self {
        Vec2([a, b])
    }
    pub fn zero() -> Self {
        Vec2([S::zero(), S::zero()])
    }
    pub fn from_f64(v: [f64; 2]) -> Self {
        Vec2([c(v[0]), c(v[1])])
    }
    /// Real parts, dropping every derivative.
    pub fn re(&self) -> [f64; 2] {
        [self.0[0].re(), self.0[1].re()]
    }
    pub fn dot(&self, o: &Self) -> S {
        self.0[0] * o.0[0] + self.0[1] * o.0[1]
    }
    /// Product with a diagonal matrix given by its diagonal (the gains and stiffnesses).
    pub fn scale(&self, d: [f64; 2]) -> Self {
        Vec2([self.0[0] * d[0], self.0[1] * d[1]])
    }
    /// Componentwise map.
    pub fn map<R: Scalar>(&self, f: impl Fn(S) -> R) -> Vec2<R> {
        Vec2([f(self.0[0]), f(self.0[1])])
    }
}

impl<S: Scalar> Mat2<S> {
    pub fn new(a: S, b: S, cc: S, d: S) -> Self {
        Mat2([[a, b], [cc, d]])
    }
    pub fn identity() -> Self {
        Mat2([[S::one(), S::zero()], [S::zero(), S::one()]])
    }
    pub fn diag(d: [f64; 2]) -> Self {
        Mat2([[c(d[0]), S::zero()], [S::zero(), c(d[1])]])
    }
    pub fn transpose(&self) -> Self {
        let m = &self.0;
        Mat2([[m[0][0], m[1][0]], [m[0][1], m[1][1]]])
    }
    pub fn det(&self) -> S {
        let m = &self.0;
        m[0][0] * m[1][1] - m[0][1] * m[1][0]
    }
    /// The adjugate: `A · adj(A) = det(A) · I`.
    pub fn adjugate(&self) -> Self {
        let m = &self.0;
        Mat2([[m[1][1], -m[0][1]], [-m[1][0], m[0][0]]])
    }
    /// The plain inverse; the caller guarantees `det ≠ 0` (the mass matrix is positive definite).
    pub fn inverse(&self) -> Self {
        self.adjugate() * self.det().recip()
    }
    /// Solves `A x = b` for a nonsingular `A`.
    pub fn solve(&self, b: &Vec2<S>) -> Vec2<S> {
        (self.adjugate() * *b) * self.det().recip()
    }
    pub fn re(&self) -> [[f64; 2]; 2] {
        let m = &self.0;
        [[m[0][0].re(), m[0][1].re()], [m[1][0].re(), m[1][1].re()]]
    }
}

impl<S> Index<usize> for Vec2<S> {
    type Output = S;
    fn index(&self, i: usize) -> &S {
        &self.0[i]
    }
}
impl<S> IndexMut<usize> for Vec2<S> {
    fn index_mut(&mut self, i: usize) -> &mut S {
        &mut self.0[i]
    }
}

impl<S: Scalar> Add for Vec2<S> {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Vec2([self.0[0] + o.0[0], self.0[1] + o.0[1]])
    }
}
impl<S: Scalar> Sub for Vec2<S> {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Vec2([self.0[0] - o.0[0], self.0[1] - o.0[1]])
    }
}
impl<S: Scalar> Neg for Vec2<S> {
    type Output = Self;
    fn neg(self) -> Self {
        Vec2([-self.0[0], -self.0[1]])
    }
}
impl<S: Scalar> Mul<S> for Vec2<S> {
    type Output = Self;
    fn mul(self, k: S) -> Self {
        Vec2([self.0[0] * k, self.0[1] * k])
    }
}
impl<S: Scalar> Add for Mat2<S> {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        let (a, b) = (&self.0, &o.0);
        Mat2([
            [a[0][0] + b[0][0], a[0][1] + b[0][1]],
            [a[1][0] + b[1][0], a[1][1] + b[1][1]],
        ])
    }
}
impl<S: Scalar> Sub for Mat2<S> {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        let (a, b) = (&self.0, &o.0);
        Mat2([
            [a[0][0] - b[0][0], a[0][1] - b[0][1]],
            [a[1][0] - b[1][0], a[1][1] - b[1][1]],
        ])
    }
}
impl<S: Scalar> Mul<S> for Mat2<S> {
    type Output = Self;
    fn mul(self, k: S) -> Self {
        let a = &self.0;
        Mat2([[a[0][0] * k, a[0][1] * k], [a[1][0] * k, a[1][1] * k]])
    }
}
impl<S: Scalar> Mul<Vec2<S>> for Mat2<S> {
    type Output = Vec2<S>;
    fn mul(self, v: Vec2<S>) -> Vec2<S> {
        let a = &self.0;
        Vec2([
            a[0][0] * v.0[0] + a[0][1] * v.0[1],
            a[1][0] * v.0[0] + a[1][1] * v.0[1],
        ])
    }
}
impl<S: Scalar> Mul for Mat2<S> {
    type Output = Self;
    fn mul(self, o: Self) -> Self {
        let (a, b) = (&self.0, &o.0);
        let e = |i: usize, j: usize| a[i][0] * b[0][j] + a[i][1] * b[1][j];
        Mat2([[e(0, 0), e(0, 1)], [e(1, 0), e(1, 1)]])
    }
}
