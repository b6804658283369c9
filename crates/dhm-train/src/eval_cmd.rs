//! `dhm eval`: P_err, M_err (both directions) and, where the ground-truth
//! mesh shares the template's topology, the exact per-vertex V_err, on the
//! test split, in the train-mode frame (the root Kabsch-aligned onto the
//! ground-truth joints, as in training). Writes `report.json` /
//! `report.md`, comparison PNGs, and optionally every output mesh as OBJ.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use burn::tensor::{DType, Tensor, TensorData};
use dhm_data::batch::ExampleLoader;
use dhm_data::keypoints::JointAnnotation;
use dhm_data::layout::{SampleRequirements, SplitPart};
use dhm_data::ply::read_ply;
use dhm_losses::UniformLaplacian;
use dhm_losses::metrics::{ReferenceSurface, vertex_errors_mm};
use dhm_losses::self_penetration::SelfPenetrationProbe;
use dhm_losses::skeleton::{DHM_FINGERTIP_BONES, DHM_PALM_JOINTS};
use dhm_model::nn::CorrectiveSwitches;
use dhm_skin::RootMode;
use indicatif::{ProgressBar, ProgressStyle};

use crate::backend::BackendKind;
use crate::loaded_run::LoadedRun;
use crate::mesh_view::{
    ComparisonConfig, FramingConfig, error_colormap, frame_mesh, render_comparison_png,
    write_obj_with_colors,
};
use crate::pose_coverage::nearest_training_pose;
use crate::report::{
    BASELINE_MODEL, CONTACT_RADIUS_MM, EvalReport, FULL_END_TO_END_MODEL, FULL_MODEL,
    GROUND_TRUTH_MODEL, ModelAccumulator, NEAREST_TRAINING_POSE_MODEL, REPORT_JSON,
};
use crate::run_config::{ModelVariant, RunConfig};

/// A frame's scan: its surface BVH, vertices and triangles (`None`: no PLY).
type ScanEntry = Option<(Arc<ReferenceSurface>, Vec<[f64; 3]>, Vec<[u32; 3]>)>;

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Backend (evaluation runs without autodiff).
    pub backend: BackendKind,
    /// Dataset root override (default: the run's).
    pub data: Option<PathBuf>,
    /// Subject override.
    pub subject: Option<u32>,
    /// Comparison PNGs to write per model.
    pub renders: usize,
    /// Write every output mesh (OBJ, error-coloured) here.
    pub obj_dir: Option<PathBuf>,
    /// Samples per forward pass.
    pub batch_size: usize,
    /// Progress bar.
    pub progress: bool,
    /// Extra rows for a full-model run: the same trained weights with
    /// correctives removed at test time.
    pub test_time_ablations: Vec<TestTimeAblation>,
    /// Which split to evaluate (the test gestures unless told otherwise).
    pub split: EvalSplit,
}

/// The split `dhm eval` measures. The training split tells how well the
/// encoder fits the poses it trained on, against how it generalises to the
/// held-out gestures; its report goes to its own files.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalSplit {
    /// The held-out test gestures: `RUN/report.json`, `RUN/report.md`.
    #[default]
    Test,
    /// The training frames (every camera): `RUN/report_train.json`,
    /// `RUN/report_train.md`.
    Train,
}

impl EvalSplit {
    /// The dataset split.
    pub fn part(self) -> SplitPart {
        match self {
            Self::Test => SplitPart::Test,
            Self::Train => SplitPart::Train,
        }
    }

    /// The split's name in the report.
    pub fn name(self) -> &'static str {
        match self {
            Self::Test => "test",
            Self::Train => "train",
        }
    }

    /// Prefix of the comparison PNGs and OBJs of this split (none for the
    /// test split, `train_` for the training frames).
    pub fn file_prefix(self) -> &'static str {
        match self {
            Self::Test => "",
            Self::Train => "train_",
        }
    }

    /// File names of the JSON and Markdown reports.
    pub fn report_files(self) -> (&'static str, &'static str) {
        match self {
            Self::Test => (REPORT_JSON, crate::report::REPORT_MD),
            Self::Train => ("report_train.json", "report_train.md"),
        }
    }
}

/// A test-time ablation of a trained full model: its encoder and decoder
/// weights unchanged, some correctives removed (`dhm eval --without`).
/// Unlike a model trained without them (`dhm train --no-...`), this shows
/// what the trained correctives add to the very same poses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TestTimeAblation {
    /// Without the pose vertex corrective.
    PoseCorrective,
    /// Without the identity vertex corrective.
    IdentityCorrective,
    /// Without the skeleton corrective.
    SkeletonCorrective,
    /// Without any corrective: the full model's encoder on the plain
    /// template with LBS.
    AllCorrectives,
}

