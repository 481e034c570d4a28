//! The stage runners: one stage built into its `.partial` directory from its inputs' directories. Each returns
//! what it built as a [`Built`]: the figures that `stage.json`, `summary.json` and the printed summary all show.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use serde_json::{Value, json};

use super::cache::link_or_copy;
use super::{Pipeline, PipelineError, Reporter, RunOptions, Stage, finite, io_err, stage_err};
use crate::eval::EvalRun;
use crate::graph::{cluster, edges, te};
use crate::{artifact, eval, ingest, policy, tdr};

/// What one stage built: its key figures, and whether a training stage resumed from a checkpoint.
#[derive(Debug, Default)]
pub(super) struct Built {
    pub figures: BTreeMap<String, Value>,
    pub resumed: bool,
}

impl Built {
    fn put(&mut self, key: &str, v: Value) {
        self.figures.insert(key.into(), v);
    }
}

/// Everything a stage runner reads: the pipeline, the run's options, its inputs' directories, where it writes.
struct Ctx<'a> {
    p: &'a Pipeline,
    opts: &'a RunOptions,
    stage: Stage,
    dirs: &'a BTreeMap<Stage, PathBuf>,
    out: &'a Path,
    rep: &'a dyn Reporter,
    bar: ProgressBar,
}

impl Ctx<'_> {
    fn transitions(&self) -> PathBuf {
        self.dirs[&Stage::Ingest].join("transitions.parquet")
    }

    fn err<E: std::error::Error + Send + Sync + 'static>(&self) -> impl Fn(E) -> PipelineError {
        stage_err(self.stage)
    }
}

/// Build one stage into `out` (its `.partial` directory).
pub(super) fn run_stage(
    p: &Pipeline,
    opts: &RunOptions,
    stage: Stage,
    dirs: &BTreeMap<Stage, PathBuf>,
    out: &Path,
    rep: &dyn Reporter,
) -> Result<Built, PipelineError> {
    let c = Ctx {
        p,
        opts,
        stage,
        dirs,
        out,
        rep,
        bar: rep.bar(stage),
    };
    let built = match stage {
        Stage::Ingest => ingest_stage(&c),
        Stage::TrainTdr => train_tdr(&c),
        Stage::Embed => embed(&c),
        Stage::TeFilter => te_filter(&c),
        Stage::Cluster => cluster_stage(&c),
        Stage::Graph => graph_stage(&c),
        Stage::TrainPolicy => train_policy(&c),
        Stage::Eval => eval_stage(&c),
    }?;
    c.bar.finish_and_clear();
    Ok(built)
}

fn ingest_stage(c: &Ctx) -> Result<Built, PipelineError> {
    let mut b = Built::default();
    let cfg = &c.p.ingest;
    let (train, val) = c.p.data_files();
    // a file of another maze or kind of data has the dataset's widths: its content says what it is
    for f in std::iter::once(&train).chain(&val) {
        ingest::check_maze_content(f, &c.p.dataset).map_err(c.err())?;
    }
    let rows = match ingest::ingest(&train, c.out, cfg, true, &c.bar).map_err(c.err())? {
        ingest::Outcome::Written(s) => s.rows,
        ingest::Outcome::UpToDate { path, .. } => {
            artifact::table_info(&path).map_err(c.err())?.rows
        }
    };
    b.put("rows", json!(rows));
    if let Some(v) = val {
        c.bar.reset();
        let vdir = c.out.join("val");
        if let Some(s) = ingest::ingest(&v, &vdir, cfg, true, &c.bar)
            .map_err(c.err())?
            .written()
        {
            b.put("val_rows", json!(s.rows));
        }
    }
    Ok(b)
}

fn train_tdr(c: &Ctx) -> Result<Built, PipelineError> {
    let mut b = Built::default();
    let val_transitions = c.dirs[&Stage::Ingest].join("val/transitions.parquet");
    let val = val_transitions
        .exists()
        .then_some(val_transitions.as_path());
    let cfg = c.p.tdr.clone().with_threads(c.opts.train_threads);
    let r = tdr::train(&c.transitions(), val, c.out, &cfg, true, &c.bar).map_err(c.err())?;
    b.resumed = r.resumed_from.is_some();
    b.put("steps", json!(r.steps));
    b.put("backend", json!(crate::training::backend_name()));
    if let Some(s) = r.resumed_from {
        b.put("resumed_from", json!(s));
    }
    if let Some(m) = r.last {
        b.put("loss", finite(m.loss));
        b.put("mean_distance", finite(m.mean_distance));
        b.put("steps_per_s", finite(m.steps_per_s));
        if let Some(v) = m.val_loss {
            b.put("val_loss", finite(v));
        }
    }
    Ok(b)
}

fn embed(c: &Ctx) -> Result<Built, PipelineError> {
    let mut b = Built::default();
    let out = c.out.join("embeddings.parquet");
    let s = tdr::embed(
        &c.dirs[&Stage::TrainTdr],
        &c.transitions(),
        &out,
        true,
        &c.bar,
    )
    .map_err(c.err())?;
    if let Some(s) = s.written() {
        b.put("rows", json!(s.rows));
    }
    Ok(b)
}

