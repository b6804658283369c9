//! Penetration losses: sphere-sphere overlap between non-adjacent bones
//! (rigid) and fingertip spheres sinking into the palm skin (non-rigid).
//!
//! Spheres sit along every `parent -> child` bone. Their radii are the
//! distances from the sphere centres on the refined *rest* skeleton to the
//! closest vertex of the refined rest mesh; they are computed on the host
//! (detached, as in the reference) with [`PointBvh`] queries. Posed centres
//! are interpolated from the posed joints inside the tensor graph.
//!
//! Closest-vertex searches against the posed palm skin run on the host too
//! (index only); the distance is then recomputed in the graph from the
//! gathered vertex, so gradients reach both the sphere centre and that vertex,
//! exactly as `torch.min` over a distance matrix does in the reference.

use burn::tensor::Tensor;
use glam::DVec3;
use rayon::prelude::*;

use crate::LossError;
use crate::config::{NonRigidReduction, PalmSkin, PenetrationLossConfig, SpherePlacement};
use crate::nearest::{NearestPoint, PointBvh};
use crate::ops::{float_like, host_f64, index_like, safe_norm_last};
use crate::skeleton::{Bone, bones_from_parents};

/// Spheres along bones: sphere `s = bone * K + k` sits at
/// `p_parent + t_k (p_child - p_parent)`.
#[derive(Debug, Clone)]
pub struct SphereSet {
    bones: Vec<Bone>,
    spheres_per_bone: usize,
    start: Vec<usize>,
    end: Vec<usize>,
    t: Vec<f64>,
}

impl SphereSet {
    /// `K = spheres_per_bone` spheres on each bone; `t_k = k / K` for
    /// [`SpherePlacement::Reference`], `k / (K - 1)` for
    /// [`SpherePlacement::Paper`] (requires `K >= 2`; `K = 1` gives `t = 0`).
    pub fn new(bones: &[Bone], spheres_per_bone: usize, placement: SpherePlacement) -> Self {
        assert!(
            spheres_per_bone >= 1,
            "SphereSet: spheres_per_bone must be >= 1"
        );
        let k = spheres_per_bone;
        let mut start = Vec::with_capacity(bones.len() * k);
        let mut end = Vec::with_capacity(bones.len() * k);
        let mut t = Vec::with_capacity(bones.len() * k);
        for bone in bones {
            for i in 0..k {
                start.push(bone.parent);
                end.push(bone.child);
                t.push(match placement {
                    SpherePlacement::Reference => i as f64 / k as f64,
                    SpherePlacement::Paper if k > 1 => i as f64 / (k - 1) as f64,
                    SpherePlacement::Paper => 0.0,
                });
            }
        }
        Self {
            bones: bones.to_vec(),
            spheres_per_bone: k,
            start,
            end,
            t,
        }
    }

    /// Number of spheres `S = bones * K`.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether there is no sphere.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Spheres per bone `K`.
    pub fn spheres_per_bone(&self) -> usize {
        self.spheres_per_bone
    }

    /// The bones, in sphere order.
    pub fn bones(&self) -> &[Bone] {
        &self.bones
    }

    /// Interpolation parameter of every sphere.
    pub fn t(&self) -> &[f64] {
        &self.t
    }

    /// Sphere centres from joint positions (differentiable).
    ///
    /// # Shapes
    /// - `joints`: `[B, J, 3]`
    /// - output: `[B, S, 3]`
    pub fn centres(&self, joints: Tensor<3>) -> Tensor<3> {
        let [_, j, c] = joints.dims();
        assert_eq!(
            c,
            3,
            "SphereSet::centres: joints must be [B, J, 3], got {:?}",
            joints.dims()
        );
        let max_joint = self
            .start
            .iter()
            .chain(&self.end)
            .copied()
            .max()
            .unwrap_or(0);
        assert!(
            max_joint < j,
            "SphereSet::centres: joints has J = {j}, bones use joint {max_joint}"
        );
        let s = self.len();
        let start = joints
            .clone()
            .select(1, index_like(to_i64(&self.start), &joints));
        let end = joints
            .clone()
            .select(1, index_like(to_i64(&self.end), &joints));
        let t = float_like(self.t.clone(), [1, s, 1], &joints);
        start.clone() + (end - start) * t
    }

    /// Host version of [`Self::centres`] for one sample (`joints`: `J` points).
    pub fn centres_host(&self, joints: &[DVec3]) -> Vec<DVec3> {
        (0..self.len())
            .map(|s| {
                let a = joints[self.start[s]];
                let b = joints[self.end[s]];
                a + (b - a) * self.t[s]
            })
            .collect()
    }
}

/// Above this many candidate vertices per sphere on average, the radii of
/// samples 1.. come from per-sample trees instead of candidate lists.
const CANDIDATES_PER_SPHERE: usize = 400;

fn to_i64(v: &[usize]) -> Vec<i64> {
    v.iter().map(|&i| i as i64).collect()
}

/// Detached sphere radii of one batch: `values[b * S + s]` (mm).
#[derive(Debug, Clone, PartialEq)]
pub struct SphereRadii {
    /// Batch size `B`.
    pub batch: usize,
    /// `[B * S]` radii, row-major.
    pub values: Vec<f64>,
}

/// Penetration terms of one batch (each `[1]`, unweighted except `total`).
#[derive(Debug, Clone)]
pub struct PenetrationTerms {
    /// `L_penet^r`.
    pub rigid: Tensor<1>,
    /// `L_penet^nr`.
    pub non_rigid: Tensor<1>,
    /// `rigid_weight * rigid + non_rigid_weight * non_rigid` (`1 * r + 5 * nr`).
    pub total: Tensor<1>,
}

/// Per-(sample, skin, fingertip) record of the non-rigid search (host).
#[derive(Debug, Clone, PartialEq)]
pub struct FingertipContact {
    /// Sample.
    pub sample: usize,
    /// Skin index (order of `palm_joints` for [`PalmSkin::PerJoint`], 0 for union).
    pub skin: usize,
    /// Index into the config's `fingertip_bones`.
    pub fingertip: usize,
    /// First sphere (closest to the parent) with `d_k < r_k`, if any.
    pub first_penetrating: Option<usize>,
    /// Closest skin vertex of each sphere (mesh vertex ids), length `K`.
    pub closest_vertex: Vec<usize>,
    /// `d_k` on the host (mm), length `K`.
    pub distance: Vec<f64>,
}

