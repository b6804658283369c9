//! How far the evaluated gestures lie from the poses a model was trained on:
//! for every test frame, the training frame whose annotated joints come
//! closest after a rigid (Kabsch) alignment. Its mean joint error is what a
//! perfect retrieval of the nearest training pose would score as P_err, so
//! it tells how much of a model's P_err is the capture's pose coverage
//! rather than the model. It needs only the keypoint annotations, so it is
//! defined on real captures as well as synthetic ones.

use dhm_data::keypoints::JointAnnotation;
use dhm_losses::metrics::joint_position_error_mm;
use dhm_skin::mat64::{rigid4, transform_point};
use dhm_skin::reference::kabsch_svd_f64;

/// Fewest joints annotated in both frames for an alignment (a rigid motion
/// needs three points).
pub const MIN_COMMON_JOINTS: usize = 3;

/// The nearest training frame of one test frame.
#[derive(Clone, Debug, PartialEq)]
pub struct NearestPose {
    /// Index into the training frames.
    pub index: usize,
    /// The training frame's joints rigidly aligned onto the test frame's
    /// (`[22]`, mm; joints not annotated in both are zeros).
    pub aligned: Vec<[f64; 3]>,
    /// The joints annotated in both frames (those compared and aligned).
    pub common: Vec<bool>,
    /// Mean distance over the common joints, mm.
    pub mean_error_mm: f64,
}

/// The training frame whose joints, rigidly aligned on the joints both
/// frames annotate, are closest to `test` in mean joint distance; `None` if
/// no training frame shares [`MIN_COMMON_JOINTS`] annotated joints with it.
/// Ties go to the first frame.
pub fn nearest_training_pose(
    train: &[JointAnnotation],
    test: &JointAnnotation,
) -> Option<NearestPose> {
    let mut best: Option<NearestPose> = None;
    for (index, frame) in train.iter().enumerate() {
        let common: Vec<bool> = frame
            .valid
            .iter()
            .zip(&test.valid)
            .map(|(&a, &b)| a && b)
            .collect();
        let joints: Vec<usize> = (0..common.len()).filter(|&j| common[j]).collect();
        if joints.len() < MIN_COMMON_JOINTS {
            continue;
        }
        let a: Vec<[f64; 3]> = joints.iter().map(|&j| frame.joints[j]).collect();
        let b: Vec<[f64; 3]> = joints.iter().map(|&j| test.joints[j]).collect();
        let (r, t) = kabsch_svd_f64(&a, &b);
        let motion = rigid4(&r, t);
        let mut aligned = vec![[0.0; 3]; common.len()];
        for &j in &joints {
            aligned[j] = transform_point(&motion, frame.joints[j]);
        }
        let mean_error_mm = joint_position_error_mm(&aligned, &test.joints, &common)
            .expect("at least MIN_COMMON_JOINTS joints are compared");
        if best
            .as_ref()
            .is_none_or(|b| mean_error_mm < b.mean_error_mm)
        {
            best = Some(NearestPose {
                index,
                aligned,
                common,
                mean_error_mm,
            });
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use dhm_data::keypoints::{JOINT_COUNT, THUMB0};

    fn frame(f: impl Fn(usize) -> [f64; 3]) -> JointAnnotation {
        let mut a = JointAnnotation {
            joints: [[0.0; 3]; JOINT_COUNT],
            valid: [true; JOINT_COUNT],
        };
        for j in 0..JOINT_COUNT {
            a.joints[j] = f(j);
        }
        a.valid[THUMB0] = false;
        a.joints[THUMB0] = [0.0; 3];
        a
    }

    fn spread(j: usize) -> [f64; 3] {
        let k = j as f64;
        [
            10.0 * k.sin() + k,
            7.0 * (0.7 * k).cos(),
            3.0 * k - 0.2 * k * k,
        ]
    }

    #[test]
    fn a_rigidly_moved_copy_is_found_at_zero_error() {
        let test = frame(spread);
        // 90 degrees about z, then a shift: the same pose elsewhere.
        let moved = frame(|j| {
            let p = spread(j);
            [-p[1] + 40.0, p[0] - 5.0, p[2] + 300.0]
        });
        let bent = frame(|j| {
            let p = spread(j);
            [p[0] + if j % 4 == 0 { 12.0 } else { 0.0 }, p[1], p[2]]
        });
        let n = nearest_training_pose(&[bent, moved], &test).unwrap();
        assert_eq!(n.index, 1);
        assert!(n.mean_error_mm < 1e-9, "{}", n.mean_error_mm);
        assert!(!n.common[THUMB0]);
        for j in (0..JOINT_COUNT).filter(|&j| j != THUMB0) {
            for i in 0..3 {
                assert!((n.aligned[j][i] - test.joints[j][i]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn the_error_is_the_mean_over_the_joints_both_frames_annotate() {
        let test = frame(spread);
        // One joint displaced by 21 mm along z; everything else identical.
        // The least-squares alignment spreads the residual: the squared
        // error is at most the unaligned 21^2, the mean is positive, and
        // it is the mean of the reported aligned joints' distances.
        let mut off = frame(spread);
        off.joints[7][2] += 21.0;
        let n = nearest_training_pose(std::slice::from_ref(&off), &test).unwrap();
        let d: Vec<f64> = (0..JOINT_COUNT)
            .filter(|&j| n.common[j])
            .map(|j| {
                let (p, q) = (n.aligned[j], test.joints[j]);
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
            })
            .collect();
        assert_eq!(d.len(), JOINT_COUNT - 1);
        let sse: f64 = d.iter().map(|x| x * x).sum();
        assert!(sse <= 21.0 * 21.0 + 1e-9 && sse > 1.0, "{sse}");
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        assert!((mean - n.mean_error_mm).abs() < 1e-12 && mean > 0.0);
        let mut sparse = frame(spread);
        sparse.valid = [false; JOINT_COUNT];
        sparse.valid[1] = true;
        sparse.valid[2] = true;
        assert_eq!(nearest_training_pose(&[sparse], &test), None);
    }
}
