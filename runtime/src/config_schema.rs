//! External nodes' configs, checked against the JSON schema the program ships, by `check` (and
//! so before `run` starts anything): a bad value is refused with its file:line:col instead of
//! killing the program mid-run (the simulator bridge died with a Python traceback on
//! `--set sim.width=0` and with `std::bad_alloc` on `-5`).
//!
//! The schema is the node's `config_schema:` (a path relative to the folder the nodes run in),
//! or else `<program>.schema.json` beside the program when that file exists. JSON Schema
//! draft 2020-12, the subset [`KEYWORDS`] (see [`ConfigSchema`] for why our own); an absent
//! `config:` is checked as `{}`.

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::spec::NodeSpec;

/// Where node `node`'s schema is, if it has one: its `config_schema:`, or the file beside its
/// program. `base_dir`: the folder the nodes run in.
pub fn schema_path(node: &NodeSpec, base_dir: &Path) -> Option<PathBuf> {
    if let Some(p) = &node.config_schema {
        return Some(base_dir.join(p));
    }
    let program = base_dir.join(node.path.as_ref()?);
    let beside = PathBuf::from(format!("{}.schema.json", program.display()));
    beside.is_file().then_some(beside)
}

/// A schema read and checked: the subset of JSON Schema (draft 2020-12) that configs need,
/// [`KEYWORDS`]; a schema that uses another keyword is refused, so no rule is silently skipped.
///
/// Why not the `jsonschema` crate: it turns on `serde_json`'s `float_roundtrip` feature for the
/// whole workspace, which changes how every JSON float of every message is parsed (by one ulp
/// at times): the reference recordings stopped replaying, and the IK search, chaotic in its
/// inputs, would change the benchmark's trials.
pub struct ConfigSchema {
    pub path: PathBuf,
    schema: Value,
}

/// The keywords [`ConfigSchema`] checks, and the annotations it reads past.
pub const KEYWORDS: &[&str] = &[
    "type",
    "enum",
    "minimum",
    "maximum",
    "exclusiveMinimum",
    "exclusiveMaximum",
    "minLength",
    "maxLength",
    "minItems",
    "maxItems",
    "items",
    "properties",
    "required",
    "additionalProperties",
];
const ANNOTATIONS: &[&str] = &["$schema", "$id", "title", "description", "default", "examples", "$comment"];

impl ConfigSchema {
    /// Reads the schema at `path`; the error says what is wrong with the file.
    pub fn load(path: &Path) -> Result<ConfigSchema, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let schema: Value = serde_json::from_str(&text).map_err(|e| format!("{} is not JSON: {e}", path.display()))?;
        check_schema(&schema, "")
            .map_err(|e| format!("{} is not a valid JSON schema for this checker: {e}", path.display()))?;
        Ok(ConfigSchema { path: path.to_path_buf(), schema })
    }

    /// What breaks the schema in `config`: (where, as a config path such as `episodes[0].task`,
    /// empty for the whole config; what).
    pub fn check(&self, config: &Value) -> Vec<(String, String)> {
        let empty = Value::Object(Default::default());
        let config = if config.is_null() { &empty } else { config };
        let mut out = Vec::new();
        check_value(&self.schema, config, "", &mut out);
        out
    }
}

