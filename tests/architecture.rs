//! The dependency rule of `src/` (written at the top of `src/lib.rs` and in README
//! "Architecture"): the top-level modules form layers, a module imports only from its own layer
//! or lower ones, and no two modules import each other, directly or through others. Read from the
//! `crate::…` paths of the sources themselves (test modules and comments left out), so a new
//! import against the rule fails here.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The layers, lowest first (the same table as `src/lib.rs`): each is one folder of `src/`.
const LAYERS: &[&str] = &[
    "support", "config", "geometry", "engine", "setup", "stream", "record", "analysis", "report",
    "runner", "study", "app",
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

/// A module: the layer folder and, inside it, the file or subfolder (empty for the folder's own
/// `mod.rs` and for items it re-exports).
type Module = (String, String);

/// The modules that `code` names by `crate::FOLDER::NAME` paths; `NAME` counts only where it is
/// one of `known` (the folder's files and subfolders).
fn imports(code: &str, known: &BTreeSet<Module>) -> BTreeSet<Module> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(k) = rest.find("crate::") {
        rest = &rest[k + 7..];
        let folder = ident(rest);
        if folder.is_empty() {
            continue;
        }
        let after = &rest[folder.len()..];
        let name = after.strip_prefix("::").map(ident).unwrap_or_default();
        let m = (folder.clone(), name);
        out.insert(if known.contains(&m) {
            m
        } else {
            (folder, String::new())
        });
    }
    out
}

/// The module a source file (path relative to `src/`) belongs to; `None` for `lib.rs`/`main.rs`.
fn module_of(rel: &str) -> Option<Module> {
    let parts: Vec<&str> = rel.split('/').collect();
    match parts.as_slice() {
        [_] => None,
        [folder, "mod.rs"] => Some((folder.to_string(), String::new())),
        [folder, file, ..] => Some((folder.to_string(), file.trim_end_matches(".rs").to_string())),
        [] => None,
    }
}

/// Module → the modules it imports, from (path relative to `src/`, text) pairs. Top-level files
/// other than `lib.rs` and `main.rs` are modules outside every folder, named by their file.
fn graph(files: &[(String, String)]) -> BTreeMap<Module, BTreeSet<Module>> {
    let of = |rel: &str| {
        module_of(rel).or_else(|| {
            let top = rel.trim_end_matches(".rs");
            (top != "lib" && top != "main").then(|| (top.to_string(), String::new()))
        })
    };
    let known: BTreeSet<Module> = files.iter().filter_map(|(r, _)| of(r)).collect();
    let mut g: BTreeMap<Module, BTreeSet<Module>> = BTreeMap::new();
    for (rel, text) in files {
        let Some(m) = of(rel) else { continue };
        let deps = imports(&production_code(text), &known);
        let e = g.entry(m.clone()).or_default();
        e.extend(deps.into_iter().filter(|d| *d != m));
    }
    g
}

fn name(m: &Module) -> String {
    if m.1.is_empty() {
        m.0.clone()
    } else {
        format!("{}::{}", m.0, m.1)
    }
}

