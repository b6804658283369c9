//! Malformed hand-model directories: each gives an error naming the file
//! (and line, where there is one) and what is wrong; none panics.

mod common;

use std::path::Path;

use common::{assert_error, edit_line, line_starting_with, replace_field, write_text};
use dhm_model::HandModelError;
use dhm_model::files::{
    GLOBAL_POSE_FILE, GLOBAL_POSE_INV_FILE, HandModelFiles, LOCAL_POSE_FILE, OBJ_FILE,
    SKELETON_FILE, SKINNING_WEIGHT_FILE, read_hand_model_dir, write_hand_model_dir,
};
use dhm_skin::rng::SplitMix64;

const ALL_FILES: [&str; 6] = [
    OBJ_FILE,
    SKELETON_FILE,
    SKINNING_WEIGHT_FILE,
    LOCAL_POSE_FILE,
    GLOBAL_POSE_FILE,
    GLOBAL_POSE_INV_FILE,
];

/// A directory holding the valid tiny example.
fn valid_dir(tag: &str) -> tempfile::TempDir {
    let tmp = tempfile::Builder::new().prefix(tag).tempdir().unwrap();
    write_hand_model_dir(tmp.path(), &HandModelFiles::tiny_example()).unwrap();
    read_hand_model_dir(tmp.path()).expect("the example must be valid");
    tmp
}

fn read_err(dir: &Path) -> HandModelError {
    read_hand_model_dir(dir).expect_err("malformed model accepted")
}

/// Edit the line of `file` starting with `prefix`; returns its number.
fn edit(dir: &Path, file: &str, prefix: &str, f: impl FnOnce(&str) -> String) -> usize {
    let line = line_starting_with(dir, file, prefix);
    edit_line(dir, file, line, f);
    line
}

#[test]
fn missing_file() {
    for file in ALL_FILES {
        let tmp = valid_dir("missing");
        std::fs::remove_file(tmp.path().join(file)).unwrap();
        let e = read_err(tmp.path());
        match &e {
            HandModelError::Io { source, .. } => {
                assert_eq!(source.kind(), std::io::ErrorKind::NotFound, "{e}")
            }
            other => panic!("expected an I/O error, got {other}"),
        }
        assert_error(&e, file, None, file);
    }
}

#[test]
fn truncated_lines() {
    let tmp = valid_dir("truncated");
    let dir = tmp.path();
    let line = edit(dir, LOCAL_POSE_FILE, "b_r_index2 ", |l| {
        l.split_whitespace().take(15).collect::<Vec<_>>().join(" ")
    });
    let e = read_err(dir);
    assert_error(
        &e,
        LOCAL_POSE_FILE,
        Some(line),
        "16 matrix entries, found 14",
    );

    let tmp = valid_dir("truncated-obj");
    let dir = tmp.path();
    let line = edit(dir, OBJ_FILE, "v ", |l| {
        l.rsplit_once(' ').unwrap().0.to_string()
    });
    assert_error(&read_err(dir), OBJ_FILE, Some(line), "3 coordinates");

    let tmp = valid_dir("truncated-weight");
    let dir = tmp.path();
    let line = edit(dir, SKINNING_WEIGHT_FILE, "3 ", |l| {
        l.rsplit_once(' ')
            .unwrap()
            .0
            .rsplit_once(' ')
            .unwrap()
            .0
            .to_string()
    });
    assert_error(
        &read_err(dir),
        SKINNING_WEIGHT_FILE,
        Some(line),
        "has no weight",
    );

    let tmp = valid_dir("truncated-skeleton");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_ring1 ", |l| {
        l[..l.len() - 3].to_string()
    });
    assert_error(&read_err(dir), SKELETON_FILE, Some(line), "found 2 fields");
}

