//! `gas-etl report` and `gas-etl query` on a small real run over the bundled demo sample (500 episodes of
//! pointmaze-medium-stitch, a tiny budget, evaluated in the real environment with trajectories saved):
//! every figure the page links is a PNG of its stated size that is not blank, the page names every section
//! and renders in headless Chromium, the documented queries answer, and bad queries exit 2.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use common::{python_with_ogbench, python_with_pyarrow, repo, run, tiny_pipeline};
use gas_etl::pipeline::{self, Pipeline, RunOptions, Stage};

/// The artifact directory of the small run (built once per test binary), or None when the environment is
/// not available (no ogbench Python).
fn demo_run() -> Option<&'static Path> {
    static RUN: OnceLock<Option<(tempfile::TempDir, PathBuf)>> = OnceLock::new();
    RUN.get_or_init(|| {
        let py = python_with_ogbench()?;
        let dir = tempfile::tempdir().unwrap();
        let text = format!(
            r#"
dataset = "pointmaze-medium-stitch-v0"
file = "pointmaze-medium-stitch-500ep"
data_dir = "{data}"

[tdr]
hidden = [64, 64]
batch = 256
steps = 1500
gamma = 0.995
expectile = 0.95
checkpoint_every = 1500
val_every = 500

[policy]
hidden = [64, 64]
batch = 128
steps = 600
checkpoint_every = 600

[eval]
episodes = 2
max_steps = 150
save_trajectories = true
"#,
            data = repo().join("data").display()
        );
        let file = dir.path().join("demo.toml");
        std::fs::write(&file, text).unwrap();
        let p = Pipeline::load(&file, None, None, None).unwrap();
        let opts = RunOptions {
            artifacts: dir.path().join("artifacts"),
            python: Some(py),
            ..Default::default()
        };
        pipeline::run(&p, &opts, &pipeline::Quiet).unwrap();
        let root = opts.artifacts.join(&p.file);
        Some((dir, root))
    })
    .as_ref()
    .map(|(_, root)| root.as_path())
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// `<img src="F" width="W" height="H"` tags of a page.
fn images(html: &str) -> Vec<(String, u32, u32)> {
    html.split("<img ")
        .skip(1)
        .map(|tag| {
            let attr = |name: &str| {
                let start = tag.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
                tag[start..start + tag[start..].find('"').unwrap()].to_string()
            };
            (
                attr("src"),
                attr("width").parse().unwrap(),
                attr("height").parse().unwrap(),
            )
        })
        .collect()
}

/// Variance of an image's grey levels: 0 for a blank picture.
fn variance(img: &image::RgbImage) -> f64 {
    let n = (img.width() * img.height()) as f64;
    let grey: Vec<f64> = img
        .pixels()
        .map(|p| (p.0[0] as f64 + p.0[1] as f64 + p.0[2] as f64) / 3.0)
        .collect();
    let mean = grey.iter().sum::<f64>() / n;
    grey.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / n
}

#[test]
fn the_report_links_real_figures_and_renders() {
    let Some(root) = demo_run() else { return };
    let (code, out, err) = run(&["report", &s(root)]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("report/index.html"), "{out}");
    let html = std::fs::read_to_string(root.join("report/index.html")).unwrap();
    for section in [
        "id=\"graph\"",
        "id=\"te\"",
        "id=\"eval\"",
        "id=\"training\"",
        "id=\"stages\"",
    ] {
        assert!(html.contains(section), "the page has no {section}");
    }
    assert!(
        !html.contains("class=\"note\">No "),
        "a section was left out"
    );
    let imgs = images(&html);
    let names: Vec<&str> = imgs.iter().map(|i| i.0.as_str()).collect();
    for f in [
        "graph.png",
        "te.png",
        "tdr-training.png",
        "policy-training.png",
    ] {
        assert!(names.contains(&f), "{f} is not linked: {names:?}");
    }
    // one figure per evaluation task (the pipeline's five)
    assert_eq!(names.iter().filter(|n| n.starts_with("task-")).count(), 5);
    for (file, w, h) in &imgs {
        let path = root.join("report").join(file);
        let img = image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgb8();
        assert_eq!((img.width(), img.height()), (*w, *h), "{file}");
        assert!(variance(&img) > 50.0, "{file} is blank");
    }
    // every stage's content hash is on the page
    let summary = pipeline::read_summary(root).unwrap();
    for st in &summary.stages {
        assert!(html.contains(&st.hash), "{} hash missing", st.stage);
    }
    screenshot(&root.join("report/index.html"));
}

