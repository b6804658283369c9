//! The 22-joint skeleton of the reference hand model: joint order, hierarchy,
//! degrees of freedom, and the level (depth) structure used by batched
//! forward kinematics.

use std::fmt;

/// Number of joints of the reference skeleton.
pub const NUM_JOINTS: usize = 22;
/// Number of pose degrees of freedom (the length of theta).
pub const NUM_DOF: usize = 28;

/// Joint ids of the reference skeleton, in its index order.
pub mod joint {
    #![allow(missing_docs)]
    pub const THUMB_NULL: usize = 0;
    pub const THUMB3: usize = 1;
    pub const THUMB2: usize = 2;
    pub const THUMB1: usize = 3;
    pub const THUMB0: usize = 4;
    pub const INDEX_NULL: usize = 5;
    pub const INDEX3: usize = 6;
    pub const INDEX2: usize = 7;
    pub const INDEX1: usize = 8;
    pub const MIDDLE_NULL: usize = 9;
    pub const MIDDLE3: usize = 10;
    pub const MIDDLE2: usize = 11;
    pub const MIDDLE1: usize = 12;
    pub const RING_NULL: usize = 13;
    pub const RING3: usize = 14;
    pub const RING2: usize = 15;
    pub const RING1: usize = 16;
    pub const PINKY_NULL: usize = 17;
    pub const PINKY3: usize = 18;
    pub const PINKY2: usize = 19;
    pub const PINKY1: usize = 20;
    pub const WRIST: usize = 21;
}

/// Parent of each reference joint (`None` for the wrist, the root).
pub const REFERENCE_PARENTS: [Option<usize>; NUM_JOINTS] = [
    Some(1),
    Some(2),
    Some(3),
    Some(4),
    Some(21),
    Some(6),
    Some(7),
    Some(8),
    Some(21),
    Some(10),
    Some(11),
    Some(12),
    Some(21),
    Some(14),
    Some(15),
    Some(16),
    Some(21),
    Some(18),
    Some(19),
    Some(20),
    Some(21),
    None,
];

/// Joints whose rest positions are rigidly aligned onto the ground truth to
/// find the root transform in training: index1, middle1, ring1, pinky1, wrist.
pub const ALIGNMENT_JOINTS: [usize; 5] = [
    joint::INDEX1,
    joint::MIDDLE1,
    joint::RING1,
    joint::PINKY1,
    joint::WRIST,
];

/// Enabled Euler axes (x, y, z) per joint: tips none; `*3`, `*2` z only;
/// `*1` and thumb0 all three; wrist none. 8 + 4 x 5 = 28 enabled.
pub const DOF_MASK: [[bool; 3]; NUM_JOINTS] = {
    const N: [bool; 3] = [false, false, false];
    const Z: [bool; 3] = [false, false, true];
    const A: [bool; 3] = [true, true, true];
    [
        N, Z, Z, A, A, // thumb: null, 3, 2, 1, 0
        N, Z, Z, A, // index
        N, Z, Z, A, // middle
        N, Z, Z, A, // ring
        N, Z, Z, A, // pinky
        N, // wrist
    ]
};

/// `(joint, axis)` of each theta entry: the enabled entries of [`DOF_MASK`] in
/// row-major order over the `[22, 3]` Euler array.
pub fn dof_entries() -> [(usize, usize); NUM_DOF] {
    let mut out = [(0, 0); NUM_DOF];
    let mut k = 0;
    for (j, axes) in DOF_MASK.iter().enumerate() {
        for (a, &on) in axes.iter().enumerate() {
            if on {
                out[k] = (j, a);
                k += 1;
            }
        }
    }
    assert_eq!(k, NUM_DOF, "DOF mask must enable exactly 28 entries");
    out
}

/// Why a parent list is not a valid skeleton.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SkeletonError {
    /// No joints at all.
    Empty,
    /// The number of roots (joints without parent) is not one.
    RootCount(usize),
    /// A parent index is out of range.
    ParentOutOfRange {
        /// The joint.
        joint: usize,
        /// Its parent index.
        parent: usize,
    },
    /// Following parents from this joint never reaches the root.
    Cycle {
        /// A joint on the cycle.
        joint: usize,
    },
}

impl fmt::Display for SkeletonError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Empty => write!(f, "skeleton has no joints"),
            Self::RootCount(n) => write!(f, "skeleton must have exactly one root, found {n}"),
            Self::ParentOutOfRange { joint, parent } => {
                write!(f, "joint {joint} has parent {parent}, which does not exist")
            }
            Self::Cycle { joint } => write!(f, "joint {joint} is on a parent cycle"),
        }
    }
}

impl std::error::Error for SkeletonError {}

/// A validated joint hierarchy, with its joints grouped by depth so that
/// forward kinematics can process one depth level per batched step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skeleton {
    parents: Vec<Option<usize>>,
    root: usize,
    /// Joints at each depth; `levels[0] == [root]`.
    levels: Vec<Vec<usize>>,
    /// For each level `l >= 1` and each joint in it: the position of its
    /// parent inside `levels[l - 1]`.
    parent_slots: Vec<Vec<usize>>,
}

