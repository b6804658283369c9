//! Typed loss configuration (serde). Defaults = the authors' reference code;
//! the paper's variants are selectable per term.

use serde::{Deserialize, Serialize};

use crate::LossError;
use crate::skeleton::{DHM_FINGERTIP_BONES, DHM_PALM_JOINTS};

/// Whether a loss term is computed and added to the total (ablations).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Term {
    /// Computed and added with its weight.
    #[default]
    Enabled,
    /// Not computed (the paper's "without L_pose / L_depth / L_penet" ablations).
    Disabled,
}

impl Term {
    /// `true` for [`Term::Enabled`].
    pub fn is_enabled(self) -> bool {
        self == Term::Enabled
    }
}

/// Reduction of the pose loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PoseReduction {
    /// Reference code: `mean(|p - p*| * valid)` over all `B*J*3` entries
    /// (invalid entries count in the denominator).
    #[default]
    Reference,
    /// Paper: `1/J sum_j valid_j ||p_j - p*_j||_1` per sample, mean over the
    /// batch. Invalid joints contribute 0 and still count in `J`, so this is
    /// exactly 3x the reference value.
    Paper,
}

/// Reduction of the depth-map loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DepthReduction {
    /// Reference code: masked Smooth-L1 averaged over views, then mean over
    /// all `B*H*W` pixels (i.e. sum / (B*C*H*W); background counts).
    #[default]
    Reference,
    /// Mean over the masked (foreground in both maps) pixels only; 0 if no
    /// pixel is masked.
    MaskedMean,
}

/// Where the `K` spheres sit along a bone (parent at 0, child at 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SpherePlacement {
    /// Reference code: `t = k / K`, `k = 0..K` (0, 0.1, ..., 0.9 for K = 10;
    /// the child joint itself carries no sphere of this bone).
    #[default]
    Reference,
    /// Paper: `t = k / (K - 1)` (linspace(0, 1, K), both ends included).
    Paper,
}

/// Per-fingertip reduction `g(t)` of the non-rigid penetration term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum NonRigidReduction {
    /// Reference code: `|mean_{k >= k0} (d_k - r_k)|`.
    #[default]
    AbsMean,
    /// Paper: `sum_{k >= k0} |d_k - r_k|`.
    SumAbs,
}

/// How the palm joints' vertices form skins for the non-rigid term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PalmSkin {
    /// Reference code: one skin per palm joint (`thumb1`, `wrist`), the term
    /// averaged over (skins x fingertips).
    #[default]
    PerJoint,
    /// One skin: the union of the palm joints' vertices (with
    /// `palm_joints = [21]` this is the paper's "vertices dominated by the
    /// palm").
    Union,
}

/// Norm of the per-vertex Laplacian vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LaplacianNorm {
    /// Reference code: `|(Lx)_i|^2`.
    #[default]
    Squared,
    /// Paper (written without the square): `|(Lx)_i|`, with gradient 0 where
    /// `(Lx)_i = 0`.
    L2,
}

/// Which mesh the Laplacian regulariser smooths.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LaplacianTarget {
    /// Reference code and paper: the output mesh `m` (posed vertices). It
    /// also penalises the template's own detail, which the correctives can
    /// cancel.
    #[default]
    PosedMesh,
    /// The per-vertex correctives `dM = M* - M` (rest pose, identity plus
    /// pose corrective): smooth corrections, the template's detail kept.
    /// Zero when every vertex corrective is off.
    VertexCorrective,
}

/// Pose loss settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseLossConfig {
    /// On/off. Default: enabled.
    pub term: Term,
    /// Weight in the total. Default: 1.
    pub weight: f64,
    /// Default: [`PoseReduction::Reference`].
    pub reduction: PoseReduction,
}

impl Default for PoseLossConfig {
    fn default() -> Self {
        Self {
            term: Term::Enabled,
            weight: 1.0,
            reduction: PoseReduction::Reference,
        }
    }
}

/// Depth-map loss settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthLossConfig {
    /// On/off. Default: enabled.
    pub term: Term,
    /// Weight in the total. Default: 1.
    pub weight: f64,
    /// Smooth-L1 transition point (mm). Default: 1 (PyTorch's default beta,
    /// as used by the reference).
    pub beta_mm: f64,
    /// Default: [`DepthReduction::Reference`].
    pub reduction: DepthReduction,
}

