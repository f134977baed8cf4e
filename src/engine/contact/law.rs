//! The L3 contact law of Silbert et al. (2001), exactly as LAMMPS `gran/hooke/history` writes it
//! (docs/physics.md §1.1 and §1.3):
//!
//! ```text
//! F_n = [k_n δ − c_n (v_r·n)] n                       δ = R_i + R_j − r,  n = (x_i − x_j)/r
//! v_t' = v_r − (v_r·n)n − (R_i ω_i + R_j ω_j) × n     (relative tangential velocity at the contact)
//! s  += v_t' dt,  s −= (s·n) n                       (tangential spring, kept in the tangent plane)
//! F_t = −k_t s − c_t v_t',  |F_t| ≤ μ |F_n|           (Coulomb: s truncated at the limit)
//! torque on i: −R_i n × F_t,  on j: −R_j n × F_t
//! ```
//!
//! with c_n = γ_n m_eff and c_t = γ_t m_eff per pair of body masses ([`DampingTable`]).
//! Units: force mg, length d, time √(d/g).

use crate::config::{ContactConfig, DampingMode};
use crate::geometry::body::Species;
use crate::support::vec3::{self, V3};

/// The material constants of the law.
#[derive(Clone, Copy, Debug)]
pub struct LawParams {
    /// Normal stiffness k_n [mg/d].
    pub kn: f64,
    /// Tangential stiffness k_t [mg/d].
    pub kt: f64,
    /// Friction coefficient μ.
    pub mu: f64,
}

impl LawParams {
    pub fn from_config(c: &ContactConfig) -> LawParams {
        LawParams {
            kn: c.kn,
            kt: c.kt_over_kn * c.kn,
            mu: c.friction,
        }
    }
}

/// The normal damping rate γ_n(e) [√(g/d)] that gives restitution `e` for a pair of effective
/// mass `m_eff` (docs/physics.md §1.2): γ_n = 2√(k_n/m_eff)(−ln e)/√(π² + ln² e).
pub fn gamma_for_restitution(kn: f64, m_eff: f64, e: f64) -> f64 {
    let le = libm::log(e);
    2.0 * (kn / m_eff).sqrt() * (-le)
        / (std::f64::consts::PI * std::f64::consts::PI + le * le).sqrt()
}

/// The restitution of a linear spring-dashpot pair: e = exp(−π γ/√(4k/m − γ²)).
pub fn restitution_for_gamma(kn: f64, m_eff: f64, gamma: f64) -> f64 {
    libm::exp(-std::f64::consts::PI * gamma / (4.0 * kn / m_eff - gamma * gamma).sqrt())
}

/// The duration of a binary contact t_c = π/√(k_n/m_eff − γ_n²/4) [√(d/g)].
pub fn contact_time(kn: f64, m_eff: f64, gamma: f64) -> f64 {
    std::f64::consts::PI / (kn / m_eff - 0.25 * gamma * gamma).sqrt()
}

/// Effective mass of a pair of bodies; a frozen body is infinitely heavy.
pub fn effective_mass(a: &Species, b: &Species) -> f64 {
    match (a.frozen, b.frozen) {
        (true, true) => f64::INFINITY,
        (true, false) => b.mass,
        (false, true) => a.mass,
        (false, false) => a.mass * b.mass / (a.mass + b.mass),
    }
}

/// Absolute damping coefficients c_n = γ_n m_eff and c_t = γ_t m_eff [m √(g/d)] for every pair of
/// species, plus the sphere–plate values (m_eff = body mass).
#[derive(Clone, Debug)]
pub struct DampingTable {
    pub n_species: usize,
    /// c_n[a * n + b]
    pub cn: Vec<f64>,
    pub ct: Vec<f64>,
    /// c_n, c_t against the flat plate, per species.
    pub cn_wall: Vec<f64>,
    pub ct_wall: Vec<f64>,
    /// The shortest binary contact time over all pairs [√(d/g)].
    pub min_contact_time: f64,
    /// A line for the run's output saying how damping was set.
    pub description: String,
}

impl DampingTable {
    pub fn new(species: &[Species], c: &ContactConfig) -> DampingTable {
        let n = species.len();
        let mut cn = vec![0.0; n * n];
        let mut ct = vec![0.0; n * n];
        let mut tmin = f64::INFINITY;
        let gamma_of = |m_eff: f64| match c.damping {
            DampingMode::Restitution => gamma_for_restitution(c.kn, m_eff, c.restitution),
            DampingMode::FixedGamma => c.gamma_n,
        };
        for a in 0..n {
            for b in 0..n {
                let m = effective_mass(&species[a], &species[b]);
                if !m.is_finite() {
                    continue;
                }
                let g = gamma_of(m);
                cn[a * n + b] = g * m;
                ct[a * n + b] = c.gamma_t * m;
                tmin = tmin.min(contact_time(c.kn, m, g));
            }
        }
        let mut cn_wall = vec![0.0; n];
        let mut ct_wall = vec![0.0; n];
        for a in 0..n {
            let m = species[a].mass;
            let g = gamma_of(m);
            cn_wall[a] = g * m;
            ct_wall[a] = c.gamma_t * m;
            if !species[a].frozen {
                tmin = tmin.min(contact_time(c.kn, m, g));
            }
        }
        let description = match c.damping {
            DampingMode::Restitution => format!(
                "damping: gamma_n set per pair of body masses for restitution e = {} (k_n = {}, gamma_t = {})",
                c.restitution, c.kn, c.gamma_t
            ),
            DampingMode::FixedGamma => format!(
                "damping: fixed gamma_n = {} for every pair, as LAMMPS (e = {:.4} for two unit masses), gamma_t = {}",
                c.gamma_n,
                restitution_for_gamma(c.kn, 0.5, c.gamma_n),
                c.gamma_t
            ),
        };
        DampingTable {
            n_species: n,
            cn,
            ct,
            cn_wall,
            ct_wall,
            min_contact_time: tmin,
            description,
        }
    }
}

