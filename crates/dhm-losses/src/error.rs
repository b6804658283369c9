//! Errors of loss construction (bad skeletons, segmentations, faces, configs).

/// Errors raised while building loss operators from host-side data.
///
/// Shape mismatches of tensors are bugs and panic instead; these errors cover
/// index data that came from files or configs.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LossError {
    /// `parents[joint]` names a joint that does not exist.
    #[error(
        "skeleton: parents[{joint}] = {parent} is out of range (skeleton has {num_joints} joints)"
    )]
    ParentOutOfRange {
        /// Joint whose parent entry is bad.
        joint: usize,
        /// The bad parent id.
        parent: usize,
        /// Number of joints.
        num_joints: usize,
    },
    /// Following parents from `joint` never reaches a root.
    #[error("skeleton: joint {joint} is on a parent cycle")]
    ParentCycle {
        /// A joint on the cycle.
        joint: usize,
    },
    /// The skeleton has no bone (no joint with a parent).
    #[error("skeleton: no joint has a parent, so there are no bones")]
    NoBones,
    /// A segmentation entry names a joint that does not exist.
    #[error(
        "segmentation: vertex {vertex} has joint id {joint} (skeleton has {num_joints} joints)"
    )]
    SegmentationOutOfRange {
        /// Vertex with the bad label.
        vertex: usize,
        /// The bad joint id.
        joint: usize,
        /// Number of joints.
        num_joints: usize,
    },
    /// A palm joint of the non-rigid penetration term owns no vertex.
    #[error("penetration config: palm_joints entry {joint} labels no vertex in the segmentation")]
    EmptyPalmSkin {
        /// The palm joint.
        joint: usize,
    },
    /// A joint id in the penetration config does not exist.
    #[error("penetration config: {field} names joint {joint} (skeleton has {num_joints} joints)")]
    ConfigJointOutOfRange {
        /// Config field holding the id.
        field: &'static str,
        /// The bad id.
        joint: usize,
        /// Number of joints.
        num_joints: usize,
    },
    /// A fingertip bone of the config is not a (parent, child) pair of the skeleton.
    #[error(
        "penetration config: fingertip_bones entry [{parent}, {child}] is not a bone (parent of {child} is {actual:?})"
    )]
    NotABone {
        /// Claimed parent.
        parent: usize,
        /// Claimed child.
        child: usize,
        /// The child's actual parent.
        actual: Option<usize>,
    },
    /// A config value is outside its valid range.
    #[error("loss config: {field} = {value} is invalid: {reason}")]
    InvalidConfig {
        /// Config field.
        field: &'static str,
        /// Its value, printed.
        value: String,
        /// What is required.
        reason: &'static str,
    },
    /// A face refers to a vertex that does not exist.
    #[error("faces: face {face} refers to vertex {vertex} (mesh has {num_vertices} vertices)")]
    FaceVertexOutOfRange {
        /// Face index.
        face: usize,
        /// The bad vertex id.
        vertex: u32,
        /// Number of vertices.
        num_vertices: usize,
    },
    /// A term is enabled in the config but its inputs were not given.
    #[error("loss inputs: term `{term}` is enabled but its inputs are missing")]
    MissingInput {
        /// The term's name.
        term: &'static str,
    },
}

impl LossError {
    /// [`LossError::FaceVertexOutOfRange`] for the first face naming a
    /// vertex outside `num_vertices`.
    pub(crate) fn check_faces(faces: &[[u32; 3]], num_vertices: usize) -> Result<(), LossError> {
        for (face, tri) in faces.iter().enumerate() {
            if let Some(&vertex) = tri.iter().find(|&&v| v as usize >= num_vertices) {
                return Err(LossError::FaceVertexOutOfRange {
                    face,
                    vertex,
                    num_vertices,
                });
            }
        }
        Ok(())
    }
}
