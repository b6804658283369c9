//! 3-D keypoint annotations `keypoints%04d.pts`.
//!
//! Each line is `idx x y z score num_views`: `idx` 0-20 the right hand,
//! 21-41 the left hand, world space, mm. Per hand the file order is
//! tip-to-root per finger (`thumb_null, thumb3, thumb2, thumb1, index_null,
//! ..., pinky1, wrist`, 21 joints; `thumb0` is not annotated).
//!
//! **Missing joints.** The reference loader marks a joint valid exactly when
//! its line is present in the file (a joint the multi-view triangulation did
//! not find has no line). That is [`JointValidityRule::RowPresent`], our
//! default. [`JointValidityRule::RowPresentAndObserved`] additionally treats
//! a present row as missing when `score <= 0`, `num_views == 0` or all three
//! coordinates are exactly zero. Non-finite values are never "missing": they
//! are a [`DataError`] naming the line and the field.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, parse_f64, read_text, write_bytes};

/// Number of joints of our skeleton.
pub const JOINT_COUNT: usize = 22;
/// Number of annotated joints per hand in the `.pts` files.
pub const FILE_JOINTS_PER_HAND: usize = 21;
/// Index of `thumb0` in our skeleton: never annotated, always invalid.
pub const THUMB0: usize = 4;

/// Our joint index of each right-hand file row `0..21`.
///
/// File: thumb_null, thumb3, thumb2, thumb1, index_null..index1 (4-7),
/// middle (8-11), ring (12-15), pinky (16-19), wrist (20). Ours inserts
/// `thumb0` at 4 and puts the wrist at 21.
pub const OURS_FROM_FILE: [usize; FILE_JOINTS_PER_HAND] = [
    0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21,
];

/// Joint positions in our 22-joint order with validity flags.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointAnnotation {
    /// World positions, mm; invalid joints hold zeros.
    pub joints: [[f64; 3]; JOINT_COUNT],
    /// Whether each joint is annotated; `valid[THUMB0]` is always false.
    pub valid: [bool; JOINT_COUNT],
}

impl JointAnnotation {
    /// Number of valid joints.
    pub fn valid_count(&self) -> usize {
        self.valid.iter().filter(|&&v| v).count()
    }
}

/// When a joint line counts as an annotation (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum JointValidityRule {
    /// Valid iff the line is present (the reference loader).
    #[default]
    RowPresent,
    /// Valid iff present, `score > 0`, `num_views > 0` and not `(0, 0, 0)`.
    RowPresentAndObserved,
}

/// Which hand of the file to read.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Hand {
    /// Rows 0-20 (the DeepHandMesh data is right hands).
    #[default]
    Right,
    /// Rows 21-41.
    Left,
}

/// Reads a `.pts` file.
pub fn read_keypoints(
    path: &Path,
    hand: Hand,
    rule: JointValidityRule,
) -> Result<JointAnnotation, DataError> {
    let text = read_text(path)?;
    parse_keypoints(path, &text, hand, rule)
}

/// Parses the text of a `.pts` file; `path` is only used in errors.
pub fn parse_keypoints(
    path: &Path,
    text: &str,
    hand: Hand,
    rule: JointValidityRule,
) -> Result<JointAnnotation, DataError> {
    let mut out = JointAnnotation {
        joints: [[0.0; 3]; JOINT_COUNT],
        valid: [false; JOINT_COUNT],
    };
    let mut seen = [false; 2 * FILE_JOINTS_PER_HAND];
    let first = match hand {
        Hand::Right => 0,
        Hand::Left => FILE_JOINTS_PER_HAND,
    };
    for (n, line) in text.lines().enumerate() {
        let line_no = n + 1;
        if line.trim().is_empty() {
            continue;
        }
        let mut tokens = line.split_whitespace();
        let idx_token = tokens.next().unwrap_or("");
        // Some writers print the index as a float ("3.0"), as the reference parses floats.
        let idx = parse_f64(path, line_no, "idx", Some(idx_token))?;
        if idx.fract() != 0.0 || !(0.0..(2 * FILE_JOINTS_PER_HAND) as f64).contains(&idx) {
            return Err(DataError::parse(
                path,
                line_no,
                "idx",
                format!("`{idx_token}` is not an integer in 0..42"),
            ));
        }
        let idx = idx as usize;
        if seen[idx] {
            return Err(DataError::parse(
                path,
                line_no,
                "idx",
                format!("joint {idx} appears twice"),
            ));
        }
        seen[idx] = true;
        let x = parse_f64(path, line_no, "x", tokens.next())?;
        let y = parse_f64(path, line_no, "y", tokens.next())?;
        let z = parse_f64(path, line_no, "z", tokens.next())?;
        let score = parse_f64(path, line_no, "score", tokens.next())?;
        let num_views = parse_f64(path, line_no, "num_views", tokens.next())?;
        if tokens.next().is_some() {
            return Err(DataError::parse(
                path,
                line_no,
                "line",
                "more than 6 values",
            ));
        }
        if num_views < 0.0 || num_views.fract() != 0.0 {
            return Err(DataError::parse(
                path,
                line_no,
                "num_views",
                "not a non-negative integer",
            ));
        }
        if !(first..first + FILE_JOINTS_PER_HAND).contains(&idx) {
            continue;
        }
        let valid = match rule {
            JointValidityRule::RowPresent => true,
            JointValidityRule::RowPresentAndObserved => {
                score > 0.0 && num_views > 0.0 && !(x == 0.0 && y == 0.0 && z == 0.0)
            }
        };
        if valid {
            let ours = OURS_FROM_FILE[idx - first];
            out.joints[ours] = [x, y, z];
            out.valid[ours] = true;
        }
    }
    Ok(out)
}