impl Default for DepthLossConfig {
    fn default() -> Self {
        Self {
            term: Term::Enabled,
            weight: 1.0,
            beta_mm: 1.0,
            reduction: DepthReduction::Reference,
        }
    }
}

/// Penetration loss settings: `weight * (rigid_weight * L_r + non_rigid_weight * L_nr)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PenetrationLossConfig {
    /// On/off. Default: enabled.
    pub term: Term,
    /// Weight of `L_penet` in the total. Default: 1.
    pub weight: f64,
    /// Weight of the rigid term inside `L_penet`. Default: 1.
    pub rigid_weight: f64,
    /// `lambda_nr`, weight of the non-rigid term inside `L_penet`. Default: 5.
    pub non_rigid_weight: f64,
    /// Spheres per bone `K`. Default: 10 (reference step 0.1; paper K = 10).
    pub spheres_per_bone: usize,
    /// Default: [`SpherePlacement::Reference`].
    pub sphere_placement: SpherePlacement,
    /// Default: [`NonRigidReduction::AbsMean`].
    pub non_rigid_reduction: NonRigidReduction,
    /// Segmentation labels forming the palm skin(s). Default: `[3, 21]`
    /// (`thumb1`, `wrist`).
    pub palm_joints: Vec<usize>,
    /// Default: [`PalmSkin::PerJoint`].
    pub palm_skin: PalmSkin,
    /// `[parent, child]` bones whose spheres are tested against the palm.
    /// Default: the distal bones of index, middle, ring, pinky
    /// (`[[6,5],[10,9],[14,13],[18,17]]`).
    pub fingertip_bones: Vec<[usize; 2]>,
}

impl Default for PenetrationLossConfig {
    fn default() -> Self {
        Self {
            term: Term::Enabled,
            weight: 1.0,
            rigid_weight: 1.0,
            non_rigid_weight: 5.0,
            spheres_per_bone: 10,
            sphere_placement: SpherePlacement::Reference,
            non_rigid_reduction: NonRigidReduction::AbsMean,
            palm_joints: DHM_PALM_JOINTS.to_vec(),
            palm_skin: PalmSkin::PerJoint,
            fingertip_bones: DHM_FINGERTIP_BONES.to_vec(),
        }
    }
}

impl PenetrationLossConfig {
    /// The paper's variant: spheres with both ends included, `g(t)` as a sum
    /// of absolute differences, one palm skin of the wrist's vertices.
    pub fn paper() -> Self {
        Self {
            sphere_placement: SpherePlacement::Paper,
            non_rigid_reduction: NonRigidReduction::SumAbs,
            palm_joints: vec![crate::skeleton::joint::WRIST],
            palm_skin: PalmSkin::Union,
            ..Self::default()
        }
    }

    /// Checks value ranges (joint ids are checked against the skeleton by
    /// `PenetrationLoss::new`).
    pub fn validate(&self) -> Result<(), LossError> {
        let min_spheres = match self.sphere_placement {
            SpherePlacement::Reference => 1,
            SpherePlacement::Paper => 2,
        };
        if self.spheres_per_bone < min_spheres {
            return Err(LossError::InvalidConfig {
                field: "penetration.spheres_per_bone",
                value: self.spheres_per_bone.to_string(),
                reason: "needs >= 1 sphere (>= 2 with the paper placement)",
            });
        }
        check_weight("penetration.weight", self.weight)?;
        check_weight("penetration.rigid_weight", self.rigid_weight)?;
        check_weight("penetration.non_rigid_weight", self.non_rigid_weight)?;
        Ok(())
    }
}

/// Laplacian loss settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LaplacianLossConfig {
    /// On/off. Default: enabled.
    pub term: Term,
    /// `lambda_lap`. Default: 5 (1 during texture fine-tuning).
    pub weight: f64,
    /// Default: [`LaplacianNorm::Squared`].
    pub norm: LaplacianNorm,
    /// Default: [`LaplacianTarget::PosedMesh`] (the reference).
    pub target: LaplacianTarget,
}

impl Default for LaplacianLossConfig {
    fn default() -> Self {
        Self {
            term: Term::Enabled,
            weight: 5.0,
            norm: LaplacianNorm::Squared,
            target: LaplacianTarget::PosedMesh,
        }
    }
}

/// The L2 regulariser of the correctives ([`crate::corrective_l2`]): the
/// supplement's low-resolution model. Off by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CorrectiveL2Config {
    /// On/off. Default: disabled.
    pub term: Term,
    /// Weight (per mm^2). Default: 0.01.
    pub weight: f64,
}

