//! Tests of the hand-model files: golden files, errors naming file, line
//! and field, round trips.

use super::*;

fn p() -> std::path::PathBuf {
    std::path::PathBuf::from("m/file.txt")
}

#[test]
fn reference_tables_agree() {
    assert_eq!(JOINT_NAMES[ROOT_JOINT], "wrist");
    assert_eq!(REFERENCE_PARENTS.iter().filter(|p| p.is_none()).count(), 1);
    // Every finger chain ends at the wrist in 4 (5 for the thumb) steps.
    for (tip, steps) in [(0, 5), (5, 4), (9, 4), (13, 4), (17, 4)] {
        let mut j = tip;
        for _ in 0..steps {
            j = REFERENCE_PARENTS[j].unwrap();
        }
        assert_eq!(j, ROOT_JOINT, "chain from {}", JOINT_NAMES[tip]);
    }
}

#[test]
fn tiny_example_is_valid() {
    let m = HandModelFiles::tiny_example();
    m.validate().unwrap();
    assert_eq!(m.joint_names[0], "b_r_thumb_null");
    assert_eq!(m.joint_names[21], "b_r_wrist");
}

#[test]
fn golden_obj_all_face_forms_and_cm_to_mm() {
    let text = "# comment\r\nmtllib hand.mtl\no hand\ng g0\ns 1\nusemtl skin\n\
                v 1 2 3\nv -0.5 0.25 1e-1\nv 0 0 0 0.5 0.5 0.5\nv 1.5 2.5 3.5\n\
                vt 0.5 0.25\nvt 1 0 0\nvn 0 0 1\n\
                f 1/1 2/2 3/1\nf 1/2/1 3/1/1 4/2/1\nf -4/-2 -3/-1 -1/1\n";
    let obj = parse_obj(&p(), text.as_bytes()).unwrap();
    // cm -> mm: x10, compared to 1e-12 mm (one rounding of the product).
    let expected = [
        [10.0, 20.0, 30.0],
        [-5.0, 2.5, 1.0],
        [0.0, 0.0, 0.0],
        [15.0, 25.0, 35.0],
    ];
    assert_eq!(obj.vertices.len(), 4);
    for (a, b) in obj.vertices.iter().zip(&expected) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-12, "{a:?} vs {b:?}");
        }
    }
    assert_eq!(obj.uvs, vec![[0.5, 0.25], [1.0, 0.0]]);
    assert_eq!(obj.faces, vec![[0, 1, 2], [0, 2, 3], [0, 1, 3]]);
    assert_eq!(obj.face_uvs, vec![[0, 1, 0], [1, 0, 1], [0, 1, 0]]);
    assert_eq!(obj.face_lines, vec![14, 15, 16]);
    assert_eq!(obj.vertex_lines, vec![7, 8, 9, 10]);

    let plain = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 3//1 2//1 1//1\n";
    let obj = parse_obj(&p(), plain.as_bytes()).unwrap();
    assert_eq!(obj.faces, vec![[0, 1, 2], [2, 1, 0]]);
    assert!(obj.face_uvs.is_empty());
}

fn parse_err(text: &str) -> HandModelError {
    match parse_obj(&p(), text.as_bytes()) {
        Ok(_) => panic!("expected an error for {text:?}"),
        Err(e) => e,
    }
}

#[test]
fn obj_errors_name_the_line() {
    let cases: [(&str, usize, &str); 10] = [
        ("v 0 0 0\nv 1 0\n", 2, "3 coordinates"),
        ("v 0 0 nan\n", 1, "vertex 0 coordinate z is NaN"),
        (
            "v 0 0 0\nv 0 x 0\n",
            2,
            "vertex 1 coordinate y: `x` is not a number",
        ),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3 4\n",
            5,
            "only triangles",
        ),
        ("v 0 0 0\nf 1 2\n", 2, "needs 3"),
        ("v 0 0 0\nf 0 1 1\n", 2, "1-based"),
        (
            "v 0 0 0\nvt 0 0\nf 1/1 1/1 1/1\nf 1 1 1\n",
            4,
            "has no texture indices",
        ),
        ("v 0 0 0\nf 1/ 1 1\n", 2, "not one of"),
        ("v 0 0 0\nf -2 1 1\n", 2, "relative vertex index -2"),
        (
            "v 0 0 0\ncurv 0 1 2\n",
            2,
            "unsupported OBJ statement `curv`",
        ),
    ];
    for (text, line, needle) in cases {
        let e = parse_err(text);
        assert_eq!(e.line(), Some(line), "{e}");
        assert!(
            e.to_string().contains(needle),
            "{e} should contain {needle:?}"
        );
        assert!(matches!(e, HandModelError::Parse { .. }), "{e}");
    }
    let e = parse_err("v 0 0 0\n\u{0}\u{0}");
    assert!(e.to_string().contains("unsupported"), "{e}");
    let e = match parse_obj(&p(), b"v 0 0 0\nv \xff 0 0\n") {
        Err(e) => e,
        Ok(_) => panic!("invalid UTF-8 accepted"),
    };
    assert_eq!(e.line(), Some(2));
    assert!(e.to_string().contains("UTF-8"));
}

