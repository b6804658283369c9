//! The total DeepHandMesh training loss and a host-side summary of the
//! non-image terms.

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::LossError;
use crate::config::{LaplacianTarget, LossConfig};
use crate::corrective_l2::{CorrectiveInputs, corrective_l2};
use crate::depth::{depth_loss, depth_loss_from_pixel_sum};
use crate::laplacian::{UniformLaplacian, laplacian_loss};
use crate::ops::host_f64;
use crate::penetration::{PenetrationLoss, PenetrationTerms};
use crate::pose::pose_loss;

/// Ground-truth joints for the pose loss.
#[derive(Debug, Clone)]
pub struct PoseTarget {
    /// `[B, J, 3]` ground-truth joints (mm).
    pub joints: Tensor<3>,
    /// `[B, J]` validity (1 annotated, 0 missing).
    pub valid: Tensor<2>,
}

/// What the depth loss reads: the two depth maps, or the per-pixel sum
/// already formed by the renderer's host pass.
#[derive(Debug, Clone)]
pub enum DepthTarget {
    /// Rendered and ground-truth maps; the loss is formed with tensor ops
    /// ([`crate::depth_loss`]).
    Maps {
        /// `[B, C, H, W]` rendered depth (mm, 0 = background).
        rendered: Tensor<4>,
        /// `[B, C, H, W]` ground-truth depth (mm, 0 = no depth).
        target: Tensor<4>,
    },
    /// `Σ smooth_l1(D - D*)` (with the config's `beta_mm`) over the masked
    /// pixels, formed elsewhere ([`crate::depth_loss_from_pixel_sum`]).
    PixelSum {
        /// `[1]` the sum, differentiable w.r.t. the vertices.
        sum: Tensor<1>,
        /// Pixels where both maps are non-zero.
        masked: usize,
        /// All pixels, `B*C*H*W`.
        pixels: usize,
    },
}

/// Everything the losses read for one batch.
#[derive(Debug, Clone)]
pub struct LossInputs {
    /// `[B, J, 3]` posed (forward-kinematics) joints.
    pub joints: Tensor<3>,
    /// `[B, V, 3]` posed output mesh.
    pub verts: Tensor<3>,
    /// `[B, J, 3]` refined rest skeleton (read detached, for the radii).
    pub rest_joints: Tensor<3>,
    /// `[B, V, 3]` refined rest mesh (read detached, for the radii).
    pub rest_verts: Tensor<3>,
    /// Needed when the pose term is enabled.
    pub pose: Option<PoseTarget>,
    /// Needed when the depth term is enabled.
    pub depth: Option<DepthTarget>,
    /// `[B, V, 3]` per-vertex correctives `dM = M* - M` (rest pose); needed
    /// when the Laplacian smooths [`LaplacianTarget::VertexCorrective`].
    pub vertex_corrective: Option<Tensor<3>>,
    /// The decoder's correctives; needed when their L2 regulariser is on.
    pub correctives: Option<CorrectiveInputs>,
}

/// Each term of one batch (unweighted, `[1]`), `None` when disabled, and the
/// weighted total.
#[derive(Debug, Clone)]
pub struct LossTerms {
    /// `L_pose`.
    pub pose: Option<Tensor<1>>,
    /// `L_depth`.
    pub depth: Option<Tensor<1>>,
    /// `L_penet^r`, `L_penet^nr` and `L_penet = 1 r + 5 nr`.
    pub penetration: Option<PenetrationTerms>,
    /// `L_lap` (before `lambda_lap`).
    pub laplacian: Option<Tensor<1>>,
    /// `L_l2` of the correctives (before its weight).
    pub corrective_l2: Option<Tensor<1>>,
    /// `L_tex`, the texture consistency term (before its weight): formed
    /// by the caller from unwrapped textures ([`crate::texture`]) and added
    /// to `total` there; `None` from [`DeepHandMeshLoss::forward`].
    pub texture: Option<Tensor<1>>,
    /// `w_pose L_pose + w_depth L_depth + w_penet L_penet + lambda_lap L_lap
    /// + w_l2 L_l2`.
    pub total: Tensor<1>,
}

