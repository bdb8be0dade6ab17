//! The library's module graph is one-way: no `use` cycle between modules,
//! at the level of files (`nn::head` -> `nn::tensor`) nor of the top-level
//! modules (`nn` -> `gpu`). The checker reads `crate::`, `super::` and
//! `self::` paths (braced groups expanded) from `src/**/*.rs` outside
//! `src/bin`, without the `#[cfg(test)]` module at a file's end, and
//! resolves each to the longest module path that has a file.
//!
//! It is tested on a planted cycle first, so that a green run means the
//! graph is acyclic, not that the parser found nothing.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Module path of a source file: `src/nn/head.rs` -> `nn::head`,
/// `src/nn/mod.rs` -> `nn`, `src/lib.rs` -> `` (the crate root).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    if matches!(parts.last().map(String::as_str), Some("mod" | "lib")) {
        parts.pop();
    }
    parts.join("::")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            if path.file_name().unwrap() != "bin" {
                rust_files(&path, out);
            }
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The code without comments, string and char literals, and without the
/// trailing `#[cfg(test)]` module.
fn code_only(text: &str) -> String {
    let text = text.split("#[cfg(test)]").next().unwrap();
    let b = text.as_bytes();
    let (mut out, mut i) = (String::with_capacity(b.len()), 0);
    while i < b.len() {
        if b[i..].starts_with(b"//") {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i..].starts_with(b"/*") {
            i = text[i..].find("*/").map_or(b.len(), |e| i + e + 2);
        } else if b[i] == b'"' {
            i += 1;
            while i < b.len() && b[i] != b'"' {
                i += if b[i] == b'\\' { 2 } else { 1 };
            }
            i += 1;
            out.push_str("\"\"");
        } else if b[i] == b'\'' && i + 2 < b.len() && (b[i + 2] == b'\'' || b[i + 1] == b'\\') {
            // A char literal ('x' or '\n'); a lifetime has no closing quote.
            i += 1;
            while i < b.len() && b[i] != b'\'' {
                i += if b[i] == b'\\' { 2 } else { 1 };
            }
            i += 1;
        } else {
            out.push(b[i] as char);
            i += 1;
        }
    }
    out
}

/// Paths that start at `start` in `code`: `a::b::{c, d::e}` -> [a b c], [a b d e].
fn paths_after(code: &str, start: usize) -> Vec<Vec<String>> {
    fn tree(s: &[u8], i: &mut usize, prefix: Vec<String>, out: &mut Vec<Vec<String>>) {
        let mut path = prefix;
        loop {
            while *i < s.len() && s[*i].is_ascii_whitespace() {
                *i += 1;
            }
            if *i < s.len() && s[*i] == b'{' {
                *i += 1;
                loop {
                    tree(s, i, path.clone(), out);
                    while *i < s.len() && s[*i].is_ascii_whitespace() {
                        *i += 1;
                    }
                    match s.get(*i) {
                        Some(b',') => *i += 1,
                        Some(b'}') => {
                            *i += 1;
                            break;
                        }
                        _ => break,
                    }
                    while *i < s.len() && s[*i].is_ascii_whitespace() {
                        *i += 1;
                    }
                    if s.get(*i) == Some(&b'}') {
                        *i += 1;
                        break;
                    }
                }
                return;
            }
            let begin = *i;
            while *i < s.len() && (s[*i].is_ascii_alphanumeric() || s[*i] == b'_') {
                *i += 1;
            }
            if *i > begin {
                path.push(String::from_utf8_lossy(&s[begin..*i]).into_owned());
            }
            if s[*i..].starts_with(b"::") {
                *i += 2;
            } else {
                out.push(path);
                return;
            }
        }
    }
    let mut out = Vec::new();
    let mut i = start;
    tree(code.as_bytes(), &mut i, Vec::new(), &mut out);
    out
}

/// Edges between file modules of the crate under `src`.
fn module_edges(src: &Path) -> (BTreeSet<String>, BTreeSet<(String, String)>) {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let modules: BTreeSet<String> = files.iter().map(|f| module_of(src, f)).collect();
    let mut edges = BTreeSet::new();
    for file in &files {
        let here = module_of(src, file);
        // `self::` names this module; `super::` its parent (for a mod.rs,
        // the parent of the folder's module).
        let parent: Vec<&str> = {
            let mut p: Vec<&str> = if here.is_empty() { vec![] } else { here.split("::").collect() };
            p.pop();
            p
        };
        let code = code_only(&std::fs::read_to_string(file).unwrap());
        let bytes = code.as_bytes();
        for keyword in ["crate::", "super::", "self::"] {
            let mut from = 0;
            while let Some(at) = code[from..].find(keyword) {
                let at = from + at;
                from = at + keyword.len();
                if at > 0 && (bytes[at - 1].is_ascii_alphanumeric() || bytes[at - 1] == b'_' || bytes[at - 1] == b':') {
                    continue;
                }
                let base: Vec<String> = match keyword {
                    "crate::" => vec![],
                    "super::" => parent.iter().map(|s| s.to_string()).collect(),
                    _ => if here.is_empty() { vec![] } else { here.split("::").map(String::from).collect() },
                };
                for tail in paths_after(&code, from) {
                    let full: Vec<String> = base.iter().cloned().chain(tail).collect();
                    let target = (1..=full.len()).rev().map(|n| full[..n].join("::")).find(|m| modules.contains(m));
                    if let Some(target) = target {
                        if target != here {
                            edges.insert((here.clone(), target));
                        }
                    }
                }
            }
        }
    }
    (modules, edges)
}

