//! Forward kinematics on the host in f64, for the CPU inference fast path
//! (`dhm_model::HostDecoder`): one sample's 22 joints are a few
//! microseconds of scalar work, far less than the launch cost of the
//! batched tensor form ([`crate::forward_kinematics`]) at small batches.
//!
//! The conventions are those of [`crate::reference::pose_hand_f64`] (the
//! oracle this module is tested against): refined local transforms
//! `L*_j = L_j + [0 | dS_j]`, posed `G_j = G_p L*_j R(e_j)`, root
//! `G_root = R(e_root)` in the wrist frame or `G*_root R(e_root)` in model
//! space, skinning transforms `A_j = G_j global_pose_inv_j`. Only the
//! skeleton corrective `dS`, fixed per subject, enters at construction; the
//! Kabsch-aligned root of training stays on the tensor path.

use crate::euler::rotation_from_euler_f64;
use crate::host_lbs::{HostFloat, TRANSFORM_LEN};
use crate::mat64::{IDENTITY4, Mat4, mul4, rigid4};
use crate::rig::RigData;
use crate::skeleton::topological_order;

/// Where the root joint goes in [`HostSkeleton::posed_transforms`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HostRoot {
    /// `G_root = R(e_root)`: the wrist frame (test / demo mode,
    /// [`crate::RootMode::Identity`]).
    Identity,
    /// `G_root = G*_root R(e_root)`: model space ([`crate::RootMode::Rest`]).
    Rest,
}

/// A refined skeleton ready for per-sample forward kinematics on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct HostSkeleton {
    parents: Vec<Option<usize>>,
    /// Parents before children.
    order: Vec<usize>,
    /// Refined local rest transforms `L*_j`.
    local: Vec<Mat4>,
    /// The root's rest transform `G*_root` (model space).
    rest_root: Mat4,
    /// Inverse bind matrices of the file.
    inverse_bind: Vec<Mat4>,
}

impl HostSkeleton {
    /// The skeleton of `rig` refined by `skeleton_corrective` (`dS`, added
    /// to the local joint translations; `None` for the template skeleton).
    ///
    /// # Shapes
    /// - skeleton_corrective: `[J][3]` (mm)
    ///
    /// # Panics
    /// If the corrective does not have one row per joint.
    pub fn new(rig: &RigData, skeleton_corrective: Option<&[[f64; 3]]>) -> Self {
        let nj = rig.parents.len();
        if let Some(ds) = skeleton_corrective {
            assert_eq!(
                ds.len(),
                nj,
                "skeleton_corrective: expected {nj} rows, one per joint"
            );
        }
        let local = (0..nj)
            .map(|j| {
                let mut l = rig.local_pose[j];
                if let Some(ds) = skeleton_corrective {
                    for (i, row) in l.iter_mut().take(3).enumerate() {
                        row[3] += ds[j][i];
                    }
                }
                l
            })
            .collect();
        let root = rig
            .parents
            .iter()
            .position(Option::is_none)
            .expect("a validated rig has one root");
        Self {
            parents: rig.parents.clone(),
            order: topological_order(&rig.parents),
            local,
            rest_root: rig.global_pose[root],
            inverse_bind: rig.global_pose_inv.clone(),
        }
    }

    /// Number of joints `J`.
    pub fn num_joints(&self) -> usize {
        self.parents.len()
    }

    /// Posed global transforms `G_j` of one sample.
    ///
    /// # Shapes
    /// - euler: `[J][3]` (radians, `R = Rz Ry Rx`)
    /// - returns: `[J]` row-major 4 x 4 transforms (mm)
    pub fn posed_transforms(&self, euler: &[[f64; 3]], root: HostRoot) -> Vec<Mat4> {
        let nj = self.num_joints();
        assert_eq!(euler.len(), nj, "euler: expected {nj} rows, one per joint");
        let mut posed = vec![IDENTITY4; nj];
        for &j in &self.order {
            let rot = rigid4(&rotation_from_euler_f64(euler[j]), [0.0; 3]);
            posed[j] = match (self.parents[j], root) {
                (None, HostRoot::Identity) => rot,
                (None, HostRoot::Rest) => mul4(&self.rest_root, &rot),
                (Some(p), _) => mul4(&posed[p], &mul4(&self.local[j], &rot)),
            };
        }
        posed
    }

