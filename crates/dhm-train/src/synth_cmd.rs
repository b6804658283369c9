//! `dhm synth`: the synthetic capture studio — writes a dataset in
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

/// Runs the studio with the bundled pose asset; `train_frames` replaces
/// the preset's frame count of every training sequence (more frames: more
/// pose-jittered in-between poses of the same keyframes).
pub fn run_synth(
    hand_model: &Path,
    out: &Path,
    subject: u32,
    seed: u64,
    preset: SynthPresetArg,
    train_frames: Option<usize>,
) -> Result<SynthSummary> {
    let library = PoseLibrary::bundled().context("bundled pose asset")?;
    let config = synth_config(hand_model, subject, seed, preset, train_frames, &library)?;
    synthesize(&config, &library, out).with_context(|| format!("synthesise into {}", out.display()))
}

/// The studio configuration of [`run_synth`].
fn synth_config(
    hand_model: &Path,
    subject: u32,
    seed: u64,
    preset: SynthPresetArg,
    train_frames: Option<usize>,
    library: &PoseLibrary,
) -> Result<SynthConfig> {
    let mut config = SynthConfig::preset(
        preset.into(),
        hand_model.to_path_buf(),
        subject,
        seed,
        library,
    );
    if let Some(n) = train_frames {
        anyhow::ensure!(n > 0, "--train-frames must be at least 1");
        for s in &mut config.train_sequences {
            s.frames = n;
        }
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn train_frames_replace_the_training_sequences_frame_counts_only() {
        let lib = PoseLibrary::bundled().unwrap();
        let hand = dhm_model::bundled_hand_model_dir();
        let preset = synth_config(&hand, 1, 0, SynthPresetArg::Default, None, &lib).unwrap();
        assert_eq!(
            preset
                .train_sequences
                .iter()
                .map(|s| s.frames)
                .sum::<usize>(),
            60
        );
        let more = synth_config(&hand, 1, 0, SynthPresetArg::Default, Some(40), &lib).unwrap();
        assert!(more.train_sequences.iter().all(|s| s.frames == 40));
        assert_eq!(more.test_sequences, preset.test_sequences);
        assert_eq!(more.train_sequences.len(), preset.train_sequences.len());
        assert!(synth_config(&hand, 1, 0, SynthPresetArg::Default, Some(0), &lib).is_err());
    }
}
