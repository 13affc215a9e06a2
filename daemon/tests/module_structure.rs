//! The import structure of the daemon and of the map library (`docs/architecture.md`,
//! "The map's floors"): in neither crate does a module import one that imports it back,
//! directly or around a longer loop, and the modules of `terraspec-map` import only from
//! floors below their own (that the map imports nothing of the daemon, its manifest says).
//!
//! Every `src/**/*.rs` file of either crate (but `main.rs`, the binary's own crate root) and
//! every inline module in one (`mod tests { … }`) is a module. A module imports another when one
//! of its paths names it: `use crate::…`, `use self::…`, `use super::…`, a child module by
//! name, or a qualified path anywhere in its code, macro arguments included. The files are
//! read as Rust tokens (proc-macro2), so comments, doc links and string literals never
//! count. `#[cfg(test)]` modules and items are modules and imports like the others for the
//! loop search (a test that imports back is a loop too), but may stand above the floors:
//! a filter's tests read what they fused through the planner-facing cell.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::Path;
use std::str::FromStr;

use proc_macro2::{Delimiter, Spacing, TokenStream, TokenTree};

/// The floors of `terraspec-map`, bottom first; its root (`lib.rs`) stands above them all.
/// A module may import only modules on floors below its own; a new file of the map must be
/// given a floor here (and in `docs/architecture.md`).
const MAP_FLOORS: &[&[&str]] = &[
    // Leaves: the model's error models, the window, the contact layer's book-keeping, sets of
    // slots.
    &[
        "novelty",
        "spectral_noise",
        "window",
        "contact::correction",
        "contact::sources",
        "learner::features",
        "learner::posterior",
        "condition::evidence",
        "condition::slot_set",
        "condition::label_shift",
        "remote::entry",
    ],
    // A cell's state, an observation, the fusion parameters; the friction learner; other
    // robots' words.
    &["cell", "learner", "remote"],
    // What changes a cell's state: the filters, κ's estimate, the measured friction.
    &["fusion", "calibration", "contact::measured", "learned"],
    // The contact layer: pairs, corrections, sources, the friction a cell publishes.
    &["contact"],
    // The condition estimator: the head, change, wheels and neighbours over time.
    &["condition"],
    // The planner-facing cell.
    &["planner_cell"],
    // The map.
    &["terrain_map"],
];

#[test]
fn no_module_imports_one_that_imports_it_back() {
    for (name, graph) in [("daemon/src", daemon_graph()), ("map/src", map_graph())] {
        let loops: Vec<String> = graph.loops().into_iter().map(|(_, line)| line).collect();
        assert!(loops.is_empty(), "import loops in {name}:\n{}", loops.join("\n"));
    }
}

#[test]
fn the_map_imports_only_downwards() {
    let violations = map_graph().floor_violations(MAP_FLOORS);
    assert!(violations.is_empty(), "the map's floors (MAP_FLOORS):\n{}", violations.join("\n"));
}

#[test]
fn the_checker_sees_both_crates_imports() {
    // Guards the two checks above against passing on graphs that lost their edges.
    let (daemon, map) = (daemon_graph(), map_graph());
    assert!(daemon.modules.len() > 30, "{} daemon modules", daemon.modules.len());
    assert!(map.modules.len() > 15, "{} map modules", map.modules.len());
    for (graph, from, to) in [
        (&map, "terrain_map", "planner_cell"),
        (&map, "contact", "contact::measured"),
        (&map, "fusion::tests", "test_sim"),
        (&daemon, "daemon", "intake::contact"),
        (&daemon, "daemon", "inference::decode"),
        (&daemon, "crate", "daemon"),
    ] {
        assert!(graph.imports(from, to), "{from} → {to} not seen");
    }
    assert!(map.modules["test_sim"].test_only && !map.modules["fusion"].test_only);
}

