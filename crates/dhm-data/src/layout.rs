//! The reference dataset directory layout, sample enumeration, the
//! train/test split and the skip report.
//!
//! ```text
//! <root>/images/subject_N/<sequence>/cam<camera>/image<frame>.jpg
//! <root>/annotations/KRT_512
//! <root>/annotations/keypoints/subject_N/keypoints<frame:04>.pts
//! <root>/annotations/depthmaps/subject_N/<frame:06>/depthmap<camera>.pkl
//! <root>/annotations/3D_scans_decimated/subject_N/<frame:06>.ply
//! ```
//!
//! A sample is `(sequence, frame, input camera)`. Frames are numbered per
//! subject (the annotation paths do not contain the sequence). Samples whose
//! keypoint file is missing, which have too few valid joints, or (if
//! required) no depth map for the input camera are skipped and counted in a
//! [`DatasetReport`]; a keypoint file that exists but is malformed is an
//! error, not a skip. Camera folders that are not colour cameras of
//! `KRT_512` are skipped and counted too (the reference never reads them).
//!
//! The split is a `splits.json` when there is one, else the authors' own
//! sequence selection ([`SplitConfig::reference`]), so the released data
//! trains as it is.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::DataError;
use crate::keypoints::{Hand, JointAnnotation, JointValidityRule, read_keypoints};

/// Paths of one dataset root.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DatasetLayout {
    /// The directory holding `images/` and `annotations/`.
    pub root: PathBuf,
}

