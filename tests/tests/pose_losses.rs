//! `dhm pose` loss values on the bundled template against a direct f64
//! evaluation of the reference definitions (brute-force loops written from
//! the conventions, sharing no code with dhm-losses).

use std::collections::BTreeSet;

use burn::tensor::{DType, Device};
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_skin::mat64::translation;
use dhm_skin::reference::{PosedF64, RootF64, pose_hand_f64};
use dhm_train::pose_cmd::{PoseResponse, run_pose};

const STEPS: [f64; 10] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + t * (b[0] - a[0]),
        a[1] + t * (b[1] - a[1]),
        a[2] + t * (b[2] - a[2]),
    ]
}

struct Reference {
    rigid: f64,
    non_rigid: f64,
    laplacian: f64,
    pose: f64,
}

fn reference_losses(
    model: &HandModel,
    posed: &PosedF64,
    rest_mesh: &[[f64; 3]],
    targets: &[[f64; 3]],
) -> Reference {
    let parents = model.parents();
    let bones: Vec<(usize, usize)> = (0..22).filter_map(|c| parents[c].map(|p| (p, c))).collect();
    let rest_j: Vec<[f64; 3]> = posed.rest.iter().map(translation).collect();
    let radius = |c: [f64; 3]| {
        rest_mesh
            .iter()
            .map(|v| dist(c, *v))
            .fold(f64::INFINITY, f64::min)
    };
    let spheres = |(s, e): (usize, usize)| -> Vec<([f64; 3], f64)> {
        STEPS
            .iter()
            .map(|&t| {
                (
                    lerp(posed.joints[s], posed.joints[e], t),
                    radius(lerp(rest_j[s], rest_j[e], t)),
                )
            })
            .collect()
    };
    // Rigid: every ordered pair of bones sharing no joint.
    let (mut sum, mut pairs) = (0.0, 0usize);
    for (i, &b1) in bones.iter().enumerate() {
        for (k, &b2) in bones.iter().enumerate() {
            if i == k || b1.0 == b2.0 || b1.0 == b2.1 || b1.1 == b2.0 {
                continue;
            }
            let (s1, s2) = (spheres(b1), spheres(b2));
            let mut m = 0.0;
            for (c1, r1) in &s1 {
                for (c2, r2) in &s2 {
                    m += (r1 + r2 - dist(*c1, *c2)).max(0.0);
                }
            }
            sum += m / 100.0;
            pairs += 1;
        }
    }
    let rigid = sum / pairs as f64;
    // Non-rigid: distal bones of the four fingers against the thumb1 and wrist skins.
    let seg = model.segmentation();
    let mut non_rigid = 0.0;
    for skin_joint in [3usize, 21] {
        let skin: Vec<[f64; 3]> = (0..seg.len())
            .filter(|&v| seg[v] == skin_joint)
            .map(|v| posed.vertices[v])
            .collect();
        for bone in [(6usize, 5usize), (10, 9), (14, 13), (18, 17)] {
            let s = spheres(bone);
            let d: Vec<f64> = s
                .iter()
                .map(|(c, _)| {
                    skin.iter()
                        .map(|v| dist(*c, *v))
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            if let Some(k0) = (0..10).find(|&k| d[k] < s[k].1) {
                let mean = (k0..10).map(|k| d[k] - s[k].1).sum::<f64>() / (10 - k0) as f64;
                non_rigid += mean.abs();
            }
        }
    }
    non_rigid /= 8.0;
    // Laplacian: uniform, from face edges, squared norm, mean over vertices.
    let nv = posed.vertices.len();
    let mut nbrs = vec![BTreeSet::new(); nv];
    for f in model.faces() {
        for (a, b) in [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])] {
            nbrs[a as usize].insert(b as usize);
            nbrs[b as usize].insert(a as usize);
        }
    }
    let laplacian = (0..nv)
        .map(|i| {
            let n = nbrs[i].len() as f64;
            (0..3)
                .map(|c| {
                    (posed.vertices[i][c]
                        - nbrs[i].iter().map(|&j| posed.vertices[j][c]).sum::<f64>() / n)
                        .powi(2)
                })
                .sum::<f64>()
        })
        .sum::<f64>()
        / nv as f64;
    let pose = posed
        .joints
        .iter()
        .zip(targets)
        .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs()))
        .sum::<f64>()
        / 66.0;
    Reference {
        rigid,
        non_rigid,
        laplacian,
        pose,
    }
}

fn euler_fist(bend: f64) -> Vec<[f64; 3]> {
    let mut e = vec![[0.0; 3]; 22];
    for (mcp, pip, dip) in [(8, 7, 6), (12, 11, 10), (16, 15, 14), (20, 19, 18)] {
        e[mcp][2] = 1.5 * bend;
        e[pip][2] = 1.7 * bend;
        e[dip][2] = 1.0 * bend;
    }
    e
}

#[test]
fn losses_match_the_f64_reference_definitions() {
    let model = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let rest = model.rig_data().rest_joint_positions();
    let targets: Vec<[f64; 3]> = rest
        .iter()
        .enumerate()
        .map(|(j, p)| [p[0] + 1.5, p[1] - 0.5 * (j % 3) as f64, p[2] + 300.0])
        .collect();
    let ds = vec![[0.0; 3]; 22];
    for (name, bend) in [("open", 0.0), ("fist", 1.0)] {
        let euler = euler_fist(bend);
        let input = serde_json::json!({ "euler": euler, "target_joints": targets });
        std::fs::write(dir.join("in.json"), input.to_string()).unwrap();
        run_pose(
            &bundled_hand_model_dir(),
            &dir.join("in.json"),
            &dir.join("out.json"),
            None,
            &Device::flex(),
            DType::F64,
        )
        .unwrap();
        let out: PoseResponse =
            serde_json::from_slice(&std::fs::read(dir.join("out.json")).unwrap()).unwrap();
        let root = RootF64::Aligned(targets.clone());
        let posed = pose_hand_f64(model.rig_data(), &euler, &ds, None, &root);
        let rest_mesh = pose_hand_f64(
            model.rig_data(),
            &vec![[0.0; 3]; 22],
            &ds,
            None,
            &RootF64::Rest,
        )
        .vertices;
        let r = reference_losses(&model, &posed, &rest_mesh, &targets);
        let get = |k: &str| {
            out.losses
                .get(k)
                .and_then(|v| v.as_f64())
                .unwrap_or_else(|| panic!("{name}: losses.{k} missing"))
        };
        let close = |got: f64, want: f64, what: &str| {
            assert!(
                (got - want).abs() <= 1e-4 * want.abs() + 1e-9,
                "{name}: {what} = {got}, reference {want}"
            );
        };
        close(get("penetration_rigid"), r.rigid, "penetration_rigid");
        close(
            get("penetration_nonrigid"),
            r.non_rigid,
            "penetration_nonrigid",
        );
        close(
            get("penetration"),
            r.rigid + 5.0 * r.non_rigid,
            "penetration",
        );
        close(get("laplacian"), r.laplacian, "laplacian");
        close(get("pose"), r.pose, "pose");
        if bend == 0.0 {
            assert_eq!(r.non_rigid, 0.0, "an open hand does not penetrate the palm");
        } else {
            assert!(r.non_rigid > 0.0, "a fist penetrates the palm");
        }
    }
}
