//! The server's layering, checked: every module of server/src belongs to
//! one layer of [`LAYERS`], and no import runs upward, sideways between
//! modules side by side, or round in a circle.
//!
//! Imports are read with `syn` from every file: `use` trees (groups
//! included), paths written inline (`crate::x::y()` in code and in macro
//! calls), and `super::` paths that climb out of their module. lib.rs, the
//! crate root that wires everything, stands above every layer.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use proc_macro2::{Spacing, TokenStream, TokenTree};
use syn::visit::Visit;

/// One layer: a level (0 at the bottom) and its modules. Rows of the same
/// level are side by side: neither imports the other.
struct Layer {
    level: u8,
    name: &'static str,
    modules: &'static [&'static str],
}

/// The server's layers, from the bottom up.
const LAYERS: &[Layer] = &[
    Layer {
        level: 0,
        name: "vocabulary",
        modules: &["tasks", "record", "checkpoint", "store", "replay", "metrics", "interventions", "tensorboard", "export", "figures"],
    },
    Layer { level: 1, name: "algorithms", modules: &["optim", "algo"] },
    Layer { level: 2, name: "hub", modules: &["hub"] },
    Layer { level: 2, name: "training", modules: &["training"] },
    Layer { level: 3, name: "jobs", modules: &["jobs"] },
    // "lib": the items of the crate root itself (lib.rs: ServerTls and the
    // options it is served with), which the faces may name.
    Layer { level: 4, name: "services", modules: &["services", "pilot", "console", "auth", "listener", "lib"] },
];

/// Imports across side-by-side rows that are allowed, each with its reason:
/// (file, module imported). None: the training loop meets the hub only in
/// the jobs layer (jobs/hub_rollouts.rs).
const SIDEWAYS: &[(&str, &str)] = &[];

/// One import of a module of the crate by a file.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Import {
    file: String,
    module: String,
    /// The path as written, for the message.
    path: String,
}

/// Collects the crate modules a file's code names.
struct Collector<'a> {
    file: &'a str,
    /// The module path of the code being visited: the file's, then the
    /// inline modules it is inside.
    module: Vec<String>,
    imports: Vec<Import>,
}

impl Collector<'_> {
    /// Records `segments` if they name another top-level module of the crate.
    fn path(&mut self, segments: &[String]) {
        let Some(first) = segments.first() else { return };
        // `self::` stays in its module; other first segments are extern
        // crates, locals or the module's own children.
        let target = match first.as_str() {
            "crate" => segments.get(1).cloned(),
            "super" => {
                let climbs = segments.iter().take_while(|s| *s == "super").count();
                match self.module.len().saturating_sub(climbs) {
                    0 => segments.get(climbs).cloned(),
                    _ => self.module.first().cloned(),
                }
            }
            _ => return,
        };
        let Some(target) = target else { return };
        if self.module.first() == Some(&target) || target == "*" {
            return;
        }
        let path = segments.join("::");
        self.imports.push(Import { file: self.file.to_string(), module: target, path });
    }

    fn use_tree(&mut self, prefix: &mut Vec<String>, tree: &syn::UseTree) {
        match tree {
            syn::UseTree::Path(p) => {
                prefix.push(p.ident.to_string());
                self.use_tree(prefix, &p.tree);
                prefix.pop();
            }
            syn::UseTree::Name(n) => self.leaf(prefix, n.ident.to_string()),
            syn::UseTree::Rename(r) => self.leaf(prefix, r.ident.to_string()),
            syn::UseTree::Glob(_) => self.leaf(prefix, "*".into()),
            syn::UseTree::Group(g) => g.items.iter().for_each(|t| self.use_tree(prefix, t)),
        }
    }

    fn leaf(&mut self, prefix: &[String], last: String) {
        let mut full = prefix.to_vec();
        full.push(last);
        self.path(&full);
    }

    /// Paths inside a macro call's tokens (`format!("{}", crate::x::y())`).
    fn tokens(&mut self, tokens: TokenStream) {
        let mut flat = Vec::new();
        flatten(tokens, &mut flat);
        for start in 0..flat.len() {
            if !matches!(flat[start].as_str(), "crate" | "super" | "self") || (start > 0 && flat[start - 1] == "::") {
                continue;
            }
            let mut segments = vec![flat[start].clone()];
            let mut at = start + 1;
            while at + 1 < flat.len() && flat[at] == "::" && flat[at + 1] != "::" {
                segments.push(flat[at + 1].clone());
                at += 2;
            }
            self.path(&segments);
        }
    }
}