/// The force of one sphere–sphere (or sphere–plate) contact.
///
/// Inputs: `del` = x_i − x_j (minimum image), `rsq` = |del|², radii `ri`, `rj` (rj = 0 with
/// `del` = its distance to the plate along the normal for a plate), relative centre velocity
/// `vr` = v_i − v_j, `wsum` = R_i ω_i + R_j ω_j, damping `cn`, `ct`, the spring `shear` (updated in
/// place when `update`), and dt. Returns (force on i, n × F_t) — the torque on i is −R_i (n × F_t),
/// on j −R_j (n × F_t) — and the overlap δ.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn l3_pair(
    p: &LawParams,
    cn: f64,
    ct: f64,
    del: V3,
    rsq: f64,
    radsum: f64,
    vr: V3,
    wsum: V3,
    shear: &mut V3,
    dt: f64,
    update: bool,
) -> (V3, V3, f64) {
    let r = rsq.sqrt();
    let rinv = 1.0 / r;
    let n = vec3::scale(del, rinv);
    let vnn = vec3::dot(vr, n);
    let vt = vec3::sub(vr, vec3::scale(n, vnn));
    let vtr = vec3::sub(vt, vec3::cross(wsum, n));
    let overlap = radsum - r;
    let fn_mag = p.kn * overlap - cn * vnn;
    let mut s = *shear;
    if update {
        s = vec3::add(s, vec3::scale(vtr, dt));
    }
    let sn = vec3::dot(s, n);
    s = vec3::sub(s, vec3::scale(n, sn));
    let mut ft = [
        -(p.kt * s[0] + ct * vtr[0]),
        -(p.kt * s[1] + ct * vtr[1]),
        -(p.kt * s[2] + ct * vtr[2]),
    ];
    let fs2 = vec3::norm2(ft);
    let flim = p.mu * fn_mag.abs();
    if fs2 > flim * flim {
        let fs = fs2.sqrt();
        if fs > 0.0 {
            let ratio = flim / fs;
            if p.kt > 0.0 {
                for k in 0..3 {
                    s[k] = ratio * (s[k] + ct * vtr[k] / p.kt) - ct * vtr[k] / p.kt;
                }
            }
            ft = vec3::scale(ft, ratio);
        } else {
            ft = [0.0; 3];
        }
    }
    *shear = s;
    let f = vec3::add(vec3::scale(n, fn_mag), ft);
    (f, vec3::cross(n, ft), overlap)
}

/// The sphere–plate contact of a sphere at `p` with velocities `k` against the plate y = 0 (same
/// law, m_eff = the body's mass): Some((force, n × F_t)) when it touches, the plate spring `shear`
/// updated; None (spring cleared) when it does not, or when its centre is at or below the plate
/// (no normal is defined; the escape check reports it).
#[inline]
pub fn plate_pair(
    law: &LawParams,
    damping: &DampingTable,
    p: &crate::engine::state::Pos,
    k: &crate::engine::state::Kin,
    shear: &mut V3,
    dt: f64,
    update: bool,
) -> Option<(V3, V3)> {
    if p.x[1] >= p.r || p.x[1] <= 0.0 {
        *shear = [0.0; 3];
        return None;
    }
    let (f, w, _) = l3_pair(
        law,
        damping.cn_wall[k.sp as usize],
        damping.ct_wall[k.sp as usize],
        [0.0, p.x[1], 0.0],
        p.x[1] * p.x[1],
        p.r,
        k.v,
        vec3::scale(k.w, p.r),
        shear,
        dt,
        update,
    );
    Some((f, w))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damping_for_e_088_matches_physics_md() {
        let g = gamma_for_restitution(2e5, 0.5, 0.88);
        assert!((g - 51.43).abs() < 0.01, "{g}");
        let e = restitution_for_gamma(2e5, 0.5, 50.0);
        assert!((e - 0.8831).abs() < 1e-4, "{e}");
        assert!((contact_time(2e5, 0.5, 50.0) - 0.004971).abs() < 1e-6);
        assert!((gamma_for_restitution(2e5, 1.0, 0.88) - 36.4).abs() < 0.05);
    }

    #[test]
    fn coulomb_limit_caps_the_spring() {
        let p = LawParams {
            kn: 2e5,
            kt: 2e5 * 2.0 / 7.0,
            mu: 0.5,
        };
        let mut s = [0.0; 3];
        // overlap 0.01 along y, large sliding velocity along x
        let (f, _w, _d) = l3_pair(
            &p,
            0.0,
            0.0,
            [0.0, 0.99, 0.0],
            0.99 * 0.99,
            1.0,
            [100.0, 0.0, 0.0],
            [0.0; 3],
            &mut s,
            1e-3,
            true,
        );
        let fnorm = f[1];
        assert!((fnorm - 2e3).abs() < 1e-9);
        assert!((f[0] + 0.5 * fnorm).abs() < 1e-9, "{f:?}");
        assert!((p.kt * s[0] - 0.5 * fnorm).abs() < 1e-9);
    }
}
