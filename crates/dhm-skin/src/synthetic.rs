//! Seeded synthetic rigs with the reference hierarchy, for tests and
//! benchmarks that must not depend on the bundled asset.

use crate::euler::rotation_from_euler_f64;
use crate::mat64::{IDENTITY4, Mat4, mul4, rigid4};
use crate::rig::RigData;
use crate::rng::SplitMix64;
use crate::skeleton::REFERENCE_PARENTS;
use crate::skeleton::topological_order;

/// Inverse of a rigid 4x4 transform.
pub fn rigid_inverse(m: &Mat4) -> Mat4 {
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = m[j][i];
        }
    }
    let t = [
        -(r[0][0] * m[0][3] + r[0][1] * m[1][3] + r[0][2] * m[2][3]),
        -(r[1][0] * m[0][3] + r[1][1] * m[1][3] + r[1][2] * m[2][3]),
        -(r[2][0] * m[0][3] + r[2][1] * m[1][3] + r[2][2] * m[2][3]),
    ];
    rigid4(&r, t)
}

/// A random rig with the 22-joint reference hierarchy: random joint frames,
/// bones 15-40 mm, `num_vertices` vertices scattered around the joints, each
/// weighted to its joint and that joint's parent.
pub fn random_reference_rig(seed: u64, num_vertices: usize) -> RigData {
    let mut rng = SplitMix64::new(seed);
    let parents = REFERENCE_PARENTS.to_vec();
    let nj = parents.len();
    let mut local_pose = vec![IDENTITY4; nj];
    for (j, lp) in local_pose.iter_mut().enumerate() {
        let e = [
            rng.uniform(-0.6, 0.6),
            rng.uniform(-0.6, 0.6),
            rng.uniform(-0.6, 0.6),
        ];
        let t = if parents[j].is_none() {
            [
                rng.uniform(-50.0, 50.0),
                rng.uniform(-50.0, 50.0),
                rng.uniform(-50.0, 50.0),
            ]
        } else {
            [
                rng.uniform(15.0, 40.0),
                rng.uniform(-5.0, 5.0),
                rng.uniform(-5.0, 5.0),
            ]
        };
        *lp = rigid4(&rotation_from_euler_f64(e), t);
    }
    let mut global_pose = vec![IDENTITY4; nj];
    for j in topological_order(&parents) {
        global_pose[j] = match parents[j] {
            None => local_pose[j],
            Some(p) => mul4(&global_pose[p], &local_pose[j]),
        };
    }
    let global_pose_inv = global_pose.iter().map(rigid_inverse).collect();
    let mut template_vertices = Vec::with_capacity(num_vertices);
    let mut skinning_weights = vec![0.0; num_vertices * nj];
    for v in 0..num_vertices {
        let j = rng.index(nj);
        let g = &global_pose[j];
        template_vertices.push([
            g[0][3] + rng.uniform(-8.0, 8.0),
            g[1][3] + rng.uniform(-8.0, 8.0),
            g[2][3] + rng.uniform(-8.0, 8.0),
        ]);
        let w = rng.uniform(0.3, 1.0);
        skinning_weights[v * nj + j] += w;
        let other = parents[j].unwrap_or(j);
        skinning_weights[v * nj + other] += 1.0 - w;
    }
    RigData {
        parents,
        local_pose,
        global_pose,
        global_pose_inv,
        template_vertices,
        skinning_weights,
    }
}
