//! Promise: the layers of docs/architecture.md hold. No module of src/ names a
//! module of a higher layer (`crate::x`), so there are no import cycles
//! between layers. `cargo test --test layering -- --nocapture` prints the
//! module dependency listing.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Bottom to top. A module may use its own layer and the layers below it.
const LAYERS: &[&[&str]] = &[
    &["msg", "telemetry"],
    &["nav"],
    &["metrics"],
    &["geometry"],
    &["io"],
    &["sim"],
    &["report"],
    &["stages"],
    &["pipeline::model"],
    &["transport"],
    &["pipeline"],
    &["process"],
    &["cli"],
];

fn layer_of(module: &str) -> usize {
    LAYERS
        .iter()
        .position(|l| l.contains(&module))
        .unwrap_or_else(|| panic!("module `{module}` is in no layer of tests/layering.rs"))
}

/// The layer module a source file belongs to: its top-level module, except
/// that `pipeline/model/**` is the pipeline model.
fn module_of(rel: &Path) -> Option<String> {
    let parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
        .collect();
    match parts.as_slice() {
        [top, ..] if top == "lib" || top == "bin" => None,
        [top, sub, ..] if top == "pipeline" && sub == "model" => Some("pipeline::model".into()),
        [top, ..] => Some(top.clone()),
        [] => None,
    }
}

/// Every `crate::a` / `crate::a::b` path a source text names, and the modules
/// of `use crate::{a, b::c}` groups, as layer modules.
fn uses_of(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let code: String = text
        .lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n");
    let mut rest = code.as_str();
    while let Some(i) = rest.find("crate::") {
        let prefix_ok = i == 0 || {
            let c = rest.as_bytes()[i - 1];
            !(c.is_ascii_alphanumeric() || c == b'_')
        };
        rest = &rest[i + "crate::".len()..];
        if !prefix_ok {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                push_path(&mut out, item.trim());
            }
        } else {
            push_path(&mut out, rest);
        }
    }
    out
}

fn push_path(out: &mut BTreeSet<String>, path: &str) {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let first = ident(path);
    let is_macro = path[first.len()..].starts_with('!') || first.starts_with("__");
    if first.is_empty() || is_macro || first.chars().next().unwrap().is_ascii_uppercase() {
        // a macro exported at the crate root (`crate::with_msg_type!`, defined in
        // msg) or a type
        return;
    }
    if first == "pipeline" {
        let after = path[first.len()..].strip_prefix("::").map(ident);
        if after.as_deref() == Some("model") {
            out.insert("pipeline::model".into());
            return;
        }
    }
    out.insert(first);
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

fn dependency_listing() -> BTreeMap<String, BTreeMap<String, Vec<String>>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rs_files(&src, &mut files);
    files.sort();
    let mut deps: BTreeMap<String, BTreeMap<String, Vec<String>>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(&src).unwrap();
        let Some(m) = module_of(rel) else { continue };
        let text = std::fs::read_to_string(&f).unwrap();
        let entry = deps.entry(m.clone()).or_default();
        for d in uses_of(&text) {
            if d != m {
                entry.entry(d).or_default().push(rel.display().to_string());
            }
        }
    }
    deps
}

#[test]
fn no_module_uses_a_higher_layer() {
    let deps = dependency_listing();
    let mut bad = Vec::new();
    for (m, ds) in &deps {
        println!("{m} (layer {}) uses:", layer_of(m));
        for (d, files) in ds {
            println!("    {d} (layer {}) in {}", layer_of(d), files.join(", "));
            if layer_of(d) > layer_of(m) {
                bad.push(format!("{m} uses higher layer {d} in {}", files.join(", ")));
            }
        }
    }
    assert!(bad.is_empty(), "layering violations:\n{}", bad.join("\n"));
}

#[test]
fn the_scanner_sees_grouped_and_nested_paths() {
    let u = uses_of("use crate::{msg::Header, pipeline::model::Graph};\nlet x = crate::io::raw::f(); // crate::cli\ncrate::with_msg_type!(k, T => 0);\n");
    let got: Vec<&str> = u.iter().map(|s| s.as_str()).collect();
    assert_eq!(got, vec!["io", "msg", "pipeline::model"]);
    assert_eq!(layer_of("pipeline::model") + 1, layer_of("transport"));
}
