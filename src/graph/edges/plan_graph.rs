//! The graph loaded for planning (node ψ, weighted adjacency) with its shortest paths to a goal, and
//! `gas-etl paths`.

use std::cmp::{Ordering, Reverse};
use std::collections::BinaryHeap;

use super::*;

/// A loaded graph for planning: node ψ and weighted undirected adjacency.
#[derive(Debug, Clone)]
pub struct Graph {
    pub nodes: Nodes,
    /// The edges in compressed rows, both directions ([`Graph::edges`] lists each once).
    adj: Adjacency,
    /// Content hash of the edges table it was loaded from (planners check it against their ψ).
    pub content_hash: Option<String>,
}

/// Undirected weighted adjacency in compressed rows: node v's neighbours and weights are
/// `nbr[off[v]..off[v + 1]]` and `w[..]` alike.
#[derive(Debug, Clone)]
struct Adjacency {
    off: Vec<usize>,
    nbr: Vec<u32>,
    w: Vec<f64>,
}

impl Adjacency {
    fn new(k: usize, edges: &[(u32, u32, f64)]) -> Self {
        let mut deg = vec![0usize; k + 1];
        for &(a, b, _) in edges {
            deg[a as usize] += 1;
            if a != b {
                deg[b as usize] += 1;
            }
        }
        let mut off = Vec::with_capacity(k + 1);
        let mut at = 0;
        for d in &deg[..k] {
            off.push(at);
            at += d;
        }
        off.push(at);
        let mut fill = off[..k].to_vec();
        let (mut nbr, mut w) = (vec![0u32; at], vec![0.0f64; at]);
        let mut put = |from: u32, to: u32, weight: f64| {
            let i = &mut fill[from as usize];
            nbr[*i] = to;
            w[*i] = weight;
            *i += 1;
        };
        for &(a, b, weight) in edges {
            put(a, b, weight);
            if a != b {
                put(b, a, weight);
            }
        }
        Self { off, nbr, w }
    }

    fn neighbours(&self, v: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let r = self.off[v]..self.off[v + 1];
        self.nbr[r.clone()]
            .iter()
            .zip(&self.w[r])
            .map(|(&u, &w)| (u as usize, w))
    }
}

/// A heap entry of Dijkstra: a tentative distance (ordered by `total_cmp`) and its node.
#[derive(PartialEq)]
struct Tentative(f64, u32);

impl Eq for Tentative {}

impl PartialOrd for Tentative {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Tentative {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0).then(self.1.cmp(&other.1))
    }
}

/// Dijkstra over `adj` from the nodes whose `dist` is finite on entry (their tentative distances), relaxing only
/// into nodes where `open` holds; `dist` holds the settled distances on return. Each distance is the least
/// `dist(u) + w(u, v)` over v's neighbours, in f64 as any Dijkstra computes it, whatever the order of the heap.
fn dijkstra(adj: &Adjacency, dist: &mut [f64], seeds: &[usize], open: impl Fn(usize) -> bool) {
    let mut heap: BinaryHeap<Reverse<Tentative>> = seeds
        .iter()
        .map(|&v| Reverse(Tentative(dist[v], v as u32)))
        .collect();
    let mut settled = vec![false; dist.len()];
    while let Some(Reverse(Tentative(d, v))) = heap.pop() {
        let v = v as usize;
        if settled[v] || d > dist[v] {
            continue;
        }
        settled[v] = true;
        for (u, w) in adj.neighbours(v) {
            let nd = d + w;
            if !settled[u] && open(u) && nd < dist[u] {
                dist[u] = nd;
                heap.push(Reverse(Tentative(nd, u as u32)));
            }
        }
    }
}

/// Shortest paths from every node to one inserted goal.
#[derive(Debug, Clone)]
pub struct GoalPaths {
    /// Nodes linked to the goal and their distances, in node order; the goal's nearest node is always among them.
    pub goal_edges: Vec<(u32, f64)>,
    /// dist(v → g); infinite when unreachable.
    pub dist: Vec<f64>,
    /// Next node on v's path; `Some(K)` (K = number of nodes) means the goal itself.
    pub next_hop: Vec<Option<u32>>,
}

impl GoalPaths {
    /// The weight of v's link to the goal, if it has one.
    fn goal_link(&self, v: usize) -> Option<f64> {
        let i = self
            .goal_edges
            .binary_search_by_key(&(v as u32), |e| e.0)
            .ok()?;
        Some(self.goal_edges[i].1)
    }

