//! The shape of `src/`, checked: no function outside tests over 100 lines, no file outside `kernels/` over 800,
//! and the library's modules import one
//! way: each top-level module of `src/` may use (through `crate::…`) only
//! modules of a lower layer than its own. Run it alone with `cargo test --test layers`; a failure names the
//! file, the import and both layers.
//!
//! The layers, lowest first (modules of one layer do not import each other):
//! kernels → artifact → ogbench → params, settings, interrupt → nn → training → ingest, graph → tdr → policy → eval →
//! pipeline → report → sweep → results; the binary's `cli/` sits on top and reaches the library as `gas_etl::…`.

use std::collections::BTreeSet;
use std::path::Path;

const LAYERS: &[&[&str]] = &[
    &["kernels"],
    &["artifact"],
    &["ogbench"],
    &["params", "settings", "interrupt"],
    &["nn"],
    &["training"],
    &["ingest", "graph"],
    &["tdr"],
    &["policy"],
    &["eval"],
    &["pipeline"],
    &["report"],
    &["sweep"],
    &["results"],
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The code of a source file without its `#[cfg(test)] mod tests`, with comments and literals blanked
/// ([`blank_literals`]).
fn code(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => text,
    };
    blank_literals(text)
}

/// Every `.rs` file under `src/`, sorted: its path relative to `src/` and its [`code`].
fn sources() -> Vec<(std::path::PathBuf, String)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    files
        .iter()
        .map(|f| {
            let text = std::fs::read_to_string(f).unwrap();
            (f.strip_prefix(&src).unwrap().to_path_buf(), code(&text))
        })
        .collect()
}

/// The top-level modules `crate::…` paths in `code` name: `crate::a::b`, and each `x` of `crate::{x, y::z}`.
fn imports(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // top-level names of the group: at depth 0, after `{` or `,`
            let (mut depth, mut start) = (0usize, true);
            let mut name = String::new();
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => start = true,
                    c if start && (c.is_alphanumeric() || c == '_') => name.push(c),
                    _ => {
                        if !name.is_empty() {
                            out.insert(std::mem::take(&mut name));
                        }
                        if !c.is_whitespace() {
                            start = false;
                        }
                    }
                }
            }
            if !name.is_empty() {
                out.insert(name);
            }
        } else {
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            out.insert(name);
        }
    }
    out.remove("self");
    out
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn the_parser_finds_plain_and_grouped_imports() {
    let c = code(
        "use crate::a::b;\nuse crate::{c, d::{e, f}, self};\n// crate::g\nx = crate::h::i();\n",
    );
    let got: Vec<String> = imports(&c).into_iter().collect();
    assert_eq!(got, ["a", "c", "d", "h"]);
}