/// A token stream as words and `::`, groups opened.
fn flatten(tokens: TokenStream, out: &mut Vec<String>) {
    let mut colon = false;
    for token in tokens {
        match token {
            TokenTree::Group(g) => {
                out.push("(".into());
                flatten(g.stream(), out);
                out.push(")".into());
            }
            TokenTree::Punct(p) if p.as_char() == ':' && p.spacing() == Spacing::Joint => {
                colon = true;
                continue;
            }
            TokenTree::Punct(p) if p.as_char() == ':' && colon => out.push("::".into()),
            TokenTree::Ident(i) => out.push(i.to_string()),
            other => out.push(other.to_string()),
        }
        colon = false;
    }
}

impl<'ast> Visit<'ast> for Collector<'_> {
    fn visit_item_use(&mut self, item: &'ast syn::ItemUse) {
        self.use_tree(&mut Vec::new(), &item.tree);
    }

    fn visit_item_mod(&mut self, item: &'ast syn::ItemMod) {
        self.module.push(item.ident.to_string());
        syn::visit::visit_item_mod(self, item);
        self.module.pop();
    }

    fn visit_path(&mut self, path: &'ast syn::Path) {
        let segments: Vec<String> = path.segments.iter().map(|s| s.ident.to_string()).collect();
        self.path(&segments);
        syn::visit::visit_path(self, path);
    }

    fn visit_macro(&mut self, mac: &'ast syn::Macro) {
        self.visit_path(&mac.path);
        self.tokens(mac.tokens.clone());
    }
}

/// The module path of a file under src/ (`hub/actors.rs` is hub::actors);
/// None for the crate root and the binary.
fn module_of(file: &str) -> Option<Vec<String>> {
    if file == "lib.rs" || file == "main.rs" {
        return None;
    }
    let stem = file.strip_suffix(".rs")?;
    let mut parts: Vec<String> = stem.split('/').map(String::from).collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    Some(parts)
}

/// The imports of one file's source.
fn imports_of(file: &str, source: &str) -> Result<Vec<Import>, String> {
    let Some(module) = module_of(file) else { return Ok(vec![]) };
    let parsed = syn::parse_file(source).map_err(|e| format!("{file}: cannot parse: {e}"))?;
    let mut collector = Collector { file, module, imports: vec![] };
    collector.visit_file(&parsed);
    collector.imports.sort();
    collector.imports.dedup();
    Ok(collector.imports)
}

fn layer_of(module: &str) -> Option<&'static Layer> {
    LAYERS.iter().find(|l| l.modules.contains(&module))
}

/// Every way `files` (path under src/, source) break the layering.
fn violations(files: &[(String, String)]) -> Vec<String> {
    let file_modules: BTreeSet<String> = files.iter().filter_map(|(f, _)| module_of(f)?.first().cloned()).collect();
    // A name under `crate::` that is neither a module of the table nor one
    // of a file is an item of the crate root.
    let module_or_root = |name: String| {
        if layer_of(&name).is_some() || file_modules.contains(&name) { name } else { "lib".to_string() }
    };
    let mut found = Vec::new();
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (file, source) in files {
        let imports = match imports_of(file, source) {
            Ok(imports) => imports,
            Err(e) => {
                found.push(e);
                continue;
            }
        };
        let Some(own) = module_of(file).and_then(|m| m.first().cloned()) else { continue };
        let Some(from) = layer_of(&own) else {
            found.push(format!("{file}: module `{own}` is in no layer of LAYERS (tests/layering.rs)"));
            continue;
        };
        for mut import in imports {
            import.module = module_or_root(import.module);
            let Some(to) = layer_of(&import.module) else {
                found.push(format!("{file}: imports `{}`, whose module `{}` is in no layer", import.path, import.module));
                continue;
            };
            let sideways = to.level == from.level && to.name != from.name;
            if to.level > from.level {
                found.push(format!(
                    "{file}: imports `{}` upward, from layer {} ({}) to layer {} ({})",
                    import.path, from.level, from.name, to.level, to.name
                ));
            } else if sideways && !SIDEWAYS.contains(&(file.as_str(), import.module.as_str())) {
                found.push(format!(
                    "{file}: imports `{}` sideways, from {} to {}, which stand side by side",
                    import.path, from.name, to.name
                ));
            }
            graph.entry(own.clone()).or_default().insert(import.module.clone());
        }
    }
    found.extend(cycles(&graph));
    found
}

