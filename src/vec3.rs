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