#[test]
fn nan_and_infinite_numbers() {
    let tmp = valid_dir("nan");
    let dir = tmp.path();
    // Vertex 1: `1 b_r_wrist 0.25 b_r_thumb1 0.75`.
    let line = edit(dir, SKINNING_WEIGHT_FILE, "1 ", |l| {
        replace_field(l, 4, "NaN")
    });
    assert_error(
        &read_err(dir),
        SKINNING_WEIGHT_FILE,
        Some(line),
        "weight for b_r_thumb1 is NaN",
    );

    let tmp = valid_dir("nan-pose");
    let dir = tmp.path();
    let line = edit(dir, GLOBAL_POSE_FILE, "b_r_pinky3 ", |l| {
        replace_field(l, 6, "nan")
    });
    assert_error(
        &read_err(dir),
        GLOBAL_POSE_FILE,
        Some(line),
        "entry (row 1, col 1) of b_r_pinky3 is NaN",
    );

    let tmp = valid_dir("inf-obj");
    let dir = tmp.path();
    let line = edit(dir, OBJ_FILE, "vt ", |l| replace_field(l, 2, "-inf"));
    assert_error(
        &read_err(dir),
        OBJ_FILE,
        Some(line),
        "texture coordinate 0 v is infinite",
    );
}

#[test]
fn non_number() {
    let tmp = valid_dir("nonnumber");
    let dir = tmp.path();
    let line = edit(dir, GLOBAL_POSE_INV_FILE, "b_r_thumb0 ", |l| {
        replace_field(l, 16, "1.0.0")
    });
    assert_error(
        &read_err(dir),
        GLOBAL_POSE_INV_FILE,
        Some(line),
        "entry (row 3, col 3) of b_r_thumb0: `1.0.0` is not a number",
    );

    let tmp = valid_dir("nonnumber-skeleton");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_index3 ", |l| {
        replace_field(l, 2, "seven")
    });
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        "parent id `seven` of b_r_index3",
    );

    let tmp = valid_dir("nonnumber-face");
    let dir = tmp.path();
    let line = edit(dir, OBJ_FILE, "f ", |l| replace_field(l, 2, "2/x"));
    assert_error(
        &read_err(dir),
        OBJ_FILE,
        Some(line),
        "texture coordinate index `x`",
    );
}

#[test]
fn wrong_joint_count() {
    let tmp = valid_dir("count");
    let dir = tmp.path();
    let text = common::read_text(dir, SKELETON_FILE);
    let without: String = text
        .lines()
        .filter(|l| !l.starts_with("b_r_thumb_null "))
        .map(|l| format!("{l}\n"))
        .collect();
    write_text(dir, SKELETON_FILE, &without);
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        None,
        "expected 22 joints, found 21; missing b_r_thumb_null",
    );

    // An extra joint.
    write_text(dir, SKELETON_FILE, &format!("{text}b_r_extra 22 21\n"));
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        None,
        "expected 22 joints, found 23",
    );
}

#[test]
fn unknown_joint_name() {
    let tmp = valid_dir("unknown");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_ring2 ", |l| {
        replace_field(l, 0, "b_r_ring9")
    });
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        "unknown joint name \"b_r_ring9\" at joint id 15, expected b_r_ring2",
    );

    // A name without the prefix.
    let tmp = valid_dir("unprefixed");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_wrist ", |l| {
        replace_field(l, 0, "wrist")
    });
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        "expected b_r_wrist",
    );

    // Right names at the wrong ids.
    let tmp = valid_dir("swapped");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_middle3 ", |l| {
        replace_field(l, 0, "b_r_middle2x")
    });
    edit(dir, SKELETON_FILE, "b_r_middle2 ", |l| {
        replace_field(l, 0, "b_r_middle3")
    });
    edit(dir, SKELETON_FILE, "b_r_middle2x ", |l| {
        replace_field(l, 0, "b_r_middle2")
    });
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        "joint id 10 is b_r_middle2, expected b_r_middle3",
    );

    // Unknown names in the files that refer to the skeleton.
    for file in [
        SKINNING_WEIGHT_FILE,
        LOCAL_POSE_FILE,
        GLOBAL_POSE_FILE,
        GLOBAL_POSE_INV_FILE,
    ] {
        let tmp = valid_dir("unknown-ref");
        let dir = tmp.path();
        let (prefix, field) = if file == SKINNING_WEIGHT_FILE {
            ("2 ", 1)
        } else {
            ("b_r_ring3 ", 0)
        };
        let line = edit(dir, file, prefix, |l| replace_field(l, field, "b_r_ring7"));
        assert_error(
            &read_err(dir),
            file,
            Some(line),
            "unknown joint \"b_r_ring7\" (not in skeleton.txt)",
        );
    }
}

