//! Graph edges with connectivity repair (docs/method.md, Graph edges), goal insertion and shortest paths
//! (docs/method.md, Planner).

mod plan_graph;
pub use plan_graph::*;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, UInt32Array};
use petgraph::unionfind::UnionFind;
use rayon::prelude::*;
use serde::Serialize;

use crate::artifact::schema;
use crate::artifact::table::{self, ColumnError};
use crate::artifact::{self, ArtifactError, Provenance, TableSummary};
use crate::graph::embeddings::dist;
use crate::graph::index::{Grid, Projection};
use crate::params::ParamError;

pub const EDGES: &str = "edges.parquet";

#[derive(Debug, thiserror::Error)]
pub enum GraphError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("{path}: {source}; fix: the table must follow its schema in schemas/")]
    Column {
        path: PathBuf,
        #[source]
        source: ColumnError,
    },
    #[error("{path}: {msg}")]
    Invalid { path: PathBuf, msg: String },
    #[error(
        "goal ψ has width {found} but the graph's ψ has width {expected}; fix: embed the goal with the TDR that built the graph"
    )]
    GoalWidth { found: usize, expected: usize },
    #[error("goal ψ holds a non-finite value; fix: check the goal observation and the TDR")]
    GoalNonFinite,
    #[error(
        "the goal is unreachable from every node (the graph has no edges to it); fix: rebuild the graph with `gas-etl graph`"
    )]
    Unreachable,
    #[error(
        "{graph}: the graph was built with another ψ (TDR sha256 {built}…, the given TDR is {given}…); fix: rebuild the graph from `gas-etl embed --tdr {tdr}`"
    )]
    OtherPsi {
        graph: PathBuf,
        built: String,
        given: String,
        tdr: PathBuf,
    },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Refuse a graph directory whose nodes were clustered from the embeddings of another ψ than the TDR at
/// `tdr_dir` (whose weights hash `weights_sha256`). Used by every consumer of a graph and a ψ together.
pub fn check_built_with(
    graph_dir: &Path,
    weights_sha256: &str,
    tdr_dir: &Path,
) -> Result<(), GraphError> {
    let info = crate::artifact::table_info(&graph_dir.join(crate::graph::cluster::NODES))?;
    match info.provenance().and_then(|p| p.inputs.get("tdr").cloned()) {
        Some(built) if built != weights_sha256 => Err(GraphError::OtherPsi {
            graph: graph_dir.to_path_buf(),
            built: built.chars().take(12).collect(),
            given: weights_sha256.chars().take(12).collect(),
            tdr: tdr_dir.to_path_buf(),
        }),
        _ => Ok(()),
    }
}

/// The sha256 of a graph directory's nodes and edges tables: the inputs recorded by what is derived from it.
pub fn table_hashes(graph_dir: &Path) -> Result<BTreeMap<String, String>, GraphError> {
    let mut inputs = BTreeMap::new();
    for t in [crate::graph::cluster::NODES, EDGES] {
        inputs.insert(
            t.to_string(),
            crate::artifact::file_sha256(&graph_dir.join(t))?,
        );
    }
    Ok(inputs)
}

/// Unchecked parameters.
#[derive(
    Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, documented::DocumentedFields,
)]
#[serde(deny_unknown_fields)]
pub struct GraphParams {
    /// H_TD: nodes within ψ-distance H are linked.
    #[serde(deserialize_with = "crate::params::whole_u32")]
    pub way_steps: u32,
}

/// Checked configuration.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct GraphConfig {
    pub way_steps: f64,
}

impl GraphParams {
    /// The paper's H for a dataset.
    pub fn for_dataset(d: &crate::settings::DatasetSettings) -> Self {
        Self {
            way_steps: d.way_steps,
        }
    }

    pub fn check(&self) -> Result<GraphConfig, ParamError> {
        crate::params::way_steps(self.way_steps)?;
        Ok(GraphConfig {
            way_steps: self.way_steps as f64,
        })
    }
}

/// One undirected edge, `src < dst`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    pub src: u32,
    pub dst: u32,
    pub weight: f64,
    pub bridge: bool,
}

