//! Property test of the configuration check: every numeric field of a configuration, set to
//! random and extreme values one at a time, is either refused with that field named, or the
//! configuration runs 10 steps to a finite state.
//!
//! The chute is small and its base flat, so that no trial pours a base (a pour per changed base
//! parameter would cost seconds a trial); the base parameters are still checked by `validate`.

use granflow::config::Config;
use granflow::support::rng::Rng;
use toml::Value;

/// The configuration of every trial before its one change.
fn base_config() -> Config {
    let mut cfg = Config::default();
    cfg.chute.base = granflow::config::BaseKind::Flat;
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    cfg.species[0].count = 60;
    cfg.species
        .push(granflow::config::SpeciesConfig::dumbbell("d", 0.9, 1.4, 20));
    cfg.run.duration = 0.001;
    cfg.analysis.averaging.t_start = 0.0;
    cfg
}

/// Dotted paths of every numeric leaf of `v` (arrays of tables by index: `species[1].lambda`).
fn numeric_paths(v: &Value, path: &str, out: &mut Vec<String>) {
    match v {
        Value::Integer(_) | Value::Float(_) => out.push(path.to_string()),
        Value::Table(t) => {
            for (k, x) in t {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                numeric_paths(x, &p, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                numeric_paths(x, &format!("{path}[{i}]"), out);
            }
        }
        _ => {}
    }
}

/// The leaf at a dotted path.
fn leaf<'a>(v: &'a mut Value, path: &str) -> &'a mut Value {
    let mut cur = v;
    for part in path.split('.') {
        let (key, idx) = match part.find('[') {
            Some(b) => (&part[..b], Some(&part[b..])),
            None => (part, None),
        };
        cur = cur.get_mut(key).unwrap();
        if let Some(idx) = idx {
            for i in idx.split(['[', ']']).filter(|s| !s.is_empty()) {
                cur = cur.get_mut(i.parse::<usize>().unwrap()).unwrap();
            }
        }
    }
    cur
}

/// The values a trial sets: extremes, signs, zero, and random magnitudes.
fn trial_values(integer: bool, rng: &mut Rng) -> Vec<Value> {
    if integer {
        let mut v: Vec<i64> = vec![0, 1, 2, -1, 1 << 40, i64::MAX, i64::MIN];
        v.push(rng.range(0.0, 1e4) as i64);
        v.into_iter().map(Value::Integer).collect()
    } else {
        let mut v = vec![
            0.0,
            -0.0,
            -1.0,
            1e-300,
            1e300,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            1e-9,
            1e9,
        ];
        for _ in 0..4 {
            v.push(
                10f64.powf(rng.range(-6.0, 6.0))
                    * if rng.range(0.0, 1.0) < 0.2 { -1.0 } else { 1.0 },
            );
        }
        v.into_iter().map(Value::Float).collect()
    }
}

/// Whether a refusal names the field (`species[1].lambda`, `run.dt`, `analysis.slabs.bin_dy`),
/// or, for one of the limits that join two fields, the other field with the relation: the time
/// step against the contact time (set by stiffness, sizes, densities), the box against the
/// largest body, the MSD lags against each other, and the lattice against its height.
fn field_named(msg: &str, path: &str) -> bool {
    const JOINT: [&str; 5] = [
        "`run.dt` = 0.0001 is out of range: allowed (0, ",
        "(at least 3 x the largest body size + skin)",
        "`analysis.msd.lag_window[1]`",
        "`analysis.msd.max_lag_time`",
        "more bodies than fit",
    ];
    msg.contains(path) || JOINT.iter().any(|j| msg.contains(j))
}

#[test]
fn every_numeric_field_is_refused_by_name_or_runs_finite() {
    let base = Value::try_from(base_config()).unwrap();
    let mut paths = Vec::new();
    numeric_paths(&base, "", &mut paths);
    assert!(paths.len() > 40, "{} numeric fields", paths.len());
    let mut rng = Rng::new(2026);
    let (mut refused, mut ran, mut failures) = (0, 0, Vec::new());
    for path in &paths {
        let integer = matches!(leaf(&mut base.clone(), path), Value::Integer(_));
        for value in trial_values(integer, &mut rng) {
            let mut v = base.clone();
            *leaf(&mut v, path) = value.clone();
            let text = toml::to_string(&v).unwrap();
            let cfg = match Config::from_toml(&text).and_then(|c| c.validate().map(|_| c)) {
                Ok(c) => c,
                Err(e) => {
                    refused += 1;
                    let msg = e.to_string();
                    if !field_named(&msg, path) {
                        failures.push(format!(
                            "{path} = {value}: refused without the field: {msg}"
                        ));
                    }
                    continue;
                }
            };
            let outcome = std::panic::catch_unwind(|| -> Result<bool, String> {
                let sys = granflow::setup::chute::build_system(&cfg).map_err(|e| e.to_string())?;
                let mut s = granflow::engine::solver::Solver::new(cfg.clone(), sys)
                    .map_err(|e| e.to_string())?;
                for _ in 0..10 {
                    s.step().map_err(|e| e.to_string())?;
                }
                let b = &s.sys().bodies;
                Ok(b.x.iter().chain(&b.v).flatten().all(|x| x.is_finite()))
            });
            match outcome {
                Ok(Ok(true)) => ran += 1,
                Ok(Ok(false)) => failures.push(format!(
                    "{path} = {value}: accepted, but the state is not finite after 10 steps"
                )),
                Ok(Err(e)) => failures.push(format!(
                    "{path} = {value}: accepted, but the run failed: {e}"
                )),
                Err(_) => failures.push(format!("{path} = {value}: accepted, then panicked")),
            }
        }
    }
    eprintln!(
        "{} fields: {refused} values refused, {ran} ran 10 finite steps",
        paths.len()
    );
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
