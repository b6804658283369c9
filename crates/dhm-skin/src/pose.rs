//! The whole deformation pipeline of a rigged hand, as numbered steps.

use burn::tensor::Tensor;

use crate::Kernels;
use crate::kabsch::kabsch_align;
use crate::kinematics::{RigidTransforms, RootTransform, forward_kinematics};
use crate::lbs::{
    HostSkinningLink, linear_blend_skinning, linear_blend_skinning_host,
    linear_blend_skinning_with_weights, skinning_transforms,
};
use crate::rig::Rig;
use crate::skeleton::ALIGNMENT_JOINTS;
use crate::tensor_util::{assert_shape, indices_like};

/// Where the posed hand is placed.
#[derive(Debug, Clone)]
pub enum RootMode {
    /// Wrist frame: `G_root = I` (reference test/demo mode).
    Identity,
    /// Model space of the template (`G_root = G*_root`).
    Rest,
    /// Training mode: the refined rest alignment joints (index1, middle1,
    /// ring1, pinky1, wrist) are rigidly aligned (Kabsch) onto these world
    /// joints, and that motion is applied to the root.
    Aligned {
        /// World joints `[B, J, 3]`; only the alignment joints are used.
        target_joints: Tensor<3>,
        /// Per-joint weights `[B, J]` (e.g. validity); `None` = all ones.
        joint_weights: Option<Tensor<2>>,
    },
}

/// What to pose.
#[derive(Debug, Clone)]
pub struct PoseInput {
    /// Euler angles `[B, J, 3]` (from [`crate::euler_from_theta`]).
    pub euler: Tensor<3>,
    /// Skeleton corrective `[B, J, 3]` (mm), or `None` for zero.
    pub skeleton_corrective: Option<Tensor<3>>,
    /// Per-vertex offsets `[B, V, 3]` (mm) added to the template before
    /// skinning (the vertex correctives), or `None`.
    pub vertex_offset: Option<Tensor<3>>,
    /// Skinning weights `[1, V, J]` or `[B, V, J]` replacing the rig's (the
    /// skinning-weight corrective), or `None` for the rig's weights.
    pub skinning_weights: Option<Tensor<3>>,
    /// Root placement.
    pub root: RootMode,
    /// Tensor ops or the host kernel for LBS (see [`Kernels`]).
    pub skinning: Kernels,
}

/// The posed hand and the intermediate quantities the losses need.
#[derive(Debug, Clone)]
pub struct PosedHand {
    /// Posed joints `[B, J, 3]`.
    pub joints: Tensor<3>,
    /// Posed vertices `[B, V, 3]`.
    pub vertices: Tensor<3>,
    /// Refined rest vertices before skinning (template + offsets) `[B, V, 3]`.
    pub rest_vertices: Tensor<3>,
    /// Refined rest transforms `G*` in model space.
    pub rest: RigidTransforms,
    /// Posed transforms `G`.
    pub posed: RigidTransforms,
    /// The skinning weights used (`[1|B, V, J]`), `None` = the rig's.
    pub skinning_weights: Option<Tensor<3>>,
    /// Set when the vertices were skinned on the host on an autodiff graph:
    /// `vertices` is then a leaf whose gradient only
    /// [`crate::StagedBackward`] carries upstream.
    pub host_skinning: Option<HostSkinningLink>,
}

impl PosedHand {
    /// Refined rest joints (model space).
    ///
    /// # Shapes
    /// - returns: `[B, J, 3]`
    pub fn rest_joints(&self) -> Tensor<3> {
        self.rest.positions()
    }

    /// The refined rest mesh in the rest pose, `LBS(0, S*, M*)`, in model
    /// space: what the penetration loss measures sphere radii against. Not
    /// `rest_vertices`: the skeleton corrective moves the skin too.
    ///
    /// # Shapes
    /// - returns: `[B, V, 3]`
    pub fn rest_pose_vertices(&self, rig: &Rig) -> Tensor<3> {
        match &self.skinning_weights {
            Some(w) => linear_blend_skinning_with_weights(
                rig,
                w.clone(),
                &self.rest,
                self.rest_vertices.clone(),
            ),
            None => linear_blend_skinning(rig, &self.rest, self.rest_vertices.clone()),
        }
    }

