//! Reading a VLM's reply: the JSON in it (bare or in a Markdown fence), then strict validation
//! against what the query allows. Every problem is a typed [`AnswerProblem`] whose text is also
//! what the re-ask tells the model.

use std::collections::BTreeSet;

use dataflow_api::messages::vlm::{InstructionStep, QueryKind};
use serde_json::Value;
use thiserror::Error;

/// What was wrong with a reply. The `Display` text is sent back to the model in the re-ask.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum AnswerProblem {
    #[error("the reply contains no JSON object")]
    NoJson,
    #[error("the reply's JSON is malformed: {0}")]
    MalformedJson(String),
    #[error("the JSON object has no field `{0}`")]
    MissingField(&'static str),
    #[error("field `{field}` must be {expected}, found {found}")]
    WrongType { field: &'static str, expected: &'static str, found: String },
    #[error("{value} in `{field}` is not one of the allowed numbers ({allowed})")]
    OutOfRange { field: &'static str, value: i64, allowed: String },
    #[error("{0} appears more than once in `ranking`; the numbers must all be different")]
    Duplicate(i64),
    #[error("`ranking` must hold exactly {expected} numbers, it holds {got}")]
    WrongCount { expected: usize, got: usize },
    #[error("step {0} has an empty `object` or `sub_instruction`")]
    EmptyStep(usize),
}

/// What a valid answer to a query must look like.
#[derive(Debug, Clone, PartialEq)]
pub struct Expected {
    pub kind: QueryKind,
    /// Arrow numbers (direction) or candidate numbers (point, ranking); unused for instructions.
    pub allowed: Vec<u32>,
    /// How many indices (ranking K; 1 otherwise).
    pub count: usize,
}

/// A validated answer.
#[derive(Debug, Clone, PartialEq)]
pub enum Parsed {
    /// 1-12 or -1.
    Direction(i32),
    Point(u32),
    Ranking(Vec<u32>),
    Steps(Vec<InstructionStep>),
}

/// Finds the JSON object in a reply: the whole text, else a ```json fenced block (or any
/// fence), else the first balanced `{...}` span.
pub fn extract_json(text: &str) -> Result<Value, AnswerProblem> {
    let trimmed = text.trim();
    if trimmed.is_empty() {
        return Err(AnswerProblem::NoJson);
    }
    if let Ok(v) = serde_json::from_str::<Value>(trimmed) {
        return Ok(v);
    }
    let mut first_error = None;
    for block in fenced_blocks(trimmed) {
        match serde_json::from_str::<Value>(block.trim()) {
            Ok(v) => return Ok(v),
            Err(e) => {
                first_error.get_or_insert(e.to_string());
            }
        }
    }
    if let Some(span) = balanced_object(trimmed) {
        match serde_json::from_str::<Value>(span) {
            Ok(v) => return Ok(v),
            Err(e) => {
                first_error.get_or_insert(e.to_string());
            }
        }
    }
    match first_error {
        Some(e) => Err(AnswerProblem::MalformedJson(e)),
        None if trimmed.contains('{') => Err(AnswerProblem::MalformedJson("unbalanced braces".into())),
        None => Err(AnswerProblem::NoJson),
    }
}

/// The contents of ``` fences, in order (the language tag line is dropped).
fn fenced_blocks(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(open) = rest.find("```") {
        let after = &rest[open + 3..];
        // Skip the info string ("json") up to the end of the line.
        let body_start = after.find('\n').map(|i| i + 1).unwrap_or(after.len());
        let body = &after[body_start..];
        match body.find("```") {
            Some(close) => {
                out.push(&body[..close]);
                rest = &body[close + 3..];
            }
            None => break,
        }
    }
    out
}

/// The first `{ ... }` span whose braces balance, ignoring braces inside JSON strings.
fn balanced_object(text: &str) -> Option<&str> {
    let start = text.find('{')?;
    let mut depth = 0usize;
    let mut in_string = false;
    let mut escaped = false;
    for (i, c) in text[start..].char_indices() {
        if in_string {
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, '\\') => escaped = true,
                (false, '"') => in_string = false,
                _ => {}
            }
            continue;
        }
        match c {
            '"' => in_string = true,
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if depth == 0 {
                    return Some(&text[start..start + i + 1]);
                }
            }
            _ => {}
        }
    }
    None
}

