//! The house keeps its shape (docs/architecture.md): no two files of a crate import each other,
//! directly or around a loop. Checked here from the `crate::` and `super::` paths of every
//! source file (unit tests excluded, since a test may reach across stages to set one up), so a
//! change that closes a loop fails the suite and names the loop.
//!
//! A file is a node by its top-level module (`record/alarm.rs` and `record/mod.rs` are both
//! `record`): a folder is one room, and its files may lean on each other. Inside a folder the
//! same check runs on its files, one level down.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir`, with its module path relative to it (`a/b.rs` -> `[a, b]`,
/// `a/mod.rs` -> `[a]`, `lib.rs` -> `[]`).
fn sources(dir: &Path) -> Vec<(Vec<String>, PathBuf)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let mut entries: Vec<_> = fs::read_dir(&d)
            .unwrap_or_else(|e| panic!("{}: {e}", d.display()))
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p.strip_prefix(dir).unwrap();
                let mut path: Vec<String> = rel
                    .with_extension("")
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy().into_owned())
                    .collect();
                if matches!(
                    path.last().map(String::as_str),
                    Some("mod" | "lib" | "main")
                ) {
                    path.pop();
                }
                out.push((path, p));
            }
        }
    }
    out
}

/// The code of a file without its comments and its unit tests.
fn code(text: &str) -> String {
    let mut out = String::new();
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("#[cfg(test)]") {
            break;
        }
        if t.starts_with("//") {
            continue;
        }
        let line = match line.find(" //") {
            Some(i) => &line[..i],
            None => line,
        };
        out.push_str(line);
        out.push('\n');
    }
    out
}

fn ident_at(s: &str) -> Option<&str> {
    let end = s
        .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .unwrap_or(s.len());
    (end > 0).then(|| &s[..end])
}

/// The first path segment of each item of a `{a, b::c, self}` group starting at `s` (after
/// the brace), nested groups skipped.
fn group_heads(s: &str) -> Vec<&str> {
    let mut heads = Vec::new();
    let mut depth = 0;
    let mut at_item = true;
    for (i, c) in s.char_indices() {
        match c {
            '{' => depth += 1,
            '}' if depth == 0 => break,
            '}' => depth -= 1,
            ',' if depth == 0 => at_item = true,
            c if c.is_whitespace() => {}
            _ if at_item && depth == 0 => {
                at_item = false;
                if let Some(id) = ident_at(&s[i..]) {
                    heads.push(id);
                }
            }
            _ => {}
        }
    }
    heads
}

/// The modules (as absolute paths from the crate root) that `code`, in the module `here`,
/// names through `crate::` or `super::`.
fn references(code: &str, here: &[String], is_mod_file: bool) -> Vec<Vec<String>> {
    let mut refs = Vec::new();
    for (prefix, base) in [("crate::", 0usize), ("super::", 1)] {
        let mut rest = code;
        while let Some(i) = rest.find(prefix) {
            let before = rest[..i].chars().last();
            rest = &rest[i + prefix.len()..];
            if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            // `super::` from `a/b.rs` is `a`; from `a/mod.rs` it is the crate root.
            let mut root: Vec<String> = if base == 0 {
                Vec::new()
            } else {
                let mut r = here.to_vec();
                r.pop();
                if is_mod_file {
                    r.pop();
                }
                r
            };
            if base == 1 && is_mod_file && here.is_empty() {
                continue;
            }
            let mut segs = rest;
            // `super::super::x`
            while let Some(s) = segs.strip_prefix("super::") {
                root.pop();
                segs = s;
            }
            let heads: Vec<&str> = if let Some(g) = segs.strip_prefix('{') {
                group_heads(g)
            } else {
                ident_at(segs).into_iter().collect()
            };
            for h in heads {
                let mut p = root.clone();
                p.push(h.to_string());
                refs.push(p);
            }
        }
    }
    refs
}