/// Host values of [`LossTerms`] (for logs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossValues {
    /// `L_pose`.
    pub pose: Option<f64>,
    /// `L_depth`.
    pub depth: Option<f64>,
    /// `L_penet^r`.
    pub penetration_rigid: Option<f64>,
    /// `L_penet^nr`.
    pub penetration_non_rigid: Option<f64>,
    /// `L_penet`.
    pub penetration: Option<f64>,
    /// `L_lap` (before `lambda_lap`).
    pub laplacian: Option<f64>,
    /// `L_l2` of the correctives (before its weight).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corrective_l2: Option<f64>,
    /// `L_tex` (before its weight).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture: Option<f64>,
    /// Weighted total.
    pub total: f64,
}

fn value(t: &Tensor<1>) -> f64 {
    host_f64(t)[0]
}

impl LossTerms {
    /// Reads every term back to the host.
    pub fn values(&self) -> LossValues {
        LossValues {
            pose: self.pose.as_ref().map(value),
            depth: self.depth.as_ref().map(value),
            penetration_rigid: self.penetration.as_ref().map(|p| value(&p.rigid)),
            penetration_non_rigid: self.penetration.as_ref().map(|p| value(&p.non_rigid)),
            penetration: self.penetration.as_ref().map(|p| value(&p.total)),
            laplacian: self.laplacian.as_ref().map(value),
            corrective_l2: self.corrective_l2.as_ref().map(value),
            texture: self.texture.as_ref().map(value),
            total: value(&self.total),
        }
    }
}

/// Non-image terms of one batch, always all computed (whatever the
/// toggles), for `dhm pose`-style evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NonImageLossValues {
    /// `L_penet^r`.
    pub penetration_rigid: f64,
    /// `L_penet^nr`.
    pub penetration_non_rigid: f64,
    /// `L_penet = rigid_weight * r + non_rigid_weight * nr`.
    pub penetration: f64,
    /// `L_lap` (before `lambda_lap`).
    pub laplacian: f64,
    /// `L_pose`, when ground-truth joints were given.
    pub pose: Option<f64>,
}

/// All DeepHandMesh losses, set up once per hand model.
#[derive(Debug, Clone)]
pub struct DeepHandMeshLoss {
    config: LossConfig,
    penetration: PenetrationLoss,
    laplacian: UniformLaplacian,
}

impl DeepHandMeshLoss {
    /// Builds the penetration and Laplacian operators.
    ///
    /// - `parents`: one entry per joint (`None` = root)
    /// - `segmentation`: argmax skinning-weight joint of each of the `V` vertices
    /// - `faces`: triangles (vertex ids `< V`)
    pub fn new(
        parents: &[Option<usize>],
        segmentation: &[usize],
        faces: &[[u32; 3]],
        config: &LossConfig,
    ) -> Result<Self, LossError> {
        config.validate()?;
        Ok(Self {
            config: config.clone(),
            penetration: PenetrationLoss::new(parents, segmentation, &config.penetration)?,
            laplacian: UniformLaplacian::new(segmentation.len(), faces)?,
        })
    }

    /// The config.
    pub fn config(&self) -> &LossConfig {
        &self.config
    }

    /// The penetration operator.
    pub fn penetration(&self) -> &PenetrationLoss {
        &self.penetration
    }

    /// The Laplacian operator.
    pub fn laplacian(&self) -> &UniformLaplacian {
        &self.laplacian
    }

