//! Round trips and golden parses of the reference hand-model directory.

mod common;

use common::{line_starting_with, read_text, write_text};
use dhm_model::files::{
    GLOBAL_POSE_FILE, HandModelFiles, JOINT_COUNT, OBJ_FILE, SKINNING_WEIGHT_FILE,
    ValidationTolerance, read_hand_model_dir, read_hand_model_dir_with, write_hand_model_dir,
};

fn assert_close(a: &HandModelFiles, b: &HandModelFiles, tol: f64) {
    let close = |x: f64, y: f64| (x - y).abs() <= tol;
    assert_eq!(a.vertices.len(), b.vertices.len());
    for (p, q) in a.vertices.iter().zip(&b.vertices) {
        assert!((0..3).all(|k| close(p[k], q[k])), "{p:?} vs {q:?}");
    }
    assert_eq!(a.uvs, b.uvs);
    assert_eq!(a.faces, b.faces);
    assert_eq!(a.face_uvs, b.face_uvs);
    assert_eq!(a.joint_names, b.joint_names);
    assert_eq!(a.parents, b.parents);
    assert_eq!(a.skinning_weights, b.skinning_weights);
    for (pa, pb) in [
        (&a.local_pose, &b.local_pose),
        (&a.global_pose, &b.global_pose),
        (&a.global_pose_inv, &b.global_pose_inv),
    ] {
        assert_eq!(pa.len(), pb.len());
        for (ma, mb) in pa.iter().zip(pb) {
            assert!(
                ma.iter()
                    .flatten()
                    .zip(mb.iter().flatten())
                    .all(|(x, y)| close(*x, *y)),
                "{ma:?} vs {mb:?}"
            );
        }
    }
}

#[test]
fn write_then_read_round_trips() {
    let tmp = tempfile::Builder::new()
        .prefix("roundtrip")
        .tempdir()
        .unwrap();
    let dir = tmp.path().join("hand_model");
    let model = HandModelFiles::tiny_example();
    write_hand_model_dir(&dir, &model).unwrap();
    let back = read_hand_model_dir(&dir).unwrap();
    // Tolerance 1e-9 mm: the OBJ's cm scaling may cost one rounding step.
    assert_close(&model, &back, 1e-9);
    // Everything but the OBJ coordinates is written with round-trip digits.
    assert_eq!(model.local_pose, back.local_pose);
    assert_eq!(model.global_pose, back.global_pose);
    assert_eq!(model.global_pose_inv, back.global_pose_inv);
    assert_eq!(model.segmentation(), back.segmentation());

    // Writing again over an existing directory works and leaves no
    // temporary files behind.
    write_hand_model_dir(&dir, &back).unwrap();
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "global_pose.txt",
            "global_pose_inv.txt",
            "hand.obj",
            "local_pose.txt",
            "skeleton.txt",
            "skinning_weight.txt"
        ]
    );
    assert_close(&model, &read_hand_model_dir(&dir).unwrap(), 1e-9);
}

#[test]
fn written_files_follow_the_reference_layout() {
    let tmp = tempfile::Builder::new().prefix("layout").tempdir().unwrap();
    let dir = tmp.path();
    let model = HandModelFiles::tiny_example();
    write_hand_model_dir(dir, &model).unwrap();

    // OBJ in centimetres: the first vertex's x / 10.
    let obj = read_text(dir, OBJ_FILE);
    let first_v = obj.lines().find(|l| l.starts_with("v ")).unwrap();
    let x_cm: f64 = first_v.split(' ').nth(1).unwrap().parse().unwrap();
    assert!(
        (x_cm * 10.0 - model.vertices[0][0]).abs() < 1e-9,
        "{first_v}"
    );
    // Faces in the `v/vt` form the reference parser expects.
    let first_f = obj.lines().find(|l| l.starts_with("f ")).unwrap();
    assert_eq!(first_f, "f 1/3 2/1 3/2");

    // The reference drops the last space-separated token of weight and pose
    // lines, so they must end with a space.
    let weights = read_text(dir, SKINNING_WEIGHT_FILE);
    let data: Vec<&str> = weights.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(data.len(), model.vertices.len());
    assert_eq!(data[1], "1 b_r_wrist 0.25 b_r_thumb1 0.75 ");
    let pose = read_text(dir, GLOBAL_POSE_FILE);
    for l in pose.lines().filter(|l| !l.starts_with('#')) {
        assert!(l.ends_with(' '));
        assert_eq!(l.split(' ').count(), 18, "{l}");
    }
    assert_eq!(
        pose.lines().filter(|l| !l.starts_with('#')).count(),
        JOINT_COUNT
    );
    let skeleton = read_text(dir, "skeleton.txt");
    assert!(skeleton.contains("\nb_r_thumb0 4 21\n"), "{skeleton}");
    assert!(skeleton.contains("\nb_r_wrist 21 -1\n"), "{skeleton}");
}

