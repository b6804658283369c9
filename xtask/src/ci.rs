//! `cargo xtask ci`: the project's test command (README, `.ci/run`).

use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};

/// Options of `cargo xtask ci`.
#[derive(Debug, clap::Args)]
pub struct CiArgs {
    /// Skip the GPU backend's compile gate (`cargo check` of every target
    /// with the `wgpu` feature).
    #[arg(long)]
    pub skip_gpu: bool,
    /// Also build the wgpu smoke test and run it on a software Vulkan
    /// driver (Mesa lavapipe) when one is installed: a second full build of
    /// Burn (tens of minutes on 2 cores); the run is reported, not gating.
    #[arg(long)]
    pub wgpu_smoke: bool,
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

/// Runs cargo with its output captured and echoed line by line behind a
/// `wgpu-smoke> ` prefix (so its result lines are not read as the run's
/// closing lines), killed after `limit`. Returns whether it succeeded.
fn reported_run(args: &[&str], envs: &[(&str, &str)], limit: Duration) -> Result<bool> {
    eprintln!("xtask ci: cargo {} (reported, not gating)", args.join(" "));
    let dir = std::env::temp_dir().join(format!("xtask-ci-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let log = dir.join("wgpu-smoke.log");
    let file = std::fs::File::create(&log)?;
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    cmd.args(args).stdout(file.try_clone()?).stderr(file);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn()?;
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break Some(status);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    for line in std::fs::read_to_string(&log).unwrap_or_default().lines() {
        eprintln!("wgpu-smoke> {line}");
    }
    let _ = std::fs::remove_dir_all(&dir);
    match status {
        Some(s) => Ok(s.success()),
        None => bail!("timed out after {} s", limit.as_secs()),
    }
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

/// Runs the formatting check, all tests on the CPU backend, the compile
/// gate of the wgpu backend, and (with `--wgpu-smoke`) the wgpu smoke test.
pub fn run(args: &CiArgs) -> Result<()> {
    cargo(&["fmt", "--all", "--", "--check"], &[])?;
    cargo(&["test", "--workspace"], &[])?;
    if args.skip_gpu {
        eprintln!("xtask ci: GPU backends skipped (--skip-gpu)");
    } else {
        // Every target type-checks with the wgpu backend (no code is
        // generated: a second full build of Burn would double CI's time).
        // The `cuda` feature is not checked: burn-cuda's build script
        // downloads an LLVM bundle, which needs network access.
        cargo(
            &[
                "check",
                "-p",
                "dhm-tests",
                "-p",
                "dhm-train",
                "--all-targets",
                "--features",
                "dhm-tests/wgpu",
            ],
            &[],
        )?;
    }
    if !args.wgpu_smoke {
        return Ok(());
    }
    let smoke = [
        "test",
        "-p",
        "dhm-tests",
        "--features",
        "wgpu",
        "--test",
        "wgpu_smoke",
    ];
    cargo(&[&smoke[..], &["--no-run"]].concat(), &[])?;
    // Running it on a software Vulkan driver is reported loudly but does not
    // gate: lavapipe's results are for correctness, not speed.
    if vulkan_driver_present() {
        match reported_run(
            &smoke,
            &[("CUBECL_AUTOTUNE_LEVEL", "minimal")],
            Duration::from_secs(600),
        ) {
            Ok(true) => eprintln!("xtask ci: wgpu smoke test passed on the software Vulkan driver"),
            Ok(false) => eprintln!(
                "xtask ci: WARNING: the wgpu smoke test FAILED on the software Vulkan driver"
            ),
            Err(e) => eprintln!("xtask ci: WARNING: the wgpu smoke test could not run: {e:#}"),
        }
    } else {
        eprintln!(
            "xtask ci: WARNING: no Vulkan driver found; the wgpu smoke test was built but not run"
        );
    }
    Ok(())
}
