//! Frames, their exact ground truth, and [`synthesize`]: the whole
//! capture written in the reference layout.

#[allow(unused_imports)]
use super::*;

/// The exact ground truth of one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// Global frame number.
    pub frame: u32,
    /// Sequence name.
    pub sequence: String,
    /// Whether the sequence is a test sequence.
    pub test: bool,
    /// Keyframe interpolation: `(from, to, t)`: `euler = (1-t) from + t to`.
    pub keyframes: (String, String, f64),
    /// Euler angles `[22][3]` (radians) given to [`pose_hand_f64`] with
    /// [`RootF64::Rest`] and the subject's skeleton corrective.
    pub euler: Vec<[f64; 3]>,
    /// `world_from_model` rotation `R` (row-major):
    /// `x_world = R (x_model - model_centre) + translation`.
    pub world_rotation: [[f64; 3]; 3],
    /// World translation (mm).
    pub world_translation: [f64; 3],
    /// Noise-free world joints `[22][3]` (mm).
    pub joints_world: Vec<[f64; 3]>,
    /// Palm vertices moved by the contact deformation (fingertips pressing
    /// into the palm).
    #[serde(default)]
    pub contact_vertices: usize,
}

/// `synth_ground_truth_N.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Subject number.
    pub subject: u32,
    /// Seed.
    pub seed: u64,
    /// The model-space point mapped near the world origin (template vertex
    /// mean, mm).
    pub model_centre: [f64; 3],
    /// Standard deviation of the keypoint file noise (mm).
    pub annotation_noise_mm: f64,
    /// Every frame.
    pub frames: Vec<FrameTruth>,
}

/// What a run wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthSummary {
    /// Number of frames.
    pub frames: usize,
    /// Camera names.
    pub cameras: Vec<String>,
    /// Number of images (= depth maps).
    pub images: usize,
    /// Split written to `splits.json`.
    pub split: SplitConfig,
}

/// Path of `synth_subject_N.json`.
pub fn subject_path(out: &Path, subject: u32) -> PathBuf {
    out.join(format!("synth_subject_{subject}.json"))
}

/// Path of `synth_ground_truth_N.json`.
pub fn ground_truth_path(out: &Path, subject: u32) -> PathBuf {
    out.join(format!("synth_ground_truth_{subject}.json"))
}

/// Path of `synth_texture_N.png` (the textured skin's albedo).
pub fn texture_path(out: &Path, subject: u32) -> PathBuf {
    out.join(format!("synth_texture_{subject}.png"))
}

/// Path of `synth_cameras_N.json` (each camera's [`CameraResponse`]).
pub fn camera_responses_path(out: &Path, subject: u32) -> PathBuf {
    out.join(format!("synth_cameras_{subject}.json"))
}

/// The ambient share of the textured skin's shading.
const TEXTURED_AMBIENT: f32 = 0.6;

/// The random stream of the skin texture and the camera responses (apart
/// from the subject's, so a flat-skinned capture draws the same subject).
const SKIN_TEXTURE_STREAM: u64 = 0x7e57_0000_0000;

fn write_texture_png(
    path: &Path,
    image: &dhm_raster::texture::ColorImage,
) -> Result<(), SynthError> {
    let rgb: Vec<u8> = image
        .rgb
        .iter()
        .flat_map(|c| c.map(|x| (x * 255.0).round().clamp(0.0, 255.0) as u8))
        .collect();
    let img = image::RgbImage::from_raw(image.width, image.height, rgb)
        .expect("a texture's pixel count matches its size");
    let bytes = dhm_raster::rgb_png(&img)?;
    dhm_model::atomic::write_atomic(path, &bytes)
        .map_err(|e| SynthError::Data(DataError::io(path, e)))
}

/// Path of `splits.json`.
pub fn splits_path(out: &Path) -> PathBuf {
    out.join("splits.json")
}

pub(super) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SynthError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| SynthError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    dhm_model::atomic::write_atomic(path, text.as_bytes())
        .map_err(|e| SynthError::Data(DataError::io(path, e)))
}