/// Every breach of the rule in `g`: modules outside the layer folders, imports from a higher
/// layer, and import cycles between modules.
fn breaches(g: &BTreeMap<Module, BTreeSet<Module>>) -> Vec<String> {
    let layer = |m: &Module| LAYERS.iter().position(|l| *l == m.0);
    let mut out = Vec::new();
    for (m, deps) in g {
        let Some(lm) = layer(m) else {
            out.push(format!("module `{}` is in no layer folder", name(m)));
            continue;
        };
        for d in deps.iter().filter(|d| g.contains_key(*d)) {
            match layer(d) {
                Some(ld) if ld > lm => out.push(format!(
                    "`{}` ({}) imports `{}` ({}), a higher layer",
                    name(m),
                    LAYERS[lm],
                    name(d),
                    LAYERS[ld]
                )),
                _ => {}
            }
        }
    }
    // cycles: a depth-first search that meets a module on its own path
    fn visit(
        m: &Module,
        g: &BTreeMap<Module, BTreeSet<Module>>,
        path: &mut Vec<Module>,
        done: &mut BTreeSet<Module>,
        out: &mut Vec<String>,
    ) {
        if let Some(k) = path.iter().position(|p| p == m) {
            let mut cyc: Vec<String> = path[k..].iter().map(name).collect();
            cyc.push(name(m));
            out.push(format!("import cycle: {}", cyc.join(" -> ")));
            return;
        }
        if !done.insert(m.clone()) {
            return;
        }
        path.push(m.clone());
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
    // whole files that are `#[cfg(test)]` modules (`record/tests.rs`, `analysis/testutil.rs`)
    out.retain(|(rel, _)| !rel.ends_with("/tests.rs") && !rel.ends_with("/testutil.rs"));
    out
}

#[test]
fn src_follows_the_layers_with_no_import_cycle() {
    let files = sources();
    let g = graph(&files);
    assert!(g.len() >= 40, "{} modules found", g.len());
    let b = breaches(&g);
    assert!(
        b.is_empty(),
        "the dependency rule is broken:\n{}",
        b.join("\n")
    );
    // the folders are the layers: each layer folder exists, and no source sits outside them
    for l in LAYERS {
        assert!(
            g.keys().any(|m| m.0 == *l),
            "the table names `{l}`, which src/ does not have"
        );
    }
    for (rel, _) in &files {
        assert!(
            rel == "lib.rs"
                || rel == "main.rs"
                || LAYERS.iter().any(|l| rel.starts_with(&format!("{l}/"))),
            "src/{rel} is in no layer folder"
        );
    }
    // lib.rs declares exactly the layer folders
    let lib =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    let declared: BTreeSet<&str> = lib
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub mod "))
        .map(|l| l.trim_end_matches(';'))
        .collect();
    assert_eq!(
        declared,
        LAYERS.iter().copied().collect(),
        "src/lib.rs modules"
    );
}

/// The checker itself: a deliberate upward import, a cycle within a layer and a module outside
/// the folders are each reported; test modules and comments are not read.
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
    let up = with("support/vec3.rs", "\nuse crate::study::case::run_study;\n");
    assert!(
        up.iter()
            .any(|b| b.contains("`support::vec3` (support) imports `study::case` (study)")),
        "{up:?}"
    );
    // state -> solver closes a cycle with solver -> state (both in the engine layer)
    let cyc = with(
        "engine/state.rs",
        "\nfn f() { let _ = crate::engine::solver::Solver::new; }\n",
    );
    assert!(cyc.iter().any(|b| b.starts_with("import cycle")), "{cyc:?}");
    // inside a test module or a comment an import does not count
    let quiet = with(
        "support/vec3.rs",
        "\n// crate::study is mentioned here\n#[cfg(test)]\nmod t { use crate::study::case; }\n",
    );
    assert!(quiet.is_empty(), "{quiet:?}");
    files.push(("newthing.rs".into(), "use crate::support::vec3::V3;".into()));
    let b = breaches(&graph(&files));
    assert!(
        b.iter()
            .any(|b| b.contains("`newthing` is in no layer folder")),
        "{b:?}"
    );
}

/// The library below the app layer never writes to the terminal or installs signal handlers: its
/// notices are `log` records and its progress goes to the view the app installs.
#[test]
fn only_the_app_layer_prints_or_handles_signals() {
    let banned = [
        "println!",
        "eprintln!",
        "print!(",
        "eprint!(",
        "ctrlc::",
        "indicatif::",
        "std::io::stdout",
        "std::io::stderr",
    ];
    let mut found = Vec::new();
    for (rel, text) in sources() {
        // the app layer may print; `record/tests.rs` and `analysis/testutil.rs` are test modules
        if rel == "main.rs"
            || rel.starts_with("app/")
            || rel.ends_with("/tests.rs")
            || rel.ends_with("/testutil.rs")
        {
            continue;
        }
        let code = production_code(&text);
        for b in banned {
            if code.contains(b) {
                found.push(format!("src/{rel}: {b}"));
            }
        }
    }
    assert!(found.is_empty(), "{found:#?}");
    // and the check sees a print where there is one
    let app = production_code(
        &std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/app/terminal.rs"))
            .unwrap(),
    );
    assert!(app.contains("eprintln!"));
}

/// Fails if the production code of any analysis source contains one of `words` (`what` says
/// why it must not); at least 10 analysis files must have been read.
fn assert_no_analysis_mentions(words: &[&str], what: &str) {
    let mut read = 0;
    for (rel, text) in sources() {
        if !rel.starts_with("analysis/") {
            continue;
        }
        read += 1;
        let code = production_code(&text);
        for b in words {
            assert!(
                !code.contains(b),
                "src/{rel} {what} (`{b}`) outside its tests"
            );
        }
    }
    assert!(read >= 10, "{read} analysis files");
}