#[test]
fn golden_skeleton_weights_pose() {
    // Skeleton lines in scrambled id order are sorted by id.
    let mut text = String::from("# name id parent\n");
    for j in (0..JOINT_COUNT).rev() {
        let parent = REFERENCE_PARENTS[j].map_or(-1, |p| p as i64);
        text.push_str(&format!("{} {j} {parent}\n", reference_name(j)));
    }
    let s = parse_skeleton(&p(), text.as_bytes()).unwrap();
    assert_eq!(s.names[3], "b_r_thumb1");
    assert_eq!(s.parents, REFERENCE_PARENTS.to_vec());
    assert_eq!(s.lines[21], 2);
    assert_eq!(s.lines[0], 23);

    let ids: HashMap<&str, usize> = s
        .names
        .iter()
        .enumerate()
        .map(|(j, n)| (n.as_str(), j))
        .collect();
    let w = "# vertex weights\n1 b_r_wrist 0.25 b_r_index1 0.75 \n0 b_r_thumb0 1 \n";
    let w = parse_skinning_weights(&p(), w.as_bytes(), 2, &ids).unwrap();
    assert_eq!(w.rows, vec![vec![(4, 1.0)], vec![(21, 0.25), (8, 0.75)]]);
    assert_eq!(w.lines, vec![3, 2]);

    let mut pose = String::new();
    for j in 0..JOINT_COUNT {
        pose.push_str(&reference_name(j));
        for k in 0..16 {
            pose.push_str(&format!(" {}", j * 100 + k));
        }
        pose.push_str(" \n");
    }
    let pose = parse_pose(&p(), pose.as_bytes(), &s.names, &ids).unwrap();
    assert_eq!(pose.matrices[2][1][3], 207.0);
    assert_eq!(pose.matrices[21][3][0], 2112.0);
    assert_eq!(pose.lines[5], 6);
}

#[test]
fn segmentation_ties_go_to_lowest_joint() {
    let mut m = HandModelFiles::tiny_example();
    m.skinning_weights[0] = vec![(7, 0.5), (3, 0.5)];
    m.skinning_weights[1] = vec![(21, 0.25), (9, 0.75)];
    let seg = m.segmentation();
    assert_eq!(seg[0], 3);
    assert_eq!(seg[1], 9);
    let dense = m.dense_weights();
    assert_eq!(dense.len(), m.vertices.len() * JOINT_COUNT);
    assert_eq!(dense[3], 0.5);
    assert_eq!(dense[7], 0.5);
    assert_eq!(dense[JOINT_COUNT + 9], 0.75);
    assert_eq!(dense[JOINT_COUNT + 21], 0.25);
    // Each row of the example sums to 1 exactly (binary fractions).
    for v in 0..m.vertices.len() {
        let s: f64 = dense[v * JOINT_COUNT..(v + 1) * JOINT_COUNT].iter().sum();
        assert_eq!(s, 1.0);
    }
}

#[test]
fn in_memory_validation_names_bare_files() {
    let mut m = HandModelFiles::tiny_example();
    m.skinning_weights[4] = vec![(2, 0.9)];
    let e = m.validate().unwrap_err();
    assert_eq!(e.path(), Path::new(SKINNING_WEIGHT_FILE));
    assert_eq!(e.line(), None);
    assert!(e.to_string().contains("sum to 0.9"), "{e}");

    let mut m = HandModelFiles::tiny_example();
    m.global_pose_inv[3][0][3] += 0.1;
    let e = m.validate().unwrap_err();
    assert_eq!(e.path(), Path::new(GLOBAL_POSE_INV_FILE));
    assert!(e.to_string().contains("b_r_thumb1"), "{e}");
    // A loose tolerance accepts it; the check is not silently skipped.
    let loose = ValidationTolerance {
        inverse_translation_mm: 0.2,
        ..Default::default()
    };
    m.validate_with(&loose).unwrap();

    let mut m = HandModelFiles::tiny_example();
    m.faces[2] = [1, 4, 1];
    let e = m.validate().unwrap_err();
    assert!(e.to_string().contains("degenerate"), "{e}");

    let mut m = HandModelFiles::tiny_example();
    m.joint_names.swap(1, 2);
    let e = m.validate().unwrap_err();
    assert!(
        e.to_string()
            .contains("joint id 1 is b_r_thumb2, expected b_r_thumb3"),
        "{e}"
    );

    let mut m = HandModelFiles::tiny_example();
    m.parents[8] = Some(12);
    let e = m.validate().unwrap_err();
    assert!(
        e.to_string()
            .contains("parent of b_r_index1 is b_r_middle1, the reference skeleton has b_r_wrist"),
        "{e}"
    );

    // A reflection has an orthonormal matrix but det -1.
    let mut m = HandModelFiles::tiny_example();
    for c in 0..3 {
        m.local_pose[0][c][0] = -m.local_pose[0][c][0];
    }
    let e = m.validate().unwrap_err();
    assert!(e.to_string().contains("determinant"), "{e}");
    assert_eq!(e.path(), Path::new(LOCAL_POSE_FILE));
}

#[test]
fn obj_coordinates_round_trip_through_centimetres() {
    // The writer picks a decimal that the reader maps back exactly
    // where one exists; else within one rounding (|x| * 2^-52).
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut exact = 0;
    let n = 2000;
    for _ in 0..n {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let mm = (state >> 11) as f64 / (1u64 << 53) as f64 * 400.0 - 200.0;
        let text = format_obj_coordinate(mm);
        let back = text.parse::<f64>().unwrap() * MM_PER_OBJ_UNIT;
        assert!(
            (back - mm).abs() <= mm.abs() * 2.3e-16,
            "{mm} -> {text} -> {back}"
        );
        if back == mm {
            exact += 1;
        }
    }
    assert!(exact * 10 >= n * 9, "only {exact} of {n} exact");
    assert_eq!(format_f64(6.123e-17).parse::<f64>().unwrap(), 6.123e-17);
    assert_eq!(format_f64(-0.0), "-0");
}
