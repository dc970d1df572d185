//! The filter's 3-D algebra: nalgebra's fixed-size types, the vocabulary of
//! the workspace (the simulator and the device calibrations use them too).
//! A `Vector3` in the serialised state is the array `[x, y, z]` it was
//! before; covariance matrices stay arrays of rows (`p[i][j]`), the
//! checkpoint's form.
//!
//! nalgebra's `dot`, `norm`, `cross` and element-wise operators on
//! `Vector3<f64>` evaluate in the order the hand-written helpers did, so
//! every estimate is bit-for-bit what it was; the few products whose order
//! nalgebra would change (`mat_vec`, `inv3`) are written out.

/// A 3-vector.
pub(crate) type V3 = nalgebra::Vector3<f64>;

/// A 3x3 matrix.
pub(crate) type M3 = nalgebra::Matrix3<f64>;

/// Largest magnitude taken as a measurement (m/s^2 or rad/s): beyond it a
/// value is no reading of any device, and squaring it would overflow.
pub(crate) const MAX_ABS: f64 = 1e6;

/// Innovations beyond a Huber limit scaled to it, their direction kept:
/// `z * sqrt(lim2 / z2)` for `z2 = |z|^2 > lim2` (the caller's test). The
/// rare case of the accelerometer-only and strapdown updates, out of line:
/// a branch on the hot path instead of a division and a square root.
#[cold]
#[inline(never)]
pub(crate) fn huber(z: &mut [f64; 3], lim2: f64, z2: f64) {
    let wz = (lim2 / z2).sqrt();
    for v in z.iter_mut() {
        *v *= wz;
    }
}

/// Finite and within [`MAX_ABS`] on every axis.
#[inline(always)]
pub(crate) fn is_plausible3(a: &V3) -> bool {
    a[0].abs() < MAX_ABS && a[1].abs() < MAX_ABS && a[2].abs() < MAX_ABS
}

#[inline(always)]
pub(crate) fn is_finite3(a: &V3) -> bool {
    a[0].is_finite() && a[1].is_finite() && a[2].is_finite()
}

/// Inclination (degrees) of unit vector `up` from axis `k`.
#[inline(always)]
pub(crate) fn incl_deg(up: &V3, k: usize) -> f64 {
    up[k].clamp(-1.0, 1.0).acos().to_degrees()
}

/// Inverse of a symmetric positive-definite 3x3 matrix (adjugate); `None`
/// when it is singular.
pub(crate) fn inv3(m: &M3) -> Option<M3> {
    let c00 = m[(1, 1)] * m[(2, 2)] - m[(1, 2)] * m[(2, 1)];
    let c01 = m[(1, 2)] * m[(2, 0)] - m[(1, 0)] * m[(2, 2)];
    let c02 = m[(1, 0)] * m[(2, 1)] - m[(1, 1)] * m[(2, 0)];
    let det = m[(0, 0)] * c00 + m[(0, 1)] * c01 + m[(0, 2)] * c02;
    if !(det.is_finite() && det.abs() > 1e-300) {
        return None;
    }
    let d = 1.0 / det;
    Some(M3::new(
        c00 * d,
        (m[(0, 2)] * m[(2, 1)] - m[(0, 1)] * m[(2, 2)]) * d,
        (m[(0, 1)] * m[(1, 2)] - m[(0, 2)] * m[(1, 1)]) * d,
        c01 * d,
        (m[(0, 0)] * m[(2, 2)] - m[(0, 2)] * m[(2, 0)]) * d,
        (m[(0, 2)] * m[(1, 0)] - m[(0, 0)] * m[(1, 2)]) * d,
        c02 * d,
        (m[(0, 1)] * m[(2, 0)] - m[(0, 0)] * m[(2, 1)]) * d,
        (m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)]) * d,
    ))
}

/// `m v`, each component the row's dot product left to right (nalgebra's
/// product sums by columns, which rounds differently).
#[inline(always)]
pub(crate) fn mat_vec(m: &M3, v: &V3) -> V3 {
    V3::new(
        m[(0, 0)] * v[0] + m[(0, 1)] * v[1] + m[(0, 2)] * v[2],
        m[(1, 0)] * v[0] + m[(1, 1)] * v[1] + m[(1, 2)] * v[2],
        m[(2, 0)] * v[0] + m[(2, 1)] * v[1] + m[(2, 2)] * v[2],
    )
}

/// A matrix from its rows.
#[inline(always)]
pub(crate) fn m3_rows(r: &[[f64; 3]; 3]) -> M3 {
    M3::new(
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nalgebra_rounds_as_the_helpers_did() {
        // The hand-written helpers these replace, as they were.
        fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
            a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
        }
        fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        }
        let mut rng = incline_sim::rng::Rng::new(5);
        for _ in 0..10_000 {
            let a = [rng.normal(), rng.normal() * 1e3, rng.normal() * 1e-3];
            let b = [rng.normal() * 7.0, rng.normal(), rng.normal() * 1e5];
            let (va, vb) = (V3::from(a), V3::from(b));
            assert_eq!(va.dot(&vb).to_bits(), dot(a, b).to_bits());
            assert_eq!(va.norm().to_bits(), dot(a, a).sqrt().to_bits());
            assert_eq!(va.norm_squared().to_bits(), dot(a, a).to_bits());
            let c = va.cross(&vb);
            let h = cross(a, b);
            for k in 0..3 {
                assert_eq!(c[k].to_bits(), h[k].to_bits());
            }
        }
    }

    #[test]
    fn inverse_and_product() {
        let m = m3_rows(&[[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]]);
        let i = inv3(&m).unwrap();
        assert!((m * i - M3::identity()).amax() < 1e-12);
        let v = V3::new(1.0, -2.0, 0.5);
        assert!((mat_vec(&m, &v) - m * v).amax() < 1e-12);
        assert_eq!(m[(0, 1)], 1.0);
        assert!(inv3(&M3::zeros()).is_none());
    }
}