#[test]
fn modules_import_only_lower_layers() {
    let mut wrong = Vec::new();
    let mut seen = BTreeSet::new();
    for (rel, code) in &sources() {
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let top = first.trim_end_matches(".rs").to_string();
        if ["main", "lib", "cli"].contains(&top.as_str()) {
            continue;
        }
        let Some(own) = layer(&top) else {
            wrong.push(format!(
                "src/{top}: a top-level module missing from LAYERS in tests/layers.rs"
            ));
            continue;
        };
        seen.insert(top.clone());
        for dep in imports(code) {
            if dep == top {
                continue;
            }
            match layer(&dep) {
                Some(l) if l < own => {}
                Some(l) => wrong.push(format!(
                    "{}: crate::{dep} (layer {l}) from {top} (layer {own})",
                    rel.display()
                )),
                None => wrong.push(format!(
                    "{}: crate::{dep}, a module missing from LAYERS",
                    rel.display()
                )),
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports against the layers:\n{}",
        wrong.join("\n")
    );
    // every declared module exists, so the table cannot drift from the tree
    let declared: BTreeSet<String> = LAYERS
        .iter()
        .flat_map(|l| l.iter().map(|m| m.to_string()))
        .collect();
    assert_eq!(
        declared, seen,
        "LAYERS in tests/layers.rs against the modules of src/"
    );
}

/// `text` with comments, string and char literals blanked (each replaced by spaces, newlines kept), so that
/// braces are code braces.
fn blank_literals(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    let keep = |ch: char| if ch == '\n' { '\n' } else { ' ' };
    let at = |c: &[char], k: usize| c.get(k).copied().unwrap_or('\0');
    while i < c.len() {
        if c[i] == '/' && at(&c, i + 1) == '/' {
            while i < c.len() && c[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c[i] == '/' && at(&c, i + 1) == '*' {
            while i < c.len() && !(c[i] == '*' && at(&c, i + 1) == '/') {
                out.push(keep(c[i]));
                i += 1;
            }
            out.push_str("  ");
            i += 2;
        } else if c[i] == 'r'
            && (at(&c, i + 1) == '"'
                || (at(&c, i + 1) == '#' && (at(&c, i + 2) == '"' || at(&c, i + 2) == '#')))
            && (i == 0 || !(c[i - 1].is_alphanumeric() || c[i - 1] == '_'))
        {
            // r"…" or r#"…"#: ends at a quote followed by as many #
            let mut hashes = 0;
            let mut j = i + 1;
            while c.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            j += 1;
            while j < c.len() && !(c[j] == '"' && (1..=hashes).all(|h| c.get(j + h) == Some(&'#')))
            {
                j += 1;
            }
            for &ch in &c[i..(j + 1 + hashes).min(c.len())] {
                out.push(keep(ch));
            }
            i = j + 1 + hashes;
        } else if c[i] == '"' {
            out.push(' ');
            i += 1;
            while i < c.len() && c[i] != '"' {
                if c[i] == '\\' {
                    out.push(' ');
                    i += 1;
                }
                if i < c.len() {
                    out.push(keep(c[i]));
                    i += 1;
                }
            }
            out.push(' ');
            i += 1;
        } else if c[i] == '\'' && (at(&c, i + 1) == '\\' || at(&c, i + 2) == '\'') {
            // a char literal ('x', '\n', '\u{..}'); a lifetime ('a) has no closing quote after one char
            let mut j = i + 1;
            if c[j] == '\\' {
                j += 1;
            }
            j += 1;
            while j < c.len() && c[j] != '\'' {
                j += 1;
            }
            for _ in i..=j.min(c.len() - 1) {
                out.push(' ');
            }
            i = j + 1;
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// Each `fn` with a body in `code` (literals blanked): its name, first line (1-based) and line count.
fn functions(code: &str) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = code.lines().collect();
    let mut out = Vec::new();
    for (n, line) in lines.iter().enumerate() {
        let Some(at) = line
            .find("fn ")
            .filter(|&k| k == 0 || !line.as_bytes()[k - 1].is_ascii_alphanumeric())
        else {
            continue;
        };
        let name: String = line[at + 3..]
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        if name.is_empty() {
            continue;
        }
        // the body: from the first `{` after the name (a `;` first means no body) to its matching `}`
        let (mut depth, mut opened) = (0i64, false);
        'scan: for (m, l) in lines.iter().enumerate().skip(n) {
            let from = if m == n { at } else { 0 };
            for ch in l[from..].chars() {
                match ch {
                    ';' if !opened => break 'scan,
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => {
                        depth -= 1;
                        if opened && depth == 0 {
                            out.push((name.clone(), n + 1, m - n + 1));
                            break 'scan;
                        }
                    }
                    _ => {}
                }
            }
        }
    }
    out
}

#[test]
fn the_function_counter_skips_literals_and_bodiless_declarations() {
    let text = "fn a() {\n    let s = \"}}\";\n    let c = '{';\n    // }\n    let r = r#\"{\"#;\n}\nfn b<'x>(v: &'x str) -> &'x str {\n    v\n}\ntrait T {\n    fn c(&self);\n}\n";
    let got = functions(&code(text));
    assert_eq!(got, [("a".to_string(), 1, 6), ("b".to_string(), 7, 3)]);
}

#[test]
fn no_function_outside_tests_is_over_100_lines() {
    let mut long = Vec::new();
    for (rel, code) in &sources() {
        for (name, line, n) in functions(code) {
            if n > 100 {
                long.push(format!("{}:{line} {name}: {n} lines", rel.display()));
            }
        }
    }
    assert!(
        long.is_empty(),
        "functions over 100 lines (split them):\n{}",
        long.join("\n")
    );
}

/// No source file outside `kernels/` over 800 lines, its tests included (a module that grows past it is doing
/// more than one job: split it by job, as `artifact/` is).
#[test]
fn no_file_outside_the_kernels_is_over_800_lines() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut long: Vec<String> = files
        .iter()
        .filter(|f| !f.starts_with(src.join("kernels")))
        .filter_map(|f| {
            let n = std::fs::read_to_string(f).unwrap().lines().count();
            (n > 800).then(|| format!("{}: {n} lines", f.strip_prefix(&src).unwrap().display()))
        })
        .collect();
    long.sort();
    assert!(
        long.is_empty(),
        "files over 800 lines:\n{}",
        long.join("\n")
    );
}