/// Formats a right-hand annotation as `.pts` lines: one line per valid
/// joint (thumb0 has no file row and is not written), `score = 1`,
/// `num_views = 1`, floats in shortest round-trip form.
pub fn format_keypoints(annotation: &JointAnnotation) -> String {
    let mut out = String::new();
    for (file_idx, &ours) in OURS_FROM_FILE.iter().enumerate() {
        if !annotation.valid[ours] {
            continue;
        }
        let [x, y, z] = annotation.joints[ours];
        let _ = writeln!(out, "{file_idx} {x} {y} {z} 1 1");
    }
    out
}

/// Writes a right-hand annotation to a `.pts` file (see [`format_keypoints`]).
pub fn write_keypoints(path: &Path, annotation: &JointAnnotation) -> Result<(), DataError> {
    write_bytes(path, format_keypoints(annotation).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("keypoints0007.pts")
    }

    /// 42 rows; file row i has x = i, y = 10 i, z = 100 + i.
    fn full_file() -> String {
        (0..42)
            .map(|i| {
                format!(
                    "{i} {} {} {} 0.9 5\n",
                    i as f64,
                    10.0 * i as f64,
                    100.0 + i as f64
                )
            })
            .collect()
    }

    #[test]
    fn reorders_right_hand_into_our_skeleton() {
        let a = parse_keypoints(
            p(),
            &full_file(),
            Hand::Right,
            JointValidityRule::RowPresent,
        )
        .unwrap();
        assert_eq!(a.valid_count(), 21);
        assert!(!a.valid[THUMB0]);
        assert_eq!(a.joints[THUMB0], [0.0; 3]);
        // thumb_null..thumb1 keep their index
        assert_eq!(a.joints[3], [3.0, 30.0, 103.0]);
        // file 4 = index_null -> ours 5
        assert_eq!(a.joints[5], [4.0, 40.0, 104.0]);
        // file 19 = pinky1 -> ours 20, file 20 = wrist -> ours 21
        assert_eq!(a.joints[20], [19.0, 190.0, 119.0]);
        assert_eq!(a.joints[21], [20.0, 200.0, 120.0]);
        let l =
            parse_keypoints(p(), &full_file(), Hand::Left, JointValidityRule::RowPresent).unwrap();
        assert_eq!(l.joints[21], [41.0, 410.0, 141.0]);
    }

    #[test]
    fn validity_rules() {
        let text = "0 1 2 3 0.5 2\n4 0 0 0 0.5 2\n8 5 5 5 0 2\n12 6 6 6 0.5 0\n20 7 7 7 1 3\n";
        let a = parse_keypoints(p(), text, Hand::Right, JointValidityRule::RowPresent).unwrap();
        assert_eq!(a.valid_count(), 5);
        assert!(a.valid[0] && a.valid[5] && a.valid[9] && a.valid[13] && a.valid[21]);
        let b = parse_keypoints(
            p(),
            text,
            Hand::Right,
            JointValidityRule::RowPresentAndObserved,
        )
        .unwrap();
        assert_eq!(b.valid_count(), 2);
        assert!(b.valid[0] && b.valid[21] && !b.valid[5] && !b.valid[9] && !b.valid[13]);
    }

    #[test]
    fn writer_round_trips() {
        let mut a = parse_keypoints(
            p(),
            &full_file(),
            Hand::Right,
            JointValidityRule::RowPresent,
        )
        .unwrap();
        a.joints[7] = [0.1 + 0.2, -1e-7, 12345.678901234];
        a.valid[10] = false;
        a.joints[10] = [0.0; 3];
        let back = parse_keypoints(
            p(),
            &format_keypoints(&a),
            Hand::Right,
            JointValidityRule::RowPresentAndObserved,
        )
        .unwrap();
        assert_eq!(back, a);
    }

    #[test]
    fn errors_name_line_and_field() {
        let mut text = full_file();
        text = text.replacen("3 3 30 103 0.9 5", "3 3 NaN 103 0.9 5", 1);
        let e = parse_keypoints(p(), &text, Hand::Right, JointValidityRule::RowPresent)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("keypoints0007.pts:4:") && e.contains("`y`"),
            "{e}"
        );
        let e = parse_keypoints(p(), "0 1 2 3\n", Hand::Right, JointValidityRule::RowPresent)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(":1:") && e.contains("`score`") && e.contains("missing"),
            "{e}"
        );
        let e = parse_keypoints(
            p(),
            "0 1 2 3 1 1\n\n0 1 2 3 1 1\n",
            Hand::Right,
            JointValidityRule::RowPresent,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains(":3:") && e.contains("twice"), "{e}");
        let e = parse_keypoints(
            p(),
            "42 1 2 3 1 1\n",
            Hand::Right,
            JointValidityRule::RowPresent,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`idx`"), "{e}");
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = crate::test_rng::Rng::new(3);
        for _ in 0..500 {
            let text = rng.text(120, b"0123456789.-e \nN");
            let _ = parse_keypoints(p(), &text, Hand::Right, JointValidityRule::RowPresent);
        }
    }
}
