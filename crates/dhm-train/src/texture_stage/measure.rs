//! What the stage measures before and after: texel spread over the
//! frames, sliding and drift against the studio's exact meshes, the
//! report and its pictures.

use super::*;

/// Before and after of the stage, over every training frame at its fitted
/// pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TextureReport {
    /// The source run.
    pub from: PathBuf,
    /// Training frames measured.
    pub frames: usize,
    /// The subject model of the source run.
    pub before: SurfaceSliding,
    /// The fine-tuned one.
    pub after: SurfaceSliding,
    /// The studio's exact meshes: the texel spread that shading, camera
    /// responses and image resampling leave when nothing slides.
    pub truth: SurfaceSliding,
}

/// How much the surface slides between frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SurfaceSliding {
    /// Mean over texels seen in at least 3 frames of the per-texel
    /// standard deviation of the frames' textures (0-1 colour units).
    pub texel_spread: f64,
    /// Texels counted in `texel_spread`.
    pub texels: usize,
    /// Mean length of the part of each vertex's error tangent to the true
    /// surface (mm): sliding over the skin.
    pub tangential_drift_mm: f64,
    /// How much that tangential error changes from frame to frame (mm):
    /// per vertex the standard deviation over the frames of its tangential
    /// error in a frame that moves with the true skin, mean over vertices.
    /// The supplement's "sliding"; a constant offset does not count.
    pub sliding_mm: f64,
    /// Mean length of the part along the true normal (mm): off the skin.
    pub normal_error_mm: f64,
    /// Mean vertex error (mm), the fitted pose's `V_err`.
    pub v_err_mm: f64,
    /// Mean joint error (mm), the fitted pose's `P_err`.
    pub p_err_mm: f64,
}

/// Texel spread, tangential drift and errors of posed meshes (`[F][V]`
/// world mm) and joints (`[F][J]`) of every training frame against the
/// studio's exact ones.
#[allow(clippy::too_many_arguments)]
pub(super) fn measure_sliding(
    posed: &PosedFrames,
    s: &Setup,
    samples: &[Sample],
    frames: &Frames,
    views: &FrameViews,
    map: &TexelMap,
    unwrap: &UnwrapConfig,
    truth: &[TrueFrame],
) -> (SurfaceSliding, Vec<Option<f64>>) {
    let (verts, joints) = posed;
    let textures: Vec<UnwrappedTexture> = verts
        .iter()
        .zip(&views.views)
        .map(|(v, vs)| frame_texture(v, s, map, vs, unwrap))
        .collect();
    let spread = texel_spread(&textures, 3);
    let seen: Vec<f64> = spread.iter().flatten().copied().collect();
    let (mut tangential, mut normal, mut verr, mut perr) = (0.0, 0.0, 0.0, 0.0);
    let (mut nvert, mut njoint) = (0usize, 0usize);
    // Per vertex, its tangential error in a frame that moves with the true
    // skin (the normal and the direction to a fixed neighbour): sums of the
    // two coordinates and of their squares over the frames.
    let nv = truth.first().map_or(0, |t| t.vertices.len());
    let anchor = neighbour_of_each_vertex(s.hand.hand_model.faces(), nv);
    let mut moments = vec![[0.0f64; 4]; nv];
    for (f, t) in truth.iter().enumerate() {
        for (k, (tv, n)) in t.vertices.iter().zip(&t.normals).enumerate() {
            let p = verts[f][k].map(f64::from);
            let d = sub(p, *tv);
            let along = dot(d, *n);
            let tang = sub(d, scale(*n, along));
            tangential += dot(tang, tang).sqrt();
            normal += along.abs();
            verr += dot(d, d).sqrt();
            nvert += 1;
            let e = sub(t.vertices[anchor[k]], *tv);
            let t1 = unit(sub(e, scale(*n, dot(e, *n))));
            let t2 = cross(*n, t1);
            let (a, b) = (dot(tang, t1), dot(tang, t2));
            let m = &mut moments[k];
            m[0] += a;
            m[1] += b;
            m[2] += a * a;
            m[3] += b * b;
        }
        let valid = &samples[frames.first_sample[f]].joints.valid;
        for (j, tj) in t.joints.iter().enumerate() {
            if !valid[j] {
                continue;
            }
            let d = sub(joints[f][j], *tj);
            perr += dot(d, d).sqrt();
            njoint += 1;
        }
    }
    let nf = truth.len().max(1) as f64;
    let sliding = moments
        .iter()
        .map(|m| {
            let (ma, mb) = (m[0] / nf, m[1] / nf);
            ((m[2] / nf - ma * ma).max(0.0) + (m[3] / nf - mb * mb).max(0.0)).sqrt()
        })
        .sum::<f64>()
        / nv.max(1) as f64;
    let n = nvert.max(1) as f64;
    (
        SurfaceSliding {
            texel_spread: seen.iter().sum::<f64>() / seen.len().max(1) as f64,
            texels: seen.len(),
            tangential_drift_mm: tangential / n,
            sliding_mm: sliding,
            normal_error_mm: normal / n,
            v_err_mm: verr / n,
            p_err_mm: perr / njoint.max(1) as f64,
        },
        spread,
    )
}