    /// The least ψ-distance from the goal to a node left in the graph (it sets which nodes link to the goal).
    fn dmin(&self) -> f64 {
        self.goal_edges
            .iter()
            .map(|e| e.1)
            .fold(f64::INFINITY, f64::min)
    }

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

    /// v's next hop: among its neighbours settled before it (ordered by (dist, id), the goal first), the one
    /// minimising w + dist(u); None when v is unreachable.
    fn next_hop_of(&self, adj: &Adjacency, v: usize) -> Option<u32> {
        let k = self.dist.len();
        if !self.dist[v].is_finite() {
            return None;
        }
        let rank_key = |u: usize| (self.dist[u], u + 1);
        // the goal: distance 0, rank (0, 0), ahead of every node
        let mut best: Option<(f64, (f64, usize), usize)> =
            self.goal_link(v).map(|w| (w + 0.0, (0.0, 0), k));
        for (u, w) in adj.neighbours(v) {
            if u == v || !self.dist[u].is_finite() || rank_key(u) >= rank_key(v) {
                continue;
            }
            let cand = (w + self.dist[u], rank_key(u), u);
            if best.is_none_or(|b| (cand.0, cand.1) < (b.0, b.1)) {
                best = Some(cand);
            }
        }
        best.map(|b| b.2 as u32)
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
        let mut edges = Vec::new();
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
                edges.push((s[i], d[i], w.value(i) as f64));
            }
        }
        let content_hash = artifact::table_info(&path)?
            .provenance()
            .map(|p| p.content_hash);
        Ok(Self::with_edges(nodes, &edges, content_hash))
    }

    /// Build from nodes and edges in memory.
    pub fn from_edges(nodes: Nodes, edges: &[Edge]) -> Self {
        let edges = edges
            .iter()
            .map(|e| (e.src, e.dst, e.weight as f32 as f64))
            .collect::<Vec<_>>();
        Self::with_edges(nodes, &edges, None)
    }

    fn with_edges(nodes: Nodes, edges: &[(u32, u32, f64)], content_hash: Option<String>) -> Self {
        let adj = Adjacency::new(nodes.len(), edges);
        Self {
            nodes,
            adj,
            content_hash,
        }
    }

    /// Every edge once, as (src, dst, weight) with src ≤ dst, in src order.
    pub fn edges(&self) -> impl Iterator<Item = (u32, u32, f64)> + '_ {
        (0..self.nodes.len()).flat_map(move |v| {
            self.adj
                .neighbours(v)
                .filter(move |&(u, _)| v <= u)
                .map(move |(u, w)| (v as u32, u as u32, w))
        })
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
        let d: Vec<f64> = (0..k)
            .map(|v| {
                if mask[v] {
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
        // the goal is settled first at distance 0: each node it links to starts at 0 + w
        let mut dist_to = vec![f64::INFINITY; k];
        for &(v, w) in &goal_edges {
            dist_to[v as usize] = 0.0 + w;
        }
        let seeds: Vec<usize> = goal_edges.iter().map(|e| e.0 as usize).collect();
        dijkstra(&self.adj, &mut dist_to, &seeds, |u| !mask[u]);
        if dist_to.iter().all(|x| !x.is_finite()) {
            return Err(GraphError::Unreachable);
        }
        let mut paths = GoalPaths {
            goal_edges,
            dist: dist_to,
            next_hop: Vec::new(),
        };
        paths.next_hop = (0..k)
            .into_par_iter()
            .map(|v| paths.next_hop_of(&self.adj, v))
            .collect();
        Ok(paths)
    }

    /// `paths` (towards `goal`, with the nodes of `avoid` but its last taken out) with the last node of `avoid`
    /// taken out too: the same table as [`Graph::goal_paths_avoiding`] with all of `avoid`, value for value,
    /// recomputed only over the nodes whose path went through that node. Those are the only ones whose
    /// distance or next hop can change, unless it was the goal's nearest node, which changes the goal's links:
    /// then every path is recomputed.
    pub fn goal_paths_without(
        &self,
        paths: &GoalPaths,
        goal: &[f32],
        h: f64,
        avoid: &[u32],
    ) -> Result<GoalPaths, GraphError> {
        let k = self.nodes.len();
        let Some(&v) = avoid.last() else {
            return self.goal_paths(goal, h);
        };
        let v = v as usize;
        if v >= k
            || goal.len() != self.nodes.dim
            || paths.dist.len() != k
            || dist(goal, self.nodes.row(v)) <= paths.dmin()
        {
            return self.goal_paths_avoiding(goal, h, avoid);
        }
        // the nodes whose next-hop chain reaches v, v included (0: not yet known, 1: through v, 2: not)
        let mut through = vec![0u8; k];
        through[v] = 1;
        let mut chain = Vec::new();
        for x in 0..k {
            let mut cur = x;
            let found = loop {
                if through[cur] != 0 {
                    break through[cur];
                }
                chain.push(cur);
                match paths.next_hop[cur] {
                    Some(n) if (n as usize) < k => cur = n as usize,
                    _ => break 2,
                }
            };
            for &c in &chain {
                through[c] = found;
            }
            chain.clear();
        }
        let inside = |u: usize| through[u] == 1;
        let mut out = paths.clone();
        out.goal_edges.retain(|e| e.0 as usize != v);
        let region: Vec<usize> = (0..k).filter(|&u| inside(u)).collect();
        for &u in &region {
            out.dist[u] = f64::INFINITY;
        }
        // each node of the region starts from its best link out of it: the goal, or a settled neighbour
        let mut seeds = Vec::new();
        for &u in &region {
            if u == v {
                continue;
            }
            let mut best = out.goal_link(u).map_or(f64::INFINITY, |w| w + 0.0);
            for (n, w) in self.adj.neighbours(u) {
                if !inside(n) && out.dist[n].is_finite() {
                    best = best.min(out.dist[n] + w);
                }
            }
            if best.is_finite() {
                out.dist[u] = best;
                seeds.push(u);
            }
        }
        dijkstra(&self.adj, &mut out.dist, &seeds, |u| inside(u) && u != v);
        if out.dist.iter().all(|x| !x.is_finite()) {
            return Err(GraphError::Unreachable);
        }
        for &u in &region {
            out.next_hop[u] = out.next_hop_of(&self.adj, u);
        }
        Ok(out)
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use petgraph::graph::{NodeIndex, UnGraph};
    use rand_chacha::ChaCha8Rng;
    use rand_core::{Rng, SeedableRng};

    /// The plain twin: the whole graph copied into petgraph with the avoided nodes' edges dropped and the goal
    /// added as a node, petgraph's Dijkstra from it, and each next hop by the same rule.
    fn reference(
        g: &Graph,
        goal: &[f32],
        h: f64,
        avoid: &[u32],
    ) -> Option<(Vec<f64>, Vec<Option<u32>>)> {
        let k = g.nodes.len();
        let gone = |v: usize| avoid.contains(&(v as u32));
        let d: Vec<f64> = (0..k)
            .map(|v| {
                if gone(v) {
                    f64::INFINITY
                } else {
                    dist(goal, g.nodes.row(v))
                }
            })
            .collect();
        let dmin = d.iter().copied().fold(f64::INFINITY, f64::min);
        let thr = h.max(1.2 * dmin);
        let mut pg = UnGraph::<(), f64>::new_undirected();
        for _ in 0..=k {
            pg.add_node(());
        }
        for (a, b, w) in g.edges() {
            if !gone(a as usize) && !gone(b as usize) {
                pg.add_edge(NodeIndex::new(a as usize), NodeIndex::new(b as usize), w);
            }
        }
        for v in (0..k).filter(|&v| d[v].is_finite() && (d[v] < thr || d[v] == dmin)) {
            pg.add_edge(NodeIndex::new(k), NodeIndex::new(v), d[v]);
        }
        let mut dist_to = vec![f64::INFINITY; k + 1];
        for (n, s) in petgraph::algo::dijkstra(&pg, NodeIndex::new(k), None, |e| *e.weight()) {
            dist_to[n.index()] = s;
        }
        if dist_to[..k].iter().all(|x| !x.is_finite()) {
            return None;
        }
        let rank = |v: usize| (dist_to[v], if v == k { 0 } else { v + 1 });
        let next = (0..k)
            .map(|v| {
                use petgraph::visit::EdgeRef;
                if !dist_to[v].is_finite() {
                    return None;
                }
                pg.edges(NodeIndex::new(v))
                    .map(|e| {
                        let u = if e.source().index() == v {
                            e.target().index()
                        } else {
                            e.source().index()
                        };
                        (*e.weight() + dist_to[u], rank(u), u)
                    })
                    .filter(|c| c.2 != v && c.0.is_finite() && c.1 < rank(v))
                    .min_by(|a, b| (a.0, a.1).partial_cmp(&(b.0, b.1)).unwrap())
                    .map(|c| c.2 as u32)
            })
            .collect();
        dist_to.truncate(k);
        Some((dist_to, next))
    }

    fn unit(rng: &mut ChaCha8Rng) -> f32 {
        (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Random graphs on the plane: points linked within a radius (some pairs twice), ψ-distance weights.
    fn random_graph(rng: &mut ChaCha8Rng, k: usize) -> Graph {
        let psi: Vec<f32> = (0..2 * k).map(|_| 10.0 * unit(rng)).collect();
        let nodes = Nodes { psi, dim: 2 };
        let radius = 1.5 + 2.0 * unit(rng) as f64;
        let mut edges = Vec::new();
        for a in 0..k {
            for b in a + 1..k {
                let w = dist(nodes.row(a), nodes.row(b));
                if w < radius {
                    edges.push((a as u32, b as u32, w as f32 as f64));
                    if rng.next_u64().is_multiple_of(50) {
                        edges.push((b as u32, a as u32, (w * 1.5) as f32 as f64));
                    }
                }
            }
        }
        Graph::with_edges(nodes, &edges, None)
    }

    fn same(what: &str, a: &GoalPaths, b: &(Vec<f64>, Vec<Option<u32>>)) {
        let bits = |x: &[f64]| x.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.dist), bits(&b.0), "{what}: distances");
        assert_eq!(a.next_hop, b.1, "{what}: next hops");
    }

    #[test]
    fn shortest_paths_match_petgraph_and_taking_nodes_out_one_by_one_matches_recomputing() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut incremental, mut recomputed) = (0, 0);
        for case in 0..60 {
            let k = 20 + (rng.next_u64() % 120) as usize;
            let g = random_graph(&mut rng, k);
            let goal = [10.0 * unit(&mut rng), 10.0 * unit(&mut rng)];
            let h = 0.5 + 2.0 * unit(&mut rng) as f64;
            let mut avoid: Vec<u32> = Vec::new();
            let Some(want) = reference(&g, &goal, h, &avoid) else {
                assert!(matches!(
                    g.goal_paths(&goal, h),
                    Err(GraphError::Unreachable)
                ));
                continue;
            };
            let mut paths = g.goal_paths(&goal, h).unwrap();
            same(&format!("case {case}, whole graph"), &paths, &want);
            // take out nodes as the planner does: mostly reachable ones, now and then the goal's nearest
            for step in 0..k / 2 {
                let v = if step % 7 == 3 {
                    (0..k)
                        .filter(|v| !avoid.contains(&(*v as u32)))
                        .min_by(|&a, &b| {
                            dist(&goal, g.nodes.row(a)).total_cmp(&dist(&goal, g.nodes.row(b)))
                        })
                        .unwrap() as u32
                } else {
                    (rng.next_u64() % k as u64) as u32
                };
                if avoid.contains(&v) {
                    continue;
                }
                avoid.push(v);
                let what = format!(
                    "case {case}, node {v} out after {:?}",
                    &avoid[..avoid.len() - 1]
                );
                let fast = g.goal_paths_without(&paths, &goal, h, &avoid);
                match reference(&g, &goal, h, &avoid) {
                    None => {
                        assert!(matches!(fast, Err(GraphError::Unreachable)), "{what}");
                        avoid.pop();
                    }
                    Some(want) => {
                        let fast = fast.unwrap();
                        same(&what, &fast, &want);
                        let whole = g.goal_paths_avoiding(&goal, h, &avoid).unwrap();
                        assert_eq!(fast.goal_edges, whole.goal_edges, "{what}: goal links");
                        if dist(&goal, g.nodes.row(v as usize)) <= paths.dmin() {
                            recomputed += 1;
                        } else {
                            incremental += 1;
                        }
                        paths = fast;
                    }
                }
            }
        }
        // both ways of taking a node out were exercised
        assert!(
            incremental > 500 && recomputed > 20,
            "{incremental} incremental, {recomputed} recomputed"
        );
    }
}