/// The analyses read the run's parameters from the header's typed fields, never from the
/// configuration text embedded in it (issue 13: one way for parameters).
#[test]
fn the_analyses_parse_no_toml() {
    assert_no_analysis_mentions(&["toml", "config_toml"], "mentions TOML");
}

/// The analyses return data and write no file: the CSV, JSON and SVG writers are the report
/// layer's (issue 13 item 4).
#[test]
fn the_analyses_write_no_files() {
    assert_no_analysis_mentions(
        &[
            "write_csv",
            "write_json",
            "write_text",
            "plot::",
            "fs::write",
            "File::create",
            "create_dir",
            "report::",
            "svg",
        ],
        "writes files",
    );
}

/// CSV is written and SVG drawn in one place, the report layer: no other module uses the `csv`
/// crate's writer or `plotters` (issue 13 item 4).
#[test]
fn csv_and_svg_are_written_only_by_the_report_layer() {
    let mut read = 0;
    for (rel, text) in sources() {
        if rel.starts_with("report/") {
            continue;
        }
        read += 1;
        let code = production_code(&text);
        for b in ["csv::Writer", "csv::WriterBuilder", "plotters"] {
            assert!(
                !code.contains(b),
                "src/{rel} uses `{b}`: write through crate::report"
            );
        }
    }
    assert!(read >= 50, "{read} files");
    let report =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/report/files.rs"))
            .unwrap();
    assert!(report.contains("csv::WriterBuilder"));
}

/// Every function of `production` (one source's text without tests) with its line count, from
/// its `fn` line to the closing brace at the same indentation.
fn function_lengths(production: &str) -> Vec<(String, usize)> {
    let lines: Vec<&str> = production.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim_start();
        let indent = &l[..l.len() - t.len()];
        let t = t
            .trim_start_matches("pub(crate) ")
            .trim_start_matches("pub(super) ")
            .trim_start_matches("pub ")
            .trim_start_matches("const ")
            .trim_start_matches("unsafe ");
        let Some(rest) = t.strip_prefix("fn ") else {
            continue;
        };
        let name: String = rest
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        let close = format!("{indent}}}");
        if l.trim_end().ends_with(';') {
            continue; // a declaration without a body
        }
        if let Some(j) = (i + 1..lines.len()).find(|&j| lines[j].trim_end() == close) {
            out.push((name, j - i + 1));
        }
    }
    out
}

/// The vector kernels, whose hot loops are kept whole on purpose (README "How a step is done").
const VECTOR_KERNELS: &[&str] = &[
    "engine/contact/gather.rs",
    "engine/contact/kernel.rs",
    "engine/contact/lanes.rs",
    "engine/contact/touch.rs",
    "engine/dumbbell_lanes.rs",
    "engine/fused.rs",
];

/// The longest a function may be, outside the vector kernels.
const MAX_FN_LINES: usize = 80;

/// No function outside the vector kernels is longer than [`MAX_FN_LINES`] (issue 13 item 6).
#[test]
fn functions_fit_on_a_screen() {
    let mut long = Vec::new();
    let mut measured = 0;
    for (rel, text) in sources() {
        if rel == "main.rs" || VECTOR_KERNELS.contains(&rel.as_str()) {
            continue;
        }
        for (name, n) in function_lengths(&production_code(&text)) {
            measured += 1;
            if n > MAX_FN_LINES {
                long.push(format!("src/{rel} {name}: {n} lines"));
            }
        }
    }
    assert!(measured > 500, "{measured} functions measured");
    assert!(
        long.is_empty(),
        "longer than {MAX_FN_LINES} lines (split them):\n{}",
        long.join("\n")
    );
    // the measure itself: a function of 3 lines, and one of 82 body lines
    let long = format!("fn a() {{\n{}}}\n", "    x();\n".repeat(81));
    assert_eq!(
        function_lengths("fn f() {\n    g();\n}\n"),
        vec![("f".to_string(), 3)]
    );
    assert_eq!(function_lengths(&long), vec![("a".to_string(), 83)]);
}