/// All pairs u < v with d(u, v) ≤ h, sorted by (src, dst).
pub fn near_pairs(psi: &[f32], dim: usize, h: f64) -> Vec<Edge> {
    let k = psi.len() / dim;
    let row = |i: usize| &psi[i * dim..(i + 1) * dim];
    let mut grid = Grid::new(Projection::principal(psi, dim), h);
    for i in 0..k {
        grid.insert(row(i));
    }
    let per: Vec<Vec<Edge>> = (0..k)
        .into_par_iter()
        .map(|u| {
            let mut out = Vec::new();
            grid.candidates(row(u), |v| {
                let v = v as usize;
                if v > u {
                    let d = dist(row(u), row(v));
                    if d <= h {
                        out.push(Edge {
                            src: u as u32,
                            dst: v as u32,
                            weight: d,
                            bridge: false,
                        });
                    }
                }
            });
            out.sort_by_key(|e| e.dst);
            out
        })
        .collect();
    per.into_iter().flatten().collect()
}

/// Connectivity repair: while several components remain, link the closest pair (a in the component of node
/// 0, b outside; ties: lowest (a, b)) and merge b's component. Returns the bridge edges in the order added.
pub fn repair(psi: &[f32], dim: usize, edges: &[Edge]) -> Vec<Edge> {
    let k = psi.len() / dim;
    if k == 0 {
        return Vec::new();
    }
    let row = |i: usize| &psi[i * dim..(i + 1) * dim];
    let mut uf = UnionFind::<u32>::new(k);
    for e in edges {
        uf.union(e.src, e.dst);
    }
    let labels = uf.into_labeling();
    let mut members: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, &l) in labels.iter().enumerate() {
        members.entry(l).or_default().push(i);
    }
    if members.len() <= 1 {
        return Vec::new();
    }
    let mut in_main = vec![false; k];
    let mut new_main: Vec<usize> = members.remove(&labels[0]).unwrap_or_default();
    // best[b] = (distance, a) to the closest main node, for every b outside main
    let mut best = vec![(f64::INFINITY, u32::MAX); k];
    let mut bridges = Vec::new();
    loop {
        for &a in &new_main {
            in_main[a] = true;
        }
        let newly = std::mem::take(&mut new_main);
        best.par_iter_mut().enumerate().for_each(|(b, slot)| {
            if in_main[b] {
                return;
            }
            for &a in &newly {
                let d = dist(row(a), row(b));
                if d < slot.0 || (d == slot.0 && (a as u32) < slot.1) {
                    *slot = (d, a as u32);
                }
            }
        });
        // global closest pair among non-main b: (d, a, b) lexicographic
        let pick = (0..k)
            .into_par_iter()
            .filter(|&b| !in_main[b])
            .map(|b| (best[b].0, best[b].1, b))
            .reduce_with(|x, y| {
                if (y.0, y.1, y.2) < (x.0, x.1, x.2) || (y.0 == x.0 && (y.1, y.2) < (x.1, x.2)) {
                    y
                } else {
                    x
                }
            });
        let Some((d, a, b)) = pick else { break };
        let (src, dst) = if (a as usize) < b {
            (a, b as u32)
        } else {
            (b as u32, a)
        };
        bridges.push(Edge {
            src,
            dst,
            weight: d,
            bridge: true,
        });
        new_main = members.remove(&labels[b]).unwrap_or_default();
    }
    bridges
}

/// The bridge edges (src, dst) of a graph directory's edges table: the links the connectivity repair added.
pub fn read_bridges(dir: &Path) -> Result<Vec<(u32, u32)>, GraphError> {
    let path = dir.join(EDGES);
    let (mut src, mut dst, mut bridge) = (Vec::new(), Vec::new(), Vec::new());
    for batch in artifact::read_batches_parallel(&path, 1 << 16)? {
        table::extend_u32(&batch, "src", &mut src).map_err(column_err(&path))?;
        table::extend_u32(&batch, "dst", &mut dst).map_err(column_err(&path))?;
        table::extend_bool(&batch, "bridge", &mut bridge).map_err(column_err(&path))?;
    }
    Ok((0..src.len())
        .filter(|&i| bridge[i])
        .map(|i| (src[i], dst[i]))
        .collect())
}

