//! `dhm synth`: the synthetic capture studio (issue 5) — writes a dataset in
//! the reference layout with [`dhm_data::synth::synthesize`].

use std::path::Path;

use anyhow::{Context, Result};
use dhm_data::synth::{PoseLibrary, SynthConfig, SynthPreset, SynthSummary, synthesize};

/// Preset names of the command line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum SynthPresetArg {
    /// 16 cameras, 60 training (pose-jittered) + 8 test frames.
    #[default]
    Default,
    /// 32 cameras, every pose and gesture, 2.8 mm keypoint noise.
    Paper,
}

impl From<SynthPresetArg> for SynthPreset {
    fn from(p: SynthPresetArg) -> Self {
        match p {
            SynthPresetArg::Default => SynthPreset::Default,
            SynthPresetArg::Paper => SynthPreset::Paper,
        }
    }
}

/// Runs the studio with the bundled pose asset.
pub fn run_synth(
    hand_model: &Path,
    out: &Path,
    subject: u32,
    seed: u64,
    preset: SynthPresetArg,
) -> Result<SynthSummary> {
    let library = PoseLibrary::bundled().context("bundled pose asset")?;
    let config = SynthConfig::preset(
        preset.into(),
        hand_model.to_path_buf(),
        subject,
        seed,
        &library,
    );
    synthesize(&config, &library, out).with_context(|| format!("synthesise into {}", out.display()))
}