impl TestTimeAblation {
    /// The correctives removed.
    pub fn removed(self) -> CorrectiveSwitches {
        let none = CorrectiveSwitches::none();
        match self {
            Self::PoseCorrective => CorrectiveSwitches {
                pose_vertex: true,
                ..none
            },
            Self::IdentityCorrective => CorrectiveSwitches {
                identity_vertex: true,
                ..none
            },
            Self::SkeletonCorrective => CorrectiveSwitches {
                skeleton: true,
                ..none
            },
            Self::AllCorrectives => CorrectiveSwitches::all(),
        }
    }

    /// The row name in the report.
    pub fn model_name(self) -> &'static str {
        match self {
            Self::PoseCorrective => "full_without_pose_corrective",
            Self::IdentityCorrective => "full_without_identity_corrective",
            Self::SkeletonCorrective => "full_without_skeleton_corrective",
            Self::AllCorrectives => crate::report::FULL_WITHOUT_CORRECTIVES_MODEL,
        }
    }
}

/// The mesh-quality measures of the run's template topology: its
/// self-penetration test (skin segmentation) and its Laplacian.
struct MeshQuality {
    probe: SelfPenetrationProbe,
    laplacian: UniformLaplacian,
}

impl MeshQuality {
    fn of(loaded: &LoadedRun) -> Result<Self> {
        let hm = &loaded.hand.hand_model;
        Ok(Self {
            probe: SelfPenetrationProbe::new(hm.faces(), hm.segmentation(), hm.parents())
                .map_err(|e| anyhow::anyhow!("self-penetration test: {e}"))?,
            laplacian: UniformLaplacian::new(hm.num_vertices(), hm.faces())
                .map_err(|e| anyhow::anyhow!("mesh Laplacian: {e}"))?,
        })
    }

    /// Adds one mesh's self-penetration and smoothness to `acc`.
    fn add(&self, acc: &mut ModelAccumulator, vertices: &[[f64; 3]]) {
        let p = self.probe.measure(vertices);
        acc.penetration_depth.add_sample(&[p.max_depth_mm]);
        acc.penetrating_samples += usize::from(p.penetrating_vertices > 0);
        acc.laplacian
            .add_sample(&[self.laplacian.mean_magnitude_mm(vertices)]);
    }
}