#[test]
fn duplicate_joint() {
    let tmp = valid_dir("dup");
    let dir = tmp.path();
    // ring3 (id 14) is listed before ring2 (id 15).
    let first = line_starting_with(dir, SKELETON_FILE, "b_r_ring3 ");
    let line = edit(dir, SKELETON_FILE, "b_r_ring2 ", |l| {
        replace_field(l, 0, "b_r_ring3")
    });
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        &format!("duplicate joint b_r_ring3 (first defined at line {first})"),
    );

    let tmp = valid_dir("dup-id");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_ring2 ", |l| {
        replace_field(l, 1, "14")
    });
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        "duplicate joint id 14",
    );

    // A pose file listing a joint twice (and so missing another).
    let tmp = valid_dir("dup-pose");
    let dir = tmp.path();
    let ring2 = common::read_text(dir, LOCAL_POSE_FILE)
        .lines()
        .find(|l| l.starts_with("b_r_ring2 "))
        .unwrap()
        .to_string();
    let first = line_starting_with(dir, LOCAL_POSE_FILE, "b_r_ring2 ");
    let line = edit(dir, LOCAL_POSE_FILE, "b_r_ring1 ", |_| ring2.clone());
    assert_error(
        &read_err(dir),
        LOCAL_POSE_FILE,
        Some(line),
        &format!("duplicate joint b_r_ring2 (first at line {first})"),
    );

    // A pose file missing a joint.
    let tmp = valid_dir("missing-pose");
    let dir = tmp.path();
    let text = common::read_text(dir, GLOBAL_POSE_FILE);
    let without: String = text
        .lines()
        .filter(|l| !l.starts_with("b_r_pinky1 "))
        .map(|l| format!("{l}\n"))
        .collect();
    write_text(dir, GLOBAL_POSE_FILE, &without);
    assert_error(
        &read_err(dir),
        GLOBAL_POSE_FILE,
        None,
        "no matrix for joints b_r_pinky1",
    );

    // A vertex with two weight rows, and one with none.
    let tmp = valid_dir("dup-row");
    let dir = tmp.path();
    let line = edit(dir, SKINNING_WEIGHT_FILE, "3 ", |l| {
        replace_field(l, 0, "1")
    });
    assert_error(
        &read_err(dir),
        SKINNING_WEIGHT_FILE,
        Some(line),
        "second weight row for vertex 1 (first at line 3)",
    );
}

#[test]
fn cyclic_parents() {
    let tmp = valid_dir("cycle");
    let dir = tmp.path();
    // thumb0 -> thumb_null closes thumb_null -> thumb3 -> ... -> thumb0.
    edit(dir, SKELETON_FILE, "b_r_thumb0 ", |l| {
        replace_field(l, 2, "0")
    });
    let line = line_starting_with(dir, SKELETON_FILE, "b_r_thumb_null ");
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        "the parents form a cycle: b_r_thumb_null -> b_r_thumb3 -> b_r_thumb2 -> b_r_thumb1 -> b_r_thumb0 -> b_r_thumb_null",
    );

    // A second root.
    let tmp = valid_dir("two-roots");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_pinky1 ", |l| {
        replace_field(l, 2, "-1")
    });
    assert_error(&read_err(dir), SKELETON_FILE, Some(line), "2 root joints");

    // No root at all (the wrist made its own child's child: a cycle too,
    // but the missing root is reported first).
    let tmp = valid_dir("no-root");
    let dir = tmp.path();
    edit(dir, SKELETON_FILE, "b_r_wrist ", |l| {
        replace_field(l, 2, "20")
    });
    assert_error(&read_err(dir), SKELETON_FILE, None, "no root joint");

    // Acyclic but not the reference hierarchy.
    let tmp = valid_dir("hierarchy");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_ring1 ", |l| {
        replace_field(l, 2, "12")
    });
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        "parent of b_r_ring1 is b_r_middle1, the reference skeleton has b_r_wrist",
    );

    // A parent id that does not exist.
    let tmp = valid_dir("parent-range");
    let dir = tmp.path();
    let line = edit(dir, SKELETON_FILE, "b_r_ring1 ", |l| {
        replace_field(l, 2, "40")
    });
    assert_error(
        &read_err(dir),
        SKELETON_FILE,
        Some(line),
        "parent id 40 of b_r_ring1 does not exist",
    );
}

