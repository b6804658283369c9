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

/// Parent of each joint of the reference skeleton (`None` = root): each
/// finger `tip -> 3 -> 2 -> 1 -> wrist`, the thumb
/// `thumb_null -> thumb3 -> thumb2 -> thumb1 -> thumb0 -> wrist`.
pub use dhm_skin::skeleton::REFERENCE_PARENTS;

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

// ---------------------------------------------------------------------------
// Error context

/// Which of the three pose files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PoseFile {
    Local = 0,
    Global = 1,
    GlobalInv = 2,
}

impl PoseFile {
    fn file_name(self) -> &'static str {
        match self {
            Self::Local => LOCAL_POSE_FILE,
            Self::Global => GLOBAL_POSE_FILE,
            Self::GlobalInv => GLOBAL_POSE_INV_FILE,
        }
    }
}

/// The piece of data an error is about; it picks the file and the line.
#[derive(Debug, Clone, Copy)]
enum Item {
    Obj,
    Vertex(usize),
    Uv(usize),
    Face(usize),
    Skeleton,
    Joint(usize),
    Weights,
    WeightRow(usize),
    PoseFile(PoseFile),
    Pose(PoseFile, usize),
}

impl Item {
    fn file_name(self) -> &'static str {
        match self {
            Self::Obj | Self::Vertex(_) | Self::Uv(_) | Self::Face(_) => OBJ_FILE,
            Self::Skeleton | Self::Joint(_) => SKELETON_FILE,
            Self::Weights | Self::WeightRow(_) => SKINNING_WEIGHT_FILE,
            Self::PoseFile(f) | Self::Pose(f, _) => f.file_name(),
        }
    }
}

/// 1-based source line of each item of a model read from disk (0 = unknown).
#[derive(Debug, Default)]
struct SourceLines {
    vertices: Vec<usize>,
    uvs: Vec<usize>,
    faces: Vec<usize>,
    joints: Vec<usize>,
    weight_rows: Vec<usize>,
    poses: [Vec<usize>; 3],
}

impl SourceLines {
    fn of(&self, item: Item) -> Option<usize> {
        let (table, i) = match item {
            Item::Vertex(i) => (&self.vertices, i),
            Item::Uv(i) => (&self.uvs, i),
            Item::Face(i) => (&self.faces, i),
            Item::Joint(i) => (&self.joints, i),
            Item::WeightRow(i) => (&self.weight_rows, i),
            Item::Pose(f, i) => (&self.poses[f as usize], i),
            Item::Obj | Item::Skeleton | Item::Weights | Item::PoseFile(_) => return None,
        };
        table.get(i).copied().filter(|&l| l > 0)
    }
}

/// Where validation errors point: the directory (empty for an in-memory
/// model), the source lines if read from disk, and the tolerances.
struct Ctx<'a> {
    dir: &'a Path,
    lines: Option<&'a SourceLines>,
    tolerance: &'a ValidationTolerance,
}

impl Ctx<'_> {
    fn line_of(&self, item: Item) -> Option<usize> {
        self.lines.and_then(|l| l.of(item))
    }

    /// A validation error about `item`; `line` overrides the looked-up line.
    fn err(&self, item: Item, line: Option<usize>, message: impl Into<String>) -> HandModelError {
        let path = self.dir.join(item.file_name());
        HandModelError::invalid(&path, line.or_else(|| self.line_of(item)), message)
    }
}

// ---------------------------------------------------------------------------
// Skeleton validation (shared by read and validate)

fn reference_name(j: usize) -> String {
    format!("{JOINT_NAME_PREFIX}{}", JOINT_NAMES[j])
}

