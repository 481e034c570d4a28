//! The library's modules import one way: each top-level module of `src/` may use (through `crate::…`) only
//! modules of a lower layer than its own. Run it alone with `cargo test --test layers`; a failure names the
//! file, the import and both layers.
//!
//! The layers, lowest first (modules of one layer do not import each other):
//! kernels → artifact → ogbench → params, settings, interrupt → nn → training → ingest, graph → tdr → policy → eval →
//! pipeline → report → sweep; the binary's `cli/` sits on top and reaches the library as `gas_etl::…`.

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
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The code of a source file without its `#[cfg(test)] mod tests` and with comments blanked.
fn code(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => text,
    };
    text.lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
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
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut wrong = Vec::new();
    let mut seen = BTreeSet::new();
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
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
        for dep in imports(&code(&std::fs::read_to_string(f).unwrap())) {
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