/// The daemon library's sources.
fn daemon_graph() -> Graph {
    crate_graph(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"))
}

/// The map library's sources.
fn map_graph() -> Graph {
    crate_graph(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../map/src"))
}

/// The graph of the crate whose sources are under `src`, without a binary's `main.rs`.
fn crate_graph(src: &Path) -> Graph {
    let mut files = Vec::new();
    collect_rs(src, src, &mut files);
    files.retain(|(path, _)| path != "main.rs");
    Graph::of(&files)
}

fn collect_rs(root: &Path, dir: &Path, out: &mut Vec<(String, String)>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            collect_rs(root, &path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let rel = path.strip_prefix(root).unwrap().to_string_lossy().replace('\\', "/");
            out.push((rel, std::fs::read_to_string(&path).unwrap()));
        }
    }
}

/// A module of the crate.
#[derive(Debug, Clone, Copy, Default)]
struct Module {
    /// Compiled only for tests (`#[cfg(test)]` on it or on a module around it).
    test_only: bool,
}

/// Where one module names another: the first place outside test code, else the first.
#[derive(Debug, Clone)]
struct Edge {
    at: String,
    test_only: bool,
}

/// The crate's modules and who imports whom; modules are named by their path without
/// `crate::` (the root is `crate`).
#[derive(Debug, Default)]
struct Graph {
    modules: BTreeMap<String, Module>,
    edges: BTreeMap<String, BTreeMap<String, Edge>>,
}

/// A path as written: the module it appears in, its segments, and where.
struct Reference {
    module: Vec<String>,
    segments: Vec<String>,
    test_only: bool,
    at: String,
}

impl Graph {
    /// The graph of a crate given as (path under `src/`, text) for each file; `lib.rs` is
    /// the root.
    fn of(files: &[(String, String)]) -> Graph {
        let mut modules: BTreeMap<Vec<String>, Module> = BTreeMap::new();
        let mut declared_test: BTreeSet<Vec<String>> = BTreeSet::new();
        let mut references = Vec::new();
        for (path, text) in files {
            let module = file_module(path);
            let tokens = TokenStream::from_str(text).unwrap_or_else(|e| panic!("{path}: {e}"));
            let mut scan = Scan {
                file: path,
                modules: &mut modules,
                declared_test: &mut declared_test,
                references: &mut references,
            };
            scan.module(&module, false);
            scan.tokens(tokens, &module, false);
        }
        // A file module is test-only when its `mod` declaration or a module around it is.
        let names: Vec<Vec<String>> = modules.keys().cloned().collect();
        for name in names {
            let test = (1..=name.len())
                .any(|n| declared_test.contains(&name[..n]) || modules.get(&name[..n]).is_some_and(|m| m.test_only));
            modules.get_mut(&name).unwrap().test_only |= test;
        }
        let mut graph = Graph { modules: modules.iter().map(|(k, v)| (display(k), *v)).collect(), ..Graph::default() };
        for r in references {
            let Some(target) = resolve(&modules, &r.module, &r.segments) else { continue };
            let (from, to) = (display(&r.module), display(&target));
            if from == to {
                continue;
            }
            let test_only = r.test_only || graph.modules[&from].test_only;
            let edge = graph.edges.entry(from).or_default().entry(to).or_insert(Edge { at: r.at.clone(), test_only });
            if edge.test_only && !test_only {
                *edge = Edge { at: r.at, test_only };
            }
        }
        graph
    }

    /// True if `from` names `to`.
    fn imports(&self, from: &str, to: &str) -> bool {
        self.edges.get(from).is_some_and(|e| e.contains_key(to))
    }

    /// Every import loop, one per strongly connected set of modules: the set, and a line
    /// naming it and one loop through it, `a, b: a → b → a (where a names b; where b names a)`.
    fn loops(&self) -> Vec<(Vec<String>, String)> {
        strongly_connected(self)
            .into_iter()
            .filter(|set| set.len() > 1)
            .map(|set| {
                let cycle = shortest_cycle(self, &set);
                let at: Vec<&str> = cycle.windows(2).map(|w| self.edges[&w[0]][&w[1]].at.as_str()).collect();
                let line = format!("{}: {} ({})", set.join(", "), cycle.join(" → "), at.join("; "));
                (set, line)
            })
            .collect()
    }

    /// The imports that break `floors` (bottom first): an import from the same floor or
    /// above, or by a module given no floor. The crate root stands above every floor; test
    /// code is exempt.
    fn floor_violations(&self, floors: &[&[&str]]) -> Vec<String> {
        let floor_of = |m: &str| {
            if m == "crate" {
                Some(floors.len())
            } else {
                floors.iter().position(|floor| floor.contains(&m))
            }
        };
        let mut out = Vec::new();
        for (name, module) in &self.modules {
            if module.test_only {
                continue;
            }
            let Some(floor) = floor_of(name) else {
                out.push(format!("{name} is on no floor"));
                continue;
            };
            for (to, edge) in self.edges.get(name).into_iter().flatten().filter(|(_, e)| !e.test_only) {
                if let Some(f) = floor_of(to).filter(|&f| f >= floor) {
                    out.push(format!("{name} (floor {floor}) imports {to} (floor {f}) ({})", edge.at));
                }
            }
        }
        out
    }
}

/// The module of a file under `src/`: `lib.rs` → crate, `a/mod.rs` → crate::a, `a/b.rs` →
/// crate::a::b.
fn file_module(path: &str) -> Vec<String> {
    let mut segments = vec!["crate".to_string()];
    let path = path.strip_suffix(".rs").unwrap_or(path);
    let parts: Vec<&str> = path.split('/').collect();
    for (i, part) in parts.iter().enumerate() {
        let last = i + 1 == parts.len();
        if !(last && (*part == "mod" || (i == 0 && *part == "lib"))) {
            segments.push(part.to_string());
        }
    }
    segments
}

fn display(module: &[String]) -> String {
    if module.len() == 1 {
        "crate".into()
    } else {
        module[1..].join("::")
    }
}

/// The module a path written in `module` names: the longest known module its absolute form
/// starts with; `None` for a path into another crate, a local name or a bare item.
fn resolve(modules: &BTreeMap<Vec<String>, Module>, module: &[String], segments: &[String]) -> Option<Vec<String>> {
    let (mut base, rest) = match segments.first()?.as_str() {
        "crate" => (vec!["crate".to_string()], &segments[1..]),
        "self" => (module.to_vec(), &segments[1..]),
        "super" => {
            let ups = segments.iter().take_while(|s| *s == "super").count();
            (module[..module.len().checked_sub(ups)?.max(1)].to_vec(), &segments[ups..])
        }
        first => {
            // A bare path names a child module of `module`, or nothing of this crate.
            let mut child = module.to_vec();
            child.push(first.to_string());
            if !modules.contains_key(&child) {
                return None;
            }
            (module.to_vec(), segments)
        }
    };
    let mut target = base.clone();
    for segment in rest.iter().filter(|s| *s != "self") {
        base.push(segment.clone());
        if modules.contains_key(&base) {
            target = base.clone();
        }
    }
    Some(target)
}

/// One file's walk: the modules it declares and the paths it writes.
struct Scan<'a> {
    file: &'a str,
    modules: &'a mut BTreeMap<Vec<String>, Module>,
    declared_test: &'a mut BTreeSet<Vec<String>>,
    references: &'a mut Vec<Reference>,
}