fn validate_skeleton(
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
fn validate_mesh(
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

// Matrix and hierarchy helpers: the kinematics crate's f64 reference ones.
use dhm_skin::reference::IDENTITY4 as IDENTITY;
use dhm_skin::reference::{mul4 as mat_mul, topological_order as parents_first_order};
use dhm_skin::synthetic::rigid_inverse;

/// `[Rz(z) Ry(y) Rx(x) | t]`.
fn rigid_from_euler_xyz(euler: [f64; 3], t: [f64; 3]) -> Mat4 {
    dhm_skin::reference::rigid4(&dhm_skin::reference::rotation_from_euler_f64(euler), t)
}

/// `global[c] = global[parent] · local[c]`, the root's global = its local.
fn chain_global_from_local(parents: &[Option<usize>], local: &[Mat4]) -> Vec<Mat4> {
    let mut global = local.to_vec();
    for c in parents_first_order(parents) {
        if let Some(p) = parents[c] {
            global[c] = mat_mul(&global[p], &local[c]);
        }
    }
    global
}

/// (max |rotation entry difference|, |translation difference|).
fn rigid_difference(a: &Mat4, b: &Mat4) -> (f64, f64) {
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
fn within(err: f64, tol: f64) -> bool {
    err <= tol
}

fn describe_non_finite(x: f64) -> &'static str {
    if x.is_nan() { "NaN" } else { "infinite" }
}

/// Finite entries, last row `0 0 0 1`, orthonormal rotation, det +1.
fn check_rigid(m: &Mat4, joint: &str, tol: &ValidationTolerance) -> Result<(), String> {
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

// ---------------------------------------------------------------------------
// Parsing

fn read_bytes(path: &Path) -> Result<Vec<u8>, HandModelError> {
    std::fs::read(path).map_err(|e| HandModelError::io(path, e))
}

/// Calls `f(line_number, tokens)` for every non-blank, non-comment line.
fn for_each_data_line(
    path: &Path,
    bytes: &[u8],
    mut f: impl FnMut(usize, &[&str]) -> Result<(), HandModelError>,
) -> Result<(), HandModelError> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let mut tokens: Vec<&str> = Vec::new();
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line_no = i + 1;
        let text = std::str::from_utf8(raw)
            .map_err(|_| HandModelError::parse(path, line_no, "line is not valid UTF-8"))?;
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        tokens.clear();
        tokens.extend(text.split_ascii_whitespace());
        f(line_no, &tokens)?;
    }
    Ok(())
}

/// A finite float, or an error naming `what` (e.g. "weight for b_r_index1").
fn parse_finite(
    path: &Path,
    line: usize,
    token: &str,
    what: &dyn Fn() -> String,
) -> Result<f64, HandModelError> {
    match token.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        Ok(x) => Err(HandModelError::parse(
            path,
            line,
            format!("{} is {}", what(), describe_non_finite(x)),
        )),
        Err(_) => Err(HandModelError::parse(
            path,
            line,
            format!("{}: `{}` is not a number", what(), clip(token)),
        )),
    }
}

/// A token shortened for messages (garbage can be long).
fn clip(token: &str) -> String {
    const MAX: usize = 40;
    if token.chars().count() <= MAX {
        token.to_string()
    } else {
        format!("{}...", token.chars().take(MAX).collect::<String>())
    }
}

struct ObjData {
    vertices: Vec<[f64; 3]>,
    uvs: Vec<[f64; 2]>,
    faces: Vec<[u32; 3]>,
    face_uvs: Vec<[u32; 3]>,
    vertex_lines: Vec<usize>,
    uv_lines: Vec<usize>,
    face_lines: Vec<usize>,
}

