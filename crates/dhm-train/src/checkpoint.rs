//! Checkpoints: `RUN/checkpoints/step_NNNNNNNN/{model.bpk, optimizer.bpk,
//! state.json}`, each directory written under a temporary name and renamed
//! into place (atomic), and `RUN/checkpoints/latest.json` naming the newest
//! (written atomically). A crash leaves the previous checkpoint intact.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use dhm_model::DeepHandMesh;
use dhm_model::io::write_atomic;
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

/// Writes a checkpoint of `model`, `optimizer` and `state` atomically.
pub fn save_checkpoint<M: Module>(
    run: &Path,
    model: &M,
    optimizer: &ModuleOptimizer,
    state: &TrainState,
) -> Result<PathBuf> {
    let final_dir = step_dir(run, state.step);
    let tmp = checkpoints_dir(run).join(format!(
        ".tmp_step_{:08}_{}",
        state.step,
        std::process::id()
    ));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("{}", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("{}", tmp.display()))?;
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
    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir).with_context(|| format!("{}", final_dir.display()))?;
    }
    std::fs::rename(&tmp, &final_dir)
        .with_context(|| format!("renaming {} to {}", tmp.display(), final_dir.display()))?;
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

/// Deletes all but the newest `keep` checkpoint directories of a run
/// (`keep == 0` keeps all; the one `latest.json` names is always kept).
/// Returns the deleted directories.
pub fn prune_checkpoints(run: &Path, keep: usize) -> Result<Vec<PathBuf>> {
    if keep == 0 {
        return Ok(Vec::new());
    }
    let dir = checkpoints_dir(run);
    let latest = latest_checkpoint(run)?;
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
    let mut removed = Vec::new();
    for (_, path) in steps.into_iter().skip(keep) {
        if latest.as_deref() == Some(path.as_path()) {
            continue;
        }
        std::fs::remove_dir_all(&path).with_context(|| format!("{}", path.display()))?;
        removed.push(path);
    }
    Ok(removed)
}

/// The newest checkpoint directory of a run, if any.
pub fn latest_checkpoint(run: &Path) -> Result<Option<PathBuf>> {
    let path = checkpoints_dir(run).join("latest.json");
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    let latest: Latest = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))?;
    let dir = checkpoints_dir(run).join(&latest.dir);
    anyhow::ensure!(
        dir.is_dir(),
        "{}: names `{}`, which does not exist",
        path.display(),
        latest.dir
    );
    Ok(Some(dir))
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
    module
        .try_load_file(&path)
        .map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))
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

    fn fake_checkpoint(run: &Path, step: u64) {
        let dir = step_dir(run, step);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("state.json"), "{}").unwrap();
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
        let run = std::env::temp_dir().join(format!("dhm-prune-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&run);
        for step in [100, 200, 300, 1000, 40] {
            fake_checkpoint(&run, step);
        }
        // Something else in the folder is left alone.
        std::fs::write(checkpoints_dir(&run).join("notes.txt"), "x").unwrap();
        // `latest.json` names step 200 (e.g. a resumed run rewrote it).
        let latest = Latest {
            step: 200,
            dir: "step_00000200".into(),
        };
        std::fs::write(
            checkpoints_dir(&run).join("latest.json"),
            serde_json::to_string(&latest).unwrap(),
        )
        .unwrap();
        assert!(prune_checkpoints(&run, 0).unwrap().is_empty());
        assert_eq!(steps_left(&run).len(), 5);
        let removed = prune_checkpoints(&run, 2).unwrap();
        assert_eq!(removed.len(), 2);
        assert_eq!(
            steps_left(&run),
            ["step_00000200", "step_00000300", "step_00001000"]
        );
        assert!(checkpoints_dir(&run).join("notes.txt").is_file());
        let _ = std::fs::remove_dir_all(&run);
    }
}
