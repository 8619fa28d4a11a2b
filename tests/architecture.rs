//! The library's imports point one way: between the top-level modules (the layers listed below), and
//! inside each folder no two files import each other, directly or round a cycle. Read from the
//! sources (`crate::x`, `super::x` paths outside comments), so a new upward import fails here.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// What each top-level module of the library may import (besides itself).
const ALLOWED: &[(&str, &[&str])] = &[
    ("error", &[]),
    ("gpu", &["error"]),
    ("kernels", &["error", "gpu"]),
    ("reference", &[]),
    ("io", &[]),
    ("metrics", &["io"]),
    ("holdout", &["io"]),
    ("confidence", &["io", "kernels"]),
    ("model", &["error", "gpu", "kernels"]),
    ("tensorfile", &["error", "io", "model"]),
];

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rs_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The code of a file without its comments (line comments only: the crate has no block comments).
fn code(p: &Path) -> String {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The identifiers that follow `prefix` (`crate::` or `super::`) in `text`; for a group
/// (`super::{a, b::c}`) the first name of each item.
fn refs<'a>(text: &'a str, prefix: &str) -> Vec<&'a str> {
    let ident = |s: &'a str| -> &'a str {
        let s = s.trim_start();
        let n = s
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(s.len());
        &s[..n]
    };
    let mut v = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find(prefix) {
        let after = &rest[i + prefix.len()..];
        if let Some(group) = after.strip_prefix('{') {
            // up to the matching brace; items at depth 0 only
            let (mut depth, mut start) = (0, 0);
            let mut end = group.len();
            for (k, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => {
                        end = k;
                        break;
                    }
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        v.push(ident(&group[start..k]));
                        start = k + 1;
                    }
                    _ => {}
                }
            }
            v.push(ident(&group[start..end]));
            rest = &group[end..];
        } else {
            let name = ident(after);
            rest = &after[name.len()..];
            v.push(name);
        }
    }
    v.retain(|s| !s.is_empty());
    v
}

/// Top-level module of a file under src/ (`src/io/fs.rs` -> `io`, `src/metrics.rs` -> `metrics`).
fn top(rel: &Path) -> String {
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

#[test]
fn top_level_modules_import_only_the_layers_below() {
    let mut files = Vec::new();
    rs_files(&src(), &mut files);
    let allowed: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    let mut bad = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(src()).unwrap();
        let m = top(rel);
        // the binary (main.rs, cli/) and lib.rs may use everything
        let Some(ok) = allowed.get(m.as_str()) else {
            assert!(
                ["main", "cli", "lib"].contains(&m.as_str()),
                "{}: module {m} is not in ALLOWED (add it with what it may import)",
                rel.display()
            );
            continue;
        };
        for r in refs(&code(f), "crate::") {
            if r != m && !ok.contains(&r) && r != "uniform_layout" {
                bad.push(format!("{} imports crate::{r}", rel.display()));
            }
        }
    }
    assert!(bad.is_empty(), "upward imports:\n{}", bad.join("\n"));
}

#[test]
fn files_of_one_folder_import_each_other_without_cycles() {
    let mut files = Vec::new();
    rs_files(&src(), &mut files);
    // per folder: file stem -> the stems of the same folder it names through `super::`
    let mut folders: BTreeMap<PathBuf, BTreeMap<String, BTreeSet<String>>> = BTreeMap::new();
    for f in &files {
        let stem = f.file_stem().unwrap().to_string_lossy().to_string();
        if stem == "mod" {
            continue;
        }
        let dir = f.parent().unwrap().to_path_buf();
        let siblings: BTreeSet<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "rs"))
            .map(|p| p.file_stem().unwrap().to_string_lossy().to_string())
            .collect();
        let text = code(f);
        // a test module's `use super::*` is the file itself
        let deps = refs(&text, "super::")
            .into_iter()
            .filter(|r| *r != "super" && siblings.contains(*r) && *r != stem)
            .map(str::to_string)
            .collect();
        folders.entry(dir).or_default().insert(stem, deps);
    }
    for (dir, graph) in &folders {
        // depth-first search for a back edge
        fn visit(
            n: &str,
            g: &BTreeMap<String, BTreeSet<String>>,
            state: &mut BTreeMap<String, u8>,
            path: &mut Vec<String>,
        ) -> Option<Vec<String>> {
            match state.get(n) {
                Some(1) => {
                    let i = path.iter().position(|p| p == n).unwrap();
                    let mut c = path[i..].to_vec();
                    c.push(n.to_string());
                    return Some(c);
                }
                Some(2) => return None,
                _ => {}
            }
            state.insert(n.to_string(), 1);
            path.push(n.to_string());
            for d in g.get(n).into_iter().flatten() {
                if let Some(c) = visit(d, g, state, path) {
                    return Some(c);
                }
            }
            path.pop();
            state.insert(n.to_string(), 2);
            None
        }
        let mut state = BTreeMap::new();
        for n in graph.keys() {
            if let Some(c) = visit(n, graph, &mut state, &mut Vec::new()) {
                panic!("{}: import cycle {}", dir.display(), c.join(" -> "));
            }
        }
    }
}
