//! Composing a graph file into one graph: the chain of `extends:` files with their node
//! edits (`remove:`, `nodes:`) and `set:` overrides, then the command line's `--set`. The
//! result is one [`GraphSpec`] with the positions of every node where it was written, for
//! validation ([`crate::validate`]) to report against.

use std::path::{Path, PathBuf};

use crate::plan::{Diagnostic, Diagnostics};
use crate::spec::{self, GraphFile, GraphSpec, Pos, SourceMap};

/// A graph file composed into one graph.
#[derive(Debug)]
pub struct Composed {
    pub spec: GraphSpec,
    /// Positions of the composed graph; a node's are in the file it was written in.
    pub map: SourceMap,
    /// The folder of the extended (innermost) graph file: nodes run there.
    pub base_dir: PathBuf,
    /// The extended graph file, and the extension files whose `nodes:` edited it (file `k > 0`
    /// of a position is `extensions[k - 1]`).
    pub file: PathBuf,
    pub extensions: Vec<PathBuf>,
}

impl Composed {
    /// Diagnostics against the composed graph's files.
    pub fn diagnostics(&self, items: Vec<Diagnostic>) -> Diagnostics {
        Diagnostics { file: self.file.clone(), extensions: self.extensions.clone(), items }
    }
}

/// Reads a graph file and composes it: a file with `extends:` is the graph it extends with its
/// removals, nodes and `set:` (see [`spec::GraphExtension`]), then `overrides` (`--set
/// node.key[.key...]=value`, values are YAML: `3`, `true`, `openai`, `{a: 1}`) apply to node
/// configs.
pub fn compose(file: &Path, overrides: &[String]) -> Result<Composed, Diagnostics> {
    let overrides: Vec<Override> = overrides.iter().map(|o| Override { text: o.clone(), origin: None }).collect();
    compose_inner(file, overrides, Vec::new(), &mut Vec::new())
}

/// The node changes of one extension file, with its positions (for diagnostics).
struct NodeEdits {
    file: PathBuf,
    map: SourceMap,
    remove: Vec<String>,
    nodes: Vec<spec::NodeSpec>,
    deploy: std::collections::BTreeMap<String, String>,
}

/// Where a node of the edited graph was written: the extended file's node `i`, or node `j`
/// of extension `e`.
#[derive(Clone, Copy)]
enum Origin {
    Base(usize),
    Edit { e: usize, j: usize },
}

/// Applies the extensions' removals and nodes to the extended graph; returns the positions of
/// the result (each node where it was written).
fn apply_node_edits(spec: &mut GraphSpec, map: &SourceMap, edits: &[NodeEdits]) -> Result<SourceMap, Vec<Diagnostic>> {
    // Extension `e`'s positions are in file `e + 1` (`Diagnostics::extensions`).
    let maps: Vec<SourceMap> =
        edits.iter().enumerate().map(|(e, edit)| edit.map.clone().in_file(e as u16 + 1)).collect();
    let mut origins: Vec<Origin> = (0..spec.nodes.len()).map(Origin::Base).collect();
    let mut errs = Vec::new();
    for (e, edit) in edits.iter().enumerate() {
        for (r, id) in edit.remove.iter().enumerate() {
            let pos = maps[e].value(&format!("remove[{r}]"));
            if edit.nodes.iter().any(|n| &n.id == id) {
                errs.push(Diagnostic { pos, message: format!("node `{id}` is both removed and given under `nodes`") });
                continue;
            }
            match spec.nodes.iter().position(|n| &n.id == id) {
                Some(k) => {
                    spec.nodes.remove(k);
                    origins.remove(k);
                }
                None => errs
                    .push(Diagnostic { pos, message: format!("no node `{id}` to remove; nodes: {}", node_ids(spec)) }),
            }
        }
        for (j, node) in edit.nodes.iter().enumerate() {
            match spec.nodes.iter().position(|n| n.id == node.id) {
                Some(k) => {
                    spec.nodes[k] = node.clone();
                    origins[k] = Origin::Edit { e, j };
                }
                None => {
                    spec.nodes.push(node.clone());
                    origins.push(Origin::Edit { e, j });
                }
            }
        }
        // Machines: named nodes, then `*` for every node the map does not name.
        for (id, machine) in &edit.deploy {
            let pos = maps[e].value(&format!("deploy.{id}"));
            if !crate::remote::valid_machine_name(machine) {
                errs.push(Diagnostic {
                    pos,
                    message: format!("deploy machine `{machine}`: expected a name of letters, digits, `-` or `_`"),
                });
                continue;
            }
            if id == "*" {
                continue;
            }
            match spec.nodes.iter_mut().find(|n| &n.id == id) {
                Some(n) => n.deploy = Some(spec::DeploySpec { machine: machine.clone() }),
                None => errs.push(Diagnostic {
                    pos,
                    message: format!("`deploy:` names no node `{id}`; nodes: {}", node_ids(spec)),
                }),
            }
        }
        if let Some(machine) = edit.deploy.get("*") {
            for n in spec.nodes.iter_mut().filter(|n| !edit.deploy.contains_key(&n.id)) {
                n.deploy = Some(spec::DeploySpec { machine: machine.clone() });
            }
        }
    }
    if !errs.is_empty() {
        return Err(errs);
    }
    let mut merged = map.without_nodes();
    for (k, origin) in origins.iter().enumerate() {
        match *origin {
            Origin::Base(i) => merged.copy_node(map, i, k),
            Origin::Edit { e, j } => merged.copy_node(&maps[e], j, k),
        }
    }
    Ok(merged)
}