#[test]
fn weights_not_summing_to_one() {
    let tmp = valid_dir("sum");
    let dir = tmp.path();
    // Vertex 0: `0 b_r_thumb3 1`.
    let line = edit(dir, SKINNING_WEIGHT_FILE, "0 ", |l| {
        replace_field(l, 2, "0.9")
    });
    assert_error(
        &read_err(dir),
        SKINNING_WEIGHT_FILE,
        Some(line),
        "weights of vertex 0 sum to 0.9, expected 1 ± 0.001",
    );

    // Within the tolerance: accepted as is, not renormalised.
    let tmp = valid_dir("sum-ok");
    let dir = tmp.path();
    edit(dir, SKINNING_WEIGHT_FILE, "0 ", |l| {
        replace_field(l, 2, "0.9995")
    });
    let m = read_hand_model_dir(dir).unwrap();
    assert_eq!(m.skinning_weights[0], vec![(1, 0.9995)]);
}

#[test]
fn negative_weight() {
    let tmp = valid_dir("negative");
    let dir = tmp.path();
    // Vertex 1: `1 b_r_wrist 0.25 b_r_thumb1 0.75` -> -0.25 and 1.25 (sum 1).
    let line = edit(dir, SKINNING_WEIGHT_FILE, "1 ", |l| {
        replace_field(&replace_field(l, 2, "-0.25"), 4, "1.25")
    });
    assert_error(
        &read_err(dir),
        SKINNING_WEIGHT_FILE,
        Some(line),
        "weight for b_r_wrist is negative (-0.25)",
    );
}

#[test]
fn face_index_out_of_range() {
    let tmp = valid_dir("face");
    let dir = tmp.path();
    let line = edit(dir, OBJ_FILE, "f ", |l| replace_field(l, 3, "11/2"));
    assert_error(
        &read_err(dir),
        OBJ_FILE,
        Some(line),
        "face 0 refers to vertex 11 (1-based), but the mesh has 10 vertices",
    );

    let tmp = valid_dir("face-uv");
    let dir = tmp.path();
    let line = edit(dir, OBJ_FILE, "f ", |l| replace_field(l, 1, "1/12"));
    assert_error(
        &read_err(dir),
        OBJ_FILE,
        Some(line),
        "face 0 refers to texture coordinate 12",
    );

    let tmp = valid_dir("face-degenerate");
    let dir = tmp.path();
    let line = edit(dir, OBJ_FILE, "f ", |l| replace_field(l, 2, "1/1"));
    assert_error(&read_err(dir), OBJ_FILE, Some(line), "face 0 is degenerate");

    // A weight row for a vertex the mesh does not have.
    let tmp = valid_dir("weight-vertex");
    let dir = tmp.path();
    let line = edit(dir, SKINNING_WEIGHT_FILE, "9 ", |l| {
        replace_field(l, 0, "10")
    });
    assert_error(
        &read_err(dir),
        SKINNING_WEIGHT_FILE,
        Some(line),
        "vertex id 10 is out of range: hand.obj has 10 vertices",
    );

    // Polygons are not triangulated silently.
    let tmp = valid_dir("quad");
    let dir = tmp.path();
    let line = edit(dir, OBJ_FILE, "f ", |l| format!("{l} 4/4"));
    assert_error(
        &read_err(dir),
        OBJ_FILE,
        Some(line),
        "face has 4 corners; only triangles",
    );
}