impl Default for CorrectiveL2Config {
    fn default() -> Self {
        Self {
            term: Term::Disabled,
            weight: 0.01,
        }
    }
}

/// All DeepHandMesh training losses:
/// `L = w_pose L_pose + w_depth L_depth + w_penet L_penet + lambda_lap L_lap`
/// (`+ w_l2 L_l2` when the correctives' L2 regulariser is on).
/// The default is the reference code (weights 1, 1, 1, 5; `lambda_nr = 5`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct LossConfig {
    /// Pose loss.
    pub pose: PoseLossConfig,
    /// Depth-map loss.
    pub depth: DepthLossConfig,
    /// Penetration loss (rigid + non-rigid).
    pub penetration: PenetrationLossConfig,
    /// Laplacian regulariser.
    pub laplacian: LaplacianLossConfig,
    /// L2 regulariser of the correctives (off unless asked for).
    pub corrective_l2: CorrectiveL2Config,
}

impl LossConfig {
    /// Every term in its paper variant (weights unchanged).
    pub fn paper() -> Self {
        Self {
            pose: PoseLossConfig {
                reduction: PoseReduction::Paper,
                ..Default::default()
            },
            depth: DepthLossConfig::default(),
            penetration: PenetrationLossConfig::paper(),
            laplacian: LaplacianLossConfig {
                norm: LaplacianNorm::L2,
                ..Default::default()
            },
            corrective_l2: CorrectiveL2Config::default(),
        }
    }

    /// Checks value ranges of every term.
    pub fn validate(&self) -> Result<(), LossError> {
        check_weight("pose.weight", self.pose.weight)?;
        check_weight("depth.weight", self.depth.weight)?;
        if !(self.depth.beta_mm.is_finite() && self.depth.beta_mm > 0.0) {
            return Err(LossError::InvalidConfig {
                field: "depth.beta_mm",
                value: self.depth.beta_mm.to_string(),
                reason: "must be finite and > 0",
            });
        }
        self.penetration.validate()?;
        check_weight("laplacian.weight", self.laplacian.weight)?;
        check_weight("corrective_l2.weight", self.corrective_l2.weight)?;
        Ok(())
    }
}

fn check_weight(field: &'static str, weight: f64) -> Result<(), LossError> {
    if weight.is_finite() && weight >= 0.0 {
        Ok(())
    } else {
        Err(LossError::InvalidConfig {
            field,
            value: weight.to_string(),
            reason: "must be finite and >= 0",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_reference_code() {
        let c = LossConfig::default();
        assert_eq!(c.pose.weight, 1.0);
        assert_eq!(c.depth.beta_mm, 1.0);
        assert_eq!(c.penetration.non_rigid_weight, 5.0);
        assert_eq!(c.penetration.spheres_per_bone, 10);
        assert_eq!(c.penetration.palm_joints, vec![3, 21]);
        assert_eq!(c.laplacian.weight, 5.0);
        assert_eq!(c.laplacian.norm, LaplacianNorm::Squared);
        c.validate().unwrap();
        LossConfig::paper().validate().unwrap();
    }

    #[test]
    fn serde_round_trip_and_partial_files() {
        let c = LossConfig::paper();
        let text = serde_json::to_string_pretty(&c).unwrap();
        let back: LossConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, c);
        // Missing fields take the defaults; enums are snake_case.
        let partial: LossConfig =
            serde_json::from_str(r#"{"depth": {"term": "disabled"}, "laplacian": {"norm": "l2"}}"#)
                .unwrap();
        assert_eq!(partial.depth.term, Term::Disabled);
        assert_eq!(partial.depth.weight, 1.0);
        assert_eq!(partial.laplacian.norm, LaplacianNorm::L2);
        assert!(serde_json::from_str::<LossConfig>(r#"{"pose": {"wieght": 2}}"#).is_err());
    }

    #[test]
    fn invalid_values_are_errors() {
        let mut c = LossConfig::default();
        c.penetration.spheres_per_bone = 0;
        assert!(matches!(
            c.validate(),
            Err(LossError::InvalidConfig {
                field: "penetration.spheres_per_bone",
                ..
            })
        ));
        let mut c = LossConfig::default();
        c.depth.beta_mm = 0.0;
        assert!(c.validate().is_err());
        let mut c = LossConfig::default();
        c.laplacian.weight = f64::NAN;
        assert!(c.validate().is_err());
    }
}