/// The schema itself: known keywords with values of the right shape.
fn check_schema(schema: &Value, at: &str) -> Result<(), String> {
    let Value::Object(map) = schema else { return Err(format!("{at}: a schema must be an object")) };
    for (k, v) in map {
        let here = format!("{at}/{k}");
        match k.as_str() {
            k if ANNOTATIONS.contains(&k) => {}
            "type" => {
                let ok = |t: &Value| {
                    matches!(
                        t.as_str(),
                        Some("object" | "array" | "string" | "number" | "integer" | "boolean" | "null")
                    )
                };
                if !(ok(v) || v.as_array().is_some_and(|a| !a.is_empty() && a.iter().all(ok))) {
                    return Err(format!("{here}: unknown type {v}"));
                }
            }
            "enum" if v.as_array().is_some_and(|a| !a.is_empty()) => {}
            "minimum" | "maximum" | "exclusiveMinimum" | "exclusiveMaximum" if v.is_number() => {}
            "minLength" | "maxLength" | "minItems" | "maxItems" if v.as_u64().is_some() => {}
            "items" => check_schema(v, &here)?,
            "properties" => {
                let Value::Object(props) = v else { return Err(format!("{here}: must be an object")) };
                for (name, sub) in props {
                    check_schema(sub, &format!("{here}/{name}"))?;
                }
            }
            "required" if v.as_array().is_some_and(|a| a.iter().all(Value::is_string)) => {}
            "additionalProperties" if v.is_boolean() => {}
            "additionalProperties" => check_schema(v, &here)?,
            k if KEYWORDS.contains(&k) => return Err(format!("{here}: bad value {v}")),
            other => {
                return Err(format!(
                    "{at}: keyword `{other}` is not one this checker applies ({})",
                    KEYWORDS.join(", ")
                ));
            }
        }
    }
    Ok(())
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "boolean",
        Value::Number(n) if n.is_i64() || n.is_u64() => "integer",
        Value::Number(_) => "number",
        Value::String(_) => "string",
        Value::Array(_) => "array",
        Value::Object(_) => "object",
    }
}

fn has_type(v: &Value, t: &str) -> bool {
    let actual = type_name(v);
    actual == t || (t == "number" && actual == "integer")
}

fn check_value(schema: &Value, v: &Value, at: &str, out: &mut Vec<(String, String)>) {
    let Value::Object(s) = schema else { return };
    let mut err = |m: String| out.push((at.to_string(), m));
    if let Some(t) = s.get("type") {
        let types: Vec<&str> = match t {
            Value::Array(a) => a.iter().filter_map(Value::as_str).collect(),
            t => t.as_str().into_iter().collect(),
        };
        if !types.iter().any(|t| has_type(v, t)) {
            let want = types.iter().map(|t| format!("\"{t}\"")).collect::<Vec<_>>().join(" or ");
            err(format!("{v} is not of type {want}"));
            return;
        }
    }
    if let Some(Value::Array(allowed)) = s.get("enum")
        && !allowed.contains(v)
    {
        let list = allowed.iter().map(Value::to_string).collect::<Vec<_>>().join(", ");
        err(format!("{v} is not one of {list}"));
    }
    if let Some(x) = v.as_f64() {
        let bound = |k: &str| s.get(k).and_then(Value::as_f64);
        if let Some(m) = bound("minimum").filter(|m| x < *m) {
            err(format!("{v} is less than the minimum of {}", s["minimum"]));
            let _ = m;
        }
        if let Some(m) = bound("maximum").filter(|m| x > *m) {
            err(format!("{v} is greater than the maximum of {}", s["maximum"]));
            let _ = m;
        }
        if bound("exclusiveMinimum").is_some_and(|m| x <= m) {
            err(format!("{v} is not greater than the exclusive minimum of {}", s["exclusiveMinimum"]));
        }
        if bound("exclusiveMaximum").is_some_and(|m| x >= m) {
            err(format!("{v} is not less than the exclusive maximum of {}", s["exclusiveMaximum"]));
        }
    }
    let count = |k: &str| s.get(k).and_then(Value::as_u64);
    if let Some(text) = v.as_str() {
        let n = text.chars().count() as u64;
        if count("minLength").is_some_and(|m| n < m) {
            err(format!("{v} is shorter than {} characters", s["minLength"]));
        }
        if count("maxLength").is_some_and(|m| n > m) {
            err(format!("{v} is longer than {} characters", s["maxLength"]));
        }
    }
    if let Some(items) = v.as_array() {
        let n = items.len() as u64;
        if count("minItems").is_some_and(|m| n < m) {
            err(format!("{v} has fewer than {} items", s["minItems"]));
        }
        if count("maxItems").is_some_and(|m| n > m) {
            err(format!("{v} has more than {} items", s["maxItems"]));
        }
        if let Some(item) = s.get("items") {
            for (i, x) in items.iter().enumerate() {
                check_value(item, x, &format!("{at}[{i}]"), out);
            }
        }
    }
    if let Some(map) = v.as_object() {
        let props = s.get("properties").and_then(Value::as_object);
        if let Some(Value::Array(required)) = s.get("required") {
            for name in required.iter().filter_map(Value::as_str) {
                if !map.contains_key(name) {
                    out.push((at.to_string(), format!("\"{name}\" is a required property")));
                }
            }
        }
        for (name, x) in map {
            let here = if at.is_empty() { name.clone() } else { format!("{at}.{name}") };
            match (props.and_then(|p| p.get(name)), s.get("additionalProperties")) {
                (Some(sub), _) => check_value(sub, x, &here, out),
                (None, Some(Value::Bool(false))) => out.push((
                    at.to_string(),
                    format!(
                        "Additional properties are not allowed ('{name}' was unexpected; allowed: {})",
                        props.map(|p| p.keys().cloned().collect::<Vec<_>>().join(", ")).unwrap_or_default()
                    ),
                )),
                (None, Some(sub @ Value::Object(_))) => check_value(sub, x, &here, out),
                (None, _) => {}
            }
        }
    }
}

