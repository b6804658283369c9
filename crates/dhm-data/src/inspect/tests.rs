use super::sheet::{draw_skeleton, sheet_size};
use super::*;
use std::collections::BTreeSet;
use std::path::PathBuf;

use dhm_model::files::JOINT_NAMES;

use crate::crop::{Affine2, CropConfig, DepthInterpolation, ImageSize, warp_depth};
use crate::keypoints::{JOINT_COUNT, JointAnnotation, THUMB0};
use crate::krt::format_krt;
use crate::krt::{CameraCalibration, KrtReadConfig};
use crate::layout::{
    DatasetLayout, Sample, SampleRequirements, SplitConfig, SplitPart, read_rgb_image,
};
use crate::pickle::read_depth_map;
use crate::synth::{PoseLibrary, SequenceSpec, SynthConfig, synthesize};

const SUBJECT: u32 = 3;

/// 3 cameras at 167 x 256 (focal 700 px), `train_open` with 2 frames
/// (0, 1) and `test_wave` with 1 frame (2), no annotation noise, the
/// bundled low-resolution hand.
fn tiny_dataset(tag: &str) -> (tempfile::TempDir, DatasetLayout, SplitConfig) {
    let lib = PoseLibrary::bundled().unwrap();
    let c = SynthConfig::small(
        SUBJECT,
        5,
        3,
        vec![SequenceSpec::new(
            "train_open",
            &["neutral_relaxed", "five_spread"],
            2,
        )],
        vec![SequenceSpec::new("test_wave", &["five_spread"], 1)],
    );
    let dir = tempfile::Builder::new().prefix(tag).tempdir().unwrap();
    let s = synthesize(&c, &lib, dir.path()).unwrap();
    let layout = DatasetLayout::new(dir.path());
    (dir, layout, s.split)
}

fn small_config() -> InspectConfig {
    InspectConfig {
        krt: KrtReadConfig {
            image_width: 167,
            image_height: 256,
            ..KrtReadConfig::default()
        },
        ..InspectConfig::default()
    }
}

