//! The reference hand-model file format.
//!
//! A hand model is a directory holding six text files (the layout of the
//! authors' released `hand_model/`):
//!
//! | file | content |
//! |---|---|
//! | `hand.obj` | `v x y z` in **centimetres**, `vt u v`, triangles `f a/at b/bt c/ct` (1-based) |
//! | `skeleton.txt` | `name joint_id parent_id`, root parent `-1` |
//! | `skinning_weight.txt` | `vertex_id name w name w ...` (0-based vertex id) |
//! | `local_pose.txt` | `name` + 16 floats: row-major 4x4 rest transform in the parent's frame, mm |
//! | `global_pose.txt` | `name` + 16 floats: rest transform in model space, mm |
//! | `global_pose_inv.txt` | `name` + 16 floats: its inverse (the inverse bind matrix) |
//!
//! [`read_hand_model_dir`] parses all files into a [`HandModelFiles`] (in
//! millimetres: OBJ coordinates are multiplied by 10) and validates it once
//! ([`HandModelFiles::validate_with`]); nothing is renormalised or repaired
//! silently. [`write_hand_model_dir`] writes the same format back.
//!
//! # Parsing rules
//! - Tokens are separated by any ASCII whitespace; `\r\n` line ends, a UTF-8
//!   byte-order mark, blank lines and lines whose first non-blank character is
//!   `#` are accepted everywhere. Trailing spaces (the reference writes one
//!   after the last weight / matrix entry) are accepted but not required.
//! - `hand.obj`: `v` takes 3 coordinates (or 3 + an RGB colour, which is
//!   ignored); `vt` takes 2 (a third `w` is ignored). Face corners may be
//!   `a`, `a/at`, `a/at/an` or `a//an`; negative (relative) OBJ indices are
//!   resolved; all faces must agree on whether they carry texture indices.
//!   **Polygons with more than 3 corners are an error** (no silent
//!   triangulation: triangulate the mesh before import). `vn`, `o`, `g`, `s`,
//!   `usemtl`, `mtllib`, `vp`, `l`, `p` and the other display/grouping
//!   statements of the OBJ spec are ignored; any other statement is an error.
//! - Every number must be finite; `NaN`/`inf` are errors naming the field.
//!
//! # Writing
//! Each file is written to a temporary file in the target directory and then
//! renamed over the destination, so a reader never sees a half-written file
//! (the directory as a whole is not updated atomically). Numbers are written
//! with the shortest representation that parses back to the same `f64`; OBJ
//! coordinates are divided by 10 (mm -> cm) choosing, among the nearest `f64`
//! values, one that multiplies back to the original millimetres exactly when
//! one exists (otherwise the error is one rounding step, far below 1e-6 mm).
//! Weight and matrix lines end with a space, as the reference parser (which
//! drops the last space-separated token) expects. A mesh without texture
//! coordinates is written with `f a b c` faces, which the reference Python
//! parser cannot read; ours can.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::HandModelError;

mod context;
mod lines;
mod obj;
mod pose;
mod skeleton;
mod validate;
mod weights;

use context::*;
use lines::*;
use obj::*;
use pose::*;
use skeleton::*;
use validate::*;
use weights::*;

// Matrix and hierarchy helpers: the kinematics crate's f64 reference ones.
use dhm_skin::mat64::IDENTITY4 as IDENTITY;
use dhm_skin::mat64::mul4 as mat_mul;
use dhm_skin::synthetic::rigid_inverse;
use dhm_skin::topological_order as parents_first_order;

/// Reference joint names without prefix, in index order (22).
pub const JOINT_NAMES: [&str; 22] = [
    "thumb_null",
    "thumb3",
    "thumb2",
    "thumb1",
    "thumb0",
    "index_null",
    "index3",
    "index2",
    "index1",
    "middle_null",
    "middle3",
    "middle2",
    "middle1",
    "ring_null",
    "ring3",
    "ring2",
    "ring1",
    "pinky_null",
    "pinky3",
    "pinky2",
    "pinky1",
    "wrist",
];