/// A JSON pointer (`/episodes/0/task`) as a config path (`episodes[0].task`).
pub fn config_path(pointer: &str) -> String {
    let mut out = String::new();
    for part in pointer.split('/').skip(1) {
        let part = part.replace("~1", "/").replace("~0", "~");
        if part.parse::<usize>().is_ok() {
            out.push_str(&format!("[{part}]"));
        } else {
            if !out.is_empty() {
                out.push('.');
            }
            out.push_str(&part);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn schema() -> ConfigSchema {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../sim_bridge/config.schema.json");
        ConfigSchema::load(&path).unwrap()
    }

    #[test]
    fn the_simulator_bridge_schema_refuses_what_crashed_it_and_takes_the_graphs_configs() {
        let s = schema();
        assert_eq!(s.check(&json!({"seed": 2026, "width": 1280, "height": 720})), vec![]);
        assert_eq!(s.check(&Value::Null), vec![]);
        let e = s.check(&json!({"width": 0}));
        assert_eq!(e.len(), 1, "{e:?}");
        assert_eq!(e[0].0, "width");
        assert!(e[0].1.contains("minimum of 16"), "{e:?}");
        assert_eq!(s.check(&json!({"height": -5}))[0].0, "height");
        assert_eq!(s.check(&json!({"width": 320.5}))[0].0, "width");
        assert_eq!(
            s.check(&json!({"episodes": [{"task": "open_cabinet", "trial": 0}, {"task": "fly", "trial": 1}]}))[0].0,
            "episodes[1].task"
        );
        assert_eq!(s.check(&json!({"episodes": []}))[0].0, "episodes");
        let unknown = s.check(&json!({"widht": 3}));
        assert!(unknown[0].0.is_empty() && unknown[0].1.contains("widht"), "{unknown:?}");
    }

    #[test]
    fn bad_schema_files_are_named() {
        let dir = std::env::temp_dir().join(format!("dataflow-schema-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = ConfigSchema::load(&dir.join("none.json")).err().unwrap();
        assert!(missing.contains("cannot read"), "{missing}");
        std::fs::write(dir.join("bad.json"), "{").unwrap();
        assert!(ConfigSchema::load(&dir.join("bad.json")).err().unwrap().contains("is not JSON"));
        std::fs::write(dir.join("wrong.json"), r#"{"type": 12}"#).unwrap();
        assert!(ConfigSchema::load(&dir.join("wrong.json")).err().unwrap().contains("not a valid JSON schema"));
        std::fs::write(dir.join("pattern.json"), r#"{"properties": {"a": {"pattern": "x+"}}}"#).unwrap();
        let unsupported = ConfigSchema::load(&dir.join("pattern.json")).err().unwrap();
        assert!(unsupported.contains("keyword `pattern` is not one this checker applies"), "{unsupported}");
        assert_eq!(config_path("/episodes/0/task"), "episodes[0].task");
        assert_eq!(config_path(""), "");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