fn names(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn counts_are_exact_on_a_synthetic_dataset() {
    let (_dir, layout, split) = tiny_dataset("counts");
    // One non-colour camera more in the calibration file.
    let mut text = std::fs::read_to_string(layout.krt_path()).unwrap();
    let mut other = crate::krt::read_krt(&layout.krt_path(), &KrtReadConfig::default())
        .unwrap()
        .cameras[0]
        .clone();
    other.name = "500001".into();
    text.push_str(&format_krt(&[other]));
    std::fs::write(layout.krt_path(), text).unwrap();

    let s = inspect_dataset(&layout, SUBJECT, &split, &small_config()).unwrap();
    assert_eq!(names(&s.cameras.kept), ["400001", "400002", "400003"]);
    assert_eq!(names(&s.cameras.dropped_non_colour), ["500001"]);
    assert!(s.cameras.with_images_but_not_calibrated.is_empty());
    assert!(s.cameras.calibrated_but_without_images.is_empty());
    let size = ImageSize {
        width: 167,
        height: 256,
    };
    assert_eq!(s.cameras.image_sizes, [SizeCount { size, count: 6 }]);
    let expected = [
        SequenceSummary {
            name: "test_wave".into(),
            part: Some(SplitPart::Test),
            frames: 1,
            frame_range: Some((2, 2)),
            cameras: 3,
            images: 3,
            depth_maps_present: 3,
            depth_maps_missing: 0,
            keypoints_missing: 0,
        },
        SequenceSummary {
            name: "train_open".into(),
            part: Some(SplitPart::Train),
            frames: 2,
            frame_range: Some((0, 1)),
            cameras: 3,
            images: 6,
            depth_maps_present: 6,
            depth_maps_missing: 0,
            keypoints_missing: 0,
        },
    ];
    assert_eq!(s.sequences, expected);
    assert_eq!((s.total_frames, s.total_images), (3, 9));
    let all_there = |present| FileCount {
        present,
        missing: 0,
        missing_examples: vec![],
    };
    assert_eq!(s.keypoints, all_there(3));
    assert_eq!(s.depth_maps, all_there(9));
    assert_eq!(s.scans, all_there(3));
    assert_eq!(s.invalid_joints.len(), JOINT_COUNT);
    for j in &s.invalid_joints {
        assert_eq!(j.name, JOINT_NAMES[j.joint]);
        assert_eq!(j.frames_read, 3);
        if j.joint == THUMB0 {
            assert_eq!(j.invalid_frames, 3);
            assert!(j.note.as_deref().unwrap().contains("never annotated"));
        } else {
            assert_eq!((j.invalid_frames, j.note.as_deref()), (0, None), "{j:?}");
        }
    }
    // All 9 maps read (fewer than 16); the hand is about 1000 mm from
    // every camera (sphere radius), within the hand's extent (150 mm).
    assert_eq!((s.depth.maps_read, s.depth.empty_maps), (9, 0));
    assert_eq!(s.depth.map_sizes, [SizeCount { size, count: 9 }]);
    let r = s.depth.range_mm.unwrap();
    assert!(r.min > 850.0 && r.max < 1150.0, "{r:?}");
    assert!(r.min < r.mean && r.mean < r.max, "{r:?}");
    assert!(
        s.depth.covered_pixels > 9 * 500,
        "{}",
        s.depth.covered_pixels
    );
    assert_eq!(
        (
            s.samples.train.candidate_samples,
            s.samples.train.kept_samples
        ),
        (6, 6)
    );
    assert_eq!(
        (
            s.samples.test.candidate_samples,
            s.samples.test.kept_samples
        ),
        (3, 3)
    );
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    let json = serde_json::to_string(&s).unwrap();
    let back: DatasetSummary = serde_json::from_str(&json).unwrap();
    assert_eq!(back.sequences, s.sequences);

    // The depth range over a seeded subset of 4 maps lies inside the full one.
    let sub = inspect_dataset(
        &layout,
        SUBJECT,
        &split,
        &InspectConfig {
            depth_maps_to_read: 4,
            ..small_config()
        },
    )
    .unwrap();
    let rs = sub.depth.range_mm.unwrap();
    assert_eq!(sub.depth.maps_read, 4);
    assert!(rs.min >= r.min && rs.max <= r.max);

    // Intrinsics read for another size than the images: a warning.
    let s = inspect_dataset(&layout, SUBJECT, &split, &InspectConfig::default()).unwrap();
    assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
    assert!(
        s.warnings[0].contains("167 x 256") && s.warnings[0].contains("334 x 512"),
        "{}",
        s.warnings[0]
    );
}

#[test]
fn missing_files_and_uncalibrated_cameras_show_up() {
    let (_dir, layout, split) = tiny_dataset("missing");
    std::fs::remove_file(layout.depth_path(SUBJECT, 1, "400002")).unwrap();
    std::fs::remove_file(layout.keypoints_path(SUBJECT, 2)).unwrap();
    std::fs::remove_file(layout.scan_path(SUBJECT, 0)).unwrap();
    let extra = layout.image_path(SUBJECT, "train_open", "400099", 0);
    std::fs::create_dir_all(extra.parent().unwrap()).unwrap();
    std::fs::copy(
        layout.image_path(SUBJECT, "train_open", "400001", 0),
        &extra,
    )
    .unwrap();
    let s = inspect_dataset(&layout, SUBJECT, &split, &small_config()).unwrap();

    let train = &s.sequences[1];
    assert_eq!(train.name, "train_open");
    assert_eq!(
        (
            train.cameras,
            train.images,
            train.depth_maps_present,
            train.depth_maps_missing
        ),
        (4, 7, 5, 2)
    );
    assert_eq!(
        s.depth_maps.missing_examples,
        [
            PathBuf::from("annotations/depthmaps/subject_3/000001/depthmap400002.pkl"),
            PathBuf::from("annotations/depthmaps/subject_3/000000/depthmap400099.pkl"),
        ]
    );
    assert_eq!((s.depth_maps.present, s.depth_maps.missing), (8, 2));
    assert_eq!((s.keypoints.present, s.keypoints.missing), (2, 1));
    assert_eq!(
        s.keypoints.missing_examples,
        [PathBuf::from(
            "annotations/keypoints/subject_3/keypoints0002.pts"
        )]
    );
    assert_eq!(s.sequences[0].keypoints_missing, 1);
    assert_eq!(train.keypoints_missing, 0);
    assert_eq!((s.scans.present, s.scans.missing), (2, 1));
    assert_eq!(s.invalid_joints[THUMB0].invalid_frames, 2);
    assert_eq!(names(&s.cameras.with_images_but_not_calibrated), ["400099"]);
    assert_eq!(
        (
            s.samples.train.candidate_samples,
            s.samples.train.kept_samples,
            s.samples.train.skipped_missing_depth
        ),
        (6, 5, 1)
    );
    // The uncalibrated camera's folder is passed over, as training does.
    assert_eq!(
        (
            s.samples.train.skipped_other_camera_folders,
            s.samples.train.skipped_other_camera_images
        ),
        (1, 1)
    );
    assert_eq!(
        (
            s.samples.test.kept_samples,
            s.samples.test.skipped_missing_keypoints
        ),
        (0, 3)
    );
    let warnings = s.warnings.join("\n");
    assert!(
        warnings.contains("camera 400099 has images but is not in"),
        "{warnings}"
    );
    assert!(warnings.contains("1 of its 2 frames"), "{warnings}");
    assert_eq!(s.warnings.len(), 2, "{warnings}");

    // A sequence in neither split list and a split name without images.
    let odd = SplitConfig {
        train_sequences: vec!["train_open".into(), "nowhere".into()],
        test_sequences: vec![],
    };
    let s = inspect_dataset(&layout, SUBJECT, &odd, &small_config()).unwrap();
    let warnings = s.warnings.join("\n");
    assert!(
        warnings.contains("`nowhere` has no images folder"),
        "{warnings}"
    );
    assert!(
        warnings.contains("`test_wave` is in neither split list"),
        "{warnings}"
    );
    assert_eq!(s.sequences[0].part, None);

    // Without the depth requirement the sample of the deleted map is kept
    // and its depth cell is drawn as missing.
    let config = InspectConfig {
        requirements: SampleRequirements {
            depth: crate::layout::DepthRequirement::NotRequired,
            ..SampleRequirements::default()
        },
        ..small_config()
    };
    let ins = inspect(&layout, SUBJECT, &split, &config).unwrap();
    let sample = ins
        .samples
        .iter()
        .find(|s| s.frame == 1 && s.camera == "400002")
        .unwrap()
        .clone();
    let sheet = contact_sheet(&layout, SUBJECT, &[sample], &ins.cameras, &config).unwrap();
    let (x0, y0) = cell_origin(0, &config.sheet);
    assert_eq!(
        sheet.get_pixel(x0 + 256 + 128, y0 + 128).0,
        MISSING_DEPTH_COLOUR
    );
}

#[test]
fn malformed_files_are_errors_naming_them() {
    let (_dir, layout, split) = tiny_dataset("garbage");
    let kp = layout.keypoints_path(SUBJECT, 1);
    std::fs::write(&kp, "0 1 2 three 1 1\n").unwrap();
    let e = inspect_dataset(&layout, SUBJECT, &split, &small_config())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("keypoints0001.pts:1:") && e.contains("`z`"),
        "{e}"
    );

    std::fs::write(layout.krt_path(), "400001\n1 0 0\nnot a number\n").unwrap();
    let e = inspect_dataset(&layout, SUBJECT, &split, &small_config())
        .unwrap_err()
        .to_string();
    assert!(e.contains("KRT_512:3:"), "{e}");
    std::fs::remove_file(layout.krt_path()).unwrap();
    let e = inspect_dataset(&layout, SUBJECT, &split, &small_config())
        .unwrap_err()
        .to_string();
    assert!(e.contains("KRT_512"), "{e}");

    let e = inspect_dataset(&layout, 8, &split, &small_config())
        .unwrap_err()
        .to_string();
    assert!(e.contains("KRT_512") || e.contains("subject_8"), "{e}");
}

