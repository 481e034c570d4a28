//! TD-aware clustering (paper §4.1, App. A) and the paper's node-selection ablations.
//!
//! Leader clustering: one pass over the kept states in dataset order; the first state is seed 0; each next
//! state joins its nearest seed (ties: lowest seed id) unless that seed is farther than H/2, in which case it
//! becomes a new seed. Seeds stay at the state that created them; nodes are the means of their members.
//! Ablations: `fps` (farthest-point sampling of K centres) and `kmeans++` (k-means++ seeding plus Lloyd
//! iterations), both over the same state set, members assigned to their nearest centre.

mod select;
pub use select::*;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, FixedSizeListArray, Float32Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field};
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use crate::artifact::schema;
use crate::artifact::table::{self, ColumnError};
use crate::artifact::{self, ArtifactError, Provenance, TableSummary};
use crate::graph::embeddings::{self, Embeddings, EmbeddingsError, dist, dist2};
use crate::graph::index::{Grid, Projection};
use crate::params::ParamError;

pub const NODES: &str = "nodes.parquet";
pub const MEMBERS: &str = "members.parquet";

#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(
        "no TE table was given and all_states is off; fix: run `gas-etl te-filter` first, or cluster all states"
    )]
    NoTe,
    #[error(
        "{path}: {msg}; fix: rebuild the TE table from this embeddings table with `gas-etl te-filter`"
    )]
    TeMismatch { path: PathBuf, msg: String },
    #[error("{path}: {source}; fix: the table must follow schemas/te.v1.json")]
    TeColumn {
        path: PathBuf,
        #[source]
        source: ColumnError,
    },
    #[error("{path}: no state is kept; fix: lower the TE threshold or cluster all states")]
    NothingKept { path: PathBuf },
    #[error(
        "{path}: {asked} nodes were asked for, but the states to cluster hold only {distinct} distinct ψ; fix: \
         pass --nodes {distinct} or fewer"
    )]
    TooManyNodes {
        path: PathBuf,
        asked: usize,
        distinct: usize,
    },
    #[error("{path}: {msg}; fix: pass the transitions table the embeddings were computed from")]
    TransitionsMismatch { path: PathBuf, msg: String },
    #[error("{path}: {source}; fix: the table must follow schemas/transitions.v1.json")]
    TransitionsColumn {
        path: PathBuf,
        #[source]
        source: ColumnError,
    },
    #[error(transparent)]
    Embeddings(#[from] EmbeddingsError),
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Node selection method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
pub enum Selector {
    /// TD-aware leader clustering (GAS).
    #[serde(rename = "leader")]
    Leader,
    /// Farthest-point sampling (ablation).
    #[serde(rename = "fps")]
    Fps,
    /// k-means++ seeding + Lloyd iterations (ablation).
    #[serde(rename = "kmeans++", alias = "kmeanspp")]
    KmeansPp,
}

impl std::str::FromStr for Selector {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "leader" => Ok(Self::Leader),
            "fps" => Ok(Self::Fps),
            "kmeans++" | "kmeanspp" => Ok(Self::KmeansPp),
            _ => Err(format!(
                "`{s}` is not a node selector: use leader (GAS), fps or kmeans++"
            )),
        }
    }
}

/// Unchecked parameters.
#[derive(
    Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, documented::DocumentedFields,
)]
#[serde(deny_unknown_fields)]
pub struct ClusterParams {
    /// H_TD: a state joins a node within H/2.
    #[serde(deserialize_with = "crate::params::whole_u32")]
    pub way_steps: u32,
    /// true: cluster every state (the "no TE filter" ablation).
    pub all_states: bool,
    /// leader (GAS); fps or kmeans++ are the ablations (then set `nodes`).
    pub selector: Selector,
    /// Node count for fps / kmeans++ (default: none, leader decides).
    pub nodes: Option<usize>,
    /// RNG seed of k-means++.
    pub seed: u64,
    /// Lloyd iterations after k-means++ seeding.
    pub kmeans_iters: usize,
    /// Transitions column whose first two values place each node on the maze: observation, qpos, or none (left out
    /// or "none": no `x`, `y` node columns; outside mazes); used only when the transitions are given.
    #[serde(default, deserialize_with = "xy_or_none")]
    pub xy: Option<XyColumn>,
}

