//! The content-hash cache around a run: the data files' cached sha256, the stage locks, `<stage>/latest` and
//! finished stages' records.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::{PipelineError, StageRecord, io_err};
use crate::artifact;
use crate::training::CheckpointState;

/// sha256 of a data file, cached by (path, size, mtime) in `cache` so that a rerun does not reread it.
pub(super) fn input_sha256(file: &Path, cache: &Path) -> Result<String, PipelineError> {
    let md = std::fs::metadata(file).map_err(io_err(file))?;
    let mtime = md
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    let key = std::fs::canonicalize(file)
        .unwrap_or_else(|_| file.to_path_buf())
        .display()
        .to_string();
    let mut entries: BTreeMap<String, (u64, u64, String)> = std::fs::read(cache)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    if let Some((len, mt, sha)) = entries.get(&key)
        && *len == md.len()
        && *mt == mtime
    {
        return Ok(sha.clone());
    }
    let sha = artifact::file_sha256(file)?;
    entries.insert(key, (md.len(), mtime, sha.clone()));
    if let Some(dir) = cache.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let text = serde_json::to_string_pretty(&entries).expect("cache serialises");
    artifact::write_atomic(cache, text.as_bytes())?;
    Ok(sha)
}

/// `ARTIFACTS/<file>/.locks/<stage>-<hash>.lock`: one builder per stage instance, however many runs and sweeps
/// work on the tree (on this host or, through the shared filesystem's locks, another), held as an exclusive
/// `flock` on the file, which names the holder (host and pid) for the message. The kernel (or the file server,
/// once the holder's host is gone) releases the lock when its holder ends, however it ends, so a lock file a
/// killed job left behind is no lock and the next builder takes it over.
pub(super) struct StageLock {
    path: PathBuf,
    /// Holds the lock while open.
    _file: std::fs::File,
}

impl StageLock {
    /// Take the lock of `stage`'s instance `hash` under `root`, waiting while another process holds it
    /// (`waiting` is told who, once).
    pub(super) fn take(
        root: &Path,
        stage: &str,
        hash: &str,
        waiting: &dyn Fn(&str),
    ) -> Result<Self, PipelineError> {
        use std::io::Write;
        use std::os::unix::fs::MetadataExt;
        let dir = root.join(".locks");
        std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let path = dir.join(format!("{stage}-{hash}.lock"));
        loop {
            let mut f = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(io_err(&path))?;
            match f.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let holder = std::fs::read_to_string(&path).unwrap_or_default();
                    let holder = holder.trim();
                    waiting(&format!(
                        "{stage} {hash} is being built by {}; waiting for it",
                        if holder.is_empty() {
                            "another process"
                        } else {
                            holder
                        }
                    ));
                    f.lock().map_err(io_err(&path))?;
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(io_err(&path)(e)),
            }
            // the holder before us may have removed the file between our open and our lock: lock the new one
            let same = match (f.metadata(), std::fs::metadata(&path)) {
                (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
                _ => false,
            };
            if !same {
                continue;
            }
            let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
            f.set_len(0)
                .and_then(|_| writeln!(f, "pid {} on {}", std::process::id(), host.trim()))
                .map_err(io_err(&path))?;
            return Ok(Self { path, _file: f });
        }
    }
}