impl Scan<'_> {
    fn module(&mut self, module: &[String], test_only: bool) {
        self.modules.entry(module.to_vec()).or_default().test_only |= test_only;
    }

    fn reference(&mut self, module: &[String], segments: Vec<String>, test_only: bool, line: usize) {
        let at = format!("{}:{line}", self.file);
        self.references.push(Reference { module: module.to_vec(), segments, test_only, at });
    }

    /// Walks `stream`, written in `module`; `test_only` if it is test code.
    fn tokens(&mut self, stream: TokenStream, module: &[String], test_only: bool) {
        let tokens: Vec<TokenTree> = stream.into_iter().collect();
        // `#[cfg(test)]` seen since the last item ended: it applies to the next one.
        let mut cfg_test = false;
        let mut i = 0;
        while i < tokens.len() {
            let test = test_only || cfg_test;
            match &tokens[i] {
                TokenTree::Punct(p) if p.as_char() == '#' => {
                    let skip =
                        usize::from(matches!(tokens.get(i + 1), Some(TokenTree::Punct(p)) if p.as_char() == '!'));
                    if let Some(TokenTree::Group(g)) = tokens.get(i + 1 + skip) {
                        if g.delimiter() == Delimiter::Bracket {
                            cfg_test |= g.stream().to_string().replace(' ', "") == "cfg(test)";
                            i += 2 + skip;
                            continue;
                        }
                    }
                }
                TokenTree::Punct(p) if p.as_char() == ';' => cfg_test = false,
                TokenTree::Ident(id) if id == "mod" => {
                    if let Some(TokenTree::Ident(name)) = tokens.get(i + 1) {
                        let mut child = module.to_vec();
                        child.push(name.to_string());
                        match tokens.get(i + 2) {
                            Some(TokenTree::Group(g)) if g.delimiter() == Delimiter::Brace => {
                                self.module(&child, test);
                                self.tokens(g.stream(), &child, test);
                            }
                            _ if test => {
                                self.declared_test.insert(child);
                            }
                            _ => {}
                        }
                        cfg_test = false;
                        i += 3;
                        continue;
                    }
                }
                TokenTree::Ident(id) if id == "use" => {
                    let end = (i..tokens.len())
                        .find(|&j| matches!(&tokens[j], TokenTree::Punct(p) if p.as_char() == ';'))
                        .unwrap_or(tokens.len());
                    let mut paths = Vec::new();
                    use_paths(&tokens[i + 1..end], Vec::new(), &mut paths);
                    let line = id.span().start().line;
                    for segments in paths {
                        self.reference(module, segments, test, line);
                    }
                    cfg_test = false;
                    i = end + 1;
                    continue;
                }
                TokenTree::Ident(id) if is_path_sep(&tokens, i + 1) && !(i >= 2 && is_path_sep(&tokens, i - 2)) => {
                    let mut segments = vec![id.to_string()];
                    let mut j = i + 1;
                    while is_path_sep(&tokens, j) {
                        match tokens.get(j + 2) {
                            Some(TokenTree::Ident(next)) => segments.push(next.to_string()),
                            _ => break,
                        }
                        j += 3;
                    }
                    self.reference(module, segments, test, id.span().start().line);
                    i = j;
                    continue;
                }
                TokenTree::Group(g) => {
                    let brace = g.delimiter() == Delimiter::Brace;
                    self.tokens(g.stream(), module, if brace { test } else { test_only });
                    if brace {
                        cfg_test = false;
                    }
                }
                _ => {}
            }
            i += 1;
        }
    }
}