/// Strongly connected components with more than one node (Tarjan).
fn cycles(nodes: &BTreeSet<String>, edges: &BTreeSet<(String, String)>) -> Vec<Vec<String>> {
    let mut next: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (a, b) in edges {
        next.entry(a).or_default().push(b);
    }
    struct State<'a> {
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on_stack: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(v: &'a str, next: &BTreeMap<&'a str, Vec<&'a str>>, s: &mut State<'a>) {
        let i = s.index.len();
        s.index.insert(v, i);
        s.low.insert(v, i);
        s.stack.push(v);
        s.on_stack.insert(v);
        for &w in next.get(v).map(Vec::as_slice).unwrap_or(&[]) {
            if !s.index.contains_key(w) {
                visit(w, next, s);
                let lw = s.low[w];
                let lv = s.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if s.on_stack.contains(w) {
                let iw = s.index[w];
                let lv = s.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if s.low[v] == s.index[v] {
            let mut component = Vec::new();
            loop {
                let w = s.stack.pop().unwrap();
                s.on_stack.remove(w);
                component.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if component.len() > 1 {
                component.sort();
                s.out.push(component);
            }
        }
    }
    let mut s = State { index: BTreeMap::new(), low: BTreeMap::new(), stack: vec![], on_stack: BTreeSet::new(), out: vec![] };
    for v in nodes {
        if !s.index.contains_key(v.as_str()) {
            visit(v, &next, &mut s);
        }
    }
    s.out.sort();
    s.out
}

/// File-level and top-level cycles of the crate under `src`.
fn all_cycles(src: &Path) -> (Vec<Vec<String>>, Vec<Vec<String>>) {
    let (modules, edges) = module_edges(src);
    let file_cycles = cycles(&modules, &edges);
    let top = |m: &str| m.split("::").next().unwrap().to_string();
    let top_nodes: BTreeSet<String> = modules.iter().map(|m| top(m)).collect();
    let top_edges: BTreeSet<(String, String)> =
        edges.iter().map(|(a, b)| (top(a), top(b))).filter(|(a, b)| a != b && !a.is_empty() && !b.is_empty()).collect();
    (file_cycles, cycles(&top_nodes, &top_edges))
}

fn write(dir: &Path, rel: &str, text: &str) {
    let path = dir.join(rel);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

#[test]
fn the_checker_finds_planted_cycles() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("module-graph-planted");
    let _ = std::fs::remove_dir_all(&dir);
    write(&dir, "lib.rs", "pub mod a; pub mod b; pub mod c;");
    write(&dir, "a/mod.rs", "pub mod x; pub mod y;");
    // a::x -> a::y through a braced group; a::y -> a::x through super::.
    write(&dir, "a/x.rs", "use crate::{c, a::{y::Thing, z}};\n// use crate::b; (a comment, no edge)\n");
    write(&dir, "a/y.rs", "pub struct Thing; fn f() { let _ = \"crate::b\"; super::x::g(); }");
    // b -> c and c -> b: a top-level cycle with no file cycle inside a folder.
    write(&dir, "b.rs", "use crate::c::Item;");
    write(&dir, "c.rs", "pub struct Item;\nfn g() -> crate::b::Other { todo!() }\n#[cfg(test)]\nmod tests { use crate::a; }");
    let (files, top) = all_cycles(&dir);
    assert_eq!(files, vec![vec!["a::x".to_string(), "a::y".to_string()], vec!["b".to_string(), "c".to_string()]]);
    assert_eq!(top, vec![vec!["b".to_string(), "c".to_string()]]);
}

#[test]
fn the_library_has_no_module_cycle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let (modules, edges) = module_edges(&src);
    assert!(modules.len() > 30 && edges.len() > 60, "the parser found {} modules and {} edges", modules.len(), edges.len());
    // Edges the source is known to have, one of each kind of path.
    for (a, b) in [("nn::resnet", "nn::weights"), ("nn::head", "gpu::conv"), ("localizer", "relpose"), ("data::map_file", "hash")] {
        assert!(edges.contains(&(a.to_string(), b.to_string())), "the parser missed {a} -> {b}");
    }
    let (files, top) = all_cycles(&src);
    let describe = |c: &Vec<String>| {
        let inside: Vec<String> = edges.iter().filter(|(a, b)| c.contains(a) && c.contains(b)).map(|(a, b)| format!("{a} -> {b}")).collect();
        format!("{{{}}}: {}", c.join(", "), inside.join("; "))
    };
    assert!(files.is_empty(), "module cycles: {}", files.iter().map(describe).collect::<Vec<_>>().join(" | "));
    assert!(top.is_empty(), "top-level module cycles: {top:?}");
}
