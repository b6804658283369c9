//! `hand.obj`: the mesh in centimetres.

#[allow(unused_imports)]
use super::*;

pub(super) struct ObjData {
    pub(super) vertices: Vec<[f64; 3]>,
    pub(super) uvs: Vec<[f64; 2]>,
    pub(super) faces: Vec<[u32; 3]>,
    pub(super) face_uvs: Vec<[u32; 3]>,
    pub(super) vertex_lines: Vec<usize>,
    pub(super) uv_lines: Vec<usize>,
    pub(super) face_lines: Vec<usize>,
}

/// OBJ statements that carry nothing this model needs.
pub(super) const IGNORED_OBJ_STATEMENTS: [&str; 17] = [
    "vn",
    "vp",
    "o",
    "g",
    "s",
    "mg",
    "usemtl",
    "mtllib",
    "usemap",
    "maplib",
    "l",
    "p",
    "lod",
    "bevel",
    "c_interp",
    "d_interp",
    "shadow_obj",
];

/// Resolve one OBJ index (1-based, or negative = relative to the `count`
/// elements defined so far) to 0-based.
pub(super) fn resolve_obj_index(
    path: &Path,
    line: usize,
    token: &str,
    count: usize,
    what: &str,
) -> Result<u32, HandModelError> {
    let i: i64 = token.parse().map_err(|_| {
        HandModelError::parse(
            path,
            line,
            format!("{what} index `{}` is not an integer", clip(token)),
        )
    })?;
    let zero_based = match i {
        0 => {
            return Err(HandModelError::parse(
                path,
                line,
                format!("{what} index 0 (OBJ indices are 1-based)"),
            ));
        }
        i if i > 0 => i - 1,
        i => {
            let resolved = count as i64 + i;
            if resolved < 0 {
                return Err(HandModelError::parse(
                    path,
                    line,
                    format!("relative {what} index {i}, but only {count} are defined so far"),
                ));
            }
            resolved
        }
    };
    u32::try_from(zero_based)
        .map_err(|_| HandModelError::parse(path, line, format!("{what} index {i} is too large")))
}