/// Open the page in headless Chromium and check that the screenshot is not blank. `.ci/run` installs
/// Debian's chromium and sets GAS_TEST_CHROMIUM, which makes a missing browser a failure.
fn screenshot(page: &Path) {
    let required = std::env::var("GAS_TEST_CHROMIUM").ok();
    let browser = required.clone().unwrap_or_else(|| "chromium".into());
    let shot = tempfile::tempdir().unwrap();
    let png = shot.path().join("shot.png");
    let out = Command::new(&browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--window-size=1100,1600",
            &format!("--screenshot={}", png.display()),
            &format!("file://{}", page.canonicalize().unwrap().display()),
        ])
        .output();
    match out {
        Err(e) if required.is_none() => {
            println!("SKIP: no {browser} to render the report ({e}); .ci/run installs it");
            return;
        }
        Err(e) => panic!("{browser}: {e}"),
        Ok(o) => assert!(
            png.exists(),
            "no screenshot: {}",
            String::from_utf8_lossy(&o.stderr)
        ),
    }
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.width(), 1100);
    assert!(variance(&img) > 50.0, "the screenshot is blank");
}

/// The ```sql blocks of docs/query.md.
fn documented_queries() -> Vec<String> {
    let doc = std::fs::read_to_string(repo().join("docs/query.md")).unwrap();
    let mut out = Vec::new();
    let mut cur: Option<String> = None;
    for line in doc.lines() {
        match (&mut cur, line.trim_end()) {
            (None, "```sql") => cur = Some(String::new()),
            (Some(q), "```") => {
                out.push(std::mem::take(q));
                cur = None;
            }
            (Some(q), l) => {
                q.push_str(l);
                q.push('\n');
            }
            _ => {}
        }
    }
    out
}