impl Default for ClusterParams {
    fn default() -> Self {
        Self {
            way_steps: 8,
            all_states: false,
            selector: Selector::Leader,
            nodes: None,
            seed: 0,
            kmeans_iters: 10,
            xy: None,
        }
    }
}

/// Which transitions column holds the agent's xy (its first two values).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum XyColumn {
    Observation,
    Qpos,
}

impl XyColumn {
    /// The column of a maze dataset's xy (`settings::xy_column`); none elsewhere.
    pub fn for_dataset(dataset: &str) -> Option<Self> {
        crate::settings::xy_column(dataset)
            .and_then(|c| Self::parse(c).expect("settings name known columns"))
    }

    /// `observation`, `qpos`, or `none` for no column.
    pub fn parse(s: &str) -> Result<Option<Self>, String> {
        match s {
            "observation" => Ok(Some(Self::Observation)),
            "qpos" => Ok(Some(Self::Qpos)),
            "none" => Ok(None),
            _ => Err(format!(
                "`{s}` is not an xy column: use observation, qpos or none"
            )),
        }
    }
}

/// `xy` of a settings file: a column name, `"none"` or null.
fn xy_or_none<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<XyColumn>, D::Error> {
    use serde::Deserialize;
    match Option::<String>::deserialize(d)? {
        None => Ok(None),
        Some(s) => XyColumn::parse(&s).map_err(serde::de::Error::custom),
    }
}

impl XyColumn {
    pub fn column(self) -> &'static str {
        match self {
            XyColumn::Observation => "observation",
            XyColumn::Qpos => "qpos",
        }
    }
}

/// Checked configuration (written into `gas.config`).
#[derive(Debug, Clone, Serialize)]
pub struct ClusterConfig {
    pub way_steps: f64,
    pub all_states: bool,
    pub selector: Selector,
    pub nodes: Option<usize>,
    pub seed: u64,
    pub kmeans_iters: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub xy: Option<XyColumn>,
}

impl ClusterParams {
    /// The paper's clustering for `dataset` (its H; xy from the maze datasets' observations or qpos).
    pub fn for_dataset(dataset: &str, d: &crate::settings::DatasetSettings) -> Self {
        Self {
            way_steps: d.way_steps,
            xy: XyColumn::for_dataset(dataset),
            ..Self::default()
        }
    }

    pub fn check(&self) -> Result<ClusterConfig, ParamError> {
        crate::params::way_steps(self.way_steps)?;
        let (selector, xy) = (self.selector, self.xy);
        let nodes = match selector {
            Selector::Leader => None,
            _ => match self.nodes {
                Some(k) if k >= 1 => Some(k),
                _ => {
                    return Err(ParamError::new(
                        "nodes",
                        format!("must be a count ≥ 1 for the {selector:?} selector"),
                        "give the node count to select (e.g. the leader clustering's)",
                    ));
                }
            },
        };
        Ok(ClusterConfig {
            way_steps: self.way_steps as f64,
            all_states: self.all_states,
            selector,
            nodes,
            seed: self.seed,
            kmeans_iters: if selector == Selector::KmeansPp {
                self.kmeans_iters
            } else {
                0
            },
            xy,
        })
    }
}

/// Read the keep mask of a TE table and check that it matches the embeddings row for row.
pub fn read_kept(
    te_path: &Path,
    emb: &Embeddings,
    emb_sha: &str,
) -> Result<Vec<bool>, ClusterError> {
    let mismatch = |msg: String| ClusterError::TeMismatch {
        path: te_path.to_path_buf(),
        msg,
    };
    let info = artifact::table_info(te_path)?;
    if let Some(p) = info.provenance()
        && let Some(h) = p.inputs.get("embeddings")
        && h != emb_sha
    {
        return Err(mismatch(format!(
            "it was computed from another embeddings table (sha256 {}…, this one is {}…)",
            &h[..12.min(h.len())],
            &emb_sha[..12]
        )));
    }
    let col = |source| ClusterError::TeColumn {
        path: te_path.to_path_buf(),
        source,
    };
    let (mut ep, mut t, mut kept) = (Vec::new(), Vec::new(), Vec::new());
    for batch in artifact::open_batches(te_path, 65536)? {
        let batch = batch.map_err(|source| ArtifactError::Arrow {
            path: te_path.to_path_buf(),
            source,
        })?;
        table::extend_u32(&batch, "episode", &mut ep).map_err(col)?;
        table::extend_u32(&batch, "t", &mut t).map_err(col)?;
        table::extend_bool(&batch, "kept", &mut kept).map_err(col)?;
    }
    same_rows(&ep, &t, emb).map_err(mismatch)?;
    Ok(kept)
}