    /// [`PosedHand::rest_pose_vertices`] without gradient (what the sphere
    /// radii need): on the host kernel when this hand was skinned there,
    /// else the tensor form, detached.
    ///
    /// # Shapes
    /// - returns: `[B, V, 3]`
    pub fn rest_pose_vertices_detached(&self, rig: &Rig) -> Tensor<3> {
        match self.rest_pose_vertices_host(rig) {
            Some(rest) => rest,
            None => self.rest_pose_vertices(rig).detach(),
        }
    }

    /// The rest-pose mesh from the host buffers of a host-skinned hand
    /// (the rest vertices are already on the host); `None` otherwise.
    fn rest_pose_vertices_host(&self, rig: &Rig) -> Option<Tensor<3>> {
        let link = self.host_skinning.as_ref()?;
        let skin = skinning_transforms(rig, &self.rest).detach();
        let data = link.buffers.skin_rest(&rig.sparse_skinning_weights(), skin);
        let (device, dtype) = (self.rest_vertices.device(), self.rest_vertices.dtype());
        Some(Tensor::from_data(data, (&device, dtype)))
    }
}

/// Poses a hand: refined skeleton, root placement, forward kinematics, LBS.
///
/// # Shapes
/// - input.euler: `[B, J, 3]`; correctives as documented on [`PoseInput`]
/// - returns: joints `[B, J, 3]`, vertices `[B, V, 3]`
pub fn pose_hand(rig: &Rig, input: PoseInput) -> PosedHand {
    let (nj, nv) = (rig.num_joints(), rig.num_vertices());
    assert_shape("euler", &input.euler, [None, Some(nj), Some(3)]);
    let [b, _, _] = input.euler.dims();
    let (device, dtype) = (rig.device(), rig.dtype());
    // 1. The refined skeleton S* = S + dS and its rest pose G*.
    let skeleton_corrective = input
        .skeleton_corrective
        .unwrap_or_else(|| Tensor::zeros([b, nj, 3], (&device, dtype)));
    assert_shape(
        "skeleton_corrective",
        &skeleton_corrective,
        [Some(b), Some(nj), Some(3)],
    );
    let rest = forward_kinematics(rig, skeleton_corrective.clone(), None, &RootTransform::Rest);
    // 2. The root: identity, rest, or the Kabsch alignment onto the targets.
    let root = match input.root {
        RootMode::Identity => RootTransform::Identity,
        RootMode::Rest => RootTransform::Rest,
        RootMode::Aligned {
            target_joints,
            joint_weights,
        } => {
            assert_shape(
                "target_joints",
                &target_joints,
                [Some(b), Some(nj), Some(3)],
            );
            let idx = indices_like(&ALIGNMENT_JOINTS, &input.euler);
            let source = rest.positions().select(1, idx.clone());
            let target = target_joints.select(1, idx.clone());
            let weights = joint_weights.map(|w| {
                assert_shape("joint_weights", &w, [Some(b), Some(nj)]);
                w.select(1, idx)
            });
            let (rotation, translation) = kabsch_align(source, target, weights);
            RootTransform::Rigid {
                rotation,
                translation,
            }
        }
    };
    // 3. Posed forward kinematics.
    let posed = forward_kinematics(rig, skeleton_corrective, Some(input.euler), &root);
    // 4. Refined rest mesh M* = M + dM, then skin it.
    let template = rig.template_vertices().unsqueeze_dim::<3>(0);
    let rest_vertices = match input.vertex_offset {
        Some(off) => {
            assert_shape("vertex_offset", &off, [Some(b), Some(nv), Some(3)]);
            template + off
        }
        None => template.expand([b, nv, 3]),
    };
    let (vertices, host_skinning) = match (&input.skinning_weights, input.skinning) {
        (Some(w), _) => (
            linear_blend_skinning_with_weights(rig, w.clone(), &posed, rest_vertices.clone()),
            None,
        ),
        (None, Kernels::Tensor) => (
            linear_blend_skinning(rig, &posed, rest_vertices.clone()),
            None,
        ),
        (None, Kernels::Host) => linear_blend_skinning_host(rig, &posed, rest_vertices.clone()),
    };
    PosedHand {
        joints: posed.positions(),
        vertices,
        rest_vertices,
        rest,
        posed,
        skinning_weights: input.skinning_weights,
        host_skinning,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::euler::euler_from_theta;
    use crate::euler::rotation_from_euler_f64;
    use crate::mat64::{IDENTITY4, rigid4};
    use crate::reference::{RootF64, pose_hand_f64};
    use crate::rig::RigData;
    use crate::rng::SplitMix64;
    use crate::synthetic::random_reference_rig;
    use burn::tensor::{DType, Device, TensorData};

    fn device() -> Device {
        Device::flex().autodiff()
    }

    fn t3(v: &[[f64; 3]], b: usize, device: &Device) -> Tensor<3> {
        let n = v.len() / b;
        Tensor::from_data(
            TensorData::new(v.iter().flatten().copied().collect::<Vec<_>>(), [b, n, 3]),
            (device, DType::F64),
        )
    }

    fn host(t: Tensor<3>) -> Vec<f64> {
        t.try_into_vec_as::<f64>().unwrap()
    }

    /// Root at the origin, joint 1 at (10,0,0), joint 2 at (20,0,0); identity frames.
    fn chain_rig() -> RigData {
        let parents = vec![None, Some(0), Some(1)];
        let local = vec![
            IDENTITY4,
            rigid4(&rotation_from_euler_f64([0.0; 3]), [10.0, 0.0, 0.0]),
            rigid4(&rotation_from_euler_f64([0.0; 3]), [10.0, 0.0, 0.0]),
        ];
        let global = vec![
            IDENTITY4,
            rigid4(&rotation_from_euler_f64([0.0; 3]), [10.0, 0.0, 0.0]),
            rigid4(&rotation_from_euler_f64([0.0; 3]), [20.0, 0.0, 0.0]),
        ];
        let inv = vec![
            IDENTITY4,
            rigid4(&rotation_from_euler_f64([0.0; 3]), [-10.0, 0.0, 0.0]),
            rigid4(&rotation_from_euler_f64([0.0; 3]), [-20.0, 0.0, 0.0]),
        ];
        RigData {
            parents,
            local_pose: local,
            global_pose: global,
            global_pose_inv: inv,
            // v0 on joint 1 (weight 1), v1 at (25,0,0) on joint 2, v2 halfway blended.
            template_vertices: vec![[15.0, 0.0, 0.0], [25.0, 0.0, 0.0], [20.0, 2.0, 0.0]],
            skinning_weights: vec![0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.5, 0.5],
        }
    }

    #[test]
    fn two_joint_chain_at_ninety_degrees_golden() {
        let device = Device::flex();
        let rig = Rig::new(&chain_rig(), &device, DType::F64).unwrap();
        // Joint 1 bends 90 degrees about z.
        let euler = t3(
            &[[0.0; 3], [0.0, 0.0, std::f64::consts::FRAC_PI_2], [0.0; 3]],
            1,
            &device,
        );
        let out = pose_hand(
            &rig,
            PoseInput {
                euler,
                skeleton_corrective: None,
                vertex_offset: None,
                skinning_weights: None,
                root: RootMode::Rest,
                skinning: Kernels::Tensor,
            },
        );
        let j = host(out.joints);
        let expect_j = [0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 10.0, 10.0, 0.0];
        let v = host(out.vertices);
        // v0 = (15,0,0) on joint 1 -> (10,5,0); v1 = (25,0,0) on joint 2 -> (10,15,0);
        // v2 = (20,2,0): both joints rotate it the same way about (10,0,0) -> (8,10,0).
        let expect_v = [10.0, 5.0, 0.0, 10.0, 15.0, 0.0, 8.0, 10.0, 0.0];
        for (a, b) in j.iter().zip(expect_j) {
            assert!((a - b).abs() < 1e-12, "joints {j:?}");
        }
        for (a, b) in v.iter().zip(expect_v) {
            assert!((a - b).abs() < 1e-12, "vertices {v:?}");
        }
        // A skeleton corrective lengthens bone 1 -> 2 by 5 mm along x (local, before rotation).
        let euler = t3(
            &[[0.0; 3], [0.0, 0.0, std::f64::consts::FRAC_PI_2], [0.0; 3]],
            1,
            &device,
        );
        let ds = t3(&[[0.0; 3], [0.0; 3], [5.0, 0.0, 0.0]], 1, &device);
        let out = pose_hand(
            &rig,
            PoseInput {
                euler,
                skeleton_corrective: Some(ds),
                vertex_offset: None,
                skinning_weights: None,
                root: RootMode::Rest,
                skinning: Kernels::Tensor,
            },
        );
        let j = host(out.joints);
        assert!(
            (j[7] - 15.0).abs() < 1e-12 && j[6].abs() - 10.0 < 1e-12,
            "joint 2 at (10,15,0): {j:?}"
        );
    }

    #[test]
    fn zero_pose_reproduces_the_template() {
        let device = Device::flex();
        let data = random_reference_rig(7, 200);
        let rig = Rig::new(&data, &device, DType::F64).unwrap();
        let zeros = t3(&vec![[0.0; 3]; 22], 1, &device);
        let rest_joints = t3(&data.rest_joint_positions(), 1, &device);
        for root in [
            RootMode::Rest,
            RootMode::Aligned {
                target_joints: rest_joints,
                joint_weights: None,
            },
        ] {
            let out = pose_hand(
                &rig,
                PoseInput {
                    euler: zeros.clone(),
                    skeleton_corrective: None,
                    vertex_offset: None,
                    skinning_weights: None,
                    root,
                    skinning: Kernels::Tensor,
                },
            );
            let v = host(out.vertices);
            for (a, b) in v.iter().zip(data.template_vertices.iter().flatten()) {
                assert!((a - b).abs() < 1e-9, "template not reproduced: {a} vs {b}");
            }
            let j = host(out.joints);
            for (a, b) in j.iter().zip(data.rest_joint_positions().iter().flatten()) {
                assert!((a - b).abs() < 1e-9);
            }
        }
    }

    struct Case {
        euler: Vec<[f64; 3]>,
        ds: Vec<[f64; 3]>,
        offset: Vec<[f64; 3]>,
        target: Vec<[f64; 3]>,
    }

    fn random_case(rng: &mut SplitMix64, data: &RigData) -> Case {
        let nv = data.template_vertices.len();
        let mut r3 = |s: f64| [rng.uniform(-s, s), rng.uniform(-s, s), rng.uniform(-s, s)];
        let euler = (0..22).map(|_| r3(1.2)).collect();
        let ds = (0..22).map(|_| r3(4.0)).collect();
        let offset = (0..nv).map(|_| r3(2.0)).collect();
        // Targets: the rest joints moved rigidly, plus noise.
        let rot = rotation_from_euler_f64(r3(2.0));
        let shift = r3(300.0);
        let target = data
            .rest_joint_positions()
            .iter()
            .map(|p| {
                let q = crate::mat64::mat3_vec(&rot, *p);
                let n = r3(3.0);
                [
                    q[0] + shift[0] + n[0],
                    q[1] + shift[1] + n[1],
                    q[2] + shift[2] + n[2],
                ]
            })
            .collect();
        Case {
            euler,
            ds,
            offset,
            target,
        }
    }

    #[derive(Clone, Copy, Debug)]
    enum Mode {
        Identity,
        Rest,
        Aligned,
    }

    fn run_tensor(
        rig: &Rig,
        c: &Case,
        mode: Mode,
        device: &Device,
    ) -> (Tensor<3>, Tensor<3>, [Tensor<3>; 4]) {
        let inputs = [
            t3(&c.euler, 1, device),
            t3(&c.ds, 1, device),
            t3(&c.offset, 1, device),
            t3(&c.target, 1, device),
        ]
        .map(|t| t.require_grad());
        let root = match mode {
            Mode::Identity => RootMode::Identity,
            Mode::Rest => RootMode::Rest,
            Mode::Aligned => RootMode::Aligned {
                target_joints: inputs[3].clone(),
                joint_weights: None,
            },
        };
        let out = pose_hand(
            rig,
            PoseInput {
                euler: inputs[0].clone(),
                skeleton_corrective: Some(inputs[1].clone()),
                vertex_offset: Some(inputs[2].clone()),
                skinning_weights: None,
                root,
                skinning: Kernels::Tensor,
            },
        );
        (out.joints, out.vertices, inputs)
    }

    fn run_reference(data: &RigData, c: &Case, mode: Mode) -> (Vec<f64>, Vec<f64>) {
        let root = match mode {
            Mode::Identity => RootF64::Identity,
            Mode::Rest => RootF64::Rest,
            Mode::Aligned => RootF64::Aligned(c.target.clone()),
        };
        let out = pose_hand_f64(data, &c.euler, &c.ds, Some(&c.offset), &root);
        (
            out.joints.iter().flatten().copied().collect(),
            out.vertices.iter().flatten().copied().collect(),
        )
    }

    #[test]
    fn batched_tensor_pipeline_matches_the_f64_reference() {
        let device = device();
        let data = random_reference_rig(11, 300);
        let rig = Rig::new(&data, &device, DType::F64).unwrap();
        let mut rng = SplitMix64::new(3);
        for mode in [Mode::Identity, Mode::Rest, Mode::Aligned] {
            for _ in 0..3 {
                let c = random_case(&mut rng, &data);
                let (j, v, _) = run_tensor(&rig, &c, mode, &device);
                let (jr, vr) = run_reference(&data, &c, mode);
                for (a, b) in host(j).iter().zip(&jr) {
                    assert!((a - b).abs() < 1e-9, "{mode:?}: joint {a} vs {b}");
                }
                for (a, b) in host(v).iter().zip(&vr) {
                    assert!((a - b).abs() < 1e-9, "{mode:?}: vertex {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn batch_entries_are_independent() {
        let device = Device::flex();
        let data = random_reference_rig(5, 50);
        let rig = Rig::new(&data, &device, DType::F64).unwrap();
        let mut rng = SplitMix64::new(9);
        let cases = [random_case(&mut rng, &data), random_case(&mut rng, &data)];
        let cat = |f: &dyn Fn(&Case) -> Vec<[f64; 3]>| {
            t3(&[f(&cases[0]), f(&cases[1])].concat(), 2, &device)
        };
        let out = pose_hand(
            &rig,
            PoseInput {
                euler: cat(&|c| c.euler.clone()),
                skeleton_corrective: Some(cat(&|c| c.ds.clone())),
                vertex_offset: Some(cat(&|c| c.offset.clone())),
                skinning_weights: None,
                root: RootMode::Aligned {
                    target_joints: cat(&|c| c.target.clone()),
                    joint_weights: None,
                },
                skinning: Kernels::Tensor,
            },
        );
        let v = host(out.vertices);
        for (k, c) in cases.iter().enumerate() {
            let (_, vr) = run_reference(&data, c, Mode::Aligned);
            for (a, b) in v[k * vr.len()..(k + 1) * vr.len()].iter().zip(&vr) {
                assert!((a - b).abs() < 1e-9);
            }
        }
    }

    /// Central differences of `sum(joints * rj) + sum(vertices * rv)` through the
    /// f64 reference, against autodiff through the tensor pipeline.
    #[test]
    fn gradients_match_central_finite_differences() {
        let device = device();
        let data = random_reference_rig(21, 40);
        let rig = Rig::new(&data, &device, DType::F64).unwrap();
        let mut rng = SplitMix64::new(17);
        for mode in [Mode::Rest, Mode::Aligned] {
            let c = random_case(&mut rng, &data);
            let (jr0, vr0) = run_reference(&data, &c, mode);
            let rj: Vec<f64> = jr0.iter().map(|_| rng.uniform(-1.0, 1.0)).collect();
            let rv: Vec<f64> = vr0.iter().map(|_| rng.uniform(-1.0, 1.0)).collect();
            let objective = |c: &Case| {
                let (j, v) = run_reference(&data, c, mode);
                j.iter().zip(&rj).map(|(a, b)| a * b).sum::<f64>()
                    + v.iter().zip(&rv).map(|(a, b)| a * b).sum::<f64>()
            };
            let (j, v, inputs) = run_tensor(&rig, &c, mode, &device);
            let rj_t = t3(
                &rj.chunks(3).map(|x| [x[0], x[1], x[2]]).collect::<Vec<_>>(),
                1,
                &device,
            );
            let rv_t = t3(
                &rv.chunks(3).map(|x| [x[0], x[1], x[2]]).collect::<Vec<_>>(),
                1,
                &device,
            );
            let loss = (j * rj_t).sum() + (v * rv_t).sum();
            let grads = loss.backward();
            let h = 1e-6;
            for (which, input) in inputs.iter().enumerate() {
                if which == 3 && !matches!(mode, Mode::Aligned) {
                    continue;
                }
                let g = input
                    .grad(&grads)
                    .expect("gradient")
                    .try_into_vec_as::<f64>()
                    .unwrap();
                let len = g.len();
                // Check every entry for small inputs, a spread sample for the vertex offsets.
                let step = if len > 200 { 7 } else { 1 };
                for k in (0..len).step_by(step) {
                    let bump = |delta: f64| {
                        let mut c2 = Case {
                            euler: c.euler.clone(),
                            ds: c.ds.clone(),
                            offset: c.offset.clone(),
                            target: c.target.clone(),
                        };
                        let arr = match which {
                            0 => &mut c2.euler,
                            1 => &mut c2.ds,
                            2 => &mut c2.offset,
                            _ => &mut c2.target,
                        };
                        arr[k / 3][k % 3] += delta;
                        objective(&c2)
                    };
                    let fd = (bump(h) - bump(-h)) / (2.0 * h);
                    let tol = 1e-5 * (1.0 + fd.abs());
                    assert!(
                        (g[k] - fd).abs() < tol,
                        "{mode:?} input {which} entry {k}: autodiff {} vs fd {fd}",
                        g[k]
                    );
                }
            }
        }
    }

    /// The host LBS path: the same vertices and rest-pose mesh as the tensor
    /// path, and through [`crate::StagedBackward`] (joints and vertices
    /// cut) the same gradients for every input as one plain backward.
    #[test]
    fn host_skinning_with_staged_backward_matches_the_tensor_path() {
        let device = device();
        let data = random_reference_rig(23, 5000);
        let rig = Rig::new(&data, &device, DType::F64).unwrap();
        let mut rng = SplitMix64::new(29);
        let cases = [random_case(&mut rng, &data), random_case(&mut rng, &data)];
        let cat = |f: &dyn Fn(&Case) -> Vec<[f64; 3]>| {
            t3(&[f(&cases[0]), f(&cases[1])].concat(), 2, &device)
        };
        let fresh = || {
            [
                cat(&|c| c.euler.clone()),
                cat(&|c| c.ds.clone()),
                cat(&|c| c.offset.clone()),
                cat(&|c| c.target.clone()),
            ]
            .map(|t| t.require_grad())
        };
        let pose = |inputs: &[Tensor<3>; 4], skinning| {
            pose_hand(
                &rig,
                PoseInput {
                    euler: inputs[0].clone(),
                    skeleton_corrective: Some(inputs[1].clone()),
                    vertex_offset: Some(inputs[2].clone()),
                    skinning_weights: None,
                    root: RootMode::Aligned {
                        target_joints: inputs[3].clone(),
                        joint_weights: None,
                    },
                    skinning,
                },
            )
        };
        let nv = data.template_vertices.len();
        let rj = t3(&vec![[0.3, -0.2, 0.5]; 2 * rig.num_joints()], 2, &device);
        let rv: Vec<[f64; 3]> = (0..2 * nv)
            .map(|_| {
                [
                    rng.uniform(-1.0, 1.0),
                    rng.uniform(-1.0, 1.0),
                    rng.uniform(-1.0, 1.0),
                ]
            })
            .collect();
        let rv = t3(&rv, 2, &device);
        // A non-linear function of the vertices, so the upstream gradient
        // differs per vertex.
        let objective = |j: Tensor<3>, v: Tensor<3>| {
            (j * rj.clone()).sum()
                + (v.clone() * rv.clone()).sum()
                + (v.clone() * v).sum().mul_scalar(1e-3)
        };

        let tensor_inputs = fresh();
        let tensor_hand = pose(&tensor_inputs, Kernels::Tensor);
        assert!(tensor_hand.host_skinning.is_none());
        let tensor_rest = host(tensor_hand.rest_pose_vertices_detached(&rig));
        let tensor_verts = host(tensor_hand.vertices.clone());
        let tensor_grads = objective(tensor_hand.joints, tensor_hand.vertices).backward();

        let host_inputs = fresh();
        let host_hand = pose(&host_inputs, Kernels::Host);
        assert!(host_hand.host_skinning.is_some());
        for (a, b) in host(host_hand.vertices.clone()).iter().zip(&tensor_verts) {
            assert!((a - b).abs() < 1e-9, "vertex {a} vs {b}");
        }
        let host_rest = host_hand.rest_pose_vertices_detached(&rig);
        assert!(!host_rest.is_tracked());
        for (a, b) in host(host_rest).iter().zip(&tensor_rest) {
            assert!((a - b).abs() < 1e-9, "rest-pose vertex {a} vs {b}");
        }
        let mut stage = crate::StagedBackward::new();
        let joints = stage.cut(host_hand.joints.clone());
        let verts = stage.cut_vertices(&host_hand);
        let host_grads = stage.backward(&objective(joints, verts));
        for (k, (a, b)) in tensor_inputs.iter().zip(&host_inputs).enumerate() {
            let ga = host(a.grad(&tensor_grads).expect("tensor-path gradient"));
            let gb = host(b.grad(&host_grads).expect("staged gradient"));
            let scale = ga.iter().fold(1.0f64, |m, x| m.max(x.abs()));
            for (x, y) in ga.iter().zip(&gb) {
                assert!((x - y).abs() < 1e-9 * scale, "input {k}: {x} vs {y}");
            }
        }
    }

    /// Without autodiff the host path returns plain vertices and no link.
    #[test]
    fn host_skinning_without_autodiff_has_no_link() {
        let device = Device::flex();
        let data = random_reference_rig(7, 100);
        let rig = Rig::new(&data, &device, DType::F32).unwrap();
        let mut rng = SplitMix64::new(2);
        let c = random_case(&mut rng, &data);
        let input = |skinning| PoseInput {
            euler: t3(&c.euler, 1, &device).cast(DType::F32),
            skeleton_corrective: None,
            vertex_offset: None,
            skinning_weights: None,
            root: RootMode::Rest,
            skinning,
        };
        let a = pose_hand(&rig, input(Kernels::Tensor));
        let b = pose_hand(&rig, input(Kernels::Host));
        assert!(b.host_skinning.is_none());
        for (x, y) in host(a.vertices).iter().zip(&host(b.vertices)) {
            assert!((x - y).abs() < 1e-3, "{x} vs {y}");
        }
    }

    /// Given skinning weights: outputs equal the f64 reference run on a rig
    /// holding those weights, and their gradient equals central differences.
    #[test]
    fn given_skinning_weights_match_the_reference_and_finite_differences() {
        let device = device();
        let data = random_reference_rig(31, 30);
        let rig = Rig::new(&data, &device, DType::F64).unwrap();
        let mut rng = SplitMix64::new(41);
        let c = random_case(&mut rng, &data);
        let nj = data.parents.len();
        let weights: Vec<f64> = (0..data.template_vertices.len())
            .flat_map(|_| {
                let row: Vec<f64> = (0..nj).map(|_| rng.uniform(0.0, 1.0)).collect();
                let total: f64 = row.iter().sum();
                row.into_iter().map(move |w| w / total)
            })
            .collect();
        let reference = |w: &[f64]| {
            let mut d2 = data.clone();
            d2.skinning_weights = w.to_vec();
            run_reference(&d2, &c, Mode::Aligned).1
        };
        let nv = data.template_vertices.len();
        let w_t = Tensor::<3>::from_data(
            TensorData::new(weights.clone(), [1, nv, nj]),
            (&device, DType::F64),
        )
        .require_grad();
        let out = pose_hand(
            &rig,
            PoseInput {
                euler: t3(&c.euler, 1, &device),
                skeleton_corrective: Some(t3(&c.ds, 1, &device)),
                vertex_offset: Some(t3(&c.offset, 1, &device)),
                skinning_weights: Some(w_t.clone()),
                root: RootMode::Aligned {
                    target_joints: t3(&c.target, 1, &device),
                    joint_weights: None,
                },
                skinning: Kernels::Tensor,
            },
        );
        let v_ref = reference(&weights);
        let v = host(out.vertices.clone());
        for (a, b) in v.iter().zip(&v_ref) {
            assert!((a - b).abs() < 1e-9, "vertex {a} vs {b}");
        }
        let rv: Vec<f64> = v_ref.iter().map(|_| rng.uniform(-1.0, 1.0)).collect();
        let rv_t = Tensor::<3>::from_data(
            TensorData::new(rv.clone(), [1, nv, 3]),
            (&device, DType::F64),
        );
        let grads = (out.vertices * rv_t).sum().backward();
        let g = w_t.grad(&grads).unwrap().try_into_vec_as::<f64>().unwrap();
        let h = 1e-6;
        for k in (0..weights.len()).step_by(5) {
            let bump = |d: f64| {
                let mut w = weights.clone();
                w[k] += d;
                reference(&w)
                    .iter()
                    .zip(&rv)
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
            };
            let fd = (bump(h) - bump(-h)) / (2.0 * h);
            assert!(
                (g[k] - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                "weight {k}: {} vs {fd}",
                g[k]
            );
        }
    }

    #[test]
    fn rest_pose_vertices_are_the_zero_pose_of_the_refined_model() {
        let device = Device::flex();
        let data = random_reference_rig(13, 60);
        let rig = Rig::new(&data, &device, DType::F64).unwrap();
        let mut rng = SplitMix64::new(8);
        let c = random_case(&mut rng, &data);
        let (e, d, o) = (
            t3(&c.euler, 1, &device),
            t3(&c.ds, 1, &device),
            t3(&c.offset, 1, &device),
        );
        let out = pose_hand(
            &rig,
            PoseInput {
                euler: e,
                skeleton_corrective: Some(d),
                vertex_offset: Some(o),
                skinning_weights: None,
                root: RootMode::Aligned {
                    target_joints: t3(&c.target, 1, &device),
                    joint_weights: None,
                },
                skinning: Kernels::Tensor,
            },
        );
        let zero = vec![[0.0; 3]; 22];
        let reference = pose_hand_f64(&data, &zero, &c.ds, Some(&c.offset), &RootF64::Rest);
        let got = host(out.rest_pose_vertices(&rig));
        for (a, b) in got.iter().zip(reference.vertices.iter().flatten()) {
            assert!((a - b).abs() < 1e-9, "LBS(0, S*, M*): {a} vs {b}");
        }
        let rest_j = host(out.rest_joints());
        for (a, b) in rest_j.iter().zip(reference.joints.iter().flatten()) {
            assert!((a - b).abs() < 1e-9, "rest joints: {a} vs {b}");
        }
    }

    #[test]
    fn theta_gradients_are_finite_and_reach_the_dofs() {
        let device = device();
        let data = random_reference_rig(2, 30);
        let rig = Rig::new(&data, &device, DType::F64).unwrap();
        let theta = Tensor::<2>::from_data(
            TensorData::new(vec![0.1f64; 28], [1, 28]),
            (&device, DType::F64),
        )
        .require_grad();
        let out = pose_hand(
            &rig,
            PoseInput {
                euler: euler_from_theta(theta.clone()),
                skeleton_corrective: None,
                vertex_offset: None,
                skinning_weights: None,
                root: RootMode::Identity,
                skinning: Kernels::Tensor,
            },
        );
        let g = out.vertices.sum().backward();
        let gt = theta.grad(&g).unwrap().try_into_vec_as::<f64>().unwrap();
        assert_eq!(gt.len(), 28);
        assert!(gt.iter().all(|v| v.is_finite()));
        assert!(
            gt.iter().filter(|v| v.abs() > 1e-9).count() > 20,
            "most DOFs move some vertex: {gt:?}"
        );
    }
}