    /// Every enabled term and the weighted total. Errors if an enabled term's
    /// inputs are missing.
    ///
    /// # Shapes
    /// See [`LossInputs`]; all terms and the total are `[1]`.
    pub fn forward(&self, inputs: LossInputs) -> Result<LossTerms, LossError> {
        let c = &self.config;
        let pose = match (c.pose.term.is_enabled(), inputs.pose) {
            (false, _) => None,
            (true, None) => return Err(LossError::MissingInput { term: "pose" }),
            (true, Some(target)) => Some(pose_loss(
                inputs.joints.clone(),
                target.joints,
                target.valid,
                c.pose.reduction,
            )),
        };
        let depth = match (c.depth.term.is_enabled(), inputs.depth) {
            (false, _) => None,
            (true, None) => return Err(LossError::MissingInput { term: "depth" }),
            (true, Some(DepthTarget::Maps { rendered, target })) => Some(depth_loss(
                rendered,
                target,
                c.depth.beta_mm,
                c.depth.reduction,
            )),
            (
                true,
                Some(DepthTarget::PixelSum {
                    sum,
                    masked,
                    pixels,
                }),
            ) => Some(depth_loss_from_pixel_sum(
                sum,
                masked,
                pixels,
                c.depth.reduction,
            )),
        };
        let penetration = c.penetration.term.is_enabled().then(|| {
            self.penetration.forward(
                &inputs.rest_joints,
                &inputs.rest_verts,
                inputs.joints.clone(),
                inputs.verts.clone(),
            )
        });
        let laplacian = match (c.laplacian.term.is_enabled(), c.laplacian.target) {
            (false, _) => None,
            (true, LaplacianTarget::PosedMesh) => Some(laplacian_loss(
                &self.laplacian,
                inputs.verts.clone(),
                c.laplacian.norm,
            )),
            (true, LaplacianTarget::VertexCorrective) => match inputs.vertex_corrective {
                None => {
                    return Err(LossError::MissingInput {
                        term: "laplacian (vertex corrective)",
                    });
                }
                Some(d) => Some(laplacian_loss(&self.laplacian, d, c.laplacian.norm)),
            },
        };
        let l2 = match (c.corrective_l2.term.is_enabled(), &inputs.correctives) {
            (false, _) => None,
            (true, None) => {
                return Err(LossError::MissingInput {
                    term: "corrective_l2",
                });
            }
            (true, Some(d)) => corrective_l2(d),
        };

        // Zero connected to the graph, so `total` is valid with every term off.
        let mut total = inputs.joints.sum().mul_scalar(0.0) + inputs.verts.sum().mul_scalar(0.0);
        if let Some(p) = &pose {
            total = total + p.clone().mul_scalar(c.pose.weight);
        }
        if let Some(d) = &depth {
            total = total + d.clone().mul_scalar(c.depth.weight);
        }
        if let Some(p) = &penetration {
            total = total + p.total.clone().mul_scalar(c.penetration.weight);
        }
        if let Some(l) = &laplacian {
            total = total + l.clone().mul_scalar(c.laplacian.weight);
        }
        if let Some(l) = &l2 {
            total = total + l.clone().mul_scalar(c.corrective_l2.weight);
        }
        Ok(LossTerms {
            pose,
            depth,
            penetration,
            laplacian,
            corrective_l2: l2,
            texture: None,
            total,
        })
    }