/// Rotation matrix of `angle` about unit `axis` (Rodrigues).
pub(super) fn axis_angle(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let [x, y, z] = axis;
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

pub(super) fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

pub(super) struct PlannedFrame {
    pub(super) frame: u32,
    pub(super) sequence: String,
    pub(super) test: bool,
    pub(super) from: String,
    pub(super) to: String,
    pub(super) t: f64,
}

pub(super) fn plan_frames(config: &SynthConfig) -> Vec<PlannedFrame> {
    let mut out = Vec::new();
    let seqs = config
        .train_sequences
        .iter()
        .map(|s| (s, false))
        .chain(config.test_sequences.iter().map(|s| (s, true)));
    for (s, test) in seqs {
        let k = s.keyframes.len();
        for f in 0..s.frames {
            let pos = if s.frames == 1 || k == 1 {
                0.0
            } else {
                f as f64 * (k - 1) as f64 / (s.frames - 1) as f64
            };
            let i = (pos.floor() as usize).min(k - 1);
            let j = (i + 1).min(k - 1);
            out.push(PlannedFrame {
                frame: out.len() as u32,
                sequence: s.name.clone(),
                test,
                from: s.keyframes[i].clone(),
                to: s.keyframes[j].clone(),
                t: if i == j { 0.0 } else { pos - i as f64 },
            });
        }
    }
    out
}

pub(super) fn gradient_background(w: u32, h: u32, colours: [[u8; 3]; 2]) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |_, y| {
        let t = y as f64 / (h.max(2) - 1) as f64;
        image::Rgb(std::array::from_fn(|k| {
            ((1.0 - t) * colours[0][k] as f64 + t * colours[1][k] as f64).round() as u8
        }))
    })
}

/// The random stream a capture of `seed` draws its subject from (so that
/// other writers can render the same person).
pub(super) fn capture_subject_rng(seed: u64) -> SynthRng {
    SynthRng::new(seed, u64::MAX)
}

/// A subject's rest offsets and its fingertip-palm contact model (built on
/// its rest pose).
pub(super) fn rest_and_contact(
    rig: &dhm_skin::RigData,
    faces: &[[u32; 3]],
    segmentation: &[usize],
    shape: &SubjectShape,
) -> (SubjectRest, ContactModel) {
    let rest = SubjectRest::new(rig, faces, shape);
    let zero = vec![[0.0; 3]; JOINT_COUNT];
    let posed = pose_hand_f64(
        rig,
        &zero,
        &shape.skeleton_corrective,
        Some(&rest.offsets(rig, shape, &zero)),
        &RootF64::Rest,
    );
    let contact = ContactModel::new(&posed.vertices, &posed.joints, segmentation);
    (rest, contact)
}

/// Runs the studio for `count` subjects into one dataset root, as the
/// authors' data holds several: subject `config.subject + k` is drawn with
/// seed `config.seed + k` (a different person: bone lengths, thickness,
/// palm width, bulges, skin) and captured in the same poses by the same
/// cameras; every subject has its own `subject_N` folders and ground-truth
/// files. Returns each subject's summary.
pub fn synthesize_subjects(
    config: &SynthConfig,
    count: u32,
    library: &PoseLibrary,
    out: &Path,
) -> Result<Vec<SynthSummary>, SynthError> {
    if count == 0 {
        return Err(config_error("subjects", "must be at least 1"));
    }
    (0..count)
        .map(|k| {
            let c = SynthConfig {
                subject: config.subject + k,
                seed: config.seed + k as u64,
                ..config.clone()
            };
            synthesize(&c, library, out)
        })
        .collect()
}

