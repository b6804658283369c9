//! `dhm data inspect` end to end: a small synthesized dataset inspected
//! through the command's function; the JSON it prints and writes parses and
//! holds the exact counts, the table names every sequence, and the contact
//! sheet is a PNG of the expected size.

use std::path::PathBuf;

use dhm_data::layout::read_rgb_image;
use dhm_data::synth::{PoseLibrary, SequenceSpec, SynthConfig, synthesize};
use dhm_data::{DatasetLayout, DatasetSummary, SplitPart};
use dhm_train::inspect_cmd::{DataInspectArgs, data_inspect, run_data_inspect};

const SUBJECT: u32 = 2;

struct TempDir(PathBuf);
impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("dhm-data-inspect-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// 4 cameras at 167 x 256, two training sequences (2 + 1 frames) and one
/// test sequence (1 frame), low-resolution bundled hand.
fn synthesize_small(root: &std::path::Path) {
    let lib = PoseLibrary::bundled().unwrap();
    let c = SynthConfig::small(
        SUBJECT,
        9,
        4,
        vec![
            SequenceSpec::new("train_a", &["neutral_relaxed", "fist"], 2),
            SequenceSpec::new("train_b", &["five_spread"], 1),
        ],
        vec![SequenceSpec::new("test_c", &["index_point"], 1)],
    );
    synthesize(&c, &lib, root).unwrap();
}

#[test]
fn inspect_command_reports_counts_and_writes_a_contact_sheet() {
    let dir = TempDir::new("e2e");
    let root = dir.0.join("data");
    synthesize_small(&root);
    // Frame 3 (test_c) loses its keypoints, frame 0 camera 400003 its depth.
    let layout = DatasetLayout::new(&root);
    std::fs::remove_file(layout.keypoints_path(SUBJECT, 3)).unwrap();
    std::fs::remove_file(layout.depth_path(SUBJECT, 0, "400003")).unwrap();

    let mut args = DataInspectArgs::new(&root, SUBJECT);
    args.json = true;
    args.image_width = 167;
    args.image_height = 256;
    args.samples_in_sheet = 5;
    args.summary_out = Some(dir.0.join("summary.json"));
    let outcome = data_inspect(&args).unwrap();

    // stdout is the JSON: the summary's fields plus the sheet's path.
    let printed: serde_json::Value = serde_json::from_str(&outcome.stdout).unwrap();
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.0.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(printed, written);
    let sheet_path = root.join("inspect_subject_2.png");
    assert_eq!(printed["contact_sheet"], sheet_path.to_str().unwrap());
    let s: DatasetSummary = serde_json::from_value(printed.clone()).unwrap();

    assert_eq!(s.subject, SUBJECT);
    assert_eq!(
        s.cameras.kept,
        ["400001", "400002", "400003", "400004"].map(String::from)
    );
    assert!(s.cameras.dropped_non_colour.is_empty());
    let seqs: Vec<(&str, Option<SplitPart>, usize, usize, usize)> = s
        .sequences
        .iter()
        .map(|q| (q.name.as_str(), q.part, q.frames, q.cameras, q.images))
        .collect();
    assert_eq!(
        seqs,
        [
            ("test_c", Some(SplitPart::Test), 1, 4, 4),
            ("train_a", Some(SplitPart::Train), 2, 4, 8),
            ("train_b", Some(SplitPart::Train), 1, 4, 4),
        ]
    );
    assert_eq!((s.total_frames, s.total_images), (4, 16));
    assert_eq!((s.keypoints.present, s.keypoints.missing), (3, 1));
    assert_eq!((s.depth_maps.present, s.depth_maps.missing), (15, 1));
    assert_eq!(s.sequences[1].depth_maps_missing, 1);
    assert_eq!(s.sequences[0].keypoints_missing, 1);
    assert_eq!((s.scans.present, s.scans.missing), (4, 0));
    let thumb0 = &s.invalid_joints[4];
    assert_eq!((thumb0.name.as_str(), thumb0.invalid_frames), ("thumb0", 3));
    assert!(
        s.invalid_joints
            .iter()
            .filter(|j| j.joint != 4)
            .all(|j| j.invalid_frames == 0)
    );
    assert_eq!(s.depth.maps_read, 15);
    let r = s.depth.range_mm.unwrap();
    assert!(r.min > 850.0 && r.max < 1150.0, "{r:?}");
    // Training: 12 images, one without depth; test: 4 images, no keypoints.
    let t = &s.samples.train;
    assert_eq!(
        (
            t.candidate_samples,
            t.kept_samples,
            t.skipped_missing_depth,
            t.sequences_used
        ),
        (12, 11, 1, 2)
    );
    let t = &s.samples.test;
    assert_eq!(
        (
            t.candidate_samples,
            t.kept_samples,
            t.skipped_missing_keypoints
        ),
        (4, 0, 4)
    );
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);

    // The sheet: 5 cells, 2 per row (3 rows) of a 256 x 256 image crop
    // beside its depth crop, 4-pixel gaps.
    assert_eq!(
        outcome
            .contact_sheet
            .as_ref()
            .map(|(p, n)| (p.as_path(), *n)),
        Some((sheet_path.as_path(), 5))
    );
    let sheet = read_rgb_image(&sheet_path).unwrap();
    assert_eq!(
        (sheet.width(), sheet.height()),
        (4 + 2 * (512 + 4), 4 + 3 * (256 + 4))
    );

    // The table names every sequence and both split parts; a given sheet
    // path is used; the function that prints runs too.
    args.json = false;
    args.summary_out = None;
    args.contact_sheet = Some(dir.0.join("sheet.png"));
    let text = data_inspect(&args).unwrap().stdout;
    for word in ["train_a", "train_b", "test_c", "thumb0 3/3", "sheet.png"] {
        assert!(text.contains(word), "`{word}` missing from:\n{text}");
    }
    let row = text
        .lines()
        .find(|l| l.starts_with("train "))
        .expect("a train row");
    let numbers: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(numbers, ["train", "2", "12", "11", "0", "0", "1"]);
    assert!(read_rgb_image(&dir.0.join("sheet.png")).is_ok());
    run_data_inspect(&args).unwrap();

    // Errors name the file: a garbage calibration, a garbage split.
    std::fs::write(layout.krt_path(), "400001\nnot a matrix\n").unwrap();
    let e = format!("{:#}", data_inspect(&args).unwrap_err());
    assert!(e.contains("KRT_512"), "{e}");
    args.split = Some(dir.0.join("missing_split.json"));
    let e = format!("{:#}", data_inspect(&args).unwrap_err());
    assert!(e.contains("missing_split.json"), "{e}");
}
