//! `cargo xtask ci`: the project's test command (README, `.ci/run`).

use std::process::Command;

use anyhow::{Result, bail};

/// Options of `cargo xtask ci`.
#[derive(Debug, clap::Args)]
pub struct CiArgs {
    /// Skip the wgpu build (compile check, and the lavapipe smoke test when a
    /// Vulkan driver is installed).
    #[arg(long)]
    pub skip_wgpu: bool,
}

fn cargo(args: &[&str], envs: &[(&str, &str)]) -> Result<()> {
    eprintln!("xtask ci: cargo {}", args.join(" "));
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    cmd.args(args);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let status = cmd.status()?;
    if !status.success() {
        bail!("`cargo {}` failed with {status}", args.join(" "));
    }
    Ok(())
}

/// A Vulkan ICD (e.g. Mesa's lavapipe) is installed.
fn vulkan_driver_present() -> bool {
    ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"]
        .iter()
        .any(|d| {
            std::fs::read_dir(d)
                .map(|mut r| r.next().is_some())
                .unwrap_or(false)
        })
}

/// Runs formatting check, all tests on the CPU backend, and the wgpu build.
pub fn run(args: &CiArgs) -> Result<()> {
    cargo(&["fmt", "--all", "--", "--check"], &[])?;
    cargo(&["test", "--workspace"], &[])?;
    if args.skip_wgpu {
        eprintln!("xtask ci: wgpu skipped (--skip-wgpu)");
        return Ok(());
    }
    if vulkan_driver_present() {
        cargo(
            &[
                "test",
                "-p",
                "dhm-tests",
                "--features",
                "wgpu",
                "--test",
                "wgpu_smoke",
            ],
            &[("CUBECL_AUTOTUNE_LEVEL", "minimal")],
        )
    } else {
        eprintln!("xtask ci: no Vulkan driver found; wgpu is compile-checked only");
        cargo(
            &[
                "check",
                "-p",
                "dhm-train",
                "--no-default-features",
                "--features",
                "wgpu",
                "--all-targets",
            ],
            &[],
        )
    }
}
