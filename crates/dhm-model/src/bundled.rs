//! The bundled templates (`assets/hand_model`, `assets/hand_model_low`),
//! embedded in every binary that links this crate, so that an installed
//! `dhm` works after its source is gone and a run folder copied to another
//! machine still finds its template.
//!
//! [`BundledHandModel::dir`] is the source checkout's folder where it
//! exists (a workspace build), and otherwise a copy of the embedded files
//! written once into the user's cache directory (`$DHM_CACHE_DIR`, else
//! `$XDG_CACHE_HOME/dhm`, else `$HOME/.cache/dhm`, else the temporary
//! directory), under a name holding their checksum.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// One of the bundled templates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BundledHandModel {
    /// `assets/hand_model`: the high-resolution template (12,553 vertices).
    HandModel,
    /// `assets/hand_model_low`: the low-resolution template (792 vertices).
    HandModelLow,
}

macro_rules! embedded {
    ($dir:literal) => {
        [
            (
                "hand.obj",
                include_bytes!(concat!("../../../assets/", $dir, "/hand.obj")).as_slice(),
            ),
            (
                "skeleton.txt",
                include_bytes!(concat!("../../../assets/", $dir, "/skeleton.txt")).as_slice(),
            ),
            (
                "skinning_weight.txt",
                include_bytes!(concat!("../../../assets/", $dir, "/skinning_weight.txt"))
                    .as_slice(),
            ),
            (
                "local_pose.txt",
                include_bytes!(concat!("../../../assets/", $dir, "/local_pose.txt")).as_slice(),
            ),
            (
                "global_pose.txt",
                include_bytes!(concat!("../../../assets/", $dir, "/global_pose.txt")).as_slice(),
            ),
            (
                "global_pose_inv.txt",
                include_bytes!(concat!("../../../assets/", $dir, "/global_pose_inv.txt"))
                    .as_slice(),
            ),
            (
                "README.md",
                include_bytes!(concat!("../../../assets/", $dir, "/README.md")).as_slice(),
            ),
        ]
    };
}

const HAND_MODEL: [(&str, &[u8]); 7] = embedded!("hand_model");
const HAND_MODEL_LOW: [(&str, &[u8]); 7] = embedded!("hand_model_low");

impl BundledHandModel {
    /// Both, high resolution first.
    pub const ALL: [Self; 2] = [Self::HandModel, Self::HandModelLow];

    /// The folder name under `assets/`.
    pub fn name(self) -> &'static str {
        match self {
            Self::HandModel => "hand_model",
            Self::HandModelLow => "hand_model_low",
        }
    }

    /// The embedded files: name and bytes.
    pub fn files(self) -> &'static [(&'static str, &'static [u8])] {
        match self {
            Self::HandModel => &HAND_MODEL,
            Self::HandModelLow => &HAND_MODEL_LOW,
        }
    }

    /// The folder in the source checkout this binary was built from.
    pub fn source_dir(self) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../assets")
            .join(self.name())
    }

    /// A folder holding this template: the source checkout's when it is
    /// there, else the embedded copy in the cache (written on first use).
    /// Falls back to the source path (whose loading then fails with a
    /// clear error) only when no cache folder can be written.
    pub fn dir(self) -> PathBuf {
        let source = self.source_dir();
        if source.join("hand.obj").is_file() {
            return source;
        }
        self.cached_copy().unwrap_or(source)
    }

    /// The embedded files written into the cache folder (once).
    pub fn cached_copy(self) -> std::io::Result<PathBuf> {
        self.cached_copy_in(&cache_root())
    }

    /// Where [`Self::cached_copy_in`] puts the copy under `root`: a folder
    /// named by the checksum of the embedded files.
    pub fn cached_dir_in(self, root: &Path) -> PathBuf {
        let mut hasher = crc32fast::Hasher::new();
        for (name, bytes) in self.files() {
            hasher.update(name.as_bytes());
            hasher.update(bytes);
        }
        root.join(format!("bundled-{:08x}", hasher.finalize()))
            .join(self.name())
    }

    /// The embedded files written under `root` unless already there.
    pub fn cached_copy_in(self, root: &Path) -> std::io::Result<PathBuf> {
        let dir = self.cached_dir_in(root);
        let complete = self.files().iter().all(|(name, bytes)| {
            std::fs::metadata(dir.join(name)).is_ok_and(|m| m.len() == bytes.len() as u64)
        });
        if !complete {
            for (name, bytes) in self.files() {
                crate::atomic::write_atomic(&dir.join(name), bytes)?;
            }
        }
        Ok(dir)
    }

    /// The bundled template a path names: its source folder or its cached
    /// copy, or any `.../assets/hand_model[_low]` or
    /// `.../bundled-*/hand_model[_low]` folder that does not exist here (a
    /// run made from another checkout, an installed binary, or another
    /// machine).
    pub fn of_path(path: &Path) -> Option<Self> {
        let same = |a: &Path, b: &Path| {
            a == b
                || matches!(
                    (a.canonicalize(), b.canonicalize()),
                    (Ok(x), Ok(y)) if x == y
                )
        };
        Self::ALL.into_iter().find(|b| {
            same(path, &b.source_dir())
                || same(path, &b.cached_dir_in(&cache_root()))
                || (!path.exists()
                    && path.file_name().is_some_and(|n| n == b.name())
                    && path
                        .parent()
                        .and_then(Path::file_name)
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n == "assets" || n.starts_with("bundled-")))
        })
    }
}

/// Where embedded copies are written.
fn cache_root() -> PathBuf {
    let env = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    env("DHM_CACHE_DIR")
        .or_else(|| env("XDG_CACHE_HOME").map(|d| d.join("dhm")))
        .or_else(|| env("HOME").map(|d| d.join(".cache").join("dhm")))
        .unwrap_or_else(|| std::env::temp_dir().join("dhm-cache"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HandModel;

    #[test]
    fn the_embedded_copy_equals_the_source_and_loads() {
        let scratch = tempfile::tempdir().unwrap();
        let cache = scratch.path().to_path_buf();
        for b in BundledHandModel::ALL {
            let copy = b.cached_copy_in(&cache).unwrap();
            assert_eq!(copy, b.cached_dir_in(&cache));
            for (name, bytes) in b.files() {
                assert_eq!(
                    &std::fs::read(copy.join(name)).unwrap()[..],
                    *bytes,
                    "{name}"
                );
                assert_eq!(
                    &std::fs::read(b.source_dir().join(name)).unwrap()[..],
                    *bytes
                );
            }
            // A second call finds it complete; a truncated file is rewritten.
            std::fs::write(copy.join("hand.obj"), b"v 0 0 0\n").unwrap();
            b.cached_copy_in(&cache).unwrap();
            let from_copy = HandModel::load(&copy).unwrap();
            let from_source = HandModel::load(&b.source_dir()).unwrap();
            assert_eq!(from_copy.files(), from_source.files());
            assert_eq!(BundledHandModel::of_path(&b.source_dir()), Some(b));
            assert_eq!(BundledHandModel::of_path(&b.dir()), Some(b));
            // A run made from another checkout names a folder that is not here.
            for parent in [
                "/nowhere/checkout/assets",
                "/home/x/.cache/dhm/bundled-0badf00d",
            ] {
                let elsewhere = Path::new(parent).join(b.name());
                assert_eq!(BundledHandModel::of_path(&elsewhere), Some(b));
            }
        }
        assert_eq!(
            BundledHandModel::of_path(Path::new("/nowhere/my_hand")),
            None
        );
    }
}
