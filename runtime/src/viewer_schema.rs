//! JSON schemas for the viewers: the channel schema a recording (and the live view) gives each
//! JSON channel, in the subset of JSON Schema that the open-source viewer's channel parser
//! reads (Lichtblick, `packages/mcap-support/src/parseJsonSchema.ts`; Foxglove's is the same
//! code). The schemas our message types derive (schemars) use `$ref`/`$defs`, `anyOf` with
//! `null`, type lists and a root `oneOf`; that parser refuses every one of them, and a channel
//! whose schema it refuses drops out of the viewer's topic list.
//!
//! The subset ([`viewer_accepts`] checks it, rule by rule): the root and every nested object is
//! `"type": "object"` with `properties`; a property is `boolean`, `string` (no
//! `contentEncoding`, or `base64`), `number` / `integer`, an `object` of the same kind, an
//! `array` whose `items` is one of those (not an array), or a `oneOf` of numeric `const`s.
//!
//! [`for_viewer`] maps a schema into it: references inlined, `null` alternatives dropped (the
//! viewer has no optional marker; an absent or null field simply is not there), a union of
//! strings is a string, a union of objects is one object with every alternative's properties,
//! a map is an object without declared properties. What the subset cannot say at all (arrays of
//! arrays, values of any type) is left out of `properties` and named in the object's
//! `description`; the message still carries it, and the viewer's raw view shows it.

use serde_json::{Map, Value, json};

/// Deeper than this the schema is cut (a recursive type): an object without declared properties.
const MAX_DEPTH: usize = 24;

/// `schema` in the viewer's subset (see the module documentation).
pub fn for_viewer(schema: &Value) -> Value {
    let defs = definitions(schema);
    let mut root = match flatten(schema, &defs, 0) {
        Some(v) if v["type"] == "object" => v,
        // A root that is not an object (none of ours): the message as one field.
        Some(v) => json!({"type": "object", "properties": {"value": v}}),
        None => json!({"type": "object", "properties": {}}),
    };
    if let (Some(title), Some(obj)) = (schema.get("title"), root.as_object_mut()) {
        obj.insert("title".into(), title.clone());
    }
    root
}

/// The `$defs` (or `definitions`) of a root schema.
fn definitions(schema: &Value) -> Map<String, Value> {
    let mut defs = Map::new();
    for key in ["$defs", "definitions"] {
        if let Some(Value::Object(d)) = schema.get(key) {
            defs.extend(d.clone());
        }
    }
    defs
}

/// One schema node in the subset; `None` for what the subset cannot express.
fn flatten(node: &Value, defs: &Map<String, Value>, depth: usize) -> Option<Value> {
    if depth > MAX_DEPTH {
        return Some(json!({"type": "object", "properties": {}}));
    }
    let Value::Object(obj) = node else {
        // `true` (anything) or `false` (nothing).
        return None;
    };
    let described = |mut v: Value| {
        if let (Some(d), Some(o)) = (obj.get("description"), v.as_object_mut()) {
            o.entry("description").or_insert_with(|| d.clone());
        }
        v
    };
    if let Some(Value::String(r)) = obj.get("$ref") {
        let name = r.rsplit('/').next().unwrap_or(r);
        return defs.get(name).and_then(|d| flatten(d, defs, depth + 1)).map(described);
    }
    for key in ["anyOf", "oneOf", "allOf"] {
        if let Some(Value::Array(alternatives)) = obj.get(key) {
            return union(key, alternatives, defs, depth).map(described);
        }
    }
    if obj.contains_key("const") || obj.contains_key("enum") {
        let values: Vec<&Value> = match (obj.get("const"), obj.get("enum")) {
            (Some(c), _) => vec![c],
            (None, Some(Value::Array(e))) => e.iter().collect(),
            _ => vec![],
        };
        let values: Vec<&Value> = values.into_iter().filter(|v| !v.is_null()).collect();
        return if !values.is_empty() && values.iter().all(|v| v.is_string()) {
            Some(described(json!({"type": "string"})))
        } else if !values.is_empty() && values.iter().all(|v| v.is_number()) {
            Some(described(json!({"type": "number"})))
        } else if !values.is_empty() && values.iter().all(|v| v.is_boolean()) {
            Some(described(json!({"type": "boolean"})))
        } else {
            None
        };
    }
    let ty: &str = match obj.get("type") {
        Some(Value::String(t)) => t,
        // A type list: its one non-null member.
        Some(Value::Array(list)) => {
            let mut members = list.iter().filter_map(Value::as_str).filter(|t| *t != "null");
            match (members.next(), members.next()) {
                (Some(one), None) => one,
                _ => return None,
            }
        }
        _ => return None,
    };
    let out = match ty {
        "boolean" | "number" | "integer" => json!({"type": ty}),
        "string" => match obj.get("contentEncoding").and_then(Value::as_str) {
            Some("base64") => json!({"type": "string", "contentEncoding": "base64"}),
            _ => json!({"type": "string"}),
        },
        "object" => object(obj.get("properties"), defs, depth),
        "array" => {
            let item = flatten(obj.get("items")?, defs, depth + 1)?;
            if item["type"] == "array" {
                // Arrays of arrays: the subset has no way to say them.
                return None;
            }
            json!({"type": "array", "items": item})
        }
        _ => return None,
    };
    Some(described(out))
}

