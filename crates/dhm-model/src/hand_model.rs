//! A validated hand model ready for kinematics: the reference files turned
//! into a [`dhm_skin::RigData`], plus topology and segmentation.

use std::path::{Path, PathBuf};

use burn::tensor::{DType, Device};
use dhm_skin::{Rig, RigData};

use crate::atomic::write_atomic;
use crate::bundled::BundledHandModel;
use crate::error::HandModelError;
use crate::files::{HandModelFiles, ValidationTolerance, read_hand_model_dir_with};
use crate::personalised::{read_bind_offset, tolerance_for_offset};

/// A template hand: mesh, 22-joint skeleton, skinning weights.
#[derive(Debug, Clone)]
pub struct HandModel {
    files: HandModelFiles,
    rig: RigData,
    segmentation: Vec<usize>,
    source: Option<PathBuf>,
}

/// Directory of the bundled high-resolution template (the source
/// checkout's, else the embedded copy: [`BundledHandModel::dir`]).
pub fn bundled_hand_model_dir() -> PathBuf {
    BundledHandModel::HandModel.dir()
}

/// Directory of the bundled low-resolution template (see
/// [`bundled_hand_model_dir`]).
pub fn bundled_low_res_hand_model_dir() -> PathBuf {
    BundledHandModel::HandModelLow.dir()
}

impl HandModel {
    /// Loads and validates a directory in the reference format (a
    /// personalised model's declared bind offset,
    /// [`crate::personalised::BIND_OFFSET_FILE`], widens the inverse-bind
    /// check to it).
    pub fn load(dir: &Path) -> Result<Self, HandModelError> {
        let tolerance = tolerance_for_offset(read_bind_offset(dir)?);
        let files = read_hand_model_dir_with(dir, &tolerance)?;
        let mut model = Self::from_files_with(files, &tolerance)?;
        model.source = Some(dir.to_path_buf());
        Ok(model)
    }

    /// The bundled high-resolution template.
    pub fn bundled() -> Result<Self, HandModelError> {
        Self::load(&bundled_hand_model_dir())
    }

    /// Validates in-memory files and builds the rig.
    pub fn from_files(files: HandModelFiles) -> Result<Self, HandModelError> {
        Self::from_files_with(files, &ValidationTolerance::default())
    }

    /// [`HandModel::from_files`] with a validation tolerance.
    pub fn from_files_with(
        files: HandModelFiles,
        tolerance: &ValidationTolerance,
    ) -> Result<Self, HandModelError> {
        files.validate_with(tolerance)?;
        let rig = RigData {
            parents: files.parents.clone(),
            local_pose: files.local_pose.clone(),
            global_pose: files.global_pose.clone(),
            global_pose_inv: files.global_pose_inv.clone(),
            template_vertices: files.vertices.clone(),
            skinning_weights: files.dense_weights(),
        };
        let segmentation = files.segmentation();
        Ok(Self {
            files,
            rig,
            segmentation,
            source: None,
        })
    }

    /// The files as read.
    pub fn files(&self) -> &HandModelFiles {
        &self.files
    }

    /// The rig in f64 host memory.
    pub fn rig_data(&self) -> &RigData {
        &self.rig
    }

    /// The rig as tensors on `device` in float `dtype`.
    pub fn rig(&self, device: &Device, dtype: DType) -> Rig {
        Rig::new(&self.rig, device, dtype).expect("validated at load: parents form a tree")
    }

    /// Triangles `[F][3]`, 0-based vertex ids, counter-clockwise seen from outside.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.files.faces
    }

    /// Dominant joint per vertex `[V]` (argmax of the skinning weights).
    pub fn segmentation(&self) -> &[usize] {
        &self.segmentation
    }

    /// Parent of each joint.
    pub fn parents(&self) -> &[Option<usize>] {
        &self.files.parents
    }

    /// Number of vertices `V`.
    pub fn num_vertices(&self) -> usize {
        self.files.vertices.len()
    }

    /// Where the model was loaded from, if from disk.
    pub fn source(&self) -> Option<&Path> {
        self.source.as_deref()
    }
}

/// Writes a mesh with this model's topology as a Wavefront OBJ in
/// millimetres (`v x y z` then `f a b c`, 1-based), atomically.
///
/// # Shapes
/// - vertices: `[V][3]` mm
/// - faces: `[F][3]` 0-based
pub fn write_obj_mm(
    path: &Path,
    vertices: &[[f64; 3]],
    faces: &[[u32; 3]],
) -> Result<(), HandModelError> {
    write_atomic(path, obj_mm_text(vertices, faces, None).as_bytes()).map_err(|source| {
        HandModelError::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}

/// The text of a Wavefront OBJ in millimetres (the one OBJ formatter of
/// meshes in mm; the reference `hand.obj` in cm is `files`'): `v x y z` in
/// full `f64` precision, with `r g b` in `[0, 1]` after them when `colors`
/// are given (the extension MeshLab and Blender read), and 1-based
/// `f a b c`.
///
/// # Shapes
/// - vertices: `[V]`, faces: `[F]`, colors: `[V]` if given.
pub fn obj_mm_text(
    vertices: &[[f64; 3]],
    faces: &[[u32; 3]],
    colors: Option<&[[u8; 3]]>,
) -> String {
    use std::fmt::Write;
    if let Some(c) = colors {
        assert_eq!(
            c.len(),
            vertices.len(),
            "obj_mm_text: one colour per vertex"
        );
    }
    let mut s = String::with_capacity(vertices.len() * 64 + faces.len() * 24);
    let _ = writeln!(
        s,
        "# DeepHandMesh-rs mesh, millimetres, {} vertices, {} faces",
        vertices.len(),
        faces.len()
    );
    for (k, v) in vertices.iter().enumerate() {
        let _ = write!(s, "v {} {} {}", v[0], v[1], v[2]);
        if let Some(c) = colors {
            let [r, g, b] = c[k].map(|x| x as f64 / 255.0);
            let _ = write!(s, " {r:.6} {g:.6} {b:.6}");
        }
        s.push('\n');
    }
    for f in faces {
        let _ = writeln!(s, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    s
}
