//! The ground-truth subject: its shape drawn from the template, and its
//! rest mesh and skeleton.

#[allow(unused_imports)]
use super::*;

/// The drawn subject, saved as `synth_subject_N.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubjectShape {
    /// Scale of the bone ending at each joint (its rest offset from its
    /// parent), 1 for the root. `[22]`
    pub bone_length_scale: Vec<f64>,
    /// Skin thickness change (mm, along the rest vertex normal) per joint,
    /// blended over the vertices with the skinning weights. `[22]`
    pub thickness_mm: Vec<f64>,
    /// Scale of the palm width along the wrist's local z (the thumb side),
    /// applied to the wrist-weighted vertices about their weighted centroid
    /// and to the lateral rest offsets of the wrist's children.
    pub palm_width_scale: f64,
    /// Palm-side bulge (mm per radian of flexion about local z): a vertex
    /// moves along its normal by `b * angle_j * 4 w (1 - w) * max(0, n . y_j)`
    /// for each flexed joint `j`, `w` its skinning weight of `j`, `y_j` the
    /// joint's volar axis.
    pub bulge_mm_per_rad: f64,
    /// Skin colour (RGB8) of the renders.
    pub skin_rgb: [u8; 3],
    /// Background gradient colours (top, bottom; RGB8).
    pub background_rgb: [[u8; 3]; 2],
    /// The resulting skeleton corrective `dS` `[22][3]` (mm, parent frame)
    /// that [`pose_hand_f64`] takes.
    pub skeleton_corrective: Vec<[f64; 3]>,
    /// Whether contact deformation is modelled (the palm skin pushed out of
    /// the fingertips; always on in this studio, recorded so that a reader
    /// of the file knows what the scans contain).
    pub contact_deformation: bool,
}

impl SubjectShape {
    /// Draws a subject.
    pub fn sample(rig: &RigData, variation: &SubjectVariationConfig, rng: &mut SynthRng) -> Self {
        let nj = rig.parents.len();
        let (bone_length_scale, thickness_mm): (Vec<f64>, Vec<f64>) = match variation.population {
            Population::Independent => {
                let bones = (0..nj)
                    .map(|j| match rig.parents[j] {
                        None => 1.0,
                        Some(p) if rig.parents[p].is_none() => {
                            1.0 + rng.symmetric(0.5 * variation.bone_length)
                        }
                        Some(_) => 1.0 + rng.symmetric(variation.bone_length),
                    })
                    .collect();
                let thickness = (0..nj)
                    .map(|_| rng.symmetric(variation.thickness_mm))
                    .collect();
                (bones, thickness)
            }
            Population::Factored => {
                let (size, fingers, slender) =
                    (rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0));
                let r = variation.bone_length;
                let bones = (0..nj)
                    .map(|j| match rig.parents[j] {
                        None => 1.0,
                        Some(p) if rig.parents[p].is_none() => {
                            1.0 + 0.5 * r * (0.6 * size + 0.1 * rng.symmetric(1.0))
                        }
                        Some(_) => {
                            1.0 + r * (0.6 * size + 0.4 * fingers + 0.1 * rng.symmetric(1.0))
                        }
                    })
                    .collect();
                let t = variation.thickness_mm;
                let thickness = (0..nj)
                    .map(|_| t * (0.8 * slender + 0.2 * rng.symmetric(1.0)))
                    .collect();
                (bones, thickness)
            }
        };
        let palm_width_scale = 1.0 + rng.symmetric(variation.palm_width);
        let bulge_mm_per_rad = variation.bulge_mm_per_rad * (0.5 + 0.5 * rng.uniform());
        let jitter =
            |rng: &mut SynthRng, c: f64, a: f64| (c + rng.symmetric(a)).clamp(0.0, 255.0) as u8;
        let skin_rgb = [
            jitter(rng, 215.0, 30.0),
            jitter(rng, 165.0, 30.0),
            jitter(rng, 140.0, 30.0),
        ];
        let grey_top = rng.uniform() * 80.0 + 40.0;
        let grey_bottom = rng.uniform() * 60.0 + 10.0;
        let background_rgb = [
            [grey_top as u8, grey_top as u8, (grey_top + 20.0) as u8],
            [grey_bottom as u8; 3],
        ];
        let mut skeleton_corrective = vec![[0.0; 3]; nj];
        for j in 0..nj {
            let Some(p) = rig.parents[j] else { continue };
            let t = [
                rig.local_pose[j][0][3],
                rig.local_pose[j][1][3],
                rig.local_pose[j][2][3],
            ];
            for i in 0..3 {
                skeleton_corrective[j][i] = (bone_length_scale[j] - 1.0) * t[i];
            }
            if rig.parents[p].is_none() {
                // Lateral offset in the wrist frame: local z.
                skeleton_corrective[j][2] += (palm_width_scale - 1.0) * t[2] * bone_length_scale[j];
            }
        }
        SubjectShape {
            bone_length_scale,
            thickness_mm,
            palm_width_scale,
            bulge_mm_per_rad,
            skin_rgb,
            background_rgb,
            skeleton_corrective,
            contact_deformation: true,
        }
    }
}

