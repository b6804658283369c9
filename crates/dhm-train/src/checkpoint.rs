//! Checkpoints: `RUN/checkpoints/step_NNNNNNNN/{model.bpk, optimizer.bpk,
//! state.json, checksums.json}`, each directory written under a temporary
//! name, flushed to disk and renamed into place (atomic), and
//! `RUN/checkpoints/latest.json` naming the newest (written atomically). A
//! crash leaves the previous checkpoint intact; a failed write (a full disk)
//! removes its temporary directory and says which file could not be written.
//!
//! `checksums.json` holds the length and CRC-32 of every other file, and
//! loading verifies them: [`find_checkpoint`] returns the newest *intact*
//! checkpoint and says which ones it skipped and why (a flipped byte, a
//! truncated file, a missing `latest.json`). Checkpoints written before the
//! checksums existed have no `checksums.json` and are accepted unverified.

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use dhm_model::DeepHandMesh;
use dhm_model::atomic::write_atomic;
use serde::{Deserialize, Serialize};

/// What is saved beside the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Steps completed (the next step to run).
    pub step: u64,
    /// Total steps of the run.
    pub total_steps: u64,
    /// Steps skipped by the NaN guard so far.
    pub skipped_steps: u64,
}

/// `RUN/checkpoints`.
pub fn checkpoints_dir(run: &Path) -> PathBuf {
    run.join("checkpoints")
}

fn step_dir(run: &Path, step: u64) -> PathBuf {
    checkpoints_dir(run).join(format!("step_{step:08}"))
}

#[derive(Serialize, Deserialize)]
struct Latest {
    step: u64,
    dir: String,
}

/// The files of a checkpoint that `checksums.json` covers.
pub const CHECKPOINT_FILES: [&str; 3] = ["model.bpk", "optimizer.bpk", "state.json"];

/// The checksum file of a checkpoint directory.
pub const CHECKSUM_FILE: &str = "checksums.json";

/// Length and CRC-32 of one checkpoint file.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
struct FileChecksum {
    file: String,
    bytes: u64,
    crc32: u32,
}

/// Length and CRC-32 of the file at `path`, read back from the disk.
fn checksum_of(path: &Path) -> std::io::Result<(u64, u32)> {
    let mut f = std::fs::File::open(path)?;
    let mut hasher = crc32fast::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        bytes += n as u64;
        hasher.update(&buf[..n]);
    }
    Ok((bytes, hasher.finalize()))
}

/// Flushes a written file (or directory) to the disk.
fn sync_path(path: &Path) -> std::io::Result<()> {
    std::fs::File::open(path)?.sync_all()
}

/// Writes a checkpoint of `model`, `optimizer` and `state` atomically.
/// On failure nothing of it is left behind and the error names the file.
pub fn save_checkpoint<M: Module>(
    run: &Path,
    model: &M,
    optimizer: &ModuleOptimizer,
    state: &TrainState,
) -> Result<PathBuf> {
    let tmp = checkpoints_dir(run).join(format!(
        ".tmp_step_{:08}_{}",
        state.step,
        std::process::id()
    ));
    let written = write_checkpoint_files(run, &tmp, model, optimizer, state);
    if written.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    written.with_context(|| {
        format!(
            "writing the checkpoint of step {} failed (the previous checkpoint is kept)",
            state.step
        )
    })
}

fn write_checkpoint_files<M: Module>(
    run: &Path,
    tmp: &Path,
    model: &M,
    optimizer: &ModuleOptimizer,
    state: &TrainState,
) -> Result<PathBuf> {
    let final_dir = step_dir(run, state.step);
    if tmp.exists() {
        std::fs::remove_dir_all(tmp).with_context(|| format!("{}", tmp.display()))?;
    }
    std::fs::create_dir_all(tmp).with_context(|| format!("{}", tmp.display()))?;
    // `valid()` syncs the BatchNorm running statistics (a RunningState
    // saves its last synced value) and drops the autodiff graph.
    model
        .valid()
        .into_record()
        .save(tmp.join("model.bpk"))
        .map_err(|e| anyhow::anyhow!("{}: {e:?}", tmp.join("model.bpk").display()))?;
    optimizer
        .save(tmp.join("optimizer.bpk"))
        .map_err(|e| anyhow::anyhow!("{}: {e:?}", tmp.join("optimizer.bpk").display()))?;
    write_atomic(
        &tmp.join("state.json"),
        serde_json::to_string_pretty(state)?.as_bytes(),
    )
    .with_context(|| format!("{}", tmp.join("state.json").display()))?;
    write_checksums(tmp)?;
    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir).with_context(|| format!("{}", final_dir.display()))?;
    }
    std::fs::rename(tmp, &final_dir)
        .with_context(|| format!("renaming {} to {}", tmp.display(), final_dir.display()))?;
    let _ = sync_path(&checkpoints_dir(run));
    let latest = Latest {
        step: state.step,
        dir: final_dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
    };
    let latest_path = checkpoints_dir(run).join("latest.json");
    write_atomic(
        &latest_path,
        serde_json::to_string_pretty(&latest)?.as_bytes(),
    )
    .with_context(|| format!("{}", latest_path.display()))?;
    Ok(final_dir)
}