/// Prefix of every joint name as stored in the files (`b_r_wrist`).
pub const JOINT_NAME_PREFIX: &str = "b_r_";

/// Number of joints of the reference skeleton.
pub const JOINT_COUNT: usize = dhm_skin::NUM_JOINTS;

/// Index of the root joint (`wrist`).
pub const ROOT_JOINT: usize = dhm_skin::joint::WRIST;

use dhm_skin::REFERENCE_PARENTS;

/// File name of the mesh.
pub const OBJ_FILE: &str = "hand.obj";
/// File name of the skeleton.
pub const SKELETON_FILE: &str = "skeleton.txt";
/// File name of the skinning weights.
pub const SKINNING_WEIGHT_FILE: &str = "skinning_weight.txt";
/// File name of the local rest transforms.
pub const LOCAL_POSE_FILE: &str = "local_pose.txt";
/// File name of the global rest transforms.
pub const GLOBAL_POSE_FILE: &str = "global_pose.txt";
/// File name of the inverse bind matrices.
pub const GLOBAL_POSE_INV_FILE: &str = "global_pose_inv.txt";

/// Millimetres per OBJ unit (the OBJ is stored in centimetres).
const MM_PER_OBJ_UNIT: f64 = 10.0;

/// A row-major 4x4 matrix.
type Mat4 = [[f64; 4]; 4];

/// Tolerances of the consistency checks of [`HandModelFiles::validate_with`].
///
/// Matrix "errors" are the largest absolute entry of the difference; a
/// translation error is the Euclidean length of the difference in mm. Set a
/// field to `f64::INFINITY` to switch that check off (not recommended).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ValidationTolerance {
    /// Allowed `|sum_j w_vj - 1|` of each vertex's weights. Default `1e-3`.
    pub weight_sum: f64,
    /// Allowed deviation of each entry of a matrix's last row from
    /// `0 0 0 1`. Default `1e-6`.
    pub last_row: f64,
    /// Allowed `max |R^T R - I|` of each rotation block. Default `1e-4`.
    pub orthonormality: f64,
    /// Allowed `max |R - I|` of the rotation block of
    /// `global_pose_inv · global_pose`. Default `1e-4`.
    pub inverse_rotation: f64,
    /// Allowed length (mm) of the translation of
    /// `global_pose_inv · global_pose`. Default `1e-3`.
    pub inverse_translation_mm: f64,
    /// Allowed `max |R_c - R_p R_lc|` between `global_pose[c]` and
    /// `global_pose[parent] · local_pose[c]`. Default `1e-4`.
    pub chain_rotation: f64,
    /// Allowed distance (mm) between the translations of `global_pose[c]`
    /// and `global_pose[parent] · local_pose[c]`. Default `1e-2`.
    pub chain_translation_mm: f64,
}

impl Default for ValidationTolerance {
    fn default() -> Self {
        Self {
            weight_sum: 1e-3,
            last_row: 1e-6,
            orthonormality: 1e-4,
            inverse_rotation: 1e-4,
            inverse_translation_mm: 1e-3,
            chain_rotation: 1e-4,
            chain_translation_mm: 1e-2,
        }
    }
}

/// A hand model in the reference on-disk format, in memory, in millimetres, f64.
///
/// A value read by [`read_hand_model_dir`] has passed
/// [`HandModelFiles::validate_with`]; a value built in memory should be
/// validated before use.
#[derive(Debug, Clone, PartialEq)]
pub struct HandModelFiles {
    /// `[V][3]` vertex positions, mm.
    pub vertices: Vec<[f64; 3]>,
    /// `[T][2]` texture coordinates; may be empty.
    pub uvs: Vec<[f64; 2]>,
    /// `[F][3]` 0-based vertex ids of each triangle.
    pub faces: Vec<[u32; 3]>,
    /// `[F][3]` 0-based uv ids of each triangle; empty when there are no uvs.
    pub face_uvs: Vec<[u32; 3]>,
    /// `[J]` joint names as stored (with the `b_r_` prefix), ordered by joint id.
    pub joint_names: Vec<String>,
    /// `[J]` parent joint id, `None` = root.
    pub parents: Vec<Option<usize>>,
    /// `[V]` sparse rows of `(joint id, weight)`.
    pub skinning_weights: Vec<Vec<(usize, f64)>>,
    /// `[J]` rest transform of each joint in its parent's frame, mm, row-major.
    pub local_pose: Vec<[[f64; 4]; 4]>,
    /// `[J]` rest transform of each joint in model space, mm, row-major.
    pub global_pose: Vec<[[f64; 4]; 4]>,
    /// `[J]` inverse bind matrices (inverse of `global_pose`), row-major.
    pub global_pose_inv: Vec<[[f64; 4]; 4]>,
}

