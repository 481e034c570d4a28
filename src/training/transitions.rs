//! The transitions table as the trainers read it: observations and next observations as contiguous arrays,
//! with each row's trajectory end, and the states' xy positions.

use std::path::{Path, PathBuf};

use crate::artifact::table::{self, ColumnError};
use crate::artifact::{self, ArtifactError};

/// Errors of reading a transitions table.
#[derive(Debug, thiserror::Error)]
pub enum TransitionsError {
    #[error(
        "{path}: {source}; fix: pass a transitions table written by `gas-etl ingest` (schemas/transitions.v1.json)"
    )]
    Column {
        path: PathBuf,
        #[source]
        source: ColumnError,
    },
    #[error("{path}: {msg}")]
    Data { path: PathBuf, msg: String },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Observations of a transitions table as contiguous arrays, with each row's trajectory end.
#[derive(Debug, Clone)]
pub struct TransitionData {
    pub obs: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub episode: Vec<u32>,
    pub t: Vec<u32>,
    /// Index of the last transition of each row's trajectory.
    pub traj_end: Vec<u32>,
    pub dim: usize,
}

impl TransitionData {
    pub fn len(&self) -> usize {
        self.episode.len()
    }
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }
    pub fn row(&self, i: usize) -> &[f32] {
        &self.obs[i * self.dim..(i + 1) * self.dim]
    }
}

/// Read observations (and next observations) of a transitions table.
pub fn read_transitions(path: &Path) -> Result<TransitionData, TransitionsError> {
    let col = |source| TransitionsError::Column {
        path: path.to_path_buf(),
        source,
    };
    let (mut obs, mut next, mut episode, mut t) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut dim = 0;
    for batch in artifact::read_batches_parallel(path, 1 << 16)? {
        table::extend_u32(&batch, "episode", &mut episode).map_err(col)?;
        table::extend_u32(&batch, "t", &mut t).map_err(col)?;
        dim = table::extend_f32_list(&batch, "observation", &mut obs).map_err(col)?;
        table::extend_f32_list(&batch, "next_observation", &mut next).map_err(col)?;
    }
    if episode.is_empty() {
        return Err(TransitionsError::Data {
            path: path.to_path_buf(),
            msg: "the transitions table is empty; fix: ingest a non-empty dataset".into(),
        });
    }
    if obs.iter().chain(&next).any(|x| !x.is_finite()) {
        return Err(TransitionsError::Data { path: path.to_path_buf(), msg: "observations hold non-finite values; fix: ingest without --allow-nonfinite or clean the data".into() });
    }
    let starts = table::trajectory_starts(&episode);
    let mut traj_end = vec![0u32; episode.len()];
    for w in starts.windows(2) {
        for e in &mut traj_end[w[0]..w[1]] {
            *e = (w[1] - 1) as u32;
        }
    }
    Ok(TransitionData {
        obs,
        next_obs: next,
        episode,
        t,
        traj_end,
        dim,
    })
}

/// xy positions of a transitions table's states: `qpos[0..2]` when present, else `observation[0..2]`.
pub fn read_xy(path: &Path) -> Result<Vec<[f64; 2]>, TransitionsError> {
    let col = |source| TransitionsError::Column {
        path: path.to_path_buf(),
        source,
    };
    let info = artifact::table_info(path)?;
    let name = if info.schema.field_with_name("qpos").is_ok() {
        "qpos"
    } else {
        "observation"
    };
    let mut v = Vec::new();
    let mut w = 0;
    for batch in artifact::read_batches_parallel(path, 1 << 16)? {
        w = table::extend_f32_list(&batch, name, &mut v).map_err(col)?;
    }
    if w < 2 {
        return Err(TransitionsError::Data {
            path: path.to_path_buf(),
            msg: format!(
                "`{name}` has width {w}; fix: tdr-eval needs xy positions (a maze dataset)"
            ),
        });
    }
    Ok(v.chunks_exact(w)
        .map(|r| [r[0] as f64, r[1] as f64])
        .collect())
}
