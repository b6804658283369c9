//! Tests of the capture studio.

use super::*;

#[test]
fn bundled_poses_parse_and_cover_the_paper_names() {
    let lib = PoseLibrary::bundled().unwrap();
    // The supplement: 40 pre-defined training poses, 14 test gestures.
    assert_eq!(lib.training_poses.len(), 40);
    assert_eq!(lib.test_gestures.len(), 14);
    for name in ["good_luck", "star_trek", "middle_finger", "neutral_rigid"] {
        assert!(lib.training_poses.iter().any(|p| p == name), "{name}");
    }
    for g in ["five_countdown", "snap_all", "cash_money", "finger_walk"] {
        assert!(lib.test_gestures.contains_key(g), "{g}");
    }
    let train: std::collections::BTreeSet<_> = lib.training_poses.iter().collect();
    assert_eq!(train.len(), 40, "no duplicate training poses");
    // A fist flexes every finger's mcp by 85 degrees about local z.
    let e = lib.pose("fist").unwrap().euler();
    for j in [joint::INDEX1, joint::MIDDLE1, joint::RING1, joint::PINKY1] {
        assert!((e[j][2] - 85f64.to_radians()).abs() < 1e-12);
    }
    assert_eq!(e[joint::WRIST], [0.0; 3]);
}

#[test]
fn unknown_pose_name_is_an_error() {
    let text = r#"{"poses": {}, "training_poses": ["nope"], "test_gestures": {}}"#;
    let err = PoseLibrary::parse(Path::new("p.json"), text).unwrap_err();
    assert!(err.to_string().contains("nope"), "{err}");
}

#[test]
fn plan_interpolates_keyframes_and_numbers_globally() {
    let lib = PoseLibrary::bundled().unwrap();
    let c = SynthConfig::preset(SynthPreset::Default, PathBuf::new(), 1, 0, &lib);
    let plan = plan_frames(&c);
    assert_eq!(plan.len(), 68);
    for (i, p) in plan.iter().enumerate() {
        assert_eq!(p.frame as usize, i);
    }
    // train_fist: 20 frames over 4 keyframes (19 steps of 3/19): frame 0
    // is the first keyframe, frame 19 the last, frame 1 3/19 of the way
    // from the first to the second.
    assert_eq!((plan[0].from.as_str(), plan[0].t), ("neutral_relaxed", 0.0));
    assert_eq!((plan[19].from.as_str(), plan[19].t), ("aokay", 0.0));
    assert_eq!(plan[1].to, "fist");
    assert!((plan[1].t - 3.0 / 19.0).abs() < 1e-12);
    assert!(plan[..60].iter().all(|p| !p.test));
    assert!(plan[60..].iter().all(|p| p.test));
}

#[test]
fn camera_rig_looks_at_origin() {
    let cams = camera_rig(&CameraRigConfig::default()).unwrap();
    assert_eq!(cams.len(), 12);
    assert_eq!(cams[0].name, "400001");
    for c in &cams {
        let p = c.project([0.0; 3]).unwrap();
        // The origin lands on the principal point (tolerance 1e-9 px) at
        // the sphere radius (1e-9 mm).
        assert!((p[0] - c.cx).abs() < 1e-9 && (p[1] - c.cy).abs() < 1e-9);
        assert!((p[2] - 1000.0).abs() < 1e-9);
    }
}

fn low_res() -> HandModel {
    HandModel::load(&dhm_model::bundled_low_res_hand_model_dir()).unwrap()
}