/// Evaluates one run under the model name `name`, accumulating into a
/// [`ModelAccumulator`], writing renders / OBJs into `out`. The second
/// accumulator holds the self-penetration and smoothness of the split's
/// ground-truth meshes where they share the template's topology (the
/// synthetic captures), one sample per frame.
fn evaluate_run(
    loaded: &LoadedRun,
    name: &str,
    out: &Path,
    options: &EvalOptions,
) -> Result<(ModelAccumulator, ModelAccumulator, Vec<String>)> {
    let c = &loaded.config;
    let s = loaded.capture()?;
    let index = s.layout.index_subject(c.data.subject)?;
    let (samples, report) = s.layout.build_samples(
        &index,
        &s.split,
        options.split.part(),
        &SampleRequirements {
            depth: dhm_data::layout::DepthRequirement::NotRequired,
            ..s.sample_requirements()
        },
    )?;
    anyhow::ensure!(
        !samples.is_empty(),
        "no {} samples in {} (split: {})",
        options.split.name(),
        c.data.root.display(),
        s.split_source
    );
    let mut notes = vec![format!(
        "{name}: {} {} samples ({} candidates, {} without keypoints, {} with too few joints); checkpoint {}",
        report.kept_samples,
        options.split.name(),
        report.candidate_samples,
        report.skipped_missing_keypoints,
        report.skipped_too_few_valid_joints,
        loaded.checkpoint.display()
    )];
    let loader = Arc::new(ExampleLoader::new(
        s.layout.clone(),
        c.data.subject,
        &s.cameras,
        samples,
        c.examples.clone(),
        c.seed,
    )?);
    let faces = loaded.faces().to_vec();
    let (iw, ih) = (
        c.examples.input.width as usize,
        c.examples.input.height as usize,
    );
    let mut acc = ModelAccumulator::default();
    let mut truth = ModelAccumulator::default();
    let quality = MeshQuality::of(loaded)?;
    let mut frames = BTreeSet::new();
    let mut scans: BTreeMap<u32, ScanEntry> = BTreeMap::new();
    let mut missing_scans = 0usize;
    let n = loader.samples().len();
    let render_every = n
        .checked_div(options.renders)
        .map_or(usize::MAX, |q| q.max(1));
    let bar = if options.progress {
        let bar = ProgressBar::new(n as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix} {wide_bar} {pos}/{len} samples {per_sec} ETA {eta}",
            )
            .expect("valid template"),
        );
        bar.set_prefix(format!("eval {name}"));
        bar
    } else {
        ProgressBar::hidden()
    };
    if let Some(dir) = &options.obj_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    }
    let nj = dhm_skin::NUM_JOINTS;
    for start in (0..n).step_by(options.batch_size.max(1)) {
        let idx: Vec<usize> = (start..(start + options.batch_size.max(1)).min(n)).collect();
        let mut images = Vec::with_capacity(idx.len() * 3 * iw * ih);
        let mut joints = Vec::new();
        let mut valid = Vec::new();
        for &i in &idx {
            let (img, _) = loader.input_image(i)?;
            images.extend_from_slice(&img);
            let smp = &loader.samples()[i];
            joints.extend(smp.joints.joints.iter().flatten().map(|&x| x as f32));
            valid.extend(smp.joints.valid.iter().map(|&v| if v { 1f32 } else { 0.0 }));
        }
        let b = idx.len();
        let opts = (&loaded.device, DType::F32);
        let images = Tensor::<4>::from_data(TensorData::new(images, [b, 3, ih, iw]), opts);
        let target = (
            Tensor::<3>::from_data(TensorData::new(joints, [b, nj, 3]), opts),
            Tensor::<2>::from_data(TensorData::new(valid, [b, nj]), opts),
        );
        let (pj, pv, _) = loaded.predict(images, Some(target));
        for (k, &i) in idx.iter().enumerate() {
            let smp = &loader.samples()[i];
            frames.insert(smp.frame);
            acc.samples += 1;
            quality.add(&mut acc, &pv[k]);
            acc.p_err
                .add_joints(&pj[k], &smp.joints.joints, &smp.joints.valid);
            let scan = match scans.get(&smp.frame) {
                Some(s) => s.clone(),
                None => {
                    let path = s.layout.scan_path(c.data.subject, smp.frame);
                    let entry = if path.is_file() {
                        let mesh = read_ply(&path)?;
                        let surface = ReferenceSurface::new(&mesh.positions, &mesh.triangles)
                            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                        if mesh.triangles == faces {
                            quality.add(&mut truth, &mesh.positions);
                            truth.samples += 1;
                            truth.frames += 1;
                        }
                        Some((Arc::new(surface), mesh.positions, mesh.triangles))
                    } else {
                        missing_scans += 1;
                        None
                    };
                    scans.insert(smp.frame, entry.clone());
                    entry
                }
            };
            let mut per_vertex = None;
            if let Some((surface, scan_verts, scan_faces)) = &scan {
                let e = surface
                    .mesh_surface_error(&pv[k], &faces)
                    .map_err(|e| anyhow::anyhow!("sample {}: {e}", smp.image.display()))?;
                acc.m_err.add_sample(&e.per_vertex_mm);
                acc.m_err_reverse.add_sample(&e.per_scan_vertex_mm);
                if let Some(d) = vertex_errors_mm(&pv[k], scan_verts) {
                    acc.v_err.add_sample(&d);
                }
                if i % render_every == 0 && i / render_every < options.renders {
                    let camera = frame_mesh(scan_verts, &FramingConfig::default())?;
                    let png = out.join(format!(
                        "compare_{}{name}_{:06}_{}.png",
                        options.split.file_prefix(),
                        smp.frame,
                        smp.camera
                    ));
                    render_comparison_png(
                        &png,
                        &pv[k],
                        &faces,
                        &e.per_vertex_mm,
                        scan_verts,
                        scan_faces,
                        &camera,
                        &ComparisonConfig::default(),
                    )?;
                }
                per_vertex = Some(e.per_vertex_mm);
            }
            if let Some(dir) = &options.obj_dir {
                let colors: Option<Vec<[u8; 3]>> = per_vertex
                    .as_ref()
                    .map(|d| d.iter().map(|&x| error_colormap(x, 10.0)).collect());
                let path = dir.join(format!(
                    "{}{name}_{:06}_{}.obj",
                    options.split.file_prefix(),
                    smp.frame,
                    smp.camera
                ));
                write_obj_with_colors(&path, &pv[k], &faces, colors.as_deref())?;
            }
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    acc.frames = frames.len();
    if missing_scans > 0 {
        notes.push(format!(
            "{name}: {missing_scans} {} frames have no scan PLY (no M_err for them)",
            options.split.name()
        ));
    }
    Ok((acc, truth, notes))
}

/// The palm vertices (the penetration loss's palm skins,
/// [`DHM_PALM_JOINTS`]) within [`CONTACT_RADIUS_MM`] of a fingertip joint
/// (the tips of [`DHM_FINGERTIP_BONES`]), on the ground-truth mesh
/// `vertices` (world, mm).
fn contact_palm_vertices(
    vertices: &[[f64; 3]],
    segmentation: &[usize],
    joints: &[[f64; 3]],
) -> Vec<usize> {
    let tips = DHM_FINGERTIP_BONES.map(|[_, tip]| joints[tip]);
    let r2 = CONTACT_RADIUS_MM * CONTACT_RADIUS_MM;
    (0..vertices.len().min(segmentation.len()))
        .filter(|&v| DHM_PALM_JOINTS.contains(&segmentation[v]))
        .filter(|&v| {
            tips.iter().any(|t| {
                let d: f64 = (0..3).map(|k| (vertices[v][k] - t[k]).powi(2)).sum();
                d <= r2
            })
        })
        .collect()
}

/// Suffix of the models evaluated with the ground-truth pose.
pub const GT_POSE_SUFFIX: &str = "_gt_pose";

/// The decoder alone, driven by the ground-truth pose of every frame of `split` of
/// a synthetic capture (`synth_ground_truth_N.json`): theta is read off the
/// ground-truth Euler angles at the 28 DOF entries, the root is
/// Kabsch-aligned onto the noise-free joints. This isolates how well the
/// personalised model (skeleton, identity and pose correctives) fits the
/// subject from how well the encoder generalises; `None` without a
/// ground-truth file.
pub(crate) fn evaluate_gt_pose(
    loaded: &LoadedRun,
    split: EvalSplit,
) -> Result<Option<ModelAccumulator>> {
    let c = &loaded.config;
    let path = dhm_data::synth::ground_truth_path(&c.data.root, c.data.subject);
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    let truth: dhm_data::synth::GroundTruth = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))?;
    let run_split = &loaded.capture()?.split;
    let frames: Vec<_> = truth
        .frames
        .iter()
        .filter(|f| run_split.part_of(&f.sequence) == Some(split.part()))
        .collect();
    let faces = loaded.faces().to_vec();
    let nj = dhm_skin::NUM_JOINTS;
    let dofs = dhm_skin::dof_entries();
    let mut acc = ModelAccumulator::default();
    let quality = MeshQuality::of(loaded)?;
    let opts = (&loaded.device, DType::F32);
    for f in &frames {
        let theta: Vec<f32> = dofs.iter().map(|&(j, a)| f.euler[j][a] as f32).collect();
        let theta = Tensor::<2>::from_data(TensorData::new(theta, [1, dhm_skin::NUM_DOF]), opts);
        let joints: Vec<f32> = f.joints_world.iter().flatten().map(|&x| x as f32).collect();
        let target = Tensor::<3>::from_data(TensorData::new(joints, [1, nj, 3]), opts);
        let pred = loaded.model.decode(
            &loaded.hand.rig,
            theta,
            RootMode::Aligned {
                target_joints: target,
                joint_weights: None,
            },
            loaded.skinning,
            Some(&loaded.identity),
        );
        let pj = pred
            .hand
            .joints
            .into_data()
            .try_into_vec_as::<f64>()
            .expect("float data");
        let pv = pred
            .hand
            .vertices
            .into_data()
            .try_into_vec_as::<f64>()
            .expect("float data");
        let pj: Vec<[f64; 3]> = pj.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        let pv: Vec<[f64; 3]> = pv.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        let gt_joints: Vec<[f64; 3]> = f.joints_world.clone();
        let mut valid = vec![true; nj];
        valid[dhm_skin::joint::THUMB0] = false;
        acc.p_err.add_joints(&pj, &gt_joints, &valid);
        quality.add(&mut acc, &pv);
        let scan_path = loaded.capture()?.layout.scan_path(c.data.subject, f.frame);
        if scan_path.is_file() {
            let mesh = read_ply(&scan_path)?;
            let surface = ReferenceSurface::new(&mesh.positions, &mesh.triangles)
                .map_err(|e| anyhow::anyhow!("{}: {e}", scan_path.display()))?;
            let e = surface
                .mesh_surface_error(&pv, &faces)
                .map_err(|e| anyhow::anyhow!("{}: {e}", scan_path.display()))?;
            acc.m_err.add_sample(&e.per_vertex_mm);
            acc.m_err_reverse.add_sample(&e.per_scan_vertex_mm);
            if let Some(d) = vertex_errors_mm(&pv, &mesh.positions) {
                acc.v_err.add_sample(&d);
                if f.contact_vertices > 0 {
                    let near = contact_palm_vertices(
                        &mesh.positions,
                        loaded.hand.hand_model.segmentation(),
                        &f.joints_world,
                    );
                    let errors: Vec<f64> = near.iter().map(|&v| d[v]).collect();
                    acc.contact_v_err.add_sample(&errors);
                }
            }
        }
        acc.samples += 1;
    }
    acc.frames = frames.len();
    Ok((!frames.is_empty()).then_some(acc))
}