/// What `cluster` wrote.
#[derive(Debug)]
pub struct Written {
    pub nodes: TableSummary,
    pub members: TableSummary,
}

/// What `cluster` did.
pub type Outcome = artifact::Outcome<Box<Written>>;

/// Where each node lies in the environment: the mean observation of its members and, where the dataset has
/// one, their mean xy.
#[derive(Debug, Clone, PartialEq)]
pub struct Places {
    /// Row-major `k × width` mean observations (none for pixel observations).
    pub obs_mean: Option<(Vec<f32>, usize)>,
    /// Mean xy per node.
    pub xy: Option<Vec<[f32; 2]>>,
}

/// Mean observation (and xy) of each node's members, read from the transitions table the embeddings were
/// computed from (row for row). Sums run in f64 in row order, so the means do not depend on threads.
pub fn places(
    transitions: &Path,
    emb: &Embeddings,
    rows: &[usize],
    node: &[u32],
    k: usize,
    xy: Option<XyColumn>,
) -> Result<Places, ClusterError> {
    let mismatch = |msg: String| ClusterError::TransitionsMismatch {
        path: transitions.to_path_buf(),
        msg,
    };
    let col = |source| ClusterError::TransitionsColumn {
        path: transitions.to_path_buf(),
        source,
    };
    let info = artifact::table_info(transitions)?;
    let is_f32 = |name: &str| {
        info.schema
            .field_with_name(name)
            .is_ok_and(|f| table::f32_list_width(f.data_type(), name).is_ok())
    };
    let obs_f32 = is_f32("observation");
    if let Some(c) = xy
        && !is_f32(c.column())
    {
        return Err(mismatch(format!(
            "it has no `{}` column of f32 vectors to take xy from (--xy {})",
            c.column(),
            c.column()
        )));
    }
    let (mut ep, mut t, mut obs, mut xyv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut width, mut xy_width) = (0, 0);
    for batch in artifact::read_batches_parallel(transitions, 1 << 16)? {
        table::extend_u32(&batch, "episode", &mut ep).map_err(col)?;
        table::extend_u32(&batch, "t", &mut t).map_err(col)?;
        if obs_f32 {
            width = table::extend_f32_list(&batch, "observation", &mut obs).map_err(col)?;
        }
        if let Some(c) = xy.filter(|&c| c != XyColumn::Observation) {
            xy_width = table::extend_f32_list(&batch, c.column(), &mut xyv).map_err(col)?;
        }
    }
    same_rows(&ep, &t, emb).map_err(mismatch)?;
    let mean = |vals: &[f32], w: usize, take: usize| -> Vec<f32> {
        let mut sums = vec![0f64; k * take];
        let mut counts = vec![0u64; k];
        for (&r, &n) in rows.iter().zip(node) {
            let n = n as usize;
            counts[n] += 1;
            for (s, v) in sums[n * take..(n + 1) * take]
                .iter_mut()
                .zip(&vals[r * w..r * w + take])
            {
                *s += *v as f64;
            }
        }
        sums.iter()
            .enumerate()
            .map(|(i, s)| (s / counts[i / take].max(1) as f64) as f32)
            .collect()
    };
    let obs_mean = (obs_f32 && width > 0).then(|| (mean(&obs, width, width), width));
    let xy = match xy {
        None => None,
        Some(XyColumn::Observation) if width < 2 => {
            return Err(mismatch(format!(
                "`observation` has width {width}, too narrow to hold xy"
            )));
        }
        Some(XyColumn::Observation) => Some(mean(&obs, width, 2)),
        Some(XyColumn::Qpos) if xy_width < 2 => {
            return Err(mismatch(format!(
                "`qpos` has width {xy_width}, too narrow to hold xy"
            )));
        }
        Some(XyColumn::Qpos) => Some(mean(&xyv, xy_width, 2)),
    }
    .map(|v| v.chunks_exact(2).map(|c| [c[0], c[1]]).collect());
    Ok(Places { obs_mean, xy })
}

