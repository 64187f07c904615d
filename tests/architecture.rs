//! The layering stays true: every `crate::…` path in every module of daemon/src (in `use`
//! lines and inline alike; comments, strings and `#[cfg(test)]` modules aside) must be an
//! arrow that the layer table in docs/architecture.md allows; the modules' graph and, inside
//! each folder, the graph of its files must have no cycle; and every module must be in the
//! table (a new one has to be given its place).

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The layer table: module → modules it may use.
fn layer_table() -> BTreeMap<String, BTreeSet<String>> {
    let doc =
        fs::read_to_string(repo().join("docs/architecture.md")).expect("docs/architecture.md");
    let section = doc
        .split("\n## ")
        .find(|s| s.starts_with("Layers"))
        .expect("a \"## Layers\" section in docs/architecture.md");
    let names = |cell: &str| -> BTreeSet<String> {
        cell.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .collect()
    };
    let mut table = BTreeMap::new();
    for line in section.lines().filter(|l| l.starts_with("| `")) {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        // | `module` | owns | may use |
        let module = names(cells[1]).into_iter().next().expect("a module name");
        table.insert(module, names(cells[3]));
    }
    assert!(table.len() > 10, "the layer table was not found: {table:?}");
    table
}

/// The source with comments, string and char literals, and `#[cfg(test)]` modules removed.
fn code_of(source: &str) -> String {
    let bytes = source.as_bytes();
    let mut out = String::with_capacity(source.len());
    let mut i = 0;
    while i < bytes.len() {
        let rest = &source[i..];
        if rest.starts_with("//") {
            i += rest.find('\n').unwrap_or(rest.len());
        } else if rest.starts_with("/*") {
            i += rest.find("*/").map_or(rest.len(), |e| e + 2);
        } else if rest.starts_with("'\"'") {
            i += 3;
        } else if let Some(raw) = rest.strip_prefix("r#\"") {
            i += raw.find("\"#").map_or(rest.len(), |e| e + 5);
        } else if rest.starts_with('"') {
            let mut j = 1;
            while j < rest.len() {
                match rest.as_bytes()[j] {
                    b'\\' => j += 2,
                    b'"' => break,
                    _ => j += 1,
                }
            }
            i += (j + 1).min(rest.len());
        } else if rest.starts_with("#[cfg(test)]") {
            // Skip the attribute and the item it guards (a module or a function body).
            let open = rest.find('{');
            let semi = rest.find(';');
            match (open, semi) {
                (Some(o), Some(s)) if s < o => i += s + 1,
                (Some(o), _) => {
                    let mut depth = 0;
                    let mut j = o;
                    for (k, c) in rest[o..].char_indices() {
                        match c {
                            '{' => depth += 1,
                            '}' => {
                                depth -= 1;
                                if depth == 0 {
                                    j = o + k + 1;
                                    break;
                                }
                            }
                            _ => {}
                        }
                    }
                    i += j;
                }
                _ => i = bytes.len(),
            }
        } else {
            let c = rest.chars().next().unwrap();
            out.push(c);
            i += c.len_utf8();
        }
    }
    out
}

/// Every `.rs` file under `dir`.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in fs::read_dir(dir).expect("read dir") {
        let path = entry.expect("dir entry").path();
        if path.is_dir() {
            files.extend(rust_files(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            files.push(path);
        }
    }
    files.sort();
    files
}

/// The names that follow `prefix` (`crate::`, `super::`) in `code`.
fn paths_after<'a>(code: &'a str, prefix: &'a str) -> impl Iterator<Item = &'a str> + 'a {
    code.match_indices(prefix).filter_map(move |(at, _)| {
        let before = code[..at].chars().next_back();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            return None;
        }
        let rest = &code[at + prefix.len()..];
        let end = rest
            .find(|c: char| !(c.is_alphanumeric() || c == '_'))
            .unwrap_or(rest.len());
        Some(&rest[..end]).filter(|name| !name.is_empty())
    })
}