/// For each vertex, another vertex of the first face that holds it (the
/// vertex itself when none does).
pub(super) fn neighbour_of_each_vertex(faces: &[[u32; 3]], nv: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (0..nv).collect();
    let mut set = vec![false; nv];
    for f in faces {
        for k in 0..3 {
            let v = f[k] as usize;
            if v < nv && !set[v] {
                out[v] = f[(k + 1) % 3] as usize;
                set[v] = true;
            }
        }
    }
    out
}

pub(super) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(super) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(super) fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    a.map(|x| x * s)
}

pub(super) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(super) fn unit(a: [f64; 3]) -> [f64; 3] {
    let l = dot(a, a).sqrt();
    if l > 0.0 { scale(a, 1.0 / l) } else { a }
}

/// One training frame of the studio: its exact mesh (world mm), the mesh's
/// vertex normals and the annotated joints.
pub(super) struct TrueFrame {
    pub(super) vertices: Vec<[f64; 3]>,
    pub(super) normals: Vec<[f64; 3]>,
    pub(super) joints: Vec<[f64; 3]>,
}

impl TrueFrame {
    /// The truth as posed meshes and joints, for [`measure_sliding`].
    pub(super) fn posed(truth: &[TrueFrame]) -> PosedFrames {
        (
            truth
                .iter()
                .map(|t| t.vertices.iter().map(|p| p.map(|x| x as f32)).collect())
                .collect(),
            truth.iter().map(|t| t.joints.clone()).collect(),
        )
    }
}

/// The studio's exact mesh of every training frame (world mm), its vertex
/// normals and the exact joints (the annotations when noise-free).
pub(super) fn true_frames(
    s: &Setup,
    config: &RunConfig,
    samples: &[Sample],
    frames: &Frames,
) -> Result<Vec<TrueFrame>> {
    let nv = s.hand.rig.num_vertices();
    frames
        .keys
        .iter()
        .zip(&frames.first_sample)
        .map(|((_, frame), &i)| {
            let path = s.capture.layout.scan_path(config.data.subject, *frame);
            let mesh = read_ply(&path)?;
            anyhow::ensure!(
                mesh.positions.len() == nv,
                "{}: {} vertices, but the hand model has {nv}: the tangential drift needs the studio's scans (same topology)",
                path.display(),
                mesh.positions.len()
            );
            let mut normals = vec![[0.0f64; 3]; nv];
            for t in &mesh.triangles {
                let p = t.map(|k| mesh.positions[k as usize]);
                let e1 = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
                let e2 = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
                let n = [
                    e1[1] * e2[2] - e1[2] * e2[1],
                    e1[2] * e2[0] - e1[0] * e2[2],
                    e1[0] * e2[1] - e1[1] * e2[0],
                ];
                for &k in t {
                    for d in 0..3 {
                        normals[k as usize][d] += n[d];
                    }
                }
            }
            for n in &mut normals {
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
                *n = n.map(|x| x / l);
            }
            Ok(TrueFrame {
                vertices: mesh.positions,
                normals,
                joints: samples[i].joints.joints.to_vec(),
            })
        })
        .collect()
}

/// A grey PNG of a texel spread map (0 black ... 0.1 and above white;
/// texels seen too rarely dark blue).
pub(super) fn spread_png(spread: &[Option<f64>], size: u32) -> Result<Vec<u8>> {
    let mut img = image::RgbImage::new(size, size);
    for (t, v) in spread.iter().enumerate() {
        let p = match v {
            Some(x) => {
                let g = (x / 0.1).clamp(0.0, 1.0) * 255.0;
                [g as u8; 3]
            }
            None => [10, 20, 60],
        };
        img.put_pixel(t as u32 % size, t as u32 / size, image::Rgb(p));
    }
    Ok(dhm_raster::rgb_png(&img)?)
}

pub(super) fn texture_png(t: &UnwrappedTexture) -> Result<Vec<u8>> {
    let rgb: Vec<u8> = t
        .rgb
        .iter()
        .zip(&t.visible)
        .flat_map(|(c, &v)| {
            if v {
                c.map(|x| (x * 255.0).round().clamp(0.0, 255.0) as u8)
            } else {
                [10, 20, 60]
            }
        })
        .collect();
    let img = image::RgbImage::from_raw(t.size, t.size, rgb).expect("size matches");
    Ok(dhm_raster::rgb_png(&img)?)
}

/// The report as a Markdown table.
pub fn report_markdown(r: &TextureReport) -> String {
    let row = |name: &str, m: &SurfaceSliding| {
        format!(
            "| {name} | {:.4} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            m.texel_spread,
            m.texels,
            m.sliding_mm,
            m.tangential_drift_mm,
            m.normal_error_mm,
            m.v_err_mm,
            m.p_err_mm
        )
    };
    format!(
        "# Texture stage\n\nThe subject model of `{}` at the fitted poses of its {} training frames, before and after the texture stage. Texel spread: the per-texel standard deviation of the frames' textures in UV space (0-1 colour), mean over texels seen in at least 3 frames; sliding: per vertex the standard deviation over the frames of its error tangent to the true skin (in a frame moving with the skin), mean over vertices (mm); tangential drift and normal error: the mean length of that error's part tangent to the true surface and along its normal (mm).\n\n| model | texel spread | texels | sliding (mm) | tangential drift (mm) | normal error (mm) | V_err (mm) | P_err (mm) |\n|---|---:|---:|---:|---:|---:|---:|---:|\n{}{}{}",
        r.from.display(),
        r.frames,
        row("before", &r.before),
        row("after", &r.after),
        row("ground truth", &r.truth)
    )
}
