//! The synthetic studio writes a dataset the readers accept, whose joints,
//! depth maps and cameras agree, and which is identical for a seed.

use std::path::{Path, PathBuf};

use dhm_data::keypoints::{Hand, read_keypoints};
use dhm_data::krt::read_krt;
use dhm_data::layout::DepthRequirement;
use dhm_data::pickle::read_depth_map;
use dhm_data::ply::read_ply;
use dhm_data::synth::{
    CameraRigConfig, GroundTruth, ProgressDisplay, SequenceSpec, SubjectShape, SynthConfig,
    SynthPreset, ground_truth_path, subject_path, synthesize,
};
use dhm_data::synth::{PoseLibrary, splits_path};
use dhm_data::{
    keypoints::JointValidityRule, krt::KrtReadConfig, layout::DatasetLayout,
    layout::SampleRequirements, layout::SplitConfig, layout::SplitPart,
};

/// 3 cameras, 1 train frame, 1 test frame, full 334x512 images, low-res model.
fn tiny_config(seed: u64) -> (SynthConfig, PoseLibrary) {
    let lib = PoseLibrary::bundled().unwrap();
    let mut c = SynthConfig::preset(
        SynthPreset::Default,
        dhm_model::bundled_low_res_hand_model_dir(),
        3,
        seed,
        &lib,
    );
    c.cameras = CameraRigConfig {
        count: 3,
        ..CameraRigConfig::default()
    };
    c.train_sequences = vec![SequenceSpec {
        name: "train_open".into(),
        keyframes: vec!["neutral_relaxed".into()],
        frames: 1,
    }];
    c.test_sequences = vec![SequenceSpec {
        name: "test_spread".into(),
        keyframes: vec!["five_spread".into(), "wave_index".into()],
        frames: 1,
    }];
    c.annotation_noise_mm = 0.0;
    c.progress = ProgressDisplay::Hidden;
    (c, lib)
}

