//! Where the component spheres of a body are drawn, shared by the Foxglove scene
//! ([`super::viz`]) and the file exports ([`super::export`]).
//!
//! - A body's sphere `k` is at `c + R(q) offset_k`, where `c` is the body's centre of mass, `q`
//!   its orientation (unit quaternion `[x, y, z, w]`, body to space) and `offset_k` the sphere's
//!   offset in the body frame (the header's `Species.components`). Unit: d.
//! - Positions are WRAPPED into the periodic box as whole bodies: the centre `c` is mapped into
//!   `[0, lx)` along x (and `[0, lz)` along z) where that direction is periodic, and the spheres
//!   keep their rigid offsets from it, so a body is never split across the boundary (its spheres
//!   may stick out of the box by up to one body size). y is never periodic. Frames keep
//!   unwrapped centres; only what is drawn or exported is wrapped.

use crate::stream::proto;

/// One component sphere of a species: (offset in the body frame [d], diameter [d]).
pub type Component = ([f64; 3], f64);

/// Rotates `v` by the quaternion `q = [x, y, z, w]` (normalised here; identity if zero).
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if !(n > 0.0 && n.is_finite()) {
        return v;
    }
    let (x, y, z, w) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    // v' = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    let t = [
        2.0 * (y * v[2] - z * v[1]),
        2.0 * (z * v[0] - x * v[2]),
        2.0 * (x * v[1] - y * v[0]),
    ];
    [
        v[0] + w * t[0] + (y * t[2] - z * t[1]),
        v[1] + w * t[1] + (z * t[0] - x * t[2]),
        v[2] + w * t[2] + (x * t[1] - y * t[0]),
    ]
}

/// `x` mapped into `[0, l)` if `periodic` (and `l > 0`, `x` finite), else `x` itself. Unit: d.
pub fn wrap(x: f64, l: f64, periodic: bool) -> f64 {
    if periodic && l > 0.0 && x.is_finite() {
        let w = x - l * (x / l).floor();
        // x slightly below a multiple of l can round to exactly l.
        if w >= l {
            0.0
        } else {
            w
        }
    } else {
        x
    }
}

/// The component spheres of species `s` as (offset in the body frame, diameter) [d]; a species
/// without a shape is one sphere of its geometric diameter (1 if it has none).
pub fn components(s: &proto::Species) -> Vec<Component> {
    let mut components: Vec<Component> = s
        .components
        .iter()
        .map(|c| ([c.offset[0], c.offset[1], c.offset[2]], c.diameter))
        .collect();
    if components.is_empty() {
        let d = if s.geometric_diameter > 0.0 {
            s.geometric_diameter
        } else {
            1.0
        };
        components.push(([0.0; 3], d));
    }
    components
}

/// The periodic box in which bodies are placed (from the run header's `SimBox`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Placement {
    /// Box length along x. Unit: d.
    pub lx: f64,
    /// Box length along z. Unit: d.
    pub lz: f64,
    /// x is periodic with period `lx`.
    pub periodic_x: bool,
    /// z is periodic with period `lz`.
    pub periodic_z: bool,
}

impl Placement {
    /// The placement in the box of `header` (a header without a box wraps nothing).
    pub fn of_header(header: &proto::RunHeader) -> Placement {
        let b = header.r#box.unwrap_or_default();
        Placement {
            lx: b.lx,
            lz: b.lz,
            periodic_x: b.periodic_x,
            periodic_z: b.periodic_z,
        }
    }

    /// The body centre `x` [d] wrapped into the box along its periodic directions.
    pub fn centre(&self, x: [f64; 3]) -> [f64; 3] {
        [
            wrap(x[0], self.lx, self.periodic_x),
            x[1],
            wrap(x[2], self.lz, self.periodic_z),
        ]
    }

    /// Calls `out(centre, diameter)` for each of `components` of the body at centre `x` [d]
    /// with orientation `q`: `centre = wrapped(x) + R(q) offset` [d], in component order.
    pub fn place(
        &self,
        components: &[Component],
        x: [f64; 3],
        q: [f64; 4],
        mut out: impl FnMut([f64; 3], f64),
    ) {
        let c = self.centre(x);
        for (offset, d) in components {
            let r = if offset.iter().all(|&o| o == 0.0) {
                [0.0; 3]
            } else {
                rotate(q, *offset)
            };
            out([c[0] + r[0], c[1] + r[1], c[2] + r[2]], *d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_matches_quaternion_convention() {
        // 90 degrees about z: x axis -> y axis. q = (0, 0, sin 45, cos 45), x,y,z,w order.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let r = rotate([0.0, 0.0, s, s], [1.0, 0.0, 0.0]);
        assert!(
            (r[0]).abs() < 1e-12 && (r[1] - 1.0).abs() < 1e-12 && r[2].abs() < 1e-12,
            "{r:?}"
        );
        // identity
        assert_eq!(
            rotate([0.0, 0.0, 0.0, 1.0], [0.3, -0.2, 0.1]),
            [0.3, -0.2, 0.1]
        );
    }

    #[test]
    fn wrapping() {
        assert_eq!(wrap(25.0, 20.0, true), 5.0);
        assert_eq!(wrap(-1.0, 20.0, true), 19.0);
        assert_eq!(wrap(-1.0, 20.0, false), -1.0);
        assert!(wrap(-1e-18, 20.0, true) < 20.0);
    }

    #[test]
    fn a_body_across_the_boundary_is_placed_whole() {
        let p = Placement {
            lx: 10.0,
            lz: 8.0,
            periodic_x: true,
            periodic_z: true,
        };
        // a dumbbell along x whose centre is just past x = lx (unwrapped, two periods on)
        let comps = [([-0.2, 0.0, 0.0], 1.0), ([0.2, 0.0, 0.0], 1.0)];
        let mut got = Vec::new();
        p.place(&comps, [20.1, 3.0, -0.05], [0.0, 0.0, 0.0, 1.0], |c, d| {
            got.push((c, d))
        });
        assert_eq!(got.len(), 2);
        let (a, b) = (got[0].0, got[1].0);
        assert!((a[0] - (0.1 - 0.2)).abs() < 1e-12, "{a:?}"); // sticks out below x = 0
        assert!((b[0] - (0.1 + 0.2)).abs() < 1e-12, "{b:?}");
        assert!((a[2] - 7.95).abs() < 1e-12 && (b[2] - 7.95).abs() < 1e-12);
        assert_eq!(a[1], 3.0);
    }
}
