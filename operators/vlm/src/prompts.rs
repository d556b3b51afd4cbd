//! The prompt templates (`operators/vlm/prompts/*.txt`, our own text written from the paper's
//! figure captions) and the JSON schema of each query's answer.
//!
//! A template names its slots `{{object}}`, `{{instruction}}`, `{{candidate_ids}}`, `{{k}}`,
//! `{{schema}}`. Rendering is one pass over the template, so text in a slot value (an
//! instruction that itself contains `{{schema}}`) is never expanded again.

use std::path::Path;

use serde_json::{Value, json};
use thiserror::Error;

/// Why a template could not be loaded or rendered.
#[derive(Debug, Error, PartialEq)]
pub enum PromptError {
    #[error("prompt template `{name}`: slot `{{{{{slot}}}}}` has no value")]
    UnknownSlot { name: String, slot: String },
    #[error("prompt template `{name}`: unclosed `{{{{` at byte {at}")]
    Unclosed { name: String, at: usize },
    #[error("prompt template `{path}`: {reason}")]
    Io { path: String, reason: String },
}

/// The four templates a ranker uses.
#[derive(Debug, Clone, PartialEq)]
pub struct Templates {
    pub direction: String,
    pub affordance_point: String,
    /// Ranking with the Affordance RGB and the Obstacle Map+ (the method, PIVOT(M+, I_aff)).
    pub ranking: String,
    /// Ranking with one RGB image only (PIVOT(I), the no-projection ablation).
    pub ranking_rgb_only: String,
    pub instruction: String,
}

impl Default for Templates {
    fn default() -> Self {
        Templates {
            direction: include_str!("../prompts/direction.txt").to_string(),
            affordance_point: include_str!("../prompts/affordance_point.txt").to_string(),
            ranking: include_str!("../prompts/ranking.txt").to_string(),
            ranking_rgb_only: include_str!("../prompts/ranking_rgb_only.txt").to_string(),
            instruction: include_str!("../prompts/instruction.txt").to_string(),
        }
    }
}

impl Templates {
    /// Loads the templates from a directory holding the same five file names as `prompts/`.
    pub fn from_dir(dir: &Path) -> Result<Self, PromptError> {
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read_to_string(&path)
                .map_err(|e| PromptError::Io { path: path.display().to_string(), reason: e.to_string() })
        };
        Ok(Templates {
            direction: read("direction.txt")?,
            affordance_point: read("affordance_point.txt")?,
            ranking: read("ranking.txt")?,
            ranking_rgb_only: read("ranking_rgb_only.txt")?,
            instruction: read("instruction.txt")?,
        })
    }
}

/// Renders `template` (named `name` in errors), filling each `{{slot}}` from `values`.
pub fn render(name: &str, template: &str, values: &[(&str, &str)]) -> Result<String, PromptError> {
    let mut out = String::with_capacity(template.len() + 256);
    let mut rest = template;
    let mut offset = 0;
    while let Some(start) = rest.find("{{") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after.find("}}").ok_or(PromptError::Unclosed { name: name.to_string(), at: offset + start })?;
        let slot = after[..end].trim();
        let value = values
            .iter()
            .find(|(k, _)| *k == slot)
            .map(|(_, v)| *v)
            .ok_or_else(|| PromptError::UnknownSlot { name: name.to_string(), slot: slot.to_string() })?;
        out.push_str(value);
        let consumed = start + 2 + end + 2;
        offset += consumed;
        rest = &rest[consumed..];
    }
    out.push_str(rest);
    Ok(out)
}

/// Schema of a direction answer: the part to manipulate, a short reasoning, and an arrow
/// index among `arrows` or -1.
pub fn direction_schema(arrows: &[u32]) -> Value {
    let mut allowed: Vec<i64> = vec![-1];
    allowed.extend(arrows.iter().map(|&a| a as i64));
    json!({
        "type": "object",
        "properties": {
            "part": {"type": "string", "description": "the part of the object to manipulate"},
            "reasoning": {"type": "string"},
            "direction": {"type": "integer", "enum": allowed,
                          "description": "the arrow number to approach from, or -1 if uncertain"}
        },
        "required": ["part", "reasoning", "direction"],
        "additionalProperties": false
    })
}

