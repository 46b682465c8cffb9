//! Fuzzing of the scenario parser, the validator and the world's construction (property-based,
//! with proptest): generated documents must never panic, hang or allocate without bound, and
//! every refusal must name the field at fault.
//!
//! Smoke run (CI, part of `cargo test --release`): 2000 documents.
//! Dedicated run, one million documents:
//!
//! ```sh
//! SHOAL_FUZZ_CASES=1000000 cargo test --release --test fuzz_scenarios -- --nocapture
//! ```
//!
//! Environment:
//! - `SHOAL_FUZZ_CASES`: documents over all generators (default 2000), split by their weights;
//! - `SHOAL_FUZZ_SEED`: a u64, or `random` (default: a fixed seed, so that CI is repeatable);
//! - `SHOAL_FUZZ_ONLY`: comma-separated generator names (to split a long run across processes).
//!
//! Generators (each starts from the real presets unless said otherwise):
//! - `mutate`: structural mutations of a preset's JSON value: drop, duplicate, rename keys (typos,
//!   unicode, empty, keys of other objects), values of the wrong type, extreme numbers (1e308,
//!   -0.0, 5e-324, huge integers), raw tokens spliced into the text (NaN, Infinity, 1e400,
//!   300-digit integers, nesting beyond serde_json's limit of 128, lone surrogates), grafts of
//!   other presets' subtrees, long strings;
//! - `text`: byte-level mutations of a preset's text: truncation, deletions, insertions of JSON
//!   punctuation and tokens, duplicated spans and lines (duplicate keys), swapped characters;
//! - `random`: random JSON, mostly objects keyed by the schema's own field names;
//! - `perturb`: presets with numbers scaled, vehicles cloned and obstacles added, which are
//!   often valid: these exercise `World::new` and stepping;
//! - `hostile`: size attacks, log-uniform in size: up to 700 vehicles, 20 000 schedule entries,
//!   10 000 parameter overrides, 2000 obstacles, 5000 motion segments, 300 000-character
//!   strings, 50 000-deep nesting, 100 000-digit numbers.
//!
//! Properties, for every document:
//! 1. `parse_scenario`, `validate` (with the default and with tiny limits), `World::new`, ten
//!    steps and the summary never panic;
//! 2. each document is handled within [`PER_DOCUMENT_LIMIT`]; a watchdog aborts the process
//!    (writing the document to a file) if one takes longer than [`HANG_LIMIT`];
//! 3. the heap grows by at most [`alloc_limit`] (16 MiB + 64 bytes per byte of document) while
//!    one document is handled (a counting allocator measures it);
//! 4. a refusal lists at least one problem, every problem has a non-empty message and a
//!    non-empty path without serde_path_to_error's `?` placeholder, and the path names a field:
//!    it starts with a key of the document (`["key"]` if the key is not a plain name) or a field
//!    of the schema. The path `(root)` is
//!    allowed only when the document as a whole is at fault: the text is not JSON (syntax,
//!    truncation, trailing characters, nesting beyond 128 levels) or its top level is not an
//!    object (an array is serde's positional form, whose paths are indices);
//! 5. an accepted document builds a `World` with its step count, and its re-serialization parses
//!    back to the same scenario.

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, RngSeed, TestCaseError, TestRunner};
use serde::de::IgnoredAny;
use serde_json::{Map, Number, Value, json};
use shoal::sim::model::VehicleParams;
use shoal::sim::scenario::{Limits, Scenario, ScenarioError, parse_scenario, preset, preset_names};
use shoal::sim::world::World;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

// ---- Allocation accounting ----

/// The system allocator, counting the live bytes of each thread and their peak.
struct Counting;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn note(delta: isize) {
    // `try_with`: the thread's counters may already be gone while it exits.
    let _ = LIVE.try_with(|live| {
        let now = live.get() + delta;
        live.set(now);
        let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
    });
}