/// A cycle in `graph`, if there is one.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(node.to_string(), 1);
        stack.push(node.to_string());
        for next in graph.get(node).into_iter().flatten() {
            match state.get(next.as_str()) {
                Some(1) => {
                    let start = stack.iter().position(|n| n == next).unwrap();
                    let mut cycle = stack[start..].to_vec();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                Some(_) => {}
                None => {
                    if let Some(cycle) = visit(next, graph, state, stack) {
                        return Some(cycle);
                    }
                }
            }
        }
        stack.pop();
        state.insert(node.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for node in graph.keys() {
        if !state.contains_key(node.as_str()) {
            if let Some(cycle) = visit(node, graph, &mut state, &mut Vec::new()) {
                return Some(cycle);
            }
        }
    }
    None
}

#[test]
fn every_import_is_an_arrow_the_layer_table_allows_and_nothing_is_circular() {
    let table = layer_table();
    let src = repo().join("daemon/src");
    let mut modules: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut files_in: BTreeMap<String, BTreeMap<String, BTreeSet<String>>> = BTreeMap::new();
    let mut refused = Vec::new();
    for file in rust_files(&src) {
        let relative = file.strip_prefix(&src).unwrap().with_extension("");
        let parts: Vec<String> = relative
            .iter()
            .map(|p| p.to_string_lossy().into_owned())
            .collect();
        // The binaries and the crate root wire everything.
        if parts[0] == "bin" || parts == ["lib"] || parts == ["main"] {
            continue;
        }
        let module = parts[0].clone();
        let code = code_of(&fs::read_to_string(&file).unwrap());
        let arrows = modules.entry(module.clone()).or_default();
        for target in paths_after(&code, "crate::") {
            if target != module {
                arrows.insert(target.to_string());
                let allowed = table.get(&module).is_some_and(|may| may.contains(target));
                if !allowed {
                    refused.push(format!("{} -> {target}", relative.display()));
                }
            }
        }
        // Files of one folder (its mod.rs is the folder's face: it declares and re-exports
        // the files, which may use the types it defines, so it is left out).
        if parts.len() >= 2 && parts.last().unwrap() != "mod" {
            let folder = parts[..parts.len() - 1].join("/");
            let name = parts.last().unwrap().clone();
            let here = src.join(&folder);
            let sibling = |t: &str| {
                t != name && (here.join(format!("{t}.rs")).exists() || here.join(t).is_dir())
            };
            let own = format!("crate::{}::", folder.replace('/', "::"));
            let graph = files_in.entry(folder).or_default();
            let uses = graph.entry(name.clone()).or_default();
            for target in paths_after(&code, "super::").chain(paths_after(&code, &own)) {
                if sibling(target) {
                    uses.insert(target.to_string());
                }
            }
        }
    }
    refused.sort();
    refused.dedup();
    assert!(
        refused.is_empty(),
        "imports the layer table in docs/architecture.md does not allow:\n  {}",
        refused.join("\n  ")
    );
    let unplaced: Vec<&String> = modules.keys().filter(|m| !table.contains_key(*m)).collect();
    assert!(
        unplaced.is_empty(),
        "modules missing from the layer table: {unplaced:?}"
    );
    if let Some(cycle) = find_cycle(&modules) {
        panic!(
            "the modules import each other in a circle: {}",
            cycle.join(" -> ")
        );
    }
    for (folder, graph) in &files_in {
        if let Some(cycle) = find_cycle(graph) {
            panic!(
                "files of {folder} import each other in a circle: {}",
                cycle.join(" -> ")
            );
        }
    }
}

#[test]
fn the_checker_sees_through_comments_strings_and_tests() {
    let code = code_of(
        "use crate::a::X; // crate::b\nlet s = \"crate::c\";\n/* crate::d */ crate::e::f();\n#[cfg(test)]\nmod tests { use crate::g; }\n",
    );
    let found: Vec<&str> = paths_after(&code, "crate::").collect();
    assert_eq!(found, ["a", "e"]);
    let graph: BTreeMap<String, BTreeSet<String>> = [
        ("a".to_string(), BTreeSet::from(["b".to_string()])),
        ("b".to_string(), BTreeSet::from(["a".to_string()])),
    ]
    .into();
    assert_eq!(find_cycle(&graph).unwrap(), ["a", "b", "a"]);
}
