//! Validated triangle index buffers.

use crate::RasterError;

/// Triangle vertex indices, validated against a vertex count once at
/// construction so the rasterizer never re-checks.
///
/// # Shapes
/// - indices: `[F][3]`, counter-clockwise seen from outside for closed meshes
///   (the orientation [`crate::CullMode::Back`] assumes).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Faces {
    indices: Vec<[u32; 3]>,
    num_verts: usize,
}

impl Faces {
    /// Validates that every index is `< num_verts`.
    pub fn new(indices: Vec<[u32; 3]>, num_verts: usize) -> Result<Faces, RasterError> {
        for (face, tri) in indices.iter().enumerate() {
            for &index in tri {
                if index as usize >= num_verts {
                    return Err(RasterError::FaceIndexOutOfRange {
                        face,
                        index,
                        num_verts,
                    });
                }
            }
        }
        Ok(Faces { indices, num_verts })
    }

    /// The index triples, `[F][3]`.
    pub fn indices(&self) -> &[[u32; 3]] {
        &self.indices
    }

    /// Number of faces `F`.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// Whether there are no faces.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// Vertex count `V` the indices were validated against.
    pub fn num_verts(&self) -> usize {
        self.num_verts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_out_of_range_index_naming_the_face() {
        let err = Faces::new(vec![[0, 1, 2], [1, 2, 3]], 3).unwrap_err();
        assert!(matches!(
            err,
            RasterError::FaceIndexOutOfRange {
                face: 1,
                index: 3,
                num_verts: 3
            }
        ));
        assert!(Faces::new(vec![[0, 1, 2]], 3).is_ok());
    }
}