/// The inputs every table of the graph records: the embeddings, the ψ that made them (the TDR weights' sha256,
/// recorded by `embed`, so planners can refuse a graph built with another ψ). The transitions, when given, must
/// be the ones the embeddings were computed from.
fn lineage(
    emb_path: &Path,
    emb_sha: &str,
    transitions: Option<&Path>,
) -> Result<BTreeMap<String, String>, ClusterError> {
    let mut inputs = BTreeMap::new();
    inputs.insert("embeddings".to_string(), emb_sha.to_string());
    let emb_prov = artifact::table_info(emb_path)?.provenance();
    if let Some(tdr) = emb_prov.as_ref().and_then(|p| p.inputs.get("tdr").cloned()) {
        inputs.insert("tdr".to_string(), tdr);
    }
    if let Some(t) = transitions
        && let Some(h) = emb_prov.as_ref().and_then(|p| p.inputs.get("transitions"))
    {
        let sha = artifact::file_sha256(t)?;
        if *h != sha {
            return Err(ClusterError::TransitionsMismatch {
                path: t.to_path_buf(),
                msg: format!(
                    "{} was computed from another transitions table (sha256 {}…, this one is {}…)",
                    emb_path.display(),
                    &h[..12.min(h.len())],
                    &sha[..12]
                ),
            });
        }
    }
    Ok(inputs)
}

/// fps / k-means++ asked for more nodes than there are distinct points: a node would be empty.
fn check_no_empty_node(
    a: &Assignment,
    emb: &Embeddings,
    rows: &[usize],
    cfg: &ClusterConfig,
    emb_path: &Path,
) -> Result<(), ClusterError> {
    let mut used = vec![false; a.seed.len()];
    for &n in &a.node {
        used[n as usize] = true;
    }
    let asked = match cfg.selector {
        Selector::Leader => a.seed.len(),
        Selector::Fps | Selector::KmeansPp => cfg.nodes.unwrap_or(1),
    };
    if !used.contains(&false) && a.seed.len() >= asked {
        return Ok(());
    }
    let mut distinct: Vec<Vec<u32>> = rows
        .iter()
        .map(|&r| emb.row(r).iter().map(|v| v.to_bits()).collect())
        .collect();
    distinct.sort_unstable();
    distinct.dedup();
    Err(ClusterError::TooManyNodes {
        path: emb_path.to_path_buf(),
        asked,
        distinct: distinct.len(),
    })
}

/// `gas-etl cluster`: embeddings (+ TE, + transitions for where nodes lie) → DIR/nodes.parquet and
/// DIR/members.parquet.
pub fn run(
    emb_path: &Path,
    te_path: Option<&Path>,
    transitions: Option<&Path>,
    out_dir: &Path,
    cfg: &ClusterConfig,
    force: bool,
) -> Result<Outcome, ClusterError> {
    let emb_sha = artifact::file_sha256(emb_path)?;
    let mut inputs = lineage(emb_path, &emb_sha, transitions)?;
    let te_path = if cfg.all_states {
        None
    } else {
        Some(te_path.ok_or(ClusterError::NoTe)?)
    };
    if let Some(p) = te_path {
        inputs.insert("te".to_string(), artifact::file_sha256(p)?);
    }
    if let Some(p) = transitions {
        inputs.insert("transitions".to_string(), artifact::file_sha256(p)?);
    }
    let nodes_prov = Provenance::new(schema::NODES, cfg, inputs.clone());
    let members_prov = Provenance::new(schema::MEMBERS, cfg, inputs);
    let (nodes_path, members_path) = (out_dir.join(NODES), out_dir.join(MEMBERS));
    let mut sources = vec![emb_path];
    sources.extend(te_path);
    sources.extend(transitions);
    let outputs = [(&*nodes_path, &nodes_prov), (&*members_path, &members_prov)];
    if let Some(done) = artifact::current(&outputs, &sources, force, out_dir)? {
        return Ok(done);
    }
    let emb = embeddings::read(emb_path)?;
    let rows: Vec<usize> = match te_path {
        None => (0..emb.len()).collect(),
        Some(p) => {
            let kept = read_kept(p, &emb, &emb_sha)?;
            (0..emb.len()).filter(|&i| kept[i]).collect()
        }
    };
    if rows.is_empty() {
        return Err(ClusterError::NothingKept {
            path: te_path.unwrap_or(emb_path).to_path_buf(),
        });
    }
    let a = assign(&emb, &rows, cfg);
    check_no_empty_node(&a, &emb, &rows, cfg, emb_path)?;
    let places = match transitions {
        Some(p) => Some(places(p, &emb, &rows, &a.node, a.seed.len(), cfg.xy)?),
        None => None,
    };
    let (nodes_batch, members_batch) = tables(&emb, &rows, &a, places.as_ref(), out_dir)?;
    let nodes = artifact::write_table(
        &nodes_path,
        nodes_batch.schema(),
        &[nodes_batch],
        nodes_prov,
    )?;
    let members = artifact::write_table(
        &members_path,
        members_batch.schema(),
        &[members_batch],
        members_prov,
    )?;
    Ok(Outcome::Written(Box::new(Written { nodes, members })))
}

