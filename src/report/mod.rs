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

pub mod plot;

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

/// The first two principal components of row-major `k × dim` points (the eigenvectors of their covariance
/// with the two largest eigenvalues, from [`symmetric_eigen`]; each axis's sign is fixed so that its largest
/// loading is positive).
pub fn pca2(points: &[f32], dim: usize) -> Vec<(f64, f64)> {
    let k = points.len().checked_div(dim).unwrap_or(0);
    if k == 0 {
        return Vec::new();
    }
    let mut mean = vec![0f64; dim];
    for r in points.chunks_exact(dim) {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += *v as f64 / k as f64;
        }
    }
    let mut cov = vec![0f64; dim * dim];
    for r in points.chunks_exact(dim) {
        for i in 0..dim {
            let a = r[i] as f64 - mean[i];
            for j in 0..=i {
                cov[i * dim + j] += a * (r[j] as f64 - mean[j]);
            }
        }
    }
    for i in 0..dim {
        for j in 0..i {
            cov[j * dim + i] = cov[i * dim + j];
        }
    }
    let (values, vectors) = symmetric_eigen(cov, dim);
    let mut order: Vec<usize> = (0..dim).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
    let axes: Vec<Vec<f64>> = order
        .iter()
        .take(2)
        .map(|&c| {
            let mut v: Vec<f64> = (0..dim).map(|i| vectors[i * dim + c]).collect();
            let big = v
                .iter()
                .copied()
                .fold(0f64, |m, x| if x.abs() > m.abs() { x } else { m });
            if big < 0.0 {
                v.iter_mut().for_each(|x| *x = -*x);
            }
            v
        })
        .collect();
    let project = |r: &[f32], a: Option<&Vec<f64>>| {
        a.map_or(0.0, |a| {
            r.iter()
                .zip(&mean)
                .zip(a)
                .map(|((v, m), w)| (*v as f64 - m) * w)
                .sum()
        })
    };
    points
        .chunks_exact(dim)
        .map(|r| (project(r, axes.first()), project(r, axes.get(1))))
        .collect()
}