/// Runs the studio: writes the whole dataset under `out` (see the module
/// docs) and returns what it wrote. The pose names come from `library`.
pub fn synthesize(
    config: &SynthConfig,
    library: &PoseLibrary,
    out: &Path,
) -> Result<SynthSummary, SynthError> {
    config.validate(library)?;
    let model = HandModel::load(&config.hand_model_dir)?;
    let rig = model.rig_data();
    let faces_idx = model.faces().to_vec();
    let nv = rig.template_vertices.len();
    let faces = Faces::new(faces_idx.clone(), nv)?;
    let layout = DatasetLayout::new(out);
    let subject = config.subject;

    let shape = SubjectShape::sample(
        rig,
        &config.variation,
        &mut capture_subject_rng(config.seed),
    );
    let (rest, contact) = rest_and_contact(rig, &faces_idx, model.segmentation(), &shape);
    write_json(&subject_path(out, subject), &shape)?;

    let calibrations = camera_rig(&config.cameras)?;
    write_krt(&layout.krt_path(), &calibrations)?;
    let cameras: Vec<Camera> = calibrations.iter().map(camera_from_calibration).collect();
    let background = gradient_background(
        config.cameras.width,
        config.cameras.height,
        shape.background_rgb,
    );
    let (albedo, responses) = match config.skin {
        SkinLook::Flat => (Albedo::Flat(shape.skin_rgb), None),
        SkinLook::Textured => {
            let files = model.files();
            let uvs: Vec<[f32; 2]> = files.uvs.iter().map(|p| p.map(|x| x as f32)).collect();
            if files.face_uvs.len() != faces_idx.len() {
                return Err(config_error(
                    "skin",
                    format!(
                        "`textured` needs texture coordinates on every face of {}",
                        config.hand_model_dir.join("hand.obj").display()
                    ),
                ));
            }
            let image = skin_texture(
                rig,
                &faces_idx,
                &uvs,
                &files.face_uvs,
                shape.skin_rgb,
                SKIN_TEXTURE_SIZE,
                &mut SynthRng::new(config.seed, SKIN_TEXTURE_STREAM),
            )?;
            write_texture_png(&texture_path(out, subject), &image)?;
            let mut rng = SynthRng::new(config.seed, SKIN_TEXTURE_STREAM + 1);
            let responses: Vec<CameraResponse> = (0..calibrations.len())
                .map(|_| CameraResponse::sample(&mut rng))
                .collect();
            write_json(&camera_responses_path(out, subject), &responses)?;
            let texture = UvTexture {
                uvs,
                face_uvs: files.face_uvs.clone(),
                image,
            };
            (
                Albedo::Texture(std::sync::Arc::new(texture)),
                Some(responses),
            )
        }
    };
    let shade_config = ShadeConfig {
        albedo,
        // The textured skin is lit like a capture studio's diffuse light,
        // so that the skin's own pattern, not the shading, fills the image.
        ambient: match config.skin {
            SkinLook::Flat => 0.25,
            SkinLook::Textured => TEXTURED_AMBIENT,
        },
        normals: ShadingNormals::Smooth,
    };
    let raster_config = RasterConfig::default();

    let mut centre = [0.0; 3];
    for x in &rig.template_vertices {
        for k in 0..3 {
            centre[k] += x[k] / nv as f64;
        }
    }

    let split = SplitConfig {
        train_sequences: config
            .train_sequences
            .iter()
            .map(|s| s.name.clone())
            .collect(),
        test_sequences: config
            .test_sequences
            .iter()
            .map(|s| s.name.clone())
            .collect(),
    };
    write_json(&splits_path(out), &split)?;

    let plan = plan_frames(config);
    let bar = match config.progress {
        ProgressDisplay::Bar => ProgressBar::new(plan.len() as u64),
        ProgressDisplay::Hidden => ProgressBar::hidden(),
    };
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {per_sec}  ETA {eta}  {msg}")
    {
        bar.set_style(style);
    }

    let mut truths = Vec::with_capacity(plan.len());
    for pf in &plan {
        bar.set_message(pf.sequence.clone());
        let mut rng = SynthRng::new(config.seed, pf.frame as u64);
        let e0 = library.pose(&pf.from)?.euler();
        let e1 = library.pose(&pf.to)?.euler();
        let mut euler: Vec<[f64; 3]> = (0..JOINT_COUNT)
            .map(|j| std::array::from_fn(|k| (1.0 - pf.t) * e0[j][k] + pf.t * e1[j][k]))
            .collect();
        if !pf.test && config.train_pose_jitter_deg > 0.0 {
            // Its own stream, so the wrist motion and noise draws stay put.
            let mut jitter = SynthRng::new(config.seed, 0x6a17_0000 + pf.frame as u64);
            for (j, a) in dhm_skin::dof_entries() {
                euler[j][a] += jitter.symmetric(config.train_pose_jitter_deg).to_radians();
            }
        }
        let offsets = rest.offsets(rig, &shape, &euler);
        let mut posed = pose_hand_f64(
            rig,
            &euler,
            &shape.skeleton_corrective,
            Some(&offsets),
            &RootF64::Rest,
        );
        let contact_vertices = contact.apply(&mut posed.vertices, &posed.joints);
        let axis = normalized([rng.normal(), rng.normal(), rng.normal()]);
        let angle = rng
            .symmetric(config.wrist_motion.max_rotation_deg)
            .to_radians();
        let world_rotation = axis_angle(axis, angle);
        let world_translation: [f64; 3] =
            std::array::from_fn(|_| rng.symmetric(config.wrist_motion.max_translation_mm));
        let to_world = |p: [f64; 3]| {
            let r = mat_vec(&world_rotation, sub(p, centre));
            [
                r[0] + world_translation[0],
                r[1] + world_translation[1],
                r[2] + world_translation[2],
            ]
        };
        let verts_world: Vec<[f64; 3]> = posed.vertices.iter().map(|&p| to_world(p)).collect();
        let joints_world: Vec<[f64; 3]> = posed.joints.iter().map(|&p| to_world(p)).collect();

        // Keypoints (noisy if configured), thumb0 never annotated.
        let mut annotation = JointAnnotation {
            joints: [[0.0; 3]; JOINT_COUNT],
            valid: [true; JOINT_COUNT],
        };
        annotation.valid[THUMB0] = false;
        for j in 0..JOINT_COUNT {
            let noise: [f64; 3] =
                std::array::from_fn(|_| config.annotation_noise_mm * rng.normal());
            if j != THUMB0 {
                annotation.joints[j] = std::array::from_fn(|k| joints_world[j][k] + noise[k]);
            }
        }
        write_keypoints(&layout.keypoints_path(subject, pf.frame), &annotation)?;
        write_ply(
            &layout.scan_path(subject, pf.frame),
            &TriangleMesh {
                positions: verts_world.clone(),
                triangles: faces_idx.clone(),
            },
            PlyFormat::BinaryLittleEndian,
        )?;

        let verts_f32: Vec<[f32; 3]> = verts_world.iter().map(|p| p.map(|x| x as f32)).collect();
        cameras
            .par_iter()
            .zip(&calibrations)
            .enumerate()
            .try_for_each(|(ci, (cam, calib))| -> Result<(), SynthError> {
                let frags = dhm_raster::rasterize(&verts_f32, &faces, cam, &raster_config);
                let mut img = dhm_raster::shade(
                    &verts_f32,
                    &faces,
                    cam,
                    &frags,
                    &shade_config,
                    Some(&background),
                )?;
                if let Some(r) = &responses {
                    for p in img.pixels_mut() {
                        p.0 = r[ci].apply(p.0);
                    }
                }
                let depth = DepthMap {
                    width: frags.width,
                    height: frags.height,
                    depth: frags.depth,
                };
                write_depth_map(
                    &layout.depth_path(subject, pf.frame, &calib.name),
                    &depth,
                    PickleProtocol::V2,
                )?;
                let path = layout.image_path(subject, &pf.sequence, &calib.name, pf.frame);
                let mut jpeg = Vec::new();
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, config.jpeg_quality)
                    .encode_image(&img)
                    .map_err(|e| SynthError::Image {
                        path: path.clone(),
                        message: e.to_string(),
                    })?;
                dhm_model::atomic::write_atomic(&path, &jpeg)
                    .map_err(|e| SynthError::Data(DataError::io(&path, e)))?;
                Ok(())
            })?;

        truths.push(FrameTruth {
            frame: pf.frame,
            sequence: pf.sequence.clone(),
            test: pf.test,
            keyframes: (pf.from.clone(), pf.to.clone(), pf.t),
            euler,
            world_rotation,
            world_translation,
            joints_world,
            contact_vertices,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();

    write_json(
        &ground_truth_path(out, subject),
        &GroundTruth {
            subject,
            seed: config.seed,
            model_centre: centre,
            annotation_noise_mm: config.annotation_noise_mm,
            frames: truths,
        },
    )?;
    Ok(SynthSummary {
        frames: plan.len(),
        cameras: calibrations.iter().map(|c| c.name.clone()).collect(),
        images: plan.len() * calibrations.len(),
        split,
    })
}
