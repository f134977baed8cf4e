//! The paper's cases as ready configurations (docs/physics.md §4 and §6): the mixtures EV1–4 (equal
//! volume: spheres and dumbbells of the exact equal-volume component diameter), VV1–4 (varying
//! volume, d = 1 dumbbells), SS1–4 (spheres of two sizes), each at the inclination of its figure
//! caption, and the monodisperse species of the rheology runs.
//!
//! Particle numbers: EV 5 880 + 5 880. VV and SS: option 1 of docs/physics.md §6 — the same total solid
//! volume as EV (6 157.5 d³), N_A = 5 115 for the λ = 1.1 species and 5 880 for spheres. Every
//! preset is a plain [`Config`]; `granflow presets --write DIR` writes them as TOML files to copy
//! and edit.

use crate::config::{Config, ShapeKind, SpeciesConfig};

/// One of the paper's cases.
#[derive(Clone, Debug)]
pub struct Preset {
    pub name: &'static str,
    pub description: String,
    pub config: Config,
}

/// (name, A = (λ, d, N), B = (λ, d, N), β [deg]); λ = 1 is a sphere. d = 0 means "the
/// equal-volume diameter of λ".
type Row = (&'static str, (f64, f64, usize), (f64, f64, usize), f64);

const MIXTURES: &[Row] = &[
    ("EV1", (1.0, 1.0, 5880), (1.2, 0.0, 5880), 24.0),
    ("EV2", (1.0, 1.0, 5880), (1.4, 0.0, 5880), 25.7),
    ("EV3", (1.0, 1.0, 5880), (1.55, 0.0, 5880), 26.4),
    ("EV4", (1.0, 1.0, 5880), (1.7, 0.0, 5880), 26.7),
    ("VV1", (1.1, 1.0, 5115), (1.2, 1.0, 4537), 24.2),
    ("VV2", (1.1, 1.0, 5115), (1.3, 1.0, 4093), 24.7),
    ("VV3", (1.1, 1.0, 5115), (1.4, 1.0, 3750), 25.2),
    ("VV4", (1.0, 1.0, 5880), (1.4, 1.0, 3750), 24.6),
    ("SS1", (1.0, 1.0, 5880), (1.0, 1.041, 5215), 23.9),
    ("SS2", (1.0, 1.0, 5880), (1.0, 1.077, 4705), 24.2),
    ("SS3", (1.0, 1.0, 5880), (1.0, 1.109, 4311), 24.3),
    ("SS4", (1.0, 1.0, 5880), (1.0, 1.162, 3750), 24.5),
];

/// The monodisperse species of the paper's dumbbell table: (label, λ, d; 0 = equal volume).
const SPECIES: &[(&str, f64, f64)] = &[
    ("sphere", 1.0, 1.0),
    ("EV-l1.2", 1.2, 0.0),
    ("EV-l1.4", 1.4, 0.0),
    ("EV-l1.55", 1.55, 0.0),
    ("EV-l1.7", 1.7, 0.0),
    ("d1-l1.1", 1.1, 1.0),
    ("d1-l1.2", 1.2, 1.0),
    ("d1-l1.3", 1.3, 1.0),
    ("d1-l1.4", 1.4, 1.0),
];

fn species(name: &str, lambda: f64, d: f64, count: usize) -> SpeciesConfig {
    let d = if d == 0.0 {
        crate::geometry::shape::equal_volume_diameter(lambda)
    } else {
        d
    };
    SpeciesConfig {
        name: name.into(),
        shape: if lambda == 1.0 {
            ShapeKind::Sphere
        } else {
            ShapeKind::Dumbbell
        },
        diameter: d,
        lambda,
        components: vec![],
        count,
        density: 6.0 / std::f64::consts::PI,
    }
}

fn base_config(angle: f64, sp: Vec<SpeciesConfig>) -> Config {
    let mut cfg = Config::default();
    cfg.chute.lx = 20.0;
    cfg.chute.lz = 20.0;
    cfg.chute.angle_deg = angle;
    cfg.run.duration = 100.0;
    cfg.species = sp;
    cfg
}

/// Every preset: the twelve mixtures, then the monodisperse species (at 25°; the rheology sweeps
/// change the angle).
pub fn presets() -> Vec<Preset> {
    let mut v = Vec::new();
    for &(name, a, b, beta) in MIXTURES {
        let sa = species("A", a.0, a.1, a.2);
        let sb = species("B", b.0, b.1, b.2);
        let description = format!(
            "{name}: A = {} (d = {:.4}, λ = {}) × {}, B = {} (d = {:.4}, λ = {}) × {}, β = {beta}°",
            if a.0 == 1.0 { "sphere" } else { "dumbbell" },
            sa.diameter,
            a.0,
            a.2,
            if b.0 == 1.0 { "sphere" } else { "dumbbell" },
            sb.diameter,
            b.0,
            b.2
        );
        v.push(Preset {
            name,
            description,
            config: base_config(beta, vec![sa, sb]),
        });
    }
    for &(name, lambda, d) in SPECIES {
        let s = species(name, lambda, d, 0);
        // the same solid volume as the mixtures: 6157.5 d³
        let vol = crate::geometry::shape::dumbbell_exact(s.diameter, lambda).0;
        let count = (6157.5 / vol).round() as usize;
        let s = SpeciesConfig { count, ..s };
        v.push(Preset {
            name,
            description: format!(
                "{name}: monodisperse {} (d = {:.4}, λ = {lambda}) × {count} at β = 25° (for the μ(I) sweeps)",
                if lambda == 1.0 { "spheres" } else { "dumbbells" },
                s.diameter
            ),
            config: base_config(25.0, vec![s]),
        });
    }
    v
}

/// The preset of this name (case-insensitive).
pub fn preset(name: &str) -> Option<Preset> {
    presets()
        .into_iter()
        .find(|p| p.name.eq_ignore_ascii_case(name))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::body::Species;

    fn volume(s: &SpeciesConfig) -> f64 {
        Species::from_config(s).unwrap().volume
    }

    #[test]
    fn mixtures_have_the_papers_counts_angles_and_volumes() {
        let all = presets();
        assert_eq!(all.len(), 12 + 9);
        let ev2 = preset("ev2").unwrap().config;
        assert_eq!(ev2.chute.angle_deg, 25.7);
        assert_eq!((ev2.species[0].count, ev2.species[1].count), (5880, 5880));
        assert!((ev2.species[1].diameter - 0.8608).abs() < 1e-4);
        assert!((volume(&ev2.species[1]) - std::f64::consts::PI / 6.0).abs() < 1e-12);
        for p in &all[..12] {
            let c = &p.config;
            c.validate().unwrap();
            let total: f64 = c.species.iter().map(|s| volume(s) * s.count as f64).sum();
            // same total solid volume as EV (option 1), and 50 % B by volume
            assert!((total / 6157.5 - 1.0).abs() < 0.003, "{}: {total}", p.name);
            let vb = volume(&c.species[1]) * c.species[1].count as f64;
            assert!(
                (vb / total - 0.5).abs() < 0.003,
                "{}: B fraction {}",
                p.name,
                vb / total
            );
        }
        let angles: Vec<f64> = all[..12].iter().map(|p| p.config.chute.angle_deg).collect();
        assert_eq!(
            angles,
            vec![24.0, 25.7, 26.4, 26.7, 24.2, 24.7, 25.2, 24.6, 23.9, 24.2, 24.3, 24.5]
        );
        let ss4 = preset("SS4").unwrap().config;
        assert_eq!(ss4.species[1].diameter, 1.162);
        assert_eq!(ss4.species[1].count, 3750);
    }

    #[test]
    fn presets_round_trip_as_toml() {
        for p in presets() {
            let text = p.config.to_toml();
            let back = Config::from_toml(&text).unwrap();
            assert_eq!(back, p.config, "{}", p.name);
        }
    }
}