impl Drop for StageLock {
    fn drop(&mut self) {
        // removed while still held, so that no other builder can lock this file once it is gone
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Point `<stage>/latest` at `hash` (a relative symlink, replaced atomically).
pub(super) fn set_latest(stage_dir: &Path, hash: &str) -> Result<(), PipelineError> {
    let link = stage_dir.join("latest");
    if std::fs::read_link(&link).is_ok_and(|t| t == Path::new(hash)) {
        return Ok(());
    }
    let tmp = stage_dir.join(format!(".latest.{}", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(hash, &tmp).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, &link).map_err(io_err(&link))
}

pub(super) fn read_record(dir: &Path) -> Option<StageRecord> {
    serde_json::from_slice(&std::fs::read(dir.join("stage.json")).ok()?).ok()
}

/// Link (or copy) `src` to `dst`.
pub(super) fn link_or_copy(src: &Path, dst: &Path) -> Result<(), PipelineError> {
    let _ = std::fs::remove_file(dst);
    if std::fs::hard_link(src, dst).is_err() {
        std::fs::copy(src, dst).map_err(io_err(dst))?;
    }
    Ok(())
}

/// A finished training run to continue from: its stage hash and the step of the checkpoint taken.
#[derive(Debug)]
pub(super) struct Continued {
    pub hash: String,
    pub step: u64,
}

/// Start a training stage that has no checkpoint yet from a finished run of the same stage that trained fewer
/// steps on the same inputs with otherwise the same settings (a budget sweep's shorter run). Resuming with more
/// steps is exact, so the stage still ends with the bytes of an uninterrupted run; only checkpoints at a step where
/// an uninterrupted run also logs (and validates) are taken, so its metrics rows match too. Links that run's
/// newest such checkpoint into `partial` and says which it was; `None` when there is no such run.
pub(super) fn continue_shorter_run(
    stage_dir: &Path,
    rec: &StageRecord,
    partial: &Path,
) -> Result<Option<Continued>, PipelineError> {
    use serde_json::Value;
    if crate::training::latest_checkpoint(partial).is_some() {
        return Ok(None);
    }
    let steps = |c: &Value| c.get("steps").and_then(Value::as_u64);
    let Some(target) = steps(&rec.config) else {
        return Ok(None);
    };
    let without_steps = |c: &Value| {
        let mut c = c.clone();
        if let Some(o) = c.as_object_mut() {
            o.remove("steps");
        }
        c
    };
    let want = without_steps(&rec.config);
    // a checkpoint the trainer would refuse to resume (another backend, other matrix products) is no start
    let Some(matmul) =
        serde_json::from_value::<crate::nn::linear::Precision>(rec.config["precision"].clone())
            .ok()
            .and_then(|p| {
                crate::nn::linear::Matmul::resolve(p, crate::training::backend_name()).ok()
            })
    else {
        return Ok(None);
    };
    let aligned = |step: u64| {
        ["log_every", "val_every"].iter().all(|k| {
            let every = rec.config.get(*k).and_then(Value::as_u64).unwrap_or(0);
            every == 0 || step.is_multiple_of(every)
        })
    };
    let mut best: Option<(u64, String, PathBuf)> = None;
    let Ok(runs) = std::fs::read_dir(stage_dir) else {
        return Ok(None);
    };
    for run in runs.flatten() {
        let name = run.file_name().to_string_lossy().into_owned();
        // finished runs only: `<hash>`, not `<hash>.partial`, `<hash>.old` or `latest`
        if name.contains('.') || name == "latest" || name == rec.hash {
            continue;
        }
        let Some(other) = read_record(&run.path()) else {
            continue;
        };
        if other.stage != rec.stage
            || other.inputs != rec.inputs
            || without_steps(&other.config) != want
            || steps(&other.config).is_none_or(|s| s >= target)
        {
            continue;
        }
        let Ok(cks) = std::fs::read_dir(crate::training::ckpt_root(&run.path())) else {
            continue;
        };
        for ck in cks.flatten() {
            if crate::training::checkpoint_intact(&ck.path()).is_err() {
                continue;
            }
            // the trainer's own answer: the same backend and matrix products
            let state: Option<CheckpointState<serde::de::IgnoredAny>> =
                std::fs::read(ck.path().join("state.json"))
                    .ok()
                    .and_then(|b| serde_json::from_slice(&b).ok());
            let Some(step) = state
                .filter(|s| s.resumable_with(&ck.path(), matmul).is_ok())
                .map(|s| s.step)
            else {
                continue;
            };
            if step > 0
                && step < target
                && aligned(step)
                && best.as_ref().is_none_or(|(s, ..)| step > *s)
            {
                best = Some((step, name.clone(), ck.path()));
            }
        }
    }
    let Some((step, hash, ck)) = best else {
        return Ok(None);
    };
    let root = crate::training::ckpt_root(partial);
    let _ = std::fs::remove_dir_all(&root);
    let ck_name = ck.file_name().expect("a checkpoint directory").to_owned();
    let dst = root.join(&ck_name);
    std::fs::create_dir_all(&dst).map_err(io_err(&dst))?;
    for f in std::fs::read_dir(&ck).map_err(io_err(&ck))?.flatten() {
        link_or_copy(&f.path(), &dst.join(f.file_name()))?;
    }
    artifact::write_atomic(&root.join("latest"), ck_name.to_string_lossy().as_bytes())?;
    Ok(Some(Continued { hash, step }))
}