/// Rest-space quantities of the subject shared by every frame.
pub(super) struct SubjectRest {
    /// Pose-independent vertex offsets (thickness + palm width). `[V][3]`
    pub(super) static_offset: Vec<[f64; 3]>,
    /// Rest vertex normals. `[V][3]`
    pub(super) normals: Vec<[f64; 3]>,
    /// `max(0, n_v . y_j)` row-major `[V * J]`.
    pub(super) volar: Vec<f64>,
}

pub(super) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(super) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(super) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(super) fn normalized(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 { a.map(|x| x / n) } else { a }
}

/// Area-weighted vertex normals of a counter-clockwise mesh.
pub(super) fn vertex_normals(verts: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut n = vec![[0.0; 3]; verts.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| verts[i as usize]);
        let fn_ = cross(sub(b, a), sub(c, a));
        for &i in f {
            for k in 0..3 {
                n[i as usize][k] += fn_[k];
            }
        }
    }
    n.into_iter().map(normalized).collect()
}

pub(super) fn column(m: &[[f64; 4]; 4], c: usize) -> [f64; 3] {
    [m[0][c], m[1][c], m[2][c]]
}

impl SubjectRest {
    pub(super) fn new(rig: &RigData, faces: &[[u32; 3]], shape: &SubjectShape) -> Self {
        let nj = rig.parents.len();
        let nv = rig.template_vertices.len();
        let normals = vertex_normals(&rig.template_vertices, faces);
        let root = rig.parents.iter().position(Option::is_none).unwrap_or(0);
        let lateral = normalized(column(&rig.global_pose[root], 2));
        // Wrist-weighted centroid.
        let (mut centre, mut wsum) = ([0.0; 3], 0.0);
        for (v, x) in rig.template_vertices.iter().enumerate() {
            let w = rig.skinning_weights[v * nj + root];
            wsum += w;
            for k in 0..3 {
                centre[k] += w * x[k];
            }
        }
        if wsum > 0.0 {
            centre = centre.map(|c| c / wsum);
        }
        let mut static_offset = vec![[0.0; 3]; nv];
        let mut volar = vec![0.0; nv * nj];
        let volar_axes: Vec<[f64; 3]> = rig
            .global_pose
            .iter()
            .map(|g| normalized(column(g, 1)))
            .collect();
        for v in 0..nv {
            let weights = &rig.skinning_weights[v * nj..(v + 1) * nj];
            let thick: f64 = weights
                .iter()
                .zip(&shape.thickness_mm)
                .map(|(w, t)| w * t)
                .sum();
            let palm = weights[root]
                * (shape.palm_width_scale - 1.0)
                * dot(sub(rig.template_vertices[v], centre), lateral);
            for k in 0..3 {
                static_offset[v][k] = thick * normals[v][k] + palm * lateral[k];
            }
            for j in 0..nj {
                volar[v * nj + j] = dot(normals[v], volar_axes[j]).max(0.0);
            }
        }
        SubjectRest {
            static_offset,
            normals,
            volar,
        }
    }

    /// Static offsets plus the pose-dependent bulge for `euler`.
    pub(super) fn offsets(
        &self,
        rig: &RigData,
        shape: &SubjectShape,
        euler: &[[f64; 3]],
    ) -> Vec<[f64; 3]> {
        let nj = rig.parents.len();
        let flex: Vec<f64> = euler.iter().map(|e| e[2].max(0.0)).collect();
        (0..self.static_offset.len())
            .map(|v| {
                let mut b = 0.0;
                for j in 0..nj {
                    if flex[j] > 0.0 {
                        let w = rig.skinning_weights[v * nj + j];
                        b += flex[j] * 4.0 * w * (1.0 - w) * self.volar[v * nj + j];
                    }
                }
                b *= shape.bulge_mm_per_rad;
                let mut o = self.static_offset[v];
                for k in 0..3 {
                    o[k] += b * self.normals[v][k];
                }
                o
            })
            .collect()
    }
}