impl HandModelFiles {
    /// Validate all invariants with the default [`ValidationTolerance`].
    pub fn validate(&self) -> Result<(), HandModelError> {
        self.validate_with(&ValidationTolerance::default())
    }

    /// Validate all invariants:
    /// - exactly 22 joints, joint id `k` named `b_r_` + [`JOINT_NAMES`]`[k]`;
    ///   parents in range, exactly one root, acyclic, and equal to
    ///   [`REFERENCE_PARENTS`];
    /// - at least one vertex and one face; all numbers finite; face (and uv)
    ///   indices in range; no face repeats a vertex;
    /// - one weight row per vertex, joint ids in range and not repeated,
    ///   weights non-negative, each row summing to `1 ± weight_sum`;
    /// - one matrix per joint in each pose; every matrix rigid (last row
    ///   `0 0 0 1`, orthonormal rotation with determinant +1);
    ///   `global_pose_inv · global_pose ≈ I`; `global_pose[c] ≈
    ///   global_pose[parent] · local_pose[c]` for every non-root joint.
    ///
    /// The error names the file holding the offending data (the bare file
    /// name, since an in-memory model has no directory).
    pub fn validate_with(&self, tolerance: &ValidationTolerance) -> Result<(), HandModelError> {
        let ctx = Ctx {
            dir: Path::new(""),
            lines: None,
            tolerance,
        };
        self.validate_in(&ctx)
    }

    /// The joint with the largest weight of each vertex (ties go to the lowest
    /// joint id); `[V]`. A vertex without weights (impossible in a validated
    /// model) gets joint 0.
    pub fn segmentation(&self) -> Vec<usize> {
        self.skinning_weights
            .iter()
            .map(|row| {
                let mut best: Option<(usize, f64)> = None;
                for &(j, w) in row {
                    best = match best {
                        Some((bj, bw)) if !(w > bw || (w == bw && j < bj)) => Some((bj, bw)),
                        _ => Some((j, w)),
                    };
                }
                best.map_or(0, |(j, _)| j)
            })
            .collect()
    }

    /// Dense weights, row-major `[V][J]` flattened (length `V * J`, entry
    /// `v * J + j`).
    ///
    /// # Panics
    /// If a row names a joint id `>= J` (impossible in a validated model).
    pub fn dense_weights(&self) -> Vec<f64> {
        let joint_count = self.joint_names.len();
        let mut dense = vec![0.0; self.skinning_weights.len() * joint_count];
        for (v, row) in self.skinning_weights.iter().enumerate() {
            for &(j, w) in row {
                assert!(
                    j < joint_count,
                    "skinning_weights[{v}] names joint {j}, but there are {joint_count} joints"
                );
                dense[v * joint_count + j] += w;
            }
        }
        dense
    }