/// An object with its properties in the subset, those it cannot express named in `description`.
fn object(properties: Option<&Value>, defs: &Map<String, Value>, depth: usize) -> Value {
    let mut kept = Map::new();
    let mut left_out = Vec::new();
    if let Some(Value::Object(props)) = properties {
        for (name, schema) in props {
            match flatten(schema, defs, depth + 1) {
                Some(v) => {
                    kept.insert(name.clone(), v);
                }
                None => left_out.push(name.as_str()),
            }
        }
    }
    let mut out = json!({"type": "object", "properties": Value::Object(kept)});
    if !left_out.is_empty() {
        out["description"] = Value::String(format!(
            "Not declared for the viewer (arrays of arrays or values of any type; present in the message): {}",
            left_out.join(", ")
        ));
    }
    out
}

/// `anyOf` / `oneOf` / `allOf` in the subset.
fn union(key: &str, alternatives: &[Value], defs: &Map<String, Value>, depth: usize) -> Option<Value> {
    let is_null = |v: &Value| v.get("type") == Some(&json!("null")) || v.get("const") == Some(&Value::Null);
    let alternatives: Vec<&Value> = alternatives.iter().filter(|v| !is_null(v)).collect();
    let flat: Vec<Value> = alternatives.iter().filter_map(|a| flatten(a, defs, depth + 1)).collect();
    match flat.as_slice() {
        [] => None,
        [one] => Some(one.clone()),
        _ if flat.iter().all(|v| v["type"] == "string") => Some(json!({"type": "string"})),
        _ if flat.iter().all(|v| v["type"] == "number" || v["type"] == "integer") => Some(json!({"type": "number"})),
        _ => {
            // Objects (an enum's variants, or `allOf` parts): one object with every property.
            // A union that also has a string form (a serde enum's unit variants) is declared by
            // its object form.
            let mut merged = Map::new();
            let mut notes = Vec::new();
            for v in flat.iter().filter(|v| v["type"] == "object") {
                if let Some(Value::Object(p)) = v.get("properties") {
                    for (name, schema) in p {
                        merged.entry(name.clone()).or_insert_with(|| schema.clone());
                    }
                }
                if let Some(Value::String(d)) = v.get("description").filter(|_| key != "allOf") {
                    notes.push(d.clone());
                }
            }
            if merged.is_empty() && !flat.iter().any(|v| v["type"] == "object") {
                return None;
            }
            let mut out = json!({"type": "object", "properties": Value::Object(merged)});
            if !notes.is_empty() {
                out["description"] = Value::String(notes.join(" | "));
            }
            Some(out)
        }
    }
}

/// Whether the open-source viewer's parser reads `schema`, by its rules (see the module
/// documentation); the error names the first field it would refuse and why.
pub fn viewer_accepts(schema: &Value) -> Result<(), String> {
    accepts_object(schema, "(root)")
}