/// The penetration losses, set up once from the skeleton and segmentation.
#[derive(Debug, Clone)]
pub struct PenetrationLoss {
    config: PenetrationLossConfig,
    num_joints: usize,
    num_vertices: usize,
    spheres: SphereSet,
    /// Non-adjacent bone pairs `(a, b)`, `a < b`, indices into the bones.
    bone_pairs: Vec<(usize, usize)>,
    /// Sphere indices of every (pair, k, k') entry: `[P * K * K]` each.
    pair_spheres_a: Vec<usize>,
    pair_spheres_b: Vec<usize>,
    /// Bone index of each configured fingertip bone.
    fingertip_bones: Vec<usize>,
    /// Mesh vertex ids of each palm skin.
    palm_skins: Vec<Vec<usize>>,
}

impl PenetrationLoss {
    /// Validates the skeleton, the segmentation (argmax skinning-weight joint
    /// of every vertex) and the config, and precomputes sphere pairs.
    ///
    /// Bone pairs: every **unordered** pair of distinct bones that share no
    /// joint, as the reference (`make_combination`, `i < j`; it skips
    /// `s1 == s2`, `s1 == e2`, `e1 == s2`). Counting ordered pairs would give
    /// the same average since the per-pair term is symmetric.
    pub fn new(
        parents: &[Option<usize>],
        segmentation: &[usize],
        config: &PenetrationLossConfig,
    ) -> Result<Self, LossError> {
        config.validate()?;
        let bones = bones_from_parents(parents)?;
        let num_joints = parents.len();
        for (vertex, &joint) in segmentation.iter().enumerate() {
            if joint >= num_joints {
                return Err(LossError::SegmentationOutOfRange {
                    vertex,
                    joint,
                    num_joints,
                });
            }
        }
        let k = config.spheres_per_bone;
        let spheres = SphereSet::new(&bones, k, config.sphere_placement);

        let mut bone_pairs = Vec::new();
        for a in 0..bones.len() {
            for b in a + 1..bones.len() {
                if !bones[a].shares_joint_with(&bones[b]) {
                    bone_pairs.push((a, b));
                }
            }
        }
        let mut pair_spheres_a = Vec::with_capacity(bone_pairs.len() * k * k);
        let mut pair_spheres_b = Vec::with_capacity(bone_pairs.len() * k * k);
        for &(a, b) in &bone_pairs {
            for i in 0..k {
                for j in 0..k {
                    pair_spheres_a.push(a * k + i);
                    pair_spheres_b.push(b * k + j);
                }
            }
        }

        let mut fingertip_bones = Vec::with_capacity(config.fingertip_bones.len());
        for &[parent, child] in &config.fingertip_bones {
            for joint in [parent, child] {
                if joint >= num_joints {
                    return Err(LossError::ConfigJointOutOfRange {
                        field: "penetration.fingertip_bones",
                        joint,
                        num_joints,
                    });
                }
            }
            let index = bones
                .iter()
                .position(|bone| bone.parent == parent && bone.child == child)
                .ok_or(LossError::NotABone {
                    parent,
                    child,
                    actual: parents[child],
                })?;
            fingertip_bones.push(index);
        }

        let mut per_joint = Vec::with_capacity(config.palm_joints.len());
        for &joint in &config.palm_joints {
            if joint >= num_joints {
                return Err(LossError::ConfigJointOutOfRange {
                    field: "penetration.palm_joints",
                    joint,
                    num_joints,
                });
            }
            let skin: Vec<usize> = (0..segmentation.len())
                .filter(|&v| segmentation[v] == joint)
                .collect();
            if skin.is_empty() {
                return Err(LossError::EmptyPalmSkin { joint });
            }
            per_joint.push(skin);
        }
        let palm_skins = match config.palm_skin {
            PalmSkin::PerJoint => per_joint,
            PalmSkin::Union => {
                let mut all: Vec<usize> = per_joint.into_iter().flatten().collect();
                all.sort_unstable();
                all.dedup();
                if all.is_empty() {
                    Vec::new()
                } else {
                    vec![all]
                }
            }
        };

        Ok(Self {
            config: config.clone(),
            num_joints,
            num_vertices: segmentation.len(),
            spheres,
            bone_pairs,
            pair_spheres_a,
            pair_spheres_b,
            fingertip_bones,
            palm_skins,
        })
    }

    /// The spheres.
    pub fn spheres(&self) -> &SphereSet {
        &self.spheres
    }

    /// Non-adjacent bone pairs (indices into `spheres().bones()`).
    pub fn bone_pairs(&self) -> &[(usize, usize)] {
        &self.bone_pairs
    }

    /// Vertex ids of each palm skin.
    pub fn palm_skins(&self) -> &[Vec<usize>] {
        &self.palm_skins
    }

    /// The config this loss was built with.
    pub fn config(&self) -> &PenetrationLossConfig {
        &self.config
    }

    fn check_joints(&self, name: &str, joints: &Tensor<3>) -> usize {
        let [b, j, c] = joints.dims();
        assert_eq!(
            (j, c),
            (self.num_joints, 3),
            "PenetrationLoss: {name} must be [B, {}, 3], got {:?}",
            self.num_joints,
            joints.dims()
        );
        b
    }

    fn check_verts(&self, name: &str, verts: &Tensor<3>, batch: usize) {
        assert_eq!(
            verts.dims(),
            [batch, self.num_vertices, 3],
            "PenetrationLoss: {name} must be [B, V, 3] = {:?}",
            [batch, self.num_vertices, 3]
        );
    }

