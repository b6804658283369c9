//! `dhm data inspect`: what a user needs to trust a dataset before training
//! on it, and a contact sheet to look at.
//!
//! [`inspect`] walks one subject of a dataset in the reference layout (see
//! [`crate::layout`]) and counts: the cameras of `KRT_512` (colour cameras
//! kept, the others dropped, by name), the sequences with their frames,
//! cameras and images, the keypoint files, depth maps and scans present and
//! missing, how often each joint is not annotated, the depth range of a
//! seeded subset of depth maps, and the samples each split part keeps (with
//! the skip report of [`DatasetLayout::build_samples`]). Inconsistencies
//! that are not errors (a camera with images but no calibration, a sequence
//! in neither split list, images of another size than the intrinsics) become
//! warnings. Files that exist but are malformed (the `KRT_512`, a keypoint
//! file, a sampled depth map) are errors naming the file.
//!
//! [`contact_sheet`] draws a grid of samples, each cell the hand crop of the
//! input image with the projected joints (dots coloured per finger, bones as
//! lines) beside the same crop of the depth map in grey (near bright, far
//! dark, background black). [`pick_sheet_samples`] chooses the samples with
//! a seeded generator, spread over the sequences.

mod scan;
mod sheet;
mod summary;
#[cfg(test)]
mod tests;

pub use scan::{inspect, inspect_dataset};
pub use sheet::*;
pub use summary::*;

use dhm_skin::rng::SplitMix64;

/// Fisher-Yates shuffle with the crate's deterministic generator.
fn shuffle<T>(items: &mut [T], rng: &mut SplitMix64) {
    for i in (1..items.len()).rev() {
        let j = rng.index(i + 1);
        items.swap(i, j);
    }
}

/// Stream constants so that the depth subset and the sheet samples of one
/// seed are independent draws.
const DEPTH_STREAM: u64 = 0x6465_7074_6800_0001;
const SHEET_STREAM: u64 = 0x7368_6565_7400_0002;