/// The [`NEAREST_TRAINING_POSE_MODEL`] row: every test frame's nearest
/// training frame by the annotated joints, rigidly aligned
/// ([`crate::pose_coverage`]); P_err only, one sample per test frame.
/// `None` when either part has no annotated frame.
fn evaluate_pose_coverage(loaded: &LoadedRun) -> Result<Option<(ModelAccumulator, String)>> {
    let s = loaded.capture()?;
    let index = s.layout.index_subject(loaded.config.data.subject)?;
    let requirements = SampleRequirements {
        depth: dhm_data::layout::DepthRequirement::NotRequired,
        ..s.sample_requirements()
    };
    // One annotation per frame (the samples repeat it per camera).
    let frames = |part| -> Result<Vec<JointAnnotation>> {
        let (samples, _) = s
            .layout
            .build_samples(&index, &s.split, part, &requirements)?;
        let mut seen = BTreeSet::new();
        Ok(samples
            .into_iter()
            .filter(|smp| seen.insert((smp.sequence.clone(), smp.frame)))
            .map(|smp| smp.joints)
            .collect())
    };
    let train = frames(SplitPart::Train)?;
    let test = frames(SplitPart::Test)?;
    let mut acc = ModelAccumulator::default();
    let mut unmatched = 0;
    for frame in &test {
        match nearest_training_pose(&train, frame) {
            Some(n) => {
                acc.p_err.add_joints(&n.aligned, &frame.joints, &n.common);
                acc.samples += 1;
            }
            None => unmatched += 1,
        }
    }
    acc.frames = acc.samples;
    if acc.samples == 0 {
        return Ok(None);
    }
    let note = format!(
        "{NEAREST_TRAINING_POSE_MODEL}: for each of {} test frames the training frame (of {}) closest in its annotated joints after a rigid alignment: the P_err of a perfect retrieval of the nearest training pose{}",
        acc.samples,
        train.len(),
        if unmatched > 0 {
            format!(
                "; {unmatched} test frames share too few annotated joints with every training frame"
            )
        } else {
            String::new()
        }
    );
    Ok(Some((acc, note)))
}

