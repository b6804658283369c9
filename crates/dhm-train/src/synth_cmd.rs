//! `dhm synth`: the synthetic capture studio — writes a dataset in
//! the reference layout with [`dhm_data::synth::synthesize`].

use std::path::Path;

use anyhow::{Context, Result};
use dhm_data::synth::{
    Population, PoseLibrary, SequenceSpec, SkinLook, SynthConfig, SynthPreset, SynthSummary,
    synthesize_subjects,
};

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

/// What `dhm synth` writes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum SynthFormatArg {
    /// A capture of one subject in the reference layout.
    #[default]
    Reference,
    /// General images of several random people in the RHD layout
    /// (training and evaluation splits).
    Rhd,
}

/// Which training poses a capture holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainPosesArg {
    /// The preset's sequences (`default`: 11 poses chained in 3 sequences).
    #[default]
    Preset,
    /// Every training pose of the supplement (40), chained four to a
    /// sequence in the library's order; 6 frames a sequence unless
    /// `--train-frames` says otherwise (60 frames, as the default preset).
    All,
}

/// Frames of each sequence of [`TrainPosesArg::All`].
pub const ALL_POSES_FRAMES: usize = 6;

/// The skin the studio renders (command-line spelling of
/// [`dhm_data::synth::SkinLook`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum SkinArg {
    /// One flat colour per subject.
    #[default]
    Flat,
    /// A procedural skin texture (pigment, creases, nails) and a gain and
    /// colour bias per camera, for the texture consistency loss.
    Textured,
}

impl From<SkinArg> for SkinLook {
    fn from(a: SkinArg) -> Self {
        match a {
            SkinArg::Flat => SkinLook::Flat,
            SkinArg::Textured => SkinLook::Textured,
        }
    }
}

/// How the subjects' shapes are drawn (command-line spelling of
/// [`dhm_data::synth::Population`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum PopulationArg {
    /// Every bone length and joint thickness on its own.
    #[default]
    Independent,
    /// A few factors shared by the hand plus a small residual.
    Factored,
}

impl From<PopulationArg> for Population {
    fn from(a: PopulationArg) -> Self {
        match a {
            PopulationArg::Independent => Population::Independent,
            PopulationArg::Factored => Population::Factored,
        }
    }
}

/// What a capture holds beyond its subject and seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CaptureOptions {
    /// Size preset.
    pub preset: SynthPresetArg,
    /// Replaces the preset's frame count of every training sequence (more
    /// frames: more pose-jittered in-between poses of the same keyframes).
    pub train_frames: Option<usize>,
    /// Which training poses.
    pub train_poses: TrainPosesArg,
    /// Which skin.
    pub skin: SkinArg,
    /// Subjects in the root: the first with the given subject number and
    /// seed, each next one with both plus one.
    pub subjects: u32,
    /// How their shapes are drawn.
    pub population: PopulationArg,
}

impl Default for CaptureOptions {
    fn default() -> Self {
        Self {
            preset: SynthPresetArg::default(),
            train_frames: None,
            train_poses: TrainPosesArg::default(),
            skin: SkinArg::default(),
            subjects: 1,
            population: PopulationArg::default(),
        }
    }
}

/// Runs the studio with the bundled pose asset; one summary per subject.
pub fn run_synth(
    hand_model: &Path,
    out: &Path,
    subject: u32,
    seed: u64,
    options: &CaptureOptions,
) -> Result<Vec<SynthSummary>> {
    let library = PoseLibrary::bundled().context("bundled pose asset")?;
    let mut config = synth_config(
        hand_model,
        subject,
        seed,
        options.preset,
        options.train_frames,
        &library,
    )?;
    if options.train_poses == TrainPosesArg::All {
        config.train_sequences =
            all_pose_sequences(&library, options.train_frames.unwrap_or(ALL_POSES_FRAMES));
    }
    config.skin = options.skin.into();
    config.variation.population = options.population.into();
    synthesize_subjects(&config, options.subjects, &library, out)
        .with_context(|| format!("synthesise into {}", out.display()))
}

/// Every training pose of `library`, chained four to a sequence.
pub fn all_pose_sequences(library: &PoseLibrary, frames: usize) -> Vec<SequenceSpec> {
    library
        .training_poses
        .chunks(4)
        .enumerate()
        .map(|(i, poses)| {
            let keys: Vec<&str> = poses.iter().map(String::as_str).collect();
            SequenceSpec::new(&format!("train_poses_{i:02}"), &keys, frames)
        })
        .collect()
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

    #[test]
    fn all_poses_chain_every_training_pose_once() {
        let lib = PoseLibrary::bundled().unwrap();
        let seqs = all_pose_sequences(&lib, ALL_POSES_FRAMES);
        assert_eq!(seqs.len(), 10);
        let keys: Vec<&String> = seqs.iter().flat_map(|s| &s.keyframes).collect();
        assert_eq!(keys.len(), lib.training_poses.len());
        assert!(lib.training_poses.iter().all(|p| keys.contains(&p)));
        assert_eq!(seqs.iter().map(|s| s.frames).sum::<usize>(), 60);
    }
}
