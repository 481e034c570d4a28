//! `gas-etl report ARTIFACTS/<file>`: one offline HTML page (no JavaScript) with PNG figures of a
//! pipeline's last run: the graph over the environment, which states TE kept, each evaluation task's
//! subgoals and executed path, the training curves, the success table and every stage's settings.
//!
//! The report reads only what the stages wrote (`summary.json`, each stage's `stage.json` and tables) and is
//! built in `ARTIFACTS/<file>/.report.partial/`, then renamed to `report/`, so a reader never sees half a
//! report. A section whose inputs do not exist yet (no evaluation, say) is left out with a note saying why.

mod lex;
pub mod query;
pub mod sql;

mod pca;
pub mod plot;
mod tasks;
pub use pca::*;
use tasks::*;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use serde_json::Value;

use crate::artifact::table::{self, ColumnError};
use crate::artifact::{self, ArtifactError};
use crate::pipeline::{self, PipelineError, Stage, StageRecord, Summary};
use plot::{EdgeKind, Rect};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Run(#[from] PipelineError),
    #[error("{path}: {source}; fix: rebuild it with this gas-etl (`gas-etl run`)")]
    Column {
        path: PathBuf,
        #[source]
        source: ColumnError,
    },
    #[error("{path}: {msg}")]
    Input { path: PathBuf, msg: String },
    #[error("{path}: drawing failed: {source}")]
    Plot {
        path: PathBuf,
        #[source]
        source: plot::PlotError,
    },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Directory name of the report inside `ARTIFACTS/<file>/`.
pub const DIR: &str = "report";
/// Width of the map figures, in pixels.
const MAP_WIDTH: u32 = 900;
/// At most this many states are drawn in the TE map (evenly spaced in dataset order).
const TE_POINTS: usize = 40_000;
/// At most this many trajectories are drawn in the TE raster (non-maze datasets).
const TE_ROWS: usize = 80;

/// What `build` wrote.
#[derive(Debug, Clone)]
pub struct ReportOutcome {
    pub index: PathBuf,
    /// The PNG files, with their pixel sizes.
    pub figures: Vec<(PathBuf, (u32, u32))>,
    /// Sections left out, and why.
    pub notes: Vec<String>,
}

struct Page {
    sections: Vec<(String, String, String)>,
    figures: Vec<(PathBuf, (u32, u32))>,
    notes: Vec<String>,
    work: PathBuf,
}

impl Page {
    fn section(&mut self, id: &str, title: &str, html: String) {
        self.sections.push((id.into(), title.into(), html));
    }

    fn note(&mut self, id: &str, title: &str, why: String) {
        self.notes.push(format!("{title}: {why}"));
        self.section(id, title, format!("<p class=\"note\">{}</p>\n", esc(&why)));
    }

    /// Draw a figure into the report directory and return its `<img>` tag.
    fn figure(
        &mut self,
        file: &str,
        alt: &str,
        draw: impl FnOnce(&Path) -> Result<(u32, u32), plot::PlotError>,
    ) -> Result<String, ReportError> {
        let path = self.work.join(file);
        let size = draw(&path).map_err(|source| ReportError::Plot {
            path: path.clone(),
            source,
        })?;
        self.figures.push((PathBuf::from(file), size));
        Ok(format!(
            "<img src=\"{file}\" width=\"{}\" height=\"{}\" alt=\"{}\">\n",
            size.0,
            size.1,
            esc(alt)
        ))
    }
}

/// Build `root/report/index.html` and its figures from the last run under `root` (`ARTIFACTS/<file>`).
pub fn build(root: &Path, progress: &ProgressBar) -> Result<ReportOutcome, ReportError> {
    let summary = pipeline::read_summary(root)?;
    let work = root.join(".report.partial");
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |e| ReportError::Artifact(ArtifactError::io(path, e))
    };
    let out = root.join(DIR);
    if out.symlink_metadata().is_ok_and(|m| !m.is_dir()) {
        return Err(ReportError::Artifact(ArtifactError::invalid(
            &out,
            "a file is in the way of the report's directory; fix: move or remove it, then rerun",
        )));
    }
    if work.exists() {
        std::fs::remove_dir_all(&work).map_err(io(&work))?;
    }
    std::fs::create_dir_all(&work).map_err(io(&work))?;
    let mut page = Page {
        sections: Vec::new(),
        figures: Vec::new(),
        notes: Vec::new(),
        work: work.clone(),
    };
    progress.set_length(5);
    progress.set_message("graph");
    let maze = crate::ogbench::maze_of_dataset(&summary.dataset)
        .and_then(crate::ogbench::maze_map)
        .map(|m| walls(&m));
    let places = graph_section(&mut page, &summary, maze.as_deref())?;
    progress.inc(1);
    progress.set_message("TE");
    te_section(&mut page, &summary, maze.as_deref())?;
    progress.inc(1);
    progress.set_message("evaluation");
    eval_section(&mut page, &summary, maze.as_deref(), places.as_deref())?;
    progress.inc(1);
    progress.set_message("training");
    training_section(&mut page, &summary)?;
    progress.inc(1);
    stages_section(&mut page, &summary);
    progress.inc(1);
    let html = render(&summary, &page.sections);
    artifact::write_atomic(&work.join("index.html"), html.as_bytes())?;
    let old = root.join(".report.old");
    let clear = |p: &Path| match p.symlink_metadata() {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(p),
        Ok(_) => std::fs::remove_file(p),
        Err(_) => Ok(()),
    };
    if out.exists() {
        clear(&old).map_err(io(&old))?;
        std::fs::rename(&out, &old).map_err(io(&out))?;
    }
    std::fs::rename(&work, &out).map_err(io(&out))?;
    clear(&old).map_err(io(&old))?;
    Ok(ReportOutcome {
        index: out.join("index.html"),
        figures: page
            .figures
            .into_iter()
            .map(|(p, s)| (out.join(p), s))
            .collect(),
        notes: page.notes,
    })
}