/// Brute-force twin of [`near_pairs`] + [`repair`]: all pairs, then the repair loop over every (a, b). For tests.
pub fn edges_brute_force(psi: &[f32], dim: usize, h: f64) -> Vec<Edge> {
    let k = psi.len() / dim;
    let row = |i: usize| &psi[i * dim..(i + 1) * dim];
    let mut edges = Vec::new();
    for u in 0..k {
        for v in u + 1..k {
            let d = dist(row(u), row(v));
            if d <= h {
                edges.push(Edge {
                    src: u as u32,
                    dst: v as u32,
                    weight: d,
                    bridge: false,
                });
            }
        }
    }
    let mut comp: Vec<usize> = (0..k).collect();
    fn find(c: &mut [usize], x: usize) -> usize {
        let mut r = x;
        while c[r] != r {
            r = c[r];
        }
        c[x] = r;
        r
    }
    for e in &edges {
        let (a, b) = (
            find(&mut comp, e.src as usize),
            find(&mut comp, e.dst as usize),
        );
        comp[a.max(b)] = a.min(b);
    }
    loop {
        let main = find(&mut comp, 0);
        let mut best: Option<(f64, usize, usize)> = None;
        for a in 0..k {
            if find(&mut comp, a) != main {
                continue;
            }
            for b in 0..k {
                if find(&mut comp, b) == main {
                    continue;
                }
                let d = dist(row(a), row(b));
                if best.is_none_or(|(bd, _, _)| d < bd) {
                    best = Some((d, a, b));
                }
            }
        }
        let Some((d, a, b)) = best else { break };
        edges.push(Edge {
            src: a.min(b) as u32,
            dst: a.max(b) as u32,
            weight: d,
            bridge: true,
        });
        let rb = find(&mut comp, b);
        comp[rb] = main;
    }
    sort_edges(&mut edges);
    edges
}

fn sort_edges(edges: &mut [Edge]) {
    edges.sort_by_key(|e| (e.src, e.dst));
}

/// Nodes read back from a nodes table.
#[derive(Debug, Clone)]
pub struct Nodes {
    pub psi: Vec<f32>,
    pub dim: usize,
}

impl Nodes {
    pub fn len(&self) -> usize {
        self.psi.len() / self.dim
    }
    pub fn is_empty(&self) -> bool {
        self.psi.is_empty()
    }
    pub fn row(&self, i: usize) -> &[f32] {
        &self.psi[i * self.dim..(i + 1) * self.dim]
    }
}

fn column_err(path: &Path) -> impl Fn(ColumnError) -> GraphError + '_ {
    move |source| GraphError::Column {
        path: path.to_path_buf(),
        source,
    }
}

fn arrow_err(path: &Path) -> impl Fn(arrow_schema::ArrowError) -> ArtifactError + '_ {
    move |source| ArtifactError::Arrow {
        path: path.to_path_buf(),
        source,
    }
}

/// Read a nodes table (node ids must be 0..K in order).
pub fn read_nodes(path: &Path) -> Result<Nodes, GraphError> {
    let (mut ids, mut psi, mut dim) = (Vec::new(), Vec::new(), 0);
    for batch in artifact::open_batches(path, 65536)? {
        let batch = batch.map_err(arrow_err(path))?;
        table::extend_u32(&batch, "node_id", &mut ids).map_err(column_err(path))?;
        dim = table::extend_f32_list(&batch, "psi", &mut psi).map_err(column_err(path))?;
    }
    if ids.is_empty() {
        return Err(GraphError::Invalid {
            path: path.to_path_buf(),
            msg: "the nodes table is empty; fix: run `gas-etl cluster` on a non-empty state set"
                .into(),
        });
    }
    if let Some(i) = ids.iter().enumerate().position(|(i, &id)| id as usize != i) {
        return Err(GraphError::Invalid {
            path: path.to_path_buf(),
            msg: format!(
                "row {i} has node_id {}, expected {i}; fix: node ids must be 0, 1, 2, … in order",
                ids[i]
            ),
        });
    }
    if psi.iter().any(|x| !x.is_finite()) {
        return Err(GraphError::Invalid {
            path: path.to_path_buf(),
            msg: "`psi` holds a non-finite value; fix: rebuild the nodes from a finite embedding"
                .into(),
        });
    }
    Ok(Nodes { psi, dim })
}

