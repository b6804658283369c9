//! `dhm data inspect`: what a user needs to trust a dataset — a table (or
//! the JSON summary) of cameras, sequences, frames, files present and
//! missing, invalid joints, depth range and samples per split part, and a
//! contact-sheet PNG of a few hand crops with their depth maps and joints.
//! The inspection itself is [`dhm_data::inspect::inspect`](fn@dhm_data::inspect::inspect).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use dhm_data::inspect::{
    DatasetSummary, InspectConfig, contact_sheet, inspect, pick_sheet_samples, write_png,
};
use dhm_data::{
    krt::KrtReadConfig, layout::DatasetLayout, layout::DatasetReport, layout::SplitPart,
    layout::SplitSource,
};
use serde::Serialize;

/// Arguments of `dhm data inspect`.
#[derive(Clone, Debug, PartialEq, Eq, clap::Args)]
pub struct DataInspectArgs {
    /// Dataset root (holding `images/` and `annotations/`).
    #[arg(long)]
    pub root: PathBuf,
    /// Subject number N (`subject_N`).
    #[arg(long)]
    pub subject: u32,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write the JSON summary to this file.
    #[arg(long)]
    pub summary_out: Option<PathBuf>,
    /// Split file (a JSON `SplitConfig`: `train_sequences`,
    /// `test_sequences`). Default `DIR/splits.json`; when that does not
    /// exist, the authors' sequence selection (every right-hand, non-ROM
    /// sequence trains).
    #[arg(long)]
    pub split: Option<PathBuf>,
    /// Contact-sheet PNG (default `DIR/inspect_subject_N.png`).
    #[arg(long)]
    pub contact_sheet: Option<PathBuf>,
    /// Samples drawn in the contact sheet (0: no sheet).
    #[arg(long, default_value_t = 8)]
    pub samples_in_sheet: usize,
    /// Seed of the sheet's samples and of the depth maps read.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Decode only this many images (a seeded choice) when looking for
    /// truncated or corrupt ones; default: every image.
    #[arg(long)]
    pub decode_images: Option<usize>,
    /// Image width the `KRT_512` intrinsics refer to (pixels).
    #[arg(long, default_value_t = 334)]
    pub image_width: u32,
    /// Image height the `KRT_512` intrinsics refer to (pixels).
    #[arg(long, default_value_t = 512)]
    pub image_height: u32,
}

impl DataInspectArgs {
    /// Arguments with the command line's defaults.
    pub fn new(root: impl Into<PathBuf>, subject: u32) -> Self {
        Self {
            root: root.into(),
            subject,
            json: false,
            summary_out: None,
            split: None,
            contact_sheet: None,
            samples_in_sheet: 8,
            seed: 0,
            decode_images: None,
            image_width: 334,
            image_height: 512,
        }
    }

    /// The contact sheet's path: the one given or `DIR/inspect_subject_N.png`.
    pub fn contact_sheet_path(&self) -> PathBuf {
        self.contact_sheet.clone().unwrap_or_else(|| {
            self.root
                .join(format!("inspect_subject_{}.png", self.subject))
        })
    }
}

/// The `--json` output: the summary and the contact sheet written.
#[derive(Clone, Debug, Serialize)]
pub struct InspectJson<'a> {
    /// Everything found.
    #[serde(flatten)]
    pub summary: &'a DatasetSummary,
    /// The contact sheet PNG, if one was written.
    pub contact_sheet: Option<&'a Path>,
}

/// What one run found, wrote and would print.
#[derive(Clone, Debug)]
pub struct InspectOutcome {
    /// Everything found.
    pub summary: DatasetSummary,
    /// The contact sheet written and its number of samples (`None` when no
    /// sample could be drawn or none was asked for).
    pub contact_sheet: Option<(PathBuf, usize)>,
    /// Standard output: the table, or the JSON with `--json`.
    pub stdout: String,
}