#[test]
fn the_documented_queries_answer() {
    let Some(root) = demo_run() else { return };
    let queries = documented_queries();
    assert!(queries.len() >= 5, "{} queries", queries.len());
    for q in &queries {
        let (code, out, err) = run(&["query", &s(root), q]);
        assert_eq!(code, 0, "{q}\n{err}");
        let rows = out.lines().count();
        assert!(rows >= 4, "no rows for\n{q}\n{out}");
    }
    // an answer checked against the summary
    let summary = pipeline::read_summary(root).unwrap();
    let nodes = summary.graph.as_ref().unwrap()["nodes"].as_u64().unwrap();
    let df =
        gas_etl::report::query::query(root, "SELECT count(*) AS n, sum(n_members) AS m FROM nodes")
            .unwrap();
    assert_eq!(df.u64("n", 0), Some(nodes));
    let members = gas_etl::report::query::query(root, "SELECT count(*) AS n FROM members").unwrap();
    assert_eq!(df.u64("m", 0), members.u64("n", 0));
    // --out writes parquet and csv; a vector column cannot go to CSV
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("eval.csv");
    let (code, _, err) = run(&["query", &s(root), "SELECT * FROM eval", "--out", &s(&csv)]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(
        text.starts_with("task,episode,seed,success,steps,return"),
        "{text}"
    );
    assert_eq!(text.lines().count(), 1 + 5 * 2);
    let pq = dir.path().join("nodes.parquet");
    let (code, _, err) = run(&[
        "query",
        &s(root),
        "SELECT node_id, psi FROM nodes",
        "--out",
        &s(&pq),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(pq.exists());
    let (code, _, err) = run(&[
        "query",
        &s(root),
        "SELECT psi FROM nodes",
        "--out",
        &s(&dir.path().join("psi.csv")),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("psi") && err.contains("CSV"), "{err}");
    assert!(!dir.path().join("psi.csv").exists());
}

/// The SQL surface is the run's tables: no file-reading table function exists, so a query
/// cannot read other files (nor panic on a text file), and an answer never lands inside the run's tree, where
/// it could replace one of the tables later queries read.
#[test]
fn queries_see_only_the_run_and_never_write_into_it() {
    let Some(root) = demo_run() else { return };
    let summary = pipeline::read_summary(root).unwrap();
    let nodes = summary
        .stage_dir(Stage::Graph)
        .unwrap()
        .join("nodes.parquet");
    for sql in [
        format!(
            "SELECT count(*) AS n FROM read_parquet('{}')",
            nodes.display()
        ),
        "SELECT * FROM read_csv('/etc/passwd')".to_string(),
        "SELECT * FROM read_ipc('/etc/hostname')".to_string(),
        "SELECT * FROM read_json('/etc/hostname')".to_string(),
    ] {
        let (code, out, err) = run(&["query", &s(root), &sql]);
        assert_eq!(code, 2, "{sql}: {out}{err}");
        assert!(
            err.contains("not a supported table function"),
            "{sql}: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    let before = std::fs::read(&nodes).unwrap();
    for out in [
        nodes.clone(),
        root.join("answer.csv"),
        nodes.parent().unwrap().join("new/answer.parquet"),
    ] {
        let (code, _, err) = run(&[
            "query",
            &s(root),
            "SELECT node_id FROM nodes LIMIT 3",
            "--out",
            &s(&out),
        ]);
        assert_eq!(code, 2, "{}: {err}", out.display());
        assert!(
            err.contains("inside the run's directory") && err.contains("fix:"),
            "{err}"
        );
        assert!(
            !out.exists() || out == nodes,
            "{} was written",
            out.display()
        );
    }
    assert_eq!(
        std::fs::read(&nodes).unwrap(),
        before,
        "the run's nodes table changed"
    );
    assert!(!nodes.parent().unwrap().join("new").exists());
}

#[test]
fn bad_queries_exit_2_with_one_clear_error() {
    let Some(root) = demo_run() else { return };
    let (code, out, err) = run(&["query", &s(root), "SELECT * FROM nodez"]);
    assert_eq!(code, 2, "{out}");
    assert!(
        err.contains("unknown table `nodez`") && err.contains("nodes"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    let (code, _, err) = run(&["query", &s(root), "SELEC node_id FROM nodes"]);
    assert_eq!(code, 2);
    assert!(err.contains("invalid query"), "{err}");
    let (code, _, err) = run(&["query", &s(root), "SELECT no_such_column FROM nodes"]);
    assert_eq!(code, 2);
    assert!(err.contains("no_such_column"), "{err}");
    let (code, _, err) = run(&[
        "query",
        &root.join("nope").display().to_string(),
        "SELECT 1",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("summary.json"), "{err}");
}

#[test]
fn nodes_know_where_they_are_and_tables_show_provenance() {
    let Some(root) = demo_run() else { return };
    let summary = pipeline::read_summary(root).unwrap();
    let graph = summary.stage_dir(Stage::Graph).unwrap();
    let nodes = graph.join("nodes.parquet");
    // x, y are the members' mean observation[0..2]: check one node through SQL over members ⋈ transitions
    let df = gas_etl::report::query::query(
        root,
        "SELECT n.node_id, n.x, n.y, n.obs_mean FROM nodes n ORDER BY n.n_members DESC LIMIT 1",
    )
    .unwrap();
    let id = df.u64("node_id", 0).unwrap();
    let x = df.f64("x", 0).unwrap();
    let members = gas_etl::report::query::query(
        root,
        &format!("SELECT episode, t FROM members WHERE node_id = {id}"),
    )
    .unwrap();
    let data = gas_etl::training::transitions::read_transitions(
        &summary
            .stage_dir(Stage::Ingest)
            .unwrap()
            .join("transitions.parquet"),
    )
    .unwrap();
    let at: std::collections::HashMap<(u32, u32), usize> = (0..data.len())
        .map(|i| ((data.episode[i], data.t[i]), i))
        .collect();
    let mut sum = 0.0;
    for i in 0..members.height() {
        let key = (
            members.u64("episode", i).unwrap() as u32,
            members.u64("t", i).unwrap() as u32,
        );
        sum += data.row(at[&key])[0] as f64;
    }
    let mean = sum / members.height() as f64;
    assert!(
        (mean - x).abs() < 1e-4,
        "node {id}: x {x}, members' mean {mean}"
    );
    // provenance in the Arrow schema, as pyarrow shows it
    let file = std::fs::File::open(&nodes).unwrap();
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    let meta = b.schema().metadata();
    assert_eq!(meta.get("gas.schema").map(String::as_str), Some("nodes.v2"));
    assert!(meta.contains_key("gas.content_hash"));
    if let Some(py) = python_with_pyarrow() {
        let out = Command::new(py)
            .args([
                "-c",
                "import sys, pyarrow.parquet as pq; m = pq.read_table(sys.argv[1]).schema.metadata; print(m[b'gas.schema'].decode())",
                &s(&nodes),
            ])
            .output()
            .unwrap();
        assert_eq!(
            String::from_utf8_lossy(&out.stdout).trim(),
            "nodes.v2",
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// A tiny-budget run of a bundled sample stopped after the graph (no policy, no evaluation); returns the
/// temporary directory (keep it alive) and the run's artifact directory.
fn run_until_graph(dataset: &str, file: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = tiny_pipeline(dir.path(), dataset, file, "");
    let p = Pipeline::load(&path, None, None, None).unwrap();
    let opts = RunOptions {
        artifacts: dir.path().join("artifacts"),
        until: Some(Stage::Graph),
        ..Default::default()
    };
    pipeline::run(&p, &opts, &pipeline::Quiet).unwrap();
    let root = opts.artifacts.join(&p.file);
    (dir, root)
}

/// A file where the report's directory goes is named and left where it is, on every try; a leftover
/// `.report.old` file does not stop the report.
#[test]
fn a_file_in_the_way_of_the_report_is_named_and_kept() {
    let (_dir, root) = run_until_graph(
        "pointmaze-medium-stitch-v0",
        "pointmaze-medium-stitch-100ep",
    );
    let report = root.join("report");
    let _ = std::fs::remove_dir_all(&report);
    std::fs::write(&report, "notes").unwrap();
    for _ in 0..2 {
        let (code, _, err) = run(&["report", &s(&root)]);
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains(&s(&report)) && err.contains("in the way"),
            "{err}"
        );
        assert_eq!(std::fs::read_to_string(&report).unwrap(), "notes");
    }
    std::fs::remove_file(&report).unwrap();
    std::fs::write(root.join(".report.old"), "left over").unwrap();
    let (code, _, err) = run(&["report", &s(&root)]);
    assert_eq!(code, 0, "{err}");
    assert!(report.join("index.html").exists() && !root.join(".report.old").exists());
}

/// A run stopped after the graph: the report has the graph, TE and TDR curve, and says why the evaluation
/// and the policy's curve are missing. Scene-like data without xy would use PCA; here the maze has xy.
#[test]
fn a_partial_run_reports_what_is_missing() {
    let (_dir, root) = run_until_graph(
        "pointmaze-medium-stitch-v0",
        "pointmaze-medium-stitch-100ep",
    );
    let r = gas_etl::report::build(&root, &indicatif::ProgressBar::hidden()).unwrap();
    let html = std::fs::read_to_string(&r.index).unwrap();
    assert!(html.contains("No evaluation yet"), "{:?}", r.notes);
    assert_eq!(r.notes.len(), 1, "{:?}", r.notes);
    let names: Vec<String> = r
        .figures
        .iter()
        .map(|(p, _)| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["graph.png", "te.png", "tdr-training.png"]);
    // nothing but the finished report is left beside the run
    assert!(!root.join(".report.partial").exists());
    // a second report replaces the first
    let again = gas_etl::report::build(&root, &indicatif::ProgressBar::hidden()).unwrap();
    assert_eq!(again.figures.len(), 3);
}

/// ψ's principal components place the nodes of a dataset without xy.
#[test]
fn pca_places_nodes_without_xy() {
    // a line in 3-d: PCA recovers the order along it
    let pts: Vec<f32> = (0..20)
        .flat_map(|i| [i as f32, 2.0 * i as f32, 1.0])
        .collect();
    let p = gas_etl::report::pca2(&pts, 3);
    let xs: Vec<f64> = p.iter().map(|q| q.0).collect();
    assert!(xs.windows(2).all(|w| w[1] > w[0]), "{xs:?}");
    assert!(p.iter().all(|q| q.1.abs() < 1e-4));
}

/// A dataset without xy (the scene sample): the graph is drawn over ψ's principal components, TE per
/// trajectory, and no walls are looked up.
#[test]
fn a_scene_run_reports_over_psi() {
    let (_dir, root) = run_until_graph("scene-play-v0", "scene-play-2ep");
    // no xy for scene: the nodes have obs_mean but no x, y
    let cols = gas_etl::report::query::query(&root, "SELECT * FROM nodes LIMIT 1").unwrap();
    let names: Vec<String> = cols.names().iter().map(|n| n.to_string()).collect();
    assert!(names.contains(&"obs_mean".to_string()), "{names:?}");
    assert!(!names.contains(&"x".to_string()), "{names:?}");
    let r = gas_etl::report::build(&root, &indicatif::ProgressBar::hidden()).unwrap();
    let html = std::fs::read_to_string(&r.index).unwrap();
    assert!(
        html.contains("principal components"),
        "the graph is not over ψ's PCA"
    );
    assert!(
        html.contains("first 2 trajectories"),
        "TE is not drawn per trajectory"
    );
    for (png, (w, h)) in &r.figures {
        let img = image::open(png).unwrap().to_rgb8();
        assert_eq!((img.width(), img.height()), (*w, *h));
        assert!(variance(&img) > 50.0, "{} is blank", png.display());
    }
}