    /// A tiny valid model (10 vertices, 8 triangles with uvs, the reference
    /// 22-joint skeleton with non-trivial rigid rest transforms, vertices
    /// weighted to one or two joints) for tests and examples. Not a hand shape.
    pub fn tiny_example() -> Self {
        let joint_names: Vec<String> = JOINT_NAMES
            .iter()
            .map(|n| format!("{JOINT_NAME_PREFIX}{n}"))
            .collect();
        let parents = REFERENCE_PARENTS.to_vec();
        let local_pose: Vec<Mat4> = (0..JOINT_COUNT)
            .map(|j| {
                let a = j as f64;
                rigid_from_euler_xyz(
                    [0.05 * a + 0.0123, -0.031 * a + 0.2, 0.017 * a - 0.1],
                    [
                        3.0 + 1.37 * a,
                        -2.5 + 0.11 * a * a,
                        if j == ROOT_JOINT {
                            40.123456789
                        } else {
                            25.0 - a
                        },
                    ],
                )
            })
            .collect();
        let global_pose = chain_global_from_local(&parents, &local_pose);
        let global_pose_inv = global_pose.iter().map(rigid_inverse).collect();
        let vertex_count = 10;
        let vertices: Vec<[f64; 3]> = (0..vertex_count)
            .map(|v| {
                let g = &global_pose[(2 * v + 1) % JOINT_COUNT];
                let a = v as f64;
                [
                    g[0][3] + 1.234567890123 * a,
                    g[1][3] - 0.987654321 + 0.1 * a,
                    g[2][3] + 0.333333333333333 * (a + 1.0),
                ]
            })
            .collect();
        let uvs: Vec<[f64; 2]> = (0..vertex_count)
            .map(|v| [0.1 * v as f64 + 0.05, 1.0 - 0.07 * v as f64])
            .collect();
        let faces: Vec<[u32; 3]> = (0..8u32).map(|f| [f, f + 1, f + 2]).collect();
        let face_uvs = faces.iter().map(|f| [f[2], f[0], f[1]]).collect();
        let skinning_weights = (0..vertex_count)
            .map(|v| {
                let j = (2 * v + 1) % JOINT_COUNT;
                if v % 2 == 0 {
                    vec![(j, 1.0)]
                } else {
                    vec![(ROOT_JOINT, 0.25), (j, 0.75)]
                }
            })
            .collect();
        Self {
            vertices,
            uvs,
            faces,
            face_uvs,
            joint_names,
            parents,
            skinning_weights,
            local_pose,
            global_pose,
            global_pose_inv,
        }
    }

    fn validate_in(&self, ctx: &Ctx) -> Result<(), HandModelError> {
        validate_skeleton(&self.joint_names, &self.parents, ctx)?;
        validate_mesh(&self.vertices, &self.uvs, &self.faces, &self.face_uvs, ctx)?;
        self.validate_weights(ctx)?;
        self.validate_poses(ctx)
    }

