//! The dependency rule of `src/` (written at the top of `src/lib.rs` and in README
//! "Architecture"): the top-level modules form layers, a module imports only from its own layer
//! or lower ones, and no two modules import each other, directly or through others. Read from the
//! `crate::…` paths of the sources themselves (test modules and comments left out), so a new
//! import against the rule fails here.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The layers, lowest first (the same table as `src/lib.rs`).
const LAYERS: &[(&str, &[&str])] = &[
    (
        "core",
        &[
            "vec3",
            "rng",
            "shape",
            "proto",
            "plot",
            "lammps_data",
            "team",
            "progress",
        ],
    ),
    ("schema", &["config"]),
    ("geometry", &["body"]),
    (
        "engine",
        &[
            "state",
            "neighbor",
            "contact",
            "integrate",
            "dumbbell_lanes",
            "fused",
            "solver",
        ],
    ),
    ("setup", &["chute", "checkpoint", "validate", "run"]),
    ("stream", &["stream", "record"]),
    ("analysis", &["analysis"]),
    ("publish", &["publish"]),
    ("study", &["bench", "study"]),
    ("app", &["fuzzing"]),
];

/// Source text without comments and without `#[cfg(test)]` items (their braces matched).
fn production_code(text: &str) -> String {
    let no_comments: String = text
        .lines()
        .map(|l| match l.find("//") {
            Some(k) => &l[..k],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n");
    let mut out = String::new();
    let mut rest = no_comments.as_str();
    while let Some(k) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..k]);
        let after = &rest[k..];
        // skip the item: up to its first `{` and the matching `}` (or a `;` before any `{`)
        let open = after.find('{');
        let semi = after.find(';');
        match (open, semi) {
            (_, Some(s)) if open.is_none_or(|o| s < o) => rest = &after[s + 1..],
            (Some(o), _) => {
                let mut depth = 0usize;
                let mut end = after.len();
                for (i, c) in after[o..].char_indices() {
                    match c {
                        '{' => depth += 1,
                        '}' => {
                            depth -= 1;
                            if depth == 0 {
                                end = o + i + 1;
                                break;
                            }
                        }
                        _ => {}
                    }
                }
                rest = &after[end..];
            }
            _ => rest = "",
        }
    }
    out.push_str(rest);
    out
}

/// The top-level module each `crate::NAME` path of `code` names.
fn imports(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(k) = rest.find("crate::") {
        let name: String = rest[k + 7..]
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        if !name.is_empty() {
            out.insert(name);
        }
        rest = &rest[k + 7..];
    }
    out
}

/// Module → the modules it imports, from (path relative to `src/`, text) pairs.
fn graph(files: &[(String, String)]) -> BTreeMap<String, BTreeSet<String>> {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (rel, text) in files {
        let top = rel
            .split('/')
            .next()
            .unwrap()
            .trim_end_matches(".rs")
            .to_string();
        if top == "lib" || top == "main" {
            continue;
        }
        let deps = imports(&production_code(text));
        let e = g.entry(top.clone()).or_default();
        e.extend(deps.into_iter().filter(|d| *d != top));
    }
    g
}

/// Every breach of the rule in `g`: modules with no layer, imports from a higher layer, and
/// import cycles.
fn breaches(g: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let layer = |m: &str| LAYERS.iter().position(|(_, ms)| ms.contains(&m));
    let mut out = Vec::new();
    for (m, deps) in g {
        let Some(lm) = layer(m) else {
            out.push(format!("module `{m}` has no layer in the table"));
            continue;
        };
        for d in deps.iter().filter(|d| g.contains_key(*d)) {
            match layer(d) {
                Some(ld) if ld > lm => out.push(format!(
                    "`{m}` ({}) imports `{d}` ({}), a higher layer",
                    LAYERS[lm].0, LAYERS[ld].0
                )),
                _ => {}
            }
        }
    }
    // cycles: a depth-first search that meets a module on its own path
    fn visit(
        m: &str,
        g: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
        out: &mut Vec<String>,
    ) {
        if let Some(k) = path.iter().position(|p| p == m) {
            let mut cyc = path[k..].to_vec();
            cyc.push(m.to_string());
            out.push(format!("import cycle: {}", cyc.join(" -> ")));
            return;
        }
        if !done.insert(m.to_string()) {
            return;
        }
        path.push(m.to_string());
        for d in g.get(m).into_iter().flatten() {
            if g.contains_key(d) {
                visit(d, g, path, done, out);
            }
        }
        path.pop();
    }
    let mut done = BTreeSet::new();
    for m in g.keys() {
        visit(m, g, &mut Vec::new(), &mut done, &mut out);
    }
    out
}

fn sources() -> Vec<(String, String)> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<(String, String)>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir).unwrap().flatten().collect();
        entries.sort_by_key(|e| e.path());
        for e in entries {
            let p = e.path();
            if p.is_dir() {
                walk(&p, root, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p
                    .strip_prefix(root)
                    .unwrap()
                    .to_string_lossy()
                    .replace('\\', "/");
                out.push((rel, std::fs::read_to_string(&p).unwrap()));
            }
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = Vec::new();
    walk(&root, &root, &mut out);
    out
}

#[test]
fn src_follows_the_layers_with_no_import_cycle() {
    let files = sources();
    let g = graph(&files);
    assert!(g.len() >= 25, "{} modules found", g.len());
    let b = breaches(&g);
    assert!(
        b.is_empty(),
        "the dependency rule is broken:\n{}",
        b.join("\n")
    );
    // every module of the table exists
    for (_, ms) in LAYERS {
        for m in *ms {
            assert!(
                g.contains_key(*m),
                "the table names `{m}`, which src/ does not have"
            );
        }
    }
}

/// The checker itself: a deliberate upward import, a cycle within a layer and a module without a
/// layer are each reported; test modules and comments are not read.
#[test]
fn the_rule_check_fails_on_deliberate_violations() {
    let mut files = sources();
    assert!(breaches(&graph(&files)).is_empty());
    let with = |rel: &str, extra: &str| {
        let mut f = files.clone();
        f.iter_mut()
            .find(|(r, _)| r == rel)
            .unwrap()
            .1
            .push_str(extra);
        breaches(&graph(&f))
    };
    let up = with("vec3.rs", "\nuse crate::study::case::run_study;\n");
    assert!(
        up.iter()
            .any(|b| b.contains("`vec3` (core) imports `study`")),
        "{up:?}"
    );
    // state -> solver closes a cycle with solver -> state (both in the engine layer)
    let cyc = with(
        "state.rs",
        "\nfn f() { let _ = crate::solver::Solver::new; }\n",
    );
    assert!(cyc.iter().any(|b| b.starts_with("import cycle")), "{cyc:?}");
    // inside a test module or a comment an import does not count
    let quiet = with(
        "vec3.rs",
        "\n// crate::study is mentioned here\n#[cfg(test)]\nmod t { use crate::study::case; }\n",
    );
    assert!(quiet.is_empty(), "{quiet:?}");
    files.push(("newthing.rs".into(), "use crate::vec3::V3;".into()));
    let b = breaches(&graph(&files));
    assert!(
        b.iter().any(|b| b.contains("`newthing` has no layer")),
        "{b:?}"
    );
}
