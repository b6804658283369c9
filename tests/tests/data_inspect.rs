//! `dhm data inspect` end to end: a small synthesized dataset inspected
//! through the command's function; the JSON it prints and writes parses and
//! holds the exact counts, the table names every sequence, and the contact
//! sheet is a PNG of the expected size.

use std::path::PathBuf;

use dhm_data::layout::read_rgb_image;
use dhm_data::synth::{PoseLibrary, SequenceSpec, SynthConfig, synthesize};
use dhm_data::{inspect::DatasetSummary, layout::DatasetLayout, layout::SplitPart};
use dhm_train::inspect_cmd::{DataInspectArgs, data_inspect, run_data_inspect};

const SUBJECT: u32 = 2;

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

/// The command's arguments for [`synthesize_small`]'s 167 x 256 images.
fn small_args(root: &std::path::Path, samples_in_sheet: usize) -> DataInspectArgs {
    let mut args = DataInspectArgs::new(root, SUBJECT);
    args.image_width = 167;
    args.image_height = 256;
    args.samples_in_sheet = samples_in_sheet;
    args
}

#[test]
fn inspect_command_reports_counts_and_writes_a_contact_sheet() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    synthesize_small(&root);
    // Frame 3 (test_c) loses its keypoints, frame 0 camera 400003 its depth.
    let layout = DatasetLayout::new(&root);
    std::fs::remove_file(layout.keypoints_path(SUBJECT, 3)).unwrap();
    std::fs::remove_file(layout.depth_path(SUBJECT, 0, "400003")).unwrap();

    let mut args = small_args(&root, 5);
    args.json = true;
    args.summary_out = Some(dir.path().join("summary.json"));
    let outcome = data_inspect(&args).unwrap();

    // stdout is the JSON: the summary's fields plus the sheet's path.
    let printed: serde_json::Value = serde_json::from_str(&outcome.stdout).unwrap();
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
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
    args.contact_sheet = Some(dir.path().join("sheet.png"));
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
    assert!(read_rgb_image(&dir.path().join("sheet.png")).is_ok());
    run_data_inspect(&args).unwrap();

    // Errors name the file: a garbage calibration, a garbage split.
    std::fs::write(layout.krt_path(), "400001\nnot a matrix\n").unwrap();
    let e = format!("{:#}", data_inspect(&args).unwrap_err());
    assert!(e.contains("KRT_512"), "{e}");
    args.split = Some(dir.path().join("missing_split.json"));
    let e = format!("{:#}", data_inspect(&args).unwrap_err());
    assert!(e.contains("missing_split.json"), "{e}");
}

// ---------------------------------------------------------------------------
// The malformed-file corpus: every reader, hundreds of broken files.

/// Deterministic mutations of a valid file: truncations, byte flips and,
/// for text, deleted / duplicated lines and tokens replaced by numbers out
/// of range, non-numbers and nothing.
fn mutations(bytes: &[u8], text: bool, seed: u64) -> Vec<(String, Vec<u8>)> {
    let mut rng = dhm_skin::rng::SplitMix64::new(seed);
    let mut out = Vec::new();
    for k in 0..12 {
        let n = bytes.len() * k / 12;
        out.push((format!("truncated to {n} bytes"), bytes[..n].to_vec()));
    }
    for _ in 0..16 {
        let mut b = bytes.to_vec();
        let at = rng.index(b.len().max(1)).min(b.len().saturating_sub(1));
        let value = (rng.next_u64() & 0xFF) as u8;
        if let Some(x) = b.get_mut(at) {
            *x = if *x == value { !value } else { value };
        }
        out.push((format!("byte {at} set to {value:#04x}"), b));
    }
    if !text {
        return out;
    }
    let s = String::from_utf8_lossy(bytes).into_owned();
    let lines: Vec<&str> = s.lines().collect();
    let join = |ls: &[&str]| ls.join("\n").into_bytes();
    for _ in 0..6 {
        let i = rng
            .index(lines.len().max(1))
            .min(lines.len().saturating_sub(1));
        let mut del = lines.clone();
        if !del.is_empty() {
            del.remove(i);
        }
        out.push((format!("line {} deleted", i + 1), join(&del)));
        let mut dup = lines.clone();
        if let Some(l) = lines.get(i) {
            dup.insert(i, l);
        }
        out.push((format!("line {} duplicated", i + 1), join(&dup)));
    }
    let tokens = [
        "nan",
        "inf",
        "-1e308",
        "1e308",
        "",
        "x",
        "99999999999999999999",
        "-7",
    ];
    for _ in 0..6 {
        let i = rng
            .index(lines.len().max(1))
            .min(lines.len().saturating_sub(1));
        let Some(line) = lines.get(i) else { continue };
        let words: Vec<&str> = line.split_whitespace().collect();
        if words.is_empty() {
            continue;
        }
        let w = rng.index(words.len());
        for t in tokens {
            let mut ws = words.clone();
            ws[w] = t;
            let replaced = ws.join(" ");
            let mut ls = lines.clone();
            ls[i] = &replaced;
            out.push((
                format!("line {} token {} -> {t:?}", i + 1, w + 1),
                join(&ls),
            ));
        }
    }
    out
}

