//! Contact deformation: the palm skin pushed out of the fingertips' volume.

#[allow(unused_imports)]
use super::*;

/// The distal bones (distal joint, fingertip) of the four fingers whose tips
/// can press into the palm.
pub(super) const DISTAL_BONES: [(usize, usize); 4] = [
    (joint::INDEX3, joint::INDEX_NULL),
    (joint::MIDDLE3, joint::MIDDLE_NULL),
    (joint::RING3, joint::RING_NULL),
    (joint::PINKY3, joint::PINKY_NULL),
];

/// Spheres per distal bone, at `0, 0.1, ..., 0.9` along it (as the
/// penetration loss places them).
pub(super) const CONTACT_SPHERES: usize = 10;

/// Contact deformation of the ground-truth subject: the palm skin (vertices
/// whose dominant joint is the wrist or thumb1, the penetration loss's skin)
/// is pushed out of the fingertip volume, modelled as spheres along each
/// distal bone with the radius of the subject's rest-pose finger there.
/// A palm vertex inside a sphere moves radially onto its surface, so the
/// "scan" shows the palm dented by the fingertip and no interpenetration.
#[derive(Clone, Debug)]
pub(super) struct ContactModel {
    pub(super) palm: Vec<usize>,
    pub(super) radii: Vec<[f64; CONTACT_SPHERES]>,
}

pub(super) fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    std::array::from_fn(|k| a[k] + t * (b[k] - a[k]))
}

pub(super) fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = sub(a, b);
    dot(d, d).sqrt()
}

impl ContactModel {
    /// Radii from the subject's rest pose (`rest_verts`, `rest_joints`).
    pub(super) fn new(
        rest_verts: &[[f64; 3]],
        rest_joints: &[[f64; 3]],
        segmentation: &[usize],
    ) -> Self {
        let palm = (0..rest_verts.len())
            .filter(|&v| segmentation[v] == joint::WRIST || segmentation[v] == joint::THUMB1)
            .collect();
        let radii = DISTAL_BONES
            .iter()
            .map(|&(a, b)| {
                std::array::from_fn(|k| {
                    let c = lerp3(
                        rest_joints[a],
                        rest_joints[b],
                        k as f64 / CONTACT_SPHERES as f64,
                    );
                    rest_verts
                        .iter()
                        .map(|&p| distance(p, c))
                        .fold(f64::INFINITY, f64::min)
                })
            })
            .collect();
        Self { palm, radii }
    }

    /// Pushes the palm vertices of a posed mesh out of every fingertip
    /// sphere (two passes, as leaving one sphere can enter a neighbour);
    /// returns how many vertices moved.
    pub(super) fn apply(&self, verts: &mut [[f64; 3]], joints: &[[f64; 3]]) -> usize {
        let mut moved = std::collections::BTreeSet::new();
        for _ in 0..2 {
            for &v in &self.palm {
                for (bone, &(a, b)) in DISTAL_BONES.iter().enumerate() {
                    for k in 0..CONTACT_SPHERES {
                        let c = lerp3(joints[a], joints[b], k as f64 / CONTACT_SPHERES as f64);
                        let r = self.radii[bone][k];
                        let d = distance(verts[v], c);
                        if d < r && d > 1e-9 {
                            let dir = sub(verts[v], c);
                            verts[v] = std::array::from_fn(|i| c[i] + dir[i] * r / d);
                            moved.insert(v);
                        }
                    }
                }
            }
        }
        moved.len()
    }

    /// The deepest remaining penetration of a palm vertex into a sphere
    /// (mm; <= 0 when none).
    #[cfg(test)]
    pub(super) fn max_penetration(&self, verts: &[[f64; 3]], joints: &[[f64; 3]]) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for &v in &self.palm {
            for (bone, &(a, b)) in DISTAL_BONES.iter().enumerate() {
                for k in 0..CONTACT_SPHERES {
                    let c = lerp3(joints[a], joints[b], k as f64 / CONTACT_SPHERES as f64);
                    worst = worst.max(self.radii[bone][k] - distance(verts[v], c));
                }
            }
        }
        worst
    }
}
