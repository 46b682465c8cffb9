//! Architecture invariants, checked on the source tree rather than on behaviour
//! (ARCHITECTURE.md, "Architecture invariants"):
//!
//! - `src/sim/` does no I/O and reads no clock (words it must not contain);
//! - the layering, by imports: every `src/**/*.rs` is read for `use` trees, `crate::…` paths,
//!   `super::…` / `self::…` paths relative to the file's module (inline `mod tests` included)
//!   and, in the binary (`src/main.rs` and the modules it declares, `src/cli/`), `shoal::…`.
//!   Each reference is resolved to the module it names (the longest prefix that is a module of
//!   the tree, so new modules are found without a list) and folded to its top-level module
//!   (`sim`, `lifecycle`, `store`, `engine`, …; the binary is `cli`). Comments, doc comments
//!   and string literals are blanked first: a doc link or a message is no import. Then:
//!   (a) `sim` imports nothing but `sim`; (b) `lifecycle` only `sim`; (c) the store imports
//!   none of `engine`, `cluster`, `server`, `wire`, `cli`; (d) only `server` and `cli` import
//!   `wire` (the wire is the edge); (f) no cycle between top-level modules;
//! - (e) only the edges serialize for clients: `axum` is named in `server/` only (nothing else
//!   can answer a request); `serde_json`'s writers (`to_string`, `to_vec`, `to_value`,
//!   `to_writer`, …) are called only in the modules of [`MAY_WRITE_JSON`], each for a stated
//!   reason; `Serialize` is derived or implemented only in [`MAY_IMPLEMENT_SERIALIZE`], and in
//!   `sim` only on document types (those that deserialize too), so no output type of the core
//!   or the engine can reach a body, a row or a message but through `wire`, `store::records`
//!   or the cluster's messages;
//! - no engine call that can reach the store runs on an async thread in `server/`;
//! - `web/status.js`'s status lists are `shoal::lifecycle`'s;
//! - no file over [`MAX_LINES`] lines in [`SIZE_CHECKED_DIRS`] unless its module doc says why.
//!
//! Every violation names its file and line. `each_check_fails_on_a_planted_violation` runs
//! every check on a small tree with one violation of each kind, so a check that finds nothing
//! cannot pass unnoticed.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// `src/sim/` is the pure core: no I/O, no async, no clocks, no threads.
#[test]
fn the_core_does_no_io_and_reads_no_clock() {
    let forbidden = [
        "std::fs",
        "std::net",
        "std::time",
        "std::thread",
        "std::io",
        "tokio",
        "axum",
        "Instant",
        "SystemTime",
        "println!",
        "eprintln!",
        "rand::",
    ];
    let mut files = Vec::new();
    rust_files(&repo().join("src/sim"), &mut files);
    assert!(files.len() > 5);
    for file in files {
        let text = std::fs::read_to_string(&file).unwrap();
        for word in forbidden {
            assert!(!text.contains(word), "{} uses `{word}`", file.display());
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Reading the tree

/// The crate of the package a file is compiled into.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Crate {
    /// `src/lib.rs` and its modules: `shoal`.
    Lib,
    /// `src/main.rs` and the modules it declares.
    Bin,
}

/// The name of the binary's node in the module graph.
const BIN: &str = "cli";

/// One source file.
struct SourceFile {
    /// Path from the repository root, e.g. `src/engine/pool.rs`.
    rel: String,
    krate: Crate,
    /// Its module path in its crate (`["engine", "pool"]`; a crate root is `[]`).
    module: Vec<String>,
    /// The text as written.
    text: String,
    /// The tokens of its code (comments and literals left out).
    tokens: Vec<Token>,
}

impl SourceFile {
    /// The top-level module the file belongs to: `engine`, …, `cli` for the binary, `(root)`
    /// for `src/lib.rs`.
    fn top(&self) -> String {
        top_of(self.krate, &self.module)
    }
}

fn top_of(krate: Crate, module: &[String]) -> String {
    match (krate, module.first()) {
        (Crate::Bin, _) => BIN.to_string(),
        (Crate::Lib, Some(first)) => first.clone(),
        (Crate::Lib, None) => "(root)".to_string(),
    }
}

/// The files of `src/` and the modules they make.
struct Tree {
    files: Vec<SourceFile>,
    modules: BTreeSet<(Crate, Vec<String>)>,
}

impl Tree {
    /// The real tree.
    fn read() -> Self {
        let mut paths = Vec::new();
        rust_files(&repo().join("src"), &mut paths);
        paths.sort();
        let files: Vec<(String, String)> = paths
            .iter()
            .map(|p| {
                let rel = p.strip_prefix(repo()).unwrap().to_string_lossy().replace('\\', "/");
                (rel, std::fs::read_to_string(p).unwrap())
            })
            .collect();
        Self::new(&files)
    }

    /// A tree of `(path, text)` pairs (the real one, or a planted one).
    fn new<S: AsRef<str>>(files: &[(S, S)]) -> Self {
        // The binary's modules: those `src/main.rs` declares (`mod cli;`).
        let bin_modules: BTreeSet<String> = files
            .iter()
            .find(|(rel, _)| rel.as_ref() == "src/main.rs")
            .map(|(_, text)| declared_modules(&tokens(&blank(text.as_ref()))))
            .unwrap_or_default();
        let files: Vec<SourceFile> = files
            .iter()
            .map(|(rel, text)| {
                let (rel, text) = (rel.as_ref(), text.as_ref());
                let inner = rel.strip_prefix("src/").expect("a file under src/");
                let inner = inner.strip_suffix(".rs").expect("a .rs file");
                let mut module: Vec<String> = inner.split('/').map(str::to_string).collect();
                if module.last().is_some_and(|m| m == "mod") || matches!(inner, "lib" | "main") {
                    module.pop();
                }
                let in_bin = module.first().is_some_and(|m| bin_modules.contains(m));
                let krate = if rel == "src/main.rs" || in_bin { Crate::Bin } else { Crate::Lib };
                SourceFile {
                    rel: rel.to_string(),
                    krate,
                    module,
                    text: text.to_string(),
                    tokens: tokens(&blank(text)),
                }
            })
            .collect();
        let modules = files.iter().map(|f| (f.krate, f.module.clone())).collect();
        Self { files, modules }
    }

    fn file(&self, rel: &str) -> &SourceFile {
        self.files.iter().find(|f| f.rel == rel).unwrap_or_else(|| panic!("no {rel}"))
    }
}

/// The names of `mod NAME;` declarations.
fn declared_modules(tokens: &[Token]) -> BTreeSet<String> {
    tokens
        .windows(3)
        .filter_map(|w| match (&w[0].tok, &w[1].tok, &w[2].tok) {
            (Tok::Ident(m), Tok::Ident(name), Tok::Punct(';')) if m == "mod" => Some(name.clone()),
            _ => None,
        })
        .collect()
}

/// `text` with comments (doc comments too), string, raw string and char literals replaced by
/// blanks; line breaks are kept, so lines still count.
fn blank(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = c.clone();
    let wipe = |out: &mut Vec<char>, from: usize, to: usize| {
        for ch in &mut out[from..to.min(c.len())] {
            if *ch != '\n' {
                *ch = ' ';
            }
        }
    };
    let is_ident = |ch: char| ch.is_alphanumeric() || ch == '_';
    let mut i = 0;
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            let start = i;
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
            wipe(&mut out, start, i);
        } else if c[i] == '/' && next == Some('*') {
            let (start, mut depth) = (i, 0usize);
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
            wipe(&mut out, start, i);
        } else if (c[i] == 'r' || (c[i] == 'b' && next == Some('r')))
            && (i == 0 || !is_ident(c[i - 1]))
            && {
                let mut j = i + if c[i] == 'b' { 2 } else { 1 };
                while c.get(j) == Some(&'#') {
                    j += 1;
                }
                c.get(j) == Some(&'"')
            }
        {
            // A raw string: r"…", r#"…"#, br"…".
            let mut j = i + if c[i] == 'b' { 2 } else { 1 };
            let mut hashes = 0;
            while c[j] == '#' {
                hashes += 1;
                j += 1;
            }
            let start = j + 1;
            let mut k = start;
            while k < c.len() {
                if c[k] == '"' && (0..hashes).all(|h| c.get(k + 1 + h) == Some(&'#')) {
                    break;
                }
                k += 1;
            }
            wipe(&mut out, start, k);
            i = k + 1 + hashes;
        } else if c[i] == '"' {
            let start = i + 1;
            let mut k = start;
            while k < c.len() && c[k] != '"' {
                k += if c[k] == '\\' { 2 } else { 1 };
            }
            wipe(&mut out, start, k);
            i = k + 1;
        } else if c[i] == '\'' {
            // A char literal ('x', '\n', '\u{1F600}'), or a lifetime ('a), left as it is.
            if next == Some('\\') {
                let mut k = i + 2;
                while k < c.len() && c[k] != '\'' {
                    k += 1;
                }
                wipe(&mut out, i + 1, k);
                i = k + 1;
            } else if c.get(i + 2) == Some(&'\'') {
                wipe(&mut out, i + 1, i + 2);
                i += 3;
            } else {
                i += 1;
            }
        } else {
            i += 1;
        }
    }
    out.into_iter().collect()
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    /// An identifier, keyword or number.
    Ident(String),
    /// `::`
    PathSep,
    /// Any other character.
    Punct(char),
}

