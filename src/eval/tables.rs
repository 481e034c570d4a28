//! The evaluation's tables (`eval.parquet`, `trajectories.parquet`) and the success summaries read from them.

use super::*;

/// Write one record batch of `cols` as the table `schema_id` at `out`.
pub(super) fn write_one_batch(
    out: &Path,
    schema: arrow_schema::SchemaRef,
    cols: Vec<ArrayRef>,
    schema_id: &str,
    cfg: &EvalConfig,
    inputs: BTreeMap<String, String>,
) -> Result<TableSummary, ArtifactError> {
    let batch =
        RecordBatch::try_new(schema.clone(), cols).map_err(|source| ArtifactError::Arrow {
            path: out.to_path_buf(),
            source,
        })?;
    artifact::write_table(
        out,
        schema,
        &[batch],
        Provenance::new(schema_id, cfg, inputs),
    )
}

/// Write `eval.parquet`.
pub fn write_results(
    results: &[EpisodeResult],
    out: &Path,
    cfg: &EvalConfig,
    inputs: BTreeMap<String, String>,
) -> Result<TableSummary, ArtifactError> {
    let schema = crate::artifact::schema::eval();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(
            results.iter().map(|r| r.task as u32).collect::<Vec<_>>(),
        )),
        Arc::new(UInt32Array::from(
            results.iter().map(|r| r.episode as u32).collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            results.iter().map(|r| r.seed).collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(
            results.iter().map(|r| r.success).collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            results.iter().map(|r| r.steps).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            results.iter().map(|r| r.ret).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            results
                .iter()
                .map(|r| r.missed.as_ref().map(|m| m.join(",")))
                .collect::<Vec<_>>(),
        )),
    ];
    write_one_batch(
        out,
        schema,
        cols,
        crate::artifact::schema::EVAL,
        cfg,
        inputs,
    )
}

/// The xy of every node's seed state (for trajectory plots), looked up in the transitions table the graph
/// was built from.
pub fn node_seed_xy(graph_dir: &Path, transitions: &Path) -> Result<Vec<[f32; 2]>, EvalError> {
    let nodes = graph_dir.join(crate::graph::cluster::NODES);
    let (mut eps, mut ts) = (Vec::new(), Vec::new());
    for b in artifact::read_batches_parallel(&nodes, 1 << 16)? {
        let col = |e: crate::artifact::table::ColumnError| {
            EvalError::Refused(format!("{}: {e}", nodes.display()))
        };
        crate::artifact::table::extend_u32(&b, "seed_episode", &mut eps).map_err(col)?;
        crate::artifact::table::extend_u32(&b, "seed_t", &mut ts).map_err(col)?;
    }
    let data = crate::training::transitions::read_transitions(transitions)?;
    let at: std::collections::HashMap<(u32, u32), usize> = (0..data.len())
        .map(|i| ((data.episode[i], data.t[i]), i))
        .collect();
    eps.iter()
        .zip(&ts)
        .enumerate()
        .map(|(v, (&ep, &t))| {
            at.get(&(ep, t)).map(|&i| xy(data.row(i))).ok_or_else(|| {
                EvalError::Refused(format!(
                    "{}: node {v} was seeded at episode {ep}, t {t}, which is not a row; fix: pass the transitions the graph was built from",
                    transitions.display()
                ))
            })
        })
        .collect()
}

