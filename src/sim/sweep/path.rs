//! JSON paths into a scenario document: `control.gains.k_R`, `vehicles[1].initial.position_m[0]`,
//! and `[*]` for every element of an array (`vehicles[*].params.fin_limit_deg`).
//!
//! The same spelling as the paths of validation errors, so a path copied from an error message
//! names the field it complains about.

use serde_json::Value;
use std::fmt;

/// One step of a path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Segment {
    /// An object member.
    Key(String),
    /// An array element.
    Index(usize),
    /// Every element of an array.
    Each,
}

/// A parsed path, possibly with `[*]` wildcards.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonPath {
    segments: Vec<Segment>,
}

impl JsonPath {
    /// Parses `a.b[2].c[*]`. Keys are runs of letters, digits, `_` and `-`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut segments = Vec::new();
        let mut rest = text;
        let mut expect_key = true;
        while !rest.is_empty() {
            if let Some(after) = rest.strip_prefix('[') {
                let close = after.find(']').ok_or("an index `[` is not closed")?;
                let inner = &after[..close];
                segments.push(match inner {
                    "*" => Segment::Each,
                    _ => Segment::Index(
                        inner
                            .parse()
                            .map_err(|_| format!("`[{inner}]` is not an index or `[*]`"))?,
                    ),
                });
                rest = &after[close + 1..];
                expect_key = false;
                continue;
            }
            if !expect_key {
                rest = rest
                    .strip_prefix('.')
                    .ok_or_else(|| format!("expected `.` or `[` before `{rest}`"))?;
            }
            let end = rest.find(['.', '[']).unwrap_or(rest.len());
            let key = &rest[..end];
            if key.is_empty()
                || !key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return Err(format!("`{key}` is not a field name"));
            }
            segments.push(Segment::Key(key.to_string()));
            rest = &rest[end..];
            expect_key = false;
        }
        if segments.is_empty() {
            return Err("the path is empty".into());
        }
        Ok(Self { segments })
    }

    /// Whether the path has a `[*]`.
    pub fn has_wildcard(&self) -> bool {
        self.segments.contains(&Segment::Each)
    }

    /// The concrete paths this one stands for in `doc`: `[*]` replaced by every index of the
    /// array there. Fails, naming the first segment that does not resolve, if an index is out of
    /// range, a `[*]` is not on an array, or a key is missing — except the last key, which may
    /// be absent in an object (the field then takes the value given; an optional gain, say).
    pub fn expand(&self, doc: &Value) -> Result<Vec<JsonPath>, String> {
        let mut out = Vec::new();
        expand_into(&self.segments, 0, doc, &mut Vec::new(), &mut out)?;
        Ok(out)
    }

    /// The value at this (concrete) path, if present.
    pub fn get<'a>(&self, doc: &'a Value) -> Option<&'a Value> {
        self.segments.iter().try_fold(doc, |v, seg| match seg {
            Segment::Key(k) => v.get(k.as_str()),
            Segment::Index(i) => v.get(*i),
            Segment::Each => None,
        })
    }

    /// Sets the value at this (concrete) path; the last key is created if absent. Returns
    /// false if the path does not resolve (which [`Self::expand`] has ruled out).
    pub fn set(&self, doc: &mut Value, value: Value) -> bool {
        let Some((last, parents)) = self.segments.split_last() else { return false };
        let mut v = doc;
        for seg in parents {
            v = match (seg, v) {
                (Segment::Key(k), Value::Object(m)) => match m.get_mut(k.as_str()) {
                    Some(x) => x,
                    None => return false,
                },
                (Segment::Index(i), Value::Array(a)) => match a.get_mut(*i) {
                    Some(x) => x,
                    None => return false,
                },
                _ => return false,
            };
        }
        match (last, v) {
            (Segment::Key(k), Value::Object(m)) => {
                m.insert(k.clone(), value);
                true
            }
            (Segment::Index(i), Value::Array(a)) if *i < a.len() => {
                a[*i] = value;
                true
            }
            _ => false,
        }
    }
}

