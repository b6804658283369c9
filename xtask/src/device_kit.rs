//! `cargo xtask device-kit`: what a GPU machine without network or Rust
//! toolchain needs to run `xtask/device/check.sh` (the real-GPU check of
//! the wgpu backend: a whole default `dhm train` + `dhm eval`, and the paper
//! preset's step time).
//!
//! The kit folder (default `.device-kit/`, ignored by git) holds:
//! - `dhm.xz`: the `dhm` binary built here with the `wgpu` feature (dev
//!   profile, the one the tests and `cargo xtask train` use), stripped and
//!   xz-compressed so that it travels well inside a 64 MiB working tree;
//! - `*.deb`: the Vulkan and GL loader packages (`libvulkan1`, `libegl1`,
//!   `libglvnd0`, ...), for a machine whose image has only the vendor
//!   driver; the check unpacks them only where no `libvulkan.so.1` is found.
//!   Downloading them needs Debian's package archive; without it the kit is
//!   still written and the step says so.
//!
//! The binary runs on x86-64 Linux with glibc 2.35 or newer.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail, ensure};
use clap::Args;

/// Arguments of `cargo xtask device-kit`.
#[derive(Debug, Args)]
pub struct DeviceKitArgs {
    /// Kit folder (created; its old contents are replaced).
    #[arg(long, default_value = ".device-kit")]
    pub out: PathBuf,
    /// Skip downloading the Vulkan/GL loader packages.
    #[arg(long)]
    pub no_loaders: bool,
}

/// The loader packages the check may need on a bare GPU image.
const LOADER_PACKAGES: [&str; 7] = [
    "libvulkan1",
    "libegl1",
    "libglvnd0",
    "libopengl0",
    "libgl1",
    "libglx0",
    "libgles2",
];

fn run_checked(cmd: &mut Command) -> Result<()> {
    eprintln!("xtask device-kit: {cmd:?}");
    let status = cmd
        .status()
        .with_context(|| format!("could not start {cmd:?}"))?;
    ensure!(status.success(), "{cmd:?} failed with {status}");
    Ok(())
}

/// Builds the kit.
pub fn run(args: &DeviceKitArgs) -> Result<()> {
    let out = &args.out;
    if out.exists() {
        fs::remove_dir_all(out).with_context(|| format!("{}: could not clear", out.display()))?;
    }
    fs::create_dir_all(out).with_context(|| format!("{}: could not create", out.display()))?;

    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    run_checked(
        Command::new(&cargo)
            .arg("build")
            .args(crate::train::DHM_WITH_WGPU),
    )?;
    let built = workspace_root().join("target/debug/dhm");
    ensure!(built.is_file(), "{}: not built", built.display());
    let staged = out.join("dhm");
    fs::copy(&built, &staged)
        .with_context(|| format!("copy {} -> {}", built.display(), staged.display()))?;
    // Strip where the tool exists (line tables are most of the binary).
    if Command::new("strip").arg(&staged).status().is_err() {
        eprintln!("xtask device-kit: no `strip`; the binary keeps its line tables");
    }
    run_checked(Command::new("xz").args(["-T0", "-6", "-f"]).arg(&staged))?;
    let packed = out.join("dhm.xz");
    ensure!(packed.is_file(), "{}: xz wrote nothing", packed.display());

    if !args.no_loaders
        && let Err(e) = download_loaders(out)
    {
        eprintln!(
            "xtask device-kit: loader packages not downloaded ({e:#}); the check needs a \
             Vulkan loader on the GPU machine then"
        );
    }
    let size: u64 = fs::read_dir(out)?
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();
    println!(
        "device kit in {} ({:.1} MiB). On the GPU machine, with `{}` carried, run from the \
         repository root: bash xtask/device/check.sh",
        out.display(),
        size as f64 / (1024.0 * 1024.0),
        out.display()
    );
    if size > 48 * 1024 * 1024 {
        bail!(
            "{}: {size} bytes, too large to travel beside the working tree",
            out.display()
        );
    }
    Ok(())
}

/// `apt-get download` of [`LOADER_PACKAGES`] for amd64, with package lists
/// in a scratch folder (the machine's own apt state is left alone).
fn download_loaders(out: &Path) -> Result<()> {
    let lists = std::env::temp_dir().join("dhm-device-kit-apt");
    fs::create_dir_all(lists.join("partial"))?;
    let opts = [
        "-oAPT::Architecture=amd64".to_string(),
        "-oAPT::Architectures=amd64".to_string(),
        format!("-oDir::State::Lists={}", lists.display()),
    ];
    run_checked(Command::new("apt-get").args(&opts).arg("update"))?;
    run_checked(
        Command::new("apt-get")
            .args(&opts)
            .arg("download")
            .args(LOADER_PACKAGES)
            .current_dir(out),
    )
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask sits in the workspace root")
        .to_path_buf()
}