fn te_filter(c: &Ctx) -> Result<Built, PipelineError> {
    let mut b = Built::default();
    let emb = c.dirs[&Stage::Embed].join("embeddings.parquet");
    let out = c.out.join("te.parquet");
    if let Some((s, kept)) = te::run(&emb, &out, &c.p.te, true)
        .map_err(c.err())?
        .written()
    {
        b.put("rows", json!(s.rows));
        b.put("kept", json!(kept));
        b.put("kept_fraction", finite(kept as f64 / s.rows.max(1) as f64));
    }
    Ok(b)
}

fn cluster_stage(c: &Ctx) -> Result<Built, PipelineError> {
    let mut b = Built::default();
    let emb = c.dirs[&Stage::Embed].join("embeddings.parquet");
    let te_path = c.dirs[&Stage::TeFilter].join("te.parquet");
    let te_arg = (!c.p.cluster.all_states).then_some(te_path.as_path());
    let t = c.transitions();
    let cfg = &c.p.cluster;
    if let Some(w) = cluster::run(&emb, te_arg, Some(&t), c.out, cfg, true)
        .map_err(c.err())?
        .written()
    {
        let cluster::Written { nodes, members } = *w;
        b.put("nodes", json!(nodes.rows));
        b.put("members", json!(members.rows));
    }
    Ok(b)
}

fn graph_stage(c: &Ctx) -> Result<Built, PipelineError> {
    let mut b = Built::default();
    // The graph directory holds the whole graph (nodes, members and edges) for eval, plan and analysts.
    let cdir = &c.dirs[&Stage::Cluster];
    for f in [cluster::NODES, cluster::MEMBERS] {
        link_or_copy(&cdir.join(f), &c.out.join(f))?;
    }
    // a copy, not a link: the graph stage adds its edges to this manifest
    let manifest = cdir.join("manifest.json");
    std::fs::copy(&manifest, c.out.join("manifest.json")).map_err(io_err(&manifest))?;
    let nodes_path = c.out.join(cluster::NODES);
    if let Some(edges::Written {
        summary,
        bridges,
        stitches,
        nodes,
    }) = edges::run(&nodes_path, c.out, &c.p.graph, true)
        .map_err(c.err())?
        .written()
    {
        b.put("nodes", json!(nodes));
        b.put("edges", json!(summary.rows));
        b.put("bridges", json!(bridges));
        b.put("stitch_links", json!(stitches));
    }
    Ok(b)
}

fn train_policy(c: &Ctx) -> Result<Built, PipelineError> {
    let mut b = Built::default();
    let tdr_dir = &c.dirs[&Stage::TrainTdr];
    let cfg = c.p.policy.clone().with_threads(c.opts.train_threads);
    let r = policy::train(&c.transitions(), tdr_dir, c.out, &cfg, true, &c.bar).map_err(c.err())?;
    b.resumed = r.resumed_from.is_some();
    b.put("steps", json!(r.steps));
    if let Some(s) = r.resumed_from {
        b.put("resumed_from", json!(s));
    }
    if let Some(m) = r.last {
        b.put("loss", finite(m.loss));
        b.put("value_loss", finite(m.value_loss));
        b.put("critic_loss", finite(m.critic_loss));
        b.put("actor_loss", finite(m.actor_loss));
    }
    Ok(b)
}

fn eval_stage(c: &Ctx) -> Result<Built, PipelineError> {
    let mut b = Built::default();
    let run = EvalRun {
        python: crate::eval::env::resolve_python(c.opts.python.as_deref(), &|m| c.rep.say(m))
            .map_err(c.err())?,
        script: crate::eval::env::bridge_script(),
        knobs: c.p.eval_knobs,
    };
    let cfg = &c.p.eval;
    let o = eval::evaluate_to_dir(
        &c.dirs[&Stage::TrainPolicy],
        &c.dirs[&Stage::TrainTdr],
        &c.dirs[&Stage::Graph],
        Some(&c.transitions()),
        cfg,
        &run,
        c.out,
        &c.bar,
    )
    .map_err(c.err())?;
    let (rows, mean) = eval::success_table(&o.results);
    let per_task: BTreeMap<String, Value> = rows
        .iter()
        .map(|(t, pct, _)| (t.to_string(), finite(*pct)))
        .collect();
    b.put("env", json!(cfg.env));
    b.put("episodes_per_task", json!(cfg.episodes));
    b.put("success_per_task", json!(per_task));
    b.put("success", finite(mean));
    let missed = eval::missed_table(&o.results);
    if !missed.is_empty() {
        // serde_json writes the task ids as string keys
        b.put("failed_missed_per_task", json!(missed));
    }
    if cfg.stall_decisions > 0 {
        let (nodes, episodes) = eval::blocked_totals(&o.results);
        b.put("stall_nodes_taken_out", json!(nodes));
        b.put("stall_episodes", json!(episodes));
    }
    if cfg.goal_attempt_decisions > 0 {
        let (attempts, won) = eval::attempt_totals(&o.results);
        b.put("goal_attempts", json!(attempts));
        b.put("goal_attempt_successes", json!(won));
    }
    Ok(b)
}
