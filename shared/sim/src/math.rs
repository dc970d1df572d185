//! The simulator's 3-D algebra: nalgebra's fixed-size types (the vocabulary
//! of the workspace), plus the two rotations the kinematics need in a form
//! nalgebra has not (a column rotation about a frame's own axis, given the
//! sine and cosine; Rodrigues' formula as the reference trials were made).

/// A 3-vector.
pub type V3 = nalgebra::Vector3<f64>;
/// A 3x3 matrix.
pub type M3 = nalgebra::Matrix3<f64>;

/// A coordinate axis of a frame: its x, y or z axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// x
    X = 0,
    /// y
    Y = 1,
    /// z
    Z = 2,
}

/// `m * Rot(axis, q)` computed by rotating two columns (right-handed rotation
/// by angle `q` about the local `axis`), given `(s, c) = sin_cos(q)`.
#[inline]
pub fn post_rotate(m: &M3, axis: Axis, s: f64, c: f64) -> M3 {
    // Columns (i, j) rotated: for X: (y, z); for Y: (z, x); for Z: (x, y).
    let (i, j) = match axis {
        Axis::X => (1, 2),
        Axis::Y => (2, 0),
        Axis::Z => (0, 1),
    };
    let mut r = *m;
    for row in 0..3 {
        let a = m[(row, i)];
        let b = m[(row, j)];
        r[(row, i)] = c * a + s * b;
        r[(row, j)] = -s * a + c * b;
    }
    r
}

/// Rotation matrix of the rotation vector `r` (axis * angle, rad), Rodrigues.
pub fn exp_so3(r: V3) -> M3 {
    let th2 = r.norm_squared();
    let th = th2.sqrt();
    let (a, b) = if th < 1e-8 {
        (1.0 - th2 / 6.0, 0.5 - th2 / 24.0)
    } else {
        (th.sin() / th, (1.0 - th.cos()) / th2)
    };
    let k = r.cross_matrix();
    let k2 = k * k;
    M3::identity() + (k * a + k2 * b)
}

/// The angle equivalent to `target` nearest to `current` (differs by 2πk).
pub fn nearest_angle(current: f64, target: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let d = (target - current).rem_euclid(tau);
    let d = if d > std::f64::consts::PI { d - tau } else { d };
    current + d
}

/// Degrees to radians.
#[inline]
pub fn rad(deg: f64) -> f64 {
    deg.to_radians()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &M3, b: &M3) -> bool {
        (a - b).amax() < 1e-12
    }

    #[test]
    fn post_rotate_matches_exp() {
        for (ax, v) in [(Axis::X, V3::x()), (Axis::Y, V3::y()), (Axis::Z, V3::z())] {
            let q: f64 = 0.7;
            let (s, c) = q.sin_cos();
            let r = post_rotate(&M3::identity(), ax, s, c);
            assert!(close(&r, &exp_so3(v * q)));
            // nalgebra's own rotation agrees.
            let n = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(v), q);
            assert!(close(&r, n.matrix()));
        }
        // z rotation takes x towards y
        let (s, c) = 0.3f64.sin_cos();
        let r = post_rotate(&M3::identity(), Axis::Z, s, c);
        assert!(r[(1, 0)] > 0.0);
    }

    #[test]
    fn nearest_angle_wraps() {
        let pi = std::f64::consts::PI;
        assert!((nearest_angle(0.0, 1.5 * pi) + 0.5 * pi).abs() < 1e-12);
        assert!((nearest_angle(3.0 * pi, 0.5) - (2.0 * pi + 0.5)).abs() < 1e-12);
    }
}