    /// Detached sphere radii: distance from each rest-pose centre to the
    /// closest vertex of the rest mesh (BVH query per sample).
    ///
    /// # Shapes
    /// - `rest_joints`: `[B, J, 3]` (refined rest skeleton, mm)
    /// - `rest_verts`: `[B, V, 3]` (refined rest mesh, mm)
    pub fn sphere_radii(&self, rest_joints: &Tensor<3>, rest_verts: &Tensor<3>) -> SphereRadii {
        let batch = self.check_joints("rest_joints", rest_joints);
        self.check_verts("rest_verts", rest_verts, batch);
        let joints = to_points(&host_f64(rest_joints));
        let verts = to_points(&host_f64(rest_verts));
        let (j, v) = (self.num_joints, self.num_vertices);
        if batch == 0 || v == 0 {
            return SphereRadii {
                batch,
                values: vec![0.0; batch * self.spheres.len()],
            };
        }
        if !all_finite(&joints) || !all_finite(&verts) {
            // No nearest vertex exists: NaN radii make the loss NaN, which
            // the trainer's guard skips and a caller can report.
            return SphereRadii {
                batch,
                values: vec![f64::NAN; batch * self.spheres.len()],
            };
        }
        // Sample 0 through the tree. The other samples are the same rest
        // mesh and skeleton up to small moves (their pose correctives):
        // with `eps_b = max_v |v_b - v_0|` and `eta = |c_b - c_0|`, the
        // closest vertex of sample b to `c_b` lies within
        // `d_0 + 2 (eps_b + eta)` of `c_0` in sample 0's mesh (triangle
        // inequality twice), so a minimum over those candidates is exact.
        // Where the candidates would be many (samples far apart), the tree
        // is refitted per sample instead.
        let centres: Vec<Vec<DVec3>> = (0..batch)
            .map(|b| self.spheres.centres_host(&joints[b * j..(b + 1) * j]))
            .collect();
        let mesh = |b: usize| &verts[b * v..(b + 1) * v];
        let cloud = |b: usize| -> Vec<[f64; 3]> { mesh(b).iter().map(|p| p.to_array()).collect() };
        let template = PointBvh::new(&cloud(0));
        let first: Vec<NearestPoint> = centres[0]
            .iter()
            .map(|c| template.nearest(c.to_array()).expect("a non-empty mesh"))
            .collect();
        let eps = (1..batch)
            .into_par_iter()
            .map(|b| {
                mesh(b)
                    .iter()
                    .zip(mesh(0))
                    .map(|(p, q)| p.distance_squared(*q))
                    .fold(0.0f64, f64::max)
            })
            .reduce(|| 0.0, f64::max)
            .sqrt();
        let eta: Vec<f64> = (0..centres[0].len())
            .map(|k| {
                (1..batch)
                    .map(|b| centres[b][k].distance(centres[0][k]))
                    .fold(0.0f64, f64::max)
            })
            .collect();
        // Relative slack for the rounding of the bounds themselves.
        let reach =
            |k: usize| (first[k].distance_squared.sqrt() + 2.0 * (eps + eta[k])) * (1.0 + 1e-9);
        let candidates: Vec<Vec<usize>> = (0..first.len())
            .map(|k| template.within(centres[0][k].to_array(), reach(k)))
            .collect();
        let total: usize = candidates.iter().map(Vec::len).sum();
        let rest: Vec<Vec<f64>> = if total <= CANDIDATES_PER_SPHERE * first.len() {
            (1..batch)
                .into_par_iter()
                .map(|b| {
                    let mesh = mesh(b);
                    centres[b]
                        .iter()
                        .zip(&candidates)
                        .map(|(c, ids)| {
                            ids.iter()
                                .map(|&i| c.distance_squared(mesh[i]))
                                .fold(f64::INFINITY, f64::min)
                                .sqrt()
                        })
                        .collect()
                })
                .collect()
        } else {
            (1..batch)
                .into_par_iter()
                .map_init(
                    || template.clone(),
                    |bvh, b| {
                        bvh.refit(&cloud(b));
                        centres[b]
                            .iter()
                            .zip(&first)
                            .map(|(c, hint)| {
                                bvh.nearest_from(c.to_array(), hint.index)
                                    .distance_squared
                                    .sqrt()
                            })
                            .collect()
                    },
                )
                .collect()
        };
        let values = first
            .iter()
            .map(|n| n.distance_squared.sqrt())
            .chain(rest.into_iter().flatten())
            .collect();
        SphereRadii { batch, values }
    }

    /// Rigid penetration term `L_penet^r`: for each non-adjacent bone pair,
    /// the mean over its `K x K` sphere pairs of
    /// `max(r1 + r2 - |c1 - c2|, 0)`; averaged over pairs and the batch.
    /// (The paper writes a sum over pairs; the reference averages.)
    ///
    /// # Shapes
    /// - `posed_joints`: `[B, J, 3]` (mm, with gradient)
    /// - output: `[1]`
    pub fn rigid(&self, posed_joints: Tensor<3>, radii: &SphereRadii) -> Tensor<1> {
        let batch = self.check_joints("posed_joints", &posed_joints);
        let s = self.spheres.len();
        assert_eq!(radii.batch, batch, "PenetrationLoss::rigid: radii batch");
        assert_eq!(
            radii.values.len(),
            batch * s,
            "PenetrationLoss::rigid: radii length"
        );
        let n = self.pair_spheres_a.len();
        if n == 0 {
            return posed_joints.sum().mul_scalar(0.0);
        }
        let mut radius_sum = Vec::with_capacity(batch * n);
        for b in 0..batch {
            let r = &radii.values[b * s..(b + 1) * s];
            radius_sum.extend(
                self.pair_spheres_a
                    .iter()
                    .zip(&self.pair_spheres_b)
                    .map(|(&a, &c)| r[a] + r[c]),
            );
        }
        let radius_sum = float_like(radius_sum, [batch, n], &posed_joints);
        let centres = self.spheres.centres(posed_joints);
        let ca = centres
            .clone()
            .select(1, index_like(to_i64(&self.pair_spheres_a), &centres));
        let cb = centres
            .clone()
            .select(1, index_like(to_i64(&self.pair_spheres_b), &centres));
        let distance = safe_norm_last(ca - cb).reshape([batch, n]);
        (radius_sum - distance).clamp_min(0.0).mean()
    }

    /// [`Self::rigid`] as one f64 host pass: the value and its joint
    /// gradient are computed on the host (per sample in parallel, summed in
    /// sample order) and joined to the graph as
    /// `value + sum((joints - detach(joints)) * g)`, so the backward has no
    /// gather or scatter. Same value and gradient as [`Self::rigid`] (the
    /// tensor form, kept as the reference); where a sphere pair touches
    /// exactly (`r1 + r2 = |c1 - c2|`) or coincides, the gradient is 0.
    ///
    /// # Shapes
    /// - `posed_joints`: `[B, J, 3]` (mm, with gradient)
    /// - output: `[1]`
    pub fn rigid_host_pass(&self, posed_joints: Tensor<3>, radii: &SphereRadii) -> Tensor<1> {
        let batch = self.check_joints("posed_joints", &posed_joints);
        let (s, j) = (self.spheres.len(), self.num_joints);
        assert_eq!(
            radii.batch, batch,
            "PenetrationLoss::rigid_host_pass: radii batch"
        );
        assert_eq!(
            radii.values.len(),
            batch * s,
            "PenetrationLoss::rigid_host_pass: radii length"
        );
        let n = self.pair_spheres_a.len();
        if n == 0 || batch == 0 {
            return posed_joints.sum().mul_scalar(0.0);
        }
        let joints = to_points(&host_f64(&posed_joints));
        if !all_finite(&joints) || radii.values.iter().any(|r| !r.is_finite()) {
            return posed_joints.sum().mul_scalar(f64::NAN);
        }
        let scale = 1.0 / (batch * n) as f64;
        let per_sample: Vec<(f64, Vec<DVec3>)> = (0..batch)
            .into_par_iter()
            .map(|b| {
                let r = &radii.values[b * s..(b + 1) * s];
                let centres = self.spheres.centres_host(&joints[b * j..(b + 1) * j]);
                let mut value = 0.0;
                let mut grad_centre = vec![DVec3::ZERO; s];
                for (&a, &c) in self.pair_spheres_a.iter().zip(&self.pair_spheres_b) {
                    let delta = centres[a] - centres[c];
                    let d = delta.length();
                    let overlap = r[a] + r[c] - d;
                    if overlap > 0.0 {
                        value += overlap;
                        if d > 0.0 {
                            let u = delta / d * scale;
                            grad_centre[a] -= u;
                            grad_centre[c] += u;
                        }
                    }
                }
                let mut grad_joint = vec![DVec3::ZERO; j];
                for (sphere, g) in grad_centre.iter().enumerate() {
                    let t = self.spheres.t[sphere];
                    grad_joint[self.spheres.start[sphere]] += *g * (1.0 - t);
                    grad_joint[self.spheres.end[sphere]] += *g * t;
                }
                (value, grad_joint)
            })
            .collect();
        let value = per_sample.iter().map(|(v, _)| v).sum::<f64>() * scale;
        let grad: Vec<f64> = per_sample
            .iter()
            .flat_map(|(_, g)| g.iter().flat_map(|p| p.to_array()))
            .collect();
        let g = float_like(grad, [batch, j, 3], &posed_joints);
        let linear = ((posed_joints.clone() - posed_joints.detach()) * g).sum();
        float_like(vec![value], [1], &linear) + linear
    }