/// A `--set`-style override and where it came from (for diagnostics).
struct Override {
    text: String,
    origin: Option<PathBuf>,
}

fn compose_inner(
    file: &Path,
    overrides: Vec<Override>,
    edits: Vec<NodeEdits>,
    chain: &mut Vec<PathBuf>,
) -> Result<Composed, Diagnostics> {
    let text = std::fs::read_to_string(file).map_err(|e| {
        Diagnostics::of(file, vec![Diagnostic { pos: Pos::START, message: format!("cannot read the graph file: {e}") }])
    })?;
    let base_dir =
        file.parent().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p }).unwrap_or(Path::new("."));
    let base_dir = base_dir.canonicalize().unwrap_or_else(|_| base_dir.to_path_buf());
    let fail = |items| Diagnostics::of(file, items);
    let at_start = |message: String| fail(vec![Diagnostic { pos: Pos::START, message }]);
    let (parsed, file_map) = spec::parse_file(&text).map_err(|f| {
        let message =
            if f.message.starts_with("invalid graph") { f.message } else { format!("invalid graph: {}", f.message) };
        fail(vec![Diagnostic { pos: f.pos.unwrap_or(Pos::START), message }])
    })?;
    let mut spec = match parsed {
        GraphFile::Extension(ext) => {
            let me = file.canonicalize().unwrap_or_else(|_| file.to_path_buf());
            if chain.contains(&me) {
                return Err(at_start(format!(
                    "`extends` forms a cycle: {}",
                    chain.iter().chain([&me]).map(|p| p.display().to_string()).collect::<Vec<_>>().join(" -> ")
                )));
            }
            chain.push(me);
            let parent = base_dir.join(&ext.extends);
            if !parent.is_file() {
                return Err(at_start(format!(
                    "`extends: {}`: no such graph file ({})",
                    ext.extends.display(),
                    parent.display()
                )));
            }
            let mut all: Vec<Override> =
                ext.set.into_iter().map(|text| Override { text, origin: Some(file.to_path_buf()) }).collect();
            all.extend(overrides);
            let mut all_edits = Vec::new();
            if !ext.remove.is_empty() || !ext.nodes.is_empty() || !ext.deploy.is_empty() {
                all_edits.push(NodeEdits {
                    file: file.to_path_buf(),
                    map: file_map,
                    remove: ext.remove,
                    nodes: ext.nodes,
                    deploy: ext.deploy,
                });
            }
            all_edits.extend(edits);
            return compose_inner(&parent, all, all_edits, chain);
        }
        GraphFile::Graph(spec) => spec,
    };
    let extensions: Vec<PathBuf> = edits.iter().map(|e| e.file.clone()).collect();
    let fail = |items| Diagnostics { file: file.to_path_buf(), extensions: extensions.clone(), items };
    let map = apply_node_edits(&mut spec, &file_map, &edits).map_err(fail)?;
    let mut errs = Vec::new();
    for o in &overrides {
        if let Err((node_index, m)) = apply_override(&mut spec, &o.text) {
            let pos = node_index.map(|i| map.value(&format!("nodes[{i}].config"))).unwrap_or(Pos::START);
            let what = match &o.origin {
                None => format!("--set `{}`", o.text),
                Some(f) => format!("`set: {}` of {}", o.text, f.display()),
            };
            errs.push(Diagnostic { pos, message: format!("{what}: {m}") });
        }
    }
    if !errs.is_empty() {
        return Err(fail(errs));
    }
    Ok(Composed { spec, map, base_dir, file: file.to_path_buf(), extensions })
}

/// The graph's node ids, for messages.
pub(crate) fn node_ids(spec: &GraphSpec) -> String {
    spec.nodes.iter().map(|n| n.id.as_str()).collect::<Vec<_>>().join(", ")
}