/// Wall rectangles of an OGBench maze map (cell (i, j) of side 4 centred at (4j − 4, 4i − 4)).
fn walls(map: &[Vec<u8>]) -> Vec<Rect> {
    let mut v = Vec::new();
    for (i, row) in map.iter().enumerate() {
        for (j, &c) in row.iter().enumerate() {
            if c == 1 {
                let (x, y) = (4.0 * j as f64 - 4.0, 4.0 * i as f64 - 4.0);
                v.push([x - 2.0, y - 2.0, x + 2.0, y + 2.0]);
            }
        }
    }
    v
}

fn column_err(path: &Path) -> impl Fn(ColumnError) -> ReportError + '_ {
    move |source| ReportError::Column {
        path: path.to_path_buf(),
        source,
    }
}

/// Numeric columns (as f64) and Boolean columns of a table, in the order asked for.
type Columns = (Vec<Vec<f64>>, Vec<Vec<bool>>);

/// Numeric columns (as f64) and Boolean columns of a table, read in one pass.
fn read_columns(path: &Path, numeric: &[&str], boolean: &[&str]) -> Result<Columns, ReportError> {
    let mut nums = vec![Vec::new(); numeric.len()];
    let mut flags = vec![Vec::new(); boolean.len()];
    for b in artifact::read_batches_parallel(path, 1 << 16)? {
        for (n, o) in numeric.iter().zip(&mut nums) {
            table::extend_number(&b, n, o).map_err(column_err(path))?;
        }
        for (n, o) in boolean.iter().zip(&mut flags) {
            table::extend_bool(&b, n, o).map_err(column_err(path))?;
        }
    }
    Ok((nums, flags))
}

/// Numeric columns of a table as f64.
fn numbers(path: &Path, names: &[&str]) -> Result<Vec<Vec<f64>>, ReportError> {
    Ok(read_columns(path, names, &[])?.0)
}

fn kv_table(rows: &[(&str, String)]) -> String {
    let mut s = String::from("<table class=\"kv\">\n");
    for (k, v) in rows {
        let _ = writeln!(s, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v));
    }
    s + "</table>\n"
}