fn integer(v: &Value, field: &'static str) -> Result<i64, AnswerProblem> {
    v.as_i64().ok_or_else(|| AnswerProblem::WrongType { field, expected: "an integer", found: v.to_string() })
}

fn allowed_text(allowed: &[u32], with_minus_one: bool) -> String {
    let mut parts: Vec<String> = allowed.iter().map(|a| a.to_string()).collect();
    if with_minus_one {
        parts.push("-1".into());
    }
    parts.join(", ")
}

fn check_allowed(field: &'static str, value: i64, allowed: &[u32]) -> Result<u32, AnswerProblem> {
    u32::try_from(value).ok().filter(|v| allowed.contains(v)).ok_or_else(|| AnswerProblem::OutOfRange {
        field,
        value,
        allowed: allowed_text(allowed, false),
    })
}

/// Parses and validates a reply's text.
pub fn parse_answer(text: &str, expected: &Expected) -> Result<Parsed, AnswerProblem> {
    let json = extract_json(text)?;
    validate(&json, expected)
}

/// Validates an answer's JSON object.
pub fn validate(json: &Value, expected: &Expected) -> Result<Parsed, AnswerProblem> {
    let obj = json.as_object().ok_or_else(|| AnswerProblem::WrongType {
        field: "(answer)",
        expected: "a JSON object",
        found: json.to_string(),
    })?;
    match expected.kind {
        QueryKind::Direction => {
            let v = integer(obj.get("direction").ok_or(AnswerProblem::MissingField("direction"))?, "direction")?;
            if v == -1 {
                return Ok(Parsed::Direction(-1));
            }
            let idx = u32::try_from(v).ok().filter(|a| expected.allowed.contains(a)).ok_or_else(|| {
                AnswerProblem::OutOfRange {
                    field: "direction",
                    value: v,
                    allowed: allowed_text(&expected.allowed, true),
                }
            })?;
            Ok(Parsed::Direction(idx as i32))
        }
        QueryKind::AffordancePoint => {
            let v = integer(obj.get("point").ok_or(AnswerProblem::MissingField("point"))?, "point")?;
            Ok(Parsed::Point(check_allowed("point", v, &expected.allowed)?))
        }
        QueryKind::Ranking => {
            let arr = obj.get("ranking").ok_or(AnswerProblem::MissingField("ranking"))?;
            let items = arr.as_array().ok_or_else(|| AnswerProblem::WrongType {
                field: "ranking",
                expected: "an array of integers",
                found: arr.to_string(),
            })?;
            let mut seen = BTreeSet::new();
            let mut out = Vec::with_capacity(items.len());
            for item in items {
                let v = integer(item, "ranking")?;
                let idx = check_allowed("ranking", v, &expected.allowed)?;
                if !seen.insert(idx) {
                    return Err(AnswerProblem::Duplicate(v));
                }
                out.push(idx);
            }
            if out.len() != expected.count {
                return Err(AnswerProblem::WrongCount { expected: expected.count, got: out.len() });
            }
            Ok(Parsed::Ranking(out))
        }
        QueryKind::Instruction => {
            let arr = obj.get("steps").ok_or(AnswerProblem::MissingField("steps"))?;
            let items = arr.as_array().filter(|a| !a.is_empty()).ok_or_else(|| AnswerProblem::WrongType {
                field: "steps",
                expected: "a non-empty array of {object, sub_instruction}",
                found: arr.to_string(),
            })?;
            let mut steps = Vec::with_capacity(items.len());
            for (i, item) in items.iter().enumerate() {
                let field = |name: &'static str| {
                    item.get(name).and_then(Value::as_str).map(str::trim).ok_or_else(|| AnswerProblem::WrongType {
                        field: "steps",
                        expected: "objects with string fields `object` and `sub_instruction`",
                        found: item.to_string(),
                    })
                };
                let (object, sub) = (field("object")?, field("sub_instruction")?);
                if object.is_empty() || sub.is_empty() {
                    return Err(AnswerProblem::EmptyStep(i));
                }
                steps.push(InstructionStep { object: object.to_string(), sub_instruction: sub.to_string() });
            }
            Ok(Parsed::Steps(steps))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ranking(k: usize) -> Expected {
        Expected { kind: QueryKind::Ranking, allowed: (0..20).collect(), count: k }
    }
    fn direction() -> Expected {
        Expected { kind: QueryKind::Direction, allowed: (1..=12).collect(), count: 1 }
    }

    #[test]
    fn json_is_found_bare_fenced_or_embedded() {
        let cases = [
            r#"{"ranking": [1, 2, 3]}"#,
            "```json\n{\"ranking\": [1, 2, 3]}\n```",
            "Sure! Here it is:\n```\n{\"ranking\": [1, 2, 3]}\n```\nGood luck.",
            "I pick {\"reasoning\": \"the {left} side\", \"ranking\": [1, 2, 3]} as asked.",
        ];
        for text in cases {
            assert_eq!(parse_answer(text, &ranking(3)), Ok(Parsed::Ranking(vec![1, 2, 3])), "{text}");
        }
    }

    #[test]
    fn bad_replies_name_the_problem() {
        let cases: Vec<(&str, Expected, AnswerProblem)> = vec![
            ("", ranking(3), AnswerProblem::NoJson),
            ("I think 3 is best", ranking(3), AnswerProblem::NoJson),
            ("{\"ranking\": [1, 2,", ranking(3), AnswerProblem::MalformedJson("unbalanced braces".into())),
            ("{\"rank\": [1]}", ranking(3), AnswerProblem::MissingField("ranking")),
            (
                "{\"ranking\": [1, 2, 25]}",
                ranking(3),
                AnswerProblem::OutOfRange {
                    field: "ranking",
                    value: 25,
                    allowed: (0..20).map(|i| i.to_string()).collect::<Vec<_>>().join(", "),
                },
            ),
            (
                "{\"ranking\": [1, 2, -4]}",
                ranking(3),
                AnswerProblem::OutOfRange {
                    field: "ranking",
                    value: -4,
                    allowed: (0..20).map(|i| i.to_string()).collect::<Vec<_>>().join(", "),
                },
            ),
            ("{\"ranking\": [1, 2, 2]}", ranking(3), AnswerProblem::Duplicate(2)),
            ("{\"ranking\": [1, 2]}", ranking(3), AnswerProblem::WrongCount { expected: 3, got: 2 }),
            ("{\"ranking\": [1, 2, 3, 4]}", ranking(3), AnswerProblem::WrongCount { expected: 3, got: 4 }),
            (
                "{\"ranking\": \"1,2,3\"}",
                ranking(3),
                AnswerProblem::WrongType {
                    field: "ranking",
                    expected: "an array of integers",
                    found: "\"1,2,3\"".into(),
                },
            ),
            (
                "{\"ranking\": [1.5, 2, 3]}",
                ranking(3),
                AnswerProblem::WrongType { field: "ranking", expected: "an integer", found: "1.5".into() },
            ),
            (
                "{\"direction\": 13}",
                direction(),
                AnswerProblem::OutOfRange {
                    field: "direction",
                    value: 13,
                    allowed: "1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, -1".into(),
                },
            ),
            (
                "{\"direction\": 0}",
                direction(),
                AnswerProblem::OutOfRange {
                    field: "direction",
                    value: 0,
                    allowed: "1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, -1".into(),
                },
            ),
            (
                "[3]",
                direction(),
                AnswerProblem::WrongType { field: "(answer)", expected: "a JSON object", found: "[3]".into() },
            ),
        ];
        for (text, exp, problem) in cases {
            assert_eq!(parse_answer(text, &exp), Err(problem), "{text}");
        }
    }

    #[test]
    fn direction_accepts_minus_one_and_arrows() {
        assert_eq!(parse_answer("{\"part\":\"handle\",\"direction\": -1}", &direction()), Ok(Parsed::Direction(-1)));
        assert_eq!(parse_answer("{\"direction\": 12}", &direction()), Ok(Parsed::Direction(12)));
    }

    #[test]
    fn instruction_steps_parse_and_empty_ones_are_rejected() {
        let exp = Expected { kind: QueryKind::Instruction, allowed: vec![], count: 0 };
        let ok = r#"{"steps": [{"object": "mug", "sub_instruction": "pick up the mug."}, {"object": "shelf", "sub_instruction": "put the mug on the shelf."}]}"#;
        match parse_answer(ok, &exp) {
            Ok(Parsed::Steps(s)) => assert_eq!(s[1].object, "shelf"),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            parse_answer(r#"{"steps": [{"object": " ", "sub_instruction": "x"}]}"#, &exp),
            Err(AnswerProblem::EmptyStep(0))
        );
        assert!(parse_answer(r#"{"steps": []}"#, &exp).is_err());
    }
}