/// One reader's tally over its corpus.
#[derive(Default)]
struct Tally {
    cases: usize,
    errors: usize,
    accepted: usize,
    failures: Vec<String>,
}

/// Runs `read` on every mutation of `valid` written to `path` (restored
/// afterwards): no panic, and every error names `name` (the file).
fn run_corpus(
    path: &std::path::Path,
    text: bool,
    seed: u64,
    read: &dyn Fn(&std::path::Path) -> Result<(), String>,
) -> Tally {
    let valid = std::fs::read(path).unwrap();
    assert_eq!(read(path), Ok(()), "the valid {} reads", path.display());
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    let mut t = Tally::default();
    for (what, bytes) in mutations(&valid, text, seed) {
        std::fs::write(path, &bytes).unwrap();
        t.cases += 1;
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(path))) {
            Err(_) => t.failures.push(format!("{name}, {what}: panicked")),
            Ok(Err(msg)) if !msg.contains(&name) => t
                .failures
                .push(format!("{name}, {what}: error not naming the file: {msg}")),
            Ok(Err(_)) => t.errors += 1,
            Ok(Ok(())) => t.accepted += 1,
        }
    }
    std::fs::write(path, &valid).unwrap();
    t
}

#[test]
fn malformed_file_corpus_never_panics_and_names_the_file() {
    use dhm_data::keypoints::{Hand, read_keypoints};
    use dhm_data::krt::read_krt;
    use dhm_data::pickle::read_depth_map;
    use dhm_data::ply::read_ply;
    use dhm_data::{keypoints::JointValidityRule, krt::KrtReadConfig, layout::SplitConfig};
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("data");
    synthesize_small(&root);
    let layout = DatasetLayout::new(&root);
    let krt = KrtReadConfig {
        image_width: 167,
        image_height: 256,
        ..KrtReadConfig::default()
    };
    let err = |e: &dyn std::fmt::Display| format!("{e:#}");
    let hm_src = dhm_model::bundled_low_res_hand_model_dir();
    let hm = tmp.path().join("hand_model");
    std::fs::create_dir_all(&hm).unwrap();
    for f in [
        "hand.obj",
        "skeleton.txt",
        "skinning_weight.txt",
        "local_pose.txt",
        "global_pose.txt",
        "global_pose_inv.txt",
    ] {
        std::fs::copy(hm_src.join(f), hm.join(f)).unwrap();
    }
    let nv = dhm_model::HandModel::load(&hm).unwrap().num_vertices();
    // A run config and a pose request beside the data.
    let config_path = tmp.path().join("config.json");
    let config = dhm_tests::tiny_config(&root, dhm_train::run_config::ModelVariant::Full, 1);
    std::fs::write(&config_path, serde_json::to_vec_pretty(&config).unwrap()).unwrap();
    let request = tmp.path().join("request.json");
    let theta: Vec<f64> = (0..28).map(|k| 0.01 * k as f64).collect();
    std::fs::write(&request, serde_json::json!({ "theta": theta }).to_string()).unwrap();
    let image = layout.images_dir(SUBJECT).join("train_a");
    let image = std::fs::read_dir(&image)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.is_dir())
        .unwrap();
    let image = std::fs::read_dir(&image)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let first_frame = |dir: PathBuf| {
        let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        v.sort();
        v.remove(0)
    };
    let keypoints = first_frame(layout.keypoints_path(SUBJECT, 0).parent().unwrap().into());
    let depth = first_frame(first_frame(
        layout
            .depth_path(SUBJECT, 0, "x")
            .parent()
            .unwrap()
            .parent()
            .unwrap()
            .into(),
    ));
    let scan = first_frame(layout.scan_path(SUBJECT, 0).parent().unwrap().into());
    let readers: Vec<(
        &str,
        PathBuf,
        bool,
        Box<dyn Fn(&std::path::Path) -> Result<(), String>>,
    )> = vec![
        (
            "KRT_512",
            layout.krt_path(),
            true,
            Box::new(|p| read_krt(p, &krt).map(|_| ()).map_err(|e| err(&e))),
        ),
        (
            "keypoints .pts",
            keypoints,
            true,
            Box::new(|p| {
                read_keypoints(p, Hand::Right, JointValidityRule::RowPresent)
                    .map(|_| ())
                    .map_err(|e| err(&e))
            }),
        ),
        (
            "depth map .pkl",
            depth,
            false,
            Box::new(|p| read_depth_map(p).map(|_| ()).map_err(|e| err(&e))),
        ),
        (
            "scan .ply",
            scan,
            false,
            Box::new(|p| read_ply(p).map(|_| ()).map_err(|e| err(&e))),
        ),
        (
            "image .jpg",
            image,
            false,
            Box::new(|p| {
                dhm_data::layout::read_rgb_image(p)
                    .map(|_| ())
                    .map_err(|e| err(&e))
            }),
        ),
        (
            "splits.json",
            root.join("splits.json"),
            true,
            Box::new(|p| SplitConfig::read(p).map(|_| ()).map_err(|e| err(&e))),
        ),
        (
            "config.json",
            config_path.clone(),
            true,
            Box::new(|p| {
                dhm_train::run_config::RunConfig::read(p)
                    .map(|_| ())
                    .map_err(|e| err(&e))
            }),
        ),
        (
            "pose request",
            request.clone(),
            true,
            Box::new(move |p| {
                dhm_train::pose_request::PoseRequest::read(p, nv)
                    .map(|_| ())
                    .map_err(|e| err(&e))
            }),
        ),
    ];
    let mut table = vec![];
    let mut failures = vec![];
    for (i, (name, path, text, read)) in readers.iter().enumerate() {
        let t = run_corpus(path, *text, i as u64, read.as_ref());
        table.push(format!(
            "{name}: {} cases, {} errors, {} accepted",
            t.cases, t.errors, t.accepted
        ));
        failures.extend(t.failures);
    }
    for (i, f) in [
        "hand.obj",
        "skeleton.txt",
        "skinning_weight.txt",
        "local_pose.txt",
        "global_pose.txt",
        "global_pose_inv.txt",
    ]
    .iter()
    .enumerate()
    {
        let dir = hm.clone();
        let t = run_corpus(&hm.join(f), true, 100 + i as u64, &move |_| {
            dhm_model::HandModel::load(&dir)
                .map(|_| ())
                .map_err(|e| err(&e))
        });
        table.push(format!(
            "hand model {f}: {} cases, {} errors, {} accepted",
            t.cases, t.errors, t.accepted
        ));
        failures.extend(t.failures);
    }
    eprintln!("malformed-file corpus:\n  {}", table.join("\n  "));
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn inspect_names_what_training_rejects_and_broken_files() {
    use dhm_data::keypoints::{Hand, read_keypoints, write_keypoints};
    use dhm_data::pickle::{PickleProtocol, read_depth_map, write_depth_map};
    use dhm_raster::DepthMap;
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    synthesize_small(&root);
    let layout = DatasetLayout::new(&root);
    // Frame 2 (train_b): every joint collapsed onto the wrist.
    let kp = layout.keypoints_path(SUBJECT, 2);
    let mut a = read_keypoints(
        &kp,
        Hand::Right,
        dhm_data::keypoints::JointValidityRule::RowPresent,
    )
    .unwrap();
    let wrist = a.joints[21];
    a.joints = [wrist; 22];
    write_keypoints(&kp, &a).unwrap();
    // One image cut in half; one depth map transposed, one with a depth of 20 m
    // (negative depths are an error of the reader itself).
    let jpg = layout.image_path(SUBJECT, "train_a", "400002", 0);
    let jpg = if jpg.is_file() {
        jpg
    } else {
        let cam = layout.images_dir(SUBJECT).join("train_a/cam400002");
        std::fs::read_dir(cam)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path()
    };
    let bytes = std::fs::read(&jpg).unwrap();
    std::fs::write(&jpg, &bytes[..bytes.len() / 2]).unwrap();
    let d = layout.depth_path(SUBJECT, 0, "400001");
    let m = read_depth_map(&d).unwrap();
    let t = DepthMap {
        width: m.height,
        height: m.width,
        depth: (0..(m.width * m.height) as usize)
            .map(|i| {
                let (w, h) = (m.width as usize, m.height as usize);
                m.depth[(i % h) * w + i / h]
            })
            .collect(),
    };
    write_depth_map(&d, &t, PickleProtocol::V2).unwrap();
    let d = layout.depth_path(SUBJECT, 1, "400001");
    let mut m = read_depth_map(&d).unwrap();
    m.depth[0] = 20_000.0;
    write_depth_map(&d, &m, PickleProtocol::V2).unwrap();

    let args = small_args(&root, 0);
    let outcome = data_inspect(&args).unwrap();
    let s = &outcome.summary;
    // Frame 2 in all 4 cameras: no crop box.
    assert_eq!(s.rejected_count, 4, "{:?}", s.rejected_samples);
    assert!(s.rejected_samples.iter().all(|r| r.frame == 2));
    assert!(
        s.rejected_samples[0].reason.contains("collapsed"),
        "{}",
        s.rejected_samples[0].reason
    );
    assert_eq!(
        (s.images_decoded.present, s.images_decoded.missing),
        (16, 1)
    );
    let name = jpg.file_name().unwrap().to_string_lossy().into_owned();
    assert!(s.images_decoded.missing_examples[0].ends_with(&name));
    assert_eq!(s.depth.transposed_maps, 1);
    assert_eq!(
        (s.depth.implausible_maps, s.depth.implausible_pixels.too_far),
        (1, 1)
    );
    for needle in [
        "samples training rejects",
        "truncated or corrupt",
        "collapsed",
    ] {
        assert!(
            outcome.stdout.contains(needle),
            "{needle}: {}",
            outcome.stdout
        );
    }
    // Training refuses the same data up front, naming a rejected sample.
    let mut c = dhm_tests::tiny_config(&root, dhm_train::run_config::ModelVariant::Full, 1);
    c.data.subject = SUBJECT;
    let e = dhm_train::train_cmd::train(
        &c,
        &dir.path().join("run"),
        &dhm_tests::cpu_train_options(false, None),
    )
    .unwrap_err();
    let e = format!("{e:#}");
    assert!(
        e.contains("frame 2") && e.contains("dhm data inspect"),
        "{e}"
    );
}