    /// Host search of the non-rigid term: for every sample, palm skin and
    /// fingertip bone, the closest skin vertex of each sphere and the first
    /// sphere with `d_k < r_k`.
    ///
    /// # Shapes
    /// - `posed_joints`: `[B, J, 3]`
    /// - `posed_verts`: `[B, V, 3]`
    pub fn fingertip_contacts(
        &self,
        posed_joints: &Tensor<3>,
        posed_verts: &Tensor<3>,
        radii: &SphereRadii,
    ) -> Vec<FingertipContact> {
        let batch = self.check_joints("posed_joints", posed_joints);
        self.check_verts("posed_verts", posed_verts, batch);
        let s = self.spheres.len();
        let k = self.spheres.spheres_per_bone();
        assert_eq!(
            radii.values.len(),
            batch * s,
            "fingertip_contacts: radii length"
        );
        let joints = to_points(&host_f64(posed_joints));
        // Read back only the palm vertices (union of all skins).
        let mut palm_ids: Vec<usize> = self.palm_skins.iter().flatten().copied().collect();
        palm_ids.sort_unstable();
        palm_ids.dedup();
        let palm = to_points(&host_f64(
            &posed_verts
                .clone()
                .select(1, index_like(to_i64(&palm_ids), posed_verts)),
        ));
        let p = palm_ids.len();
        if !all_finite(&joints) || !all_finite(&palm) || radii.values.iter().any(|r| !r.is_finite())
        {
            // Nothing to search; the non-rigid term is then NaN through its
            // inputs (see `non_rigid_from_contacts`).
            return Vec::new();
        }
        // Positions of each skin's vertices inside `palm` (per sample row).
        let skin_rows: Vec<Vec<usize>> = self
            .palm_skins
            .iter()
            .map(|skin| {
                skin.iter()
                    .map(|v| palm_ids.binary_search(v).expect("skin vertex in palm ids"))
                    .collect()
            })
            .collect();
        let j = self.num_joints;
        let skin_points: Vec<Vec<DVec3>> = skin_rows
            .iter()
            .map(|rows| {
                (0..batch)
                    .flat_map(|b| rows.iter().map(move |&r| (b, r)))
                    .map(|(b, r)| palm[b * p + r])
                    .collect()
            })
            .collect();
        let per_skin: Vec<Vec<FingertipContact>> = (0..self.palm_skins.len())
            .flat_map(|skin| {
                let n = skin_rows[skin].len();
                let points = &skin_points[skin];
                batch_nearest(
                    batch,
                    |b| &points[b * n..(b + 1) * n],
                    |b, bvh| {
                        let centres = self.spheres.centres_host(&joints[b * j..(b + 1) * j]);
                        self.fingertip_bones
                            .iter()
                            .enumerate()
                            .map(|(fingertip, &bone)| {
                                let mut closest_vertex = Vec::with_capacity(k);
                                let mut distance = Vec::with_capacity(k);
                                let mut first_penetrating = None;
                                for i in 0..k {
                                    let sphere = bone * k + i;
                                    let hit = bvh
                                        .nearest(centres[sphere].to_array())
                                        .expect("palm skins are non-empty");
                                    let d = hit.distance_squared.sqrt();
                                    if first_penetrating.is_none()
                                        && d < radii.values[b * s + sphere]
                                    {
                                        first_penetrating = Some(i);
                                    }
                                    closest_vertex.push(self.palm_skins[skin][hit.index]);
                                    distance.push(d);
                                }
                                FingertipContact {
                                    sample: b,
                                    skin,
                                    fingertip,
                                    first_penetrating,
                                    closest_vertex,
                                    distance,
                                }
                            })
                            .collect::<Vec<_>>()
                    },
                )
            })
            .collect();
        per_skin.into_iter().flatten().collect()
    }

    /// Non-rigid penetration term `L_penet^nr`: for each sample, palm skin and
    /// fingertip bone with a first penetrating sphere `k0` (closest to the
    /// parent), `|mean_{k >= k0}(d_k - r_k)|` ([`NonRigidReduction::AbsMean`],
    /// reference) or `sum_{k >= k0} |d_k - r_k|` ([`NonRigidReduction::SumAbs`],
    /// paper), else 0; averaged over (skins x fingertips) and the batch.
    /// `d_k` is the distance from the posed centre to the closest skin vertex,
    /// differentiable in both.
    ///
    /// # Shapes
    /// - `posed_joints`: `[B, J, 3]` (mm, with gradient)
    /// - `posed_verts`: `[B, V, 3]` (mm, with gradient)
    /// - output: `[1]`
    pub fn non_rigid(
        &self,
        posed_joints: Tensor<3>,
        posed_verts: Tensor<3>,
        radii: &SphereRadii,
    ) -> Tensor<1> {
        let contacts = self.fingertip_contacts(&posed_joints, &posed_verts, radii);
        self.non_rigid_from_contacts(posed_joints, posed_verts, radii, &contacts)
    }

