//! Bones of a joint tree and the DeepHandMesh 22-joint defaults.
//!
//! The losses take the skeleton as `parents: &[Option<usize>]` (one entry per
//! joint, `None` for a root) so that nothing here depends on `dhm-skin`. The
//! constants below only provide defaults for the DeepHandMesh hand.

use crate::LossError;

/// Number of joints of the DeepHandMesh skeleton.
pub const DHM_NUM_JOINTS: usize = 22;

/// Joint ids of the DeepHandMesh skeleton (index order of the hand-model files).
pub mod joint {
    /// Thumb tip.
    pub const THUMB_NULL: usize = 0;
    /// Thumb distal joint.
    pub const THUMB3: usize = 1;
    /// Thumb intermediate joint.
    pub const THUMB2: usize = 2;
    /// Thumb proximal joint (its skin is one of the reference "palm" skins).
    pub const THUMB1: usize = 3;
    /// Thumb carpometacarpal joint (never annotated).
    pub const THUMB0: usize = 4;
    /// Index fingertip.
    pub const INDEX_NULL: usize = 5;
    /// Index distal joint.
    pub const INDEX3: usize = 6;
    /// Index intermediate joint.
    pub const INDEX2: usize = 7;
    /// Index proximal joint.
    pub const INDEX1: usize = 8;
    /// Middle fingertip.
    pub const MIDDLE_NULL: usize = 9;
    /// Middle distal joint.
    pub const MIDDLE3: usize = 10;
    /// Middle intermediate joint.
    pub const MIDDLE2: usize = 11;
    /// Middle proximal joint.
    pub const MIDDLE1: usize = 12;
    /// Ring fingertip.
    pub const RING_NULL: usize = 13;
    /// Ring distal joint.
    pub const RING3: usize = 14;
    /// Ring intermediate joint.
    pub const RING2: usize = 15;
    /// Ring proximal joint.
    pub const RING1: usize = 16;
    /// Pinky fingertip.
    pub const PINKY_NULL: usize = 17;
    /// Pinky distal joint.
    pub const PINKY3: usize = 18;
    /// Pinky intermediate joint.
    pub const PINKY2: usize = 19;
    /// Pinky proximal joint.
    pub const PINKY1: usize = 20;
    /// Wrist, the root.
    pub const WRIST: usize = 21;
}

/// Parents of the DeepHandMesh skeleton: tip -> 3 -> 2 -> 1 -> wrist for the
/// fingers, thumb_null -> thumb3 -> thumb2 -> thumb1 -> thumb0 -> wrist.
pub fn dhm_parents() -> [Option<usize>; DHM_NUM_JOINTS] {
    let mut parents = [None; DHM_NUM_JOINTS];
    // Thumb: 0 -> 1 -> 2 -> 3 -> 4 -> wrist.
    for j in 0..4 {
        parents[j] = Some(j + 1);
    }
    parents[joint::THUMB0] = Some(joint::WRIST);
    // Fingers: tip (5, 9, 13, 17) -> 3 -> 2 -> 1 -> wrist.
    for tip in [5, 9, 13, 17] {
        parents[tip] = Some(tip + 1);
        parents[tip + 1] = Some(tip + 2);
        parents[tip + 2] = Some(tip + 3);
        parents[tip + 3] = Some(joint::WRIST);
    }
    parents
}

/// Distal bones (`*3 -> *_null`, as `[parent, child]`) of the four non-thumb
/// fingers: the bones whose spheres the non-rigid penetration term pushes out
/// of the palm.
pub const DHM_FINGERTIP_BONES: [[usize; 2]; 4] = [
    [joint::INDEX3, joint::INDEX_NULL],
    [joint::MIDDLE3, joint::MIDDLE_NULL],
    [joint::RING3, joint::RING_NULL],
    [joint::PINKY3, joint::PINKY_NULL],
];

/// Segmentation labels whose posed vertices form the "palm" skins of the
/// reference code (`thumb1` and `wrist`).
pub const DHM_PALM_JOINTS: [usize; 2] = [joint::THUMB1, joint::WRIST];

/// One bone: the segment from joint `parent` to joint `child`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Bone {
    /// Start joint (the parent).
    pub parent: usize,
    /// End joint (the child).
    pub child: usize,
}

impl Bone {
    /// Whether the two bones share a joint (`s1 == s2`, `s1 == e2`,
    /// `e1 == s2` or `e1 == e2`); such pairs are skipped by the rigid
    /// penetration term. The reference tests only the first three; `e1 == e2`
    /// can only hold for a bone with itself in a tree.
    pub fn shares_joint_with(&self, other: &Bone) -> bool {
        self.parent == other.parent
            || self.parent == other.child
            || self.child == other.parent
            || self.child == other.child
    }
}

/// Every `(parent -> child)` pair of the skeleton, ordered by child id.
///
/// Validates the tree: parent ids in range, no joint its own ancestor, at least
/// one bone.
pub fn bones_from_parents(parents: &[Option<usize>]) -> Result<Vec<Bone>, LossError> {
    let num_joints = parents.len();
    for (joint, parent) in parents.iter().enumerate() {
        if let Some(parent) = *parent
            && parent >= num_joints
        {
            return Err(LossError::ParentOutOfRange {
                joint,
                parent,
                num_joints,
            });
        }
    }
    for start in 0..num_joints {
        let mut current = start;
        let mut steps = 0;
        while let Some(parent) = parents[current] {
            current = parent;
            steps += 1;
            if steps > num_joints {
                return Err(LossError::ParentCycle { joint: start });
            }
        }
    }
    let bones: Vec<Bone> = parents
        .iter()
        .enumerate()
        .filter_map(|(child, parent)| parent.map(|parent| Bone { parent, child }))
        .collect();
    if bones.is_empty() {
        return Err(LossError::NoBones);
    }
    Ok(bones)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dhm_skeleton_has_21_bones_and_184_non_adjacent_pairs() {
        let bones = bones_from_parents(&dhm_parents()).unwrap();
        assert_eq!(bones.len(), 21);
        let mut pairs = 0;
        for a in 0..bones.len() {
            for b in a + 1..bones.len() {
                if !bones[a].shares_joint_with(&bones[b]) {
                    pairs += 1;
                }
            }
        }
        // C(21, 2) = 210 minus 10 wrist sibling pairs minus 16 chain-adjacent pairs.
        assert_eq!(pairs, 184);
    }

    #[test]
    fn fingertip_bones_are_bones() {
        let parents = dhm_parents();
        for [parent, child] in DHM_FINGERTIP_BONES {
            assert_eq!(parents[child], Some(parent));
        }
    }

    #[test]
    fn bad_skeletons_are_errors() {
        assert_eq!(
            bones_from_parents(&[None, Some(5)]),
            Err(LossError::ParentOutOfRange {
                joint: 1,
                parent: 5,
                num_joints: 2
            })
        );
        assert_eq!(
            bones_from_parents(&[Some(1), Some(0)]),
            Err(LossError::ParentCycle { joint: 0 })
        );
        assert_eq!(bones_from_parents(&[None, None]), Err(LossError::NoBones));
    }
}