/// Flushes the checkpoint files in `dir` and records their checksums in
/// `dir/checksums.json`.
fn write_checksums(dir: &Path) -> Result<()> {
    let mut sums = Vec::with_capacity(CHECKPOINT_FILES.len());
    for file in CHECKPOINT_FILES {
        let path = dir.join(file);
        sync_path(&path).with_context(|| format!("{}", path.display()))?;
        let (bytes, crc32) = checksum_of(&path).with_context(|| format!("{}", path.display()))?;
        sums.push(FileChecksum {
            file: file.to_string(),
            bytes,
            crc32,
        });
    }
    write_atomic(
        &dir.join(CHECKSUM_FILE),
        serde_json::to_string_pretty(&sums)?.as_bytes(),
    )
    .with_context(|| format!("{}", dir.join(CHECKSUM_FILE).display()))
}

/// Whether a checkpoint directory is whole: every file present and, where
/// `checksums.json` exists, of the recorded length and CRC-32. The error
/// says what is wrong.
pub fn verify_checkpoint(dir: &Path) -> std::result::Result<(), String> {
    for file in CHECKPOINT_FILES {
        if !dir.join(file).is_file() {
            return Err(format!("`{file}` is missing"));
        }
    }
    let sums_path = dir.join(CHECKSUM_FILE);
    if !sums_path.exists() {
        // Written before checksums existed: nothing to verify against.
        return Ok(());
    }
    let text = std::fs::read_to_string(&sums_path)
        .map_err(|e| format!("`{CHECKSUM_FILE}` cannot be read: {e}"))?;
    let sums: Vec<FileChecksum> = serde_json::from_str(&text).map_err(|e| {
        format!(
            "`{CHECKSUM_FILE}` line {} column {}: {e}",
            e.line(),
            e.column()
        )
    })?;
    for file in CHECKPOINT_FILES {
        let Some(sum) = sums.iter().find(|s| s.file == file) else {
            return Err(format!("`{CHECKSUM_FILE}` has no entry for `{file}`"));
        };
        let (bytes, crc32) =
            checksum_of(&dir.join(file)).map_err(|e| format!("`{file}` cannot be read: {e}"))?;
        if bytes != sum.bytes {
            return Err(format!(
                "`{file}` has {bytes} bytes, its checksum entry says {}",
                sum.bytes
            ));
        }
        if crc32 != sum.crc32 {
            return Err(format!(
                "`{file}` is corrupt: CRC-32 {crc32:08x}, expected {:08x}",
                sum.crc32
            ));
        }
    }
    Ok(())
}

/// A checkpoint [`find_checkpoint`] passed over, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkippedCheckpoint {
    /// The checkpoint directory (or `latest.json`).
    pub path: PathBuf,
    /// What is wrong with it.
    pub reason: String,
}

/// The result of [`find_checkpoint`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CheckpointSearch {
    /// The newest intact checkpoint directory, if any.
    pub found: Option<PathBuf>,
    /// What was passed over on the way, newest first.
    pub skipped: Vec<SkippedCheckpoint>,
}