fn all_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn synthetic_dataset_reads_back_consistently_and_deterministically() {
    let (config, lib) = tiny_config(11);
    let scratch = tempfile::tempdir().unwrap();
    let out = scratch.path().to_path_buf();
    let summary = synthesize(&config, &lib, &out).unwrap();
    assert_eq!(summary.frames, 2);
    assert_eq!(summary.images, 6);
    let layout = DatasetLayout::new(&out);

    // Cameras.
    let cams = read_krt(&layout.krt_path(), &KrtReadConfig::default()).unwrap();
    assert_eq!(cams.cameras.len(), 3);
    assert_eq!(cams.cameras[0].name, "400001");

    // Split and index: one train and one test sample per camera.
    let split: SplitConfig =
        serde_json::from_str(&std::fs::read_to_string(splits_path(&out)).unwrap()).unwrap();
    assert_eq!(split.train_sequences, vec!["train_open".to_string()]);
    assert_eq!(split.test_sequences, vec!["test_spread".to_string()]);
    let index = layout.index_subject(3).unwrap();
    assert_eq!(index.sequences.len(), 2);
    let req = SampleRequirements {
        depth: DepthRequirement::InputCamera,
        ..SampleRequirements::default()
    };
    let (train, report) = layout
        .build_samples(&index, &split, SplitPart::Train, &req)
        .unwrap();
    assert_eq!(train.len(), 3, "{report:?}");
    assert_eq!(report.kept_samples, 3);
    let (test, _) = layout
        .build_samples(&index, &split, SplitPart::Test, &req)
        .unwrap();
    assert_eq!(test.len(), 3);
    assert!(test.iter().all(|s| s.frame == 1));
    // 21 annotated joints: thumb0 invalid.
    assert_eq!(train[0].joints.valid_count(), 21);

    // Images are 334 wide, 512 high.
    let img = dhm_data::layout::read_rgb_image(&train[0].image).unwrap();
    assert_eq!((img.width(), img.height()), (334, 512));

    // Ground truth joints equal the keypoint file (noise 0; tolerance 1e-9 mm,
    // the file stores shortest round-trip floats).
    let gt: GroundTruth =
        serde_json::from_str(&std::fs::read_to_string(ground_truth_path(&out, 3)).unwrap())
            .unwrap();
    assert_eq!(gt.frames.len(), 2);
    let shape: SubjectShape =
        serde_json::from_str(&std::fs::read_to_string(subject_path(&out, 3)).unwrap()).unwrap();
    assert!(shape.contact_deformation);
    // The subject differs from the template.
    assert!(
        shape
            .bone_length_scale
            .iter()
            .any(|s| (s - 1.0).abs() > 1e-3)
    );

    // Wrist + five fingertips (ours: thumb_null 0, index_null 5, middle 9,
    // ring 13, pinky 17, wrist 21).
    let probe = [21usize, 0, 5, 9, 13, 17];
    let (mut tried, mut covered, mut close) = (0, 0, 0);
    for frame in 0..2u32 {
        let ann = read_keypoints(
            &layout.keypoints_path(3, frame),
            Hand::Right,
            JointValidityRule::RowPresent,
        )
        .unwrap();
        for j in 0..22 {
            if ann.valid[j] {
                for k in 0..3 {
                    assert!(
                        (ann.joints[j][k] - gt.frames[frame as usize].joints_world[j][k]).abs()
                            < 1e-9
                    );
                }
            }
        }
        let scan = read_ply(&layout.scan_path(3, frame)).unwrap();
        let model =
            dhm_model::HandModel::load(&dhm_model::bundled_low_res_hand_model_dir()).unwrap();
        assert_eq!(scan.positions.len(), model.num_vertices());
        assert_eq!(scan.triangles.len(), model.faces().len());

        for cam in &cams.cameras {
            let depth = read_depth_map(&layout.depth_path(3, frame, &cam.name)).unwrap();
            assert_eq!((depth.width, depth.height), (334, 512));
            for &j in &probe {
                tried += 1;
                let [u, v, z] = cam.project(ann.joints[j]).unwrap();
                let (i, r) = (u.round(), v.round());
                assert!(
                    i >= 0.0 && r >= 0.0 && i < 334.0 && r < 512.0,
                    "joint {j} off image"
                );
                // Nearest covered pixel in a 5x5 window (joints sit inside the
                // surface, at its edge in some views).
                let mut best: Option<f32> = None;
                for dy in -2i64..=2 {
                    for dx in -2i64..=2 {
                        let (x, y) = (i as i64 + dx, r as i64 + dy);
                        if x < 0 || y < 0 || x >= 334 || y >= 512 {
                            continue;
                        }
                        let d = depth.at(x as usize, y as usize);
                        if d > 0.0
                            && best.is_none_or(|b| (d as f64 - z).abs() < (b as f64 - z).abs())
                        {
                            best = Some(d);
                        }
                    }
                }
                if let Some(d) = best {
                    covered += 1;
                    // Fingertip joints sit 4-12 mm under the visible skin;
                    // the wrist joint sits inside the palm, ~20 mm under it.
                    let limit = if j == 21 { 30.0 } else { 15.0 };
                    if (d as f64 - z).abs() < limit {
                        close += 1;
                    }
                }
            }
        }
    }
    eprintln!("probes: {tried} tried, {covered} covered, {close} within the limit");
    // Most probes land on the hand (80%), and most of those within 15 mm
    // (fingertips) or 30 mm (wrist) of the joint's camera z (80%; the rest
    // are occluded by other fingers).
    assert!(covered * 10 >= tried * 8, "covered {covered} of {tried}");
    assert!(close * 10 >= covered * 8, "close {close} of {covered}");

    // Determinism: a second run gives byte-identical files.
    let scratch_out_b = tempfile::tempdir().unwrap();
    let out_b = scratch_out_b.path().to_path_buf();
    synthesize(&config, &lib, &out_b).unwrap();
    let fa = all_files(&out);
    let fb = all_files(&out_b);
    assert_eq!(fa.len(), fb.len());
    assert_eq!(fa.len(), 1 + 2 + 6 + 2 + 6 + 3); // krt, pts, pkl, ply, jpg, 3 json
    for (a, b) in fa.iter().zip(&fb) {
        assert_eq!(
            a.strip_prefix(&out).unwrap(),
            b.strip_prefix(&out_b).unwrap()
        );
        assert!(
            std::fs::read(a).unwrap() == std::fs::read(b).unwrap(),
            "{a:?} differs"
        );
    }
    // A different seed gives a different subject.
    let (config_c, _) = tiny_config(12);
    let scratch_out_c = tempfile::tempdir().unwrap();
    let out_c = scratch_out_c.path().to_path_buf();
    synthesize(&config_c, &lib, &out_c).unwrap();
    assert_ne!(
        std::fs::read(subject_path(&out, 3)).unwrap(),
        std::fs::read(subject_path(&out_c, 3)).unwrap()
    );
}