/// The circles among modules (each found once, from its smallest module).
fn cycles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    fn walk(graph: &BTreeMap<String, BTreeSet<String>>, path: &mut Vec<String>, found: &mut BTreeSet<Vec<String>>) {
        let last = path.last().expect("a start").clone();
        for next in graph.get(&last).into_iter().flatten() {
            if *next == path[0] {
                found.insert(path.clone());
            } else if next > &path[0] && !path.contains(next) {
                path.push(next.clone());
                walk(graph, path, found);
                path.pop();
            }
        }
    }
    let mut found = BTreeSet::new();
    for start in graph.keys() {
        walk(graph, &mut vec![start.clone()], &mut found);
    }
    found.into_iter().map(|c| format!("modules import each other in a circle: {} -> {}", c.join(" -> "), c[0])).collect()
}

fn read_sources(dir: &Path, root: &Path, out: &mut Vec<(String, String)>) {
    for entry in std::fs::read_dir(dir).expect("src/ is readable").flatten() {
        let path = entry.path();
        if path.is_dir() {
            read_sources(&path, root, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let name = path.strip_prefix(root).expect("under src/").to_string_lossy().replace('\\', "/");
            out.push((name, std::fs::read_to_string(&path).expect("a source file is readable")));
        }
    }
}

#[test]
fn no_import_in_the_server_runs_upward_sideways_or_in_a_circle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    read_sources(&src, &src, &mut files);
    assert!(files.len() > 40, "read only {} files of {}", files.len(), src.display());
    let found = violations(&files);
    assert!(found.is_empty(), "the server's layering is broken:\n{}", found.join("\n"));
}

fn synthetic(files: &[(&str, &str)]) -> Vec<String> {
    violations(&files.iter().map(|(f, s)| (f.to_string(), s.to_string())).collect::<Vec<_>>())
}

#[test]
fn the_check_finds_an_upward_import_in_every_form_it_can_take() {
    let upward = |file: &str, source: &str| {
        let found = synthetic(&[(file, source)]);
        assert_eq!(found.len(), 1, "{file}: {source}: {found:?}");
        assert!(found[0].starts_with(&format!("{file}: imports `")) && found[0].contains("upward"), "{found:?}");
        found[0].clone()
    };
    let plain = upward("tasks.rs", "use crate::jobs::JobManager;");
    assert!(plain.contains("`crate::jobs::JobManager` upward, from layer 0 (vocabulary) to layer 3 (jobs)"), "{plain}");
    upward("store.rs", "use crate::{record::JobRecord, hub::Hub};");
    upward("export.rs", "use super::jobs::Job;");
    upward("hub/queue.rs", "use super::super::jobs::Job;");
    upward("algo/ppo.rs", "fn f() -> crate::training::TrainError { todo!() }");
    upward("metrics.rs", "fn f() { println!(\"{}\", crate::hub::unix_ms()); }");
    upward("record.rs", "mod inner { use super::super::pilot::Sessions; }");
    upward("jobs.rs", "use crate::ServerOptions;");
    // Imports within a module, downward ones and the crate root's are fine.
    let fine = [
        ("hub/queue.rs", "use super::Hub; use super::workers::WorkerInfo; use crate::tasks::TaskShape;"),
        ("hub.rs", "mod tests { use super::*; }"),
        ("jobs.rs", "use crate::{hub::Hub, training::{self, JobContext}};"),
        ("lib.rs", "use jobs::JobManager; use services::JobApi;"),
        ("console/mod.rs", "use crate::ServerTls; use crate::services::JobApi;"),
    ];
    assert_eq!(synthetic(&fine), Vec::<String>::new());
}

#[test]
fn the_check_finds_sideways_imports_unknown_modules_and_circles() {
    let sideways = synthetic(&[("hub/queue.rs", "use crate::training::TrainError;")]);
    assert_eq!(sideways, ["hub/queue.rs: imports `crate::training::TrainError` sideways, from hub to training, which stand side by side"]);
    let rollouts = synthetic(&[("training/rollouts.rs", "use crate::hub::Hub;")]);
    assert_eq!(rollouts.len(), 1, "the training loop meets the hub only in the jobs layer: {rollouts:?}");
    let unknown = synthetic(&[("newthing.rs", "use crate::tasks::TaskShape;"), ("jobs.rs", "use crate::newthing::X;")]);
    assert_eq!(unknown.len(), 2, "{unknown:?}");
    assert!(unknown.iter().all(|u| u.contains("in no layer")), "{unknown:?}");
    let circle = synthetic(&[("record.rs", "use crate::store::Store;"), ("store.rs", "use crate::record::JobRecord;")]);
    assert_eq!(circle, ["modules import each other in a circle: record -> store -> record"]);
}