#[test]
fn the_authors_layout_without_a_split_file_inspects_and_trains() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    synthesize_small(&root);
    let layout = DatasetLayout::new(&root);
    // The authors' naming (subjects other than 1: right-hand sequences carry
    // `RT`, range-of-motion ones `ROM`), no splits.json, and a folder of a
    // camera that is not a colour camera of KRT_512.
    std::fs::remove_file(root.join("splits.json")).unwrap();
    let images = layout.images_dir(SUBJECT);
    for (from, to) in [
        ("train_a", "RT_train_a"),
        ("train_b", "RT_ROM_b"),
        ("test_c", "LT_c"),
    ] {
        std::fs::rename(images.join(from), images.join(to)).unwrap();
    }
    let colour = images.join("RT_train_a/cam400001");
    let other = images.join("RT_train_a/cam510001");
    std::fs::create_dir_all(&other).unwrap();
    for e in std::fs::read_dir(&colour).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, other.join(p.file_name().unwrap())).unwrap();
    }
    let args = small_args(&root, 0);
    let s = data_inspect(&args).unwrap().summary;
    let parts: Vec<(&str, Option<SplitPart>)> = s
        .sequences
        .iter()
        .map(|q| (q.name.as_str(), q.part))
        .collect();
    assert_eq!(
        parts,
        [
            ("LT_c", None),
            ("RT_ROM_b", None),
            ("RT_train_a", Some(SplitPart::Train))
        ]
    );
    assert!(
        s.warnings[0].contains("authors' sequence selection"),
        "{:?}",
        s.warnings
    );
    // 2 frames x 4 colour cameras; the other camera's 2 images ignored.
    let t = &s.samples.train;
    assert_eq!(
        (
            t.kept_samples,
            t.skipped_other_camera_folders,
            t.skipped_other_camera_images
        ),
        (8, 1, 2)
    );
    // And it trains as it is.
    let mut c = dhm_tests::tiny_config(&root, dhm_train::run_config::ModelVariant::Full, 1);
    c.data.subject = SUBJECT;
    let done = dhm_train::train_cmd::train(
        &c,
        &dir.path().join("run"),
        &dhm_tests::cpu_train_options(false, Some(1)),
    )
    .unwrap();
    assert_eq!((done.steps_done, done.samples), (1, 8));
}
