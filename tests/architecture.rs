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
    ("resample", &["io"]),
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

/// A file's lines with string and char literals blanked (so braces inside them are not counted).
fn without_literals(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars().peekable();
    let mut in_str = false;
    while let Some(c) = chars.next() {
        if in_str {
            match c {
                '\\' => {
                    chars.next();
                }
                '"' => in_str = false,
                _ => {}
            }
            continue;
        }
        match c {
            '"' => in_str = true,
            // a char literal such as '{' or '\n' (a lifetime `'a` has no closing quote after one char)
            '\'' => {
                let rest: String = chars.clone().take(3).collect();
                let r: Vec<char> = rest.chars().collect();
                if r.len() >= 2 && r[0] != '\\' && r[1] == '\'' {
                    chars.next();
                    chars.next();
                } else if r.len() >= 3 && r[0] == '\\' && r[2] == '\'' {
                    chars.next();
                    chars.next();
                    chars.next();
                } else {
                    out.push(c);
                }
            }
            _ => out.push(c),
        }
    }
    out
}

/// `(name, first line, number of lines)` of every function with a body in `text`.
fn functions(text: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<String> = text.lines().map(without_literals).collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim_start();
        let Some(at) = t.find("fn ") else { continue };
        let head = &t[..at];
        let is_item = head.split_whitespace().all(|w| {
            matches!(w, "pub" | "const" | "async" | "unsafe" | "extern") || w.starts_with("pub(")
        });
        if !is_item {
            continue;
        }
        let name: String = t[at + 3..]
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        // from the signature to the brace that closes the body; a declaration ends with `;`
        let mut depth = 0i32;
        let mut opened = false;
        for (j, body) in lines.iter().enumerate().skip(i) {
            for c in body.chars() {
                match c {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if opened && depth <= 0 {
                out.push((name.clone(), i + 1, j - i + 1));
                break;
            }
            if !opened && body.trim_end().ends_with(';') {
                break;
            }
        }
    }
    out
}

#[test]
fn the_function_counter_counts() {
    let text = "fn a() {\n    let s = \"}\";\n    let c = '{';\n}\npub(crate) fn b(\n    x: u32,\n) -> u32 {\n    x\n}\nfn decl();\n";
    let f = functions(text);
    assert_eq!(
        f,
        vec![("a".to_string(), 1, 4), ("b".to_string(), 5, 5)],
        "{f:?}"
    );
}

/// No file of `src/` over 600 lines and no function over 120: each file is one concern, each
/// function one step, so that a reader can hold it.
#[test]
fn files_and_functions_stay_small() {
    const MAX_FILE: usize = 600;
    const MAX_FN: usize = 120;
    let mut files = Vec::new();
    rs_files(&src(), &mut files);
    files.sort();
    assert!(
        files.len() > 20,
        "found only {} files under src/",
        files.len()
    );
    let mut bad = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let rel = f.strip_prefix(src()).unwrap().display().to_string();
        let n = text.lines().count();
        if n > MAX_FILE {
            bad.push(format!("{rel}: {n} lines (at most {MAX_FILE})"));
        }
        for (name, line, len) in functions(&code(f)) {
            if len > MAX_FN {
                bad.push(format!(
                    "{rel}:{line}: fn {name} is {len} lines (at most {MAX_FN})"
                ));
            }
        }
    }
    assert!(bad.is_empty(), "too large:\n{}", bad.join("\n"));
}