/// Loops (strongly connected components of two or more) of a directed graph.
fn loops(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct T<'a> {
        g: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a str) {
        let n = t.index.len();
        t.index.insert(v, n);
        t.low.insert(v, n);
        t.stack.push(v);
        t.on.insert(v);
        for w in t.g.get(v).into_iter().flatten() {
            let w = w.as_str();
            if !t.index.contains_key(w) {
                visit(t, w);
                let lw = t.low[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut scc = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                scc.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if scc.len() > 1 {
                scc.sort();
                t.out.push(scc);
            }
        }
    }
    let mut t = T {
        g: graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in graph.keys() {
        if !t.index.contains_key(v.as_str()) {
            visit(&mut t, v);
        }
    }
    t.out
}

/// The import graph among the modules directly inside `scope` (a module path) of the crate
/// whose sources are at `src`: one node per child module of `scope`, an edge for each
/// reference from a file in one child to another child.
fn graph(src: &Path, scope: &[String]) -> BTreeMap<String, BTreeSet<String>> {
    let files = sources(src);
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let children: BTreeSet<String> = files
        .iter()
        .filter(|(p, _)| p.len() > scope.len() && p.starts_with(scope))
        .map(|(p, _)| p[scope.len()].clone())
        .collect();
    for c in &children {
        g.entry(c.clone()).or_default();
    }
    for (path, file) in &files {
        if !(path.len() > scope.len() && path.starts_with(scope)) {
            continue;
        }
        let from = &path[scope.len()];
        let is_mod = file
            .file_name()
            .is_some_and(|n| n == "mod.rs" || n == "lib.rs");
        let text = fs::read_to_string(file).unwrap();
        for r in references(&code(&text), path, is_mod) {
            if r.len() > scope.len() && r.starts_with(scope) {
                let to = &r[scope.len()];
                if to != from && children.contains(to) {
                    g.get_mut(from).unwrap().insert(to.clone());
                }
            }
        }
    }
    g
}

/// Every folder module of the crate (the crate root included), so each level is checked.
fn scopes(src: &Path) -> Vec<Vec<String>> {
    let mut s: BTreeSet<Vec<String>> = BTreeSet::new();
    s.insert(Vec::new());
    for (p, f) in sources(src) {
        if f.file_name().is_some_and(|n| n == "mod.rs") {
            s.insert(p);
        }
    }
    s.into_iter().collect()
}

fn check(crate_src: &str) -> Vec<String> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join(crate_src);
    let mut found = Vec::new();
    for scope in scopes(&src) {
        for l in loops(&graph(&src, &scope)) {
            let at = if scope.is_empty() {
                crate_src.to_string()
            } else {
                format!("{crate_src}/{}", scope.join("/"))
            };
            found.push(format!("{at}: {}", l.join(" <-> ")));
        }
    }
    found
}

#[test]
fn no_import_loop_in_the_daemon() {
    let loops = check("crates/daemon/src");
    assert!(loops.is_empty(), "files that import each other: {loops:#?}");
}

/// The checker itself finds a loop where there is one, and only there.
#[test]
fn the_checker_sees_a_loop() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path();
    fs::write(
        src.join("lib.rs"),
        "pub mod a;\npub mod b;\npub mod c;\npub mod d;\n",
    )
    .unwrap();
    fs::write(
        src.join("a.rs"),
        "use super::b::X;\n// crate::d is only a comment\n",
    )
    .unwrap();
    fs::write(src.join("b.rs"), "use crate::{c::Y, a as _};\n").unwrap();
    fs::write(src.join("c.rs"), "pub struct Y;\n").unwrap();
    fs::write(
        src.join("d.rs"),
        "pub struct Z;\n#[cfg(test)]\nmod tests { use crate::a; }\n",
    )
    .unwrap();
    let g = graph(src, &[]);
    assert_eq!(g["a"], BTreeSet::from(["b".to_string()]));
    assert_eq!(g["b"], BTreeSet::from(["a".to_string(), "c".to_string()]));
    assert!(g["d"].is_empty(), "unit tests and comments are not imports");
    assert_eq!(loops(&g), vec![vec!["a".to_string(), "b".to_string()]]);
    // A folder is one room from outside, and checked inside on its own.
    fs::create_dir(src.join("e")).unwrap();
    fs::write(
        src.join("e/mod.rs"),
        "pub mod f;\npub mod g;\nuse crate::c::Y;\n",
    )
    .unwrap();
    fs::write(
        src.join("e/f.rs"),
        "use super::g::W;\nuse super::super::c::Y;\n",
    )
    .unwrap();
    fs::write(src.join("e/g.rs"), "pub struct W;\nuse super::f as _;\n").unwrap();
    let g = graph(src, &[]);
    assert_eq!(g["e"], BTreeSet::from(["c".to_string()]));
    let inner = graph(src, &["e".to_string()]);
    assert_eq!(loops(&inner), vec![vec!["f".to_string(), "g".to_string()]]);
}

