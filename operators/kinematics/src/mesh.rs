//! Vertices of the URDF's collision meshes, grouped into the mesh's connected parts (each part
//! becomes one convex hull, see [`read_parts`]).
//!
//! * STL, binary or ASCII.
//! * COLLADA (`.dae`): the `POSITION` source of each `<mesh>`. The TIAGo collision DAEs are
//!   single-shape MeshLab exports without node transforms; their `<up_axis>Y_UP</up_axis>` is
//!   *not* applied (checked: the DAE vertices match the visual STL of the same link in raw
//!   coordinates, as ROS and pybullet read them). A DAE with `<matrix>`, `<translate>`,
//!   `<rotate>` or `<scale>` node transforms is refused rather than misread.
//!
//! `package://NAME/rest` resolves against the first ancestor directory of the URDF named NAME.

use std::path::{Path, PathBuf};

/// Resolves a mesh URI relative to the URDF file.
pub fn resolve_uri(uri: &str, urdf_path: &Path) -> Result<PathBuf, String> {
    if let Some(rest) = uri.strip_prefix("package://") {
        let (pkg, rel) = rest.split_once('/').ok_or_else(|| format!("`{uri}` has no path after the package name"))?;
        let mut dir = urdf_path.parent();
        while let Some(d) = dir {
            if d.file_name().is_some_and(|n| n == pkg) {
                return Ok(d.join(rel));
            }
            dir = d.parent();
        }
        Err(format!("no ancestor directory of {} is named `{pkg}`", urdf_path.display()))
    } else if let Some(rest) = uri.strip_prefix("file://") {
        Ok(PathBuf::from(rest))
    } else {
        let p = Path::new(uri);
        Ok(if p.is_absolute() { p.to_path_buf() } else { urdf_path.parent().unwrap_or(Path::new(".")).join(p) })
    }
}

/// Reads the vertices of an STL or DAE file (all parts together).
pub fn read_vertices(path: &Path) -> Result<Vec<[f64; 3]>, String> {
    Ok(read_parts(path)?.concat())
}

/// Reads an STL or DAE file as its connected parts: faces sharing a vertex (same position)
/// belong to one part; each part's vertices, parts in order of first appearance. The torso
/// collision DAE of TIAGo is a union of 10 boxes: the hull of the whole mesh fills the concave
/// space between them (where the arm's first links move), the hulls of its parts do not.
pub fn read_parts(path: &Path) -> Result<Vec<Vec<[f64; 3]>>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let faces = match ext.as_str() {
        "stl" => stl_vertices(&bytes).map(|v| v.chunks(3).map(<[[f64; 3]]>::to_vec).collect()),
        "dae" => dae_faces(std::str::from_utf8(&bytes).map_err(|e| format!("{} is not UTF-8: {e}", path.display()))?),
        other => Err(format!("unsupported mesh format `.{other}`")),
    }
    .map_err(|e| format!("{}: {e}", path.display()))?;
    let total: usize = faces.iter().map(Vec::len).sum();
    if total < 4 {
        return Err(format!("{}: {total} vertices, a hull needs 4", path.display()));
    }
    if faces.iter().flatten().any(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(format!("{}: non-finite vertex", path.display()));
    }
    Ok(connected_parts(&faces))
}

/// Groups faces (lists of vertex positions) into parts connected through shared positions
/// (compared exactly: the exporters write a shared vertex once).
fn connected_parts(faces: &[Vec<[f64; 3]>]) -> Vec<Vec<[f64; 3]>> {
    use std::collections::HashMap;
    let key = |p: &[f64; 3]| p.map(|c| if c == 0.0 { 0u64 } else { c.to_bits() });
    let mut id_of: HashMap<[u64; 3], usize> = HashMap::new();
    let mut points: Vec<[f64; 3]> = Vec::new();
    let mut parent: Vec<usize> = Vec::new();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for face in faces {
        let mut first = None;
        for p in face {
            let id = *id_of.entry(key(p)).or_insert_with(|| {
                points.push(*p);
                parent.push(points.len() - 1);
                points.len() - 1
            });
            match first {
                None => first = Some(id),
                Some(f) => {
                    let (a, b) = (root(&mut parent, f), root(&mut parent, id));
                    parent[a.max(b)] = a.min(b);
                }
            }
        }
    }
    let mut part_of_root: HashMap<usize, usize> = HashMap::new();
    let mut parts: Vec<Vec<[f64; 3]>> = Vec::new();
    for (i, point) in points.iter().enumerate() {
        let r = root(&mut parent, i);
        let k = *part_of_root.entry(r).or_insert_with(|| {
            parts.push(Vec::new());
            parts.len() - 1
        });
        parts[k].push(*point);
    }
    parts
}

