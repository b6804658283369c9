//! Where an error points: the file and the line of the item it is about.

#[allow(unused_imports)]
use super::*;

// ---------------------------------------------------------------------------
// Error context

/// Which of the three pose files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum PoseFile {
    Local = 0,
    Global = 1,
    GlobalInv = 2,
}

impl PoseFile {
    pub(super) fn file_name(self) -> &'static str {
        match self {
            Self::Local => LOCAL_POSE_FILE,
            Self::Global => GLOBAL_POSE_FILE,
            Self::GlobalInv => GLOBAL_POSE_INV_FILE,
        }
    }
}

/// The piece of data an error is about; it picks the file and the line.
#[derive(Debug, Clone, Copy)]
pub(super) enum Item {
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
    pub(super) fn file_name(self) -> &'static str {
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
pub(super) struct SourceLines {
    pub(super) vertices: Vec<usize>,
    pub(super) uvs: Vec<usize>,
    pub(super) faces: Vec<usize>,
    pub(super) joints: Vec<usize>,
    pub(super) weight_rows: Vec<usize>,
    pub(super) poses: [Vec<usize>; 3],
}

impl SourceLines {
    pub(super) fn of(&self, item: Item) -> Option<usize> {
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
pub(super) struct Ctx<'a> {
    pub(super) dir: &'a Path,
    pub(super) lines: Option<&'a SourceLines>,
    pub(super) tolerance: &'a ValidationTolerance,
}

impl Ctx<'_> {
    pub(super) fn line_of(&self, item: Item) -> Option<usize> {
        self.lines.and_then(|l| l.of(item))
    }

    /// A validation error about `item`; `line` overrides the looked-up line.
    pub(super) fn err(
        &self,
        item: Item,
        line: Option<usize>,
        message: impl Into<String>,
    ) -> HandModelError {
        let path = self.dir.join(item.file_name());
        HandModelError::invalid(&path, line.or_else(|| self.line_of(item)), message)
    }
}