/// Distinct member episodes of each node, sorted, from a members table.
pub fn read_member_episodes(path: &Path, k: usize) -> Result<Vec<Vec<u32>>, GraphError> {
    let mut eps: Vec<Vec<u32>> = vec![Vec::new(); k];
    for batch in artifact::open_batches(path, 65536)? {
        let batch = batch.map_err(arrow_err(path))?;
        let (mut e, mut n) = (Vec::new(), Vec::new());
        table::extend_u32(&batch, "episode", &mut e).map_err(column_err(path))?;
        table::extend_u32(&batch, "node_id", &mut n).map_err(column_err(path))?;
        for (e, n) in e.into_iter().zip(n) {
            let list = eps.get_mut(n as usize).ok_or_else(|| GraphError::Invalid {
                path: path.to_path_buf(),
                msg: format!("member of node {n}, but the nodes table has {k} nodes; fix: use the members table written with these nodes"),
            })?;
            list.push(e);
        }
    }
    for l in &mut eps {
        l.sort_unstable();
        l.dedup();
    }
    Ok(eps)
}

fn disjoint(a: &[u32], b: &[u32]) -> bool {
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => return false,
        }
    }
    true
}

/// All edges of the graph: near pairs plus bridges, sorted by (src, dst).
pub fn build_edges(nodes: &Nodes, h: f64) -> Vec<Edge> {
    let mut edges = near_pairs(&nodes.psi, nodes.dim, h);
    let bridges = repair(&nodes.psi, nodes.dim, &edges);
    edges.extend(bridges);
    sort_edges(&mut edges);
    edges
}

/// What `graph` wrote: the edges table, its bridge and stitch edge counts, and the node count.
#[derive(Debug)]
pub struct Written {
    pub summary: TableSummary,
    pub bridges: usize,
    pub stitches: usize,
    pub nodes: usize,
}

/// What `graph` did.
pub type Outcome = artifact::Outcome<Written>;

/// `gas-etl graph`: nodes (+ members beside them) → DIR/edges.parquet.
pub fn run(
    nodes_path: &Path,
    out_dir: &Path,
    cfg: &GraphConfig,
    force: bool,
) -> Result<Outcome, GraphError> {
    let members_path = nodes_path.with_file_name(crate::graph::cluster::MEMBERS);
    same_clustering(nodes_path, &members_path)?;
    let mut inputs = BTreeMap::new();
    inputs.insert("nodes".to_string(), artifact::file_sha256(nodes_path)?);
    inputs.insert("members".to_string(), artifact::file_sha256(&members_path)?);
    let prov = Provenance::new(schema::EDGES, cfg, inputs);
    let dest = out_dir.join(EDGES);
    if let Some(done) = artifact::current(
        &[(&dest, &prov)],
        &[nodes_path, &members_path],
        force,
        &dest,
    )? {
        return Ok(done);
    }
    let nodes = read_nodes(nodes_path)?;
    let eps = read_member_episodes(&members_path, nodes.len())?;
    let edges = build_edges(&nodes, cfg.way_steps);
    let stitch: Vec<bool> = edges
        .iter()
        .map(|e| disjoint(&eps[e.src as usize], &eps[e.dst as usize]))
        .collect();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(
            edges.iter().map(|e| e.src).collect::<Vec<_>>(),
        )),
        Arc::new(UInt32Array::from(
            edges.iter().map(|e| e.dst).collect::<Vec<_>>(),
        )),
        Arc::new(Float32Array::from(
            edges.iter().map(|e| e.weight as f32).collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(
            edges.iter().map(|e| e.bridge).collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(stitch.clone())),
    ];
    let batch = RecordBatch::try_new(schema::edges(), cols).map_err(arrow_err(&dest))?;
    let summary = artifact::write_table(&dest, schema::edges(), &[batch], prov)?;
    Ok(Outcome::Written(Written {
        summary,
        bridges: edges.iter().filter(|e| e.bridge).count(),
        stitches: stitch.iter().filter(|s| **s).count(),
        nodes: nodes.len(),
    }))
}

