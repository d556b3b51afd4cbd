//! `dataflow graph`: the graph as a Mermaid flowchart.

use crate::plan::{NodeKind, Plan, Transport};

pub fn mermaid(plan: &Plan) -> String {
    let mut out = String::from("flowchart LR\n");
    for n in &plan.nodes {
        let label = match &n.kind {
            NodeKind::Operator { name } => format!("{}<br/><i>{}</i>", n.id, name),
            NodeKind::External { path, .. } => format!("{}<br/><i>{}</i>", n.id, path),
        };
        let shape = if n.is_external() { ("[[", "]]") } else { ("[", "]") };
        out.push_str(&format!("  {}{}\"{}\"{}\n", n.id, shape.0, label, shape.1));
    }
    for n in &plan.nodes {
        for i in &n.inputs {
            let arrow = match i.transport {
                Transport::Iceoryx2 => "-->",
                Transport::Zenoh => "-.->",
            };
            let label = if i.output == i.name { i.output.clone() } else { format!("{} → {}", i.output, i.name) };
            out.push_str(&format!("  {} {}|{}| {}\n", i.producer, arrow, label, n.id));
        }
    }
    out
}
