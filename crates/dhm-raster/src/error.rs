//! Errors of this crate (bad input data; shape mismatches are panics).

/// What can go wrong with caller-supplied data or files.
#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    /// A camera field is out of range.
    #[error("invalid camera: field `{field}`: {why}")]
    InvalidCamera {
        /// The offending field.
        field: &'static str,
        /// Why it is rejected.
        why: String,
    },
    /// A face refers to a vertex that does not exist.
    #[error("face {face}: vertex index {index} out of range (mesh has {num_verts} vertices)")]
    FaceIndexOutOfRange {
        /// Face number (0-based).
        face: usize,
        /// The bad index.
        index: u32,
        /// Number of vertices of the mesh.
        num_verts: usize,
    },
    /// A buffer passed with an image size does not match it.
    #[error("`{what}`: expected {expected} values, got {got}")]
    BufferSize {
        /// Which buffer.
        what: &'static str,
        /// Expected number of values.
        expected: usize,
        /// Actual number of values.
        got: usize,
    },
    /// A texture-map input is out of range.
    #[error("invalid texture map: `{field}`: {reason}")]
    InvalidTexture {
        /// The offending input.
        field: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// Encoding an image failed.
    #[error("encoding a PNG: {source}")]
    Encode {
        /// Underlying error.
        #[source]
        source: image::ImageError,
    },
}