#[test]
fn contact_sheet_joints_land_on_the_hand() {
    let (_dir, layout, split) = tiny_dataset("sheet");
    let config = small_config();
    let ins = inspect(&layout, SUBJECT, &split, &config).unwrap();
    assert_eq!(ins.samples.len(), 9);
    let picked = pick_sheet_samples(&ins.samples, &ins.cameras, 3, 1);
    let seqs: BTreeSet<&str> = picked.iter().map(|s| s.sequence.as_str()).collect();
    assert_eq!(seqs.len(), 2, "spread over both sequences");
    let sheet = contact_sheet(&layout, SUBJECT, &picked, &ins.cameras, &config).unwrap();
    // 2 cells per row, 2 rows: 4 + 2 (512 + 4) by 4 + 2 (256 + 4).
    assert_eq!(sheet.dimensions(), (1036, 524));
    // The unused fourth cell is background.
    let (x3, y3) = cell_origin(3, &config.sheet);
    assert_eq!(sheet.get_pixel(x3 + 100, y3 + 100).0, SHEET_BACKGROUND);

    let r = config.sheet.joint_radius_px as f64;
    let mut checked = 0;
    let mut gaps = Vec::new();
    for (index, sample) in picked.iter().enumerate() {
        let camera = ins
            .cameras
            .iter()
            .find(|c| c.name == sample.camera)
            .unwrap();
        let (_, crop_from_image) = sample_crop(camera, &sample.joints, &config.sheet.crop);
        let p = joints_in_crop(camera, &sample.joints, &crop_from_image);
        let depth =
            read_depth_map(&layout.depth_path(SUBJECT, sample.frame, &camera.name)).unwrap();
        let depth_crop = warp_depth(
            &depth,
            &crop_from_image,
            config.sheet.crop.output,
            DepthInterpolation::Nearest,
        );
        let (x0, y0) = cell_origin(index, &config.sheet);
        for j in 0..JOINT_COUNT {
            let Some([u, v]) = p[j] else {
                assert_eq!(j, THUMB0);
                continue;
            };
            let (i, k) = (u.round() as u32, v.round() as u32);
            assert!(i < 256 && k < 256, "joint {j} inside the crop: {u} {v}");
            // Depth cell: the ray through a joint hits the hand. The
            // joints of the bundled rig lie inside the mesh; the tips
            // may sit on the silhouette, so they may use a 2-pixel
            // neighbourhood.
            let reach: i64 = if [0, 5, 9, 13, 17].contains(&j) { 2 } else { 0 };
            let covered = (-reach..=reach).any(|dy| {
                (-reach..=reach).any(|dx| {
                    let (x, y) = (i as i64 + dx, k as i64 + dy);
                    (0..256).contains(&x)
                        && (0..256).contains(&y)
                        && sheet.get_pixel(x0 + 256 + x as u32, y0 + y as u32).0[0] > 0
                })
            });
            assert!(
                covered,
                "sample {index}, joint {j}: background under the joint"
            );
            if reach == 0 {
                // The surface seen is in front of the joint (the joint
                // is inside the hand); another finger may occlude it, so
                // only the median gap is bounded (below).
                let z = camera.project(sample.joints.joints[j]).unwrap()[2];
                let d = depth_crop.at(i as usize, k as usize) as f64;
                assert!(d > 0.0 && d <= z + 1.0, "joint {j}: {d} vs {z}");
                gaps.push(z - d);
            }
            // Image cell: a dot of the joint's finger colour, unless a
            // later-drawn dot covers its centre.
            let covered_later = (j + 1..JOINT_COUNT)
                .any(|k2| p[k2].is_some_and(|q| (q[0] - u).hypot(q[1] - v) <= r + 2.0));
            if !covered_later {
                assert_eq!(
                    sheet.get_pixel(x0 + i, y0 + k).0,
                    FINGER_COLOURS[finger_of(j)],
                    "sample {index}, joint {j}"
                );
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 3 * 21);
    // Most joints are seen through their own finger or palm: the median
    // gap (13 mm with this seed) is below a palm half thickness (20 mm),
    // not the hand's extent a misaligned depth crop would give.
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    assert!(median < 20.0, "median gap {median} mm: {gaps:?}");
}

fn sample(sequence: &str, frame: u32, camera: &str) -> Sample {
    Sample {
        sequence: sequence.into(),
        frame,
        camera: camera.into(),
        image: PathBuf::from(format!("{sequence}/{frame}/{camera}.jpg")),
        joints: JointAnnotation {
            joints: [[0.0; 3]; JOINT_COUNT],
            valid: [false; JOINT_COUNT],
        },
    }
}

fn camera(name: &str) -> CameraCalibration {
    CameraCalibration {
        name: name.into(),
        fx: 100.0,
        fy: 100.0,
        cx: 50.0,
        cy: 50.0,
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        position: [0.0; 3],
        width: 100,
        height: 100,
    }
}

#[test]
fn picks_spread_over_sequences_and_repeat_for_a_seed() {
    let mut samples: Vec<Sample> = (0..5).map(|f| sample("a", f, "400001")).collect();
    samples.push(sample("b", 5, "400001"));
    samples.push(sample("c", 6, "400001"));
    samples.push(sample("c", 7, "400002"));
    samples.push(sample("c", 8, "400009")); // not calibrated: never picked
    let cams = [camera("400001"), camera("400002")];
    let mut orders = BTreeSet::new();
    for seed in 0..20 {
        let three = pick_sheet_samples(&samples, &cams, 3, seed);
        let seqs: BTreeSet<&str> = three.iter().map(|s| s.sequence.as_str()).collect();
        assert_eq!(seqs.len(), 3, "seed {seed}: one per sequence");
        assert_eq!(three, pick_sheet_samples(&samples, &cams, 3, seed));
        let all = pick_sheet_samples(&samples, &cams, 100, seed);
        let frames: BTreeSet<u32> = all.iter().map(|s| s.frame).collect();
        assert_eq!(frames, (0..8).collect(), "each eligible sample once");
        assert_eq!(all.len(), 8);
        orders.insert(all.iter().map(|s| s.frame).collect::<Vec<_>>());
    }
    assert!(orders.len() > 5, "seeds change the choice: {orders:?}");
    assert!(pick_sheet_samples(&samples, &cams, 0, 0).is_empty());
    assert!(pick_sheet_samples(&[], &cams, 4, 0).is_empty());
}

#[test]
fn finger_colours_and_sheet_geometry() {
    let fingers: Vec<usize> = (0..JOINT_COUNT).map(finger_of).collect();
    assert_eq!(
        fingers,
        [
            0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5
        ]
    );
    let sheet = SheetConfig {
        cells_per_row: 3,
        gap_px: 2,
        crop: CropConfig {
            output: ImageSize {
                width: 10,
                height: 8,
            },
            ..CropConfig::default()
        },
        ..SheetConfig::default()
    };
    // Cell 4: column 1, row 1: x = 2 + 1 * (20 + 2), y = 2 + 1 * (8 + 2).
    assert_eq!(cell_origin(4, &sheet), (24, 12));
    assert_eq!(sheet_size(4, &sheet), (2 + 3 * 22, 2 + 2 * 10));
    assert_eq!(sheet_size(2, &sheet), (2 + 2 * 22, 2 + 10));
    assert_eq!(sheet_size(0, &sheet), (2 + 22, 2 + 10));
}

#[test]
fn skeleton_drawing_links_thumb1_to_the_wrist_when_thumb0_is_missing() {
    // Camera at the origin looking down +z; joints on the plane z = 100.
    let cam = camera("400001");
    let mut joints = JointAnnotation {
        joints: [[0.0; 3]; JOINT_COUNT],
        valid: [false; JOINT_COUNT],
    };
    // thumb1 (3) at pixel (20, 50), wrist at pixel (80, 50).
    joints.joints[3] = [-30.0, 0.0, 100.0];
    joints.joints[21] = [30.0, 0.0, 100.0];
    joints.valid[3] = true;
    joints.valid[21] = true;
    let identity: Affine2 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let mut img = image::RgbImage::new(100, 100);
    draw_skeleton(&mut img, &cam, &joints, &identity, 3);
    assert_eq!(img.get_pixel(50, 50).0, FINGER_COLOURS[0], "bone");
    assert_eq!(img.get_pixel(20, 50).0, FINGER_COLOURS[0], "thumb dot");
    assert_eq!(img.get_pixel(80, 50).0, FINGER_COLOURS[5], "wrist dot");
    assert_eq!(img.get_pixel(84, 50).0, [0, 0, 0], "rim");
    assert_eq!(img.get_pixel(50, 40).0, [0, 0, 0], "nothing else");
    let drawn = img.pixels().filter(|p| p.0 != [0, 0, 0]).count();
    // Two discs of radius 3 (29 pixel centres each) and the bone between.
    assert!(drawn > 2 * 29 && drawn < 2 * 29 + 61, "{drawn}");
}

#[test]
fn png_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let img = image::RgbImage::from_fn(5, 3, |i, j| image::Rgb([i as u8 * 40, j as u8, 7]));
    let path = dir.path().join("sheet.png");
    write_png(&path, &img).unwrap();
    assert_eq!(read_rgb_image(&path).unwrap(), img);
}
