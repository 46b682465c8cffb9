//! Controllers: what turns the vehicles' states into thrust and fin commands.
//!
//! `control.kind` selects one: `open_loop` (a schedule) or `formation` (the paper's
//! controller). Parsing keeps the JSON path of errors inside the chosen kind.

pub mod autopilot;
mod command_filter;
pub mod external;
pub mod formation;
mod open_loop;
pub mod potential;

pub use autopilot::{Autopilot, AutopilotGains, Lateral, Setpoint, Vertical};
pub use command_filter::CommandFilter;
pub use external::{
    AutopilotSchedule, CommandError, External, Level, OnTimeout, SetpointEntry, VehicleCommand,
};
pub use formation::{Formation, Gains, LeaderMotion, Mode, wrap_angle};
pub(crate) use open_loop::starts_by;
pub use open_loop::{OpenLoop, OpenLoopEntry};
pub use potential::Potential;

use serde::de::{self, Deserializer};
use serde::{Deserialize, Serialize, Serializer};

/// The `control` object of a scenario, chosen by its `kind`.
#[derive(Debug, Clone, PartialEq)]
pub enum Control {
    /// `"kind": "open_loop"`.
    OpenLoop(OpenLoop),
    /// `"kind": "formation"`: the paper's controller.
    Formation(Box<Formation>),
    /// `"kind": "external"`: commands from a controller outside the process.
    External(Box<External>),
    /// `"kind": "autopilot"`: a schedule of set-points flown by the autopilot.
    Autopilot(Box<AutopilotSchedule>),
}

/// Names `control.kind` accepts.
pub const CONTROL_KINDS: &[&str] = &["open_loop", "formation", "external", "autopilot"];

/// Marks an error raised inside a `control` variant, so that the scenario parser can join
/// the inner JSON path to the outer one: `\u{1}inner.path\u{1}message`.
pub(crate) const NESTED_PATH_MARK: char = '\u{1}';

fn nested<E: de::Error>(path: impl std::fmt::Display, msg: impl std::fmt::Display) -> E {
    E::custom(format!("{NESTED_PATH_MARK}{path}{NESTED_PATH_MARK}{msg}"))
}

fn variant<T: for<'a> Deserialize<'a>, E: de::Error>(rest: serde_json::Value) -> Result<T, E> {
    serde_path_to_error::deserialize(rest).map_err(|e| nested(format_path(e.path()), e.inner()))
}

/// A serde_path_to_error path as error messages print it: `vehicles[1].initial.position_m`,
/// `(root)` for the document itself. A key that is not a plain name (letters, digits, `_`) is
/// written `["key"]`, JSON-escaped, so that every path names its field unambiguously: printed
/// bare, a key `""` would read as the root, `?` as serde_path_to_error's placeholder, `a.b` as
/// two fields, and one holding [`NESTED_PATH_MARK`] would break the nested-path message.
/// Unknown segments (`?`: a syntax error left the key unknown) are left out.
pub(crate) fn format_path(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for segment in path {
        match segment {
            Segment::Seq { index } => out.push_str(&format!("[{index}]")),
            Segment::Map { key } | Segment::Enum { variant: key } => push_key(&mut out, key),
            Segment::Unknown => {}
        }
    }
    if out.is_empty() { "(root)".to_string() } else { out }
}

/// Appends the object key `key` to the path `out` (see [`format_path`]).
pub(crate) fn push_key(out: &mut String, key: &str) {
    let plain = !key.is_empty() && key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if plain {
        if !out.is_empty() {
            out.push('.');
        }
        out.push_str(key);
    } else {
        out.push('[');
        out.push_str(&serde_json::to_string(key).unwrap_or_default());
        out.push(']');
    }
}

impl<'de> Deserialize<'de> for Control {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut map = serde_json::Map::<String, serde_json::Value>::deserialize(d)?;
        let kind = match map.remove("kind") {
            Some(serde_json::Value::String(s)) => s,
            Some(_) => return Err(nested("kind", "expected a string")),
            None => return Err(de::Error::missing_field("kind")),
        };
        let rest = serde_json::Value::Object(map);
        match kind.as_str() {
            "open_loop" => variant(rest).map(Control::OpenLoop),
            "formation" => variant(rest).map(|f| Control::Formation(Box::new(f))),
            "external" => variant(rest).map(|e| Control::External(Box::new(e))),
            "autopilot" => variant(rest).map(|a| Control::Autopilot(Box::new(a))),
            other => Err(nested(
                "kind",
                format!("unknown kind `{other}`, expected one of {}", CONTROL_KINDS.join(", ")),
            )),
        }
    }
}

impl Serialize for Control {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let (kind, body) = match self {
            Control::OpenLoop(ol) => ("open_loop", serde_json::to_value(ol)),
            Control::Formation(f) => ("formation", serde_json::to_value(f)),
            Control::External(e) => ("external", serde_json::to_value(e)),
            Control::Autopilot(a) => ("autopilot", serde_json::to_value(a)),
        };
        let mut body = match body {
            Ok(serde_json::Value::Object(m)) => m,
            _ => return Err(serde::ser::Error::custom("control did not serialize to an object")),
        };
        let mut out = serde_json::Map::new();
        out.insert("kind".into(), kind.into());
        out.append(&mut body);
        out.serialize(s)
    }
}