fn stl_vertices(b: &[u8]) -> Result<Vec<[f64; 3]>, String> {
    if b.len() >= 84 {
        let n = u32::from_le_bytes([b[80], b[81], b[82], b[83]]) as usize;
        if 84 + 50 * n == b.len() {
            let mut out = Vec::with_capacity(3 * n);
            for t in 0..n {
                let base = 84 + 50 * t + 12;
                for v in 0..3 {
                    let mut p = [0.0; 3];
                    for (c, pc) in p.iter_mut().enumerate() {
                        let o = base + 12 * v + 4 * c;
                        *pc = f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]) as f64;
                    }
                    out.push(p);
                }
            }
            return Ok(out);
        }
    }
    let text = std::str::from_utf8(b).map_err(|_| "neither binary STL (size mismatch) nor ASCII STL".to_string())?;
    let mut out = Vec::new();
    for line in text.lines() {
        let mut it = line.split_whitespace();
        if it.next() == Some("vertex") {
            let mut p = [0.0; 3];
            for pc in &mut p {
                *pc = it.next().and_then(|s| s.parse().ok()).ok_or_else(|| format!("bad vertex line `{line}`"))?;
            }
            out.push(p);
        }
    }
    Ok(out)
}

/// The value of attribute `name` in the start tag `tag` (text from `<` to `>`).
fn attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let key = format!(" {name}=\"");
    let at = tag.find(&key)? + key.len();
    let len = tag[at..].find('"')?;
    Some(&tag[at..at + len])
}

/// The numbers of `<float_array>` of `<source id="id">`.
fn dae_source(s: &str, id: &str) -> Result<Vec<f64>, String> {
    let source_at = s.find(&format!("<source id=\"{id}\"")).ok_or_else(|| format!("source `{id}` not found"))?;
    let fa =
        s[source_at..].find("<float_array").ok_or_else(|| format!("source `{id}` has no float_array"))? + source_at;
    let open_end = s[fa..].find('>').ok_or("unterminated float_array")? + fa + 1;
    let close = s[open_end..].find("</float_array>").ok_or("unterminated float_array")? + open_end;
    s[open_end..close]
        .split_whitespace()
        .map(str::parse::<f64>)
        .collect::<Result<_, _>>()
        .map_err(|e| format!("bad number in `{id}`: {e}"))
}

/// Vertices referenced by the triangles / polylists (several primitives may share one
/// position pool: the TIAGo torso DAEs do, each using a different subset).
#[cfg(test)]
fn dae_vertices(s: &str) -> Result<Vec<[f64; 3]>, String> {
    Ok(dae_faces(s)?.concat())
}