impl DatasetLayout {
    /// A layout rooted at `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    fn subject(subject: u32) -> String {
        format!("subject_{subject}")
    }

    /// `annotations/KRT_512`.
    pub fn krt_path(&self) -> PathBuf {
        self.root.join("annotations").join("KRT_512")
    }

    /// `images/subject_N`.
    pub fn images_dir(&self, subject: u32) -> PathBuf {
        self.root.join("images").join(Self::subject(subject))
    }

    /// `images/subject_N/<sequence>/cam<camera>/image<frame:04>.jpg` (the
    /// 4-digit spelling of the reference code; [`DatasetLayout::index_subject`]
    /// records the actual file names instead).
    pub fn image_path(&self, subject: u32, sequence: &str, camera: &str, frame: u32) -> PathBuf {
        self.images_dir(subject)
            .join(sequence)
            .join(format!("cam{camera}"))
            .join(format!("image{frame:04}.jpg"))
    }

    /// `annotations/keypoints/subject_N/keypoints<frame:04>.pts`.
    pub fn keypoints_path(&self, subject: u32, frame: u32) -> PathBuf {
        self.root
            .join("annotations/keypoints")
            .join(Self::subject(subject))
            .join(format!("keypoints{frame:04}.pts"))
    }

    /// `annotations/depthmaps/subject_N/<frame:06>/depthmap<camera>.pkl`.
    pub fn depth_path(&self, subject: u32, frame: u32, camera: &str) -> PathBuf {
        self.root
            .join("annotations/depthmaps")
            .join(Self::subject(subject))
            .join(format!("{frame:06}"))
            .join(format!("depthmap{camera}.pkl"))
    }

    /// `annotations/3D_scans_decimated/subject_N/<frame:06>.ply`.
    pub fn scan_path(&self, subject: u32, frame: u32) -> PathBuf {
        self.root
            .join("annotations/3D_scans_decimated")
            .join(Self::subject(subject))
            .join(format!("{frame:06}.ply"))
    }

    /// `splits.json` at the root.
    pub fn default_split_path(&self) -> PathBuf {
        self.root.join("splits.json")
    }

    /// The split of `subject`: the file given (which must exist), else
    /// `ROOT/splits.json` when there is one, else the authors' selection of
    /// the indexed sequences ([`SplitConfig::reference`]).
    pub fn split(
        &self,
        subject: u32,
        file: Option<&Path>,
    ) -> Result<(SplitConfig, SplitSource), DataError> {
        let default = self.default_split_path();
        match file {
            Some(path) => Ok((
                SplitConfig::read(path)?,
                SplitSource::File(path.to_path_buf()),
            )),
            None if default.exists() => {
                Ok((SplitConfig::read(&default)?, SplitSource::File(default)))
            }
            None => {
                let index = self.index_subject(subject)?;
                let names: Vec<String> = index.sequences.iter().map(|s| s.name.clone()).collect();
                Ok((
                    SplitConfig::reference(subject, &names),
                    SplitSource::Reference,
                ))
            }
        }
    }

    /// Lists the sequences, cameras and frames of a subject's images.
    /// Entries not matching `cam<name>/image<digits>.jpg` are ignored.
    /// Everything is sorted (sequence and camera by name, frames by number).
    pub fn index_subject(&self, subject: u32) -> Result<SubjectIndex, DataError> {
        let dir = self.images_dir(subject);
        let mut sequences = Vec::new();
        for seq_dir in sorted_dirs(&dir)? {
            let name = file_name(&seq_dir);
            let mut cameras = Vec::new();
            for cam_dir in sorted_dirs(&seq_dir)? {
                let Some(camera) = file_name(&cam_dir).strip_prefix("cam").map(str::to_string)
                else {
                    continue;
                };
                if camera.is_empty() {
                    continue;
                }
                let mut frames = BTreeMap::new();
                for entry in read_dir(&cam_dir)? {
                    let fname = file_name(&entry);
                    let frame = fname
                        .strip_prefix("image")
                        .and_then(|s| s.strip_suffix(".jpg"))
                        .filter(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
                        .and_then(|d| d.parse::<u32>().ok());
                    if let Some(frame) = frame
                        && entry.is_file()
                    {
                        frames.insert(frame, entry);
                    }
                }
                cameras.push(CameraFrames {
                    camera,
                    frames: frames.into_iter().collect(),
                });
            }
            sequences.push(SequenceIndex { name, cameras });
        }
        Ok(SubjectIndex { subject, sequences })
    }

    /// Builds the samples of one split part from an index, reading each
    /// frame's keypoints once, and reports what was skipped and why.
    pub fn build_samples(
        &self,
        index: &SubjectIndex,
        split: &SplitConfig,
        part: SplitPart,
        requirements: &SampleRequirements,
    ) -> Result<(Vec<Sample>, DatasetReport), DataError> {
        if let Some(both) = split
            .train_sequences
            .iter()
            .find(|s| split.test_sequences.contains(s))
        {
            return Err(DataError::invalid(
                &self.root,
                "split",
                format!("sequence `{both}` is in both the train and the test list"),
            ));
        }
        let mut report = DatasetReport {
            subject: index.subject,
            part,
            sequences_indexed: index.sequences.len(),
            ..Default::default()
        };
        let mut joints_by_frame: BTreeMap<u32, Option<JointAnnotation>> = BTreeMap::new();
        let mut samples = Vec::new();
        for seq in &index.sequences {
            if split.part_of(&seq.name) != Some(part) {
                report.sequences_outside_part += 1;
                continue;
            }
            report.sequences_used += 1;
            for cam in &seq.cameras {
                if let Some(allowed) = &requirements.cameras
                    && !allowed.contains(&cam.camera)
                {
                    report.skipped_other_camera_folders += 1;
                    report.skipped_other_camera_images += cam.frames.len();
                    continue;
                }
                for (frame, image) in &cam.frames {
                    report.candidate_samples += 1;
                    let joints = match joints_by_frame.get(frame) {
                        Some(j) => j.clone(),
                        None => {
                            let path = self.keypoints_path(index.subject, *frame);
                            let j = if path.is_file() {
                                Some(read_keypoints(
                                    &path,
                                    Hand::Right,
                                    requirements.joint_validity,
                                )?)
                            } else {
                                None
                            };
                            joints_by_frame.insert(*frame, j.clone());
                            j
                        }
                    };
                    let Some(joints) = joints else {
                        report.skipped_missing_keypoints += 1;
                        continue;
                    };
                    if joints.valid_count() < requirements.min_valid_joints {
                        report.skipped_too_few_valid_joints += 1;
                        continue;
                    }
                    if requirements.depth == DepthRequirement::InputCamera
                        && !self
                            .depth_path(index.subject, *frame, &cam.camera)
                            .is_file()
                    {
                        report.skipped_missing_depth += 1;
                        continue;
                    }
                    samples.push(Sample {
                        sequence: seq.name.clone(),
                        frame: *frame,
                        camera: cam.camera.clone(),
                        image: image.clone(),
                        joints,
                    });
                }
            }
        }
        report.kept_samples = samples.len();
        Ok((samples, report))
    }
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn read_dir(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))? {
        out.push(entry.map_err(|e| DataError::io(dir, e))?.path());
    }
    out.sort();
    Ok(out)
}