/// OBJ statements that carry nothing this model needs.
const IGNORED_OBJ_STATEMENTS: [&str; 17] = [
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
fn resolve_obj_index(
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

fn parse_obj(path: &Path, bytes: &[u8]) -> Result<ObjData, HandModelError> {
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

struct SkeletonData {
    names: Vec<String>,
    parents: Vec<Option<usize>>,
    lines: Vec<usize>,
}

fn parse_skeleton(path: &Path, bytes: &[u8]) -> Result<SkeletonData, HandModelError> {
    struct Entry {
        name: String,
        id: usize,
        parent: Option<usize>,
        line: usize,
    }
    let mut entries: Vec<Entry> = Vec::new();
    let mut line_of_name: HashMap<String, usize> = HashMap::new();
    let mut line_of_id: HashMap<usize, usize> = HashMap::new();
    for_each_data_line(path, bytes, |line, tokens| {
        let [name, id, parent] = tokens else {
            return Err(HandModelError::parse(
                path,
                line,
                format!(
                    "expected `joint_name joint_id parent_id`, found {} fields",
                    tokens.len()
                ),
            ));
        };
        let id: usize = id.parse().map_err(|_| {
            HandModelError::parse(
                path,
                line,
                format!(
                    "joint id `{}` of {} is not a non-negative integer",
                    clip(id),
                    clip(name)
                ),
            )
        })?;
        let parent_value: i64 = parent.parse().map_err(|_| {
            HandModelError::parse(
                path,
                line,
                format!(
                    "parent id `{}` of {} is not an integer",
                    clip(parent),
                    clip(name)
                ),
            )
        })?;
        let parent = match parent_value {
            -1 => None,
            p if p >= 0 => Some(p as usize),
            p => {
                return Err(HandModelError::parse(
                    path,
                    line,
                    format!("parent id {p} of {name}: use -1 for the root"),
                ));
            }
        };
        if let Some(first) = line_of_name.get(*name) {
            return Err(HandModelError::parse(
                path,
                line,
                format!("duplicate joint {name} (first defined at line {first})"),
            ));
        }
        if let Some(first) = line_of_id.get(&id) {
            return Err(HandModelError::parse(
                path,
                line,
                format!("duplicate joint id {id} for {name} (first used at line {first})"),
            ));
        }
        line_of_name.insert(name.to_string(), line);
        line_of_id.insert(id, line);
        entries.push(Entry {
            name: name.to_string(),
            id,
            parent,
            line,
        });
        Ok(())
    })?;
    if entries.len() != JOINT_COUNT {
        let missing: Vec<String> = (0..JOINT_COUNT)
            .map(reference_name)
            .filter(|n| !line_of_name.contains_key(n))
            .collect();
        let mut message = format!("expected {JOINT_COUNT} joints, found {}", entries.len());
        if !missing.is_empty() {
            message.push_str(&format!("; missing {}", missing.join(", ")));
        }
        return Err(HandModelError::invalid(path, None, message));
    }
    if let Some(e) = entries.iter().find(|e| e.id >= JOINT_COUNT) {
        return Err(HandModelError::parse(
            path,
            e.line,
            format!(
                "joint id {} of {} is out of range 0..={}",
                e.id,
                e.name,
                JOINT_COUNT - 1
            ),
        ));
    }
    // 22 distinct ids in 0..22: a permutation.
    entries.sort_by_key(|e| e.id);
    Ok(SkeletonData {
        names: entries.iter().map(|e| e.name.clone()).collect(),
        parents: entries.iter().map(|e| e.parent).collect(),
        lines: entries.iter().map(|e| e.line).collect(),
    })
}

struct WeightData {
    rows: Vec<Vec<(usize, f64)>>,
    lines: Vec<usize>,
}

fn parse_skinning_weights(
    path: &Path,
    bytes: &[u8],
    vertex_count: usize,
    joint_ids: &HashMap<&str, usize>,
) -> Result<WeightData, HandModelError> {
    let mut rows = vec![Vec::new(); vertex_count];
    let mut lines = vec![0usize; vertex_count];
    for_each_data_line(path, bytes, |line, tokens| {
        let v: usize = tokens[0].parse().map_err(|_| {
            HandModelError::parse(
                path,
                line,
                format!(
                    "vertex id `{}` is not a non-negative integer",
                    clip(tokens[0])
                ),
            )
        })?;
        if v >= vertex_count {
            return Err(HandModelError::parse(
                path,
                line,
                format!("vertex id {v} is out of range: {OBJ_FILE} has {vertex_count} vertices"),
            ));
        }
        if lines[v] != 0 {
            return Err(HandModelError::parse(
                path,
                line,
                format!(
                    "second weight row for vertex {v} (first at line {})",
                    lines[v]
                ),
            ));
        }
        let pairs = &tokens[1..];
        if pairs.len() % 2 != 0 {
            return Err(HandModelError::parse(
                path,
                line,
                format!(
                    "joint {} has no weight (expected `vertex_id name w name w ...`)",
                    clip(pairs[pairs.len() - 1])
                ),
            ));
        }
        let mut row = Vec::with_capacity(pairs.len() / 2);
        for pair in pairs.chunks_exact(2) {
            let name = pair[0];
            let Some(&j) = joint_ids.get(name) else {
                return Err(HandModelError::parse(
                    path,
                    line,
                    format!("unknown joint {:?} (not in {SKELETON_FILE})", clip(name)),
                ));
            };
            if row.iter().any(|&(other, _)| other == j) {
                return Err(HandModelError::parse(
                    path,
                    line,
                    format!("joint {name} appears twice in the row of vertex {v}"),
                ));
            }
            let w = parse_finite(path, line, pair[1], &|| format!("weight for {name}"))?;
            row.push((j, w));
        }
        rows[v] = row;
        lines[v] = line;
        Ok(())
    })?;
    let missing: Vec<usize> = (0..vertex_count).filter(|&v| lines[v] == 0).collect();
    if let Some(&first) = missing.first() {
        return Err(HandModelError::invalid(
            path,
            None,
            format!(
                "no weight row for {} of the {vertex_count} vertices of hand.obj (first: vertex {first})",
                missing.len()
            ),
        ));
    }
    Ok(WeightData { rows, lines })
}

struct PoseData {
    matrices: Vec<Mat4>,
    lines: Vec<usize>,
}

fn parse_pose(
    path: &Path,
    bytes: &[u8],
    joint_names: &[String],
    joint_ids: &HashMap<&str, usize>,
) -> Result<PoseData, HandModelError> {
    let mut matrices = vec![IDENTITY; joint_names.len()];
    let mut lines = vec![0usize; joint_names.len()];
    for_each_data_line(path, bytes, |line, tokens| {
        let name = tokens[0];
        if tokens.len() != 17 {
            return Err(HandModelError::parse(
                path,
                line,
                format!(
                    "expected a joint name and 16 matrix entries, found {} entries after {}",
                    tokens.len() - 1,
                    clip(name)
                ),
            ));
        }
        let Some(&j) = joint_ids.get(name) else {
            return Err(HandModelError::parse(
                path,
                line,
                format!("unknown joint {:?} (not in {SKELETON_FILE})", clip(name)),
            ));
        };
        if lines[j] != 0 {
            return Err(HandModelError::parse(
                path,
                line,
                format!("duplicate joint {name} (first at line {})", lines[j]),
            ));
        }
        for (k, token) in tokens[1..].iter().enumerate() {
            let (r, c) = (k / 4, k % 4);
            matrices[j][r][c] = parse_finite(path, line, token, &|| {
                format!("entry (row {r}, col {c}) of {name}")
            })?;
        }
        lines[j] = line;
        Ok(())
    })?;
    let missing: Vec<&str> = (0..joint_names.len())
        .filter(|&j| lines[j] == 0)
        .map(|j| joint_names[j].as_str())
        .collect();
    if !missing.is_empty() {
        return Err(HandModelError::invalid(
            path,
            None,
            format!("no matrix for joints {}", missing.join(", ")),
        ));
    }
    Ok(PoseData { matrices, lines })
}

// ---------------------------------------------------------------------------
// Writing

/// Shortest decimal that parses back to `x` exactly; exponent form for very
/// small or large magnitudes.
fn format_f64(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && !(1e-5..1e15).contains(&a) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// The OBJ (cm) text of a millimetre coordinate that the reader's
/// `parse * 10` maps back to `mm`, exactly when possible.
fn format_obj_coordinate(mm: f64) -> String {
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

fn format_obj(model: &HandModelFiles) -> String {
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

fn format_skeleton(model: &HandModelFiles) -> String {
    let mut s = String::from("# joint_name joint_id parent_id (-1 = root)\n");
    for (j, name) in model.joint_names.iter().enumerate() {
        let parent = model.parents[j].map_or(-1, |p| p as i64);
        s.push_str(&format!("{name} {j} {parent}\n"));
    }
    s
}

fn format_skinning_weights(model: &HandModelFiles) -> String {
    let mut s = String::from("# vertex_id joint_name weight joint_name weight ...\n");
    for (v, row) in model.skinning_weights.iter().enumerate() {
        s.push_str(&v.to_string());
        s.push(' ');
        for &(j, w) in row {
            s.push_str(&format!("{} {} ", model.joint_names[j], format_f64(w)));
        }
        s.push('\n');
    }
    s
}

fn format_pose(model: &HandModelFiles, pose: &[Mat4], what: &str) -> String {
    let mut s = format!("# joint_name + 16 entries of the row-major 4x4 {what}, mm\n");
    for (j, m) in pose.iter().enumerate() {
        s.push_str(&model.joint_names[j]);
        s.push(' ');
        for x in m.iter().flatten() {
            s.push_str(&format_f64(*x));
            s.push(' ');
        }
        s.push('\n');
    }
    s
}

/// Write `contents` to `dir/name` atomically (see [`crate::atomic::write_atomic`]).
fn write_atomic(dir: &Path, name: &str, contents: &str) -> Result<(), HandModelError> {
    let target = dir.join(name);
    crate::atomic::write_atomic(&target, contents.as_bytes())
        .map_err(|e| HandModelError::io(&target, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> std::path::PathBuf {
        std::path::PathBuf::from("m/file.txt")
    }

    #[test]
    fn reference_tables_agree() {
        assert_eq!(JOINT_NAMES[ROOT_JOINT], "wrist");
        assert_eq!(REFERENCE_PARENTS.iter().filter(|p| p.is_none()).count(), 1);
        // Every finger chain ends at the wrist in 4 (5 for the thumb) steps.
        for (tip, steps) in [(0, 5), (5, 4), (9, 4), (13, 4), (17, 4)] {
            let mut j = tip;
            for _ in 0..steps {
                j = REFERENCE_PARENTS[j].unwrap();
            }
            assert_eq!(j, ROOT_JOINT, "chain from {}", JOINT_NAMES[tip]);
        }
    }

    #[test]
    fn tiny_example_is_valid() {
        let m = HandModelFiles::tiny_example();
        m.validate().unwrap();
        assert_eq!(m.joint_names[0], "b_r_thumb_null");
        assert_eq!(m.joint_names[21], "b_r_wrist");
    }

    #[test]
    fn golden_obj_all_face_forms_and_cm_to_mm() {
        let text = "# comment\r\nmtllib hand.mtl\no hand\ng g0\ns 1\nusemtl skin\n\
                    v 1 2 3\nv -0.5 0.25 1e-1\nv 0 0 0 0.5 0.5 0.5\nv 1.5 2.5 3.5\n\
                    vt 0.5 0.25\nvt 1 0 0\nvn 0 0 1\n\
                    f 1/1 2/2 3/1\nf 1/2/1 3/1/1 4/2/1\nf -4/-2 -3/-1 -1/1\n";
        let obj = parse_obj(&p(), text.as_bytes()).unwrap();
        // cm -> mm: x10, compared to 1e-12 mm (one rounding of the product).
        let expected = [
            [10.0, 20.0, 30.0],
            [-5.0, 2.5, 1.0],
            [0.0, 0.0, 0.0],
            [15.0, 25.0, 35.0],
        ];
        assert_eq!(obj.vertices.len(), 4);
        for (a, b) in obj.vertices.iter().zip(&expected) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-12, "{a:?} vs {b:?}");
            }
        }
        assert_eq!(obj.uvs, vec![[0.5, 0.25], [1.0, 0.0]]);
        assert_eq!(obj.faces, vec![[0, 1, 2], [0, 2, 3], [0, 1, 3]]);
        assert_eq!(obj.face_uvs, vec![[0, 1, 0], [1, 0, 1], [0, 1, 0]]);
        assert_eq!(obj.face_lines, vec![14, 15, 16]);
        assert_eq!(obj.vertex_lines, vec![7, 8, 9, 10]);

        let plain = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 3//1 2//1 1//1\n";
        let obj = parse_obj(&p(), plain.as_bytes()).unwrap();
        assert_eq!(obj.faces, vec![[0, 1, 2], [2, 1, 0]]);
        assert!(obj.face_uvs.is_empty());
    }

    fn parse_err(text: &str) -> HandModelError {
        match parse_obj(&p(), text.as_bytes()) {
            Ok(_) => panic!("expected an error for {text:?}"),
            Err(e) => e,
        }
    }

    #[test]
    fn obj_errors_name_the_line() {
        let cases: [(&str, usize, &str); 10] = [
            ("v 0 0 0\nv 1 0\n", 2, "3 coordinates"),
            ("v 0 0 nan\n", 1, "vertex 0 coordinate z is NaN"),
            (
                "v 0 0 0\nv 0 x 0\n",
                2,
                "vertex 1 coordinate y: `x` is not a number",
            ),
            (
                "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3 4\n",
                5,
                "only triangles",
            ),
            ("v 0 0 0\nf 1 2\n", 2, "needs 3"),
            ("v 0 0 0\nf 0 1 1\n", 2, "1-based"),
            (
                "v 0 0 0\nvt 0 0\nf 1/1 1/1 1/1\nf 1 1 1\n",
                4,
                "has no texture indices",
            ),
            ("v 0 0 0\nf 1/ 1 1\n", 2, "not one of"),
            ("v 0 0 0\nf -2 1 1\n", 2, "relative vertex index -2"),
            (
                "v 0 0 0\ncurv 0 1 2\n",
                2,
                "unsupported OBJ statement `curv`",
            ),
        ];
        for (text, line, needle) in cases {
            let e = parse_err(text);
            assert_eq!(e.line(), Some(line), "{e}");
            assert!(
                e.to_string().contains(needle),
                "{e} should contain {needle:?}"
            );
            assert!(matches!(e, HandModelError::Parse { .. }), "{e}");
        }
        let e = parse_err("v 0 0 0\n\u{0}\u{0}");
        assert!(e.to_string().contains("unsupported"), "{e}");
        let e = match parse_obj(&p(), b"v 0 0 0\nv \xff 0 0\n") {
            Err(e) => e,
            Ok(_) => panic!("invalid UTF-8 accepted"),
        };
        assert_eq!(e.line(), Some(2));
        assert!(e.to_string().contains("UTF-8"));
    }

    #[test]
    fn golden_skeleton_weights_pose() {
        // Skeleton lines in scrambled id order are sorted by id.
        let mut text = String::from("# name id parent\n");
        for j in (0..JOINT_COUNT).rev() {
            let parent = REFERENCE_PARENTS[j].map_or(-1, |p| p as i64);
            text.push_str(&format!("{} {j} {parent}\n", reference_name(j)));
        }
        let s = parse_skeleton(&p(), text.as_bytes()).unwrap();
        assert_eq!(s.names[3], "b_r_thumb1");
        assert_eq!(s.parents, REFERENCE_PARENTS.to_vec());
        assert_eq!(s.lines[21], 2);
        assert_eq!(s.lines[0], 23);

        let ids: HashMap<&str, usize> = s
            .names
            .iter()
            .enumerate()
            .map(|(j, n)| (n.as_str(), j))
            .collect();
        let w = "# vertex weights\n1 b_r_wrist 0.25 b_r_index1 0.75 \n0 b_r_thumb0 1 \n";
        let w = parse_skinning_weights(&p(), w.as_bytes(), 2, &ids).unwrap();
        assert_eq!(w.rows, vec![vec![(4, 1.0)], vec![(21, 0.25), (8, 0.75)]]);
        assert_eq!(w.lines, vec![3, 2]);

        let mut pose = String::new();
        for j in 0..JOINT_COUNT {
            pose.push_str(&reference_name(j));
            for k in 0..16 {
                pose.push_str(&format!(" {}", j * 100 + k));
            }
            pose.push_str(" \n");
        }
        let pose = parse_pose(&p(), pose.as_bytes(), &s.names, &ids).unwrap();
        assert_eq!(pose.matrices[2][1][3], 207.0);
        assert_eq!(pose.matrices[21][3][0], 2112.0);
        assert_eq!(pose.lines[5], 6);
    }

    #[test]
    fn segmentation_ties_go_to_lowest_joint() {
        let mut m = HandModelFiles::tiny_example();
        m.skinning_weights[0] = vec![(7, 0.5), (3, 0.5)];
        m.skinning_weights[1] = vec![(21, 0.25), (9, 0.75)];
        let seg = m.segmentation();
        assert_eq!(seg[0], 3);
        assert_eq!(seg[1], 9);
        let dense = m.dense_weights();
        assert_eq!(dense.len(), m.vertices.len() * JOINT_COUNT);
        assert_eq!(dense[3], 0.5);
        assert_eq!(dense[7], 0.5);
        assert_eq!(dense[JOINT_COUNT + 9], 0.75);
        assert_eq!(dense[JOINT_COUNT + 21], 0.25);
        // Each row of the example sums to 1 exactly (binary fractions).
        for v in 0..m.vertices.len() {
            let s: f64 = dense[v * JOINT_COUNT..(v + 1) * JOINT_COUNT].iter().sum();
            assert_eq!(s, 1.0);
        }
    }

    #[test]
    fn in_memory_validation_names_bare_files() {
        let mut m = HandModelFiles::tiny_example();
        m.skinning_weights[4] = vec![(2, 0.9)];
        let e = m.validate().unwrap_err();
        assert_eq!(e.path(), Path::new(SKINNING_WEIGHT_FILE));
        assert_eq!(e.line(), None);
        assert!(e.to_string().contains("sum to 0.9"), "{e}");

        let mut m = HandModelFiles::tiny_example();
        m.global_pose_inv[3][0][3] += 0.1;
        let e = m.validate().unwrap_err();
        assert_eq!(e.path(), Path::new(GLOBAL_POSE_INV_FILE));
        assert!(e.to_string().contains("b_r_thumb1"), "{e}");
        // A loose tolerance accepts it; the check is not silently skipped.
        let loose = ValidationTolerance {
            inverse_translation_mm: 0.2,
            ..Default::default()
        };
        m.validate_with(&loose).unwrap();

        let mut m = HandModelFiles::tiny_example();
        m.faces[2] = [1, 4, 1];
        let e = m.validate().unwrap_err();
        assert!(e.to_string().contains("degenerate"), "{e}");

        let mut m = HandModelFiles::tiny_example();
        m.joint_names.swap(1, 2);
        let e = m.validate().unwrap_err();
        assert!(
            e.to_string()
                .contains("joint id 1 is b_r_thumb2, expected b_r_thumb3"),
            "{e}"
        );

        let mut m = HandModelFiles::tiny_example();
        m.parents[8] = Some(12);
        let e = m.validate().unwrap_err();
        assert!(
            e.to_string().contains(
                "parent of b_r_index1 is b_r_middle1, the reference skeleton has b_r_wrist"
            ),
            "{e}"
        );

        // A reflection has an orthonormal matrix but det -1.
        let mut m = HandModelFiles::tiny_example();
        for c in 0..3 {
            m.local_pose[0][c][0] = -m.local_pose[0][c][0];
        }
        let e = m.validate().unwrap_err();
        assert!(e.to_string().contains("determinant"), "{e}");
        assert_eq!(e.path(), Path::new(LOCAL_POSE_FILE));
    }

    #[test]
    fn obj_coordinates_round_trip_through_centimetres() {
        // The writer picks a decimal that the reader maps back exactly
        // where one exists; else within one rounding (|x| * 2^-52).
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut exact = 0;
        let n = 2000;
        for _ in 0..n {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let mm = (state >> 11) as f64 / (1u64 << 53) as f64 * 400.0 - 200.0;
            let text = format_obj_coordinate(mm);
            let back = text.parse::<f64>().unwrap() * MM_PER_OBJ_UNIT;
            assert!(
                (back - mm).abs() <= mm.abs() * 2.3e-16,
                "{mm} -> {text} -> {back}"
            );
            if back == mm {
                exact += 1;
            }
        }
        assert!(exact * 10 >= n * 9, "only {exact} of {n} exact");
        assert_eq!(format_f64(6.123e-17).parse::<f64>().unwrap(), 6.123e-17);
        assert_eq!(format_f64(-0.0), "-0");
    }
}