/// Sets one config value: `node.key.subkey=value`.
fn apply_override(spec: &mut GraphSpec, o: &str) -> Result<(), (Option<usize>, String)> {
    let (path, value) = o.split_once('=').ok_or((None, "expected node.key=value".to_string()))?;
    let mut keys = path.split('.');
    let node_id = keys.next().unwrap_or("");
    let keys: Vec<&str> = keys.collect();
    let i = spec
        .nodes
        .iter()
        .position(|n| n.id == node_id)
        .ok_or_else(|| (None, format!("no node `{node_id}`; nodes: {}", node_ids(spec))))?;
    if keys.is_empty() || keys.iter().any(|k| k.is_empty()) {
        return Err((Some(i), "expected node.key=value (a config key after the node id)".into()));
    }
    let value: yaml_serde::Value =
        yaml_serde::from_str(value).map_err(|e| (Some(i), format!("value is not YAML: {e}")))?;
    let mut at = spec.nodes[i].config.get_or_insert_with(|| yaml_serde::Value::Mapping(Default::default()));
    for (depth, key) in keys.iter().enumerate() {
        let yaml_serde::Value::Mapping(m) = at else {
            return Err((Some(i), format!("`{}` is not a mapping", keys[..depth].join("."))));
        };
        let k = yaml_serde::Value::String(key.to_string());
        if depth + 1 == keys.len() {
            m.insert(k, value);
            return Ok(());
        }
        at = m.entry(k).or_insert_with(|| yaml_serde::Value::Mapping(Default::default()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph(text: &str) -> GraphSpec {
        spec::parse(text).unwrap().0
    }

    const TWO: &str = "nodes:\n  - id: a\n    operator: test-source\n    config: {count: 2}\n  - id: b\n    operator: test-sink\n    inputs: {in: a/value}\n";

    #[test]
    fn overrides_set_nested_keys_and_name_what_is_wrong() {
        let cases: &[(&str, Result<&str, &str>)] = &[
            ("a.count=5", Ok("{\"count\":5}")),
            ("a.limits.max=1.5", Ok("{\"count\":2,\"limits\":{\"max\":1.5}}")),
            ("a.count={x: [1, 2]}", Ok("{\"count\":{\"x\":[1,2]}}")),
            ("nobody.count=5", Err("no node `nobody`; nodes: a, b")),
            ("a", Err("expected node.key=value")),
            ("a.=3", Err("a config key after the node id")),
            ("a.count.deeper=3", Err("`count` is not a mapping")),
            ("a.count=[unclosed", Err("value is not YAML")),
        ];
        for (text, expected) in cases {
            let mut spec = graph(TWO);
            let got = apply_override(&mut spec, text);
            match expected {
                Ok(json) => {
                    assert!(got.is_ok(), "{text}: {got:?}");
                    let config = spec::yaml_to_json(spec.nodes[0].config.as_ref().unwrap()).unwrap();
                    assert_eq!(config.to_string(), *json, "{text}");
                }
                Err(message) => {
                    let (_, m) = got.expect_err(text);
                    assert!(m.contains(message), "{text}: {m}");
                }
            }
        }
        // A node without `config:` gets one.
        let mut spec = graph(TWO);
        apply_override(&mut spec, "b.limit=1").unwrap();
        assert_eq!(spec::yaml_to_json(spec.nodes[1].config.as_ref().unwrap()).unwrap().to_string(), "{\"limit\":1}");
    }

    fn edit(remove: &[&str], nodes: &str) -> NodeEdits {
        let text = format!("extends: base.yml\nremove: [{}]\nnodes: {nodes}\n", remove.join(", "));
        let (GraphFile::Extension(ext), map) = spec::parse_file(&text).unwrap() else { panic!("extension") };
        NodeEdits { file: "ext.yml".into(), map, remove: ext.remove, nodes: ext.nodes, deploy: ext.deploy }
    }

    #[test]
    fn node_edits_replace_in_place_add_and_remove() {
        let (mut spec, map) = spec::parse(TWO).unwrap();
        let edits = [edit(&[], "[{id: a, operator: test-source, config: {count: 9}}, {id: c, operator: test-sink}]")];
        let merged = apply_node_edits(&mut spec, &map, &edits).map_err(|e| format!("{e:?}")).unwrap();
        let ids: Vec<&str> = spec.nodes.iter().map(|n| n.id.as_str()).collect();
        assert_eq!(ids, ["a", "b", "c"], "a replaced in place, c added at the end");
        assert_eq!(merged.value("nodes[0].id").file, 1, "the replaced node is located in the extension");
        assert_eq!(merged.value("nodes[1].id"), Pos::at(5, 9), "b keeps its place in the base file");

        let (mut spec, map) = spec::parse(TWO).unwrap();
        let e = apply_node_edits(&mut spec, &map, &[edit(&["ghost"], "[]")]).unwrap_err();
        assert!(e[0].message.contains("no node `ghost` to remove; nodes: a, b"), "{e:?}");
        let (mut spec, map) = spec::parse(TWO).unwrap();
        let e = apply_node_edits(&mut spec, &map, &[edit(&["b"], "[{id: b, operator: test-sink}]")]).unwrap_err();
        assert!(e[0].message.contains("both removed and given"), "{e:?}");
        let (mut spec, map) = spec::parse(TWO).unwrap();
        apply_node_edits(&mut spec, &map, &[edit(&["b"], "[]")]).map_err(|e| format!("{e:?}")).unwrap();
        assert_eq!(spec.nodes.len(), 1);
    }
}