/// `RUN/end_to_end`: a full model trained end to end beside a staged run
/// (`cargo xtask train` puts it there), evaluated as
/// [`FULL_END_TO_END_MODEL`].
pub const END_TO_END_DIR: &str = "end_to_end";

/// `dhm eval --run RUN`: evaluates RUN (named after its variant) and, when
/// `RUN/baseline` (or `RUN/end_to_end`) holds a trained run, that too; writes `RUN/report.json`
/// and `RUN/report.md`, merging with models already in the report.
pub fn run_eval(run: &Path, options: &EvalOptions) -> Result<EvalReport> {
    let config = RunConfig::read(&run.join("config.json"))?;
    let name = match config.variant {
        ModelVariant::Full => FULL_MODEL,
        ModelVariant::Baseline => BASELINE_MODEL,
    };
    if !options.test_time_ablations.is_empty() {
        anyhow::ensure!(
            config.variant == ModelVariant::Full,
            "{}: test-time ablations (--without) need a full-model run, this one is the baseline",
            run.display()
        );
    }
    let mut runs = vec![(
        run.to_path_buf(),
        name,
        options.test_time_ablations.as_slice(),
    )];
    let baseline = run.join("baseline");
    if config.variant == ModelVariant::Full && baseline.join("config.json").is_file() {
        runs.push((baseline, BASELINE_MODEL, &[]));
    }
    let end_to_end = run.join(END_TO_END_DIR);
    if config.variant == ModelVariant::Full && end_to_end.join("config.json").is_file() {
        runs.push((end_to_end, FULL_END_TO_END_MODEL, &[]));
    }
    let subject = options.subject.unwrap_or(config.data.subject);
    let (json_name, md_name) = options.split.report_files();
    let report_path = run.join(json_name);
    let mut report = if report_path.is_file() {
        EvalReport::read(&report_path)?
    } else {
        EvalReport::new(subject, options.split.name())
    };
    let mut coverage_done = false;
    for (dir, name, ablations) in runs {
        // One load (weights, hand model, data index) serves every row of a run.
        let mut loaded =
            LoadedRun::load(&dir, options.backend, options.data.clone(), options.subject)?;
        evaluate_rows(&mut report, &loaded, name, None, run, options)?;
        if options.split == EvalSplit::Test && !coverage_done {
            coverage_done = true;
            if let Some((acc, note)) = evaluate_pose_coverage(&loaded)? {
                report
                    .models
                    .insert(NEAREST_TRAINING_POSE_MODEL.to_string(), acc.metrics());
                report
                    .notes
                    .retain(|n| !n.starts_with(&format!("{NEAREST_TRAINING_POSE_MODEL}:")));
                report.notes.push(note);
            }
        }
        let trained = loaded.model.decoder.clone();
        for a in ablations {
            loaded.set_decoder(trained.clone().without_correctives(a.removed()));
            let note = format!(
                "{}: the trained full model (same encoder and decoder weights) with these correctives removed at test time",
                a.model_name()
            );
            evaluate_rows(
                &mut report,
                &loaded,
                a.model_name(),
                Some(note),
                run,
                options,
            )?;
        }
    }
    report.write_as(run, json_name, md_name)?;
    Ok(report)
}