/// The faces of the triangles (3 vertices each) and polylists (`<vcount>` vertices each; a
/// polylist without `<vcount>` counts as one face, i.e. one part).
fn dae_faces(s: &str) -> Result<Vec<Vec<[f64; 3]>>, String> {
    for tag in ["<matrix", "<translate", "<rotate", "<scale"] {
        if s.contains(tag) {
            return Err(format!("DAE node transform `{tag}>` is not supported"));
        }
    }
    let mut out: Vec<Vec<[f64; 3]>> = Vec::new();
    for prim in ["<triangles", "<polylist"] {
        let end_tag = if prim == "<triangles" { "</triangles>" } else { "</polylist>" };
        let mut rest = s;
        while let Some(at) = rest.find(prim) {
            let body_end = rest[at..].find(end_tag).ok_or_else(|| format!("unterminated {prim}>"))? + at;
            let body = &rest[at..body_end];
            let mut stride = 0usize;
            let mut vertex: Option<(usize, String)> = None;
            let mut cur = body;
            while let Some(i) = cur.find("<input") {
                let tag_end = cur[i..].find('>').ok_or("unterminated <input>")? + i;
                let tag = &cur[i..tag_end];
                let offset: usize =
                    attr(tag, "offset").unwrap_or("0").parse().map_err(|e| format!("bad input offset: {e}"))?;
                stride = stride.max(offset + 1);
                if attr(tag, "semantic") == Some("VERTEX") {
                    let src = attr(tag, "source").ok_or("VERTEX input without source")?.trim_start_matches('#');
                    vertex = Some((offset, src.to_string()));
                }
                cur = &cur[tag_end..];
            }
            let (voff, vid) = vertex.ok_or_else(|| format!("{prim}> without a VERTEX input"))?;
            // <vertices id="vid"><input semantic="POSITION" source="#pos"/></vertices>
            let vat =
                s.find(&format!("<vertices id=\"{vid}\"")).ok_or_else(|| format!("vertices `{vid}` not found"))?;
            let vend = s[vat..].find("</vertices>").ok_or("unterminated <vertices>")? + vat;
            let pos_in = s[vat..vend]
                .find("semantic=\"POSITION\"")
                .ok_or_else(|| format!("vertices `{vid}` has no POSITION"))?
                + vat;
            let tag_start = s[..pos_in].rfind('<').unwrap_or(vat);
            let tag_end = s[pos_in..].find('>').ok_or("unterminated <input>")? + pos_in;
            let pid = attr(&s[tag_start..tag_end], "source").ok_or("POSITION without source")?.trim_start_matches('#');
            let pos = dae_source(s, pid)?;
            let p_at = body.find("<p>").ok_or_else(|| format!("{prim}> without <p>"))? + 3;
            let p_end = body[p_at..].find("</p>").ok_or("unterminated <p>")? + p_at;
            let idx: Vec<usize> = body[p_at..p_end]
                .split_whitespace()
                .map(str::parse::<usize>)
                .collect::<Result<_, _>>()
                .map_err(|e| format!("bad index: {e}"))?;
            let mut vertices = Vec::new();
            for k in (voff..idx.len()).step_by(stride.max(1)) {
                let v = idx[k];
                if 3 * v + 2 >= pos.len() {
                    return Err(format!("vertex index {v} out of range ({} positions)", pos.len() / 3));
                }
                vertices.push([pos[3 * v], pos[3 * v + 1], pos[3 * v + 2]]);
            }
            let counts: Vec<usize> = if prim == "<triangles" {
                vec![3; vertices.len().div_ceil(3)]
            } else if let Some(vc) = body.find("<vcount>") {
                let vc_end = body[vc..].find("</vcount>").ok_or("unterminated <vcount>")? + vc;
                body[vc + 8..vc_end]
                    .split_whitespace()
                    .map(str::parse::<usize>)
                    .collect::<Result<_, _>>()
                    .map_err(|e| format!("bad vcount: {e}"))?
            } else {
                vec![vertices.len()]
            };
            let mut rest_v = vertices.as_slice();
            for n in counts {
                let (face, tail) = rest_v.split_at(n.min(rest_v.len()));
                if !face.is_empty() {
                    out.push(face.to_vec());
                }
                rest_v = tail;
            }
            if !rest_v.is_empty() {
                out.push(rest_v.to_vec());
            }
            rest = &rest[body_end..];
        }
    }
    if out.is_empty() {
        return Err("no <triangles> or <polylist> with vertices".into());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn package_uri_resolves_against_an_ancestor() {
        let urdf = Path::new("/x/share/example-robot-data/robots/tiago_description/robots/t.urdf");
        let p = resolve_uri("package://example-robot-data/robots/m.stl", urdf).unwrap();
        assert_eq!(p, Path::new("/x/share/example-robot-data/robots/m.stl"));
        assert!(resolve_uri("package://nope/m.stl", urdf).unwrap_err().contains("nope"));
        assert!(resolve_uri("package://nopath", urdf).is_err());
    }

    #[test]
    fn ascii_stl_and_dae_parse() {
        let stl = b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid\n";
        assert_eq!(stl_vertices(stl).unwrap().len(), 3);
        // Two positions used of three, with a NORMAL input interleaved (stride 2).
        let dae = r##"<source id="a-pos"><float_array id="x" count="9">0 0 0 1 2 3 9 9 9</float_array></source>
            <vertices id="v"><input semantic="POSITION" source="#a-pos"/></vertices>
            <triangles count="1"><input offset="0" semantic="VERTEX" source="#v"/><input offset="1" semantic="NORMAL" source="#n"/>
            <p>0 5 1 5 0 5</p></triangles>"##;
        assert_eq!(dae_vertices(dae).unwrap(), vec![[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]);
        assert!(dae_vertices(&dae.replace("<p>0 5 1 5 0 5</p>", "<p>7 0</p>")).unwrap_err().contains("out of range"));
        assert!(dae_vertices("<matrix>1</matrix>").unwrap_err().contains("matrix"));
        assert!(dae_vertices("<nothing/>").is_err());
    }

    #[test]
    fn faces_sharing_a_position_form_one_part() {
        let t = |a: [f64; 3], b: [f64; 3], c: [f64; 3]| vec![a, b, c];
        let faces = vec![
            t([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
            t([5.0, 5.0, 5.0], [6.0, 5.0, 5.0], [5.0, 6.0, 5.0]), // a second part
            t([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.0, 0.0, 1.0]), // joins the first (shares an edge)
            t([6.0, 5.0, 5.0], [9.0, 9.0, 9.0], [5.0, 5.0, 5.0]),
        ];
        let parts = connected_parts(&faces);
        assert_eq!(parts.len(), 2, "{parts:?}");
        assert_eq!(parts[0], vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.0, 0.0, 1.0]]);
        assert_eq!(parts[1].len(), 4);
        // A polylist: vcount 4 + 3, the two faces share no vertex.
        let dae = r##"<source id="a-pos"><float_array id="x" count="21">0 0 0 1 0 0 1 1 0 0 1 0 5 5 5 6 5 5 5 6 5</float_array></source>
            <vertices id="v"><input semantic="POSITION" source="#a-pos"/></vertices>
            <polylist count="2"><input offset="0" semantic="VERTEX" source="#v"/><vcount>4 3</vcount><p>0 1 2 3 4 5 6</p></polylist>"##;
        let faces = dae_faces(dae).unwrap();
        assert_eq!(faces.iter().map(Vec::len).collect::<Vec<_>>(), [4, 3]);
        assert_eq!(connected_parts(&faces).len(), 2);
    }
}