/// True if `tokens[i..]` starts with `::`.
fn is_path_sep(tokens: &[TokenTree], i: usize) -> bool {
    matches!(
        (tokens.get(i), tokens.get(i + 1)),
        (Some(TokenTree::Punct(a)), Some(TokenTree::Punct(b)))
            if a.as_char() == ':' && a.spacing() == Spacing::Joint && b.as_char() == ':'
    )
}

/// The paths of a use tree (`a::b::{c, d::{self, e}}`, without `use` and `;`), each
/// after `prefix`; `as` renames and `*` globs end a path.
fn use_paths(tokens: &[TokenTree], prefix: Vec<String>, out: &mut Vec<Vec<String>>) {
    let mut segments = prefix;
    let mut i = 0;
    if is_path_sep(tokens, 0) {
        return; // `::name`: another crate.
    }
    while let Some(token) = tokens.get(i) {
        match token {
            TokenTree::Ident(id) if id != "as" => segments.push(id.to_string()),
            TokenTree::Group(g) if g.delimiter() == Delimiter::Brace => {
                let inner: Vec<TokenTree> = g.stream().into_iter().collect();
                for part in inner.split(|t| matches!(t, TokenTree::Punct(p) if p.as_char() == ',')) {
                    if !part.is_empty() {
                        use_paths(part, segments.clone(), out);
                    }
                }
                return;
            }
            _ => break,
        }
        if !is_path_sep(tokens, i + 1) {
            break;
        }
        i += 3;
    }
    out.push(segments);
}

/// The strongly connected sets of the graph's modules (Tarjan).
fn strongly_connected(graph: &Graph) -> Vec<Vec<String>> {
    struct Tarjan<'a> {
        graph: &'a Graph,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on_stack: BTreeSet<&'a str>,
        sets: Vec<Vec<String>>,
    }
    impl<'a> Tarjan<'a> {
        fn visit(&mut self, v: &'a str) {
            let n = self.index.len();
            self.index.insert(v, n);
            self.low.insert(v, n);
            self.stack.push(v);
            self.on_stack.insert(v);
            let graph = self.graph;
            for w in graph.edges.get(v).into_iter().flat_map(|e| e.keys()) {
                if !self.index.contains_key(w.as_str()) {
                    self.visit(w);
                    let low = self.low[v].min(self.low[w.as_str()]);
                    self.low.insert(v, low);
                } else if self.on_stack.contains(w.as_str()) {
                    let low = self.low[v].min(self.index[w.as_str()]);
                    self.low.insert(v, low);
                }
            }
            if self.low[v] == self.index[v] {
                let mut set = Vec::new();
                while let Some(w) = self.stack.pop() {
                    self.on_stack.remove(w);
                    set.push(w.to_string());
                    if w == v {
                        break;
                    }
                }
                set.sort();
                self.sets.push(set);
            }
        }
    }
    let mut t = Tarjan {
        graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: BTreeSet::new(),
        sets: Vec::new(),
    };
    for v in graph.modules.keys().chain(graph.edges.keys()) {
        if !t.index.contains_key(v.as_str()) {
            t.visit(v);
        }
    }
    t.sets.sort();
    t.sets
}

