//! `cargo xtask`: developer and user workflows of the DeepHandMesh workspace.

mod ablations;
mod ci;
mod cross_identity;
mod device_kit;
mod general;
mod import_hand;
mod train;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Developer and user workflows (`cargo xtask <command>`).
#[derive(Debug, Parser)]
#[command(name = "xtask", about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The workflows.
#[derive(Debug, Subcommand)]
enum Command {
    /// Import the WebXR generic hand (GLB) into the reference hand-model
    /// format: writes `<out>/hand_model/` (Loop-subdivided and decimated,
    /// 12.5k vertices)
    /// and `<out>/hand_model_low/` (the welded original mesh).
    ImportHand(import_hand::ImportHandArgs),
    /// The test command of the README and CI: `cargo fmt --check`, every test
    /// of the workspace on the CPU backend, and the wgpu backend (a smoke test
    /// on a software Vulkan driver when one is installed, else a compile check).
    Ci(ci::CiArgs),
    /// The main job: generate the default synthetic capture if absent, train
    /// the full model and the LBS-only baseline, evaluate both on the
    /// held-out test gestures, write `OUT/report.json` and print the table.
    Train(train::TrainArgs),
    /// The paper's ablations, trained: the default preset's full model with
    /// one loss or corrective changed per row, over training seeds; writes
    /// `OUT/ablations.md` and `OUT/ablations.json` (rows already done are
    /// skipped, so it resumes).
    Ablations(ablations::AblationArgs),
    /// The general-images experiment over seeds: from the main job's run,
    /// RHD-layout datasets of random people and of the trained subject, a
    /// new encoder on each under the frozen trained decoder and under the
    /// template, evaluated; writes `OUT/general.md` and `OUT/general.json`
    /// (finished runs are skipped, so it resumes).
    General(general::GeneralArgs),
    /// Build what `xtask/device/check.sh` needs on a GPU machine without
    /// network or toolchain: the `dhm` binary with wgpu (stripped, xz) and
    /// the Vulkan/GL loader packages, in `.device-kit/`.
    DeviceKit(device_kit::DeviceKitArgs),
    /// The cross-identity experiment: a capture of several subjects, one
    /// decoder with learned identity codes on the first ones, each held-out
    /// subject's code fitted from 1, 5 and 20 frames, a personalised model
    /// per held-out subject; writes `OUT/cross_identity.md` and `.json` and
    /// `OUT/identity_space.png` (finished steps are skipped, so it resumes).
    CrossIdentity(cross_identity::CrossIdentityArgs),
}

fn main() -> Result<()> {
    dhm_train::alloc::tune_allocator_for_tensors();
    match Cli::parse().command {
        Command::ImportHand(args) => import_hand::run(&args),
        Command::Ci(args) => ci::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Ablations(args) => ablations::run(&args),
        Command::CrossIdentity(args) => cross_identity::run(&args),
        Command::General(args) => general::run(&args),
        Command::DeviceKit(args) => device_kit::run(&args),
    }
}