/// The edges table as (src, dst, kind), refused when an edge names a node the graph does not have.
fn read_edges(edges_path: &Path, k: usize) -> Result<Vec<(u32, u32, EdgeKind)>, ReportError> {
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    let (mut bridge, mut stitch) = (Vec::new(), Vec::new());
    for b in artifact::read_batches_parallel(edges_path, 1 << 16)? {
        let e = column_err(edges_path);
        table::extend_u32(&b, "src", &mut src).map_err(&e)?;
        table::extend_u32(&b, "dst", &mut dst).map_err(&e)?;
        table::extend_bool(&b, "bridge", &mut bridge).map_err(&e)?;
        table::extend_bool(&b, "stitch", &mut stitch).map_err(&e)?;
    }
    if let Some(i) = (0..src.len()).find(|&i| src[i] as usize >= k || dst[i] as usize >= k) {
        return Err(ReportError::Input {
            path: edges_path.to_path_buf(),
            msg: format!(
                "edge {i} joins node {} and {}, but there are {k} nodes; fix: rerun the graph stage",
                src[i], dst[i]
            ),
        });
    }
    Ok((0..src.len())
        .map(|i| {
            let kind = if bridge[i] {
                EdgeKind::Bridge
            } else if stitch[i] {
                EdgeKind::Stitch
            } else {
                EdgeKind::Plain
            };
            (src[i], dst[i], kind)
        })
        .collect())
}

/// The graph over the environment (or over ψ's first two principal components). Returns the node
/// positions used, when they are environment xy.
fn graph_section(
    page: &mut Page,
    summary: &Summary,
    maze: Option<&[Rect]>,
) -> Result<Option<Vec<(f64, f64)>>, ReportError> {
    let (id, title) = ("graph", "Graph");
    let Some(dir) = summary.stage_dir(Stage::Graph) else {
        page.note(
            id,
            title,
            "No graph yet: the graph stage has not run (`gas-etl run` without --until, or --until graph).".into(),
        );
        return Ok(None);
    };
    let nodes_path = dir.join(crate::graph::cluster::NODES);
    let edges_path = dir.join(crate::graph::edges::EDGES);
    let schema = artifact::table_info(&nodes_path)?.schema;
    let xy = schema.field_with_name("x").is_ok() && schema.field_with_name("y").is_ok();
    let c = numbers(
        &nodes_path,
        if xy {
            &["n_members", "x", "y"]
        } else {
            &["n_members"]
        },
    )?;
    let members: Vec<u32> = c[0].iter().map(|&m| m as u32).collect();
    let (positions, axes, how) = if xy {
        (
            c[1].iter().zip(&c[2]).map(|(&x, &y)| (x, y)).collect(),
            ("x", "y"),
            "Nodes at their members' mean xy",
        )
    } else {
        let mut psi = Vec::new();
        let mut dim = 0;
        for b in artifact::read_batches_parallel(&nodes_path, 1 << 16)? {
            dim = table::extend_f32_list(&b, "psi", &mut psi).map_err(column_err(&nodes_path))?;
        }
        (
            pca2(&psi, dim),
            ("PC1 of ψ", "PC2 of ψ"),
            "Nodes at the first two principal components of their ψ (the dataset has no xy)",
        )
    };
    let edges = read_edges(&edges_path, positions.len())?;
    let k = positions.len();
    let no_walls: Vec<Rect> = Vec::new();
    let walls = if xy {
        maze.unwrap_or(&no_walls)
    } else {
        &no_walls
    };
    let caption = format!("{}: {k} nodes, {} edges", summary.dataset, edges.len());
    let img = page.figure("graph.png", &caption, |p| {
        plot::graph(
            p,
            MAP_WIDTH,
            &plot::GraphFigure {
                caption: &caption,
                axes,
                walls,
                nodes: &positions,
                members: &members,
                edges: &edges,
            },
        )
    })?;
    let count = |kind| edges.iter().filter(|e| e.2 == kind).count();
    let mean_members = members.iter().map(|&m| m as f64).sum::<f64>() / k.max(1) as f64;
    let mut html = format!(
        "<p>{how}; circle area grows with the member count. Grey: edges within H; orange: stitch links \
         (the graph stage's links between trajectories); red: bridges added to connect components.</p>\n"
    );
    html += &img;
    html += &kv_table(&[
        ("nodes", k.to_string()),
        ("edges", edges.len().to_string()),
        ("stitch links", count(EdgeKind::Stitch).to_string()),
        ("bridges", count(EdgeKind::Bridge).to_string()),
        ("mean members per node", format!("{mean_members:.1}")),
        ("nodes table", nodes_path.display().to_string()),
    ]);
    page.section(id, title, html);
    Ok(xy.then_some(positions))
}