    /// All non-image terms of one batch as host scalars: rigid, non-rigid and
    /// total penetration, Laplacian (config's norm, of the posed mesh
    /// whatever the config's target), and the pose loss when
    /// `pose` is given. Computed whatever the config's toggles say.
    ///
    /// # Shapes
    /// - `joints`, `rest_joints`: `[B, J, 3]`; `verts`, `rest_verts`: `[B, V, 3]`
    pub fn non_image_terms(
        &self,
        joints: &Tensor<3>,
        verts: &Tensor<3>,
        rest_joints: &Tensor<3>,
        rest_verts: &Tensor<3>,
        pose: Option<&PoseTarget>,
    ) -> NonImageLossValues {
        let joints = joints.clone().detach();
        let verts = verts.clone().detach();
        let p = self
            .penetration
            .forward(rest_joints, rest_verts, joints.clone(), verts.clone());
        let lap = laplacian_loss(&self.laplacian, verts, self.config.laplacian.norm);
        NonImageLossValues {
            penetration_rigid: value(&p.rigid),
            penetration_non_rigid: value(&p.non_rigid),
            penetration: value(&p.total),
            laplacian: value(&lap),
            pose: pose.map(|t| {
                value(&pose_loss(
                    joints,
                    t.joints.clone(),
                    t.valid.clone(),
                    self.config.pose.reduction,
                ))
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{LaplacianNorm, PenetrationLossConfig, Term};
    use crate::test_util::{Rng, check_gradient, scalar, tensor};

    /// Finger (0 -> 1 -> 2) over a palm patch of 3 x 3 vertices plus a ring
    /// of finger vertices; faces fan the patch.
    struct Toy {
        loss: DeepHandMeshLoss,
        verts: Vec<f64>,
        rest_joints: Vec<f64>,
        posed_joints: Vec<f64>,
        v: usize,
    }

    fn toy(config: LossConfig) -> Toy {
        let parents = [None, Some(0), Some(1)];
        let mut verts = Vec::new();
        let mut segmentation = Vec::new();
        for i in 0..3 {
            for j in 0..3 {
                verts.extend([8.0 + 2.0 * i as f64, -2.0 + 2.0 * j as f64, 0.0]);
                segmentation.push(0);
            }
        }
        for x in [0.0, 5.0, 10.0, 15.0, 20.0] {
            verts.extend([x, 0.0, 12.0, x, 0.0, 8.0]);
            segmentation.extend([1, 2]);
        }
        let v = segmentation.len();
        let faces = [
            [0, 1, 4],
            [0, 4, 3],
            [1, 2, 5],
            [1, 5, 4],
            [3, 4, 7],
            [3, 7, 6],
            [4, 5, 8],
            [4, 8, 7],
            [9, 10, 11],
        ];
        let config = LossConfig {
            penetration: PenetrationLossConfig {
                spheres_per_bone: 4,
                palm_joints: vec![0],
                fingertip_bones: vec![[1, 2]],
                ..config.penetration
            },
            ..config
        };
        let loss = DeepHandMeshLoss::new(&parents, &segmentation, &faces, &config).unwrap();
        Toy {
            loss,
            verts,
            rest_joints: vec![0.0, 0.0, 10.0, 10.0, 0.0, 10.0, 20.0, 0.0, 10.0],
            posed_joints: vec![0.0, 0.0, 10.0, 10.3, 0.2, 5.5, 9.6, -0.3, -6.0],
            v,
        }
    }

    fn inputs(t: &Toy, joints: Tensor<3>, with_targets: bool) -> LossInputs {
        let mut rng = Rng::new(30);
        let depth = with_targets.then(|| DepthTarget::Maps {
            rendered: tensor(&rng.vec(8, 400.0, 410.0), [1, 2, 2, 2]),
            target: tensor(&rng.vec(8, 400.0, 410.0), [1, 2, 2, 2]),
        });
        let pose = with_targets.then(|| PoseTarget {
            joints: tensor(&rng.vec(9, -5.0, 15.0), [1, 3, 3]),
            valid: tensor(&[1.0, 0.0, 1.0], [1, 3]),
        });
        LossInputs {
            joints,
            verts: tensor(&t.verts, [1, t.v, 3]),
            rest_joints: tensor(&t.rest_joints, [1, 3, 3]),
            rest_verts: tensor(&t.verts, [1, t.v, 3]),
            pose,
            depth,
            vertex_corrective: None,
            correctives: None,
        }
    }

    #[test]
    fn total_is_the_weighted_sum_of_terms() {
        let t = toy(LossConfig::default());
        let terms = t
            .loss
            .forward(inputs(&t, tensor(&t.posed_joints, [1, 3, 3]), true))
            .unwrap();
        let v = terms.values();
        let expected = v.pose.unwrap()
            + v.depth.unwrap()
            + v.penetration_rigid.unwrap()
            + 5.0 * v.penetration_non_rigid.unwrap()
            + 5.0 * v.laplacian.unwrap();
        assert!((v.total - expected).abs() < 1e-12, "{v:?}");
        assert!(v.penetration_non_rigid.unwrap() > 0.0 && v.laplacian.unwrap() > 0.0);
        assert!(
            (v.penetration.unwrap()
                - (v.penetration_rigid.unwrap() + 5.0 * v.penetration_non_rigid.unwrap()))
            .abs()
                < 1e-12
        );
        // Host summary agrees with the tensor terms.
        let pose = inputs(&t, tensor(&t.posed_joints, [1, 3, 3]), true)
            .pose
            .unwrap();
        let n = t.loss.non_image_terms(
            &tensor(&t.posed_joints, [1, 3, 3]),
            &tensor(&t.verts, [1, t.v, 3]),
            &tensor(&t.rest_joints, [1, 3, 3]),
            &tensor(&t.verts, [1, t.v, 3]),
            Some(&pose),
        );
        assert_eq!(n.penetration_rigid, v.penetration_rigid.unwrap());
        assert_eq!(n.penetration_non_rigid, v.penetration_non_rigid.unwrap());
        assert_eq!(n.laplacian, v.laplacian.unwrap());
        assert_eq!(n.pose, v.pose);
        let json = serde_json::to_string(&n).unwrap();
        // serde_json's default float parsing may differ in the last ulp.
        let back: NonImageLossValues = serde_json::from_str(&json).unwrap();
        assert!((back.penetration - n.penetration).abs() < 1e-12);
        assert_eq!(back.pose.is_some(), n.pose.is_some());
    }

    #[test]
    fn ablation_toggles_and_missing_inputs() {
        let mut config = LossConfig::default();
        config.pose.term = Term::Disabled;
        config.depth.term = Term::Disabled;
        config.penetration.term = Term::Disabled;
        let t = toy(config);
        // Disabled terms need no targets and are None.
        let terms = t
            .loss
            .forward(inputs(&t, tensor(&t.posed_joints, [1, 3, 3]), false))
            .unwrap();
        assert!(terms.pose.is_none() && terms.depth.is_none() && terms.penetration.is_none());
        let v = terms.values();
        assert!((v.total - 5.0 * v.laplacian.unwrap()).abs() < 1e-12);
        // Enabled pose term without targets is an error.
        let t = toy(LossConfig::default());
        assert_eq!(
            t.loss
                .forward(inputs(&t, tensor(&t.posed_joints, [1, 3, 3]), false))
                .err(),
            Some(LossError::MissingInput { term: "pose" })
        );
    }

    #[test]
    fn laplacian_of_the_vertex_corrective() {
        let mut config = LossConfig::default();
        config.pose.term = Term::Disabled;
        config.depth.term = Term::Disabled;
        config.penetration.term = Term::Disabled;
        config.laplacian.target = LaplacianTarget::VertexCorrective;
        let t = toy(config);
        let joints = tensor(&t.posed_joints, [1, 3, 3]);
        // Without the corrective the term cannot be formed.
        assert_eq!(
            t.loss.forward(inputs(&t, joints.clone(), false)).err(),
            Some(LossError::MissingInput {
                term: "laplacian (vertex corrective)"
            })
        );
        // A corrective that is the posed mesh itself gives the reference
        // value; a constant shift of every vertex has zero Laplacian.
        let mut with = inputs(&t, joints.clone(), false);
        with.vertex_corrective = Some(tensor(&t.verts, [1, t.v, 3]));
        let own = t.loss.forward(with).unwrap().values().laplacian.unwrap();
        let reference = scalar(laplacian_loss(
            t.loss.laplacian(),
            tensor(&t.verts, [1, t.v, 3]),
            LaplacianNorm::Squared,
        ));
        assert!(
            own > 0.0 && (own - reference).abs() < 1e-12,
            "{own} vs {reference}"
        );
        let mut shifted = inputs(&t, joints, false);
        let shift: Vec<f64> = (0..t.v).flat_map(|_| [3.0, -1.0, 2.0]).collect();
        shifted.vertex_corrective = Some(tensor(&shift, [1, t.v, 3]));
        let v = t.loss.forward(shifted).unwrap().values();
        assert!(v.laplacian.unwrap().abs() < 1e-12, "{v:?}");
    }

    #[test]
    fn corrective_l2_adds_with_its_weight_and_needs_the_correctives() {
        let mut config = LossConfig::default();
        config.pose.term = Term::Disabled;
        config.depth.term = Term::Disabled;
        let without = {
            let t = toy(config.clone());
            t.loss
                .forward(inputs(&t, tensor(&t.posed_joints, [1, 3, 3]), false))
                .unwrap()
                .values()
        };
        assert!(without.corrective_l2.is_none());
        config.corrective_l2.term = Term::Enabled;
        config.corrective_l2.weight = 0.5;
        let t = toy(config);
        let joints = tensor(&t.posed_joints, [1, 3, 3]);
        assert_eq!(
            t.loss.forward(inputs(&t, joints.clone(), false)).err(),
            Some(LossError::MissingInput {
                term: "corrective_l2"
            })
        );
        // dS of 3 joints with lengths^2 4, 0, 0 (mean 4/3) and dM of every
        // vertex (1, 1, 1) (mean 3).
        let mut with = inputs(&t, joints, false);
        let mut skeleton = vec![0.0; 9];
        skeleton[1] = 2.0;
        with.correctives = Some(CorrectiveInputs {
            skeleton: Some(tensor(&skeleton, [1, 3, 3])),
            identity_vertex: Some(tensor(&vec![1.0; 3 * t.v], [1, t.v, 3])),
            pose_vertex: None,
        });
        let v = t.loss.forward(with).unwrap().values();
        let l2 = v.corrective_l2.unwrap();
        assert!((l2 - (4.0 / 3.0 + 3.0)).abs() < 1e-12, "{l2}");
        assert!(
            (v.total - (without.total + 0.5 * l2)).abs() < 1e-12,
            "{v:?}"
        );
    }

    #[test]
    fn f32_inputs_follow_the_f64_values() {
        use burn::tensor::DType;
        let t = toy(LossConfig::default());
        let f64_inputs = inputs(&t, tensor(&t.posed_joints, [1, 3, 3]), true);
        let cast = |x: Tensor<3>| x.cast(DType::F32);
        let f32_inputs = LossInputs {
            joints: cast(f64_inputs.joints.clone()),
            verts: cast(f64_inputs.verts.clone()),
            rest_joints: cast(f64_inputs.rest_joints.clone()),
            rest_verts: cast(f64_inputs.rest_verts.clone()),
            pose: f64_inputs.pose.clone().map(|p| PoseTarget {
                joints: cast(p.joints),
                valid: p.valid.cast(DType::F32),
            }),
            depth: f64_inputs.depth.clone().map(|d| match d {
                DepthTarget::Maps { rendered, target } => DepthTarget::Maps {
                    rendered: rendered.cast(DType::F32),
                    target: target.cast(DType::F32),
                },
                DepthTarget::PixelSum { .. } => unreachable!("the toy uses maps"),
            }),
            vertex_corrective: None,
            correctives: None,
        };
        let a = t.loss.forward(f64_inputs).unwrap();
        let b = t.loss.forward(f32_inputs).unwrap();
        assert_eq!(b.total.dtype(), DType::F32);
        let (a, b) = (a.values(), b.values());
        // f32 rounding: relative tolerance 1e-5.
        assert!(
            (a.total - b.total).abs() <= 1e-5 * a.total.abs(),
            "{a:?} vs {b:?}"
        );
    }

    #[test]
    fn total_gradient_matches_finite_differences() {
        for config in [LossConfig::default(), LossConfig::paper()] {
            let t = toy(config);
            check_gradient(
                &t.posed_joints,
                [1, 3, 3],
                |j| t.loss.forward(inputs(&t, j, true)).unwrap().total,
                1e-6,
                1e-6,
            );
            let total = scalar(
                t.loss
                    .forward(inputs(&t, tensor(&t.posed_joints, [1, 3, 3]), true))
                    .unwrap()
                    .total,
            );
            assert!(total.is_finite() && total > 0.0);
        }
    }
}