/// The `step_N` checkpoint directories of a run, newest first.
fn step_dirs(run: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let dir = checkpoints_dir(run);
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut steps: Vec<(u64, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(&dir).with_context(|| format!("{}", dir.display()))? {
        let entry = entry.with_context(|| format!("{}", dir.display()))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let step = name
            .strip_prefix("step_")
            .and_then(|n| n.parse::<u64>().ok());
        if let (Some(step), true) = (step, entry.path().is_dir()) {
            steps.push((step, entry.path()));
        }
    }
    steps.sort_unstable_by_key(|(step, _)| std::cmp::Reverse(*step));
    Ok(steps)
}

/// The checkpoint `latest.json` names, or why it names none.
fn named_by_latest(run: &Path) -> std::result::Result<Option<PathBuf>, String> {
    let path = checkpoints_dir(run).join("latest.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| format!("cannot be read: {e}"))?;
    let latest: Latest = serde_json::from_str(&text)
        .map_err(|e| format!("line {} column {}: {e}", e.line(), e.column()))?;
    let dir = checkpoints_dir(run).join(&latest.dir);
    if latest.dir.contains(['/', '\\']) || !dir.is_dir() {
        return Err(format!("names `{}`, which does not exist", latest.dir));
    }
    Ok(Some(dir))
}

/// The newest intact checkpoint of a run: the one `latest.json` names when
/// it verifies, else the newest `step_N` directory that does. Everything
/// passed over is listed with its reason.
pub fn find_checkpoint(run: &Path) -> Result<CheckpointSearch> {
    let mut search = CheckpointSearch::default();
    let steps = step_dirs(run)?;
    let latest_path = checkpoints_dir(run).join("latest.json");
    let named = match named_by_latest(run) {
        Ok(named) => named,
        Err(reason) => {
            search.skipped.push(SkippedCheckpoint {
                path: latest_path.clone(),
                reason,
            });
            None
        }
    };
    if named.is_none() && !steps.is_empty() && !latest_path.exists() {
        search.skipped.push(SkippedCheckpoint {
            path: latest_path,
            reason: "is missing; looking for the newest intact checkpoint".into(),
        });
    }
    let candidates = named.iter().cloned().chain(
        steps
            .into_iter()
            .map(|(_, p)| p)
            .filter(|p| Some(p) != named.as_ref()),
    );
    for dir in candidates {
        match verify_checkpoint(&dir) {
            Ok(()) => {
                search.found = Some(dir);
                break;
            }
            Err(reason) => search.skipped.push(SkippedCheckpoint { path: dir, reason }),
        }
    }
    Ok(search)
}

/// [`find_checkpoint`], saying on standard error what it skipped.
pub fn latest_checkpoint(run: &Path) -> Result<Option<PathBuf>> {
    let search = find_checkpoint(run)?;
    for s in &search.skipped {
        eprintln!("checkpoint {}: {}: skipped", s.path.display(), s.reason);
    }
    if let (Some(found), false) = (&search.found, search.skipped.is_empty()) {
        eprintln!("using checkpoint {}", found.display());
    }
    Ok(search.found)
}

/// Removes what a killed process left half-written in `dir` and its
/// `checkpoints/`: temporary checkpoint directories (`.tmp_step_*`) and
/// temporary files of atomic writes (`.NAME.PID.N.tmp`). Only one process
/// trains a run, so none of them is in use. Returns what was removed.
pub fn remove_stale_temporaries(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    for d in [dir.to_path_buf(), checkpoints_dir(dir)] {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for entry in entries {
            let entry = entry.with_context(|| format!("{}", d.display()))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let path = entry.path();
            if name.starts_with(".tmp_step_") && path.is_dir() {
                std::fs::remove_dir_all(&path).with_context(|| format!("{}", path.display()))?;
                removed.push(path);
            } else if name.starts_with('.') && name.ends_with(".tmp") && path.is_file() {
                std::fs::remove_file(&path).with_context(|| format!("{}", path.display()))?;
                removed.push(path);
            }
        }
    }
    Ok(removed)
}

/// Whether a run holds any checkpoint, intact or not.
pub fn has_checkpoints(run: &Path) -> Result<bool> {
    Ok(checkpoints_dir(run).join("latest.json").exists() || !step_dirs(run)?.is_empty())
}

/// Deletes all but the newest `keep` checkpoint directories of a run
/// (`keep == 0` keeps all; the one `latest.json` names is always kept).
/// Returns the deleted directories.
pub fn prune_checkpoints(run: &Path, keep: usize) -> Result<Vec<PathBuf>> {
    if keep == 0 {
        return Ok(Vec::new());
    }
    let latest = named_by_latest(run).ok().flatten();
    let mut removed = Vec::new();
    for (_, path) in step_dirs(run)?.into_iter().skip(keep) {
        if latest.as_deref() == Some(path.as_path()) {
            continue;
        }
        std::fs::remove_dir_all(&path).with_context(|| format!("{}", path.display()))?;
        removed.push(path);
    }
    Ok(removed)
}

/// Reads a checkpoint's state.
pub fn read_state(dir: &Path) -> Result<TrainState> {
    let path = dir.join("state.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))
}

/// Loads the weights of a checkpoint into `model` (same architecture).
pub fn load_model(dir: &Path, model: DeepHandMesh) -> Result<DeepHandMesh> {
    load_module(dir, model)
}

/// Loads the weights of a checkpoint into any module of the saved
/// architecture (a [`DeepHandMesh`], or a staged run's
/// [`crate::staged::FitModel`]).
pub fn load_module<M: Module>(dir: &Path, module: M) -> Result<M> {
    let path = dir.join("model.bpk");
    module.try_load_file(&path).map_err(|e| {
        anyhow::anyhow!(
            "{}: {}",
            path.display(),
            describe_load_error(&format!("{e:?}"))
        )
    })
}

/// A load error in a few lines: Burn lists every tensor whose shape does not
/// match (hundreds for another encoder width); this keeps the count and the
/// first three and says what usually causes it.
fn describe_load_error(debug: &str) -> String {
    const SHOWN: usize = 3;
    let Some(start) = debug.find("Apply errors: [") else {
        return debug.to_string();
    };
    let list = &debug[start + "Apply errors: [".len()..];
    let list = list.rsplit_once(']').map_or(list, |(l, _)| l);
    let items: Vec<String> = list
        .split("\\\", \\\"")
        .map(|i| i.trim_matches(|c| c == '\\' || c == '"').to_string())
        .filter(|i| !i.is_empty())
        .collect();
    let mut out = format!(
        "{} tensors of the checkpoint do not fit this model (was the run's config.json changed?): {}",
        items.len(),
        items[..items.len().min(SHOWN)].join("; ")
    );
    if items.len() > SHOWN {
        out.push_str(&format!("; and {} more", items.len() - SHOWN));
    }
    out
}

/// Loads the optimizer state of a checkpoint.
pub fn load_optimizer(dir: &Path, optimizer: ModuleOptimizer) -> Result<ModuleOptimizer> {
    let path = dir.join("optimizer.bpk");
    optimizer
        .load(&path)
        .map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shape_mismatch_is_described_in_a_few_lines() {
        let debug = r#"Validation("Apply errors: [\"a.weight: shape mismatch, expected [32] but record has [16]\", \"b: x\", \"c: y\", \"d: z\", \"e: w\"]")"#;
        let d = describe_load_error(debug);
        assert_eq!(
            d,
            "5 tensors of the checkpoint do not fit this model (was the run's config.json changed?): \
             a.weight: shape mismatch, expected [32] but record has [16]; b: x; c: y; and 2 more"
        );
        assert_eq!(describe_load_error("Io(x)"), "Io(x)");
    }

    fn fake_checkpoint(run: &Path, step: u64) -> PathBuf {
        let dir = step_dir(run, step);
        std::fs::create_dir_all(&dir).unwrap();
        for (i, file) in CHECKPOINT_FILES.iter().enumerate() {
            let bytes: Vec<u8> = (0..1000 + i)
                .map(|k| (k * 7 + step as usize) as u8)
                .collect();
            std::fs::write(dir.join(file), bytes).unwrap();
        }
        write_checksums(&dir).unwrap();
        dir
    }

    fn write_latest(run: &Path, step: u64) {
        let latest = Latest {
            step,
            dir: format!("step_{step:08}"),
        };
        std::fs::write(
            checkpoints_dir(run).join("latest.json"),
            serde_json::to_string(&latest).unwrap(),
        )
        .unwrap();
    }

    fn flip_byte(path: &Path, at: usize) {
        let mut bytes = std::fs::read(path).unwrap();
        bytes[at] ^= 0x10;
        std::fs::write(path, bytes).unwrap();
    }

    #[test]
    fn a_corrupt_checkpoint_is_skipped_for_the_newest_intact_one() {
        let scratch = tempfile::tempdir().unwrap();
        let run = scratch.path().to_path_buf();
        assert_eq!(find_checkpoint(&run).unwrap(), CheckpointSearch::default());
        assert!(!has_checkpoints(&run).unwrap());
        let old = fake_checkpoint(&run, 100);
        let new = fake_checkpoint(&run, 200);
        write_latest(&run, 200);
        let s = find_checkpoint(&run).unwrap();
        assert_eq!(s.found.as_deref(), Some(new.as_path()));
        assert!(s.skipped.is_empty());
        // One flipped byte in the newest model file.
        flip_byte(&new.join("model.bpk"), 500);
        let s = find_checkpoint(&run).unwrap();
        assert_eq!(s.found.as_deref(), Some(old.as_path()));
        assert_eq!(s.skipped.len(), 1);
        assert_eq!(s.skipped[0].path, new);
        assert!(s.skipped[0].reason.contains("model.bpk"), "{:?}", s.skipped);
        assert!(s.skipped[0].reason.contains("corrupt"), "{:?}", s.skipped);
        // A truncated optimizer file.
        flip_byte(&new.join("model.bpk"), 500);
        let opt = new.join("optimizer.bpk");
        let bytes = std::fs::read(&opt).unwrap();
        std::fs::write(&opt, &bytes[..bytes.len() / 2]).unwrap();
        let e = verify_checkpoint(&new).unwrap_err();
        assert!(e.contains("optimizer.bpk") && e.contains("bytes"), "{e}");
        std::fs::write(&opt, &bytes).unwrap();
        assert_eq!(verify_checkpoint(&new), Ok(()));
        // A missing state file.
        std::fs::remove_file(old.join("state.json")).unwrap();
        assert!(verify_checkpoint(&old).unwrap_err().contains("state.json"));
        // No latest.json: the newest intact step, with a note.
        std::fs::remove_file(checkpoints_dir(&run).join("latest.json")).unwrap();
        let s = find_checkpoint(&run).unwrap();
        assert_eq!(s.found.as_deref(), Some(new.as_path()));
        assert!(s.skipped[0].reason.contains("missing"), "{:?}", s.skipped);
        assert!(has_checkpoints(&run).unwrap());
        // latest.json naming something that is not there, or unparsable.
        write_latest(&run, 300);
        let s = find_checkpoint(&run).unwrap();
        assert_eq!(s.found.as_deref(), Some(new.as_path()));
        assert!(
            s.skipped[0].reason.contains("does not exist"),
            "{:?}",
            s.skipped
        );
        std::fs::write(checkpoints_dir(&run).join("latest.json"), "{\"step\": ").unwrap();
        let s = find_checkpoint(&run).unwrap();
        assert_eq!(s.found.as_deref(), Some(new.as_path()));
        assert!(s.skipped[0].reason.contains("line 1"), "{:?}", s.skipped);
        // A corrupt checksum file is itself a reason.
        std::fs::write(new.join(CHECKSUM_FILE), "[{").unwrap();
        assert!(verify_checkpoint(&new).unwrap_err().contains(CHECKSUM_FILE));
        // Every checkpoint broken: none found, all listed.
        let s = find_checkpoint(&run).unwrap();
        assert_eq!(s.found, None);
        assert_eq!(s.skipped.len(), 3);
        // A checkpoint from before the checksums: accepted unverified.
        std::fs::remove_file(new.join(CHECKSUM_FILE)).unwrap();
        assert_eq!(verify_checkpoint(&new), Ok(()));
    }

    fn steps_left(run: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(checkpoints_dir(run))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("step_"))
            .collect();
        names.sort();
        names
    }

    #[test]
    fn pruning_keeps_the_newest_and_the_latest() {
        let scratch = tempfile::tempdir().unwrap();
        let run = scratch.path().to_path_buf();
        for step in [100, 200, 300, 1000, 40] {
            fake_checkpoint(&run, step);
        }
        // Something else in the folder is left alone.
        std::fs::write(checkpoints_dir(&run).join("notes.txt"), "x").unwrap();
        // `latest.json` names step 200 (e.g. a resumed run rewrote it).
        write_latest(&run, 200);
        assert!(prune_checkpoints(&run, 0).unwrap().is_empty());
        assert_eq!(steps_left(&run).len(), 5);
        let removed = prune_checkpoints(&run, 2).unwrap();
        assert_eq!(removed.len(), 2);
        assert_eq!(
            steps_left(&run),
            ["step_00000200", "step_00000300", "step_00001000"]
        );
        assert!(checkpoints_dir(&run).join("notes.txt").is_file());
    }
}
