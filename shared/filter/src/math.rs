//! Small 3-vector helpers for the hot path (no allocation, no nalgebra
//! dispatch).

pub(crate) type V3 = [f64; 3];

#[inline(always)]
pub(crate) fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
pub(crate) fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

#[inline(always)]
pub(crate) fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline(always)]
pub(crate) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline(always)]
pub(crate) fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[inline(always)]
pub(crate) fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Largest magnitude taken as a measurement (m/s^2 or rad/s): beyond it a
/// value is no reading of any device, and squaring it would overflow.
pub(crate) const MAX_ABS: f64 = 1e6;

/// Finite and within [`MAX_ABS`] on every axis.
#[inline(always)]
pub(crate) fn is_plausible3(a: V3) -> bool {
    a[0].abs() < MAX_ABS && a[1].abs() < MAX_ABS && a[2].abs() < MAX_ABS
}

#[inline(always)]
pub(crate) fn is_finite3(a: V3) -> bool {
    a[0].is_finite() && a[1].is_finite() && a[2].is_finite()
}

/// Inclination (degrees) of unit vector `up` from axis `k`.
#[inline(always)]
pub(crate) fn incl_deg(up: V3, k: usize) -> f64 {
    up[k].clamp(-1.0, 1.0).acos().to_degrees()
}

pub(crate) type M3 = [[f64; 3]; 3];

/// Inverse of a symmetric positive-definite 3x3 matrix (adjugate); `None`
/// when it is singular.
pub(crate) fn inv3(m: &M3) -> Option<M3> {
    let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
    let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
    let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
    if !(det.is_finite() && det.abs() > 1e-300) {
        return None;
    }
    let d = 1.0 / det;
    Some([
        [
            c00 * d,
            (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * d,
            (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * d,
        ],
        [
            c01 * d,
            (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * d,
            (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * d,
        ],
        [
            c02 * d,
            (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * d,
            (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * d,
        ],
    ])
}

#[inline(always)]
pub(crate) fn mat_vec(m: &M3, v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}