fn sorted_dirs(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    Ok(read_dir(dir)?.into_iter().filter(|p| p.is_dir()).collect())
}

/// The frames of one camera of one sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraFrames {
    /// Camera name (the directory name without `cam`).
    pub camera: String,
    /// Frame numbers and their image paths, ascending.
    pub frames: Vec<(u32, PathBuf)>,
}

/// The cameras of one sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceIndex {
    /// Sequence (directory) name.
    pub name: String,
    /// Cameras, by name.
    pub cameras: Vec<CameraFrames>,
}

/// What the images directory of a subject holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubjectIndex {
    /// Subject number `N` of `subject_N`.
    pub subject: u32,
    /// Sequences, by name.
    pub sequences: Vec<SequenceIndex>,
}

/// Train or test.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum SplitPart {
    /// Training sequences.
    #[default]
    Train,
    /// Test sequences (unseen gestures).
    Test,
}

/// Where a [`SplitConfig`] came from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SplitSource {
    /// A split file.
    File(PathBuf),
    /// The authors' selection ([`SplitConfig::reference`]): no split file.
    Reference,
}

impl std::fmt::Display for SplitSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::File(p) => write!(f, "{}", p.display()),
            Self::Reference => write!(
                f,
                "the authors' sequence selection (no splits.json: every right-hand, non-ROM sequence trains, none tests)"
            ),
        }
    }
}

/// Split by sequence name. A sequence in neither list is used by neither
/// part; one in both lists is an error.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitConfig {
    /// Sequence names of the training part.
    pub train_sequences: Vec<String>,
    /// Sequence names of the test part.
    pub test_sequences: Vec<String>,
}

impl SplitConfig {
    /// Reads a split file (JSON: `{"train_sequences": [..], "test_sequences": [..]}`,
    /// as `dhm synth` writes `splits.json`); errors name the file, line and column.
    pub fn read(path: &Path) -> Result<Self, DataError> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| DataError::Parse {
            path: path.to_path_buf(),
            line: e.line(),
            field: "splits".into(),
            message: format!("column {}: {e}", e.column()),
        })
    }

    /// The authors' sequence selection, for data without a split file:
    /// subject 1's sequences whose names start with `00` (its right-hand
    /// sequences), every other subject's whose names contain `RT`; `ROM`
    /// sequences excluded. All of them train; there is no test part (the
    /// reference has no evaluation).
    pub fn reference(subject: u32, sequences: &[String]) -> Self {
        let chosen = |name: &&String| {
            let right_hand = if subject == 1 {
                name.starts_with("00")
            } else {
                name.contains("RT")
            };
            right_hand && !name.contains("ROM")
        };
        Self {
            train_sequences: sequences.iter().filter(chosen).cloned().collect(),
            test_sequences: Vec::new(),
        }
    }

    /// Which part a sequence belongs to.
    pub fn part_of(&self, sequence: &str) -> Option<SplitPart> {
        if self.train_sequences.iter().any(|s| s == sequence) {
            Some(SplitPart::Train)
        } else if self.test_sequences.iter().any(|s| s == sequence) {
            Some(SplitPart::Test)
        } else {
            None
        }
    }
}

