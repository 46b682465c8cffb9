//! Parsing a scenario document from JSON text, with the JSON path of every type error.

use super::{FieldError, Scenario, ScenarioError};
use crate::sim::control::{NESTED_PATH_MARK, format_path};

/// Parses a document (no range checks: see [`Scenario::validate`]). Syntax errors, wrong
/// types, missing and unknown fields are reported with their JSON path.
pub fn parse_scenario(json: &str) -> Result<Scenario, ScenarioError> {
    let mut de = serde_json::Deserializer::from_str(json);
    let scenario: Scenario =
        serde_path_to_error::deserialize(&mut de).map_err(|e| path_error(e.path(), e.inner()))?;
    de.end().map_err(|e| ScenarioError::single("(root)", e.to_string()))?;
    Ok(scenario)
}

fn path_error(path: &serde_path_to_error::Path, inner: &serde_json::Error) -> ScenarioError {
    let outer = format_path(path);
    let message = inner.to_string();
    // An error from inside a `control` variant carries its own path (see control::nested),
    // already formatted, so it cannot hold the mark: the second mark ends it.
    let mut parts = message.splitn(3, NESTED_PATH_MARK);
    if let (Some(""), Some(inner_path), Some(rest)) = (parts.next(), parts.next(), parts.next()) {
        let joined = match (outer.as_str(), inner_path) {
            (o, "(root)") => o.to_string(),
            ("(root)", i) => i.to_string(),
            (o, i) if i.starts_with('[') => format!("{o}{i}"),
            (o, i) => format!("{o}.{i}"),
        };
        return ScenarioError { errors: vec![FieldError::new(name_the_field(joined, rest), rest)] };
    }
    ScenarioError { errors: vec![FieldError::new(name_the_field(outer, &message), message)] }
}

/// The path of a "missing field `x`" or "duplicate field `x`" error, which serde raises at the
/// parent object: the field's own path.
pub(crate) fn name_the_field(parent: String, message: &str) -> String {
    let field = ["missing field `", "duplicate field `"]
        .iter()
        .find_map(|prefix| message.strip_prefix(prefix))
        .and_then(|rest| rest.split('`').next());
    match field {
        Some(f) if parent == "(root)" => f.to_string(),
        Some(f) => format!("{parent}.{f}"),
        None => parent,
    }
}
