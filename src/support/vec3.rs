//! Tiny fixed-size vector and quaternion helpers on `[f64; 3]` and `[f64; 4]` used in the hot loops.
//!
//! Quaternions are stored (w, x, y, z) and rotate body-frame vectors into the space frame.

pub type V3 = [f64; 3];
pub type Quat = [f64; 4];

#[inline(always)]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline(always)]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline(always)]
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline(always)]
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline(always)]
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline(always)]
pub fn norm2(a: V3) -> f64 {
    dot(a, a)
}
#[inline(always)]
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// Hamilton product p ⊗ q.
#[inline(always)]
pub fn qmul(p: Quat, q: Quat) -> Quat {
    [
        p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
        p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
        p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
        p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0],
    ]
}

/// Rotation matrix R(q) (row-major) with v_space = R v_body.
#[inline(always)]
pub fn qmat(q: Quat) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Column `k` of R(q): the body axis e_k in the space frame (the entries [`qmat`] computes).
#[inline(always)]
pub fn qaxis(q: Quat, k: usize) -> V3 {
    let [w, x, y, z] = q;
    match k {
        0 => [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + w * z),
            2.0 * (x * z - w * y),
        ],
        1 => [
            2.0 * (x * y - w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z + w * x),
        ],
        _ => [
            2.0 * (x * z + w * y),
            2.0 * (y * z - w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    }
}

/// Largest x² for which [`sinc_cos_sq`] applies (|x| < 1/32).
pub const SMALL_ANGLE_SQ: f64 = 1.0 / 1024.0;

/// (sin x / x, cos x) from t = x² ≤ [`SMALL_ANGLE_SQ`], by their Taylor polynomials to t³ and t⁴:
/// the first omitted terms are below 3e-18 relative there (about 0.01 ulp), so the result is exact
/// to round-off.
#[inline(always)]
pub fn sinc_cos_sq(t: f64) -> (f64, f64) {
    let sinc = 1.0 + t * (-1.0 / 6.0 + t * (1.0 / 120.0 + t * (-1.0 / 5040.0)));
    let cos = 1.0 + t * (-0.5 + t * (1.0 / 24.0 + t * (-1.0 / 720.0 + t * (1.0 / 40320.0))));
    (sinc, cos)
}

/// (sin x, cos x). The rotation angles of one time step are small (|ω| dt ≪ 1): those take
/// [`sinc_cos_sq`] (plain IEEE arithmetic, so the same bits on every platform), larger ones the
/// `libm` crate (pure Rust: the same bits on every platform too, unlike the C library).
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    let t = x * x;
    if t < SMALL_ANGLE_SQ {
        let (sinc, cos) = sinc_cos_sq(t);
        (x * sinc, cos)
    } else {
        libm::sincos(x)
    }
}

/// q / |q| for a q that is unit up to round-off, as after a product of unit quaternions: one
/// Newton step for 1/√|q|² (exact to O((|q|² − 1)²), far below round-off) instead of a square
/// root and a division; a q further from unit is divided by its norm.
#[inline(always)]
pub fn qrenormalize(q: Quat) -> Quat {
    let n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    if (n2 - 1.0).abs() < 1e-9 {
        let f = 1.5 - 0.5 * n2;
        [q[0] * f, q[1] * f, q[2] * f, q[3] * f]
    } else {
        qnormalize(q)
    }
}

/// R v.
#[inline(always)]
pub fn mat_vec(m: &[[f64; 3]; 3], v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

/// Rᵀ v.
#[inline(always)]
pub fn mat_t_vec(m: &[[f64; 3]; 3], v: V3) -> V3 {
    [
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    ]
}

/// Normalised copy of q.
#[inline(always)]
pub fn qnormalize(q: Quat) -> Quat {
    let inv = 1.0 / (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] * inv, q[1] * inv, q[2] * inv, q[3] * inv]
}

/// The unit quaternion that rotates unit vector `a` onto unit vector `b` (shortest arc).
pub fn q_from_to(a: V3, b: V3) -> Quat {
    let c = dot(a, b);
    if c < -1.0 + 1e-12 {
        // antiparallel: rotate by pi about any axis perpendicular to a
        let mut axis = cross(a, [1.0, 0.0, 0.0]);
        if norm2(axis) < 1e-12 {
            axis = cross(a, [0.0, 1.0, 0.0]);
        }
        let axis = scale(axis, 1.0 / norm(axis));
        return [0.0, axis[0], axis[1], axis[2]];
    }
    let ax = cross(a, b);
    qnormalize([1.0 + c, ax[0], ax[1], ax[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_angle_sin_cos_matches_the_library() {
        for i in 0..=4000 {
            let x = (i as f64 - 2000.0) / 2000.0 * 0.05;
            let (s, c) = sin_cos(x);
            let (s0, c0) = x.sin_cos();
            assert!(
                (s - s0).abs() <= 2.0 * f64::EPSILON * s0.abs(),
                "sin {x}: {s} {s0}"
            );
            assert!((c - c0).abs() <= 2.0 * f64::EPSILON, "cos {x}: {c} {c0}");
        }
    }

    #[test]
    fn renormalize_takes_a_near_unit_quaternion_to_unit() {
        let q = qnormalize([0.3, -0.2, 0.9, 0.1]);
        let q = [q[0] * (1.0 + 3e-16), q[1], q[2] * (1.0 - 2e-16), q[3]];
        let r = qrenormalize(q);
        let n2 = r.iter().map(|x| x * x).sum::<f64>();
        assert!((n2 - 1.0).abs() <= 2.0 * f64::EPSILON, "{n2}");
        let far = qrenormalize([2.0, 0.0, 0.0, 0.0]);
        assert_eq!(far, [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn qaxis_is_the_matrix_column() {
        let q = qnormalize([0.3, -0.2, 0.9, 0.1]);
        let r = qmat(q);
        for k in 0..3 {
            assert_eq!(qaxis(q, k), [r[0][k], r[1][k], r[2][k]]);
        }
    }
    #[test]
    fn rotation_matches_quaternion_sandwich() {
        let q = qnormalize([0.3, -0.2, 0.9, 0.1]);
        let v = [0.4, -1.1, 2.0];
        let qv = qmul(
            qmul(q, [0.0, v[0], v[1], v[2]]),
            [q[0], -q[1], -q[2], -q[3]],
        );
        let r = mat_vec(&qmat(q), v);
        for k in 0..3 {
            assert!((qv[k + 1] - r[k]).abs() < 1e-12);
        }
        let back = mat_t_vec(&qmat(q), r);
        for k in 0..3 {
            assert!((back[k] - v[k]).abs() < 1e-12);
        }
        let a = [1.0, 0.0, 0.0];
        let b = scale([0.2, 0.5, -0.7], 1.0 / norm([0.2, 0.5, -0.7]));
        let rb = mat_vec(&qmat(q_from_to(a, b)), a);
        for k in 0..3 {
            assert!((rb[k] - b[k]).abs() < 1e-12);
        }
    }
}