#[test]
fn zero_variation_subject_is_the_template() {
    let model = low_res();
    let rig = model.rig_data();
    let none = SubjectVariationConfig {
        bone_length: 0.0,
        thickness_mm: 0.0,
        palm_width: 0.0,
        bulge_mm_per_rad: 0.0,
        population: Population::Independent,
    };
    let shape = SubjectShape::sample(rig, &none, &mut SynthRng::new(1, 2));
    assert!(
        shape
            .skeleton_corrective
            .iter()
            .flatten()
            .all(|&x| x == 0.0)
    );
    let rest = SubjectRest::new(rig, model.faces(), &shape);
    let fist = PoseLibrary::bundled()
        .unwrap()
        .pose("fist")
        .unwrap()
        .euler();
    let off = rest.offsets(rig, &shape, &fist);
    assert!(off.iter().flatten().all(|&x| x == 0.0));
}

/// The factored population: within a subject the finger bones share most
/// of their change (size and finger factors), the thicknesses theirs
/// (slenderness), within the documented bounds; the independent one does
/// not; both stay within the configured ranges.
#[test]
fn a_factored_population_varies_along_few_directions() {
    let model = low_res();
    let rig = model.rig_data();
    let finger_bones: Vec<usize> = (0..JOINT_COUNT)
        .filter(|&j| matches!(rig.parents[j], Some(p) if rig.parents[p].is_some()))
        .collect();
    // Mean over subjects of the within-subject spread of the finger-bone
    // changes, relative to the range.
    let spread = |population: Population| {
        let var = SubjectVariationConfig {
            population,
            ..SubjectVariationConfig::default()
        };
        let mut total = 0.0;
        for seed in 0..40 {
            let shape = SubjectShape::sample(rig, &var, &mut SynthRng::new(seed, 9));
            let d: Vec<f64> = finger_bones
                .iter()
                .map(|&j| shape.bone_length_scale[j] - 1.0)
                .collect();
            assert!(d.iter().all(|x| x.abs() <= 1.1 * var.bone_length + 1e-12));
            assert!(
                shape
                    .thickness_mm
                    .iter()
                    .all(|t| t.abs() <= var.thickness_mm + 1e-12)
            );
            let mean = d.iter().sum::<f64>() / d.len() as f64;
            let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
            total += sd / var.bone_length / 40.0;
        }
        total
    };
    let (independent, factored) = (
        spread(Population::Independent),
        spread(Population::Factored),
    );
    // Uniform in [-1, 1]: sd 0.58; the factored residual: 0.1 x 0.58.
    assert!(independent > 0.45, "{independent}");
    assert!(factored < 0.08, "{factored}");
}

#[test]
fn bone_scales_change_rest_bone_lengths_exactly() {
    let model = low_res();
    let rig = model.rig_data();
    let var = SubjectVariationConfig {
        palm_width: 0.0,
        ..SubjectVariationConfig::default()
    };
    let shape = SubjectShape::sample(rig, &var, &mut SynthRng::new(3, 4));
    let zero = vec![[0.0; 3]; JOINT_COUNT];
    let template = pose_hand_f64(rig, &zero, &zero, None, &RootF64::Rest);
    let subject = pose_hand_f64(rig, &zero, &shape.skeleton_corrective, None, &RootF64::Rest);
    let len = |p: &[[f64; 3]], a: usize, b: usize| dot(sub(p[a], p[b]), sub(p[a], p[b])).sqrt();
    for j in 0..JOINT_COUNT {
        let Some(p) = rig.parents[j] else { continue };
        let (l0, l1) = (len(&template.joints, j, p), len(&subject.joints, j, p));
        // Tolerance 1e-9 mm on lengths of ~10-90 mm.
        assert!(
            (l1 - shape.bone_length_scale[j] * l0).abs() < 1e-9,
            "joint {j}: {l0} -> {l1}"
        );
    }
    assert!(
        shape
            .bone_length_scale
            .iter()
            .any(|s| (s - 1.0).abs() > 0.01)
    );
}