fn expand_into(
    segs: &[Segment],
    at: usize,
    v: &Value,
    prefix: &mut Vec<Segment>,
    out: &mut Vec<JsonPath>,
) -> Result<(), String> {
    let Some(seg) = segs.get(at) else {
        out.push(JsonPath { segments: prefix.clone() });
        return Ok(());
    };
    let is_last = at + 1 == segs.len();
    let here = || JsonPath { segments: prefix.clone() }.to_string();
    match (seg, v) {
        (Segment::Key(k), Value::Object(m)) => {
            let child = match m.get(k.as_str()) {
                Some(c) => c,
                None if is_last => &Value::Null,
                None => {
                    return Err(format!("no field `{k}` at {}", or_root(&here())));
                }
            };
            prefix.push(seg.clone());
            expand_into(segs, at + 1, child, prefix, out)?;
            prefix.pop();
        }
        (Segment::Index(i), Value::Array(a)) => {
            let child = a.get(*i).ok_or_else(|| {
                format!("index {i} is out of range at {} ({} elements)", or_root(&here()), a.len())
            })?;
            prefix.push(seg.clone());
            expand_into(segs, at + 1, child, prefix, out)?;
            prefix.pop();
        }
        (Segment::Each, Value::Array(a)) => {
            if a.is_empty() {
                return Err(format!("`[*]` at {} is an empty array", or_root(&here())));
            }
            for (i, child) in a.iter().enumerate() {
                prefix.push(Segment::Index(i));
                expand_into(segs, at + 1, child, prefix, out)?;
                prefix.pop();
            }
        }
        (Segment::Key(k), _) => {
            return Err(format!(
                "`{k}` is looked up in {}, which is not an object",
                or_root(&here())
            ));
        }
        (_, _) => {
            return Err(format!("{} is not an array", or_root(&here())));
        }
    }
    Ok(())
}

fn or_root(p: &str) -> &str {
    if p.is_empty() { "(root)" } else { p }
}

impl fmt::Display for JsonPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, seg) in self.segments.iter().enumerate() {
            match seg {
                Segment::Key(k) if i == 0 => write!(f, "{k}")?,
                Segment::Key(k) => write!(f, ".{k}")?,
                Segment::Index(n) => write!(f, "[{n}]")?,
                Segment::Each => write!(f, "[*]")?,
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn paths_parse_and_print_back() {
        for p in ["control.gains.k_R", "vehicles[*].initial.position_m[0]", "a[1][2].b", "x"] {
            assert_eq!(JsonPath::parse(p).unwrap().to_string(), p);
        }
        for bad in ["", ".a", "a..b", "a[", "a[x]", "a[-1]", "a b", "a]"] {
            assert!(JsonPath::parse(bad).is_err(), "{bad:?} should not parse");
        }
    }

    #[test]
    fn wildcards_expand_to_every_element_in_order() {
        let doc = json!({"vehicles": [{"p": [1, 2, 3]}, {"p": [4, 5, 6]}]});
        let paths = JsonPath::parse("vehicles[*].p[0]").unwrap().expand(&doc).unwrap();
        let names: Vec<String> = paths.iter().map(ToString::to_string).collect();
        assert_eq!(names, ["vehicles[0].p[0]", "vehicles[1].p[0]"]);
        let all = JsonPath::parse("vehicles[*].p[*]").unwrap().expand(&doc).unwrap();
        assert_eq!(all.len(), 6);
        assert_eq!(all[5].get(&doc), Some(&json!(6)));
    }

    #[test]
    fn unresolved_paths_name_where_they_stop() {
        let doc = json!({"control": {"gains": {}}, "vehicles": [{"p": [1]}]});
        let err = |p: &str| JsonPath::parse(p).unwrap().expand(&doc).unwrap_err();
        assert_eq!(err("controls.gains.k_R"), "no field `controls` at (root)");
        assert_eq!(err("control.gain.k_R"), "no field `gain` at control");
        assert_eq!(err("vehicles[3].p"), "index 3 is out of range at vehicles (1 elements)");
        assert_eq!(
            err("vehicles[0].p[0].x"),
            "`x` is looked up in vehicles[0].p[0], which is not an object"
        );
        assert_eq!(err("control[*]"), "control is not an array");
        // The last key may be absent (an optional field takes the value given).
        let p = JsonPath::parse("control.gains.k_R").unwrap().expand(&doc).unwrap();
        let mut d = doc.clone();
        assert!(p[0].set(&mut d, json!(2.5)));
        assert_eq!(d["control"]["gains"]["k_R"], json!(2.5));
    }
}