impl Skeleton {
    /// Validates a parent list (one root, indices in range, acyclic).
    pub fn new(parents: Vec<Option<usize>>) -> Result<Self, SkeletonError> {
        let n = parents.len();
        if n == 0 {
            return Err(SkeletonError::Empty);
        }
        let roots: Vec<usize> = (0..n).filter(|&j| parents[j].is_none()).collect();
        if roots.len() != 1 {
            return Err(SkeletonError::RootCount(roots.len()));
        }
        for (joint, p) in parents.iter().enumerate() {
            if let Some(parent) = *p
                && parent >= n
            {
                return Err(SkeletonError::ParentOutOfRange { joint, parent });
            }
        }
        let mut depth = vec![usize::MAX; n];
        for start in 0..n {
            let mut chain = Vec::new();
            let mut j = start;
            while depth[j] == usize::MAX {
                chain.push(j);
                if chain.len() > n {
                    return Err(SkeletonError::Cycle { joint: start });
                }
                match parents[j] {
                    None => {
                        depth[j] = 0;
                        chain.pop();
                        break;
                    }
                    Some(p) => j = p,
                }
            }
            while let Some(c) = chain.pop() {
                depth[c] = depth[parents[c].expect("non-root")] + 1;
            }
        }
        let max_depth = depth.iter().copied().max().unwrap_or(0);
        let mut levels = vec![Vec::new(); max_depth + 1];
        for j in 0..n {
            levels[depth[j]].push(j);
        }
        let parent_slots = (1..levels.len())
            .map(|l| {
                levels[l]
                    .iter()
                    .map(|&j| {
                        let p = parents[j].expect("non-root");
                        levels[l - 1]
                            .iter()
                            .position(|&q| q == p)
                            .expect("parent one level up")
                    })
                    .collect()
            })
            .collect();
        Ok(Self {
            parents,
            root: roots[0],
            levels,
            parent_slots,
        })
    }

    /// The reference 22-joint hand skeleton.
    pub fn reference() -> Self {
        Self::new(REFERENCE_PARENTS.to_vec()).expect("reference skeleton is valid")
    }

    /// Number of joints.
    pub fn num_joints(&self) -> usize {
        self.parents.len()
    }

    /// Parent of each joint.
    pub fn parents(&self) -> &[Option<usize>] {
        &self.parents
    }

    /// The root joint.
    pub fn root(&self) -> usize {
        self.root
    }

    /// Joints grouped by depth, root first.
    pub fn levels(&self) -> &[Vec<usize>] {
        &self.levels
    }

    /// For level `l >= 1`: position of each joint's parent within level `l - 1`
    /// (index `l - 1` of the returned slice).
    pub fn parent_slots(&self) -> &[Vec<usize>] {
        &self.parent_slots
    }

    /// Parent -> child bones, `(parent, child)`, in child order.
    pub fn bones(&self) -> Vec<(usize, usize)> {
        (0..self.num_joints())
            .filter_map(|c| self.parents[c].map(|p| (p, c)))
            .collect()
    }
}

/// Joints ordered so that parents come before children.
pub fn topological_order(parents: &[Option<usize>]) -> Vec<usize> {
    let n = parents.len();
    let mut done = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        let before = order.len();
        for j in 0..n {
            if !done[j] && parents[j].is_none_or(|p| done[p]) {
                done[j] = true;
                order.push(j);
            }
        }
        assert!(order.len() > before, "parents must be acyclic");
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_skeleton_levels() {
        let s = Skeleton::reference();
        assert_eq!(s.root(), joint::WRIST);
        assert_eq!(s.levels().len(), 6, "wrist, *1/thumb0, ..., thumb_null");
        assert_eq!(s.levels()[1], vec![4, 8, 12, 16, 20]);
        assert_eq!(s.levels()[5], vec![0]);
        assert_eq!(s.bones().len(), 21);
        for (l, slots) in s.parent_slots().iter().enumerate() {
            for (i, &slot) in slots.iter().enumerate() {
                let child = s.levels()[l + 1][i];
                assert_eq!(Some(s.levels()[l][slot]), s.parents()[child]);
            }
        }
    }

    #[test]
    fn dof_entries_follow_the_reference_order() {
        let e = dof_entries();
        assert_eq!(&e[..5], &[(1, 2), (2, 2), (3, 0), (3, 1), (3, 2)]);
        assert_eq!(&e[5..8], &[(4, 0), (4, 1), (4, 2)]);
        assert_eq!(e[8], (6, 2));
        assert_eq!(e[27], (20, 2));
    }

    #[test]
    fn invalid_skeletons_are_rejected() {
        assert_eq!(Skeleton::new(vec![]), Err(SkeletonError::Empty));
        assert_eq!(
            Skeleton::new(vec![None, None]),
            Err(SkeletonError::RootCount(2))
        );
        assert_eq!(
            Skeleton::new(vec![None, Some(5)]),
            Err(SkeletonError::ParentOutOfRange {
                joint: 1,
                parent: 5
            })
        );
        assert!(matches!(
            Skeleton::new(vec![None, Some(2), Some(1)]),
            Err(SkeletonError::Cycle { .. })
        ));
    }
}
