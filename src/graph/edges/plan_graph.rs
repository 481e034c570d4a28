//! The graph loaded for planning (node ψ, weighted adjacency) with its shortest paths to a goal, and
//! `gas-etl paths`.

use super::*;

/// A loaded graph for planning: node ψ and weighted undirected adjacency.
#[derive(Debug, Clone)]
pub struct Graph {
    pub nodes: Nodes,
    pub graph: UnGraph<(), f64>,
    /// Content hash of the edges table it was loaded from (planners check it against their ψ).
    pub content_hash: Option<String>,
}

/// Shortest paths from every node to one inserted goal.
#[derive(Debug, Clone)]
pub struct GoalPaths {
    /// Nodes linked to the goal and their distances.
    pub goal_edges: Vec<(u32, f64)>,
    /// dist(v → g); infinite when unreachable.
    pub dist: Vec<f64>,
    /// Next node on v's path; `Some(K)` (K = number of nodes) means the goal itself.
    pub next_hop: Vec<Option<u32>>,
}

impl GoalPaths {
    /// The node sequence from `v` to the goal (excluding the goal), or None when unreachable.
    pub fn path(&self, v: u32) -> Option<Vec<u32>> {
        let k = self.dist.len() as u32;
        if !self.dist.get(v as usize)?.is_finite() {
            return None;
        }
        let mut out = vec![v];
        let mut cur = v;
        while let Some(n) = self.next_hop[cur as usize] {
            if n == k {
                break;
            }
            out.push(n);
            cur = n;
        }
        Some(out)
    }
}

impl Graph {
    /// Load `DIR/nodes.parquet` and `DIR/edges.parquet`.
    pub fn load(dir: &Path) -> Result<Self, GraphError> {
        let nodes_path = dir.join(crate::graph::cluster::NODES);
        let nodes = read_nodes(&nodes_path)?;
        let path = dir.join(EDGES);
        // the edges must have been built from these nodes
        if let Some(p) = artifact::table_info(&path)?.provenance()
            && let Some(h) = p.inputs.get("nodes")
            && *h != artifact::file_sha256(&nodes_path)?
        {
            return Err(GraphError::Invalid {
                path: path.clone(),
                msg: format!(
                    "it was built from another nodes table than {}; fix: rebuild the edges with `gas-etl graph \
                     --nodes {}`",
                    nodes_path.display(),
                    nodes_path.display()
                ),
            });
        }
        let mut g = UnGraph::<(), f64>::with_capacity(nodes.len() + 1, 0);
        for _ in 0..nodes.len() {
            g.add_node(());
        }
        for batch in artifact::open_batches(&path, 65536)? {
            let batch = batch.map_err(arrow_err(&path))?;
            let (mut s, mut d) = (Vec::new(), Vec::new());
            table::extend_u32(&batch, "src", &mut s).map_err(column_err(&path))?;
            table::extend_u32(&batch, "dst", &mut d).map_err(column_err(&path))?;
            let w = batch
                .column_by_name("weight")
                .and_then(|c| c.as_any().downcast_ref::<Float32Array>().cloned())
                .ok_or_else(|| {
                    column_err(&path)(ColumnError::Type {
                        name: "weight".into(),
                        found: "?".into(),
                        expected: "Float32".into(),
                    })
                })?;
            for i in 0..s.len() {
                if s[i] as usize >= nodes.len() || d[i] as usize >= nodes.len() {
                    return Err(GraphError::Invalid {
                        path: path.clone(),
                        msg: format!(
                            "edge row {i} names node {} beyond the {} nodes; fix: rebuild edges from these nodes",
                            s[i].max(d[i]),
                            nodes.len()
                        ),
                    });
                }
                g.add_edge(
                    NodeIndex::new(s[i] as usize),
                    NodeIndex::new(d[i] as usize),
                    w.value(i) as f64,
                );
            }
        }
        let content_hash = artifact::table_info(&path)?
            .provenance()
            .map(|p| p.content_hash);
        Ok(Self {
            nodes,
            graph: g,
            content_hash,
        })
    }

    /// Build from nodes and edges in memory.
    pub fn from_edges(nodes: Nodes, edges: &[Edge]) -> Self {
        let mut g = UnGraph::<(), f64>::with_capacity(nodes.len() + 1, edges.len());
        for _ in 0..nodes.len() {
            g.add_node(());
        }
        for e in edges {
            g.add_edge(
                NodeIndex::new(e.src as usize),
                NodeIndex::new(e.dst as usize),
                e.weight as f32 as f64,
            );
        }
        Self {
            nodes,
            graph: g,
            content_hash: None,
        }
    }

    /// Insert goal ψ as a fresh node linked to every v with d(g, v) < max(H, 1.2 · min_v d(g, v)), run
    /// Dijkstra from it, and derive each node's next hop. The graph itself is left unchanged.
    pub fn goal_paths(&self, goal: &[f32], h: f64) -> Result<GoalPaths, GraphError> {
        self.goal_paths_avoiding(goal, h, &[])
    }