/// Refuse a members table that another clustering wrote: `cluster` gives nodes and members the same
/// `gas.config` and `gas.inputs`, so any difference means the two tables do not belong together.
pub fn same_clustering(nodes: &Path, members: &Path) -> Result<(), GraphError> {
    let (n, m) = (
        artifact::table_info(nodes)?.provenance(),
        artifact::table_info(members)?.provenance(),
    );
    if let (Some(n), Some(m)) = (n, m) {
        let what = if n.config != m.config {
            Some("settings (gas.config)")
        } else if n.inputs != m.inputs {
            Some("inputs (gas.inputs)")
        } else {
            None
        };
        if let Some(what) = what {
            return Err(GraphError::Invalid {
                path: members.to_path_buf(),
                msg: format!(
                    "it comes from another clustering than {} (their {what} differ); fix: use the members table \
                     written with these nodes by `gas-etl cluster`",
                    nodes.display()
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_clusters_get_one_bridge() {
        // 0,1,2 on a line (spacing 1), 3,4 far away (spacing 1); H = 1.5
        let psi = vec![0.0f32, 0.0, 1.0, 0.0, 2.0, 0.0, 10.0, 0.0, 11.0, 0.0];
        let edges = build_edges(
            &Nodes {
                psi: psi.clone(),
                dim: 2,
            },
            1.5,
        );
        let bridges: Vec<_> = edges.iter().filter(|e| e.bridge).collect();
        assert_eq!(bridges.len(), 1);
        assert_eq!((bridges[0].src, bridges[0].dst), (2, 3));
        assert_eq!(bridges[0].weight, 8.0);
        assert_eq!(edges.len(), 4);
        let bf = edges_brute_force(&psi, 2, 1.5);
        assert_eq!(edges, bf);
    }

    #[test]
    fn goal_paths_follow_the_line() {
        let psi: Vec<f32> = (0..6).flat_map(|i| [i as f32, 0.0]).collect();
        let nodes = Nodes { psi, dim: 2 };
        let edges = build_edges(&nodes, 1.0);
        let g = Graph::from_edges(nodes, &edges);
        let gp = g.goal_paths(&[5.2, 0.0], 1.0).unwrap();
        assert_eq!(
            gp.goal_edges.iter().map(|e| e.0).collect::<Vec<_>>(),
            vec![5]
        );
        assert_eq!(gp.path(0).unwrap(), vec![0, 1, 2, 3, 4, 5]);
        assert!((gp.dist[0] - 5.2).abs() < 1e-6);
        assert_eq!(gp.next_hop[5], Some(6));
    }

    #[test]
    fn avoided_nodes_are_routed_around() {
        // a square 0-1-2 / 0-3-2 plus a far tail 2-4; the goal sits at node 4
        let psi = vec![0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 2.0, 1.0];
        let nodes = Nodes { psi, dim: 2 };
        let e = |src, dst, weight| Edge {
            src,
            dst,
            weight,
            bridge: false,
        };
        let g = Graph::from_edges(
            nodes,
            &[
                e(0, 1, 1.0),
                e(1, 2, 1.0),
                e(0, 3, 1.5),
                e(3, 2, 1.5),
                e(2, 4, 1.0),
            ],
        );
        let goal = [2.0, 1.1];
        let plain = g.goal_paths(&goal, 0.5).unwrap();
        assert_eq!(plain.path(0).unwrap(), vec![0, 1, 2, 4]);
        let around = g.goal_paths_avoiding(&goal, 0.5, &[1]).unwrap();
        assert_eq!(around.path(0).unwrap(), vec![0, 3, 2, 4]);
        assert!(!around.dist[1].is_finite());
        assert!(
            (around.dist[0] - (3.0 + 1.0 + 0.1)).abs() < 1e-5,
            "{}",
            around.dist[0]
        );
        // the goal's own node avoided: the goal links to the next nearest (node 2), within 1.2 · its distance
        let no_goal_node = g.goal_paths_avoiding(&goal, 0.5, &[4]).unwrap();
        assert_eq!(no_goal_node.path(0).unwrap(), vec![0, 1, 2]);
        // cut off entirely
        assert!(matches!(
            g.goal_paths_avoiding(&goal, 0.5, &[0, 1, 2, 3, 4]),
            Err(GraphError::Unreachable)
        ));
    }

    #[test]
    fn disjoint_episode_sets() {
        assert!(disjoint(&[1, 3, 5], &[2, 4]));
        assert!(!disjoint(&[1, 3, 5], &[5]));
        assert!(disjoint(&[], &[1]));
    }
}