/// Whether a sample needs a depth map.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum DepthRequirement {
    /// Keep samples without depth maps.
    NotRequired,
    /// Skip a sample when its input camera has no depth map for its frame.
    #[default]
    InputCamera,
}

/// Which samples are kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleRequirements {
    /// Validity rule of the keypoints (default: the reference's).
    pub joint_validity: JointValidityRule,
    /// Fewest valid joints (a crop box needs 2 distinct points). Default 2.
    pub min_valid_joints: usize,
    /// Depth maps needed. Default: the input camera's.
    pub depth: DepthRequirement,
    /// The input cameras samples may come from (the colour cameras of
    /// `KRT_512`); folders of other cameras are skipped and counted.
    /// `None` (the default) keeps every camera folder.
    pub cameras: Option<Vec<String>>,
}

impl Default for SampleRequirements {
    fn default() -> Self {
        Self {
            joint_validity: JointValidityRule::RowPresent,
            min_valid_joints: 2,
            depth: DepthRequirement::InputCamera,
            cameras: None,
        }
    }
}

/// One training/test sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Sequence name.
    pub sequence: String,
    /// Frame number.
    pub frame: u32,
    /// Input camera name.
    pub camera: String,
    /// Input image path.
    pub image: PathBuf,
    /// The frame's joints (our order).
    pub joints: JointAnnotation,
}

/// What [`DatasetLayout::build_samples`] kept and skipped.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DatasetReport {
    /// Subject number.
    pub subject: u32,
    /// Split part.
    pub part: SplitPart,
    /// Sequences found in the images directory.
    pub sequences_indexed: usize,
    /// Sequences of this part.
    pub sequences_used: usize,
    /// Sequences of the other part or of neither.
    pub sequences_outside_part: usize,
    /// `(frame, camera)` images of the used sequences.
    pub candidate_samples: usize,
    /// Samples kept.
    pub kept_samples: usize,
    /// Skipped: no keypoint file for the frame.
    pub skipped_missing_keypoints: usize,
    /// Skipped: fewer valid joints than required.
    pub skipped_too_few_valid_joints: usize,
    /// Skipped: no depth map for the input camera.
    pub skipped_missing_depth: usize,
    /// Camera folders of this part skipped: not a colour camera of
    /// `KRT_512` (see [`SampleRequirements::cameras`]).
    #[serde(default)]
    pub skipped_other_camera_folders: usize,
    /// The images in those folders (not counted as candidates).
    #[serde(default)]
    pub skipped_other_camera_images: usize,
}