    /// [`Self::non_rigid`] with the host search already done.
    pub fn non_rigid_from_contacts(
        &self,
        posed_joints: Tensor<3>,
        posed_verts: Tensor<3>,
        radii: &SphereRadii,
        contacts: &[FingertipContact],
    ) -> Tensor<1> {
        let batch = self.check_joints("posed_joints", &posed_joints);
        self.check_verts("posed_verts", &posed_verts, batch);
        let groups = batch * self.palm_skins.len() * self.fingertip_bones.len();
        let active: Vec<&FingertipContact> = contacts
            .iter()
            .filter(|c| c.first_penetrating.is_some())
            .collect();
        if radii.values.iter().any(|r| !r.is_finite()) {
            // Non-finite inputs (see `sphere_radii`): a NaN term.
            return posed_joints.sum().mul_scalar(f64::NAN);
        }
        if active.is_empty() || groups == 0 {
            // Zero, still connected to the graph (zero gradient); NaN when
            // the posed inputs are.
            return posed_joints.sum().mul_scalar(0.0) + posed_verts.sum().mul_scalar(0.0);
        }
        let (s, k, j, v) = (
            self.spheres.len(),
            self.spheres.spheres_per_bone(),
            self.num_joints,
            self.num_vertices,
        );
        let n = active.len() * k;
        let mut start = Vec::with_capacity(n);
        let mut end = Vec::with_capacity(n);
        let mut t = Vec::with_capacity(n);
        let mut vertex = Vec::with_capacity(n);
        let mut radius = Vec::with_capacity(n);
        let mut weight = Vec::with_capacity(n);
        for c in &active {
            let k0 = c.first_penetrating.expect("active contact");
            let bone = self.fingertip_bones[c.fingertip];
            for i in 0..k {
                let sphere = bone * k + i;
                start.push((c.sample * j + self.spheres.start[sphere]) as i64);
                end.push((c.sample * j + self.spheres.end[sphere]) as i64);
                t.push(self.spheres.t[sphere]);
                vertex.push((c.sample * v + c.closest_vertex[i]) as i64);
                radius.push(radii.values[c.sample * s + sphere]);
                weight.push(if i < k0 {
                    0.0
                } else {
                    match self.config.non_rigid_reduction {
                        NonRigidReduction::AbsMean => 1.0 / (k - k0) as f64,
                        NonRigidReduction::SumAbs => 1.0,
                    }
                });
            }
        }
        let joints_flat = posed_joints.reshape([batch * j, 3]);
        let a = joints_flat
            .clone()
            .select(0, index_like(start, &joints_flat));
        let b = joints_flat.clone().select(0, index_like(end, &joints_flat));
        let t = float_like(t, [n, 1], &joints_flat);
        let centres = a.clone() + (b - a) * t;
        let verts_flat = posed_verts.reshape([batch * v, 3]);
        let closest = verts_flat
            .clone()
            .select(0, index_like(vertex, &verts_flat));
        let d = safe_norm_last(centres - closest).reshape([active.len(), k]);
        let radius = float_like(radius, [active.len(), k], &d);
        let weight = float_like(weight, [active.len(), k], &d);
        let per_group = match self.config.non_rigid_reduction {
            NonRigidReduction::AbsMean => ((d - radius) * weight).sum_dim(1).abs(),
            NonRigidReduction::SumAbs => ((d - radius).abs() * weight).sum_dim(1),
        };
        per_group.sum().div_scalar(groups as f64)
    }

    /// Both terms and `L_penet = rigid_weight * L_r + non_rigid_weight * L_nr`.
    /// Radii come from the rest inputs, which are detached.
    ///
    /// # Shapes
    /// - `rest_joints`: `[B, J, 3]`, `rest_verts`: `[B, V, 3]` (refined rest pose)
    /// - `posed_joints`: `[B, J, 3]`, `posed_verts`: `[B, V, 3]` (output)
    pub fn forward(
        &self,
        rest_joints: &Tensor<3>,
        rest_verts: &Tensor<3>,
        posed_joints: Tensor<3>,
        posed_verts: Tensor<3>,
    ) -> PenetrationTerms {
        let radii = self.sphere_radii(rest_joints, rest_verts);
        let rigid = self.rigid_host_pass(posed_joints.clone(), &radii);
        let non_rigid = self.non_rigid(posed_joints, posed_verts, &radii);
        let total = rigid.clone().mul_scalar(self.config.rigid_weight)
            + non_rigid.clone().mul_scalar(self.config.non_rigid_weight);
        PenetrationTerms {
            rigid,
            non_rigid,
            total,
        }
    }
}

fn all_finite(points: &[DVec3]) -> bool {
    points.iter().all(|p| p.is_finite())
}

fn to_points(flat: &[f64]) -> Vec<DVec3> {
    flat.chunks_exact(3)
        .map(|c| DVec3::new(c[0], c[1], c[2]))
        .collect()
}

