//! Instruction parsing: instruction -> ordered [(object, sub-instruction)] (the paper uses
//! GPT-4). Backend `scene` takes the task's own decomposition (`Task::steps`, the default
//! here); backend `openai` asks a text LLM over the same client as the VLM.

use dataflow_api::messages::sim::Task;
use dataflow_api::messages::vlm::{InstructionStep, ParsedInstruction};
use serde::{Deserialize, Serialize};

use crate::backend::{VlmBackend, VlmError};
use crate::decision::{Asked, ask, instruction_query};
use crate::prompts::Templates;

/// Which instruction parser to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InstructionParser {
    /// The task file's own steps.
    #[default]
    Scene,
    /// A text LLM (the `openai` backend's server and model).
    Openai,
}

/// The task's own decomposition.
pub fn parse_scene(task: &Task) -> Result<ParsedInstruction, VlmError> {
    if task.steps.is_empty() {
        return Err(VlmError::BadQuery(format!("task `{}` has no steps", task.task)));
    }
    let steps = task
        .steps
        .iter()
        .enumerate()
        .map(|(i, s)| {
            if s.object.trim().is_empty() || s.sub_instruction.trim().is_empty() {
                Err(VlmError::BadQuery(format!("task `{}` step {i} has an empty object or sub-instruction", task.task)))
            } else {
                Ok(InstructionStep { object: s.object.clone(), sub_instruction: s.sub_instruction.clone() })
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(ParsedInstruction {
        task: task.task.clone(),
        trial: task.trial,
        instruction: task.instruction.clone(),
        backend: "scene".into(),
        steps,
    })
}

/// Asks `llm` to decompose the instruction. Returns what was asked (for the recording) and
/// the parse, or the failure.
pub fn parse_with_llm(
    llm: &dyn VlmBackend,
    task: &Task,
    templates: &Templates,
) -> Result<(Asked, ParsedInstruction), VlmError> {
    let query = instruction_query(&task.task, task.trial, &task.instruction, templates)?;
    let asked = ask(llm, query, None);
    if let Some(f) = &asked.failure {
        return Err(f.error.clone());
    }
    let parsed = ParsedInstruction {
        task: task.task.clone(),
        trial: task.trial,
        instruction: task.instruction.clone(),
        backend: llm.name().to_string(),
        steps: asked.answer.steps.clone(),
    };
    Ok((asked, parsed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataflow_api::messages::sim::TaskStep;

    #[test]
    fn scene_parser_keeps_the_order_and_rejects_empty_steps() {
        let mut task = Task {
            task: "put_mug_on_shelf".into(),
            trial: 0,
            seed: 1,
            instruction: "put the mug on the shelf".into(),
            steps: vec![
                TaskStep { object: "mug".into(), sub_instruction: "pick up the mug.".into(), position: [1.0, 0.0] },
                TaskStep {
                    object: "shelf".into(),
                    sub_instruction: "put the mug on the shelf.".into(),
                    position: [2.0, 0.0],
                },
            ],
        };
        let p = parse_scene(&task).unwrap();
        assert_eq!(p.steps.iter().map(|s| s.object.as_str()).collect::<Vec<_>>(), ["mug", "shelf"]);
        task.steps[1].object = " ".into();
        assert!(parse_scene(&task).is_err());
        task.steps.clear();
        assert!(parse_scene(&task).is_err());
    }
}