/// Write `trajectories.parquet` (schema trajectories.v5) from results recorded with trajectories.
pub fn write_trajectories(
    results: &[EpisodeResult],
    node_xy: Option<&[[f32; 2]]>,
    out: &Path,
    cfg: &EvalConfig,
    inputs: BTreeMap<String, String>,
) -> Result<TableSummary, ArtifactError> {
    use arrow_array::builder::{BooleanBuilder, Float32Builder, StringBuilder, UInt32Builder};
    let (mut task, mut episode, mut step) = (
        UInt32Builder::new(),
        UInt32Builder::new(),
        UInt32Builder::new(),
    );
    let (mut x, mut y, mut gx, mut gy) = (
        Float32Builder::new(),
        Float32Builder::new(),
        Float32Builder::new(),
        Float32Builder::new(),
    );
    let (mut aim, mut node, mut sx, mut sy) = (
        StringBuilder::new(),
        UInt32Builder::new(),
        Float32Builder::new(),
        Float32Builder::new(),
    );
    let (mut lost, mut remaining, mut blocked, mut goal_distance) = (
        BooleanBuilder::new(),
        Float32Builder::new(),
        BooleanBuilder::new(),
        Float32Builder::new(),
    );
    let mut upright = Float32Builder::new();
    for r in results {
        let Some(t) = &r.trajectory else { continue };
        for (i, row) in t.rows.iter().enumerate() {
            let (p, a) = (&row.xy, &row.aim);
            lost.append_value(row.decision.lost);
            remaining.append_option(row.decision.remaining.map(|d| d as f32));
            blocked.append_value(row.decision.blocked);
            goal_distance.append_value(row.goal_distance as f32);
            upright.append_option(row.upright);
            task.append_value(r.task as u32);
            episode.append_value(r.episode as u32);
            step.append_value(i as u32);
            x.append_value(p[0]);
            y.append_value(p[1]);
            gx.append_value(t.goal_xy[0]);
            gy.append_value(t.goal_xy[1]);
            match a {
                Aim::Node(v) => {
                    aim.append_value("node");
                    node.append_value(*v);
                    match node_xy.and_then(|n| n.get(*v as usize)) {
                        Some(q) => {
                            sx.append_value(q[0]);
                            sy.append_value(q[1]);
                        }
                        None => {
                            sx.append_null();
                            sy.append_null();
                        }
                    }
                }
                Aim::Goal | Aim::End => {
                    aim.append_value(if *a == Aim::Goal { "goal" } else { "end" });
                    node.append_null();
                    sx.append_null();
                    sy.append_null();
                }
            }
        }
    }
    let schema = crate::artifact::schema::trajectories();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(task.finish()),
        Arc::new(episode.finish()),
        Arc::new(step.finish()),
        Arc::new(x.finish()),
        Arc::new(y.finish()),
        Arc::new(aim.finish()),
        Arc::new(node.finish()),
        Arc::new(sx.finish()),
        Arc::new(sy.finish()),
        Arc::new(gx.finish()),
        Arc::new(gy.finish()),
        Arc::new(lost.finish()),
        Arc::new(remaining.finish()),
        Arc::new(blocked.finish()),
        Arc::new(goal_distance.finish()),
        Arc::new(upright.finish()),
    ];
    write_one_batch(
        out,
        schema,
        cols,
        crate::artifact::schema::TRAJECTORIES,
        cfg,
        inputs,
    )
}

/// Per-task success rates (%), in task order, and their mean.
pub fn success_table(results: &[EpisodeResult]) -> (Vec<(usize, f64, usize)>, f64) {
    let mut by: BTreeMap<usize, (usize, usize)> = BTreeMap::new();
    for r in results {
        let e = by.entry(r.task).or_default();
        e.0 += r.success as usize;
        e.1 += 1;
    }
    let rows: Vec<(usize, f64, usize)> = by
        .into_iter()
        .map(|(t, (s, n))| (t, 100.0 * s as f64 / n.max(1) as f64, n))
        .collect();
    let mean = rows.iter().map(|r| r.1).sum::<f64>() / rows.len().max(1) as f64;
    (rows, mean)
}

/// Per task, how many failed episodes ended with each of the goal's objects unmatched (tasks without failed
/// episodes, or environments without an object layout, are left out).
pub fn missed_table(results: &[EpisodeResult]) -> BTreeMap<usize, BTreeMap<&'static str, usize>> {
    let mut by: BTreeMap<usize, BTreeMap<&'static str, usize>> = BTreeMap::new();
    for r in results.iter().filter(|r| !r.success) {
        let Some(m) = &r.missed else { continue };
        let e = by.entry(r.task).or_default();
        for name in m {
            *e.entry(name).or_default() += 1;
        }
    }
    by
}

/// Goal attempts over all episodes, and the successful episodes that had at least one.
pub fn attempt_totals(results: &[EpisodeResult]) -> (usize, usize) {
    let attempts = results.iter().map(|r| r.goal_attempts).sum();
    let won = results
        .iter()
        .filter(|r| r.goal_attempts > 0 && r.success)
        .count();
    (attempts, won)
}

/// Stall handling over a set of results: nodes taken out in all, and the episodes that took any out.
pub fn blocked_totals(results: &[EpisodeResult]) -> (usize, usize) {
    let nodes = results.iter().map(|r| r.blocked).sum();
    let episodes = results.iter().filter(|r| r.blocked > 0).count();
    (nodes, episodes)
}
