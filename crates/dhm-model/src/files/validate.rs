//! Validation of a parsed or in-memory hand model, shared by the reader and
//! [`super::HandModelFiles::validate_with`]: the skeleton against the
//! reference hierarchy, the rest poses against each other, the mesh.

#[allow(unused_imports)]
use super::*;

// ---------------------------------------------------------------------------
// Skeleton validation (shared by read and validate)

pub(super) fn reference_name(j: usize) -> String {
    format!("{JOINT_NAME_PREFIX}{}", JOINT_NAMES[j])
}

pub(super) fn validate_skeleton(
    names: &[String],
    parents: &[Option<usize>],
    ctx: &Ctx,
) -> Result<(), HandModelError> {
    if names.len() != JOINT_COUNT {
        return Err(ctx.err(
            Item::Skeleton,
            None,
            format!("expected {JOINT_COUNT} joints, found {}", names.len()),
        ));
    }
    if parents.len() != names.len() {
        return Err(ctx.err(
            Item::Skeleton,
            None,
            format!("{} parents for {} joints", parents.len(), names.len()),
        ));
    }
    for (j, name) in names.iter().enumerate() {
        let expected = reference_name(j);
        if *name == expected {
            continue;
        }
        let message = match (0..JOINT_COUNT).find(|&k| reference_name(k) == *name) {
            Some(k) => format!(
                "joint id {j} is {name}, expected {expected} (the reference order puts {name} at id {k})"
            ),
            None => format!(
                "unknown joint name {name:?} at joint id {j}, expected {expected} (reference names: {})",
                JOINT_NAMES
                    .iter()
                    .map(|n| format!("{JOINT_NAME_PREFIX}{n}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            ),
        };
        return Err(ctx.err(Item::Joint(j), None, message));
    }
    for (j, parent) in parents.iter().enumerate() {
        if let Some(p) = *parent
            && p >= names.len()
        {
            return Err(ctx.err(
                Item::Joint(j),
                None,
                format!("parent id {p} of {} does not exist", names[j]),
            ));
        }
    }
    let roots: Vec<usize> = (0..names.len()).filter(|&j| parents[j].is_none()).collect();
    match roots.as_slice() {
        [_] => {}
        [] => {
            return Err(ctx.err(
                Item::Skeleton,
                None,
                format!(
                    "no root joint (parent -1); expected {}",
                    reference_name(ROOT_JOINT)
                ),
            ));
        }
        [first, second, ..] => {
            // Blame a root that the reference does not have.
            let blamed = if *first == ROOT_JOINT {
                *second
            } else {
                *first
            };
            let listed: Vec<&str> = roots.iter().map(|&j| names[j].as_str()).collect();
            return Err(ctx.err(
                Item::Joint(blamed),
                None,
                format!(
                    "{} root joints ({}), expected exactly one ({})",
                    roots.len(),
                    listed.join(", "),
                    reference_name(ROOT_JOINT)
                ),
            ));
        }
    }
    for j in 0..names.len() {
        // A chain longer than the joint count must revisit a joint.
        let mut current = j;
        let mut steps = 0;
        while let Some(p) = parents[current] {
            current = p;
            steps += 1;
            if steps > names.len() {
                let mut cycle = vec![current];
                let mut k = parents[current].expect("joint on a cycle has a parent");
                while k != current {
                    cycle.push(k);
                    k = parents[k].expect("joint on a cycle has a parent");
                }
                let first = *cycle.iter().min().expect("cycle is non-empty");
                let start = cycle
                    .iter()
                    .position(|&k| k == first)
                    .expect("min is in the cycle");
                cycle.rotate_left(start);
                let path: Vec<&str> = cycle.iter().map(|&k| names[k].as_str()).collect();
                return Err(ctx.err(
                    Item::Joint(first),
                    None,
                    format!(
                        "the parents form a cycle: {} -> {}",
                        path.join(" -> "),
                        path[0]
                    ),
                ));
            }
        }
    }
    for (j, parent) in parents.iter().enumerate() {
        if *parent != REFERENCE_PARENTS[j] {
            let describe = |p: Option<usize>| match p {
                Some(p) => reference_name(p),
                None => "none (root)".to_string(),
            };
            return Err(ctx.err(
                Item::Joint(j),
                None,
                format!(
                    "parent of {} is {}, the reference skeleton has {}",
                    names[j],
                    describe(*parent),
                    describe(REFERENCE_PARENTS[j])
                ),
            ));
        }
    }
    Ok(())
}

/// Mesh invariants: non-empty, finite, indices in range, no repeated
/// vertex in a face.
pub(super) fn validate_mesh(
    vertices: &[[f64; 3]],
    uvs: &[[f64; 2]],
    faces: &[[u32; 3]],
    face_uvs: &[[u32; 3]],
    ctx: &Ctx,
) -> Result<(), HandModelError> {
    let vertex_count = vertices.len();
    if vertex_count == 0 {
        return Err(ctx.err(Item::Obj, None, "the mesh has no vertices"));
    }
    if faces.is_empty() {
        return Err(ctx.err(Item::Obj, None, "the mesh has no faces"));
    }
    for (v, p) in vertices.iter().enumerate() {
        for (axis, x) in p.iter().enumerate() {
            if !x.is_finite() {
                return Err(ctx.err(
                    Item::Vertex(v),
                    None,
                    format!("vertex {v} coordinate {} is {x}", ["x", "y", "z"][axis]),
                ));
            }
        }
    }
    for (t, uv) in uvs.iter().enumerate() {
        for (axis, x) in uv.iter().enumerate() {
            if !x.is_finite() {
                return Err(ctx.err(
                    Item::Uv(t),
                    None,
                    format!("texture coordinate {t} {} is {x}", ["u", "v"][axis]),
                ));
            }
        }
    }
    if !face_uvs.is_empty() && face_uvs.len() != faces.len() {
        return Err(ctx.err(
            Item::Obj,
            None,
            format!(
                "{} faces but {} face uv triples (must be equal, or no uvs)",
                faces.len(),
                face_uvs.len()
            ),
        ));
    }
    for (f, face) in faces.iter().enumerate() {
        for &i in face {
            if i as usize >= vertex_count {
                return Err(ctx.err(
                    Item::Face(f),
                    None,
                    format!(
                        "face {f} refers to vertex {} (1-based), but the mesh has {vertex_count} vertices",
                        i as u64 + 1
                    ),
                ));
            }
        }
        if face[0] == face[1] || face[1] == face[2] || face[0] == face[2] {
            return Err(ctx.err(
                Item::Face(f),
                None,
                format!(
                    "face {f} is degenerate: it repeats a vertex ({} {} {}, 1-based)",
                    face[0] as u64 + 1,
                    face[1] as u64 + 1,
                    face[2] as u64 + 1
                ),
            ));
        }
    }
    let uv_count = uvs.len();
    for (f, face_uv) in face_uvs.iter().enumerate() {
        for &i in face_uv {
            if i as usize >= uv_count {
                return Err(ctx.err(
                    Item::Face(f),
                    None,
                    format!(
                        "face {f} refers to texture coordinate {} (1-based), but the mesh has {uv_count}",
                        i as u64 + 1
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// `[Rz(z) Ry(y) Rx(x) | t]`.
pub(super) fn rigid_from_euler_xyz(euler: [f64; 3], t: [f64; 3]) -> Mat4 {
    dhm_skin::mat64::rigid4(&dhm_skin::rotation_from_euler_f64(euler), t)
}

/// `global[c] = global[parent] · local[c]`, the root's global = its local.
pub(super) fn chain_global_from_local(parents: &[Option<usize>], local: &[Mat4]) -> Vec<Mat4> {
    let mut global = local.to_vec();
    for c in parents_first_order(parents) {
        if let Some(p) = parents[c] {
            global[c] = mat_mul(&global[p], &local[c]);
        }
    }
    global
}

/// (max |rotation entry difference|, |translation difference|).
pub(super) fn rigid_difference(a: &Mat4, b: &Mat4) -> (f64, f64) {
    let mut rot: f64 = 0.0;
    let mut trans2 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            rot = rot.max((a[i][j] - b[i][j]).abs());
        }
        trans2 += (a[i][3] - b[i][3]).powi(2);
    }
    // NaN must not vanish in `max`.
    if a.iter().chain(b).flatten().any(|x| x.is_nan()) {
        rot = f64::NAN;
    }
    (rot, trans2.sqrt())
}

/// `err <= tol`, false for NaN (so a NaN error never passes a check).
pub(super) fn within(err: f64, tol: f64) -> bool {
    err <= tol
}

pub(super) fn describe_non_finite(x: f64) -> &'static str {
    if x.is_nan() { "NaN" } else { "infinite" }
}

/// Finite entries, last row `0 0 0 1`, orthonormal rotation, det +1.
pub(super) fn check_rigid(m: &Mat4, joint: &str, tol: &ValidationTolerance) -> Result<(), String> {
    for (r, row) in m.iter().enumerate() {
        for (c, x) in row.iter().enumerate() {
            if !x.is_finite() {
                return Err(format!(
                    "entry (row {r}, col {c}) of the matrix of {joint} is {}",
                    describe_non_finite(*x)
                ));
            }
        }
    }
    let last_row_err = (0..4)
        .map(|c| (m[3][c] - IDENTITY[3][c]).abs())
        .fold(0.0, f64::max);
    if !within(last_row_err, tol.last_row) {
        return Err(format!(
            "matrix of {joint} is not rigid: last row is {} {} {} {}, expected 0 0 0 1 (tolerance {})",
            m[3][0], m[3][1], m[3][2], m[3][3], tol.last_row
        ));
    }
    let mut ortho_err: f64 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[k][i] * m[k][j]).sum();
            ortho_err = ortho_err.max((dot - IDENTITY[i][j]).abs());
        }
    }
    if !within(ortho_err, tol.orthonormality) {
        return Err(format!(
            "matrix of {joint} is not rigid: its rotation is not orthonormal, max |R^T R - I| = {ortho_err:e} (tolerance {})",
            tol.orthonormality
        ));
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    // Entries are finite here, so `det` is too.
    if det <= 0.0 {
        return Err(format!(
            "matrix of {joint} is not a rotation: determinant {det}, expected +1 (a reflection)"
        ));
    }
    Ok(())
}