    /// Writes the skinning transforms `A_j = G_j global_pose_inv_j` of one
    /// sample in the host LBS layout ([`crate::host_lbs`]).
    ///
    /// # Shapes
    /// - posed: `[J]` from [`HostSkeleton::posed_transforms`]
    /// - out: `[J * 12]` row-major 3 x 4 transforms
    pub fn write_skinning_transforms<T: HostFloat>(&self, posed: &[Mat4], out: &mut [T]) {
        let nj = self.num_joints();
        assert_eq!(posed.len(), nj, "posed: expected {nj} transforms");
        assert_eq!(out.len(), nj * TRANSFORM_LEN, "out: expected J * 12 values");
        for ((g, inv), a) in posed
            .iter()
            .zip(&self.inverse_bind)
            .zip(out.chunks_exact_mut(TRANSFORM_LEN))
        {
            let m = mul4(g, inv);
            for r in 0..3 {
                for c in 0..4 {
                    a[4 * r + c] = T::from_f64(m[r][c]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host_lbs::{SparseSkinningWeights, skin_vertices_host};
    use crate::mat64::translation;
    use crate::reference::{RootF64, pose_hand_f64};
    use crate::rng::SplitMix64;
    use crate::synthetic::random_reference_rig;

    #[test]
    fn matches_the_reference_pipeline_in_both_root_modes() {
        let rig = random_reference_rig(7, 300);
        let nj = rig.parents.len();
        let mut rng = SplitMix64::new(11);
        // `n` points with coordinates uniform in `[-a, a]`, drawn in order.
        let mut points = |n: usize, a: f64| -> Vec<[f64; 3]> {
            (0..n)
                .map(|_| std::array::from_fn(|_| rng.uniform(-a, a)))
                .collect()
        };
        let ds = points(nj, 3.0);
        let euler = points(nj, 0.8);
        let offset = points(rig.template_vertices.len(), 1.0);
        let skeleton = HostSkeleton::new(&rig, Some(&ds));
        let weights = SparseSkinningWeights::from_dense(
            &rig.skinning_weights,
            rig.template_vertices.len(),
            nj,
        );
        for (root, reference_root) in [
            (HostRoot::Identity, RootF64::Identity),
            (HostRoot::Rest, RootF64::Rest),
        ] {
            let want = pose_hand_f64(&rig, &euler, &ds, Some(&offset), &reference_root);
            let posed = skeleton.posed_transforms(&euler, root);
            for (j, (g, w)) in posed.iter().zip(&want.posed).enumerate() {
                let (a, b) = (translation(g), translation(w));
                for i in 0..3 {
                    assert!(
                        (a[i] - b[i]).abs() < 1e-9,
                        "{root:?} joint {j}: {a:?} vs {b:?}"
                    );
                }
            }
            let mut skin = vec![0.0f64; nj * TRANSFORM_LEN];
            skeleton.write_skinning_transforms(&posed, &mut skin);
            let rest: Vec<f64> = rig
                .template_vertices
                .iter()
                .zip(&offset)
                .flat_map(|(x, o)| [x[0] + o[0], x[1] + o[1], x[2] + o[2]])
                .collect();
            let got = skin_vertices_host(&weights, &skin, &rest, 1);
            for (v, w) in want.vertices.iter().enumerate() {
                for i in 0..3 {
                    let g = got[3 * v + i];
                    assert!(
                        (g - w[i]).abs() < 1e-9,
                        "{root:?} vertex {v}: {g} vs {}",
                        w[i]
                    );
                }
            }
        }
    }

    #[test]
    fn identity_root_ignores_the_rest_root_transform() {
        // With all angles zero, the wrist frame puts the root at the origin
        // with the identity rotation, whatever the rig's root rest pose.
        let rig = random_reference_rig(3, 10);
        let nj = rig.parents.len();
        let posed =
            HostSkeleton::new(&rig, None).posed_transforms(&vec![[0.0; 3]; nj], HostRoot::Identity);
        let root = rig.parents.iter().position(Option::is_none).unwrap();
        assert_eq!(posed[root], IDENTITY4);
    }
}
