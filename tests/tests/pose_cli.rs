//! `dhm pose` end to end on the bundled template: agreement with the f64
//! reference pipeline, OBJ output, and clear errors for bad input files.

use burn::tensor::{DType, Device};
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_skin::euler_from_theta_f64;
use dhm_skin::reference::{RootF64, pose_hand_f64};
use dhm_train::pose_cmd::{PoseResponse, run_pose};

fn theta() -> Vec<f64> {
    (0..28)
        .map(|k| 0.05 * ((k * 7 % 11) as f64 - 5.0))
        .collect()
}

#[test]
fn pose_matches_the_f64_reference_to_a_micrometre() {
    let model = HandModel::load(&bundled_hand_model_dir()).expect("bundled model loads");
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let rest = model.rig_data().rest_joint_positions();
    // Targets: the rest joints shifted and turned, so the Kabsch root is non-trivial.
    let (s, c) = (0.3f64.sin(), 0.3f64.cos());
    let targets: Vec<[f64; 3]> = rest
        .iter()
        .map(|p| {
            [
                c * p[0] - s * p[1] + 40.0,
                s * p[0] + c * p[1] - 12.0,
                p[2] + 300.0,
            ]
        })
        .collect();
    let ds: Vec<[f64; 3]> = (0..22)
        .map(|j| [0.1 * j as f64, -0.05 * j as f64, 0.2])
        .collect();
    let input = serde_json::json!({ "theta": theta(), "skeleton_corrective": ds, "target_joints": targets });
    std::fs::write(dir.join("in.json"), input.to_string()).unwrap();
    run_pose(
        &bundled_hand_model_dir(),
        &dir.join("in.json"),
        &dir.join("out.json"),
        Some(&dir.join("posed.obj")),
        &Device::flex(),
        DType::F64,
    )
    .expect("dhm pose runs");
    let out: PoseResponse =
        serde_json::from_slice(&std::fs::read(dir.join("out.json")).unwrap()).unwrap();
    let reference = pose_hand_f64(
        model.rig_data(),
        &euler_from_theta_f64(&theta()),
        &ds,
        None,
        &RootF64::Aligned(targets),
    );
    assert_eq!(out.vertices.len(), model.num_vertices());
    let max_err = out
        .vertices
        .iter()
        .zip(&reference.vertices)
        .chain(out.joints.iter().zip(&reference.joints))
        .flat_map(|(a, b)| (0..3).map(move |i| (a[i] - b[i]).abs()))
        .fold(0.0f64, f64::max);
    assert!(
        max_err < 1e-3,
        "max deviation from the f64 reference {max_err} mm (limit 1e-3 mm)"
    );
    let obj = std::fs::read_to_string(dir.join("posed.obj")).unwrap();
    assert_eq!(
        obj.lines().filter(|l| l.starts_with("v ")).count(),
        model.num_vertices()
    );
    assert_eq!(
        obj.lines().filter(|l| l.starts_with("f ")).count(),
        model.faces().len()
    );
}

const ZEROS: &str = "[0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0]";

/// `[22][3]` rows all equal to `v`.
fn rows(v: f64) -> String {
    serde_json::json!(vec![[v; 3]; 22]).to_string()
}

/// `[22][3]` joints spread in 3-D.
fn spread() -> String {
    serde_json::json!(
        (0..22)
            .map(|j| [
                (j % 5) as f64 * 10.0,
                (j / 5) as f64 * 12.0,
                (j % 3) as f64 * 7.0
            ])
            .collect::<Vec<_>>()
    )
    .to_string()
}

/// `joint_valid` with only `joints` valid.
fn valid(joints: &[usize]) -> String {
    serde_json::json!(
        (0..22)
            .map(|j| if joints.contains(&j) { 1.0 } else { 0.0 })
            .collect::<Vec<_>>()
    )
    .to_string()
}

#[test]
fn bad_input_files_give_errors_naming_file_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let cases: Vec<(String, &str)> = [
        ("{\"theta\": [1, 2", "in.json:1:"),
        ("{\"theta\": [0.0, 1.0]}", "field `theta` has 2 values"),
        ("{\"euler\": [[0,0,0]]}", "field `euler` has 1 rows"),
        ("{}", "exactly one of the fields `theta` or `euler`"),
        (
            "{\"theta\": [0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0], \"joint_valid\": [1]}",
            "`joint_valid` needs `target_joints`",
        ),
        (
            "{\"theta\": [0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0], \"vertex_offset\": [[0,0,0]]}",
            "field `vertex_offset` has 1 rows",
        ),
        ("{\"thetta\": []}", "unknown field `thetta`"),
        // A finite skeleton corrective that overflows when posed.
        (
            &format!(
                "{{\"theta\": {ZEROS}, \"skeleton_corrective\": {}}}",
                rows(1e308)
            ),
            "field `skeleton_corrective` row 0 is beyond",
        ),
        // Targets with every joint invalid, two valid, or all on a line.
        (
            &format!(
                "{{\"theta\": {ZEROS}, \"target_joints\": {}, \"joint_valid\": {}}}",
                spread(),
                valid(&[])
            ),
            "0 of 5 alignment points are valid",
        ),
        (
            &format!(
                "{{\"theta\": {ZEROS}, \"target_joints\": {}, \"joint_valid\": {}}}",
                spread(),
                valid(&[8, 21])
            ),
            "2 of 5 alignment points",
        ),
        (
            &format!(
                "{{\"theta\": {ZEROS}, \"target_joints\": {}}}",
                serde_json::json!((0..22).map(|j| [j as f64, 2.0 * j as f64, 3.0 * j as f64]).collect::<Vec<_>>())
            ),
            "lie on one line",
        ),
        (
            &format!("{{\"theta\": {ZEROS}, \"target_joints\": {}}}", rows(0.0)),
            "coincide",
        ),
    ]
    .into_iter()
    .map(|(t, e): (&str, &str)| (t.to_string(), e))
    .collect();
    for (text, expected) in &cases {
        std::fs::write(dir.join("in.json"), text).unwrap();
        let err = run_pose(
            &bundled_hand_model_dir(),
            &dir.join("in.json"),
            &dir.join("out.json"),
            None,
            &Device::flex(),
            DType::F64,
        )
        .expect_err("bad input must fail");
        let msg = format!("{err:#}");
        assert!(
            msg.contains(expected) && msg.contains("in.json"),
            "for {text:?}: got {msg:?}, wanted {expected:?}"
        );
        assert!(!dir.join("out.json").exists(), "no output written on error");
    }
    let err = run_pose(
        &dir.join("no-such-model"),
        &dir.join("in.json"),
        &dir.join("out.json"),
        None,
        &Device::flex(),
        DType::F64,
    )
    .unwrap_err();
    assert!(format!("{err:#}").contains("no-such-model"), "{err:#}");
}
