//! The layer map holds: no import circle between the library's files, and the DEM core
//! imports nothing from the layers around it. Reads `src/` as text (every `use crate::`,
//! `use super::` and inline `crate::` path outside test modules), resolves each path to
//! the file that defines it (through `pub use` re-exports of a `mod.rs`) and looks for
//! strongly connected files. docs/architecture.md says how to read a failure.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Source files of the library (not the binary), by module path (`crate::tier::dem`).
fn library_files() -> BTreeMap<Vec<String>, PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    walk(&src, &mut files);
    let mut map = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(&src).unwrap().with_extension("");
        let mut m: Vec<String> = vec!["crate".into()];
        m.extend(rel.iter().map(|s| s.to_string_lossy().into_owned()));
        if m[1] == "bin" {
            continue;
        }
        if m.last().is_some_and(|s| s == "mod" || s == "lib") {
            m.pop();
        }
        map.insert(m, f);
    }
    map
}

/// The file's text without its `#[cfg(test)]` modules and comments.
fn code(text: &str) -> String {
    let mut out = String::new();
    let mut skip_depth: Option<i32> = None;
    let mut depth = 0i32;
    let mut pending_test = false;
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("//") {
            continue;
        }
        if t.starts_with("#[cfg(test)]") {
            pending_test = true;
            continue;
        }
        let opens = line.matches('{').count() as i32;
        let closes = line.matches('}').count() as i32;
        if pending_test {
            pending_test = false;
            if opens > 0 {
                skip_depth = Some(depth);
            } else {
                continue;
            }
        }
        depth += opens - closes;
        if let Some(d) = skip_depth {
            if depth <= d {
                skip_depth = None;
            }
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// Expands a use tree (`a::{b, c::{d, e}}`) into its paths.
fn expand(tree: &str) -> Vec<Vec<String>> {
    // Drop the aliases (`x as y`) while the words are still apart, then the spaces.
    let words: Vec<&str> = tree.split_whitespace().collect();
    let mut tree = String::new();
    let mut i = 0;
    while i < words.len() {
        if words[i] == "as" && i + 1 < words.len() {
            // Keep what follows the alias's name: `,` or `}`.
            let rest = words[i + 1].trim_start_matches(|c: char| c.is_alphanumeric() || c == '_');
            tree.push_str(rest);
            i += 2;
        } else {
            tree.push_str(words[i]);
            i += 1;
        }
    }
    fn go(prefix: &[String], s: &str, out: &mut Vec<Vec<String>>) {
        if let Some(open) = s.find('{') {
            let head: Vec<String> = s[..open]
                .split("::")
                .filter(|x| !x.is_empty())
                .map(String::from)
                .collect();
            let inner = &s[open + 1..s.rfind('}').unwrap()];
            let mut p = prefix.to_vec();
            p.extend(head);
            let (mut level, mut start) = (0, 0);
            for (i, c) in inner.char_indices() {
                match c {
                    '{' => level += 1,
                    '}' => level -= 1,
                    ',' if level == 0 => {
                        go(&p, &inner[start..i], out);
                        start = i + 1;
                    }
                    _ => {}
                }
            }
            go(&p, &inner[start..], out);
        } else if !s.is_empty() {
            let mut p = prefix.to_vec();
            p.extend(
                s.split("::")
                    .filter(|x| !x.is_empty() && *x != "self" && *x != "*")
                    .map(String::from),
            );
            out.push(p);
        }
    }
    let mut out = Vec::new();
    go(&[], &tree, &mut out);
    out
}

/// Every crate-internal path a file names, absolute.
fn paths_in(module: &[String], text: &str) -> Vec<Vec<String>> {
    let code = code(text);
    let mut out = Vec::new();
    let absolute = |p: Vec<String>| -> Option<Vec<String>> {
        match p.first().map(String::as_str) {
            Some("crate") => Some(p),
            Some("super") => {
                let mut base = module.to_vec();
                let mut rest = p.as_slice();
                while rest.first().is_some_and(|s| s == "super") {
                    base.pop();
                    rest = &rest[1..];
                }
                base.extend(rest.iter().cloned());
                Some(base)
            }
            _ => None,
        }
    };
    // `use` statements (possibly over several lines).
    let mut rest = code.as_str();
    while let Some(i) = rest.find("use ") {
        let before = rest[..i].chars().last();
        let after = &rest[i + 4..];
        rest = after;
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let Some(end) = after.find(';') else { break };
        let tree = &after[..end];
        if !(tree.starts_with("crate::") || tree.starts_with("super::")) {
            continue;
        }
        out.extend(expand(tree).into_iter().filter_map(absolute));
    }
    // Inline paths: crate::a::b::C.
    let bytes = code.as_bytes();
    let mut k = 0;
    while let Some(i) = code[k..].find("crate::") {
        let s = k + i;
        k = s + 7;
        if s > 0 && (bytes[s - 1].is_ascii_alphanumeric() || bytes[s - 1] == b'_') {
            continue;
        }
        let end = code[s..]
            .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
            .map_or(code.len(), |e| s + e);
        if code[end..].starts_with('{') {
            continue; // a grouped `use`, read above
        }
        let p: Vec<String> = code[s..end]
            .split("::")
            .filter(|x| !x.is_empty())
            .map(String::from)
            .collect();
        out.push(p);
    }
    out
}

/// The file that defines `path`: the deepest module file on it, followed through a
/// `pub use` of that file when the next segment is re-exported there.
fn resolve(
    path: &[String],
    files: &BTreeMap<Vec<String>, PathBuf>,
    texts: &BTreeMap<Vec<String>, String>,
) -> Option<Vec<String>> {
    let mut n = path.len();
    while n > 0 && !files.contains_key(&path[..n]) {
        n -= 1;
    }
    if n == 0 {
        return None;
    }
    let module = path[..n].to_vec();
    if let Some(item) = path.get(n) {
        // A re-export `pub use x::{.., item, ..}` in this module file.
        for tree in pub_use_trees(&texts[&module]) {
            for p in expand(&tree) {
                let abs = match p.first().map(String::as_str) {
                    Some("crate" | "super") => match paths_in(&module, &format!("use {tree};"))
                        .into_iter()
                        .find(|a| a.last() == p.last())
                    {
                        Some(a) => a,
                        None => continue,
                    },
                    _ => module.iter().cloned().chain(p.iter().cloned()).collect(),
                };
                if abs.last() == Some(item) && abs.len() > 1 && abs[..abs.len() - 1] != module[..] {
                    let target = abs[..abs.len() - 1].to_vec();
                    return resolve(&abs, files, texts).or(Some(target));
                }
            }
        }
    }
    Some(module)
}

/// The trees of a file's `pub use` statements (`x::{a, b}` of `pub use x::{a, b};`).
fn pub_use_trees(text: &str) -> Vec<String> {
    let code = code(text);
    let mut out = Vec::new();
    let mut rest = code.as_str();
    while let Some(i) = rest.find("pub use ") {
        let after = &rest[i + 8..];
        let Some(end) = after.find(';') else { break };
        out.push(after[..end].to_string());
        rest = &after[end..];
    }
    out
}

/// Edges file -> file it imports from.
fn graph() -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let files = library_files();
    let texts: BTreeMap<_, _> = files
        .iter()
        .map(|(m, p)| (m.clone(), std::fs::read_to_string(p).unwrap()))
        .collect();
    let mut g: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (m, text) in &texts {
        let e = g.entry(m.clone()).or_default();
        for p in paths_in(m, text) {
            if let Some(t) = resolve(&p, &files, &texts)
                && &t != m
            {
                e.insert(t);
            }
        }
    }
    g
}

fn name(m: &[String]) -> String {
    m.join("::")
}

/// Strongly connected components with more than one file (Tarjan).
fn circles(g: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>) -> Vec<Vec<String>> {
    struct T<'a> {
        g: &'a BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        index: BTreeMap<&'a Vec<String>, usize>,
        low: BTreeMap<&'a Vec<String>, usize>,
        stack: Vec<&'a Vec<String>>,
        on: BTreeSet<&'a Vec<String>>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a Vec<String>) {
        let i = t.index.len();
        t.index.insert(v, i);
        t.low.insert(v, i);
        t.stack.push(v);
        t.on.insert(v);
        if let Some(ws) = t.g.get(v) {
            for w in ws {
                let Some((w, _)) = t.g.get_key_value(w) else {
                    continue;
                };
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
        }
        if t.low[v] == t.index[v] {
            let mut scc = Vec::new();
            loop {
                let w = t.stack.pop().unwrap();
                t.on.remove(w);
                scc.push(name(w));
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
        g,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in g.keys() {
        if !t.index.contains_key(v) {
            visit(&mut t, v);
        }
    }
    t.out
}

#[test]
fn no_import_circle_between_files() {
    let g = graph();
    assert!(g.len() > 50, "found only {} library files", g.len());
    // Edges the layout is known to have, so an empty graph cannot pass.
    let m = |s: &str| s.split("::").map(String::from).collect::<Vec<_>>();
    for (a, b) in [
        ("crate::tier::dem", "crate::dem::world"),
        ("crate::dem::step::force", "crate::par::team"),
        ("crate::run", "crate::tier::select"),
    ] {
        assert!(
            g[&m(a)].contains(&m(b)),
            "{a} -> {b} not seen: {:?}",
            g[&m(a)]
        );
    }
    let c = circles(&g);
    let show: Vec<String> = c
        .iter()
        .map(|scc| {
            let set: BTreeSet<&String> = scc.iter().collect();
            let edges: Vec<String> = scc
                .iter()
                .flat_map(|a| {
                    let key: Vec<String> = a.split("::").map(String::from).collect();
                    g[&key]
                        .iter()
                        .filter(|b| set.contains(&name(b)))
                        .map(move |b| format!("{a} -> {}", name(b)))
                })
                .collect();
            edges.join("\n  ")
        })
        .collect();
    assert!(c.is_empty(), "import circles:\n  {}", show.join("\n\n  "));
}

/// The DEM core knows nothing of scenes, files, ROS or the CLI: `dem/` imports only
/// from itself, `par/` and `units`-free math.
#[test]
fn the_dem_core_imports_only_dem_and_par() {
    let g = graph();
    let mut bad = Vec::new();
    for (m, to) in &g {
        if m.get(1).is_some_and(|s| s == "dem") {
            for t in to {
                if !matches!(t.get(1).map(String::as_str), Some("dem" | "par")) {
                    bad.push(format!("{} -> {}", name(m), name(t)));
                }
            }
        }
    }
    assert!(
        bad.is_empty(),
        "the DEM core imports outer layers:\n  {}",
        bad.join("\n  ")
    );
}

/// The test can see a circle: two files that import each other are found.
#[test]
fn a_circle_is_found() {
    let mut g: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    let a = vec!["crate".to_string(), "a".to_string()];
    let b = vec!["crate".to_string(), "b".to_string()];
    let c = vec!["crate".to_string(), "c".to_string()];
    g.entry(a.clone()).or_default().insert(b.clone());
    g.entry(b.clone()).or_default().insert(a.clone());
    g.entry(c.clone()).or_default().insert(a.clone());
    assert_eq!(
        circles(&g),
        vec![vec!["crate::a".to_string(), "crate::b".to_string()]]
    );
    // And the path resolver follows a re-export and `super::`.
    let p = paths_in(
        &["crate".into(), "dem".into(), "step".into(), "force".into()],
        "use super::super::world::World;\nuse crate::dem::{Dim, grains::Grains};\n\
         use crate::dem::base::{Drive as D, Aside};\n",
    );
    assert_eq!(
        p,
        vec![
            vec!["crate", "dem", "world", "World"],
            vec!["crate", "dem", "Dim"],
            vec!["crate", "dem", "grains", "Grains"],
            vec!["crate", "dem", "base", "Drive"],
            vec!["crate", "dem", "base", "Aside"],
        ]
        .into_iter()
        .map(|v| v.into_iter().map(String::from).collect::<Vec<_>>())
        .collect::<Vec<_>>()
    );
}