/// Runs the inspection, writes the contact sheet (and the JSON summary if
/// asked), and returns what would be printed.
pub fn data_inspect(args: &DataInspectArgs) -> Result<InspectOutcome> {
    let layout = DatasetLayout::new(&args.root);
    let (split, source) = layout.split(args.subject, args.split.as_deref())?;
    let split_warning = (source == SplitSource::Reference).then(|| format!("split: {source}"));
    let config = InspectConfig {
        krt: KrtReadConfig {
            image_width: args.image_width,
            image_height: args.image_height,
            ..KrtReadConfig::default()
        },
        seed: args.seed,
        images_to_decode: args.decode_images,
        ..InspectConfig::default()
    };
    let found = inspect(&layout, args.subject, &split, &config).with_context(|| {
        format!(
            "inspect subject {} of {}",
            args.subject,
            args.root.display()
        )
    })?;
    let mut summary = found.summary;
    if let Some(w) = split_warning {
        summary.warnings.insert(0, w);
    }

    let picked = pick_sheet_samples(
        &found.samples,
        &found.cameras,
        args.samples_in_sheet,
        args.seed,
    );
    let sheet = if picked.is_empty() {
        None
    } else {
        let img = contact_sheet(&layout, args.subject, &picked, &found.cameras, &config)
            .context("contact sheet")?;
        let path = args.contact_sheet_path();
        write_png(&path, &img)?;
        Some((path, picked.len()))
    };

    let json = || -> Result<String> {
        let out = InspectJson {
            summary: &summary,
            contact_sheet: sheet.as_ref().map(|(p, _)| p.as_path()),
        };
        Ok(serde_json::to_string_pretty(&out)? + "\n")
    };
    if let Some(path) = &args.summary_out {
        dhm_model::atomic::write_atomic(path, json()?.as_bytes())
            .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    let stdout = if args.json {
        json()?
    } else {
        let mut text = summary_table(&summary);
        match &sheet {
            Some((path, n)) => {
                let _ = writeln!(text, "\ncontact sheet: {} ({n} samples)", path.display());
            }
            None => {
                let _ = writeln!(text, "\ncontact sheet: none (no sample to draw)");
            }
        }
        text
    };
    Ok(InspectOutcome {
        summary,
        contact_sheet: sheet,
        stdout,
    })
}

/// `dhm data inspect`: [`data_inspect`], printing its output.
pub fn run_data_inspect(args: &DataInspectArgs) -> Result<()> {
    let outcome = data_inspect(args)?;
    print!("{}", outcome.stdout);
    Ok(())
}

/// The first `left` columns left-aligned, the others right-aligned, two
/// spaces apart.
fn table(rows: &[Vec<String>], left: usize) -> String {
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0);
    let widths: Vec<usize> = (0..cols)
        .map(|c| {
            rows.iter()
                .filter_map(|r| r.get(c))
                .map(|s| s.chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    for row in rows {
        let mut line = String::new();
        for (c, cell) in row.iter().enumerate() {
            let sep = if c == 0 { "" } else { "  " };
            if c < left {
                let _ = write!(line, "{sep}{cell:<w$}", w = widths[c]);
            } else {
                let _ = write!(line, "{sep}{cell:>w$}", w = widths[c]);
            }
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

fn part_name(part: Option<SplitPart>) -> &'static str {
    match part {
        Some(SplitPart::Train) => "train",
        Some(SplitPart::Test) => "test",
        None => "-",
    }
}

fn list(names: &[String]) -> String {
    if names.is_empty() {
        "-".into()
    } else {
        names.join(" ")
    }
}

fn present_missing(present: usize, missing: usize, examples: &[PathBuf]) -> String {
    let mut s = format!("{present} present, {missing} missing");
    if let Some(first) = examples.first() {
        let _ = write!(s, " (first: {})", first.display());
    }
    s
}

fn report_row(name: &str, r: &DatasetReport) -> Vec<String> {
    vec![
        name.to_string(),
        r.sequences_used.to_string(),
        r.candidate_samples.to_string(),
        r.kept_samples.to_string(),
        r.skipped_missing_keypoints.to_string(),
        r.skipped_too_few_valid_joints.to_string(),
        r.skipped_missing_depth.to_string(),
    ]
}

/// The human-readable summary: aligned tables, one section per topic.
pub fn summary_table(s: &DatasetSummary) -> String {
    let mut out = String::new();
    let c = &s.cameras;
    let sizes: Vec<String> = c
        .image_sizes
        .iter()
        .map(|z| format!("{} x {} ({} folders)", z.size.width, z.size.height, z.count))
        .collect();
    let depth = match &s.depth.range_mm {
        Some(r) => format!(
            "{:.1} .. {:.1} mm, mean {:.1} mm ({} maps read, {} covered pixels)",
            r.min, r.max, r.mean, s.depth.maps_read, s.depth.covered_pixels
        ),
        None => format!("no covered pixel ({} maps read)", s.depth.maps_read),
    };
    let invalid: Vec<String> = s
        .invalid_joints
        .iter()
        .filter(|j| j.invalid_frames > 0)
        .map(|j| {
            let mut t = format!("{} {}/{}", j.name, j.invalid_frames, j.frames_read);
            if let Some(note) = &j.note {
                let _ = write!(t, " ({note})");
            }
            t
        })
        .collect();
    let head = vec![
        vec!["dataset".into(), s.root.display().to_string()],
        vec!["subject".into(), s.subject.to_string()],
        vec!["calibration".into(), c.krt_file.display().to_string()],
        vec![
            "intrinsics for".into(),
            format!(
                "{} x {}",
                c.intrinsics_image_size.width, c.intrinsics_image_size.height
            ),
        ],
        vec![format!("colour cameras ({})", c.kept.len()), list(&c.kept)],
        vec![
            format!("dropped non-colour ({})", c.dropped_non_colour.len()),
            list(&c.dropped_non_colour),
        ],
        vec!["image sizes".into(), list(&sizes)],
        vec![
            "frames / images".into(),
            format!("{} / {}", s.total_frames, s.total_images),
        ],
        vec![
            "keypoint files".into(),
            present_missing(
                s.keypoints.present,
                s.keypoints.missing,
                &s.keypoints.missing_examples,
            ),
        ],
        vec![
            "invalid joints".into(),
            if invalid.is_empty() {
                "none".into()
            } else {
                invalid.join("; ")
            },
        ],
        vec![
            "depth maps".into(),
            present_missing(
                s.depth_maps.present,
                s.depth_maps.missing,
                &s.depth_maps.missing_examples,
            ),
        ],
        vec!["depth range".into(), depth],
        vec!["images decoded".into(), {
            let d = &s.images_decoded;
            let mut t = format!("{} decoded, {} truncated or corrupt", d.present, d.missing);
            for p in &d.missing_examples {
                let _ = write!(t, "\n{:18}{}", "", p.display());
            }
            t
        }],
        vec![
            "scans".into(),
            present_missing(s.scans.present, s.scans.missing, &s.scans.missing_examples),
        ],
    ];
    // The second column of this block is free text: left-align it.
    let w = head.iter().map(|r| r[0].chars().count()).max().unwrap_or(0);
    for r in &head {
        let _ = writeln!(out, "{:<w$}  {}", r[0], r[1]);
    }

    let mut rows = vec![
        [
            "sequence",
            "part",
            "frames",
            "first",
            "last",
            "cameras",
            "images",
            "depth",
            "no depth",
            "no keypoints",
        ]
        .map(String::from)
        .to_vec(),
    ];
    for q in &s.sequences {
        let (first, last) = q.frame_range.map_or(("-".into(), "-".into()), |(a, b)| {
            (a.to_string(), b.to_string())
        });
        rows.push(vec![
            q.name.clone(),
            part_name(q.part).into(),
            q.frames.to_string(),
            first,
            last,
            q.cameras.to_string(),
            q.images.to_string(),
            q.depth_maps_present.to_string(),
            q.depth_maps_missing.to_string(),
            q.keypoints_missing.to_string(),
        ]);
    }
    rows.push(vec![
        "total".into(),
        String::new(),
        s.total_frames.to_string(),
        String::new(),
        String::new(),
        String::new(),
        s.total_images.to_string(),
        s.depth_maps.present.to_string(),
        s.depth_maps.missing.to_string(),
        s.keypoints.missing.to_string(),
    ]);
    out.push('\n');
    out.push_str(&table(&rows, 2));

    let rows = vec![
        [
            "samples",
            "sequences",
            "candidates",
            "kept",
            "no keypoints",
            "too few joints",
            "no depth",
        ]
        .map(String::from)
        .to_vec(),
        report_row("train", &s.samples.train),
        report_row("test", &s.samples.test),
    ];
    out.push('\n');
    out.push_str(&table(&rows, 1));

    if s.rejected_count > 0 {
        let _ = writeln!(
            out,
            "\nsamples training rejects ({}, first {} listed):",
            s.rejected_count,
            s.rejected_samples.len()
        );
        for r in &s.rejected_samples {
            let _ = writeln!(
                out,
                "  - {} frame {} camera {}: {}",
                r.sequence, r.frame, r.camera, r.reason
            );
        }
    }
    out.push('\n');
    if s.warnings.is_empty() {
        out.push_str("warnings: none\n");
    } else {
        let _ = writeln!(out, "warnings ({}):", s.warnings.len());
        for w in &s.warnings {
            let _ = writeln!(out, "  - {w}");
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_aligns_columns() {
        let rows = vec![
            vec!["name".to_string(), "n".to_string()],
            vec!["a".to_string(), "100".to_string()],
        ];
        assert_eq!(table(&rows, 1), "name    n\na     100\n");
        assert_eq!(table(&rows, 2), "name  n\na     100\n");
    }
}