/// Reads a JPEG or PNG image as 8-bit RGB.
///
/// A JPEG must end with its end-of-image marker: the decoder would fill the
/// missing rows of a truncated file with grey and call it a success.
pub fn read_rgb_image(path: &Path) -> Result<image::RgbImage, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    let format = image::ImageFormat::from_path(path)
        .or_else(|_| image::guess_format(&bytes))
        .map_err(|e| DataError::invalid(path, "image", e.to_string()))?;
    if format == image::ImageFormat::Jpeg {
        let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
        if !bytes[..end].ends_with(&[0xFF, 0xD9]) {
            return Err(DataError::invalid(
                path,
                "image",
                "truncated JPEG: no end-of-image marker",
            ));
        }
    }
    let img = image::load_from_memory_with_format(&bytes, format)
        .map_err(|e| DataError::invalid(path, "image", e.to_string()))?;
    Ok(img.to_rgb8())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keypoints::{JOINT_COUNT, write_keypoints};

    fn touch(p: &Path) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, b"").unwrap();
    }

    #[test]
    fn paths_follow_the_reference_layout() {
        let l = DatasetLayout::new("/data");
        assert_eq!(
            l.keypoints_path(4, 7),
            Path::new("/data/annotations/keypoints/subject_4/keypoints0007.pts")
        );
        assert_eq!(
            l.depth_path(4, 7, "400002"),
            Path::new("/data/annotations/depthmaps/subject_4/000007/depthmap400002.pkl")
        );
        assert_eq!(
            l.scan_path(4, 12345),
            Path::new("/data/annotations/3D_scans_decimated/subject_4/012345.ply")
        );
        assert_eq!(
            l.image_path(4, "seq", "400002", 7),
            Path::new("/data/images/subject_4/seq/cam400002/image0007.jpg")
        );
        assert_eq!(l.krt_path(), Path::new("/data/annotations/KRT_512"));
    }

    #[test]
    fn index_split_and_skip_report_on_a_tiny_tree() {
        let tmp = tempfile::tempdir().unwrap();
        let l = DatasetLayout::new(tmp.path());
        for (seq, cam, frame) in [
            ("seqA", "400001", 1),
            ("seqA", "400001", 2),
            ("seqA", "400002", 1),
            ("seqB", "400001", 3),
        ] {
            touch(&l.image_path(1, seq, cam, frame));
        }
        touch(&l.images_dir(1).join("seqA/cam400001/notes.txt"));
        touch(&l.images_dir(1).join("seqA/cam400001/imageX.jpg"));
        std::fs::create_dir_all(l.images_dir(1).join("seqA/other")).unwrap();
        std::fs::create_dir_all(l.images_dir(1).join("seqC/cam400009")).unwrap();
        // frame 1: all 21 joints; frame 2: one joint; frame 3: none (missing file)
        let mut full = JointAnnotation {
            joints: [[1.0, 2.0, 3.0]; JOINT_COUNT],
            valid: [true; JOINT_COUNT],
        };
        full.valid[crate::keypoints::THUMB0] = false;
        full.joints[crate::keypoints::THUMB0] = [0.0; 3];
        let mut one = full.clone();
        one.valid = [false; JOINT_COUNT];
        one.valid[21] = true;
        for (frame, a) in [(1, &full), (2, &one)] {
            let p = l.keypoints_path(1, frame);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            write_keypoints(&p, a).unwrap();
        }
        touch(&l.depth_path(1, 1, "400001"));

        let index = l.index_subject(1).unwrap();
        let names: Vec<&str> = index.sequences.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["seqA", "seqB", "seqC"]);
        let cams: Vec<&str> = index.sequences[0]
            .cameras
            .iter()
            .map(|c| c.camera.as_str())
            .collect();
        assert_eq!(cams, ["400001", "400002"]);
        let frames: Vec<u32> = index.sequences[0].cameras[0]
            .frames
            .iter()
            .map(|f| f.0)
            .collect();
        assert_eq!(frames, [1, 2]);

        let split = SplitConfig {
            train_sequences: vec!["seqA".into(), "seqB".into()],
            test_sequences: vec!["seqC".into()],
        };
        let (samples, report) = l
            .build_samples(
                &index,
                &split,
                SplitPart::Train,
                &SampleRequirements::default(),
            )
            .unwrap();
        assert_eq!(samples.len(), 1);
        assert_eq!(
            (
                samples[0].sequence.as_str(),
                samples[0].frame,
                samples[0].camera.as_str()
            ),
            ("seqA", 1, "400001")
        );
        assert_eq!(samples[0].joints, full);
        assert_eq!(samples[0].image, l.image_path(1, "seqA", "400001", 1));
        let expected = DatasetReport {
            subject: 1,
            part: SplitPart::Train,
            sequences_indexed: 3,
            sequences_used: 2,
            sequences_outside_part: 1,
            candidate_samples: 4,
            kept_samples: 1,
            skipped_missing_keypoints: 1,
            skipped_too_few_valid_joints: 1,
            skipped_missing_depth: 1,
            ..Default::default()
        };
        assert_eq!(report, expected);
        // Only the colour cameras of the KRT file: `400002`'s folder is
        // passed over and counted.
        let colour = SampleRequirements {
            cameras: Some(vec!["400001".into()]),
            ..Default::default()
        };
        let (_, only) = l
            .build_samples(&index, &split, SplitPart::Train, &colour)
            .unwrap();
        assert_eq!(
            (
                only.candidate_samples,
                only.skipped_other_camera_folders,
                only.skipped_other_camera_images,
                only.kept_samples
            ),
            (3, 1, 1, 1)
        );
        let json = serde_json::to_string(&report).unwrap();
        assert_eq!(
            serde_json::from_str::<DatasetReport>(&json).unwrap(),
            report
        );

        let no_depth = SampleRequirements {
            depth: DepthRequirement::NotRequired,
            ..Default::default()
        };
        let (samples, report) = l
            .build_samples(&index, &split, SplitPart::Train, &no_depth)
            .unwrap();
        assert_eq!((samples.len(), report.skipped_missing_depth), (2, 0));

        let (samples, report) = l
            .build_samples(&index, &split, SplitPart::Test, &no_depth)
            .unwrap();
        assert_eq!(
            (
                samples.len(),
                report.sequences_used,
                report.candidate_samples
            ),
            (0, 1, 0)
        );

        let overlapping = SplitConfig {
            train_sequences: vec!["seqA".into()],
            test_sequences: vec!["seqA".into()],
        };
        let e = l
            .build_samples(&index, &overlapping, SplitPart::Train, &no_depth)
            .unwrap_err()
            .to_string();
        assert!(e.contains("seqA") && e.contains("both"), "{e}");

        // a malformed keypoint file is an error naming it, not a skip
        std::fs::write(l.keypoints_path(1, 2), "0 1 2 x 1 1\n").unwrap();
        let e = l
            .build_samples(&index, &split, SplitPart::Train, &no_depth)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("keypoints0002.pts:1:") && e.contains("`z`"),
            "{e}"
        );

        let e = l.index_subject(9).unwrap_err().to_string();
        assert!(e.contains("subject_9"), "{e}");
        let e = read_rgb_image(&l.image_path(1, "seqA", "400001", 1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("image0001.jpg"), "{e}");
    }

    #[test]
    fn without_a_split_file_the_authors_selection_trains() {
        let names: Vec<String> = [
            "0000_neutral_relaxed",
            "0001_ROM_wrist",
            "0100_left_fist",
            "0200_two_hands",
            "0042_fist",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let s1 = SplitConfig::reference(1, &names);
        assert_eq!(s1.train_sequences, ["0000_neutral_relaxed", "0042_fist"]);
        assert!(s1.test_sequences.is_empty());
        let other: Vec<String> = ["RT_fist", "LT_fist", "DH_clap", "RT_ROM_fingers", "xRTy"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert_eq!(
            SplitConfig::reference(2, &other).train_sequences,
            ["RT_fist", "xRTy"]
        );
        // A dataset root without splits.json reads as that selection; with
        // one, the file wins; a named file must exist.
        let tmp = tempfile::tempdir().unwrap();
        let l = DatasetLayout::new(tmp.path());
        for seq in ["0000_a", "0001_ROM", "0100_b"] {
            touch(&l.image_path(1, seq, "400001", 0));
        }
        let (split, source) = l.split(1, None).unwrap();
        assert_eq!(source, SplitSource::Reference);
        assert_eq!(split.train_sequences, ["0000_a"]);
        std::fs::write(
            l.default_split_path(),
            r#"{"train_sequences": ["0100_b"], "test_sequences": ["0000_a"]}"#,
        )
        .unwrap();
        let (split, source) = l.split(1, None).unwrap();
        assert_eq!(source, SplitSource::File(l.default_split_path()));
        assert_eq!(split.test_sequences, ["0000_a"]);
        let missing = tmp.path().join("nope.json");
        let e = l.split(1, Some(&missing)).unwrap_err().to_string();
        assert!(e.contains("nope.json"), "{e}");
    }
}
