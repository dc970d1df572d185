//! Minimal 3-D vector and rotation-matrix helpers (row-major `[[f64; 3]; 3]`).

/// A 3-vector.
pub type V3 = [f64; 3];
/// A 3x3 matrix, row-major: `m[row][col]`.
pub type M3 = [[f64; 3]; 3];

/// Identity matrix.
pub const I3: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// a + b
#[inline]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// a - b
#[inline]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// s * a
#[inline]
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// a · b
#[inline]
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// a × b
#[inline]
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// |a|^2
#[inline]
pub fn norm2(a: V3) -> f64 {
    dot(a, a)
}

/// m v
#[inline]
pub fn mul_v(m: &M3, v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

/// m^T v
#[inline]
pub fn mul_tv(m: &M3, v: V3) -> V3 {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

/// a b
pub fn mul_m(a: &M3, b: &M3) -> M3 {
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    r
}

/// Column `j` of `m`.
#[inline]
pub fn col(m: &M3, j: usize) -> V3 {
    [m[0][j], m[1][j], m[2][j]]
}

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
    for row in r.iter_mut() {
        let a = row[i];
        let b = row[j];
        row[i] = c * a + s * b;
        row[j] = -s * a + c * b;
    }
    r
}

/// Rotation matrix of the rotation vector `r` (axis * angle, rad), Rodrigues.
pub fn exp_so3(r: V3) -> M3 {
    let th2 = norm2(r);
    let th = th2.sqrt();
    let (a, b) = if th < 1e-8 {
        (1.0 - th2 / 6.0, 0.5 - th2 / 24.0)
    } else {
        (th.sin() / th, (1.0 - th.cos()) / th2)
    };
    let k = [[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]];
    let k2 = mul_m(&k, &k);
    let mut m = I3;
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] += a * k[i][j] + b * k2[i][j];
        }
    }
    m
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
        (0..3).all(|i| (0..3).all(|j| (a[i][j] - b[i][j]).abs() < 1e-12))
    }

    #[test]
    fn post_rotate_matches_exp() {
        for (ax, v) in [
            (Axis::X, [1.0, 0.0, 0.0]),
            (Axis::Y, [0.0, 1.0, 0.0]),
            (Axis::Z, [0.0, 0.0, 1.0]),
        ] {
            let q: f64 = 0.7;
            let (s, c) = q.sin_cos();
            let r = post_rotate(&I3, ax, s, c);
            assert!(close(&r, &exp_so3(scale(v, q))));
        }
        // z rotation takes x towards y
        let (s, c) = 0.3f64.sin_cos();
        let r = post_rotate(&I3, Axis::Z, s, c);
        assert!(r[1][0] > 0.0);
    }

    #[test]
    fn nearest_angle_wraps() {
        let pi = std::f64::consts::PI;
        assert!((nearest_angle(0.0, 1.5 * pi) + 0.5 * pi).abs() < 1e-12);
        assert!((nearest_angle(3.0 * pi, 0.5) - (2.0 * pi + 0.5)).abs() < 1e-12);
    }
}