pub(super) fn parse_obj(path: &Path, bytes: &[u8]) -> Result<ObjData, HandModelError> {
    let mut obj = ObjData {
        vertices: Vec::new(),
        uvs: Vec::new(),
        faces: Vec::new(),
        face_uvs: Vec::new(),
        vertex_lines: Vec::new(),
        uv_lines: Vec::new(),
        face_lines: Vec::new(),
    };
    // Whether faces carry texture indices, and the line that decided it.
    let mut faces_have_uvs: Option<(bool, usize)> = None;
    for_each_data_line(path, bytes, |line, tokens| {
        let args = &tokens[1..];
        match tokens[0] {
            "v" => {
                if args.len() != 3 && args.len() != 6 {
                    return Err(HandModelError::parse(
                        path,
                        line,
                        format!(
                            "vertex needs 3 coordinates (optionally followed by an RGB colour), found {} values",
                            args.len()
                        ),
                    ));
                }
                let mut p = [0.0; 3];
                for (axis, token) in args[..3].iter().enumerate() {
                    let cm = parse_finite(path, line, token, &|| {
                        format!(
                            "vertex {} coordinate {}",
                            obj.vertices.len(),
                            ["x", "y", "z"][axis]
                        )
                    })?;
                    p[axis] = cm * MM_PER_OBJ_UNIT;
                }
                obj.vertices.push(p);
                obj.vertex_lines.push(line);
            }
            "vt" => {
                if args.len() != 2 && args.len() != 3 {
                    return Err(HandModelError::parse(
                        path,
                        line,
                        format!(
                            "texture coordinate needs 2 values (u v), found {}",
                            args.len()
                        ),
                    ));
                }
                let mut uv = [0.0; 2];
                for (axis, token) in args[..2].iter().enumerate() {
                    uv[axis] = parse_finite(path, line, token, &|| {
                        format!("texture coordinate {} {}", obj.uvs.len(), ["u", "v"][axis])
                    })?;
                }
                if let Some(w) = args.get(2) {
                    parse_finite(path, line, w, &|| {
                        format!("texture coordinate {} w", obj.uvs.len())
                    })?;
                }
                obj.uvs.push(uv);
                obj.uv_lines.push(line);
            }
            "f" => {
                if args.len() != 3 {
                    return Err(HandModelError::parse(
                        path,
                        line,
                        if args.len() > 3 {
                            format!(
                                "face has {} corners; only triangles are supported (triangulate the mesh first)",
                                args.len()
                            )
                        } else {
                            format!("face has {} corners, a triangle needs 3", args.len())
                        },
                    ));
                }
                let mut face = [0u32; 3];
                let mut face_uv = [0u32; 3];
                let mut corner_has_uv = [false; 3];
                for (k, corner) in args.iter().enumerate() {
                    let parts: Vec<&str> = corner.split('/').collect();
                    let bad_corner = || {
                        HandModelError::parse(
                            path,
                            line,
                            format!(
                                "face corner `{}` is not one of a, a/at, a/at/an, a//an",
                                clip(corner)
                            ),
                        )
                    };
                    if parts.len() > 3 || parts[0].is_empty() {
                        return Err(bad_corner());
                    }
                    face[k] =
                        resolve_obj_index(path, line, parts[0], obj.vertices.len(), "vertex")?;
                    match parts.get(1) {
                        Some(t) if !t.is_empty() => {
                            face_uv[k] = resolve_obj_index(
                                path,
                                line,
                                t,
                                obj.uvs.len(),
                                "texture coordinate",
                            )?;
                            corner_has_uv[k] = true;
                        }
                        Some(_) if parts.len() == 2 => return Err(bad_corner()),
                        _ => {}
                    }
                    if let Some(n) = parts.get(2) {
                        // Normals are ignored, but must be well formed.
                        n.parse::<i64>().map_err(|_| bad_corner())?;
                    }
                }
                let has_uv = corner_has_uv[0];
                if corner_has_uv.iter().any(|&h| h != has_uv) {
                    return Err(HandModelError::parse(
                        path,
                        line,
                        "some corners of the face have texture indices and some do not",
                    ));
                }
                match faces_have_uvs {
                    None => faces_have_uvs = Some((has_uv, line)),
                    Some((earlier, first_line)) if earlier != has_uv => {
                        return Err(HandModelError::parse(
                            path,
                            line,
                            format!(
                                "face {} texture indices, but the first face (line {first_line}) {}",
                                if has_uv { "has" } else { "has no" },
                                if earlier { "has" } else { "has none" }
                            ),
                        ));
                    }
                    Some(_) => {}
                }
                obj.faces.push(face);
                if has_uv {
                    obj.face_uvs.push(face_uv);
                }
                obj.face_lines.push(line);
            }
            keyword if IGNORED_OBJ_STATEMENTS.contains(&keyword) || keyword == "trace_obj" => {}
            keyword => {
                return Err(HandModelError::parse(
                    path,
                    line,
                    format!("unsupported OBJ statement `{}`", clip(keyword)),
                ));
            }
        }
        Ok(())
    })?;
    Ok(obj)
}

/// The OBJ (cm) text of a millimetre coordinate that the reader's
/// `parse * 10` maps back to `mm`, exactly when possible.
pub(super) fn format_obj_coordinate(mm: f64) -> String {
    let cm = mm / MM_PER_OBJ_UNIT;
    // Nearest candidates first.
    let candidates = [
        cm,
        cm.next_up(),
        cm.next_down(),
        cm.next_up().next_up(),
        cm.next_down().next_down(),
    ];
    for c in candidates {
        let text = format_f64(c);
        if text.parse::<f64>().map(|v| v * MM_PER_OBJ_UNIT) == Ok(mm) {
            return text;
        }
    }
    format_f64(cm)
}

pub(super) fn format_obj(model: &HandModelFiles) -> String {
    let mut s = String::new();
    s.push_str("# hand mesh written by dhm-model; coordinates in centimetres\n");
    for p in &model.vertices {
        s.push_str(&format!(
            "v {} {} {}\n",
            format_obj_coordinate(p[0]),
            format_obj_coordinate(p[1]),
            format_obj_coordinate(p[2])
        ));
    }
    for uv in &model.uvs {
        s.push_str(&format!("vt {} {}\n", format_f64(uv[0]), format_f64(uv[1])));
    }
    for (f, face) in model.faces.iter().enumerate() {
        match model.face_uvs.get(f) {
            Some(t) => s.push_str(&format!(
                "f {}/{} {}/{} {}/{}\n",
                face[0] as u64 + 1,
                t[0] as u64 + 1,
                face[1] as u64 + 1,
                t[1] as u64 + 1,
                face[2] as u64 + 1,
                t[2] as u64 + 1
            )),
            None => s.push_str(&format!(
                "f {} {} {}\n",
                face[0] as u64 + 1,
                face[1] as u64 + 1,
                face[2] as u64 + 1
            )),
        }
    }
    s
}