#[test]
fn invalid_model_is_not_written() {
    let tmp = tempfile::Builder::new()
        .prefix("nowrite")
        .tempdir()
        .unwrap();
    let dir = tmp.path().join("out");
    let mut model = HandModelFiles::tiny_example();
    model.skinning_weights[0][0].1 = 0.5;
    let e = write_hand_model_dir(&dir, &model).unwrap_err();
    assert!(e.to_string().contains("sum to 0.5"), "{e}");
    assert!(!dir.exists());
}

#[test]
fn golden_hand_written_obj_in_centimetres() {
    let tmp = tempfile::Builder::new().prefix("golden").tempdir().unwrap();
    let dir = tmp.path();
    write_hand_model_dir(dir, &HandModelFiles::tiny_example()).unwrap();
    // Ten vertices (the weight file has ten rows), every face form with
    // texture indices, plus statements that must be ignored.
    let obj = "# exported\nmtllib hand.mtl\no Hand\ng skin\ns off\nusemtl m0\n\
               v 1 0 0\nv 0 2 0\nv 0 0 3\nv 1.5 -2.25 0.125\nv 0 0 0 0.9 0.8 0.7\n\
               v 10 10 10\nv -1 -1 -1\nv 2e-1 3E1 -4.5e+0\nv 0.001 0.002 0.003\nv 7 8 9\n\
               vt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\nvn 0 1 0\n\
               f 1/1 2/2 3/3\nf 4/1/1 5/2/2 6/3/1\nf 7/3 8/2 -1/1\nf -1/-1/-2 1/1/1 2/2/2\n";
    write_text(dir, OBJ_FILE, obj);
    let m = read_hand_model_dir(dir).unwrap();
    let expected_mm = [
        [10.0, 0.0, 0.0],
        [0.0, 20.0, 0.0],
        [0.0, 0.0, 30.0],
        [15.0, -22.5, 1.25],
        [0.0, 0.0, 0.0],
        [100.0, 100.0, 100.0],
        [-10.0, -10.0, -10.0],
        [2.0, 300.0, -45.0],
        [0.01, 0.02, 0.03],
        [70.0, 80.0, 90.0],
    ];
    assert_eq!(m.vertices.len(), expected_mm.len());
    for (p, q) in m.vertices.iter().zip(&expected_mm) {
        // One rounding of the x10 product: 1e-12 mm is ample.
        assert!(
            (0..3).all(|k| (p[k] - q[k]).abs() < 1e-12),
            "{p:?} vs {q:?}"
        );
    }
    assert_eq!(m.uvs, vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]);
    assert_eq!(m.faces, vec![[0, 1, 2], [3, 4, 5], [6, 7, 9], [9, 0, 1]]);
    assert_eq!(m.face_uvs, vec![[0, 1, 2], [0, 1, 2], [2, 1, 0], [2, 0, 1]]);
}