fn te_section(
    page: &mut Page,
    summary: &Summary,
    maze: Option<&[Rect]>,
) -> Result<(), ReportError> {
    let (id, title) = ("te", "Temporal Efficiency filter");
    let Some(dir) = summary.stage_dir(Stage::TeFilter) else {
        page.note(
            id,
            title,
            "No TE table yet: the te-filter stage has not run.".into(),
        );
        return Ok(());
    };
    let te_path = dir.join("te.parquet");
    let (mut nums, mut flags) = read_columns(&te_path, &["episode"], &["kept"])?;
    let (episode, kept) = (nums.remove(0), flags.remove(0));
    let n = kept.len();
    let n_kept = kept.iter().filter(|&&k| k).count();
    let fraction = n_kept as f64 / n.max(1) as f64;
    // per-trajectory kept fractions
    let mut per: Vec<(usize, usize)> = Vec::new();
    for i in 0..n {
        if i == 0 || episode[i] != episode[i - 1] {
            per.push((0, 0));
        }
        let last = per.last_mut().expect("pushed");
        last.0 += kept[i] as usize;
        last.1 += 1;
    }
    let mut fr: Vec<f64> = per.iter().map(|(k, m)| *k as f64 / *m as f64).collect();
    fr.sort_by(f64::total_cmp);
    let q = |p: f64| {
        fr.get(((fr.len() - 1) as f64 * p).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let caption = format!("TE kept {n_kept} of {n} states ({:.1} %)", 100.0 * fraction);
    let transitions = summary
        .stage_dir(Stage::Ingest)
        .map(|d| d.join("transitions.parquet"));
    let img = match (maze, transitions) {
        (Some(walls), Some(t)) if t.is_file() => {
            let xy = crate::training::transitions::read_xy(&t).map_err(|e| ReportError::Input {
                path: t.clone(),
                msg: e.to_string(),
            })?;
            if xy.len() != n {
                return Err(ReportError::Input {
                    path: te_path,
                    msg: format!(
                        "it has {n} rows, the transitions table has {}; fix: rerun the pipeline",
                        xy.len()
                    ),
                });
            }
            let stride = n.div_ceil(TE_POINTS).max(1);
            let pts: Vec<(f64, f64, bool)> = (0..n)
                .step_by(stride)
                .map(|i| (xy[i][0], xy[i][1], kept[i]))
                .collect();
            page.figure("te.png", &caption, |p| {
                plot::kept_xy(p, MAP_WIDTH, &caption, walls, &pts)
            })?
        }
        _ => {
            let mut rows: Vec<Vec<bool>> = Vec::new();
            for i in 0..n {
                if i == 0 || episode[i] != episode[i - 1] {
                    if rows.len() == TE_ROWS {
                        break;
                    }
                    rows.push(Vec::new());
                }
                rows.last_mut().expect("pushed").push(kept[i]);
            }
            let cap = format!("{caption}; first {} trajectories", rows.len());
            page.figure("te.png", &cap, |p| plot::kept_raster(p, &cap, &rows))?
        }
    };
    let mut html = String::from(
        "<p>States whose Temporal Efficiency reaches θ are kept (blue) for clustering; the others \
         (grey) are dropped.</p>\n",
    );
    html += &img;
    html += &kv_table(&[
        ("states", n.to_string()),
        ("kept", format!("{n_kept} ({:.1} %)", 100.0 * fraction)),
        ("trajectories", per.len().to_string()),
        (
            "kept fraction per trajectory (min / median / max)",
            format!("{:.2} / {:.2} / {:.2}", q(0.0), q(0.5), q(1.0)),
        ),
    ]);
    page.section(id, title, html);
    Ok(())
}

fn curve(steps: &[f64], values: &[f64]) -> Vec<(f64, f64)> {
    steps
        .iter()
        .zip(values)
        .filter(|(_, v)| v.is_finite())
        .map(|(&s, &v)| (s, v))
        .collect()
}

fn training_section(page: &mut Page, summary: &Summary) -> Result<(), ReportError> {
    let (id, title) = ("training", "Training curves");
    let mut html = String::new();
    let mut any = false;
    if let Some(dir) = summary.stage_dir(Stage::TrainTdr)
        && dir.join("metrics.parquet").is_file()
    {
        let c = numbers(
            &dir.join("metrics.parquet"),
            &["step", "loss", "val_loss", "mean_distance"],
        )?;
        let mut loss = vec![("train", curve(&c[0], &c[1]))];
        if c[2].iter().any(|v| v.is_finite()) {
            loss.push(("validation", curve(&c[0], &c[2])));
        }
        let panels = [
            plot::Panel {
                title: "TDR loss",
                curves: loss,
            },
            plot::Panel {
                title: "mean ‖ψ(s) − ψ(g)‖",
                curves: vec![("train", curve(&c[0], &c[3]))],
            },
        ];
        html += "<h3>Temporal distance representation</h3>\n";
        html += &page.figure("tdr-training.png", "TDR training curves", |p| {
            plot::curves(p, "TDR training", &panels)
        })?;
        any = true;
    }
    if let Some(dir) = summary.stage_dir(Stage::TrainPolicy)
        && dir.join(crate::policy::METRICS).is_file()
    {
        let c = numbers(
            &dir.join(crate::policy::METRICS),
            &["step", "value_loss", "critic_loss", "actor_loss"],
        )?;
        let panels = [
            plot::Panel {
                title: "value loss",
                curves: vec![("value", curve(&c[0], &c[1]))],
            },
            plot::Panel {
                title: "critic loss",
                curves: vec![("critic", curve(&c[0], &c[2]))],
            },
            plot::Panel {
                title: "actor loss",
                curves: vec![("actor", curve(&c[0], &c[3]))],
            },
        ];
        html += "<h3>Low-level policy</h3>\n";
        html += &page.figure("policy-training.png", "policy training curves", |p| {
            plot::curves(p, "Policy training", &panels)
        })?;
        any = true;
    }
    if any {
        page.section(id, title, html);
    } else {
        page.note(
            id,
            title,
            "No training metrics yet: neither train-tdr nor train-policy has finished.".into(),
        );
    }
    Ok(())
}

fn compact(v: &Value) -> String {
    match v {
        Value::Object(m) if m.is_empty() => String::new(),
        other => serde_json::to_string(other).unwrap_or_default(),
    }
}

fn stages_section(page: &mut Page, summary: &Summary) {
    let mut html = String::from(
        "<table class=\"grid stages\">\n<tr><th>stage</th><th>status</th><th>content hash</th><th>built in (s)</th><th>figures</th><th>settings</th></tr>\n",
    );
    for r in &summary.stages {
        let rec: Option<StageRecord> = std::fs::read_to_string(r.dir.join("stage.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let figures = serde_json::to_value(&r.figures).unwrap_or(Value::Null);
        let _ = writeln!(
            html,
            "<tr><td>{}</td><td>{}</td><td><code>{}</code></td><td>{}</td><td><code>{}</code></td><td><code>{}</code></td></tr>",
            r.stage,
            r.status,
            esc(&r.hash),
            r.built_s.map(|s| format!("{s:.1}")).unwrap_or_default(),
            esc(&compact(&figures)),
            esc(&rec.map(|r| compact(&r.config)).unwrap_or_default()),
        );
    }
    html += "</table>\n";
    page.section("stages", "Stages", html);
}

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

const STYLE: &str = "body{font-family:DejaVu Sans,Helvetica,Arial,sans-serif;max-width:1000px;margin:2em auto;\
padding:0 1em;color:#222}h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}\
table{border-collapse:collapse;margin:.8em 0}th,td{padding:.25em .7em;text-align:left;vertical-align:top}\
table.grid th,table.grid td{border:1px solid #ddd}table.kv th{font-weight:normal;color:#555}\
tr.total td{font-weight:bold}.note{color:#8a5a00;background:#fff6e0;padding:.5em .8em;border-left:3px solid #e0a030}\
code{font-size:.85em;word-break:break-all}img{display:block;max-width:100%;height:auto;margin:.6em 0}\
nav a{margin-right:1em}";

fn render(summary: &Summary, sections: &[(String, String, String)]) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>gas-etl report: {}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        esc(&summary.dataset)
    );
    let _ = writeln!(h, "<h1>gas-etl report: {}</h1>", esc(&summary.dataset));
    let success = summary
        .eval
        .as_ref()
        .and_then(|e| e.get("success"))
        .and_then(Value::as_f64)
        .map(|s| format!("{s:.1} %"))
        .unwrap_or_else(|| "not evaluated".into());
    h += &kv_table(&[
        ("pipeline", summary.pipeline.display().to_string()),
        (
            "profile",
            summary.profile.clone().unwrap_or_else(|| "none".into()),
        ),
        ("data file", summary.file.clone()),
        ("tool", summary.tool.clone()),
        ("last run's wall time", format!("{:.1} s", summary.wall_s)),
        ("success", success),
    ]);
    h += "<nav>";
    for (id, title, _) in sections {
        let _ = write!(h, "<a href=\"#{id}\">{}</a>", esc(title));
    }
    h += "</nav>\n";
    for (id, title, body) in sections {
        let _ = write!(
            h,
            "<section id=\"{id}\">\n<h2>{}</h2>\n{body}</section>\n",
            esc(title)
        );
    }
    h += "</body>\n</html>\n";
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pca_finds_the_long_axis() {
        // points along (1, 1, 0) with a little spread along (1, -1, 0), uncorrelated with the position
        // along the line (+, −, −, + in every block of four)
        let mut pts = Vec::new();
        for i in 0..48 {
            let t = i as f32 - 24.0;
            let e = if i % 4 == 0 || i % 4 == 3 { 0.1 } else { -0.1 };
            pts.extend([t + e, t - e, 3.0]);
        }
        let p = pca2(&pts, 3);
        assert_eq!(p.len(), 48);
        // PC1 is ±t·√2, PC2 is ±e·√2
        let sq2 = 2f64.sqrt();
        for (i, (a, b)) in p.iter().enumerate() {
            let t = i as f64 - 23.5; // t minus its mean (−0.5)
            assert!((a.abs() - sq2 * t.abs()).abs() < 1e-4, "{a} vs {t}");
            assert!((b.abs() - 0.1 * sq2).abs() < 1e-4, "{b}");
        }
        // one sign along the whole line
        assert!(p.windows(2).all(|w| w[1].0 > w[0].0) || p.windows(2).all(|w| w[1].0 < w[0].0));
        // centred, and ordered by spread
        let var = |f: fn(&(f64, f64)) -> f64| p.iter().map(|q| f(q).powi(2)).sum::<f64>();
        assert!(var(|q| q.0) > 100.0 * var(|q| q.1));
        assert!(p.iter().map(|q| q.0).sum::<f64>().abs() < 1e-6);
    }

    #[test]
    fn symmetric_eigen_satisfies_its_definition() {
        // a dense symmetric matrix from a fixed generator, with a repeated eigenvalue in a second case
        let n = 24;
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut m = vec![0f64; n * n];
        for i in 0..n {
            for j in 0..=i {
                let x = next();
                m[i * n + j] = x;
                m[j * n + i] = x;
            }
        }
        let diag2 = (0..4).flat_map(|i| {
            (0..4).map(move |j| {
                if i == j {
                    if i < 2 { 2.0 } else { -1.0 }
                } else {
                    0.0
                }
            })
        });
        for (a, n) in [(m, n), (diag2.collect::<Vec<f64>>(), 4)] {
            let (w, v) = symmetric_eigen(a.clone(), n);
            for c in 0..n {
                // A v = λ v
                for i in 0..n {
                    let av: f64 = (0..n).map(|j| a[i * n + j] * v[j * n + c]).sum();
                    assert!(
                        (av - w[c] * v[i * n + c]).abs() < 1e-10,
                        "column {c}, row {i}"
                    );
                }
                // orthonormal columns
                for d in 0..n {
                    let dot: f64 = (0..n).map(|i| v[i * n + c] * v[i * n + d]).sum();
                    assert!((dot - f64::from(c == d)).abs() < 1e-10);
                }
            }
            // the trace is the sum of the eigenvalues
            let trace: f64 = (0..n).map(|i| a[i * n + i]).sum();
            assert!((trace - w.iter().sum::<f64>()).abs() < 1e-10);
        }
    }

    #[test]
    fn maze_walls_are_cells() {
        let w = walls(&[vec![1, 0], vec![0, 1]]);
        assert_eq!(w, vec![[-6.0, -6.0, -2.0, -2.0], [-2.0, -2.0, 2.0, 2.0]]);
    }
}