#[test]
fn bulge_is_zero_unflexed_and_pushes_out_along_normals_when_flexed() {
    let model = low_res();
    let rig = model.rig_data();
    let shape = SubjectShape::sample(
        rig,
        &SubjectVariationConfig::default(),
        &mut SynthRng::new(5, 6),
    );
    let rest = SubjectRest::new(rig, model.faces(), &shape);
    let zero = [[0.0; 3]; JOINT_COUNT];
    assert_eq!(rest.offsets(rig, &shape, &zero), rest.static_offset);
    let fist = PoseLibrary::bundled()
        .unwrap()
        .pose("fist")
        .unwrap()
        .euler();
    let flexed = rest.offsets(rig, &shape, &fist);
    let mut largest: f64 = 0.0;
    for v in 0..flexed.len() {
        let d = sub(flexed[v], rest.static_offset[v]);
        let along = dot(d, rest.normals[v]);
        // Outward only, and parallel to the normal (1e-12 mm).
        assert!(along >= -1e-12);
        let perp = sub(d, rest.normals[v].map(|n| n * along));
        assert!(dot(perp, perp).sqrt() < 1e-12);
        largest = largest.max(along);
    }
    // Up to b * 1.75 rad * 1 (w = 1/2, normal on the volar axis): > 0.1 mm
    // somewhere, below 2 b * 1.75 rad everywhere (two joints can overlap).
    assert!(largest > 0.1, "{largest}");
    assert!(largest < 2.0 * shape.bulge_mm_per_rad * 1.75, "{largest}");
}

#[test]
fn contact_pushes_palm_skin_out_of_the_fingertips() {
    let model = low_res();
    let rig = model.rig_data();
    let zeros = vec![[0.0; 3]; JOINT_COUNT];
    let rest = pose_hand_f64(
        rig,
        &zeros,
        &vec![[0.0; 3]; JOINT_COUNT],
        None,
        &RootF64::Rest,
    );
    let contact = ContactModel::new(&rest.vertices, &rest.joints, model.segmentation());
    assert!(!contact.palm.is_empty());
    assert!(
        contact.radii.iter().flatten().all(|&r| r > 1.0 && r < 20.0),
        "{:?}",
        contact.radii
    );
    // Golden: a palm vertex 1 mm from the centre of the index tip's first
    // sphere lands on that sphere's surface, along the same direction.
    let mut verts = rest.vertices.clone();
    let v = contact.palm[0];
    let c = rest.joints[joint::INDEX3];
    verts[v] = [c[0] + 1.0, c[1], c[2]];
    contact.apply(&mut verts, &rest.joints);
    let d = distance(verts[v], c);
    assert!(d >= contact.radii[0][0] - 1e-9, "{d}");
    assert!((verts[v][1] - c[1]).abs() < 1e-9 || d > contact.radii[0][0]);
    // A fist: after the deformation no palm vertex is inside a fingertip sphere.
    let lib = PoseLibrary::bundled().unwrap();
    let fist = lib.pose("fist").unwrap().euler().to_vec();
    let mut posed = pose_hand_f64(
        rig,
        &fist,
        &vec![[0.0; 3]; JOINT_COUNT],
        None,
        &RootF64::Rest,
    );
    let before = contact.max_penetration(&posed.vertices, &posed.joints);
    let moved = contact.apply(&mut posed.vertices, &posed.joints);
    let after = contact.max_penetration(&posed.vertices, &posed.joints);
    assert!(
        after <= 1e-6,
        "still {after} mm inside (before {before}, moved {moved})"
    );
    assert_eq!(moved > 0, before > 0.0);
}

#[test]
fn rng_is_deterministic_and_roughly_uniform() {
    let mut a = SynthRng::new(7, 3);
    let mut b = SynthRng::new(7, 3);
    let xs: Vec<f64> = (0..1000).map(|_| a.uniform()).collect();
    let ys: Vec<f64> = (0..1000).map(|_| b.uniform()).collect();
    assert_eq!(xs, ys);
    let mean = xs.iter().sum::<f64>() / 1000.0;
    // Mean of 1000 U(0,1): sd 0.009; tolerance 0.05.
    assert!((mean - 0.5).abs() < 0.05, "{mean}");
}