    /// [`Graph::goal_paths`] with the nodes in `avoid` taken out of the graph: no edge touches them and the goal
    /// links to none of them, so every path goes around them (the planner's stall handling).
    pub fn goal_paths_avoiding(
        &self,
        goal: &[f32],
        h: f64,
        avoid: &[u32],
    ) -> Result<GoalPaths, GraphError> {
        let k = self.nodes.len();
        if goal.len() != self.nodes.dim {
            return Err(GraphError::GoalWidth {
                found: goal.len(),
                expected: self.nodes.dim,
            });
        }
        if goal.iter().any(|x| !x.is_finite()) {
            return Err(GraphError::GoalNonFinite);
        }
        let mut mask = vec![false; k];
        for &v in avoid {
            if let Some(m) = mask.get_mut(v as usize) {
                *m = true;
            }
        }
        let avoided = |v: usize| mask.get(v).copied().unwrap_or(false);
        let d: Vec<f64> = (0..k)
            .map(|v| {
                if avoided(v) {
                    f64::INFINITY
                } else {
                    dist(goal, self.nodes.row(v))
                }
            })
            .collect();
        let dmin = d.iter().copied().fold(f64::INFINITY, f64::min);
        let thr = h.max(1.2 * dmin);
        let goal_edges: Vec<(u32, f64)> = (0..k)
            .filter(|&v| d[v].is_finite() && (d[v] < thr || d[v] == dmin))
            .map(|v| (v as u32, d[v]))
            .collect();
        let mut g = self.graph.clone();
        if !avoid.is_empty() {
            g.retain_edges(|g, e| {
                let (a, b) = g.edge_endpoints(e).expect("a live edge");
                !avoided(a.index()) && !avoided(b.index())
            });
        }
        let gi = g.add_node(());
        for &(v, w) in &goal_edges {
            g.add_edge(gi, NodeIndex::new(v as usize), w);
        }
        let scores = petgraph::algo::dijkstra(&g, gi, None, |e| *e.weight());
        let mut dist_to = vec![f64::INFINITY; k + 1];
        for (n, s) in scores {
            dist_to[n.index()] = s;
        }
        if dist_to[..k].iter().all(|x| !x.is_finite()) {
            return Err(GraphError::Unreachable);
        }
        // Next hop: among neighbours settled before v (ordered by (dist, id)), the one minimising w + dist(u).
        let rank_key = |v: usize| (dist_to[v], if v == k { 0 } else { v + 1 });
        let next_hop: Vec<Option<u32>> = (0..k)
            .into_par_iter()
            .map(|v| {
                if !dist_to[v].is_finite() {
                    return None;
                }
                let mut best: Option<(f64, (f64, usize), usize)> = None;
                for e in g.edges(NodeIndex::new(v)) {
                    let u = if e.source().index() == v {
                        e.target().index()
                    } else {
                        e.source().index()
                    };
                    if u == v || !dist_to[u].is_finite() || rank_key(u) >= rank_key(v) {
                        continue;
                    }
                    let c = *e.weight() + dist_to[u];
                    let cand = (c, rank_key(u), u);
                    if best.is_none_or(|b| (cand.0, cand.1) < (b.0, b.1)) {
                        best = Some(cand);
                    }
                }
                best.map(|b| b.2 as u32)
            })
            .collect();
        dist_to.truncate(k);
        Ok(GoalPaths {
            goal_edges,
            dist: dist_to,
            next_hop,
        })
    }
}

use petgraph::visit::EdgeRef;

/// `gas-etl paths`: the shortest-path table of one goal.
pub fn write_paths(
    graph: &Graph,
    goal: &[f32],
    h: f64,
    out: &Path,
    inputs: BTreeMap<String, String>,
) -> Result<(TableSummary, GoalPaths), GraphError> {
    let gp = graph.goal_paths(goal, h)?;
    let k = graph.nodes.len();
    #[derive(Serialize)]
    struct PathsConfig<'a> {
        way_steps: f64,
        goal_psi: &'a [f32],
    }
    let prov = Provenance::new(
        schema::PATHS,
        &PathsConfig {
            way_steps: h,
            goal_psi: goal,
        },
        inputs,
    );
    let dist: Float64Array = gp
        .dist
        .iter()
        .map(|d| d.is_finite().then_some(*d))
        .collect();
    let next: UInt32Array = gp.next_hop.iter().copied().collect();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from((0..k as u32).collect::<Vec<_>>())),
        Arc::new(dist),
        Arc::new(next),
    ];
    let batch = RecordBatch::try_new(schema::paths(), cols).map_err(arrow_err(out))?;
    let summary = artifact::write_table(out, schema::paths(), &[batch], prov)?;
    Ok((summary, gp))
}
