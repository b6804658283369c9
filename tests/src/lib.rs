//! Cross-crate tests live in tests/tests/; this library holds what several
//! of them share: a tiny synthetic capture and a run config sized for it.

use std::path::Path;

use dhm_data::synth::{PoseLibrary, SequenceSpec, SynthConfig, synthesize};
use dhm_data::{crop::ImageSize, krt::KrtReadConfig};
use dhm_model::{HandModel, bundled_low_res_hand_model_dir};
use dhm_train::run_config::{
    DataConfig, ModelVariant, RunConfig, Schedule, ScheduleArg, TrainOverrides, TrainPreset,
};

/// Synthesises a tiny capture into `root`: subject 1, 3 cameras at
/// 167 x 256, 9 training samples (`train_mix`) and a 2-gesture test split.
pub fn tiny_capture(root: &Path) {
    let lib = PoseLibrary::bundled().expect("the bundled pose library loads");
    let c = SynthConfig::small(
        1,
        21,
        3,
        vec![SequenceSpec::new(
            "train_mix",
            &["neutral_relaxed", "fist"],
            3,
        )],
        vec![SequenceSpec::new(
            "test_wave",
            &["five_spread", "wave_index"],
            2,
        )],
    );
    synthesize(&c, &lib, root).expect("the tiny capture synthesises");
}

/// [`tiny_capture`] with the textured skin and per-camera responses.
pub fn tiny_textured_capture(root: &Path) {
    let lib = PoseLibrary::bundled().expect("the bundled pose library loads");
    let mut c = SynthConfig::small(
        1,
        21,
        3,
        vec![SequenceSpec::new(
            "train_mix",
            &["neutral_relaxed", "fist"],
            3,
        )],
        vec![SequenceSpec::new(
            "test_wave",
            &["five_spread", "wave_index"],
            2,
        )],
    );
    c.skin = dhm_data::synth::SkinLook::Textured;
    synthesize(&c, &lib, root).expect("the tiny textured capture synthesises");
}

/// The default preset shrunk for [`tiny_capture`]: the low-resolution
/// template, 64 x 64 crops, 2 views of 48 x 48, batch 2, `epochs` epochs,
/// the first of them encoder-only, a checkpoint every 3 steps.
pub fn tiny_config(root: &Path, variant: ModelVariant, epochs: u64) -> RunConfig {
    let hm = bundled_low_res_hand_model_dir();
    let nv = HandModel::load(&hm)
        .expect("the low-resolution hand model loads")
        .rig_data()
        .template_vertices
        .len();
    let data = DataConfig {
        root: root.to_path_buf(),
        subject: 1,
        split_file: None,
        krt: KrtReadConfig {
            image_width: 167,
            image_height: 256,
            ..KrtReadConfig::default()
        },
    };
    // The paper's end-to-end schedule (the staged one has `tiny_staged_config`).
    let mut c = RunConfig::preset(TrainPreset::Default, variant, data, hm, nv).with_overrides(
        &TrainOverrides {
            schedule: Some(ScheduleArg::EndToEnd),
            ..TrainOverrides::default()
        },
    );
    c.examples.input = ImageSize {
        width: 64,
        height: 64,
    };
    c.examples.render = ImageSize {
        width: 48,
        height: 48,
    };
    c.examples.views = 2;
    c.optim.batch_size = 2;
    c.optim.epochs = epochs;
    c.optim.decoder_warmup_epochs = 1;
    c.checkpoint_every = 3;
    c
}

/// [`tiny_config`] of the full model with the staged schedule, sized like
/// it: 4 IK steps, 5 model-building steps of 2 frames, then `epochs` of the
/// encoder.
pub fn tiny_staged_config(root: &Path, epochs: u64) -> RunConfig {
    let mut c = tiny_config(root, ModelVariant::Full, epochs).with_overrides(&TrainOverrides {
        schedule: Some(ScheduleArg::Staged),
        ..TrainOverrides::default()
    });
    c.optim.decoder_warmup_epochs = 0;
    if let Schedule::Staged(st) = &mut c.schedule {
        st.ik_steps = 4;
        st.fit_steps = 5;
        st.fit_batch_frames = 2;
        st.fit_views = 2;
        st.fit_lr_milestones = vec![3];
    }
    c
}

/// How the end-to-end tests drive `dhm train`: the CPU backend, no
/// progress bar.
pub fn cpu_train_options(
    resume: bool,
    stop_after: Option<u64>,
) -> dhm_train::train_cmd::TrainOptions {
    dhm_train::train_cmd::TrainOptions {
        backend: dhm_train::backend::BackendKind::Cpu,
        resume,
        stop_after,
        progress: false,
    }
}