/// Eigenvalues and eigenvectors of the symmetric row-major `n × n` matrix `a`, by cyclic Jacobi rotations
/// (Golub & Van Loan, Matrix Computations, §8.5): each rotation zeroes one off-diagonal pair, and sweeps
/// repeat until the off-diagonal part is below round-off. Returns the eigenvalues and the row-major matrix whose
/// column `c` is the eigenvector of value `c`. Quadratic convergence makes a few sweeps enough at the sizes
/// the report meets (ψ widths of tens); a dependency of a whole linear-algebra library is not worth its build.
fn symmetric_eigen(mut a: Vec<f64>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let norm2: f64 = a.iter().map(|x| x * x).sum();
    for _sweep in 0..64 {
        let off: f64 = (0..n)
            .flat_map(|p| (p + 1..n).map(move |q| (p, q)))
            .map(|(p, q)| a[p * n + q] * a[p * n + q])
            .sum();
        if off <= f64::EPSILON * f64::EPSILON * norm2 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A ← Jᵀ A J and V ← V J, J the rotation in the (p, q) plane
                for k in 0..n {
                    let (kp, kq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * kp - s * kq;
                    a[k * n + q] = s * kp + c * kq;
                }
                for k in 0..n {
                    let (pk, qk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * pk - s * qk;
                    a[q * n + k] = s * pk + c * qk;
                }
                for k in 0..n {
                    let (kp, kq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * kp - s * kq;
                    v[k * n + q] = s * kp + c * kq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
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

/// One task's rows of trajectories.parquet, grouped by episode in order.
struct TaskRuns {
    episodes: Vec<Vec<(f64, f64)>>,
    planned: Vec<(f64, f64)>,
    goal: (f64, f64),
}

fn read_trajectories(path: &Path) -> Result<BTreeMap<u32, TaskRuns>, ReportError> {
    let c = numbers(
        path,
        &[
            "task",
            "episode",
            "x",
            "y",
            "subgoal_x",
            "subgoal_y",
            "goal_x",
            "goal_y",
        ],
    )?;
    let mut aim = Vec::new();
    for b in artifact::read_batches_parallel(path, 1 << 16)? {
        table::extend_string(&b, "aim", &mut aim).map_err(column_err(path))?;
    }
    let mut out: BTreeMap<u32, TaskRuns> = BTreeMap::new();
    let mut first_episode: BTreeMap<u32, f64> = BTreeMap::new();
    for i in 0..aim.len() {
        let task = c[0][i] as u32;
        let t = out.entry(task).or_insert_with(|| TaskRuns {
            episodes: Vec::new(),
            planned: Vec::new(),
            goal: (c[6][i], c[7][i]),
        });
        let first = *first_episode.entry(task).or_insert(c[1][i]);
        if i == 0 || c[1][i] != c[1][i - 1] || c[0][i] != c[0][i - 1] {
            t.episodes.push(Vec::new());
        }
        t.episodes
            .last_mut()
            .expect("pushed")
            .push((c[2][i], c[3][i]));
        if c[1][i] == first {
            let p = match aim[i].as_str() {
                "node" if c[4][i].is_finite() => Some((c[4][i], c[5][i])),
                "goal" => Some((c[6][i], c[7][i])),
                _ => None,
            };
            if let Some(p) = p
                && t.planned.last() != Some(&p)
            {
                t.planned.push(p);
            }
        }
    }
    Ok(out)
}

fn eval_section(
    page: &mut Page,
    summary: &Summary,
    maze: Option<&[Rect]>,
    nodes: Option<&[(f64, f64)]>,
) -> Result<(), ReportError> {
    let (id, title) = ("eval", "Evaluation");
    let Some(dir) = summary.stage_dir(Stage::Eval) else {
        page.note(
            id,
            title,
            "No evaluation yet: the eval stage has not run (it needs the policy and the environment bridge)."
                .into(),
        );
        return Ok(());
    };
    let eval_path = dir.join(crate::eval::EVAL);
    let (c, mut flags) = read_columns(&eval_path, &["task", "steps"], &["success"])?;
    let success = flags.remove(0);
    let mut by: BTreeMap<u32, (usize, usize, f64)> = BTreeMap::new();
    for ((task, steps), ok) in c[0].iter().zip(&c[1]).zip(&success) {
        let e = by.entry(*task as u32).or_default();
        e.0 += *ok as usize;
        e.1 += 1;
        e.2 += steps;
    }
    let mut html = String::from(
        "<table class=\"grid\">\n<tr><th>task</th><th>episodes</th><th>successes</th><th>success %</th><th>mean steps</th></tr>\n",
    );
    let mut sum = 0.0;
    for (task, (s, n, steps)) in &by {
        let pct = 100.0 * *s as f64 / *n as f64;
        sum += pct;
        let _ = writeln!(
            html,
            "<tr><td>{task}</td><td>{n}</td><td>{s}</td><td>{pct:.1}</td><td>{:.0}</td></tr>",
            steps / *n as f64
        );
    }
    let _ = writeln!(
        html,
        "<tr class=\"total\"><td>mean</td><td></td><td></td><td>{:.1}</td><td></td></tr>\n</table>",
        sum / by.len().max(1) as f64
    );
    let traj = dir.join(crate::eval::TRAJECTORIES);
    match (traj.is_file(), maze) {
        (false, _) => {
            html += "<p class=\"note\">No trajectories were saved (set save_trajectories = true in [eval] \
                     to see each task's path).</p>\n";
        }
        (true, None) => {
            html += "<p class=\"note\">Trajectory plots need xy positions, which only maze datasets have; \
                     the trajectories table is there for queries.</p>\n";
        }
        (true, Some(walls)) => {
            html += "<p>Each task: every episode's executed path (faint), episode 0's path (green) and the \
                     subgoals the planner gave it (orange), from its start (green dot) to the goal (red).</p>\n";
            let runs = read_trajectories(&traj)?;
            let no_nodes: Vec<(f64, f64)> = Vec::new();
            for (task, r) in &runs {
                let (s, n, _) = by.get(task).copied().unwrap_or_default();
                let cap = format!("task {task}: {s} of {n} episodes reached the goal");
                let file = format!("task-{task}.png");
                html += &format!("<h3>Task {task}</h3>\n");
                html += &page.figure(&file, &cap, |p| {
                    plot::task(
                        p,
                        MAP_WIDTH,
                        &plot::TaskFigure {
                            caption: &cap,
                            walls,
                            nodes: nodes.unwrap_or(&no_nodes),
                            episodes: &r.episodes,
                            planned: &r.planned,
                            goal: r.goal,
                        },
                    )
                })?;
            }
        }
    }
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