#[test]
fn non_rigid_matrix() {
    // Rotation scaled by 1.1.
    let tmp = valid_dir("scale");
    let dir = tmp.path();
    let line = edit(dir, LOCAL_POSE_FILE, "b_r_middle1 ", |l| {
        let mut fields: Vec<String> = l.split_whitespace().map(str::to_string).collect();
        for k in [1, 2, 3, 5, 6, 7, 9, 10, 11] {
            let x: f64 = fields[k].parse().unwrap();
            fields[k] = format!("{}", x * 1.1);
        }
        fields.join(" ")
    });
    assert_error(
        &read_err(dir),
        LOCAL_POSE_FILE,
        Some(line),
        "matrix of b_r_middle1 is not rigid: its rotation is not orthonormal",
    );

    // A projective last row.
    let tmp = valid_dir("last-row");
    let dir = tmp.path();
    let line = edit(dir, GLOBAL_POSE_INV_FILE, "b_r_wrist ", |l| {
        replace_field(l, 13, "0.001")
    });
    assert_error(
        &read_err(dir),
        GLOBAL_POSE_INV_FILE,
        Some(line),
        "matrix of b_r_wrist is not rigid: last row is 0.001 0 0 1",
    );
}

#[test]
fn inconsistent_global_pose() {
    let tmp = valid_dir("chain");
    let dir = tmp.path();
    // Translation z of b_r_index2's global pose moved by 0.5 mm.
    let line = edit(dir, GLOBAL_POSE_FILE, "b_r_index2 ", |l| {
        let z: f64 = l.split_whitespace().nth(12).unwrap().parse().unwrap();
        replace_field(l, 12, &format!("{}", z + 0.5))
    });
    let local_line = line_starting_with(dir, LOCAL_POSE_FILE, "b_r_index2 ");
    let e = read_err(dir);
    assert_error(
        &e,
        GLOBAL_POSE_FILE,
        Some(line),
        &format!(
            "global pose of b_r_index2 is inconsistent with global_pose[b_r_index1] · local_pose[b_r_index2] (local_pose.txt:{local_line})"
        ),
    );
    assert!(e.to_string().contains("mm (tolerance 0.01 mm)"), "{e}");

    // Consistent global pose, wrong inverse.
    let tmp = valid_dir("inverse");
    let dir = tmp.path();
    let line = edit(dir, GLOBAL_POSE_INV_FILE, "b_r_thumb2 ", |l| {
        let x: f64 = l.split_whitespace().nth(4).unwrap().parse().unwrap();
        replace_field(l, 4, &format!("{}", x - 0.01))
    });
    assert_error(
        &read_err(dir),
        GLOBAL_POSE_INV_FILE,
        Some(line),
        "global_pose_inv of b_r_thumb2 is not the inverse of its global_pose",
    );
}

#[test]
fn garbage_bytes_never_panic() {
    let mut rng = SplitMix64::new(0x2545_F491_4F6C_DD1D);
    let tmp = valid_dir("garbage");
    let dir = tmp.path();
    let originals: Vec<Vec<u8>> = ALL_FILES
        .iter()
        .map(|f| std::fs::read(dir.join(f)).unwrap())
        .collect();
    const TEXTY: &[u8] = b"0123456789 ...--//eE\n\n\t#vftnab_r_wristNaNinf";
    for (k, file) in ALL_FILES.iter().enumerate() {
        for round in 0..30 {
            let len = rng.index(400);
            let garbage: Vec<u8> = (0..len)
                .map(|_| {
                    if round % 2 == 0 {
                        rng.next_u64() as u8
                    } else {
                        TEXTY[rng.index(TEXTY.len())]
                    }
                })
                .collect();
            std::fs::write(dir.join(file), &garbage).unwrap();
            let e = read_hand_model_dir(dir).expect_err("garbage accepted");
            assert!(e.path().ends_with(file), "{file}: garbage blamed on {e}");
        }
        // Single-byte mutations of the valid file: Ok or Err, never a panic.
        for _ in 0..60 {
            let mut bytes = originals[k].clone();
            let i = rng.index(bytes.len());
            bytes[i] = match rng.index(3) {
                0 => rng.next_u64() as u8,
                1 => TEXTY[rng.index(TEXTY.len())],
                _ => b'\n',
            };
            std::fs::write(dir.join(file), &bytes).unwrap();
            let _ = read_hand_model_dir(dir);
        }
        std::fs::write(dir.join(file), &originals[k]).unwrap();
    }
    read_hand_model_dir(dir).unwrap();
}