#[test]
fn tolerances_are_configurable() {
    let tmp = tempfile::Builder::new().prefix("tol").tempdir().unwrap();
    let dir = tmp.path();
    write_hand_model_dir(dir, &HandModelFiles::tiny_example()).unwrap();
    // Shift b_r_middle2's global translation by 0.05 mm: beyond the default
    // 1e-2 mm chain tolerance, within a loosened one (the inverse check is
    // loosened too, as the inverse no longer matches).
    let line = line_starting_with(dir, GLOBAL_POSE_FILE, "b_r_middle2 ");
    common::edit_line(dir, GLOBAL_POSE_FILE, line, |l| {
        let x: f64 = l.split_whitespace().nth(4).unwrap().parse().unwrap();
        common::replace_field(l, 4, &format!("{}", x + 0.05))
    });
    let e = read_hand_model_dir(dir).unwrap_err();
    common::assert_error(&e, GLOBAL_POSE_FILE, Some(line), "b_r_middle2");
    let loose = ValidationTolerance {
        chain_translation_mm: 0.1,
        inverse_translation_mm: 0.1,
        ..Default::default()
    };
    let m = read_hand_model_dir_with(dir, &loose).unwrap();
    assert!(m.validate().is_err());
    m.validate_with(&loose).unwrap();
}

/// The reference template's size (12,553 vertices, ~25k triangles): the
/// round trip stays exact to 1e-9 mm and fast. Prints timings with
/// `--nocapture` (not asserted: the machine is shared).
#[test]
fn realistic_size_round_trip() {
    let mut model = HandModelFiles::tiny_example();
    let vertex_count = 12_553usize;
    model.vertices = (0..vertex_count)
        .map(|v| {
            let a = v as f64;
            [
                (a * 0.618_033_988_75).sin() * 90.0,
                (a * 0.414_213_562_37).cos() * 40.0 + 0.123_456_789,
                a * 0.007_1 - 44.4,
            ]
        })
        .collect();
    model.uvs = (0..vertex_count)
        .map(|v| [v as f64 / vertex_count as f64, 0.5])
        .collect();
    model.faces = (0..vertex_count as u32 - 2)
        .flat_map(|i| [[i, i + 1, i + 2], [i + 2, i + 1, i]])
        .take(25_000)
        .collect();
    model.face_uvs = model.faces.clone();
    model.skinning_weights = (0..vertex_count)
        .map(|v| vec![(v % JOINT_COUNT, 0.625), ((v + 7) % JOINT_COUNT, 0.375)])
        .collect();
    model.validate().unwrap();

    let tmp = tempfile::Builder::new()
        .prefix("realistic")
        .tempdir()
        .unwrap();
    let dir = tmp.path();
    let t0 = std::time::Instant::now();
    write_hand_model_dir(dir, &model).unwrap();
    let t1 = std::time::Instant::now();
    let back = read_hand_model_dir(dir).unwrap();
    let t2 = std::time::Instant::now();
    assert_close(&model, &back, 1e-9);
    let exact = model
        .vertices
        .iter()
        .flatten()
        .zip(back.vertices.iter().flatten())
        .filter(|(a, b)| a == b)
        .count();
    println!(
        "V={vertex_count} F={}: write {:?}, read+validate {:?}; {exact} of {} coordinates bit-exact",
        model.faces.len(),
        t1 - t0,
        t2 - t1,
        3 * vertex_count
    );
}

/// The templates bundled in `assets/` (written by `cargo xtask import-hand`)
/// pass the reader's validation with the default tolerances, and read back
/// identically after a rewrite.
#[test]
fn bundled_templates_read_and_round_trip() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets");
    for name in ["hand_model", "hand_model_low"] {
        let dir = root.join(name);
        let model = read_hand_model_dir(&dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(model.joint_names.len(), JOINT_COUNT);
        let tmp = tempfile::Builder::new()
            .prefix("bundled")
            .tempdir()
            .unwrap();
        write_hand_model_dir(tmp.path(), &model).unwrap();
        let back = read_hand_model_dir(tmp.path()).unwrap();
        // 1e-9 mm: the cm scaling of the OBJ may cost one rounding step.
        assert_close(&model, &back, 1e-9);
    }
}