/// Evaluates `loaded` as the row `name` (and, on synthetic data, the row
/// `name_gt_pose`) into `report`, replacing earlier notes of those rows.
fn evaluate_rows(
    report: &mut EvalReport,
    loaded: &LoadedRun,
    name: &str,
    note: Option<String>,
    run: &Path,
    options: &EvalOptions,
) -> Result<()> {
    let (acc, truth, notes) = evaluate_run(loaded, name, run, options)?;
    report.models.insert(name.to_string(), acc.metrics());
    if truth.samples > 0 {
        report
            .models
            .insert(GROUND_TRUTH_MODEL.to_string(), truth.metrics());
        report
            .notes
            .retain(|n| !n.starts_with(&format!("{GROUND_TRUTH_MODEL}:")));
        report.notes.push(format!(
            "{GROUND_TRUTH_MODEL}: the {} split's ground-truth meshes themselves (self-penetration and smoothness for reference); one sample per frame",
            options.split.name()
        ));
    }
    report.notes.retain(|n| !n.starts_with(&format!("{name}:")));
    report.notes.extend(notes);
    report.notes.extend(note);
    if let Some(acc) = evaluate_gt_pose(loaded, options.split)? {
        let gt_name = format!("{name}{GT_POSE_SUFFIX}");
        report.models.insert(gt_name.clone(), acc.metrics());
        report
            .notes
            .retain(|n| !n.starts_with(&format!("{gt_name}:")));
        report.notes.push(format!(
            "{gt_name}: the decoder alone driven by the ground-truth pose of each {} frame (synthetic ground truth); one sample per frame",
            options.split.name()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use dhm_skin::joint;

    #[test]
    fn contact_vertices_are_palm_vertices_near_a_fingertip() {
        let mut joints = vec![[1000.0; 3]; dhm_skin::NUM_JOINTS];
        joints[joint::MIDDLE_NULL] = [0.0, 0.0, 0.0];
        // Vertex 0: palm, 10 mm from the middle fingertip; 1: palm, 30 mm;
        // 2: thumb1 skin (palm), 19 mm; 3: a finger's skin, 1 mm.
        let vertices = [
            [10.0, 0.0, 0.0],
            [0.0, 30.0, 0.0],
            [0.0, 0.0, 19.0],
            [1.0, 0.0, 0.0],
        ];
        let segmentation = [joint::WRIST, joint::WRIST, joint::THUMB1, joint::INDEX3];
        assert_eq!(
            contact_palm_vertices(&vertices, &segmentation, &joints),
            vec![0, 2]
        );
    }
}