#[test]
fn a_textured_capture_writes_its_texture_and_camera_responses() {
    let (mut config, lib) = tiny_config(4);
    let flat_dir = tempfile::tempdir().unwrap();
    dhm_data::synth::synthesize(&config, &lib, flat_dir.path()).unwrap();
    config.skin = dhm_data::synth::SkinLook::Textured;
    let dir = tempfile::tempdir().unwrap();
    dhm_data::synth::synthesize(&config, &lib, dir.path()).unwrap();
    let texture = image::open(dhm_data::synth::texture_path(dir.path(), 3))
        .unwrap()
        .to_rgb8();
    assert_eq!(texture.dimensions(), (1024, 1024));
    let responses: Vec<dhm_data::synth::CameraResponse> = serde_json::from_str(
        &std::fs::read_to_string(dhm_data::synth::camera_responses_path(dir.path(), 3)).unwrap(),
    )
    .unwrap();
    assert_eq!(responses.len(), 3);
    assert!(responses.iter().all(|r| (0.85..=1.15).contains(&r.gain)));
    // Same subject, poses and depth; the images differ only on the hand
    // and through the camera response.
    let flat_files = all_files(flat_dir.path());
    for f in &flat_files {
        let rel = f.strip_prefix(flat_dir.path()).unwrap();
        let other = dir.path().join(rel);
        let name = rel.to_string_lossy();
        if name.ends_with(".pkl") || name.ends_with(".ply") || name.ends_with(".pts") {
            assert_eq!(
                std::fs::read(f).unwrap(),
                std::fs::read(&other).unwrap(),
                "{name}"
            );
        }
        if name.ends_with(".jpg") {
            assert_ne!(
                std::fs::read(f).unwrap(),
                std::fs::read(&other).unwrap(),
                "{name}"
            );
        }
    }
}

#[test]
fn several_subjects_share_the_cameras_and_differ_in_shape() {
    let (config, lib) = tiny_config(5);
    let dir = tempfile::tempdir().unwrap();
    let summaries = dhm_data::synth::synthesize_subjects(&config, 2, &lib, dir.path()).unwrap();
    assert_eq!(summaries.len(), 2);
    let layout = DatasetLayout::new(dir.path());
    let mut shapes = Vec::new();
    for subject in [3, 4] {
        // Each subject is a capture of its own, readable as such.
        let index = layout.index_subject(subject).unwrap();
        let split: SplitConfig =
            serde_json::from_str(&std::fs::read_to_string(splits_path(dir.path())).unwrap())
                .unwrap();
        let req = SampleRequirements::default();
        let (train, _) = layout
            .build_samples(&index, &split, SplitPart::Train, &req)
            .unwrap();
        assert_eq!(train.len(), 3, "subject {subject}: 1 frame x 3 cameras");
        let shape: SubjectShape = serde_json::from_str(
            &std::fs::read_to_string(subject_path(dir.path(), subject)).unwrap(),
        )
        .unwrap();
        shapes.push(shape);
    }
    assert_ne!(shapes[0], shapes[1], "two people");
    // The second subject is the capture of seed + 1 on its own.
    let (mut alone, _) = tiny_config(6);
    alone.subject = 4;
    let other = tempfile::tempdir().unwrap();
    synthesize(&alone, &lib, other.path()).unwrap();
    let again: SubjectShape =
        serde_json::from_str(&std::fs::read_to_string(subject_path(other.path(), 4)).unwrap())
            .unwrap();
    assert_eq!(again, shapes[1]);
    assert!(dhm_data::synth::synthesize_subjects(&config, 0, &lib, other.path()).is_err());
}