    fn validate_weights(&self, ctx: &Ctx) -> Result<(), HandModelError> {
        let vertex_count = self.vertices.len();
        let joint_count = self.joint_names.len();
        if self.skinning_weights.len() != vertex_count {
            return Err(ctx.err(
                Item::Weights,
                None,
                format!(
                    "{} weight rows for {vertex_count} vertices",
                    self.skinning_weights.len()
                ),
            ));
        }
        for (v, row) in self.skinning_weights.iter().enumerate() {
            let item = Item::WeightRow(v);
            if row.is_empty() {
                return Err(ctx.err(item, None, format!("vertex {v} has no skinning weights")));
            }
            let mut sum = 0.0;
            for (k, &(j, w)) in row.iter().enumerate() {
                if j >= joint_count {
                    return Err(ctx.err(
                        item,
                        None,
                        format!(
                            "vertex {v} names joint id {j}, but there are {joint_count} joints"
                        ),
                    ));
                }
                let name = &self.joint_names[j];
                if row[..k].iter().any(|&(other, _)| other == j) {
                    return Err(ctx.err(
                        item,
                        None,
                        format!("vertex {v} lists joint {name} twice"),
                    ));
                }
                if !w.is_finite() {
                    return Err(ctx.err(
                        item,
                        None,
                        format!("weight for {name} is {}", describe_non_finite(w)),
                    ));
                }
                if w < 0.0 {
                    return Err(ctx.err(
                        item,
                        None,
                        format!("weight for {name} is negative ({w})"),
                    ));
                }
                sum += w;
            }
            let tol = ctx.tolerance.weight_sum;
            if !within((sum - 1.0).abs(), tol) {
                return Err(ctx.err(
                    item,
                    None,
                    format!(
                        "weights of vertex {v} sum to {sum}, expected 1 ± {tol} (weights are never renormalised)"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn validate_poses(&self, ctx: &Ctx) -> Result<(), HandModelError> {
        let joint_count = self.joint_names.len();
        let tol = ctx.tolerance;
        let poses = [
            (PoseFile::Local, &self.local_pose),
            (PoseFile::Global, &self.global_pose),
            (PoseFile::GlobalInv, &self.global_pose_inv),
        ];
        for (file, pose) in poses {
            if pose.len() != joint_count {
                return Err(ctx.err(
                    Item::PoseFile(file),
                    None,
                    format!("{} matrices for {joint_count} joints", pose.len()),
                ));
            }
            for (j, m) in pose.iter().enumerate() {
                check_rigid(m, &self.joint_names[j], tol)
                    .map_err(|msg| ctx.err(Item::Pose(file, j), None, msg))?;
            }
        }
        // Parents first, so a wrong global pose is blamed on its own line
        // rather than on its children's.
        for c in parents_first_order(&self.parents) {
            let Some(p) = self.parents[c] else { continue };
            let predicted = mat_mul(&self.global_pose[p], &self.local_pose[c]);
            let (rot_err, trans_err) = rigid_difference(&self.global_pose[c], &predicted);
            if !(within(rot_err, tol.chain_rotation) && within(trans_err, tol.chain_translation_mm))
            {
                let local_line = ctx
                    .line_of(Item::Pose(PoseFile::Local, c))
                    .map_or(String::new(), |l| format!(" ({LOCAL_POSE_FILE}:{l})"));
                return Err(ctx.err(
                    Item::Pose(PoseFile::Global, c),
                    None,
                    format!(
                        "global pose of {c_name} is inconsistent with global_pose[{p_name}] · local_pose[{c_name}]{local_line}: \
                         rotation differs by {rot_err:e} (tolerance {}), translation by {trans_err:e} mm (tolerance {} mm)",
                        tol.chain_rotation,
                        tol.chain_translation_mm,
                        c_name = self.joint_names[c],
                        p_name = self.joint_names[p],
                    ),
                ));
            }
        }
        for j in 0..joint_count {
            let product = mat_mul(&self.global_pose_inv[j], &self.global_pose[j]);
            let (rot_err, trans_err) = rigid_difference(&product, &IDENTITY);
            if !(within(rot_err, tol.inverse_rotation)
                && within(trans_err, tol.inverse_translation_mm))
            {
                return Err(ctx.err(
                    Item::Pose(PoseFile::GlobalInv, j),
                    None,
                    format!(
                        "global_pose_inv of {} is not the inverse of its global_pose: the product's rotation differs \
                         from I by {rot_err:e} (tolerance {}), its translation is {trans_err:e} mm (tolerance {} mm)",
                        self.joint_names[j], tol.inverse_rotation, tol.inverse_translation_mm
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Read a hand-model directory with the default [`ValidationTolerance`].
pub fn read_hand_model_dir(dir: &Path) -> Result<HandModelFiles, HandModelError> {
    read_hand_model_dir_with(dir, &ValidationTolerance::default())
}

/// Read a hand-model directory: parse all six files, then validate once
/// with `tolerance`. Errors name the file and, where there is one, the line.
pub fn read_hand_model_dir_with(
    dir: &Path,
    tolerance: &ValidationTolerance,
) -> Result<HandModelFiles, HandModelError> {
    let mut lines = SourceLines::default();

    // The skeleton first: the other files refer to joints by name, and a
    // broken skeleton should be reported as such, not as unknown names.
    let skeleton_path = dir.join(SKELETON_FILE);
    let skeleton = parse_skeleton(&skeleton_path, &read_bytes(&skeleton_path)?)?;
    lines.joints = skeleton.lines;
    validate_skeleton(
        &skeleton.names,
        &skeleton.parents,
        &Ctx {
            dir,
            lines: Some(&lines),
            tolerance,
        },
    )?;
    let joint_ids: HashMap<&str, usize> = skeleton
        .names
        .iter()
        .enumerate()
        .map(|(j, n)| (n.as_str(), j))
        .collect();

    let obj_path = dir.join(OBJ_FILE);
    let obj = parse_obj(&obj_path, &read_bytes(&obj_path)?)?;
    lines.vertices = obj.vertex_lines;
    lines.uvs = obj.uv_lines;
    lines.faces = obj.face_lines;
    // Before the weights, which are checked against the vertex count.
    validate_mesh(
        &obj.vertices,
        &obj.uvs,
        &obj.faces,
        &obj.face_uvs,
        &Ctx {
            dir,
            lines: Some(&lines),
            tolerance,
        },
    )?;

    let weight_path = dir.join(SKINNING_WEIGHT_FILE);
    let weights = parse_skinning_weights(
        &weight_path,
        &read_bytes(&weight_path)?,
        obj.vertices.len(),
        &joint_ids,
    )?;
    lines.weight_rows = weights.lines;

    let mut read_pose = |file: PoseFile| -> Result<Vec<Mat4>, HandModelError> {
        let path = dir.join(file.file_name());
        let pose = parse_pose(&path, &read_bytes(&path)?, &skeleton.names, &joint_ids)?;
        lines.poses[file as usize] = pose.lines;
        Ok(pose.matrices)
    };
    let local_pose = read_pose(PoseFile::Local)?;
    let global_pose = read_pose(PoseFile::Global)?;
    let global_pose_inv = read_pose(PoseFile::GlobalInv)?;

    let model = HandModelFiles {
        vertices: obj.vertices,
        uvs: obj.uvs,
        faces: obj.faces,
        face_uvs: obj.face_uvs,
        joint_names: skeleton.names,
        parents: skeleton.parents,
        skinning_weights: weights.rows,
        local_pose,
        global_pose,
        global_pose_inv,
    };
    model.validate_in(&Ctx {
        dir,
        lines: Some(&lines),
        tolerance,
    })?;
    Ok(model)
}

/// Write a hand model (validated first with the default
/// [`ValidationTolerance`]) into `dir`, creating it if needed.
pub fn write_hand_model_dir(dir: &Path, model: &HandModelFiles) -> Result<(), HandModelError> {
    write_hand_model_dir_with(dir, model, &ValidationTolerance::default())
}

/// Write a hand model, validated first with `tolerance`, into `dir`
/// (created if needed). Each file is written to a temporary file in `dir`
/// and renamed over the destination.
pub fn write_hand_model_dir_with(
    dir: &Path,
    model: &HandModelFiles,
    tolerance: &ValidationTolerance,
) -> Result<(), HandModelError> {
    model.validate_with(tolerance)?;
    std::fs::create_dir_all(dir).map_err(|e| HandModelError::io(dir, e))?;
    write_atomic(dir, OBJ_FILE, &format_obj(model))?;
    write_atomic(dir, SKELETON_FILE, &format_skeleton(model))?;
    write_atomic(dir, SKINNING_WEIGHT_FILE, &format_skinning_weights(model))?;
    write_atomic(
        dir,
        LOCAL_POSE_FILE,
        &format_pose(
            model,
            &model.local_pose,
            "local rest transform in the parent's frame",
        ),
    )?;
    write_atomic(
        dir,
        GLOBAL_POSE_FILE,
        &format_pose(
            model,
            &model.global_pose,
            "global rest transform (model space)",
        ),
    )?;
    write_atomic(
        dir,
        GLOBAL_POSE_INV_FILE,
        &format_pose(
            model,
            &model.global_pose_inv,
            "inverse of the global rest transform",
        ),
    )?;
    #[cfg(unix)]
    {
        // Best effort: make the renames durable. Not all file systems allow
        // syncing a directory, so a failure here is not an error.
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

/// Write `contents` to `dir/name` atomically (see [`crate::atomic::write_atomic`]).
fn write_atomic(dir: &Path, name: &str, contents: &str) -> Result<(), HandModelError> {
    let target = dir.join(name);
    crate::atomic::write_atomic(&target, contents.as_bytes())
        .map_err(|e| HandModelError::io(&target, e))
}

#[cfg(test)]
mod tests;