/// Run the configured selector.
pub fn assign(emb: &Embeddings, rows: &[usize], cfg: &ClusterConfig) -> Assignment {
    match cfg.selector {
        Selector::Leader => leader(emb, rows, cfg.way_steps / 2.0),
        Selector::Fps => fps(emb, rows, cfg.nodes.unwrap_or(1)),
        Selector::KmeansPp => kmeans_pp(
            emb,
            rows,
            cfg.nodes.unwrap_or(1),
            cfg.seed,
            cfg.kmeans_iters,
        ),
    }
}

/// Build the nodes and members tables of an assignment.
pub fn tables(
    emb: &Embeddings,
    rows: &[usize],
    a: &Assignment,
    places: Option<&Places>,
    out_dir: &Path,
) -> Result<(RecordBatch, RecordBatch), ArtifactError> {
    let k = a.seed.len();
    let dim = emb.dim;
    let means = node_means(emb, rows, &a.node, k);
    let mut n_members = vec![0u32; k];
    let mut n_episodes = vec![0u32; k];
    let mut last_ep = vec![u32::MAX; k];
    for (&r, &n) in rows.iter().zip(&a.node) {
        let n = n as usize;
        n_members[n] += 1;
        // rows come in dataset order, so a node's member episodes are non-decreasing
        if last_ep[n] != emb.episode[r] {
            last_ep[n] = emb.episode[r];
            n_episodes[n] += 1;
        }
    }
    let psi: Vec<f32> = means
        .iter()
        .flat_map(|m| {
            m.as_ref()
                .expect("every node has a member")
                .iter()
                .map(|v| *v as f32)
        })
        .collect();
    let arrow_err = |source| ArtifactError::Arrow {
        path: out_dir.to_path_buf(),
        source,
    };
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    let mut nodes_cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from((0..k as u32).collect::<Vec<_>>())),
        Arc::new(FixedSizeListArray::new(
            item.clone(),
            dim as i32,
            Arc::new(Float32Array::from(psi)),
            None,
        )),
        Arc::new(UInt32Array::from(n_members)),
        Arc::new(UInt32Array::from(
            a.seed
                .iter()
                .map(|&p| emb.episode[rows[p]])
                .collect::<Vec<_>>(),
        )),
        Arc::new(UInt32Array::from(
            a.seed.iter().map(|&p| emb.t[rows[p]]).collect::<Vec<_>>(),
        )),
        Arc::new(UInt32Array::from(n_episodes)),
    ];
    let obs_width = places.and_then(|p| p.obs_mean.as_ref()).map(|(_, w)| *w);
    if let Some((m, w)) = places.and_then(|p| p.obs_mean.as_ref()) {
        nodes_cols.push(Arc::new(FixedSizeListArray::new(
            item,
            *w as i32,
            Arc::new(Float32Array::from(m.clone())),
            None,
        )));
    }
    let has_xy = places.and_then(|p| p.xy.as_ref()).is_some();
    if let Some(xy) = places.and_then(|p| p.xy.as_ref()) {
        nodes_cols.push(Arc::new(Float32Array::from(
            xy.iter().map(|p| p[0]).collect::<Vec<_>>(),
        )));
        nodes_cols.push(Arc::new(Float32Array::from(
            xy.iter().map(|p| p[1]).collect::<Vec<_>>(),
        )));
    }
    let nodes = RecordBatch::try_new(schema::nodes(dim, obs_width, has_xy), nodes_cols)
        .map_err(arrow_err)?;
    let members_cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(
            rows.iter().map(|&r| emb.episode[r]).collect::<Vec<_>>(),
        )),
        Arc::new(UInt32Array::from(
            rows.iter().map(|&r| emb.t[r]).collect::<Vec<_>>(),
        )),
        Arc::new(UInt32Array::from(a.node.clone())),
    ];
    let members = RecordBatch::try_new(schema::members(), members_cols).map_err(arrow_err)?;
    Ok((nodes, members))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize) -> Embeddings {
        Embeddings {
            episode: vec![0; n],
            t: (0..n as u32).collect(),
            psi: (0..n).flat_map(|i| [i as f32, 0.0]).collect(),
            dim: 2,
        }
    }

    #[test]
    fn leader_on_a_line_makes_a_seed_every_radius() {
        let e = line(10);
        let rows: Vec<usize> = (0..10).collect();
        let a = leader(&e, &rows, 2.0);
        // seeds at x = 0, 3, 6, 9: x = 1, 2 join 0 (2 ≤ 2), x = 3 is 3 > 2 away
        assert_eq!(a.seed, vec![0, 3, 6, 9]);
        assert_eq!(a.node, vec![0, 0, 0, 1, 1, 1, 2, 2, 2, 3]);
        assert_eq!(a, leader_brute_force(&e, &rows, 2.0));
    }

    #[test]
    fn ties_go_to_the_lowest_seed() {
        // seeds at 0 and 4 (radius 3); x = 2 is 2 from both → seed 0
        let e = Embeddings {
            episode: vec![0; 3],
            t: vec![0, 1, 2],
            psi: vec![0.0, 0.0, 4.0, 0.0, 2.0, 0.0],
            dim: 2,
        };
        let a = leader(&e, &[0, 1, 2], 3.0);
        assert_eq!(a.node, vec![0, 1, 0]);
    }

    #[test]
    fn fps_picks_extremes_first() {
        let e = line(11);
        let rows: Vec<usize> = (0..11).collect();
        let a = fps(&e, &rows, 3);
        assert_eq!(a.seed, vec![0, 10, 5]);
        assert_eq!(a.node[2], 0);
        assert_eq!(a.node[9], 1);
    }

    #[test]
    fn kmeans_is_reproducible() {
        let e = line(50);
        let rows: Vec<usize> = (0..50).collect();
        let a = kmeans_pp(&e, &rows, 5, 7, 10);
        assert_eq!(a, kmeans_pp(&e, &rows, 5, 7, 10));
        assert_eq!(a.seed.len(), 5);
    }

    #[test]
    fn params_are_checked() {
        assert_eq!(
            ClusterParams {
                selector: Selector::Fps,
                ..Default::default()
            }
            .check()
            .unwrap_err()
            .field,
            "nodes"
        );
        assert!("nope".parse::<Selector>().is_err());
        assert_eq!("kmeanspp".parse::<Selector>(), Ok(Selector::KmeansPp));
        let p: ClusterParams = serde_json::from_value(serde_json::json!({
            "way_steps": 8, "all_states": false, "selector": "kmeans++", "nodes": 4, "seed": 0,
            "kmeans_iters": 10, "xy": "none"
        }))
        .unwrap();
        assert_eq!((p.selector, p.xy), (Selector::KmeansPp, None));
        assert!(
            serde_json::from_value::<ClusterParams>(serde_json::json!({
                "way_steps": 8, "all_states": false, "selector": "nope", "nodes": 4, "seed": 0,
                "kmeans_iters": 10
            }))
            .is_err()
        );
        assert!(XyColumn::parse("z").is_err());
        assert!(
            ClusterParams {
                way_steps: 0,
                ..Default::default()
            }
            .check()
            .is_err()
        );
        assert!(ClusterParams::default().check().is_ok());
    }
}