fn accepts_object(schema: &Value, path: &str) -> Result<(), String> {
    if schema.get("type") != Some(&json!("object")) {
        return Err(format!(
            "{path}: expected \"type\": \"object\", got {}",
            schema.get("type").unwrap_or(&Value::Null)
        ));
    }
    let Some(Value::Object(props)) = schema.get("properties") else {
        return Err(format!("{path}: an object without `properties`"));
    };
    for (name, field) in props {
        let at = format!("{path}.{name}");
        if let Some(Value::Array(alternatives)) = field.get("oneOf") {
            if alternatives.iter().all(|a| a.get("const").is_some_and(Value::is_number)) {
                continue;
            }
            return Err(format!("{at}: oneOf alternatives must have number values"));
        }
        match field.get("type").and_then(Value::as_str) {
            Some("boolean" | "number" | "integer") => {}
            Some("string") => match field.get("contentEncoding") {
                None => {}
                Some(e) if e == "base64" => {}
                Some(e) => return Err(format!("{at}: unsupported contentEncoding {e}")),
            },
            Some("object") => accepts_object(field, &at)?,
            Some("array") => {
                let item = field.get("items").ok_or_else(|| format!("{at}: an array without `items`"))?;
                match item.get("type").and_then(Value::as_str) {
                    Some("boolean" | "number" | "integer") => {}
                    Some("string") if item.get("contentEncoding").is_none() => {}
                    Some("object") => accepts_object(item, &at)?,
                    other => return Err(format!("{at}: unsupported type {other:?} for array item")),
                }
            }
            other => return Err(format!("{at}: unsupported type {other:?}")),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every JSON message kind's channel schema is one the viewer reads; most of the derived
    /// schemas are not (so the rules can fail); and what the viewer sees of a message type
    /// keeps its fields.
    #[test]
    fn every_json_kind_has_a_schema_the_viewer_reads() {
        let mut refused_as_derived = Vec::new();
        let mut kinds = 0;
        for k in dataflow_api::message::kinds() {
            let Some(schema) = (k.json_schema)() else { continue };
            kinds += 1;
            if viewer_accepts(&schema).is_err() {
                refused_as_derived.push(k.name);
            }
            let viewer = for_viewer(&schema);
            viewer_accepts(&viewer).unwrap_or_else(|e| panic!("{}: {e}\n{viewer:#}", k.name));
        }
        assert!(kinds >= 30, "{kinds} JSON kinds");
        assert!(refused_as_derived.len() * 2 > kinds, "derived schemas refused: {refused_as_derived:?}");
        let placement =
            for_viewer(&(dataflow_api::message::kind_by_name("BasePlacement").unwrap().json_schema)().unwrap());
        let props = placement["properties"].as_object().unwrap();
        for field in ["optimisation", "method", "affordance_point", "rounds_done", "outcome"] {
            assert!(props.contains_key(field), "{field} missing: {placement:#}");
        }
    }

    #[test]
    fn the_rules_refuse_what_the_viewer_refuses() {
        let ok = json!({"type": "object", "properties": {"a": {"type": "number"}, "b": {"type": "array", "items": {"type": "string"}}}});
        assert!(viewer_accepts(&ok).is_ok());
        for (bad, why) in [
            (json!({"oneOf": [{"type": "object", "properties": {}}]}), "expected \"type\": \"object\""),
            (json!({"type": "object", "properties": {"a": {"$ref": "#/$defs/A"}}}), "(root).a: unsupported type None"),
            (json!({"type": "object", "properties": {"a": {"type": ["number", "null"]}}}), "unsupported type None"),
            (
                json!({"type": "object", "properties": {"a": {"anyOf": [{"type": "number"}, {"type": "null"}]}}}),
                "unsupported type None",
            ),
            (
                json!({"type": "object", "properties": {"a": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}}}),
                "for array item",
            ),
            (
                json!({"type": "object", "properties": {"m": {"type": "object", "additionalProperties": {"type": "number"}}}}),
                "without `properties`",
            ),
        ] {
            let e = viewer_accepts(&bad).unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
            assert!(viewer_accepts(&for_viewer(&bad)).is_ok(), "{bad} -> {}", for_viewer(&bad));
        }
    }

    #[test]
    fn flattening_inlines_references_and_drops_nulls() {
        let schema = json!({
            "title": "T", "type": "object",
            "properties": {
                "a": {"$ref": "#/$defs/A"},
                "b": {"anyOf": [{"$ref": "#/$defs/A"}, {"type": "null"}]},
                "c": {"type": ["integer", "null"]},
                "cells": {"type": "array", "items": {"type": "array", "items": {"type": "integer"}}},
                "kind": {"oneOf": [{"type": "string", "const": "x"}, {"type": "string", "enum": ["y", "z"]}]}
            },
            "$defs": {"A": {"type": "object", "properties": {"x": {"type": "number"}}}}
        });
        let v = for_viewer(&schema);
        assert_eq!(v["title"], "T");
        assert_eq!(v["properties"]["a"]["properties"]["x"]["type"], "number");
        assert_eq!(v["properties"]["b"]["properties"]["x"]["type"], "number");
        assert_eq!(v["properties"]["c"]["type"], "integer");
        assert_eq!(v["properties"]["kind"]["type"], "string");
        assert!(v["properties"].get("cells").is_none());
        assert!(v["description"].as_str().unwrap().contains("cells"), "{v:#}");
    }
}