/// The daemon's stages in the direction data flows; each may use the ones before it and the
/// shared rooms, never one after it. A new top-level module must be placed here.
const STAGES: [&str; 5] = ["ingest", "engine", "outlet", "control", "http"];
const SHARED: [&str; 6] = ["config", "metrics", "ratelog", "record", "systemd", "view"];

#[test]
fn the_daemon_flows_one_way() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/daemon/src");
    let g = graph(&src, &[]);
    let rank = |m: &str| -> Option<usize> {
        if SHARED.contains(&m) {
            Some(0)
        } else {
            STAGES.iter().position(|s| *s == m).map(|i| i + 1)
        }
    };
    let mut wrong = Vec::new();
    for (from, tos) in &g {
        let Some(rf) = rank(from) else {
            wrong.push(format!(
                "{from}: neither a stage nor shared; place it in STAGES or SHARED"
            ));
            continue;
        };
        for to in tos {
            match rank(to) {
                Some(rt) if rf == 0 && rt > 0 => {
                    wrong.push(format!("{from} (shared) imports the stage {to}"))
                }
                Some(rt) if rt > rf => wrong.push(format!("{from} imports {to}, a later stage")),
                Some(_) => {}
                None => wrong.push(format!("{to}: neither a stage nor shared")),
            }
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

#[test]
fn no_import_loop_in_the_other_crates() {
    let mut found = Vec::new();
    for c in [
        "crates/core/src",
        "crates/offline/src",
        "crates/publisher/src",
        "src",
    ] {
        found.extend(check(c));
    }
    assert!(found.is_empty(), "files that import each other: {found:#?}");
}

/// Files whose code (unit tests aside) is over [`MAX_LINES`], each one concept that reads
/// better whole; the file itself says why.
const LONG_FILES: [&str; 2] = ["crates/daemon/src/metrics.rs", "src/cli/demo.rs"];
const MAX_LINES: usize = 700;

#[test]
fn no_file_is_longer_than_its_concept() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut long = Vec::new();
    for dir in [
        "crates/core/src",
        "crates/offline/src",
        "crates/daemon/src",
        "crates/publisher/src",
        "src",
    ] {
        for (_, file) in sources(&root.join(dir)) {
            let text = fs::read_to_string(&file).unwrap();
            let lines = text
                .lines()
                .take_while(|l| !l.trim_start().starts_with("#[cfg(test)]"))
                .count();
            let rel = file
                .strip_prefix(root)
                .unwrap()
                .to_string_lossy()
                .into_owned();
            let excepted = LONG_FILES.contains(&rel.as_str());
            if lines > MAX_LINES && !excepted {
                long.push(format!("{rel}: {lines} lines of code"));
            }
            if excepted {
                assert!(
                    text.contains("over 700 lines on purpose"),
                    "{rel} is excepted but does not say why"
                );
            }
        }
    }
    assert!(
        long.is_empty(),
        "split these, or say why and list them: {long:#?}"
    );
}