/// Schema of an affordance-point answer: one index among `ids`.
pub fn point_schema(ids: &[u32]) -> Value {
    json!({
        "type": "object",
        "properties": {
            "reasoning": {"type": "string"},
            "point": {"type": "integer", "enum": ids}
        },
        "required": ["reasoning", "point"],
        "additionalProperties": false
    })
}

/// Schema of a ranking answer: exactly `k` distinct indices among `ids`, best first.
pub fn ranking_schema(ids: &[u32], k: u32) -> Value {
    json!({
        "type": "object",
        "properties": {
            "reasoning": {"type": "string"},
            "ranking": {
                "type": "array",
                "items": {"type": "integer", "enum": ids},
                "minItems": k,
                "maxItems": k,
                "description": "candidate numbers, best first, all different"
            }
        },
        "required": ["reasoning", "ranking"],
        "additionalProperties": false
    })
}

/// Schema of an instruction-parsing answer.
pub fn instruction_schema() -> Value {
    json!({
        "type": "object",
        "properties": {
            "steps": {
                "type": "array",
                "minItems": 1,
                "items": {
                    "type": "object",
                    "properties": {
                        "object": {"type": "string"},
                        "sub_instruction": {"type": "string"}
                    },
                    "required": ["object", "sub_instruction"],
                    "additionalProperties": false
                }
            }
        },
        "required": ["steps"],
        "additionalProperties": false
    })
}

/// "0, 1, 2" for the prompt.
pub fn id_list(ids: &[u32]) -> String {
    ids.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_default_template_renders_with_its_slots() {
        let t = Templates::default();
        let schema = "{}";
        let vals = [
            ("object", "mug"),
            ("instruction", "pick up the mug"),
            ("candidate_ids", "0, 1"),
            ("k", "3"),
            ("schema", schema),
        ];
        for (name, tpl) in [
            ("direction", &t.direction),
            ("affordance_point", &t.affordance_point),
            ("ranking", &t.ranking),
            ("ranking_rgb_only", &t.ranking_rgb_only),
            ("instruction", &t.instruction),
        ] {
            let out = render(name, tpl, &vals).unwrap();
            assert!(!out.contains("{{"), "{name} left a slot");
            assert!(out.contains("pick up the mug"), "{name} lacks the instruction");
        }
    }

    #[test]
    fn slot_values_are_not_expanded_again() {
        let out =
            render("t", "say {{instruction}} / {{schema}}", &[("instruction", "{{schema}}"), ("schema", "S")]).unwrap();
        assert_eq!(out, "say {{schema}} / S");
    }

    #[test]
    fn unknown_and_unclosed_slots_are_errors() {
        assert_eq!(
            render("t", "a {{nope}}", &[]),
            Err(PromptError::UnknownSlot { name: "t".into(), slot: "nope".into() })
        );
        assert!(matches!(render("t", "a {{open", &[]), Err(PromptError::Unclosed { at: 2, .. })));
    }

    #[test]
    fn schemas_list_the_allowed_indices() {
        let s = ranking_schema(&[0, 5, 7], 3);
        assert_eq!(s["properties"]["ranking"]["items"]["enum"], json!([0, 5, 7]));
        assert_eq!(s["properties"]["ranking"]["minItems"], json!(3));
        let d = direction_schema(&[1, 2]);
        assert_eq!(d["properties"]["direction"]["enum"], json!([-1, 1, 2]));
    }
}

#[cfg(test)]
mod dir_tests {
    use super::*;

    #[test]
    fn templates_load_from_a_directory_and_a_missing_file_is_named() {
        let dir = std::env::temp_dir().join(format!("vlm-prompts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for name in ["direction.txt", "affordance_point.txt", "ranking.txt", "ranking_rgb_only.txt"] {
            std::fs::write(dir.join(name), format!("custom {name} {{{{instruction}}}}")).unwrap();
        }
        let err = Templates::from_dir(&dir).unwrap_err();
        assert!(matches!(&err, PromptError::Io { path, .. } if path.ends_with("instruction.txt")), "{err}");
        std::fs::write(dir.join("instruction.txt"), "i {{instruction}}").unwrap();
        let t = Templates::from_dir(&dir).unwrap();
        assert_eq!(render("r", &t.ranking, &[("instruction", "x")]).unwrap(), "custom ranking.txt x");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