// SAFETY: every call is forwarded to `System` unchanged; the counters are const-initialized
// thread-locals without destructors, so counting never allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            note(layout.size() as isize);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            note(layout.size() as isize);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        note(-(layout.size() as isize));
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            note(new_size as isize - layout.size() as isize);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f` and returns its result with the peak heap growth [bytes] on this thread meanwhile.
fn measure_heap<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let start = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(start));
    let out = f();
    let peak = PEAK.with(Cell::get);
    (out, (peak - start).max(0) as usize)
}

// ---- Limits of the properties ----

/// Longest time one document may take (parse, validate twice, build, ten steps). Generous:
/// the slowest documents take milliseconds, but CI machines are shared.
const PER_DOCUMENT_LIMIT: Duration = Duration::from_secs(5);

/// A document still running after this long is a hang: the watchdog aborts the process.
const HANG_LIMIT: Duration = Duration::from_secs(60);

/// Largest heap growth allowed while one document of `len` bytes is handled.
fn alloc_limit(len: usize) -> usize {
    (16 << 20) + 64 * len
}

/// Steps taken in a world built from an accepted document.
const STEPS: u64 = 10;

// ---- Documents ----

/// A generated document: its text and the generator that made it.
#[derive(Clone)]
struct Doc {
    text: String,
}

impl fmt::Debug for Doc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const SHOW: usize = 4000;
        if self.text.len() <= SHOW {
            write!(f, "{:?}", self.text)
        } else {
            let mut end = SHOW;
            while !self.text.is_char_boundary(end) {
                end -= 1;
            }
            write!(f, "{:?}… ({} bytes in all)", &self.text[..end], self.text.len())
        }
    }
}

/// The presets as JSON values, and every key they use.
struct Corpus {
    presets: Vec<Value>,
    /// Object keys of the schema: the presets' keys, the optional fields they leave out, and
    /// the model's parameter names.
    keys: Vec<String>,
}

/// Fields of the schema that the presets leave out.
const EXTRA_KEYS: &[&str] = &[
    "record_every_s",
    "realtime_factor",
    "plant",
    "divergence",
    "max_speed_mps",
    "max_pitch_deg",
    "max_rate_dps",
    "sonar",
    "range_m",
    "azimuth_deg",
    "elevation_deg",
    "obstacles",
    "sphere",
    "cylinder",
    "box",
    "center_m",
    "radius_m",
    "z_min_m",
    "z_max_m",
    "min_m",
    "max_m",
    "trapped",
    "duration_s",
    "yaw_deg",
    "yaw_rate_dps",
    "rigid",
    "mode",
    "derivatives",
    "gain_schedule",
    "u_min_mps",
    "u_max_mps",
    "command_filter",
    "omega_radps",
    "zeta",
    "potential",
    "gains",
    "disturbances",
    "seed",
    "current",
    "velocity_mps",
    "random",
    "std_mps",
    "time_constant_s",
    "position_fix",
    "std_m",
    "acoustic_link",
    "period_s",
    "latency_s",
    "dead_reckoning",
    "initial_dispersion",
    "position_std_m",
    "attitude_std_deg",
    "velocity_std_mps",
];

/// Fields of a scenario's top level (a missing one is reported at its own name).
const ROOT_FIELDS: &[&str] = &[
    "name",
    "description",
    "duration_s",
    "dt_s",
    "record_every_s",
    "realtime_factor",
    "vehicles",
    "control",
    "structure",
    "obstacles",
    "sonar",
    "plant",
    "divergence",
    "disturbances",
];

/// Keys that are not field names: empty, path syntax, control characters, unicode.
const ODD_KEYS: &[&str] = &[
    "",
    "?",
    ".",
    "..",
    "a.b",
    "[0]",
    "vehicles[0]",
    "\u{1}",
    "\u{1}x\u{1}y",
    "\u{0}",
    "名前",
    "\u{1F600}",
    " name",
    "name ",
    "NAME",
    "kind",
    "\u{202E}emaN",
    "__proto__",
    "$ref",
];

fn corpus() -> &'static Corpus {
    static CORPUS: OnceLock<Corpus> = OnceLock::new();
    CORPUS.get_or_init(|| {
        let presets: Vec<Value> = preset_names()
            .iter()
            .map(|n| serde_json::to_value(preset(n).expect("a listed preset exists")))
            .collect::<Result<_, _>>()
            .expect("presets serialize");
        let mut keys: Vec<String> = EXTRA_KEYS.iter().map(|k| k.to_string()).collect();
        keys.extend(VehicleParams::names());
        for p in &presets {
            collect_keys(p, &mut keys);
        }
        keys.sort();
        keys.dedup();
        Corpus { presets, keys }
    })
}

fn collect_keys(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, v) in m {
                out.push(k.clone());
                collect_keys(v, out);
            }
        }
        Value::Array(a) => a.iter().for_each(|v| collect_keys(v, out)),
        _ => {}
    }
}

/// One step of a path into a JSON value.
#[derive(Debug, Clone)]
enum Step {
    Key(String),
    At(usize),
}

/// The path of every node of `v` (the root first), in document order.
fn nodes(v: &Value) -> Vec<Vec<Step>> {
    fn walk(v: &Value, path: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
        out.push(path.clone());
        match v {
            Value::Object(m) => {
                for (k, v) in m {
                    path.push(Step::Key(k.clone()));
                    walk(v, path, out);
                    path.pop();
                }
            }
            Value::Array(a) => {
                for (i, v) in a.iter().enumerate() {
                    path.push(Step::At(i));
                    walk(v, path, out);
                    path.pop();
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(v, &mut Vec::new(), &mut out);
    out
}

fn node_mut<'a>(v: &'a mut Value, path: &[Step]) -> Option<&'a mut Value> {
    path.iter().try_fold(v, |at, step| match (at, step) {
        (Value::Object(m), Step::Key(k)) => m.get_mut(k),
        (Value::Array(a), Step::At(i)) => a.get_mut(*i),
        _ => None,
    })
}

/// A placeholder value that `splice` replaces with raw text after serialization.
const HOLE: &str = "\u{0}shoal-fuzz-hole";

fn hole_value() -> Value {
    Value::String(HOLE.to_string())
}

/// Serializes `v` (pretty or compact) and replaces every hole with `raw`.
fn splice(v: &Value, pretty: bool, raw: &str) -> String {
    let text = if pretty { serde_json::to_string_pretty(v) } else { serde_json::to_string(v) }
        .expect("a JSON value serializes");
    let quoted = serde_json::to_string(HOLE).expect("a string serializes");
    if text.contains(&quoted) { text.replace(&quoted, raw) } else { text }
}

// ---- Value strategies ----

/// Numbers that sit on the edges of the checks and of f64.
const SPECIAL_F64: &[f64] = &[
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.5,
    1e308,
    -1e308,
    f64::MAX,
    f64::MIN,
    f64::MIN_POSITIVE,
    5e-324,
    -5e-324,
    1e-300,
    1e-9,
    1e7,
    1e16,
    9_007_199_254_740_993.0,
    89.999_999_999,
    90.0,
    -90.0,
    180.0,
    360.0,
    0.999_999_999_999,
    1.000_000_000_001,
    0.01,
    0.1,
    3600.0,
    1e300,
];

/// Integers on the edges of u64, i64 and f64's exact range.
const BIG_INTEGERS: &[u64] = &[u64::MAX, i64::MAX as u64, 1 << 53, (1 << 53) + 1];

/// Raw JSON (or not quite JSON) text spliced in where a value goes.
fn raw_token() -> BoxedStrategy<String> {
    prop_oneof![
        Just("NaN".to_string()),
        Just("-NaN".to_string()),
        Just("Infinity".to_string()),
        Just("-Infinity".to_string()),
        Just("inf".to_string()),
        Just("1e400".to_string()),
        Just("-1e400".to_string()),
        Just("1e-400".to_string()),
        Just("-0".to_string()),
        Just("-0.0".to_string()),
        Just("0e0".to_string()),
        Just("1E+2147483648".to_string()),
        Just("1e-2147483649".to_string()),
        Just("18446744073709551616".to_string()),
        Just("-9223372036854775809".to_string()),
        Just("123456789012345678901234567890".to_string()),
        Just("0x10".to_string()),
        Just("01".to_string()),
        Just(".5".to_string()),
        Just("1.".to_string()),
        Just("+1".to_string()),
        Just("tru".to_string()),
        Just("nul".to_string()),
        Just("\"\\ud800\"".to_string()),
        Just("\"\\udc00\\ud800\"".to_string()),
        Just("\"\\u0000\"".to_string()),
        Just("\"\\x41\"".to_string()),
        Just("\"\u{7f}\u{1}\"".to_string()),
        Just("'single'".to_string()),
        (1usize..400).prop_map(|n| "9".repeat(n)),
        (1usize..400).prop_map(|n| format!("0.{}1", "0".repeat(n))),
        (1usize..400).prop_map(|n| format!("1{}.0", "0".repeat(n))),
        (1usize..300).prop_map(|d| format!("{}{}", "[".repeat(d), "]".repeat(d))),
        (1usize..300).prop_map(|d| format!("{}1{}", "{\"a\":".repeat(d), "}".repeat(d))),
        (1usize..300).prop_map(|d| format!("{}0{}", "[".repeat(d), "]".repeat(d))),
        (1usize..200).prop_map(|d| "[".repeat(d)),
    ]
    .boxed()
}

fn odd_string() -> BoxedStrategy<String> {
    prop_oneof![
        Just(String::new()),
        Just("NaN".to_string()),
        Just("Infinity".to_string()),
        Just("-0".to_string()),
        Just("1e400".to_string()),
        Just("60".to_string()),
        Just("open_loop".to_string()),
        Just("formation".to_string()),
        Just("remus100".to_string()),
        Just("auto".to_string()),
        Just("six_dof".to_string()),
        Just("design_model".to_string()),
        Just("path_tracking".to_string()),
        Just("differentiated".to_string()),
        Just("command_filter".to_string()),
        Just("null".to_string()),
        Just("\u{1}x\u{1}y".to_string()),
        "\\PC{0,24}",
        ".{0,12}",
        (1usize..5000, any::<char>()).prop_map(|(n, c)| c.to_string().repeat(n)),
    ]
    .boxed()
}

fn number() -> BoxedStrategy<Value> {
    prop_oneof![
        prop::sample::select(SPECIAL_F64).prop_map(Value::from),
        any::<f64>().prop_map(Value::from),
        (-1e3f64..1e3).prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        prop::sample::select(BIG_INTEGERS).prop_map(Value::from),
        Just(Value::from(i64::MIN)),
    ]
    .boxed()
}

fn leaf() -> BoxedStrategy<Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        number(),
        odd_string().prop_map(Value::String),
    ]
    .boxed()
}

/// A key: mostly the schema's, sometimes odd, sometimes random.
fn key() -> BoxedStrategy<String> {
    let keys = corpus().keys.clone();
    prop_oneof![
        6 => prop::sample::select(keys),
        2 => prop::sample::select(ODD_KEYS).prop_map(str::to_string),
        1 => "\\PC{0,12}",
    ]
    .boxed()
}

fn any_json() -> BoxedStrategy<Value> {
    leaf()
        .prop_recursive(5, 64, 8, |inner| {
            prop_oneof![
                prop::collection::vec(inner.clone(), 0..8).prop_map(Value::Array),
                prop::collection::vec((key(), inner), 0..8)
                    .prop_map(|kv| Value::Object(kv.into_iter().collect())),
            ]
        })
        .boxed()
}

// ---- `mutate`: structural mutations of a preset ----

#[derive(Debug, Clone)]
enum KeyEdit {
    /// Another key of the schema (often valid elsewhere, or a duplicate here).
    Schema(String),
    /// An odd or random key.
    Odd(String),
    /// A typo of the key: a character dropped, doubled or its case changed.
    Typo(Index, u8),
}

#[derive(Debug, Clone)]
enum NumEdit {
    Scale(f64),
    Offset(f64),
    Set(Value),
    ToString,
}

#[derive(Debug, Clone)]
enum Mutation {
    Remove,
    Duplicate(usize),
    Rename(KeyEdit),
    Replace(Value),
    Number(NumEdit),
    Raw(String),
    Wrap(bool),
    Insert(String, Value),
    Graft(Index, Index),
    Empty,
}

fn mutation() -> BoxedStrategy<Mutation> {
    prop_oneof![
        3 => Just(Mutation::Remove),
        2 => (1usize..4).prop_map(Mutation::Duplicate),
        3 => prop_oneof![
            prop::sample::select(corpus().keys.clone()).prop_map(KeyEdit::Schema),
            prop_oneof![prop::sample::select(ODD_KEYS).prop_map(str::to_string), "\\PC{0,8}"]
                .prop_map(KeyEdit::Odd),
            (any::<Index>(), 0u8..3).prop_map(|(i, k)| KeyEdit::Typo(i, k)),
        ]
        .prop_map(Mutation::Rename),
        4 => any_json().prop_map(Mutation::Replace),
        5 => prop_oneof![
            (-3.0f64..3.0).prop_map(NumEdit::Scale),
            (-100.0f64..100.0).prop_map(NumEdit::Offset),
            number().prop_map(NumEdit::Set),
            Just(NumEdit::ToString),
        ]
        .prop_map(Mutation::Number),
        3 => raw_token().prop_map(Mutation::Raw),
        1 => any::<bool>().prop_map(Mutation::Wrap),
        3 => (key(), any_json()).prop_map(|(k, v)| Mutation::Insert(k, v)),
        2 => (any::<Index>(), any::<Index>()).prop_map(|(p, n)| Mutation::Graft(p, n)),
        1 => Just(Mutation::Empty),
    ]
    .boxed()
}

fn typo(key: &str, at: Index, kind: u8) -> String {
    let chars: Vec<char> = key.chars().collect();
    if chars.is_empty() {
        return "x".to_string();
    }
    let i = at.index(chars.len());
    let mut out = chars.clone();
    match kind {
        0 => {
            out.remove(i);
        }
        1 => out.insert(i, chars[i]),
        _ => out[i] = if chars[i].is_lowercase() { chars[i].to_ascii_uppercase() } else { 'x' },
    }
    out.into_iter().collect()
}

/// Applies `m` at the node `target` selects; returns raw text to splice for a hole, if any.
fn apply(doc: &mut Value, target: Index, m: &Mutation) -> Option<String> {
    let all = nodes(doc);
    let path = all[target.index(all.len())].clone();
    let (parent_path, last) = match path.split_last() {
        Some((last, parent)) => (parent.to_vec(), Some(last.clone())),
        None => (Vec::new(), None),
    };
    match m {
        Mutation::Remove | Mutation::Duplicate(_) | Mutation::Rename(_) => {
            let (Some(parent), Some(last)) = (node_mut(doc, &parent_path), last) else {
                return None;
            };
            match (parent, last, m) {
                (Value::Object(map), Step::Key(k), Mutation::Remove) => {
                    map.shift_remove(&k);
                }
                (Value::Array(a), Step::At(i), Mutation::Remove) => {
                    a.remove(i);
                }
                (Value::Object(map), Step::Key(k), Mutation::Duplicate(n)) => {
                    let v = map[&k].clone();
                    for j in 0..*n {
                        map.insert(format!("{k}{}", "_".repeat(j + 1)), v.clone());
                    }
                }
                (Value::Array(a), Step::At(i), Mutation::Duplicate(n)) => {
                    let v = a[i].clone();
                    for _ in 0..*n {
                        a.insert(i, v.clone());
                    }
                }
                (Value::Object(map), Step::Key(k), Mutation::Rename(edit)) => {
                    let new = match edit {
                        KeyEdit::Schema(s) | KeyEdit::Odd(s) => s.clone(),
                        KeyEdit::Typo(at, kind) => typo(&k, *at, *kind),
                    };
                    if let Some(v) = map.shift_remove(&k) {
                        map.insert(new, v);
                    }
                }
                _ => {}
            }
            None
        }
        Mutation::Replace(v) => {
            *node_mut(doc, &path)? = v.clone();
            None
        }
        Mutation::Number(edit) => {
            let node = node_mut(doc, &path)?;
            let x = node.as_f64();
            *node = match (edit, x) {
                (NumEdit::Scale(s), Some(x)) => Value::from(x * s),
                (NumEdit::Offset(o), Some(x)) => Value::from(x + o),
                (NumEdit::ToString, _) => Value::String(node.to_string()),
                (NumEdit::Set(v), _) => v.clone(),
                (_, None) => Value::from(0.0),
            };
            None
        }
        Mutation::Raw(raw) => {
            *node_mut(doc, &path)? = hole_value();
            Some(raw.clone())
        }
        Mutation::Wrap(array) => {
            let node = node_mut(doc, &path)?;
            let inner = node.take();
            *node = if *array { Value::Array(vec![inner]) } else { json!({ "value": inner }) };
            None
        }
        Mutation::Insert(k, v) => {
            let at = if node_mut(doc, &path)?.is_object() { &path } else { &parent_path };
            if let Some(Value::Object(map)) = node_mut(doc, at) {
                map.insert(k.clone(), v.clone());
            }
            None
        }
        Mutation::Graft(p, n) => {
            let c = corpus();
            let donor = &c.presets[p.index(c.presets.len())];
            let donor_nodes = nodes(donor);
            let mut d = donor.clone();
            let sub = node_mut(&mut d, &donor_nodes[n.index(donor_nodes.len())])?.take();
            *node_mut(doc, &path)? = sub;
            None
        }
        Mutation::Empty => {
            let node = node_mut(doc, &path)?;
            *node = match node {
                Value::Array(_) => json!([]),
                Value::Object(_) => json!({}),
                Value::String(_) => json!(""),
                _ => Value::Null,
            };
            None
        }
    }
}

fn preset_index() -> BoxedStrategy<usize> {
    (0..corpus().presets.len()).boxed()
}

fn mutate() -> BoxedStrategy<Doc> {
    (preset_index(), prop::collection::vec((any::<Index>(), mutation()), 1..7), any::<bool>())
        .prop_map(|(p, muts, pretty)| {
            let mut doc = corpus().presets[p].clone();
            let mut raw = None;
            for (target, m) in &muts {
                // One hole per document: later raw tokens overwrite the earlier one's text.
                if let Some(r) = apply(&mut doc, *target, m) {
                    raw = Some(r);
                }
            }
            Doc { text: splice(&doc, pretty, raw.as_deref().unwrap_or("null")) }
        })
        .boxed()
}

// ---- `text`: byte-level mutations of a preset's text ----

#[derive(Debug, Clone)]
enum TextEdit {
    Truncate(Index),
    Delete(Index, usize),
    Insert(Index, String),
    DuplicateSpan(Index, usize),
    DuplicateLine(Index),
    Swap(Index, Index),
    ReplaceNumber(Index, String),
}

const TOKENS: &[&str] = &[
    ",",
    ":",
    "{",
    "}",
    "[",
    "]",
    "\"",
    "\\",
    "\\u",
    "\u{0}",
    "\u{feff}",
    " ",
    "\n",
    "\t",
    "null",
    "true",
    "-",
    "+",
    "e",
    ".",
    "0",
    "1e400",
    "NaN",
    "/*",
    "//",
    "\"\":",
    ",,",
    "{}",
    "[]",
    "\u{1}",
    "é",
    "\u{10FFFF}",
];

fn text_edit() -> BoxedStrategy<TextEdit> {
    prop_oneof![
        1 => any::<Index>().prop_map(TextEdit::Truncate),
        2 => (any::<Index>(), 1usize..32).prop_map(|(i, n)| TextEdit::Delete(i, n)),
        3 => (
            any::<Index>(),
            prop_oneof![
                prop::sample::select(TOKENS).prop_map(str::to_string),
                any::<char>().prop_map(String::from),
                raw_token(),
            ]
        )
            .prop_map(|(i, t)| TextEdit::Insert(i, t)),
        2 => (any::<Index>(), 1usize..96).prop_map(|(i, n)| TextEdit::DuplicateSpan(i, n)),
        3 => any::<Index>().prop_map(TextEdit::DuplicateLine),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| TextEdit::Swap(a, b)),
        3 => (any::<Index>(), raw_token()).prop_map(|(i, t)| TextEdit::ReplaceNumber(i, t)),
    ]
    .boxed()
}

fn boundary(s: &str, mut i: usize) -> usize {
    i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn edit_text(s: &mut String, e: &TextEdit) {
    let len = s.len();
    match e {
        TextEdit::Truncate(at) => {
            let i = boundary(s, at.index(len + 1));
            s.truncate(i);
        }
        TextEdit::Delete(at, n) => {
            let a = boundary(s, at.index(len + 1));
            let b = boundary(s, a + n);
            s.replace_range(a..b, "");
        }
        TextEdit::Insert(at, t) => {
            let i = boundary(s, at.index(len + 1));
            s.insert_str(i, t);
        }
        TextEdit::DuplicateSpan(at, n) => {
            let a = boundary(s, at.index(len + 1));
            let b = boundary(s, a + n);
            let span = s[a..b].to_string();
            s.insert_str(b, &span);
        }
        TextEdit::DuplicateLine(at) => {
            let lines: Vec<&str> = s.split_inclusive('\n').collect();
            if lines.is_empty() {
                return;
            }
            let k = at.index(lines.len());
            let mut out = String::with_capacity(s.len() + lines[k].len());
            for (j, l) in lines.iter().enumerate() {
                out.push_str(l);
                if j == k {
                    out.push_str(l);
                }
            }
            *s = out;
        }
        TextEdit::Swap(a, b) => {
            let mut chars: Vec<char> = s.chars().collect();
            if chars.len() >= 2 {
                let (i, j) = (a.index(chars.len()), b.index(chars.len()));
                chars.swap(i, j);
                *s = chars.into_iter().collect();
            }
        }
        TextEdit::ReplaceNumber(at, t) => {
            // Number literals: maximal runs of number characters that start with a digit or `-`.
            let bytes = s.as_bytes();
            let mut spans = Vec::new();
            let mut i = 0;
            while i < bytes.len() {
                if bytes[i].is_ascii_digit() || bytes[i] == b'-' {
                    let start = i;
                    while i < bytes.len() && b"0123456789+-.eE".contains(&bytes[i]) {
                        i += 1;
                    }
                    spans.push((start, i));
                } else {
                    i += 1;
                }
            }
            if !spans.is_empty() {
                let (a, b) = spans[at.index(spans.len())];
                s.replace_range(a..b, t);
            }
        }
    }
}

fn text() -> BoxedStrategy<Doc> {
    (
        preset_index(),
        prop::collection::vec((any::<Index>(), mutation()), 0..3),
        any::<bool>(),
        prop::collection::vec(text_edit(), 1..5),
    )
        .prop_map(|(p, muts, pretty, edits)| {
            let mut doc = corpus().presets[p].clone();
            let mut raw = None;
            for (target, m) in &muts {
                if let Some(r) = apply(&mut doc, *target, m) {
                    raw = Some(r);
                }
            }
            let mut text = splice(&doc, pretty, raw.as_deref().unwrap_or("null"));
            for e in &edits {
                edit_text(&mut text, e);
            }
            Doc { text }
        })
        .boxed()
}

// ---- `random`: random JSON ----

fn random() -> BoxedStrategy<Doc> {
    let root_keys: Vec<String> = ROOT_FIELDS.iter().map(|k| k.to_string()).collect();
    let member = (
        prop_oneof![4 => prop::sample::select(root_keys), 1 => key()],
        prop_oneof![
            3 => any_json(),
            // The real value of this key in some preset, when there is one.
            2 => preset_index().prop_map(|p| Value::from(p as u64)).prop_map(|v| json!({"$preset": v})),
        ],
    );
    prop_oneof![
        5 => (prop::collection::vec(member, 0..14), any::<bool>()).prop_map(|(members, pretty)| {
            let mut map = Map::new();
            for (k, v) in members {
                let v = match v.get("$preset").and_then(Value::as_u64) {
                    Some(p) => corpus().presets[p as usize].get(&k).cloned().unwrap_or(Value::Null),
                    None => v,
                };
                map.insert(k, v);
            }
            Doc { text: splice(&Value::Object(map), pretty, "null") }
        }),
        1 => any_json().prop_map(|v| Doc { text: v.to_string() }),
    ]
    .boxed()
}

// ---- `perturb`: presets made different but often still valid ----

/// A small deterministic generator for the many draws of one perturbation (so that a case is
/// one shrinkable seed rather than hundreds of values).
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

fn perturb_numbers(v: &mut Value, rng: &mut SplitMix, p: f64) {
    match v {
        Value::Number(n) if rng.unit() < p => {
            let x = n.as_f64().unwrap_or(0.0);
            let r = rng.unit();
            let y = if r < 0.8 {
                x * rng.range(0.5, 1.5)
            } else if r < 0.9 {
                x + rng.range(-1.0, 1.0)
            } else if r < 0.95 {
                -x
            } else {
                0.0
            };
            if let Some(n) = Number::from_f64(y) {
                *v = Value::Number(n);
            }
        }
        Value::Array(a) => a.iter_mut().for_each(|v| perturb_numbers(v, rng, p)),
        Value::Object(m) => m.values_mut().for_each(|v| perturb_numbers(v, rng, p)),
        _ => {}
    }
}

fn random_obstacle(rng: &mut SplitMix) -> Value {
    let c = [rng.range(-100.0, 300.0), rng.range(-100.0, 100.0), rng.range(-10.0, 60.0)];
    match rng.next() % 3 {
        0 => json!({"sphere": {"center_m": c, "radius_m": rng.range(0.1, 20.0)}}),
        1 => {
            let top = rng.range(-10.0, 30.0);
            json!({"cylinder": {"center_m": [c[0], c[1]], "radius_m": rng.range(0.1, 10.0),
                                "z_min_m": top, "z_max_m": top + rng.range(0.1, 40.0)}})
        }
        _ => {
            let d = [rng.range(0.1, 20.0), rng.range(0.1, 20.0), rng.range(0.1, 20.0)];
            json!({"box": {"min_m": c, "max_m": [c[0] + d[0], c[1] + d[1], c[2] + d[2]]}})
        }
    }
}

fn perturb() -> BoxedStrategy<Doc> {
    (preset_index(), any::<u64>(), 1usize..13, 0usize..5, 0.0f64..0.4)
        .prop_map(|(p, seed, n_vehicles, n_obstacles, rate)| {
            let mut rng = SplitMix(seed);
            let mut doc = corpus().presets[p].clone();
            let formation = doc["control"]["kind"] == "formation";
            // Clone vehicles (and their leaders) to `n_vehicles`, offset sideways.
            if let Some(vehicles) = doc["vehicles"].as_array().cloned() {
                let leaders = doc["structure"]["leaders_m"].as_array().cloned();
                let mut vs = Vec::new();
                let mut ls = Vec::new();
                for i in 0..n_vehicles {
                    let mut v = vehicles[i % vehicles.len()].clone();
                    let dy = (i / vehicles.len()) as f64 * 12.0;
                    if let Some(y) = v["initial"]["position_m"][1].as_f64() {
                        v["initial"]["position_m"][1] = json!(y + dy);
                    }
                    vs.push(v);
                    if let Some(l) = &leaders {
                        let mut l = l[i % l.len()].clone();
                        if let Some(y) = l[1].as_f64() {
                            l[1] = json!(y + dy);
                        }
                        ls.push(l);
                    }
                }
                doc["vehicles"] = Value::Array(vs);
                if leaders.is_some() {
                    doc["structure"]["leaders_m"] = Value::Array(ls);
                }
            }
            if formation {
                let obstacles = doc
                    .as_object_mut()
                    .expect("a preset is an object")
                    .entry("obstacles")
                    .or_insert_with(|| json!([]));
                if let Some(list) = obstacles.as_array_mut() {
                    for _ in 0..n_obstacles {
                        list.push(random_obstacle(&mut rng));
                    }
                }
            }
            if rng.unit() < 0.5 {
                doc["disturbances"] = random_disturbances(&mut rng, formation);
            }
            perturb_numbers(&mut doc, &mut rng, rate);
            Doc { text: doc.to_string() }
        })
        .boxed()
}

/// A `disturbances` object with each part present at random, its numbers in plausible ranges
/// (the link's period and latency as multiples of 0.01 s, the presets' dt); `perturb_numbers`
/// then pushes some of them out of range.
fn random_disturbances(rng: &mut SplitMix, formation: bool) -> Value {
    let mut d = Map::new();
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.unit();
    d.insert("seed".into(), json!((u(0.0, 1e6)) as u64));
    if u(0.0, 1.0) < 0.6 {
        let mut current = json!({"velocity_mps": [u(-1.0, 1.0), u(-1.0, 1.0), u(-0.1, 0.1)]});
        if u(0.0, 1.0) < 0.5 {
            current["random"] = json!({"std_mps": [u(0.0, 0.2), u(0.0, 0.2), 0.0], "time_constant_s": u(1.0, 600.0)});
        }
        d.insert("current".into(), current);
    }
    if formation && u(0.0, 1.0) < 0.5 {
        d.insert("position_fix".into(), json!({"std_m": u(0.0, 2.0)}));
    }
    if formation && u(0.0, 1.0) < 0.5 {
        let period = (u(1.0, 200.0) as u64) as f64 * 0.01;
        let latency = (u(0.0, 300.0) as u64) as f64 * 0.01;
        let modes = ["ground_velocity", "water_velocity", "none"];
        let mode = modes[(u(0.0, 3.0) as usize).min(2)];
        d.insert(
            "acoustic_link".into(),
            json!({"period_s": period, "latency_s": latency, "dead_reckoning": mode}),
        );
    }
    if u(0.0, 1.0) < 0.5 {
        d.insert(
            "initial_dispersion".into(),
            json!({"position_std_m": [u(0.0, 3.0), u(0.0, 3.0), u(0.0, 1.0)],
                   "attitude_std_deg": [u(0.0, 5.0), u(0.0, 5.0), u(0.0, 20.0)],
                   "velocity_std_mps": [u(0.0, 0.3), 0.0, 0.0]}),
        );
    }
    Value::Object(d)
}

// ---- `hostile`: size attacks ----

/// Log-uniform sizes in [0, max]: most small, some huge.
fn size(max: usize) -> BoxedStrategy<usize> {
    let bits = usize::BITS - max.leading_zeros();
    (0..=bits)
        .prop_flat_map(move |b| {
            let hi = if b == 0 { 0 } else { (1usize << b).min(max) };
            (hi / 2)..=hi
        })
        .boxed()
}

#[derive(Debug, Clone)]
enum Attack {
    Vehicles(usize),
    Schedule(usize, bool),
    Params(usize, usize),
    Obstacles(usize),
    Motion(usize),
    LongString(Index, usize, char),
    Deep(Index, usize, bool),
    Digits(Index, usize),
}

fn attack() -> BoxedStrategy<Attack> {
    prop_oneof![
        size(700).prop_map(Attack::Vehicles),
        (size(20_000), any::<bool>()).prop_map(|(n, sorted)| Attack::Schedule(n, sorted)),
        (size(10_000), size(100)).prop_map(|(n, len)| Attack::Params(n, len)),
        size(2000).prop_map(Attack::Obstacles),
        size(5000).prop_map(Attack::Motion),
        (any::<Index>(), size(300_000), any::<char>())
            .prop_map(|(i, n, c)| Attack::LongString(i, n, c)),
        (any::<Index>(), size(50_000), any::<bool>()).prop_map(|(i, d, a)| Attack::Deep(i, d, a)),
        (any::<Index>(), size(100_000)).prop_map(|(i, n)| Attack::Digits(i, n)),
    ]
    .boxed()
}

/// Sets the member at `keys` (objects created on the way), unless a non-object is in the way
/// (an earlier attack may have replaced it).
fn put(doc: &mut Value, keys: &[&str], value: Value) {
    let Some((last, parents)) = keys.split_last() else { return };
    let mut at = doc;
    for k in parents {
        let Value::Object(map) = at else { return };
        at = map.entry(*k).or_insert_with(|| json!({}));
    }
    if let Value::Object(map) = at {
        map.insert(last.to_string(), value);
    }
}

/// Applies `a` to `doc`; returns raw text for a hole, if any.
fn attack_doc(doc: &mut Value, a: &Attack) -> Option<String> {
    match a {
        Attack::Vehicles(n) => {
            let one = doc["vehicles"][0].clone();
            put(doc, &["vehicles"], Value::Array(vec![one; *n]));
            if doc["structure"]["leaders_m"].is_array() {
                let l = doc["structure"]["leaders_m"][0].clone();
                put(doc, &["structure", "leaders_m"], Value::Array(vec![l; *n]));
            }
            None
        }
        Attack::Schedule(n, sorted) => {
            let entries: Vec<Value> = (0..*n)
                .map(|i| {
                    let t = if *sorted { i as f64 * 0.5 } else { ((i * 7919) % (n + 1)) as f64 };
                    json!({"from_s": t, "thrust_n": 3.86, "rudder_deg": (i % 21) as f64 - 10.0})
                })
                .collect();
            put(doc, &["control"], json!({"kind": "open_loop", "schedule": entries}));
            if let Some(m) = doc.as_object_mut() {
                m.shift_remove("structure");
                m.shift_remove("obstacles");
            }
            None
        }
        Attack::Params(n, len) => {
            let names = VehicleParams::names();
            let params: Map<String, Value> = (0..*n)
                .map(|i| {
                    let k = if i % 3 == 0 {
                        names[i % names.len()].clone()
                    } else {
                        format!("p{i}{}", "x".repeat(*len))
                    };
                    (k, json!(i as f64))
                })
                .collect();
            // (An earlier attack may have left no vehicle.)
            if let Some(v) = doc.pointer_mut("/vehicles/0").filter(|v| v.is_object()) {
                v["params"] = Value::Object(params);
            }
            None
        }
        Attack::Obstacles(n) => {
            let mut rng = SplitMix(*n as u64);
            let list = (0..*n).map(|_| random_obstacle(&mut rng)).collect();
            put(doc, &["obstacles"], Value::Array(list));
            None
        }
        Attack::Motion(n) => {
            let segs: Vec<Value> = (0..*n)
                .map(|i| json!({"from_s": i as f64 * 0.1, "speed_mps": 3.0, "yaw_rate_dps": 1.0}))
                .collect();
            put(doc, &["structure", "motion"], Value::Array(segs));
            None
        }
        Attack::LongString(at, n, c) => {
            let all = nodes(doc);
            let path = &all[at.index(all.len())];
            *node_mut(doc, path)? = Value::String(c.to_string().repeat(*n));
            None
        }
        Attack::Deep(at, depth, array) => {
            let all = nodes(doc);
            let path = &all[at.index(all.len())];
            *node_mut(doc, path)? = hole_value();
            Some(if *array {
                format!("{}{}", "[".repeat(*depth), "]".repeat(*depth))
            } else {
                format!("{}1{}", "{\"a\":".repeat(*depth), "}".repeat(*depth))
            })
        }
        Attack::Digits(at, n) => {
            let all = nodes(doc);
            let path = &all[at.index(all.len())];
            *node_mut(doc, path)? = hole_value();
            Some(format!("1{}", "0".repeat(*n)))
        }
    }
}

fn hostile() -> BoxedStrategy<Doc> {
    (preset_index(), prop::collection::vec(attack(), 1..3))
        .prop_map(|(p, mut attacks)| {
            // Vehicles first: cloned after the others, they would multiply their sizes.
            attacks.sort_by_key(|a| !matches!(a, Attack::Vehicles(_)));
            let mut doc = corpus().presets[p].clone();
            let mut raw = None;
            for a in &attacks {
                if let Some(r) = attack_doc(&mut doc, a) {
                    raw = Some(r);
                }
            }
            Doc { text: splice(&doc, false, raw.as_deref().unwrap_or("null")) }
        })
        .boxed()
}

// ---- The properties ----

/// What the text is as JSON, for the rule on `(root)`.
enum Shape {
    /// Not JSON at all (serde_json refuses it whatever the type).
    NotJson,
    /// JSON, but not an object at the top.
    NotObject,
    /// A JSON object with these keys.
    Object(Vec<String>),
}

fn shape(text: &str) -> Shape {
    if serde_json::from_str::<IgnoredAny>(text).is_err() {
        return Shape::NotJson;
    }
    match serde_json::from_str::<Map<String, Value>>(text) {
        Ok(m) => Shape::Object(m.keys().cloned().collect()),
        // An object whose values do not all fit a `Value` (e.g. 1e400): its keys alone.
        Err(_) => {
            match serde_json::from_str::<std::collections::BTreeMap<String, IgnoredAny>>(text) {
                Ok(m) => Shape::Object(m.into_keys().collect()),
                Err(_) => Shape::NotObject,
            }
        }
    }
}

/// Whether `path` starts with the object key `key` as a whole segment: bare if it is a plain
/// name (letters, digits, `_`), else quoted as `["key"]` (JSON-escaped).
fn starts_with_key(path: &str, key: &str) -> bool {
    let plain = !key.is_empty() && key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    let shown = if plain {
        key.to_string()
    } else {
        format!("[{}]", serde_json::to_string(key).expect("a string serializes"))
    };
    path.strip_prefix(&shown)
        .is_some_and(|rest| rest.is_empty() || rest.starts_with('.') || rest.starts_with('['))
}

/// Checks the problems of a refusal (property 4).
fn check_refusal(e: &ScenarioError, shape: &Shape, stage: &str) -> Result<(), TestCaseError> {
    prop_assert!(!e.errors.is_empty(), "{stage}: a refusal without problems");
    for p in &e.errors {
        prop_assert!(!p.path.is_empty(), "{stage}: empty path in {p:?}");
        prop_assert!(!p.message.trim().is_empty(), "{stage}: empty message in {p:?}");
        prop_assert!(
            !p.path.contains('?') || p.path.contains('"'),
            "{stage}: placeholder segment in {p:?}"
        );
        prop_assert!(!p.path.contains('\u{1}'), "{stage}: nested-path mark leaked into {p:?}");
        if let Shape::Object(keys) = shape {
            prop_assert!(
                p.path != "(root)",
                "{stage}: `(root)` for a JSON object (the problem names no field): {p:?}"
            );
            let named = keys.iter().any(|k| starts_with_key(&p.path, k))
                || ROOT_FIELDS.iter().any(|k| starts_with_key(&p.path, k));
            prop_assert!(named, "{stage}: the path names no field of the document: {p:?}");
        }
    }
    Ok(())
}

/// The outcome of one document.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    ParseError,
    Invalid,
    Accepted,
}

/// The properties for one document; the outcome, or why a property failed.
fn check_document(text: &str) -> Result<Outcome, TestCaseError> {
    let limits = Limits::default();
    let parsed = parse_scenario(text);
    let scenario = match parsed {
        Err(e) => {
            check_refusal(&e, &shape(text), "parse")?;
            return Ok(Outcome::ParseError);
        }
        Ok(s) => s,
    };
    let tiny = Limits { max_steps: 1000, max_vehicles: 2 };
    if let Err(e) = scenario.validate(&tiny) {
        check_refusal(&e, &shape(text), "validate (tiny limits)")?;
    }
    let validated = scenario.validate(&limits);
    let built = World::new(&scenario, &limits);
    match (validated, built) {
        (Err(e), Err(w)) => {
            check_refusal(&e, &shape(text), "validate")?;
            prop_assert_eq!(e, w, "World::new refuses differently from validate");
            Ok(Outcome::Invalid)
        }
        (Ok(()), Ok(mut world)) => {
            check_world(&scenario, &mut world, &limits)?;
            Ok(Outcome::Accepted)
        }
        (Ok(()), Err(e)) => Err(TestCaseError::fail(format!("valid, but World::new: {e}"))),
        (Err(e), Ok(_)) => Err(TestCaseError::fail(format!("invalid ({e}), but a world built"))),
    }
}

/// Property 5 for an accepted scenario and its world.
fn check_world(
    scenario: &Scenario,
    world: &mut World,
    limits: &Limits,
) -> Result<(), TestCaseError> {
    prop_assert_eq!(world.n_steps(), scenario.n_steps());
    prop_assert!(world.n_steps() <= limits.max_steps, "{} steps", world.n_steps());
    prop_assert!(world.n_vehicles() <= limits.max_vehicles);
    prop_assert!(world.record_every_steps() >= 1);
    for _ in 0..STEPS.min(world.n_steps()) {
        if world.step().is_err() {
            break; // diverged: a legitimate end of a run
        }
    }
    let _ = world.summary();
    let again = parse_scenario(&scenario.to_json_pretty())
        .map_err(|e| TestCaseError::fail(format!("re-serialized document refused: {e}")))?;
    prop_assert_eq!(&again, scenario, "the document does not round-trip");
    Ok(())
}

// ---- The runner ----

/// The document being handled, for the watchdog.
struct Current {
    started: Mutex<Option<(Instant, Arc<str>)>>,
    done: AtomicBool,
}

/// Aborts the process if a document takes longer than [`HANG_LIMIT`], after writing it out.
fn watchdog(name: &'static str, current: Arc<Current>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while !current.done.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(250));
            let hung = match &*current.started.lock().unwrap_or_else(|e| e.into_inner()) {
                Some((t, doc)) if t.elapsed() > HANG_LIMIT => Some(doc.clone()),
                _ => None,
            };
            if let Some(doc) = hung {
                let file = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
                    .join(format!("fuzz-hang-{name}.json"));
                let _ = std::fs::write(&file, doc.as_bytes());
                eprintln!(
                    "fuzz[{name}]: a document has run for more than {HANG_LIMIT:?}; it is in {}",
                    file.display()
                );
                std::process::abort();
            }
        }
    })
}

#[derive(Default)]
struct Tally {
    tried: Cell<u64>,
    parse_errors: Cell<u64>,
    invalid: Cell<u64>,
    accepted: Cell<u64>,
    slowest: Cell<Duration>,
    /// The slowest document and its outcome (written out at the end, for inspection).
    slowest_doc: std::cell::RefCell<(String, Option<Outcome>)>,
    /// Time spent in the properties (the rest is generation).
    checking: Cell<Duration>,
    peak_bytes: Cell<usize>,
    /// Largest heap growth per byte of document, among documents over 4 KiB.
    peak_ratio: Cell<f64>,
    bytes: Cell<u64>,
}

fn bump(c: &Cell<u64>) {
    c.set(c.get() + 1);
}

struct Generator {
    name: &'static str,
    weight: u64,
    make: fn() -> BoxedStrategy<Doc>,
}

const GENERATORS: &[Generator] = &[
    Generator { name: "mutate", weight: 36, make: mutate },
    Generator { name: "text", weight: 24, make: text },
    Generator { name: "random", weight: 15, make: random },
    Generator { name: "perturb", weight: 20, make: perturb },
    Generator { name: "hostile", weight: 5, make: hostile },
];

fn env_u64(name: &str) -> Option<u64> {
    std::env::var(name).ok().map(|v| {
        v.trim().replace('_', "").parse().unwrap_or_else(|_| panic!("{name}={v} is not a number"))
    })
}

fn seed() -> u64 {
    match std::env::var("SHOAL_FUZZ_SEED").as_deref() {
        Err(_) => 0x5EED_5A0A_u64,
        Ok("random") => {
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(1);
            nanos ^ (u64::from(std::process::id()) << 32)
        }
        Ok(s) => s.parse().unwrap_or_else(|_| panic!("SHOAL_FUZZ_SEED={s} is not a u64")),
    }
}

/// Runs `cases` documents of generator `g`; prints its line; returns (tried, accepted).
fn run_generator(g: &Generator, cases: u64, seed: u64) -> (u64, u64) {
    let config = Config {
        cases: u32::try_from(cases).expect("at most 4 billion cases per generator"),
        failure_persistence: None,
        max_shrink_iters: 4096,
        max_shrink_time: 120_000,
        rng_seed: RngSeed::Fixed(seed ^ fxhash(g.name)),
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    let strategy = (g.make)();
    let tally = Tally::default();
    let current = Arc::new(Current { started: Mutex::new(None), done: AtomicBool::new(false) });
    let dog = watchdog(g.name, current.clone());
    let wall = Instant::now();
    let result = runner.run(&strategy, |doc: Doc| {
        let len = doc.text.len();
        bump(&tally.tried);
        tally.bytes.set(tally.bytes.get() + len as u64);
        *current.started.lock().unwrap_or_else(|e| e.into_inner()) =
            Some((Instant::now(), Arc::from(doc.text.as_str())));
        let t0 = Instant::now();
        let (outcome, heap) = measure_heap(|| check_document(&doc.text));
        let took = t0.elapsed();
        *current.started.lock().unwrap_or_else(|e| e.into_inner()) = None;
        let outcome = outcome?;
        match outcome {
            Outcome::ParseError => bump(&tally.parse_errors),
            Outcome::Invalid => bump(&tally.invalid),
            Outcome::Accepted => bump(&tally.accepted),
        }
        tally.checking.set(tally.checking.get() + took);
        if took > tally.slowest.get() {
            tally.slowest.set(took);
            *tally.slowest_doc.borrow_mut() = (doc.text.clone(), Some(outcome));
        }
        tally.peak_bytes.set(tally.peak_bytes.get().max(heap));
        if len > 4096 {
            tally.peak_ratio.set(tally.peak_ratio.get().max(heap as f64 / len as f64));
        }
        prop_assert!(
            took <= PER_DOCUMENT_LIMIT,
            "{len}-byte document took {took:?} (limit {PER_DOCUMENT_LIMIT:?}), outcome {outcome:?}"
        );
        prop_assert!(
            heap <= alloc_limit(len),
            "{len}-byte document grew the heap by {heap} bytes (limit {})",
            alloc_limit(len)
        );
        Ok(())
    });
    current.done.store(true, Ordering::Relaxed);
    let _ = dog.join();
    if let Err(e) = result {
        let file = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("fuzz-failure-{}.txt", g.name));
        let _ = std::fs::write(&file, format!("{e}"));
        if let proptest::test_runner::TestError::Fail(_, doc) = &e {
            let _ = std::fs::write(file.with_extension("json"), &doc.text);
        }
        panic!(
            "fuzz[{}]: {e}\n(the report is also in {}, the document in {})",
            g.name,
            file.display(),
            file.with_extension("json").display()
        );
    }
    let rejected = tally.parse_errors.get() + tally.invalid.get();
    let (slow_text, slow_outcome) = tally.slowest_doc.take();
    let slow_file = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("fuzz-slowest-{}.json", g.name));
    let _ = std::fs::write(&slow_file, &slow_text);
    println!(
        "fuzz[{}]: {} documents ({:.1} MB), {} accepted, {} rejected ({} at parsing, {} at \
         validation); slowest {:.2?} ({} bytes, {:?}), peak heap growth {:.2} MiB (at most \
         {:.1} bytes per byte of a document over 4 KiB); {:.1} s ({:.1} s checking)",
        g.name,
        tally.tried.get(),
        tally.bytes.get() as f64 / 1e6,
        tally.accepted.get(),
        rejected,
        tally.parse_errors.get(),
        tally.invalid.get(),
        tally.slowest.get(),
        slow_text.len(),
        slow_outcome,
        tally.peak_bytes.get() as f64 / (1 << 20) as f64,
        tally.peak_ratio.get(),
        wall.elapsed().as_secs_f64(),
        tally.checking.get().as_secs_f64(),
    );
    (tally.tried.get(), tally.accepted.get())
}

/// FNV-1a, to give each generator its own stream from one seed.
fn fxhash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x1000_0000_01b3))
}

#[test]
fn generated_documents_never_panic_hang_or_blow_up_and_refusals_name_a_field() {
    let total = env_u64("SHOAL_FUZZ_CASES").unwrap_or(2000).max(1);
    let only = std::env::var("SHOAL_FUZZ_ONLY").ok();
    let selected: Vec<&Generator> = GENERATORS
        .iter()
        .filter(|g| only.as_deref().is_none_or(|o| o.split(',').any(|n| n.trim() == g.name)))
        .collect();
    assert!(!selected.is_empty(), "SHOAL_FUZZ_ONLY={only:?} selects no generator");
    let weights: u64 = selected.iter().map(|g| g.weight).sum();
    let seed = seed();
    println!("fuzz: {total} documents, seed {seed}, generators {:?}", {
        selected.iter().map(|g| g.name).collect::<Vec<_>>()
    });
    let wall = Instant::now();
    let (mut tried, mut accepted) = (0, 0);
    let mut left = total;
    for (k, g) in selected.iter().enumerate() {
        let share =
            if k + 1 == selected.len() { left } else { (total * g.weight / weights).min(left) };
        left -= share;
        if share == 0 {
            continue;
        }
        let (t, a) = run_generator(g, share, seed);
        tried += t;
        accepted += a;
    }
    println!(
        "fuzz: {tried} documents tried, {accepted} accepted, {} rejected, 0 failures \
         (seed {seed}, {:.1} s)",
        tried - accepted,
        wall.elapsed().as_secs_f64()
    );
    assert!(tried >= total, "only {tried} of {total} documents were tried");
}

// ---- Deterministic checks ----

/// Constructing a world allocates for its vehicles and obstacles, never per step: a run at the
/// step cap costs no more to build than a one-second run.
#[test]
fn building_a_world_does_not_allocate_per_step() {
    let limits = Limits::default();
    for name in preset_names() {
        let mut short = preset(name).expect("a listed preset exists");
        short.duration_s = short.dt_s;
        let mut long = short.clone();
        long.duration_s = short.dt_s * limits.max_steps as f64;
        assert_eq!(long.n_steps(), limits.max_steps, "{name}");
        let (w_short, heap_short) = measure_heap(|| World::new(&short, &limits).map(drop));
        let (w_long, heap_long) = measure_heap(|| World::new(&long, &limits).map(drop));
        w_short.expect("the short run builds");
        w_long.expect("the long run builds");
        assert!(
            heap_long <= heap_short + 4096,
            "{name}: {heap_long} bytes for {} steps, {heap_short} for one",
            limits.max_steps
        );
    }
}

/// The documents behind the bugs the fuzzer found are refused, in time, with a field's path.
#[test]
fn the_documents_the_fuzzer_found_stay_fixed() {
    let value = |name: &str| serde_json::to_value(preset(name).expect("a preset")).expect("JSON");
    // An empty key at the root was reported at `(root)`.
    let mut empty_key = value("remus-turn");
    empty_key[""] = json!(1);
    // ζ = 1e62 made World::new loop forever in the command filter's matrix exponential.
    let mut zeta = value("paper-as-printed");
    zeta["control"]["command_filter"]["zeta"] = json!(1e62);
    // 128 vehicles × 30 813 motion segments grew the heap by 136 MB.
    let mut segments = value("paper-fig1");
    let (vehicle, leader) =
        (segments["vehicles"][0].clone(), segments["structure"]["leaders_m"][0].clone());
    segments["vehicles"] = Value::Array(vec![vehicle; 128]);
    segments["structure"]["leaders_m"] = Value::Array(vec![leader; 128]);
    segments["structure"]["motion"] = (0..30_813)
        .map(|i| json!({"from_s": f64::from(i) * 0.1, "speed_mps": 3.0, "yaw_rate_dps": 1.0}))
        .collect();
    for (what, doc, path) in [
        ("empty key", empty_key, "[\"\"]"),
        ("huge ζ", zeta, "control.command_filter.zeta"),
        ("many segments", segments, "structure.motion"),
    ] {
        let text = doc.to_string();
        let t0 = Instant::now();
        let (outcome, heap) = measure_heap(|| check_document(&text));
        let took = t0.elapsed();
        let outcome = outcome.unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_ne!(outcome, Outcome::Accepted, "{what}");
        assert!(took <= PER_DOCUMENT_LIMIT, "{what}: {took:?}");
        assert!(heap <= alloc_limit(text.len()), "{what}: {heap} bytes");
        let errors = match parse_scenario(&text) {
            Err(e) => e.errors,
            Ok(s) => s.validate(&Limits::default()).expect_err("refused").errors,
        };
        assert!(errors.iter().any(|e| e.path == path), "{what}: {errors:?}");
    }
}

/// The generators do reach every outcome (a generator that only ever made syntax errors would
/// test little): checked on a fixed seed.
#[test]
fn the_generators_reach_every_outcome() {
    let mut runner = TestRunner::new(Config {
        rng_seed: RngSeed::Fixed(7),
        failure_persistence: None,
        ..Config::default()
    });
    for g in GENERATORS {
        let strategy = (g.make)();
        let mut seen = Vec::new();
        for _ in 0..400 {
            let doc = strategy.new_tree(&mut runner).expect("a document").current();
            if let Ok(o) = check_document(&doc.text) {
                seen.push(o);
            }
        }
        let count = |o| seen.iter().filter(|&&x| x == o).count();
        let (parse, invalid, accepted) =
            (count(Outcome::ParseError), count(Outcome::Invalid), count(Outcome::Accepted));
        let figures =
            format!("{}: {parse} parse errors, {invalid} invalid, {accepted} accepted", g.name);
        match g.name {
            "mutate" => assert!(parse > 0 && invalid > 0 && accepted > 0, "{figures}"),
            "text" | "random" => assert!(parse > 0, "{figures}"),
            "perturb" => assert!(accepted > 40, "{figures}"),
            _ => assert!(parse + invalid > 0, "{figures}"),
        }
    }
}
