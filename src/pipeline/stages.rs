//! The stage runners: one stage built into its `.partial` directory from its inputs' directories.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use std::time::Duration;

use super::cache::link_or_copy;
use super::{Pipeline, PipelineError, Reporter, RunOptions, Stage, finite, io_err, stage_err};
use crate::eval::EvalRun;
use crate::{agent, artifact, cluster, eval, graph, ingest, tdr, te};

/// Build one stage into `out` (its `.partial` directory). Returns its figures and whether it resumed.
pub(super) fn run_stage(
    p: &Pipeline,
    opts: &RunOptions,
    stage: Stage,
    dirs: &BTreeMap<Stage, PathBuf>,
    out: &Path,
    rep: &dyn Reporter,
) -> Result<(BTreeMap<String, Value>, bool), PipelineError> {
    let mut fig = BTreeMap::new();
    let transitions = dirs[&Stage::Ingest].join("transitions.parquet");
    let val_transitions = dirs[&Stage::Ingest].join("val/transitions.parquet");
    let bar = rep.bar(stage);
    let mut resumed = false;
    match stage {
        Stage::Ingest => {
            let cfg = &p.checked.ingest;
            let (train, val) = p.data_files();
            let rows =
                match ingest::ingest(&train, out, cfg, true, &bar).map_err(stage_err(stage))? {
                    ingest::Outcome::Written(s) => s.rows,
                    ingest::Outcome::UpToDate(path, _) => {
                        artifact::table_info(&path).map_err(stage_err(stage))?.rows
                    }
                };
            fig.insert("rows".into(), json!(rows));
            if let Some(v) = val {
                bar.reset();
                let vdir = out.join("val");
                if let ingest::Outcome::Written(s) =
                    ingest::ingest(&v, &vdir, cfg, true, &bar).map_err(stage_err(stage))?
                {
                    fig.insert("val_rows".into(), json!(s.rows));
                }
            }
        }
        Stage::TrainTdr => {
            let val = val_transitions
                .exists()
                .then_some(val_transitions.as_path());
            let r =
                tdr::train(&transitions, val, out, &p.tdr, true, &bar).map_err(stage_err(stage))?;
            resumed = r.resumed_from.is_some();
            fig.insert("steps".into(), json!(r.steps));
            fig.insert("backend".into(), json!(crate::training::backend_name()));
            if let Some(s) = r.resumed_from {
                fig.insert("resumed_from".into(), json!(s));
            }
            if let Some(m) = r.last {
                fig.insert("loss".into(), finite(m.loss));
                fig.insert("mean_distance".into(), finite(m.mean_distance));
                fig.insert("steps_per_s".into(), finite(m.steps_per_s));
                if let Some(v) = m.val_loss {
                    fig.insert("val_loss".into(), finite(v));
                }
            }
        }
        Stage::Embed => {
            let s = tdr::embed(
                &dirs[&Stage::TrainTdr],
                &transitions,
                &out.join("embeddings.parquet"),
                true,
                &bar,
            )
            .map_err(stage_err(stage))?;
            if let Some(s) = s {
                fig.insert("rows".into(), json!(s.rows));
            }
        }
        Stage::TeFilter => {
            let cfg = &p.checked.te;
            let emb = dirs[&Stage::Embed].join("embeddings.parquet");
            if let te::Outcome::Written(s, kept) =
                te::run(&emb, &out.join("te.parquet"), cfg, true).map_err(stage_err(stage))?
            {
                fig.insert("rows".into(), json!(s.rows));
                fig.insert("kept".into(), json!(kept));
                fig.insert(
                    "kept_fraction".into(),
                    finite(kept as f64 / s.rows.max(1) as f64),
                );
            }
        }
        Stage::Cluster => {
            let cfg = &p.checked.cluster;
            let emb = dirs[&Stage::Embed].join("embeddings.parquet");
            let te_path = dirs[&Stage::TeFilter].join("te.parquet");
            let te_arg = (!p.cluster.all_states).then_some(te_path.as_path());
            if let cluster::Outcome::Written { nodes, members } =
                cluster::run(&emb, te_arg, Some(&transitions), out, cfg, true)
                    .map_err(stage_err(stage))?
            {
                fig.insert("nodes".into(), json!(nodes.rows));
                fig.insert("members".into(), json!(members.rows));
            }
        }
        Stage::Graph => {
            // The graph directory holds the whole graph (nodes, members and edges) for eval, plan and analysts.
            let cdir = &dirs[&Stage::Cluster];
            for f in [cluster::NODES, cluster::MEMBERS] {
                link_or_copy(&cdir.join(f), &out.join(f))?;
            }
            // a copy, not a link: the graph stage adds its edges to this manifest
            let manifest = cdir.join("manifest.json");
            std::fs::copy(&manifest, out.join("manifest.json")).map_err(io_err(&manifest))?;
            let cfg = &p.checked.graph;
            if let graph::Outcome::Written {
                summary,
                bridges,
                stitches,
                nodes,
            } =
                graph::run(&out.join(cluster::NODES), out, cfg, true).map_err(stage_err(stage))?
            {
                fig.insert("nodes".into(), json!(nodes));
                fig.insert("edges".into(), json!(summary.rows));
                fig.insert("bridges".into(), json!(bridges));
                fig.insert("stitch_links".into(), json!(stitches));
            }
        }
        Stage::TrainPolicy => {
            let r = agent::train(
                &transitions,
                &dirs[&Stage::TrainTdr],
                out,
                &p.policy,
                true,
                &bar,
            )
            .map_err(stage_err(stage))?;
            resumed = r.resumed_from.is_some();
            fig.insert("steps".into(), json!(r.steps));
            if let Some(s) = r.resumed_from {
                fig.insert("resumed_from".into(), json!(s));
            }
            if let Some(m) = r.last {
                fig.insert("loss".into(), finite(m.1));
                fig.insert("value_loss".into(), finite(m.2));
                fig.insert("critic_loss".into(), finite(m.3));
                fig.insert("actor_loss".into(), finite(m.4));
            }
        }
        Stage::Eval => {
            let run = EvalRun {
                python: crate::env::resolve_python(opts.python.as_deref(), &|m| rep.say(m))
                    .map_err(stage_err(stage))?,
                script: crate::env::bridge_script(),
                timeout: Duration::from_secs(p.eval.timeout_s),
                workers: p.eval.workers,
                trajectories: p.eval.save_trajectories,
            };
            let cfg = p.eval_config();
            let o = eval::evaluate_to_dir(
                &dirs[&Stage::TrainPolicy],
                &dirs[&Stage::TrainTdr],
                &dirs[&Stage::Graph],
                Some(&transitions),
                &cfg,
                &run,
                out,
                &bar,
            )
            .map_err(stage_err(stage))?;
            let (rows, mean) = eval::success_table(&o.results);
            let per_task: BTreeMap<String, Value> = rows
                .iter()
                .map(|(t, pct, _)| (t.to_string(), finite(*pct)))
                .collect();
            fig.insert("env".into(), json!(cfg.env));
            fig.insert("episodes_per_task".into(), json!(cfg.episodes));
            fig.insert("success_per_task".into(), json!(per_task));
            fig.insert("success".into(), finite(mean));
        }
    }
    bar.finish_and_clear();
    Ok((fig, resumed))
}