/// Runs `query(b, bvh)` for every sample in parallel, with `bvh` over
/// `points(b)`.
///
/// The tree is built once from sample 0 and *refitted* to the other samples
/// (same vertex count; per-sample meshes differ by correctives and pose, so
/// the topology stays good). Results are exact either way.
fn batch_nearest<'a, T: Send>(
    batch: usize,
    points: impl Fn(usize) -> &'a [DVec3] + Sync,
    query: impl Fn(usize, &PointBvh) -> T + Sync,
) -> Vec<T> {
    let cloud = |b: usize| -> Vec<[f64; 3]> { points(b).iter().map(|p| p.to_array()).collect() };
    if batch == 0 {
        return Vec::new();
    }
    let template = PointBvh::new(&cloud(0));
    (0..batch)
        .into_par_iter()
        .map_init(
            || template.clone(),
            |bvh, b| {
                if b != 0 {
                    bvh.refit(&cloud(b));
                } else {
                    *bvh = template.clone();
                }
                query(b, bvh)
            },
        )
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nearest::nearest_point_brute_force;
    use crate::test_util::{Rng, check_gradient, scalar, tensor, values};

    fn config(k: usize, placement: SpherePlacement) -> PenetrationLossConfig {
        PenetrationLossConfig {
            spheres_per_bone: k,
            sphere_placement: placement,
            ..Default::default()
        }
    }

    fn flat(points: &[[f64; 3]]) -> Vec<f64> {
        points.iter().flatten().copied().collect()
    }

    #[test]
    fn sphere_placements() {
        let bones = [Bone {
            parent: 0,
            child: 1,
        }];
        let r = SphereSet::new(&bones, 10, SpherePlacement::Reference);
        let p = SphereSet::new(&bones, 10, SpherePlacement::Paper);
        for k in 0..10 {
            assert!((r.t()[k] - 0.1 * k as f64).abs() < 1e-15);
            assert!((p.t()[k] - k as f64 / 9.0).abs() < 1e-15);
        }
        assert_eq!(p.t()[9], 1.0);
        // Tensor centres equal host centres (tolerance 1e-12 mm).
        let joints = [[1.0, 2.0, 3.0], [11.0, -2.0, 5.0]];
        let c = values(p.centres(tensor(&flat(&joints), [1, 2, 3])));
        let h = p.centres_host(&joints.map(DVec3::from_array));
        for s in 0..10 {
            for k in 0..3 {
                assert!((c[3 * s + k] - h[s][k]).abs() < 1e-12);
            }
        }
    }

    /// The radii of a batch equal the brute-force closest-vertex distances
    /// of every sample: samples a little apart (candidate lists from sample
    /// 0) and far apart (per-sample trees).
    #[test]
    fn sphere_radii_equal_brute_force_per_sample() {
        for (v, far) in [(400, 0.5), (400, 25.0), (3000, 25.0)] {
            sphere_radii_equal_brute_force_with(v, far);
        }
    }

    fn sphere_radii_equal_brute_force_with(v: usize, far: f64) {
        let parents = [None, Some(0), Some(1), None, Some(3)];
        let b = 5usize;
        let segmentation: Vec<usize> = (0..v).map(|i| i % 5).collect();
        let mut cfg = config(4, SpherePlacement::Reference);
        cfg.palm_joints = vec![0];
        cfg.fingertip_bones = vec![];
        let loss = PenetrationLoss::new(&parents, &segmentation, &cfg).unwrap();
        let mut rng = Rng::new(31);
        let base_j: Vec<[f64; 3]> = (0..5).map(|_| rng.point(-30.0, 30.0)).collect();
        let base_v: Vec<[f64; 3]> = (0..v).map(|_| rng.point(-40.0, 40.0)).collect();
        let (mut joints, mut verts) = (Vec::new(), Vec::new());
        for s in 0..b {
            let scale = if s == 3 { far } else { 0.5 };
            let mut moved = |p: &[f64; 3]| {
                let o = rng.point(-scale, scale);
                [p[0] + o[0], p[1] + o[1], p[2] + o[2]]
            };
            joints.extend(base_j.iter().map(&mut moved).collect::<Vec<_>>());
            verts.extend(base_v.iter().map(&mut moved).collect::<Vec<_>>());
        }
        let radii = loss.sphere_radii(
            &tensor(&flat(&joints), [b, 5, 3]),
            &tensor(&flat(&verts), [b, v, 3]),
        );
        let spheres = loss.spheres();
        assert_eq!(radii.values.len(), b * spheres.len());
        for s in 0..b {
            let j: Vec<DVec3> = joints[s * 5..(s + 1) * 5]
                .iter()
                .map(|p| DVec3::from_array(*p))
                .collect();
            let mesh = &verts[s * v..(s + 1) * v];
            for (k, c) in spheres.centres_host(&j).iter().enumerate() {
                let want = nearest_point_brute_force(mesh, c.to_array())
                    .unwrap()
                    .distance_squared
                    .sqrt();
                assert_eq!(
                    radii.values[s * spheres.len() + k],
                    want,
                    "sample {s}, sphere {k}"
                );
            }
        }
    }

    /// Two bones without a shared joint (two roots), one sphere each at the
    /// parent: radii 3 and 4 from the rest mesh, centres 5 apart when posed,
    /// so the overlap is 3 + 4 - 5 = 2.
    #[test]
    fn two_overlapping_spheres() {
        let parents = [None, Some(0), None, Some(2)];
        let segmentation = [0, 2];
        let mut cfg = config(1, SpherePlacement::Reference);
        cfg.palm_joints = vec![0];
        cfg.fingertip_bones = vec![];
        let loss = PenetrationLoss::new(&parents, &segmentation, &cfg).unwrap();
        assert_eq!(loss.bone_pairs(), &[(0, 1)]);
        let rest_joints = [
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 8.0],
            [10.0, 0.0, 0.0],
            [10.0, 0.0, 8.0],
        ];
        let rest_verts = [[0.0, 3.0, 0.0], [10.0, 4.0, 0.0]];
        let radii = loss.sphere_radii(
            &tensor(&flat(&rest_joints), [1, 4, 3]),
            &tensor(&flat(&rest_verts), [1, 2, 3]),
        );
        assert_eq!(radii.values, vec![3.0, 4.0]);
        let posed = [
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 8.0],
            [5.0, 0.0, 0.0],
            [5.0, 0.0, 8.0],
        ];
        let x = tensor(&flat(&posed), [1, 4, 3]).require_grad();
        let rigid = loss.rigid(x.clone(), &radii);
        assert!((scalar(rigid.clone()) - 2.0).abs() < 1e-12);
        // d/dx2 of (7 - |c2 - c0|) = -1 along x for joint 2, +1 for joint 0.
        let g = values(x.grad(&rigid.backward()).unwrap());
        let expected = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        for (a, b) in g.iter().zip(expected) {
            assert!((a - b).abs() < 1e-12, "{g:?}");
        }
        // Apart by 8 > 7: no penetration.
        let apart = [
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 8.0],
            [8.0, 0.0, 0.0],
            [8.0, 0.0, 8.0],
        ];
        assert_eq!(
            scalar(loss.rigid(tensor(&flat(&apart), [1, 4, 3]), &radii)),
            0.0
        );
    }

    /// A 3-joint finger (wrist 0 -> joint 1 -> tip 2) above a flat palm patch
    /// (z = 0, segmentation 0), ring vertices of radius 2 around the rest
    /// bones, so every radius is 2.
    fn finger_over_palm(
        k: usize,
        reduction: NonRigidReduction,
    ) -> (PenetrationLoss, Vec<[f64; 3]>, Vec<[f64; 3]>) {
        let parents = [None, Some(0), Some(1)];
        let mut verts = Vec::new();
        let mut segmentation = Vec::new();
        for i in 0..=20 {
            for j in -5..=5 {
                verts.push([i as f64, j as f64, 0.0]);
                segmentation.push(0);
            }
        }
        for step in 0..=8 {
            let x = 2.5 * step as f64;
            for o in [
                [0.0, 2.0, 0.0],
                [0.0, -2.0, 0.0],
                [0.0, 0.0, 2.0],
                [0.0, 0.0, -2.0],
            ] {
                verts.push([x, o[1], 10.0 + o[2]]);
                segmentation.push(if x < 10.0 { 1 } else { 2 });
            }
        }
        let cfg = PenetrationLossConfig {
            spheres_per_bone: k,
            non_rigid_reduction: reduction,
            palm_joints: vec![0],
            fingertip_bones: vec![[1, 2]],
            ..Default::default()
        };
        let loss = PenetrationLoss::new(&parents, &segmentation, &cfg).unwrap();
        let rest_joints = vec![[0.0, 0.0, 10.0], [10.0, 0.0, 10.0], [20.0, 0.0, 10.0]];
        (loss, rest_joints, verts)
    }

    #[test]
    fn fingertip_pushed_into_a_flat_palm() {
        for (reduction, expected) in [
            // k0 = 2: d = (5.5, 2.625, 0.25, 3.125), r = 2.
            // AbsMean: |((0.25 - 2) + (3.125 - 2)) / 2| = 0.3125.
            (NonRigidReduction::AbsMean, 0.3125),
            // SumAbs: 1.75 + 1.125 = 2.875.
            (NonRigidReduction::SumAbs, 2.875),
        ] {
            let (loss, rest_joints, verts) = finger_over_palm(4, reduction);
            let v = verts.len();
            let rest_j = tensor(&flat(&rest_joints), [1, 3, 3]);
            let rest_v = tensor(&flat(&verts), [1, v, 3]);
            let radii = loss.sphere_radii(&rest_j, &rest_v);
            assert!(
                radii.values.iter().all(|r| (r - 2.0).abs() < 1e-12),
                "{:?}",
                radii.values
            );
            // Posed: the distal bone points down through the palm.
            let posed = [[0.0, 0.0, 10.0], [10.0, 0.0, 5.5], [10.0, 0.0, -6.0]];
            let pj = tensor(&flat(&posed), [1, 3, 3]);
            let contacts = loss.fingertip_contacts(&pj, &rest_v, &radii);
            assert_eq!(contacts.len(), 1);
            assert_eq!(contacts[0].first_penetrating, Some(2));
            let d = &contacts[0].distance;
            for (a, b) in d.iter().zip([5.5, 2.625, 0.25, 3.125]) {
                assert!((a - b).abs() < 1e-12, "{d:?}");
            }
            // Closest palm vertex is (10, 0, 0) = id 10 * 11 + 5.
            assert!(contacts[0].closest_vertex.iter().all(|&c| c == 115));
            let nr = scalar(loss.non_rigid(pj.clone(), rest_v.clone(), &radii));
            assert!((nr - expected).abs() < 1e-12, "{reduction:?}: {nr}");
            // Rigid: the two bones share joint 1, no pair.
            assert!(loss.bone_pairs().is_empty());
            let terms = loss.forward(&rest_j, &rest_v, pj, rest_v.clone());
            assert!((scalar(terms.total) - 5.0 * expected).abs() < 1e-12);
            // Finger above the palm: no contact, zero loss.
            let above = [[0.0, 0.0, 10.0], [10.0, 0.0, 10.0], [20.0, 0.0, 10.0]];
            let nr = loss.non_rigid(tensor(&flat(&above), [1, 3, 3]), rest_v, &radii);
            assert_eq!(scalar(nr), 0.0);
        }
    }

    #[test]
    fn non_rigid_gradients_match_finite_differences() {
        for reduction in [NonRigidReduction::AbsMean, NonRigidReduction::SumAbs] {
            let (loss, rest_joints, verts) = finger_over_palm(4, reduction);
            let v = verts.len();
            let rest_j = tensor(
                &[flat(&rest_joints), flat(&rest_joints)].concat(),
                [2, 3, 3],
            );
            let rest_v = tensor(&[flat(&verts), flat(&verts)].concat(), [2, v, 3]);
            let radii = loss.sphere_radii(&rest_j, &rest_v);
            // Sample 0 penetrates (off-grid, no ties), sample 1 does not.
            let posed = [
                [0.0, 0.0, 10.0],
                [10.2, 0.3, 5.5],
                [9.7, -0.2, -6.0],
                [0.0, 0.0, 10.0],
                [10.0, 0.0, 10.0],
                [20.0, 0.0, 10.0],
            ];
            let palm_noise: Vec<f64> = {
                let mut rng = Rng::new(12);
                [flat(&verts), flat(&verts)]
                    .concat()
                    .iter()
                    .map(|c| c + rng.uniform(-0.05, 0.05))
                    .collect()
            };
            // Gradient w.r.t. the posed joints.
            check_gradient(
                &flat(&posed),
                [2, 3, 3],
                |j| loss.non_rigid(j, tensor(&palm_noise, [2, v, 3]), &radii),
                1e-6,
                1e-6,
            );
            // Gradient w.r.t. the posed vertices (reaches the closest palm vertex).
            check_gradient(
                &palm_noise,
                [2, v, 3],
                |x| loss.non_rigid(tensor(&flat(&posed), [2, 3, 3]), x, &radii),
                1e-6,
                1e-6,
            );
            let nr = scalar(loss.non_rigid(
                tensor(&flat(&posed), [2, 3, 3]),
                tensor(&palm_noise, [2, v, 3]),
                &radii,
            ));
            assert!(nr > 0.0, "{reduction:?}: test must exercise a contact");
        }
    }

    #[test]
    fn rigid_gradients_match_finite_differences() {
        // Two separate 3-joint chains side by side, K = 3, overlapping spheres.
        let parents = [None, Some(0), Some(1), None, Some(3), Some(4)];
        let mut rng = Rng::new(21);
        let rest_joints: Vec<[f64; 3]> = vec![
            [0.0, 0.0, 0.0],
            [10.0, 0.0, 0.0],
            [20.0, 0.0, 0.0],
            [0.0, 6.0, 0.0],
            [10.0, 6.0, 0.0],
            [20.0, 6.0, 0.0],
        ];
        // Skin: rings of radius 3.5 around both chains at every 2.5 mm.
        let mut verts: Vec<[f64; 3]> = Vec::new();
        for y0 in [0.0, 6.0] {
            for step in 0..=8 {
                let x = 2.5 * step as f64;
                for a in 0..8 {
                    let phi = a as f64 * std::f64::consts::FRAC_PI_4;
                    verts.push([x, y0 + 3.5 * phi.cos(), 3.5 * phi.sin()]);
                }
            }
        }
        let segmentation = vec![0; verts.len()];
        for placement in [SpherePlacement::Reference, SpherePlacement::Paper] {
            let mut cfg = config(3, placement);
            cfg.palm_joints = vec![0];
            cfg.fingertip_bones = vec![];
            let loss = PenetrationLoss::new(&parents, &segmentation, &cfg).unwrap();
            let radii = loss.sphere_radii(
                &tensor(&flat(&rest_joints), [1, 6, 3]),
                &tensor(&flat(&verts), [1, verts.len(), 3]),
            );
            // Pose: the second chain moves 3 mm towards the first (the radii
            // are 2.5: the other ring is 6 - 3.5 away), plus noise.
            let posed: Vec<f64> = flat(&rest_joints)
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    c + rng.uniform(-1.0, 1.0)
                        - if i == 10 || i == 13 || i == 16 {
                            3.0
                        } else {
                            0.0
                        }
                })
                .collect();
            let value = scalar(loss.rigid(tensor(&posed, [1, 6, 3]), &radii));
            assert!(value > 0.0, "test must exercise overlaps");
            check_gradient(&posed, [1, 6, 3], |j| loss.rigid(j, &radii), 1e-6, 1e-6);
            // The host pass: the same value, and its gradient also matches
            // finite differences.
            let host = scalar(loss.rigid_host_pass(tensor(&posed, [1, 6, 3]), &radii));
            assert!(
                (host - value).abs() < 1e-12,
                "host pass {host} vs tensor {value}"
            );
            check_gradient(
                &posed,
                [1, 6, 3],
                |j| loss.rigid_host_pass(j, &radii),
                1e-6,
                1e-6,
            );
        }
    }

    #[test]
    fn radii_match_brute_force() {
        let parents = crate::skeleton::dhm_parents();
        let mut rng = Rng::new(8);
        let v = 800;
        let b = 2;
        let joints: Vec<f64> = rng.vec(b * 22 * 3, -40.0, 40.0);
        let verts: Vec<f64> = rng.vec(b * v * 3, -50.0, 50.0);
        let segmentation: Vec<usize> = (0..v).map(|i| i % 22).collect();
        let loss = PenetrationLoss::new(&parents, &segmentation, &Default::default()).unwrap();
        let radii = loss.sphere_radii(&tensor(&joints, [b, 22, 3]), &tensor(&verts, [b, v, 3]));
        let s = loss.spheres().len();
        assert_eq!(s, 210);
        for bi in 0..b {
            let jp: Vec<DVec3> = (0..22)
                .map(|j| DVec3::from_slice(&joints[(bi * 22 + j) * 3..]))
                .collect();
            let cloud: Vec<[f64; 3]> = (0..v)
                .map(|i| [0, 1, 2].map(|k| verts[(bi * v + i) * 3 + k]))
                .collect();
            for (si, c) in loss.spheres().centres_host(&jp).iter().enumerate() {
                let want = nearest_point_brute_force(&cloud, c.to_array()).unwrap();
                assert_eq!(radii.values[bi * s + si], want.distance_squared.sqrt());
            }
        }
    }

    /// The host pass equals the tensor form of the rigid term on the
    /// 22-joint skeleton (210 spheres), three samples with many overlaps:
    /// value and every joint gradient entry.
    #[test]
    fn rigid_host_pass_equals_the_tensor_form() {
        let parents = crate::skeleton::dhm_parents();
        let mut rng = Rng::new(12);
        let (v, b) = (600, 3);
        let joints: Vec<f64> = rng.vec(b * 22 * 3, -30.0, 30.0);
        let verts: Vec<f64> = rng.vec(b * v * 3, -40.0, 40.0);
        let segmentation: Vec<usize> = (0..v).map(|i| i % 22).collect();
        let loss = PenetrationLoss::new(&parents, &segmentation, &Default::default()).unwrap();
        let radii = loss.sphere_radii(&tensor(&joints, [b, 22, 3]), &tensor(&verts, [b, v, 3]));
        let posed: Vec<f64> = joints.iter().map(|c| c + rng.uniform(-5.0, 5.0)).collect();
        let run = |host: bool| {
            let x = tensor(&posed, [b, 22, 3]).require_grad();
            let out = if host {
                loss.rigid_host_pass(x.clone(), &radii)
            } else {
                loss.rigid(x.clone(), &radii)
            };
            let value = scalar(out.clone());
            (value, values(x.grad(&out.backward()).unwrap()))
        };
        let (want, want_grad) = run(false);
        let (got, got_grad) = run(true);
        assert!(want > 0.01, "the test needs overlaps: {want}");
        assert!(
            (want - got).abs() < 1e-12 * want.max(1.0),
            "{want} vs {got}"
        );
        let nonzero = want_grad.iter().filter(|g| g.abs() > 0.0).count();
        assert!(nonzero > 30, "only {nonzero} non-zero gradient entries");
        for (i, (w, g)) in want_grad.iter().zip(&got_grad).enumerate() {
            assert!((w - g).abs() < 1e-12, "entry {i}: tensor {w} vs host {g}");
        }
    }

    #[test]
    fn setup_errors() {
        let parents = crate::skeleton::dhm_parents();
        let seg: Vec<usize> = (0..30).map(|i| i % 22).collect();
        let mut cfg = PenetrationLossConfig::default();
        assert!(PenetrationLoss::new(&parents, &seg, &cfg).is_ok());
        let no_wrist: Vec<usize> = (0..30).map(|i| i % 21).collect();
        assert_eq!(
            PenetrationLoss::new(&parents, &no_wrist, &cfg).err(),
            Some(LossError::EmptyPalmSkin { joint: 21 })
        );
        let bad: Vec<usize> = vec![0, 22];
        assert!(matches!(
            PenetrationLoss::new(&parents, &bad, &cfg).err(),
            Some(LossError::SegmentationOutOfRange {
                vertex: 1,
                joint: 22,
                ..
            })
        ));
        cfg.fingertip_bones = vec![[5, 6]];
        assert_eq!(
            PenetrationLoss::new(&parents, &seg, &cfg).err(),
            Some(LossError::NotABone {
                parent: 5,
                child: 6,
                actual: Some(7)
            })
        );
        cfg.fingertip_bones = vec![];
        cfg.palm_joints = vec![40];
        assert!(matches!(
            PenetrationLoss::new(&parents, &seg, &cfg).err(),
            Some(LossError::ConfigJointOutOfRange { joint: 40, .. })
        ));
    }

    #[test]
    fn non_finite_inputs_give_a_nan_loss_not_a_panic() {
        // The finger pushed into the palm, then one coordinate made NaN.
        let (loss, rest_joints, verts) = finger_over_palm(4, NonRigidReduction::AbsMean);
        let v = verts.len();
        let posed = [[0.0, 0.0, 10.0], [10.0, 0.0, 5.5], [10.0, 0.0, -6.0]];
        let inputs = [flat(&rest_joints), flat(&verts), flat(&posed), flat(&verts)];
        let total = |x: &[Vec<f64>; 4]| {
            let t = loss.forward(
                &tensor(&x[0], [1, 3, 3]),
                &tensor(&x[1], [1, v, 3]),
                tensor(&x[2], [1, 3, 3]),
                tensor(&x[3], [1, v, 3]),
            );
            scalar(t.total)
        };
        assert!(total(&inputs).is_finite());
        for which in 0..4 {
            for value in [f64::NAN, f64::INFINITY] {
                let mut bad = inputs.clone();
                bad[which][4] = value;
                assert!(total(&bad).is_nan(), "input {which} = {value}");
            }
        }
    }
}