#[derive(Debug, Clone)]
struct Token {
    tok: Tok,
    /// 1-based.
    line: usize,
}

fn tokens(code: &str) -> Vec<Token> {
    let c: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let (mut i, mut line) = (0, 1);
    while i < c.len() {
        let ch = c[i];
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if ch.is_alphanumeric() || ch == '_' {
            let start = i;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            out.push(Token { tok: Tok::Ident(c[start..i].iter().collect()), line });
        } else if ch == ':' && c.get(i + 1) == Some(&':') {
            out.push(Token { tok: Tok::PathSep, line });
            i += 2;
        } else {
            out.push(Token { tok: Tok::Punct(ch), line });
            i += 1;
        }
    }
    out
}

fn ident(t: &Token) -> Option<&str> {
    match &t.tok {
        Tok::Ident(s) => Some(s),
        _ => None,
    }
}

fn is(t: Option<&Token>, p: char) -> bool {
    t.is_some_and(|t| t.tok == Tok::Punct(p))
}

/// A path as written in a file: its segments and line, and the inline modules (`mod tests`)
/// around it.
#[derive(Debug, Clone)]
struct WrittenPath {
    segments: Vec<String>,
    line: usize,
    inline: Vec<String>,
}

/// Every path of `tokens`: each leaf of each `use` tree (a glob's is its prefix), and every
/// other chain `a::b::c` (from its first segment).
fn written_paths(tokens: &[Token]) -> Vec<WrittenPath> {
    let mut out = Vec::new();
    let mut inline: Vec<(String, usize)> = Vec::new(); // (name, brace depth inside it)
    let mut depth = 0usize;
    let mut i = 0;
    while i < tokens.len() {
        let t = &tokens[i];
        match &t.tok {
            Tok::Punct('{') => depth += 1,
            Tok::Punct('}') => {
                if inline.last().is_some_and(|(_, d)| *d == depth) {
                    inline.pop();
                }
                depth = depth.saturating_sub(1);
            }
            Tok::Ident(kw) if kw == "mod" => {
                if let (Some(name), true) =
                    (tokens.get(i + 1).and_then(ident), is(tokens.get(i + 2), '{'))
                {
                    inline.push((name.to_string(), depth + 1));
                }
            }
            Tok::Ident(kw) if kw == "use" => {
                let names: Vec<String> = inline.iter().map(|(n, _)| n.clone()).collect();
                let mut leaves = Vec::new();
                i = use_tree(tokens, i + 1, &[], &mut leaves);
                out.extend(leaves.into_iter().map(|(segments, line)| WrittenPath {
                    segments,
                    line,
                    inline: names.clone(),
                }));
                continue;
            }
            Tok::Ident(first)
                if tokens.get(i + 1).is_some_and(|n| n.tok == Tok::PathSep)
                    && (i == 0 || tokens[i - 1].tok != Tok::PathSep) =>
            {
                let mut segments = vec![first.clone()];
                let mut j = i + 1;
                while tokens.get(j).is_some_and(|n| n.tok == Tok::PathSep) {
                    match tokens.get(j + 1).and_then(ident) {
                        Some(s) => segments.push(s.to_string()),
                        None => break,
                    }
                    j += 2;
                }
                let names = inline.iter().map(|(n, _)| n.clone()).collect();
                out.push(WrittenPath { segments, line: t.line, inline: names });
                i = j;
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    out
}

/// Parses the `use` tree at `i` under `prefix` into `leaves`; returns the index after it.
fn use_tree(
    tokens: &[Token],
    mut i: usize,
    prefix: &[String],
    leaves: &mut Vec<(Vec<String>, usize)>,
) -> usize {
    let mut path = prefix.to_vec();
    if tokens.get(i).is_some_and(|t| t.tok == Tok::PathSep) {
        i += 1;
    }
    loop {
        let Some(t) = tokens.get(i) else { return i };
        match &t.tok {
            Tok::Ident(s) => {
                path.push(s.clone());
                i += 1;
                if tokens.get(i).is_some_and(|t| t.tok == Tok::PathSep) {
                    i += 1;
                    continue;
                }
                if tokens.get(i).and_then(ident) == Some("as") {
                    i += 2;
                }
                leaves.push((path, t.line));
                return i;
            }
            Tok::Punct('{') => {
                i += 1;
                while !is(tokens.get(i), '}') && i < tokens.len() {
                    i = use_tree(tokens, i, &path, leaves);
                    if is(tokens.get(i), ',') {
                        i += 1;
                    }
                }
                return i + 1;
            }
            Tok::Punct('*') => {
                leaves.push((path, t.line));
                return i + 1;
            }
            _ => return i,
        }
    }
}

/// A reference from a file to a module of the tree.
#[derive(Debug, Clone)]
struct Reference {
    file: String,
    line: usize,
    /// Top-level module of the file.
    from: String,
    /// The top-level module of the module named.
    to: String,
    /// As written.
    path: String,
    /// Written in an inline `mod tests`: test code may use a module that depends on its own.
    in_tests: bool,
}

impl Reference {
    fn at(&self) -> String {
        format!("{}:{} ({})", self.file, self.line, self.path)
    }
}

impl Tree {
    /// Every reference of every file to a module of the tree.
    fn references(&self) -> Vec<Reference> {
        let mut out = Vec::new();
        for f in &self.files {
            for p in written_paths(&f.tokens) {
                let Some(target) = self.resolve(f, &p) else { continue };
                out.push(Reference {
                    file: f.rel.clone(),
                    line: p.line,
                    from: f.top(),
                    to: top_of(target.0, &target.1),
                    path: p.segments.join("::"),
                    in_tests: p.inline.iter().any(|m| m == "tests"),
                });
            }
        }
        out
    }

    /// The module `p` names from `f`, or `None` for an outside crate (std, serde, …).
    fn resolve(&self, f: &SourceFile, p: &WrittenPath) -> Option<(Crate, Vec<String>)> {
        let here: Vec<String> = f.module.iter().chain(&p.inline).cloned().collect();
        let segs = &p.segments;
        let (krate, mut absolute) = match segs[0].as_str() {
            "crate" => (f.krate, segs[1..].to_vec()),
            "shoal" if f.krate == Crate::Bin => (Crate::Lib, segs[1..].to_vec()),
            "super" => {
                let ups = segs.iter().take_while(|s| *s == "super").count();
                let base = here.get(..here.len().checked_sub(ups)?)?.to_vec();
                (f.krate, base.into_iter().chain(segs[ups..].iter().cloned()).collect())
            }
            "self" => (f.krate, here.iter().chain(&segs[1..]).cloned().collect()),
            first => {
                // A child module named without `self::` (`durable::load_log`).
                let mut child = here.clone();
                child.push(first.to_string());
                if !self.modules.contains(&(f.krate, child)) {
                    return None;
                }
                (f.krate, here.iter().chain(segs).cloned().collect())
            }
        };
        absolute.retain(|s| s != "self");
        (0..=absolute.len())
            .rev()
            .map(|n| (krate, absolute[..n].to_vec()))
            .find(|m| self.modules.contains(m))
    }
}

// ---------------------------------------------------------------------------------------------
// The checks: each returns its violations, one line each, with file and line.

/// References from top-level module `from` to any top-level module but itself and `allowed`.
fn imports_beyond(tree: &Tree, from: &str, allowed: &[&str]) -> Vec<String> {
    tree.references()
        .into_iter()
        .filter(|r| r.from == from && r.to != from && !allowed.contains(&r.to.as_str()))
        .map(|r| format!("{}: `{from}` imports `{}`", r.at(), r.to))
        .collect()
}

/// References from `from` to any of `forbidden`.
fn imports_of(tree: &Tree, from: &str, forbidden: &[&str]) -> Vec<String> {
    tree.references()
        .into_iter()
        .filter(|r| r.from == from && forbidden.contains(&r.to.as_str()))
        .map(|r| format!("{}: `{from}` imports `{}`", r.at(), r.to))
        .collect()
}

/// References to `to` from any top-level module but itself and `importers`.
fn importers_beyond(tree: &Tree, to: &str, importers: &[&str]) -> Vec<String> {
    tree.references()
        .into_iter()
        .filter(|r| r.to == to && r.from != to && !importers.contains(&r.from.as_str()))
        .map(|r| format!("{}: `{}` imports `{to}`", r.at(), r.from))
        .collect()
}

/// Every cycle between top-level modules that a depth-first search meets, each with a
/// reference for each of its edges. References from unit tests do not count: a test may drive
/// its module through a dependent (the trajectory table's tests run a scenario).
fn import_cycles(tree: &Tree) -> Vec<String> {
    let mut edges: BTreeMap<String, BTreeMap<String, Reference>> = BTreeMap::new();
    for r in tree.references() {
        if r.from != r.to && !r.in_tests {
            edges.entry(r.from.clone()).or_default().entry(r.to.clone()).or_insert(r);
        }
    }
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        OnPath,
        Done,
    }
    fn visit(
        node: &str,
        edges: &BTreeMap<String, BTreeMap<String, Reference>>,
        marks: &mut BTreeMap<String, Mark>,
        path: &mut Vec<String>,
        out: &mut Vec<String>,
    ) {
        marks.insert(node.to_string(), Mark::OnPath);
        path.push(node.to_string());
        for (next, _) in edges.get(node).into_iter().flatten() {
            match marks.get(next).copied().unwrap_or(Mark::New) {
                Mark::New => visit(next, edges, marks, path, out),
                Mark::OnPath => {
                    let start = path.iter().position(|n| n == next).unwrap();
                    let mut cycle: Vec<&String> = path[start..].iter().collect();
                    cycle.push(next);
                    let via: Vec<String> =
                        cycle.windows(2).map(|w| edges[w[0]][w[1]].at()).collect();
                    let names: Vec<&str> = cycle.iter().map(|s| s.as_str()).collect();
                    out.push(format!("{}: {}", names.join(" -> "), via.join(", ")));
                }
                Mark::Done => {}
            }
        }
        path.pop();
        marks.insert(node.to_string(), Mark::Done);
    }
    let mut marks = BTreeMap::new();
    let mut out = Vec::new();
    let nodes: Vec<String> = edges.keys().cloned().collect();
    for node in nodes {
        if marks.get(&node).copied().unwrap_or(Mark::New) == Mark::New {
            visit(&node, &edges, &mut marks, &mut Vec::new(), &mut out);
        }
    }
    out
}

/// Where `axum` (the HTTP framework: requests in, responses out) may be named.
const MAY_NAME_AXUM: &[&str] = &["server"];

/// Files outside [`MAY_NAME_AXUM`] that name `axum`.
fn axum_outside_the_server(tree: &Tree) -> Vec<String> {
    let mut out = Vec::new();
    for f in tree.files.iter().filter(|f| !MAY_NAME_AXUM.contains(&f.top().as_str())) {
        for p in written_paths(&f.tokens).into_iter().filter(|p| p.segments[0] == "axum") {
            out.push(format!("{}:{}: `{}` names `axum`", f.rel, p.line, p.segments.join("::")));
        }
    }
    out
}

/// `serde_json`'s functions that write JSON.
const JSON_WRITERS: &[&str] = &[
    "to_string",
    "to_string_pretty",
    "to_vec",
    "to_vec_pretty",
    "to_value",
    "to_writer",
    "to_writer_pretty",
];

/// The top-level modules that may write JSON, and why.
const MAY_WRITE_JSON: &[(&str, &str)] = &[
    ("server", "the edge: REST bodies, problems, stream messages"),
    (BIN, "the edge: `shoal run` and `shoal sweep` print wire types"),
    ("wire", "the edge's own types format themselves (stream messages)"),
    ("store", "its own records (store::records), in SQLite and PostgreSQL"),
    ("cluster", "its own messages on the broker"),
    ("trajectory", "the trajectory's JSON file format, the CLI's and the download's"),
    ("sim", "documents: scenarios and sweeps round-trip, overrides and variants by JSON path"),
];

/// Calls of [`JSON_WRITERS`] outside [`MAY_WRITE_JSON`].
fn json_written_outside_the_edges(tree: &Tree) -> Vec<String> {
    let mut out = Vec::new();
    for f in &tree.files {
        if MAY_WRITE_JSON.iter().any(|(m, _)| *m == f.top()) {
            continue;
        }
        for p in written_paths(&f.tokens) {
            if p.segments[0] == "serde_json"
                && p.segments.get(1).is_some_and(|s| JSON_WRITERS.contains(&s.as_str()))
            {
                out.push(format!(
                    "{}:{}: `{}` writes JSON in `{}`",
                    f.rel,
                    p.line,
                    p.segments.join("::"),
                    f.top()
                ));
            }
        }
    }
    out
}

/// The top-level modules whose types may be `Serialize`: the edges and what they own.
/// `sim` may too, for its document types only (those that deserialize as well).
const MAY_IMPLEMENT_SERIALIZE: &[&str] = &["wire", "server", BIN, "store", "cluster"];

/// The types of a file with a serde trait: `(trait, type, line)` for each derive and impl.
fn serde_traits(tokens: &[Token]) -> Vec<(String, String, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < tokens.len() {
        // #[derive(A, serde::B, …)] then, after more attributes, struct/enum NAME.
        if is(tokens.get(i), '#')
            && is(tokens.get(i + 1), '[')
            && tokens.get(i + 2).and_then(ident) == Some("derive")
        {
            let mut j = i + 3;
            let mut derived = Vec::new();
            while j < tokens.len() && !is(tokens.get(j), ']') {
                if let Some(name) = ident(&tokens[j]) {
                    derived.push(name.to_string());
                }
                j += 1;
            }
            let item = tokens[j..]
                .windows(2)
                .find(|w| matches!(ident(&w[0]), Some("struct" | "enum" | "union")))
                .and_then(|w| ident(&w[1]))
                .unwrap_or("?");
            for t in ["Serialize", "Deserialize"] {
                if derived.iter().any(|d| d == t) {
                    out.push((t.to_string(), item.to_string(), tokens[i].line));
                }
            }
            i = j;
        } else if tokens.get(i).and_then(ident) == Some("impl") {
            // impl<…> path::Trait<…> for Type
            let mut j = i + 1;
            let mut last_ident_before_for = None;
            while j < tokens.len() && !is(tokens.get(j), '{') && !is(tokens.get(j), ';') {
                match ident(&tokens[j]) {
                    Some("for") => {
                        let ty = tokens.get(j + 1).and_then(ident).unwrap_or("?");
                        if let Some(t @ ("Serialize" | "Deserialize")) = last_ident_before_for {
                            out.push((t.to_string(), ty.to_string(), tokens[i].line));
                        }
                        break;
                    }
                    Some(name) if name != "de" => last_ident_before_for = Some(name),
                    _ => {}
                }
                j += 1;
            }
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// `Serialize` outside [`MAY_IMPLEMENT_SERIALIZE`], and in `sim` on a type that does not
/// deserialize (an output type, not a document).
fn serialize_outside_the_edges(tree: &Tree) -> Vec<String> {
    let mut out = Vec::new();
    for f in &tree.files {
        let top = f.top();
        if MAY_IMPLEMENT_SERIALIZE.contains(&top.as_str()) {
            continue;
        }
        let traits = serde_traits(&f.tokens);
        for (t, ty, line) in traits.iter().filter(|(t, _, _)| t == "Serialize") {
            let document =
                top == "sim" && traits.iter().any(|(t2, ty2, _)| t2 == "Deserialize" && ty2 == ty);
            if !document {
                out.push(format!("{}:{line}: `{ty}` is `{t}` in `{top}`", f.rel));
            }
        }
    }
    out
}

/// Engine methods that the server may call on an async thread: they read or change memory
/// only (the registry, a session's flags, the scheduler), never the store. Every other engine
/// call in `server/` must be inside `blocking(…)` or `spawn_blocking(…)`.
const ENGINE_CALLS_WITHOUT_STORE: &[&str] = &[
    "clone",
    "get",
    "list",
    "sweep",
    "sweeps",
    "stats",
    "config",
    "metrics",
    "is_ready",
    "pause",
    "resume",
    // `Engine::start`: an engine without a store (no data dir), so nothing to write.
    "start",
    // External controllers: a handle whose calls change flags and the world under the
    // session's lock (`engine/control.rs`); detaching, which may write, goes off the threads.
    "controllers",
];

/// Where a call runs, from the code around it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Context {
    /// In the arguments of `blocking(…)` or `spawn_blocking(…)`: a blocking thread.
    Blocking,
    /// In an `async fn` or an `async` block, not in `blocking`: an async thread.
    Async,
    /// In a plain `fn`: wherever its caller runs it (judged at the caller).
    Sync,
}

/// The context of the token at `i`: walks out through the parentheses and braces around it.
fn context_of(t: &[Token], i: usize) -> Context {
    let before = |k: usize| k.checked_sub(1).and_then(|p| ident(&t[p]));
    let (mut parens, mut braces) = (0usize, 0usize);
    for k in (0..i).rev() {
        match t[k].tok {
            Tok::Punct(')') => parens += 1,
            Tok::Punct('(') if parens > 0 => parens -= 1,
            Tok::Punct('(') => {
                if matches!(before(k), Some("blocking" | "spawn_blocking")) {
                    return Context::Blocking;
                }
            }
            Tok::Punct('}') => braces += 1,
            Tok::Punct('{') if braces > 0 => braces -= 1,
            Tok::Punct('{') => {
                // An `async {` / `async move {` block, or a function's body?
                if before(k) == Some("async")
                    || (before(k) == Some("move") && before(k - 1) == Some("async"))
                {
                    return Context::Async;
                }
                let signature = t[..k]
                    .iter()
                    .rposition(|x| matches!(x.tok, Tok::Punct(';' | '{' | '}')))
                    .map_or(0, |p| p + 1);
                if let Some(f) = t[signature..k].iter().position(|x| ident(x) == Some("fn")) {
                    let is_async =
                        t[signature..signature + f].iter().any(|x| ident(x) == Some("async"));
                    return if is_async { Context::Async } else { Context::Sync };
                }
            }
            _ => {}
        }
    }
    Context::Sync
}

/// Engine calls in `server/` on an async thread (in an `async fn` or block, not in
/// `blocking`) but those of [`ENGINE_CALLS_WITHOUT_STORE`]. The receiver is spelt `engine`
/// (`state.engine.x(…)`, `engine.x(…)`) or `Engine::x(…)`; a plain `fn` is judged where it is
/// called.
fn engine_calls_on_async_threads(tree: &Tree) -> Vec<String> {
    let mut out = Vec::new();
    for f in tree.files.iter().filter(|f| f.top() == "server") {
        let t = &f.tokens;
        for i in 0..t.len().saturating_sub(3) {
            let receiver = ident(&t[i]);
            let called = (receiver == Some("engine") && is(t.get(i + 1), '.'))
                || (receiver == Some("Engine") && t[i + 1].tok == Tok::PathSep);
            let (Some(method), true) = (t.get(i + 2).and_then(ident), called) else { continue };
            if !is(t.get(i + 3), '(') || ENGINE_CALLS_WITHOUT_STORE.contains(&method) {
                continue;
            }
            if context_of(t, i) == Context::Async {
                out.push(format!(
                    "{}:{}: `{}.{method}(…)` on an async thread (wrap it in `blocking`)",
                    f.rel,
                    t[i].line,
                    receiver.unwrap_or("engine")
                ));
            }
        }
    }
    out
}

/// Longest source file in [`SIZE_CHECKED_DIRS`] without a stated reason [lines].
const MAX_LINES: usize = 600;

/// The directories whose files are held to [`MAX_LINES`]: the service layers, where a long
/// file has meant two concepts in one.
const SIZE_CHECKED_DIRS: &[&str] = &["src/engine", "src/server", "src/cluster"];

/// The marker of a file that may be longer: a line of its module doc (the `//!` lines it
/// begins with) that begins `//! Over 600 lines:` and goes on to say why.
const LONG_FILE_MARKER: &str = "//! Over 600 lines:";

/// Whether the module doc of `text` states why it is long.
fn states_why_it_is_long(text: &str) -> bool {
    text.lines()
        .take_while(|l| l.starts_with("//!"))
        .any(|l| l.strip_prefix(LONG_FILE_MARKER).is_some_and(|why| !why.trim().is_empty()))
}

/// Files under `dirs` over [`MAX_LINES`] lines whose module doc does not say why.
fn long_files(tree: &Tree, dirs: &[&str]) -> Vec<String> {
    tree.files
        .iter()
        .filter(|f| dirs.iter().any(|d| f.rel.starts_with(&format!("{d}/"))))
        .filter(|f| f.text.lines().count() > MAX_LINES && !states_why_it_is_long(&f.text))
        .map(|f| {
            format!(
                "{}:{}: {} lines, over {MAX_LINES}, and no `{LONG_FILE_MARKER} …` in its module doc",
                f.rel,
                MAX_LINES + 1,
                f.text.lines().count()
            )
        })
        .collect()
}

fn assert_none(what: &str, violations: Vec<String>) {
    assert!(violations.is_empty(), "{what}:\n  {}", violations.join("\n  "));
}

// ---------------------------------------------------------------------------------------------
// The real tree

/// The parser finds the imports at all: every top-level module refers to some module, and the
/// references include one that the layering is about (the engine writes through the store).
#[test]
fn the_module_graph_is_read_from_the_imports() {
    let tree = Tree::read();
    let refs = tree.references();
    let tops: BTreeSet<String> = tree.files.iter().map(SourceFile::top).collect();
    let referring: BTreeSet<String> = refs.iter().map(|r| r.from.clone()).collect();
    for top in tops.iter().filter(|t| *t != "(root)") {
        assert!(referring.contains(top), "no reference found in any file of `{top}`");
    }
    assert!(refs.iter().any(|r| r.from == "engine" && r.to == "store"), "engine -> store");
    let mut graph: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for r in refs.iter().filter(|r| r.from != r.to) {
        graph.entry(&r.from).or_default().insert(&r.to);
    }
    for (from, to) in &graph {
        eprintln!("{from} -> {}", to.iter().copied().collect::<Vec<_>>().join(", "));
    }
}

/// (a) The core imports nothing above it.
#[test]
fn the_core_imports_only_the_core() {
    assert_none("sim imports a module above it", imports_beyond(&Tree::read(), "sim", &[]));
}

/// (b) The lifecycle vocabulary sits on the core alone.
#[test]
fn lifecycle_imports_only_the_core() {
    assert_none(
        "lifecycle imports beyond sim",
        imports_beyond(&Tree::read(), "lifecycle", &["sim"]),
    );
}

/// (c) The store keeps what the engine gives it; it knows nothing of the engine, the cluster,
/// the server or the wire.
#[test]
fn the_store_imports_no_engine_cluster_server_or_wire() {
    let forbidden = ["engine", "cluster", "server", "wire", BIN];
    assert_none(
        "the store imports a module above it",
        imports_of(&Tree::read(), "store", &forbidden),
    );
}

/// (d) The wire is the edge: only the server, the command line and the cluster import it —
/// the cluster because its workers drive the external controllers relayed to them, in the
/// protocol's own bytes (`cluster/controllers.rs`).
#[test]
fn only_the_server_the_command_line_and_the_cluster_import_the_wire() {
    assert_none(
        "a module below the server imports the wire",
        importers_beyond(&Tree::read(), "wire", &["server", BIN, "cluster"]),
    );
}

/// (e) Only the edges serialize for clients: `axum` in the server only, JSON written only where
/// [`MAY_WRITE_JSON`] says why, `Serialize` only on edge types and on the core's documents.
#[test]
fn only_the_edges_serialize() {
    let tree = Tree::read();
    assert_none("axum outside the server", axum_outside_the_server(&tree));
    assert_none("JSON written outside the edges", json_written_outside_the_edges(&tree));
    assert_none("Serialize outside the edges", serialize_outside_the_edges(&tree));
}

/// (f) No cycle between top-level modules.
#[test]
fn no_import_cycle_between_top_level_modules() {
    assert_none("import cycles", import_cycles(&Tree::read()));
}

/// No store call on the async runtime: every engine call in `server/` that can reach the store
/// runs in `blocking`.
#[test]
fn the_server_calls_the_store_only_off_the_async_threads() {
    assert_none("store calls on async threads", engine_calls_on_async_threads(&Tree::read()));
}

/// No file over [`MAX_LINES`] in [`SIZE_CHECKED_DIRS`] without its reason.
#[test]
fn no_long_file_without_a_stated_reason() {
    assert_none("files too long", long_files(&Tree::read(), SIZE_CHECKED_DIRS));
}

/// The quoted names of the JavaScript array or `new Set([...])` assigned to `name`.
fn js_list(js: &str, name: &str) -> Vec<String> {
    let (_, rest) = js
        .split_once(&format!("{name} = "))
        .unwrap_or_else(|| panic!("web/status.js: no `{name} = `"));
    let open = rest.find('[').expect("a list");
    let close = rest.find(']').expect("a list's end");
    rest[open + 1..close]
        .split(',')
        .map(|s| s.trim().trim_matches('\'').trim_matches('"').to_string())
        .filter(|s| !s.is_empty())
        .collect()
}

/// The page's one list of statuses is the service's: the same names in the same order, and
/// the same ended ones (`interrupted` was once missing, and such a session opened as live).
#[test]
fn the_pages_statuses_are_the_lifecycles() {
    use shoal::lifecycle::{SessionStatus, SweepStatus};
    let js = std::fs::read_to_string(repo().join("web/status.js")).unwrap();
    let name = |v: serde_json::Value| v.as_str().unwrap().to_string();
    let sessions: Vec<String> = SessionStatus::ALL
        .iter()
        .map(|s| name(serde_json::to_value(shoal::wire::SessionStatus::from(*s)).unwrap()))
        .collect();
    let sessions_ended: BTreeSet<String> = SessionStatus::ALL
        .iter()
        .filter(|s| s.is_final())
        .map(|s| name(serde_json::to_value(shoal::wire::SessionStatus::from(*s)).unwrap()))
        .collect();
    let sweeps: Vec<String> = SweepStatus::ALL
        .iter()
        .map(|s| name(serde_json::to_value(shoal::wire::SweepStatus::from(*s)).unwrap()))
        .collect();
    let sweeps_ended: BTreeSet<String> = SweepStatus::ALL
        .iter()
        .filter(|s| s.is_final())
        .map(|s| name(serde_json::to_value(shoal::wire::SweepStatus::from(*s)).unwrap()))
        .collect();
    assert_eq!(js_list(&js, "SESSION_STATUSES"), sessions);
    assert_eq!(js_list(&js, "SWEEP_STATUSES"), sweeps);
    assert_eq!(js_list(&js, "SESSION_ENDED").into_iter().collect::<BTreeSet<_>>(), sessions_ended);
    assert_eq!(js_list(&js, "SWEEP_ENDED").into_iter().collect::<BTreeSet<_>>(), sweeps_ended);
}

// ---------------------------------------------------------------------------------------------
// The checks against planted violations

/// A small tree with one violation of each kind, each on a line of its own, and the same
/// words in comments and strings, where they are no violation.
fn planted_tree() -> Tree {
    let long_server_file = "//! A long file.\n".to_string() + &"fn f() {}\n".repeat(MAX_LINES);
    let long_but_said = "//! A long file.\n//! Over 600 lines: one table, read whole.\n"
        .to_string()
        + &"fn f() {}\n".repeat(MAX_LINES);
    let files: Vec<(&str, String)> = vec![
        ("src/lib.rs", "pub mod engine;\npub mod lifecycle;\npub mod server;\npub mod sim;\npub mod store;\npub mod wire;\n".into()),
        ("src/main.rs", "mod cli;\nfn main() { cli::run() }\n".into()),
        ("src/cli/mod.rs", "use shoal::server::Role;\nuse shoal::wire::Health;\n".into()),
        // (a) and a non-import in a doc comment and a string.
        ("src/sim/mod.rs", "//! See [`crate::engine::Engine`].\npub mod world;\nconst S: &str = \"crate::server::x\";\n".into()),
        ("src/sim/world/mod.rs", "use super::super::lifecycle::SessionStatus;\n".into()),
        // (b)
        ("src/lifecycle.rs", "use crate::sim::world;\nfn f() -> crate::store::Row { todo!() }\n".into()),
        // (c), (d) and a cycle store -> engine -> store; JSON and Serialize in the engine.
        ("src/store/mod.rs", "use crate::{sim, wire::Summary};\npub fn f(e: &crate::engine::Engine) {}\n".into()),
        ("src/engine/mod.rs", "use crate::store;\nmod session;\n#[derive(Debug, serde::Serialize)]\npub struct Stats;\nfn f() { let _ = serde_json::to_string(&1); }\n".into()),
        ("src/engine/session.rs", "#[cfg(test)]\nmod tests {\n    use super::*;\n    use super::super::super::wire::Frame;\n}\n".into()),
        // axum outside the server; a store call on an async thread and one in blocking.
        ("src/wire.rs", "use crate::engine::Engine;\n".into()),
        (
            "src/server/mod.rs",
            format!(
                "use crate::engine::Engine;\n\
                 async fn h(engine: Engine) {{\n\
                 \x20   engine.get(&id);\n\
                 \x20   let _ = blocking(move || {{ engine.cancel(&id, \"x\") }}).await;\n\
                 \x20   engine.delete(&id);\n\
                 }}\n\
                 fn helper(engine: &Engine) {{ engine.submit(x); }}\n\
                 fn spawner(engine: Engine) {{ tokio::spawn(async move {{ engine.rerun(&id) }}); }}\n\
                 {long_server_file}"
            ),
        ),
        ("src/server/long.rs", long_but_said),
        ("src/sim/model.rs", "use axum::Json;\n#[derive(Serialize)]\npub struct Summary;\n#[derive(Serialize, Deserialize)]\npub struct Document;\n".into()),
    ];
    Tree::new(&files.iter().map(|(p, t)| (p.to_string(), t.clone())).collect::<Vec<_>>())
}

fn assert_reports(what: &str, violations: &[String], wanted: &[&str], not_wanted: &[&str]) {
    for w in wanted {
        assert!(
            violations.iter().any(|v| v.starts_with(w)),
            "{what}: no violation at {w}; reported:\n  {}",
            violations.join("\n  ")
        );
    }
    for w in not_wanted {
        assert!(
            !violations.iter().any(|v| v.starts_with(w)),
            "{what}: {w} reported wrongly; reported:\n  {}",
            violations.join("\n  ")
        );
    }
}

#[test]
fn each_check_fails_on_a_planted_violation() {
    let tree = planted_tree();
    assert_eq!(tree.file("src/cli/mod.rs").krate, Crate::Bin);
    assert_eq!(tree.file("src/cli/mod.rs").top(), BIN);
    assert_reports(
        "(a)",
        &imports_beyond(&tree, "sim", &[]),
        &["src/sim/world/mod.rs:1"],
        &["src/sim/mod.rs:1", "src/sim/mod.rs:3"],
    );
    assert_reports(
        "(b)",
        &imports_beyond(&tree, "lifecycle", &["sim"]),
        &["src/lifecycle.rs:2"],
        &["src/lifecycle.rs:1"],
    );
    assert_reports(
        "(c)",
        &imports_of(&tree, "store", &["engine", "cluster", "server", "wire", BIN]),
        &["src/store/mod.rs:1 (crate::wire::Summary)", "src/store/mod.rs:2"],
        &["src/store/mod.rs:1 (crate::sim)"],
    );
    assert_reports(
        "(d)",
        &importers_beyond(&tree, "wire", &["server", BIN]),
        &["src/store/mod.rs:1", "src/engine/session.rs:4"],
        &["src/cli/mod.rs:2", "src/engine/session.rs:3"],
    );
    let cycles = import_cycles(&tree);
    assert!(
        cycles
            .iter()
            .any(|c| c.contains("engine -> store -> engine")
                || c.contains("store -> engine -> store")),
        "(f): {cycles:?}"
    );
    assert!(cycles.iter().any(|c| c.contains("src/engine/mod.rs:1")), "(f): {cycles:?}");
    assert_reports("(e) axum", &axum_outside_the_server(&tree), &["src/sim/model.rs:1"], &[]);
    assert_reports(
        "(e) JSON",
        &json_written_outside_the_edges(&tree),
        &["src/engine/mod.rs:5"],
        &[],
    );
    assert_reports(
        "(e) Serialize",
        &serialize_outside_the_edges(&tree),
        &["src/engine/mod.rs:3", "src/sim/model.rs:2"],
        &["src/sim/model.rs:4"],
    );
    assert_reports(
        "blocking",
        &engine_calls_on_async_threads(&tree),
        &["src/server/mod.rs:5", "src/server/mod.rs:8"],
        &["src/server/mod.rs:3", "src/server/mod.rs:4", "src/server/mod.rs:7"],
    );
    assert_reports(
        "size",
        &long_files(&tree, &["src/server"]),
        &["src/server/mod.rs"],
        &["src/server/long.rs"],
    );
    assert!(long_files(&tree, &["src/cluster"]).is_empty());
}

/// The blanking keeps lines and leaves no path in a comment or literal, and lifetimes alone.
#[test]
fn comments_and_literals_are_blanked_lines_kept() {
    let text = "a::b // crate::x\n/* crate::y\n */ 'c' '\\'' r#\"crate::z\"# \"q\\\"crate::w\" &'a T\nc::d";
    let code = blank(text);
    assert_eq!(code.lines().count(), text.lines().count());
    assert!(!code.contains("crate"), "{code}");
    assert!(code.contains("&'a T"), "{code}");
    let paths: Vec<String> =
        written_paths(&tokens(&code)).iter().map(|p| p.segments.join("::")).collect();
    assert_eq!(paths, ["a::b", "c::d"]);
    assert_eq!(written_paths(&tokens(&code))[1].line, 4);
}