/// The shortest loop through the first module of `set`, a strongly connected set, as the
/// modules along it, first and last the same.
fn shortest_cycle(graph: &Graph, set: &[String]) -> Vec<String> {
    let start = &set[0];
    let mut came_from: BTreeMap<&String, &String> = BTreeMap::new();
    let mut queue = VecDeque::from([start]);
    while let Some(v) = queue.pop_front() {
        for w in graph.edges.get(v).into_iter().flat_map(|e| e.keys()).filter(|w| set.contains(w)) {
            if w == start {
                let mut cycle = vec![start.clone(), v.clone()];
                let mut at = v;
                while at != start {
                    at = came_from[at];
                    cycle.push(at.clone());
                }
                cycle.reverse();
                return cycle;
            }
            if !came_from.contains_key(w) {
                came_from.insert(w, v);
                queue.push_back(w);
            }
        }
    }
    unreachable!("{set:?} is strongly connected")
}

/// The checker on small crates written here, including ones it must reject.
mod checker {
    use super::*;

    fn graph(files: &[(&str, &str)]) -> Graph {
        Graph::of(&files.iter().map(|(p, t)| (p.to_string(), t.to_string())).collect::<Vec<_>>())
    }

    fn loops(g: &Graph) -> Vec<String> {
        g.loops().into_iter().map(|(_, line)| line).collect()
    }

    #[test]
    fn two_modules_that_import_each_other_are_a_loop() {
        let g = graph(&[
            ("lib.rs", "mod a;\nmod b;"),
            ("a.rs", "use crate::b::B;\npub struct A;"),
            ("b.rs", "pub struct B;\nfn make() -> crate::a::A { crate::a::A }"),
        ]);
        assert_eq!(loops(&g), ["a, b: a → b → a (a.rs:1; b.rs:2)"]);
    }

    #[test]
    fn a_longer_loop_through_relative_paths_and_macros_is_found() {
        let g = graph(&[
            ("lib.rs", "mod m;"),
            ("m/mod.rs", "pub mod x;\npub mod y;\npub mod z;\nfn f() { x::run(); }"),
            ("m/x.rs", "use super::y;\npub fn run() { y::go() }"),
            ("m/y.rs", "pub fn go() { assert!(crate::m::z::ok()); }"),
            ("m/z.rs", "pub fn ok() -> bool { super::x::run(); true }"),
        ]);
        assert_eq!(loops(&g), ["m::x, m::y, m::z: m::x → m::y → m::z → m::x (m/x.rs:1; m/y.rs:1; m/z.rs:1)"]);
    }

    #[test]
    fn comments_strings_and_a_test_module_that_imports_back_are_no_loop() {
        let g = graph(&[
            ("lib.rs", "mod a;\nmod b;"),
            ("a.rs", "use crate::b::B;\npub struct A;"),
            (
                "b.rs",
                "// use crate::a::A;\n/// [`crate::a::A`]\npub struct B;\nconst S: &str = \"crate::a::A\";\n\
                 #[cfg(test)]\nmod tests {\n    use crate::a::A;\n}",
            ),
        ]);
        assert!(loops(&g).is_empty(), "{:?}", loops(&g));
        assert!(g.imports("b::tests", "a") && g.modules["b::tests"].test_only);
        assert!(!g.imports("b", "a"));
    }

    #[test]
    fn upward_and_sideways_imports_and_a_module_on_no_floor_break_the_floors() {
        let floors: &[&[&str]] = &[&["low", "side"], &["high"]];
        let files = |low: &str| {
            graph(&[
                ("lib.rs", "pub mod low;\npub mod side;\npub mod high;\nuse high::H;"),
                ("low.rs", low),
                ("side.rs", "pub struct S;"),
                ("high.rs", "use crate::low::L;\npub struct H;\n#[cfg(test)]\nmod tests { use crate::H; }"),
            ])
        };
        let fine = files("pub struct L;\n#[cfg(test)]\nuse crate::high::H;");
        assert!(fine.floor_violations(floors).is_empty(), "{:?}", fine.floor_violations(floors));
        let bad = files("use crate::high::H;\nfn f() { super::side::S; }\npub struct L;");
        assert_eq!(
            bad.floor_violations(floors),
            ["low (floor 0) imports high (floor 1) (low.rs:1)", "low (floor 0) imports side (floor 0) (low.rs:2)"]
        );
        let unlisted = graph(&[("lib.rs", "mod new;"), ("new.rs", "")]);
        assert_eq!(unlisted.floor_violations(floors), ["new is on no floor"]);
    }
}
