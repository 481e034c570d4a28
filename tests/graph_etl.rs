//! Graph ETL (`te-filter`, `cluster`, `graph`, `paths`): the fast paths equal brute-force twins on real
//! trajectories, the CLI writes what the schemas say, and bad input is refused.

mod common;

use std::path::{Path, PathBuf};

use common::*;
use gas_etl::artifact::Provenance;
use gas_etl::graph::embeddings::{self, Embeddings};
use gas_etl::graph::{cluster, edges, te};

/// Ingest + synthetic ψ of a dataset into `dir`; returns the embeddings path.
fn embed(input: &Path, dir: &Path) -> PathBuf {
    let (code, _, err) = run(&[
        "ingest",
        "--input",
        input.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let emb = dir.join("embeddings.parquet");
    let (code, _, err) = run(&[
        "synth-embed",
        "--transitions",
        dir.join("transitions.parquet").to_str().unwrap(),
        "--out",
        emb.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    emb
}

/// Full comparison of fast and brute-force stages on one embedding.
fn check_exact(emb: &Embeddings, h: u32, thresh: f64, all_states_rows: usize) {
    let cfg = te::TeParams {
        way_steps: h,
        thresh,
    }
    .check()
    .unwrap();
    let fast = te::scores(emb, &cfg);
    let slow = te::scores_brute_force(emb, &cfg);
    assert!(fast == slow, "TE differs from brute force");
    let kept: Vec<usize> = (0..emb.len()).filter(|&i| fast.kept[i]).collect();
    assert!(
        kept.len() < emb.len() && !kept.is_empty(),
        "the filter should drop some states, kept {}",
        kept.len()
    );
    let all: Vec<usize> = (0..all_states_rows.min(emb.len())).collect();
    for rows in [&kept, &all] {
        let a = cluster::leader(emb, rows, h as f64 / 2.0);
        let b = cluster::leader_brute_force(emb, rows, h as f64 / 2.0);
        assert!(
            a == b,
            "leader clustering differs from brute force ({} vs {} nodes)",
            a.seed.len(),
            b.seed.len()
        );
        let (nodes, _) = cluster::tables(emb, rows, &a, None, Path::new("mem")).unwrap();
        let mut psi = Vec::new();
        gas_etl::artifact::table::extend_f32_list(&nodes, "psi", &mut psi).unwrap();
        let fast_edges = edges::build_edges(
            &edges::Nodes {
                psi: psi.clone(),
                dim: emb.dim,
            },
            h as f64,
        );
        let slow_edges = edges::edges_brute_force(&psi, emb.dim, h as f64);
        assert!(
            fast_edges == slow_edges,
            "edges differ from brute force ({} vs {})",
            fast_edges.len(),
            slow_edges.len()
        );
        println!(
            "{} states → {} nodes, {} edges",
            rows.len(),
            a.seed.len(),
            fast_edges.len()
        );
    }
}

#[test]
fn exact_on_the_bundled_pointmaze_sample() {
    let dir = tempfile::tempdir().unwrap();
    let e = embeddings::read(&embed(
        &sample("pointmaze-medium-stitch-100ep.npz"),
        dir.path(),
    ))
    .unwrap();
    check_exact(&e, 8, 0.99, usize::MAX);
    // a smaller H gives more nodes and exercises more of the index
    check_exact(&e, 3, 0.9, usize::MAX);
}

#[test]
fn exact_on_pointmaze_giant_stitch() {
    let Some(input) = dataset("pointmaze-giant-stitch-v0.npz") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let e = embeddings::read(&embed(&input, dir.path())).unwrap();
    check_exact(&e, 8, 0.99, 300_000);
}

#[test]
fn exact_with_repair_on_a_sparse_graph() {
    // A scene-play sample with synthetic ψ over its first two dimensions: two trajectories far apart at H = 2
    // need bridges.
    let dir = tempfile::tempdir().unwrap();
    let e = embeddings::read(&embed(&sample("scene-play-2ep.npz"), dir.path())).unwrap();
    let rows: Vec<usize> = (0..e.len()).step_by(7).collect();
    let a = cluster::leader(&e, &rows, 1.0);
    let (nodes, _) = cluster::tables(&e, &rows, &a, None, Path::new("mem")).unwrap();
    let mut psi = Vec::new();
    gas_etl::artifact::table::extend_f32_list(&nodes, "psi", &mut psi).unwrap();
    let fast = edges::build_edges(
        &edges::Nodes {
            psi: psi.clone(),
            dim: e.dim,
        },
        0.7,
    );
    assert!(
        fast.iter().any(|x| x.bridge),
        "expected a disconnected graph to repair"
    );
    assert!(fast == edges::edges_brute_force(&psi, e.dim, 0.7));
}

#[test]
fn cli_pipeline_writes_documented_tables_reproducibly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let emb = embed(&sample("pointmaze-medium-stitch-100ep.npz"), d);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let te_path = d.join("te.parquet");
    // H from --dataset, θ typed as users will
    let (code, out, err) = run(&[
        "te-filter",
        "--embeddings",
        &s(&emb),
        "--dataset",
        "pointmaze-medium-stitch-v0",
        "--thresh",
        "0.99",
        "--out",
        &s(&te_path),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("kept"), "{out}");
    let g = d.join("graph");
    let (code, _, err) = run(&[
        "cluster",
        "--embeddings",
        &s(&emb),
        "--te",
        &s(&te_path),
        "--way-steps",
        "8",
        "--out",
        &s(&g),
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = run(&[
        "graph",
        "--nodes",
        &s(&g.join("nodes.parquet")),
        "--way-steps",
        "8",
        "--out",
        &s(&g),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("edges"), "{out}");
    for (table, schema) in [
        ("nodes.parquet", "nodes.v2"),
        ("members.parquet", "members.v1"),
        ("edges.parquet", "edges.v1"),
    ] {
        let info = gas_etl::artifact::table_info(&g.join(table)).unwrap();
        let prov = info.provenance().unwrap();
        assert_eq!(prov.schema, schema);
        assert!(prov.config.contains("\"way_steps\":8"), "{}", prov.config);
        let (code, _, err) = run(&["validate", &s(&g.join(table))]);
        assert_eq!(code, 0, "{table}: {err}");
    }
    let manifest = std::fs::read_to_string(g.join("manifest.json")).unwrap();
    for t in ["nodes.parquet", "members.parquet", "edges.parquet"] {
        assert!(manifest.contains(t));
    }
    // second run: up to date; a fresh directory gives the same bytes
    let (_, out, _) = run(&[
        "graph",
        "--nodes",
        &s(&g.join("nodes.parquet")),
        "--way-steps",
        "8",
        "--out",
        &s(&g),
    ]);
    assert!(out.contains("up to date"), "{out}");
    let g2 = d.join("graph2");
    run(&[
        "cluster",
        "--embeddings",
        &s(&emb),
        "--te",
        &s(&te_path),
        "--way-steps",
        "8",
        "--out",
        &s(&g2),
    ]);
    run(&[
        "graph",
        "--nodes",
        &s(&g2.join("nodes.parquet")),
        "--way-steps",
        "8",
        "--out",
        &s(&g2),
    ]);
    for t in ["nodes.parquet", "members.parquet", "edges.parquet"] {
        assert!(
            std::fs::read(g.join(t)).unwrap() == std::fs::read(g2.join(t)).unwrap(),
            "{t} differs"
        );
    }
    // paths to a goal: the ψ of the last state of the dataset
    let e = embeddings::read(&emb).unwrap();
    let goal = d.join("goal.json");
    std::fs::write(&goal, serde_json::to_string(&e.row(e.len() - 1)).unwrap()).unwrap();
    let paths = d.join("paths.parquet");
    let (code, out, err) = run(&[
        "paths",
        "--graph",
        &s(&g),
        "--goal-psi",
        &s(&goal),
        "--way-steps",
        "8",
        "--out",
        &s(&paths),
    ]);
    assert_eq!(code, 0, "{err}");
    let n_nodes = gas_etl::artifact::table_info(&g.join("nodes.parquet"))
        .unwrap()
        .rows;
    assert!(out.contains(&format!("{n_nodes} reach the goal")), "{out}");
    // following next hops from any node reaches the goal with decreasing distance
    let gr = edges::Graph::load(&g).unwrap();
    let gp = gr.goal_paths(e.row(e.len() - 1), 8.0).unwrap();
    for v in 0..n_nodes as u32 {
        let p = gp.path(v).unwrap();
        for w in p.windows(2) {
            assert!(gp.dist[w[1] as usize] <= gp.dist[w[0] as usize]);
        }
        let last = *p.last().unwrap();
        assert!(
            gp.goal_edges.iter().any(|(n, _)| *n == last),
            "path of {v} ends at {last}, not linked to the goal"
        );
    }
    // ablations run through the CLI too
    let f = d.join("fps");
    let (code, out, err) = run(&[
        "cluster",
        "--embeddings",
        &s(&emb),
        "--all-states",
        "--selector",
        "fps",
        "--nodes",
        "50",
        "--way-steps",
        "8",
        "--out",
        &s(&f),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("(50 nodes)"), "{out}");
    let k = d.join("km");
    let (code, out, err) = run(&[
        "cluster",
        "--embeddings",
        &s(&emb),
        "--all-states",
        "--selector",
        "kmeans++",
        "--nodes",
        "40",
        "--way-steps",
        "8",
        "--out",
        &s(&k),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("nodes)"), "{out}");
}

fn write_emb(path: &Path, e: &Embeddings) {
    gas_etl::graph::embeddings::write(
        e,
        path,
        Provenance::new("embeddings.v1", &(), Default::default()),
    )
    .unwrap();
}

fn refused(args: &[&str], needles: &[&str], out_path: &Path) {
    let (code, stdout, err) = run(args);
    assert_eq!(code, 2, "stdout {stdout} stderr {err}");
    assert_eq!(err.lines().filter(|l| !l.is_empty()).count(), 1, "{err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in {err}");
    }
    assert!(!out_path.exists(), "{} was written", out_path.display());
}

#[test]
fn bad_input_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let line = Embeddings {
        episode: vec![0; 30],
        t: (0..30).collect(),
        psi: (0..30).flat_map(|i| [i as f32, 0.0]).collect(),
        dim: 2,
    };
    let good = d.join("good.parquet");
    write_emb(&good, &line);
    let out = d.join("te.parquet");
    refused(
        &[
            "te-filter",
            "--embeddings",
            &s(&good),
            "--way-steps",
            "0",
            "--thresh",
            "0.9",
            "--out",
            &s(&out),
        ],
        &["--way-steps"],
        &out,
    );
    refused(
        &[
            "te-filter",
            "--embeddings",
            &s(&good),
            "--way-steps",
            "4",
            "--thresh",
            "1.5",
            "--out",
            &s(&out),
        ],
        &["--thresh", "[-1, 1]"],
        &out,
    );
    refused(
        &[
            "te-filter",
            "--embeddings",
            &s(&good),
            "--thresh",
            "0.9",
            "--out",
            &s(&out),
        ],
        &["--way-steps is required"],
        &out,
    );
    // NaN in ψ
    let mut nan = line.clone();
    nan.psi[11] = f32::NAN;
    let p = d.join("nan.parquet");
    write_emb(&p, &nan);
    refused(
        &[
            "te-filter",
            "--embeddings",
            &s(&p),
            "--way-steps",
            "4",
            "--thresh",
            "0.9",
            "--out",
            &s(&out),
        ],
        &["nan.parquet", "row 5", "non-finite"],
        &out,
    );
    // rows out of order
    let mut swapped = line.clone();
    swapped.t.swap(3, 4);
    let p = d.join("order.parquet");
    write_emb(&p, &swapped);
    refused(
        &[
            "te-filter",
            "--embeddings",
            &s(&p),
            "--way-steps",
            "4",
            "--thresh",
            "0.9",
            "--out",
            &s(&out),
        ],
        &["order.parquet", "row 3", "dataset order"],
        &out,
    );
    // empty table
    let empty = Embeddings {
        episode: vec![],
        t: vec![],
        psi: vec![],
        dim: 2,
    };
    let p = d.join("empty.parquet");
    write_emb(&p, &empty);
    refused(
        &[
            "te-filter",
            "--embeddings",
            &s(&p),
            "--way-steps",
            "4",
            "--thresh",
            "0.9",
            "--out",
            &s(&out),
        ],
        &["empty.parquet", "empty"],
        &out,
    );
    // a TE table that does not match the embeddings
    let (code, _, err) = run(&[
        "te-filter",
        "--embeddings",
        &s(&good),
        "--way-steps",
        "4",
        "--thresh",
        "0.9",
        "--out",
        &s(&out),
    ]);
    assert_eq!(code, 0, "{err}");
    let other = Embeddings {
        episode: vec![0; 20],
        t: (0..20).collect(),
        psi: (0..20).flat_map(|i| [0.0, i as f32]).collect(),
        dim: 2,
    };
    let op = d.join("other.parquet");
    write_emb(&op, &other);
    let g = d.join("g");
    refused(
        &[
            "cluster",
            "--embeddings",
            &s(&op),
            "--te",
            &s(&out),
            "--way-steps",
            "4",
            "--out",
            &s(&g),
        ],
        &["te.parquet", "another embeddings table"],
        &g.join("nodes.parquet"),
    );
    // no state kept (a TE table from another tool with every state dropped)
    let kept_none = d.join("none.parquet");
    {
        use arrow_array::{ArrayRef, BooleanArray, Float64Array, RecordBatch, UInt32Array};
        use std::sync::Arc;
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt32Array::from(line.episode.clone())),
            Arc::new(UInt32Array::from(line.t.clone())),
            Arc::new(Float64Array::from(vec![0.0; 30])),
            Arc::new(BooleanArray::from(vec![false; 30])),
        ];
        let b = RecordBatch::try_new(gas_etl::artifact::schema::te(), cols).unwrap();
        gas_etl::artifact::write_table(
            &kept_none,
            gas_etl::artifact::schema::te(),
            &[b],
            Provenance::new("te.v1", &(), Default::default()),
        )
        .unwrap();
    }
    refused(
        &[
            "cluster",
            "--embeddings",
            &s(&good),
            "--te",
            &s(&kept_none),
            "--way-steps",
            "4",
            "--out",
            &s(&g),
        ],
        &["no state is kept"],
        &g.join("nodes.parquet"),
    );
    // D mismatch between the graph and a goal
    let (code, _, err) = run(&[
        "cluster",
        "--embeddings",
        &s(&good),
        "--te",
        &s(&out),
        "--way-steps",
        "4",
        "--out",
        &s(&g),
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = run(&[
        "graph",
        "--nodes",
        &s(&g.join("nodes.parquet")),
        "--way-steps",
        "4",
        "--out",
        &s(&g),
    ]);
    assert_eq!(code, 0, "{err}");
    let goal = d.join("goal.json");
    std::fs::write(&goal, "[1.0, 2.0, 3.0]").unwrap();
    let paths = d.join("paths.parquet");
    refused(
        &[
            "paths",
            "--graph",
            &s(&g),
            "--goal-psi",
            &s(&goal),
            "--way-steps",
            "4",
            "--out",
            &s(&paths),
        ],
        &["width 3", "width 2"],
        &paths,
    );
    refused(
        &[
            "graph",
            "--nodes",
            &s(&g.join("nodes.parquet")),
            "--way-steps=-1",
            "--out",
            &s(&d.join("g3")),
        ],
        &["--way-steps"],
        &d.join("g3").join("edges.parquet"),
    );
}

/// An output that is the command's own input, a named pipe or a directory is refused with exit 2, and the input
/// is left as it was.
#[test]
fn outputs_never_replace_inputs_or_special_files() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let emb = embed(&sample("pointmaze-medium-stitch-100ep.npz"), d);
    let before = std::fs::read(&emb).unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let te = |out: &Path| {
        run(&[
            "te-filter",
            "--embeddings",
            &s(&emb),
            "--way-steps",
            "8",
            "--thresh",
            "0.99",
            "--out",
            &s(out),
        ])
    };
    let (code, _, err) = te(&emb);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("overwrite"), "{err}");
    assert_eq!(
        std::fs::read(&emb).unwrap(),
        before,
        "the input was changed"
    );
    let fifo = d.join("pipe.parquet");
    let c = std::ffi::CString::new(s(&fifo)).unwrap();
    // SAFETY: a plain mkfifo(3) call on a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
    let (code, _, err) = te(&fifo);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("named pipe"), "{err}");
    let (code, _, err) = te(d);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("a directory"), "{err}");
}

/// More fps or k-means++ nodes than distinct ψ (here every ψ is equal) is one clear error, not a panic.
#[test]
fn more_nodes_than_distinct_psi_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("const.parquet");
    let n = 40;
    let e = Embeddings::from_parts(
        &path,
        vec![0; n],
        (0..n as u32).collect(),
        vec![0.5; n * 4],
        4,
    )
    .unwrap();
    write_emb(&path, &e);
    for selector in ["fps", "kmeans++"] {
        let out = dir.path().join(selector);
        refused(
            &[
                "cluster",
                "--embeddings",
                path.to_str().unwrap(),
                "--all-states",
                "--selector",
                selector,
                "--nodes",
                "10",
                "--way-steps",
                "8",
                "--out",
                out.to_str().unwrap(),
            ],
            &["10 nodes", "1 distinct", "--nodes 1"],
            &out.join("nodes.parquet"),
        );
    }
}

/// A ψ width past any real use is refused at the edge instead of growing memory until the machine gives out.
#[test]
fn huge_synthetic_width_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (code, _, err) = run(&[
        "ingest",
        "--input",
        sample("pointmaze-medium-stitch-100ep-val.npz")
            .to_str()
            .unwrap(),
        "--out",
        d.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let out = d.join("e.parquet");
    refused(
        &[
            "synth-embed",
            "--transitions",
            d.join("transitions.parquet").to_str().unwrap(),
            "--dim",
            "100000000",
            "--out",
            out.to_str().unwrap(),
        ],
        &["--dim", "4096", "100000000"],
        &out,
    );
}

/// `gas-etl te-filter` of embeddings `e` into `out` (H 8, θ 0.9).
fn te_filter(e: &Path, out: &Path) -> (i32, String, String) {
    run(&[
        "te-filter",
        "--embeddings",
        e.to_str().unwrap(),
        "--way-steps",
        "8",
        "--thresh",
        "0.9",
        "--out",
        out.to_str().unwrap(),
    ])
}

/// Bit rot is found wherever a table travels: with no manifest beside it, a table with 64 bytes of a column
/// chunk zeroed or flipped is refused by `validate` and by a stage that reads it, naming the file and the
/// column, and the stage writes nothing. The same table undamaged, and a copy another writer made (whose
/// footer carries the key over with stale checksums), read as before.
#[test]
fn tables_with_damaged_chunks_are_refused_without_their_manifest() {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let dir = tempfile::tempdir().unwrap();
    let emb = embed(&sample("pointmaze-medium-stitch-100ep.npz"), dir.path());
    let good = std::fs::read(&emb).unwrap();
    let md = SerializedFileReader::new(std::fs::File::open(&emb).unwrap())
        .unwrap()
        .metadata()
        .clone();
    assert!(
        md.file_metadata()
            .key_value_metadata()
            .unwrap()
            .iter()
            .any(|kv| kv.key == "gas.chunk_crc32"),
        "no chunk checksums in the footer"
    );
    // (column, chunk start, chunk length) of every column chunk
    let chunks: Vec<(String, usize, usize)> = md
        .row_groups()
        .iter()
        .flat_map(|rg| rg.columns().iter())
        .map(|c| {
            let (start, len) = c.byte_range();
            (
                c.column_descr().path().parts()[0].clone(),
                start as usize,
                len as usize,
            )
        })
        .collect();
    assert!(chunks.len() >= 3, "{chunks:?}");
    let te = te_filter;
    let mut cases = 0;
    for (k, (column, start, len)) in chunks.iter().enumerate() {
        assert!(*len > 64, "chunk of {column} is {len} bytes");
        // at the chunk's start (a page header), its middle and its end, zeroed and flipped
        for (o, at) in [*start, start + len / 2 - 32, start + len - 64]
            .into_iter()
            .enumerate()
        {
            for zero in [true, false] {
                let mut bad = good.clone();
                let slice = &mut bad[at..at + 64];
                if zero {
                    if slice.iter().all(|b| *b == 0) {
                        continue; // zeroing changes nothing here; the flip below covers the offset
                    }
                    slice.fill(0);
                } else {
                    slice.iter_mut().for_each(|b| *b = !*b);
                }
                let sub = dir.path().join(format!("c{k}-{o}-{zero}"));
                std::fs::create_dir_all(&sub).unwrap();
                let e = sub.join("embeddings.parquet");
                std::fs::write(&e, &bad).unwrap();
                let (code, out, err) = run(&["validate", e.to_str().unwrap()]);
                assert_ne!(code, 0, "validate passed a table damaged at {at}: {out}");
                let named = |err: &str| {
                    err.contains(e.to_str().unwrap()) && err.contains(&format!("column `{column}`"))
                };
                assert!(named(&err), "damage at {at} in {column}: {err}");
                let t = sub.join("te.parquet");
                let (code, _, err) = te(&e, &t);
                assert_ne!(code, 0, "te-filter read a table damaged at {at}");
                assert!(named(&err), "te-filter, damage at {at} in {column}: {err}");
                assert!(!t.exists(), "te-filter wrote from a damaged table");
                cases += 1;
            }
        }
    }
    assert!(cases >= 2 * chunks.len() * 2, "{cases} cases");
    // undamaged, without its manifest: reads
    let sub = dir.path().join("good");
    std::fs::create_dir_all(&sub).unwrap();
    std::fs::copy(&emb, sub.join("embeddings.parquet")).unwrap();
    let (code, out, err) = run(&["validate", sub.join("embeddings.parquet").to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    // rewritten by another writer that kept the footer's key-value pairs: the stale checksums are not applied
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    recompress(
        &emb,
        &other.join("embeddings.parquet"),
        parquet::basic::Compression::SNAPPY,
    );
    let (code, out, err) = run(&[
        "validate",
        other.join("embeddings.parquet").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
}

/// A FIFO given where a file belongs (a table to inspect or validate, a dataset to ingest) is refused at once
/// with one line naming it, instead of waiting forever for a writer.
#[test]
fn fifos_given_as_inputs_are_refused_without_waiting() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("t.parquet");
    let npz = dir.path().join("d.npz");
    for f in [&fifo, &npz] {
        let ok = std::process::Command::new("mkfifo")
            .arg(f)
            .status()
            .unwrap();
        assert!(ok.success(), "mkfifo");
    }
    let out = dir.path().join("out");
    for args in [
        vec!["inspect", fifo.to_str().unwrap()],
        vec!["validate", fifo.to_str().unwrap()],
        vec![
            "ingest",
            "--input",
            npz.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    ] {
        let mut child = bin()
            .args(&args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if start.elapsed().as_secs() > 30 {
                let _ = child.kill();
                panic!("{args:?} still waits on the FIFO after 30 s");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        let mut err = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
        assert_eq!(status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains("not a regular file (a FIFO)"),
            "{args:?}: {err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
    assert!(!out.exists(), "ingest wrote from a FIFO");
}

/// Rewrite a Parquet table with another codec, keeping its rows and key-value metadata (as pyarrow, polars
/// or DuckDB would write it).
fn recompress(src: &Path, dst: &Path, codec: parquet::basic::Compression) {
    use parquet::arrow::ArrowWriter;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let b = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(src).unwrap()).unwrap();
    let kv = b.metadata().file_metadata().key_value_metadata().cloned();
    let schema = b.schema().clone();
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(codec)
        .set_key_value_metadata(kv)
        .build();
    let mut w =
        ArrowWriter::try_new(std::fs::File::create(dst).unwrap(), schema, Some(props)).unwrap();
    for batch in b.build().unwrap() {
        w.write(&batch.unwrap()).unwrap();
    }
    w.close().unwrap();
}

#[test]
fn tables_in_every_common_codec_are_read() {
    use parquet::basic::{BrotliLevel, Compression, GzipLevel, ZstdLevel};
    let dir = tempfile::tempdir().unwrap();
    let emb = embed(&sample("pointmaze-medium-stitch-100ep.npz"), dir.path());
    let te_args = te_filter;
    let reference = dir.path().join("te-snappy.parquet");
    let (code, _, err) = te_args(&emb, &reference);
    assert_eq!(code, 0, "{err}");
    let kept = |p: &Path| {
        let mut v = Vec::new();
        for b in gas_etl::artifact::read_batches_parallel(p, 1 << 16).unwrap() {
            gas_etl::artifact::table::extend_bool(&b, "kept", &mut v).unwrap();
        }
        v
    };
    for (name, codec) in [
        ("zstd", Compression::ZSTD(ZstdLevel::default())),
        ("gzip", Compression::GZIP(GzipLevel::default())),
        ("lz4", Compression::LZ4_RAW),
        ("lz4-hadoop", Compression::LZ4),
        ("brotli", Compression::BROTLI(BrotliLevel::default())),
    ] {
        let sub = dir.path().join(name);
        std::fs::create_dir_all(&sub).unwrap();
        let e = sub.join("embeddings.parquet");
        recompress(&emb, &e, codec);
        let (code, out, err) = run(&["validate", e.to_str().unwrap()]);
        assert_eq!(code, 0, "validate {name}: {out}{err}");
        let t = sub.join("te.parquet");
        let (code, _, err) = te_args(&e, &t);
        assert_eq!(code, 0, "te-filter {name}: {err}");
        assert_eq!(kept(&t), kept(&reference), "{name}");
        // cluster reads the TE table in this codec too
        let t2 = sub.join("te2.parquet");
        recompress(&t, &t2, codec);
        let (code, _, err) = run(&[
            "cluster",
            "--embeddings",
            e.to_str().unwrap(),
            "--te",
            t2.to_str().unwrap(),
            "--way-steps",
            "8",
            "--out",
            sub.join("g").to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "cluster {name}: {err}");
    }
}

/// An output directory that is a file (or lies under one) is one line with a fix, not a bare "File exists".
#[test]
fn a_file_in_the_way_of_an_output_directory_gets_a_fix() {
    let dir = tempfile::tempdir().unwrap();
    let emb = embed(&sample("pointmaze-medium-stitch-100ep.npz"), dir.path());
    let blocker = dir.path().join("blocker");
    std::fs::write(&blocker, b"not a directory").unwrap();
    for out in [blocker.clone(), blocker.join("sub")] {
        let (code, _, err) = run(&[
            "cluster",
            "--embeddings",
            emb.to_str().unwrap(),
            "--all-states",
            "--way-steps",
            "8",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{err}");
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "{err}");
        assert!(lines[0].contains("fix: a file is in the way"), "{err}");
        assert_eq!(std::fs::read(&blocker).unwrap(), b"not a directory");
    }
}

/// graph refuses a members table from another clustering, and eval's loader refuses edges built from other
/// nodes.
#[test]
fn tables_from_other_lineages_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let emb = embed(&sample("pointmaze-medium-stitch-100ep.npz"), dir.path());
    let cluster_into = |out: &Path, h: &str| {
        let (code, _, err) = run(&[
            "cluster",
            "--embeddings",
            emb.to_str().unwrap(),
            "--all-states",
            "--way-steps",
            h,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{err}");
    };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    cluster_into(&a, "8");
    cluster_into(&b, "6");
    // b's members beside a's nodes
    std::fs::copy(b.join("members.parquet"), a.join("members.parquet")).unwrap();
    let graph_of = |d: &Path, h: &str| {
        run(&[
            "graph",
            "--nodes",
            d.join("nodes.parquet").to_str().unwrap(),
            "--way-steps",
            h,
            "--out",
            d.to_str().unwrap(),
        ])
    };
    let (code, _, err) = graph_of(&a, "8");
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("another clustering"), "{err}");
    assert!(!a.join("edges.parquet").exists());
    // edges of b's graph beside a's nodes: the planner's loader refuses them
    let (code, _, err) = graph_of(&b, "6");
    assert_eq!(code, 0, "{err}");
    std::fs::copy(b.join("edges.parquet"), a.join("edges.parquet")).unwrap();
    let e = edges::Graph::load(&a).unwrap_err().to_string();
    assert!(e.contains("another nodes table"), "{e}");
}
