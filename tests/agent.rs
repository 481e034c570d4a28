//! The low-level agent and the evaluation loop: training runs and resumes exactly, the subgoal rules, and the
//! evaluation refuses mismatched artifacts, survives nothing half-written when the bridge dies, and runs real
//! OGBench episodes.

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::*;
use gas_etl::eval::{self, EvalConfig};
use gas_etl::policy::{self, PolicyParams, Subgoal};
use indicatif::ProgressBar;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// A pointmaze-shaped world: 2-d observations moving by their 2-d actions; ψ trained briefly; graph built.
struct World {
    _dir: tempfile::TempDir,
    transitions: PathBuf,
    tdr: PathBuf,
    graph: PathBuf,
    root: PathBuf,
}

fn world() -> World {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_path_buf();
    let (eps, len) = (12usize, 30usize);
    let n = eps * len;
    let mut obs = Vec::new();
    let mut act = Vec::new();
    for e in 0..eps {
        let (mut x, mut y) = (e as f32 * 0.5, 0.0f32);
        for t in 0..len {
            let a = [((e + t) % 3) as f32 * 0.5 - 0.5, 0.8];
            obs.extend([x, y]);
            act.extend(a);
            x += 0.1 * a[0];
            y += 0.1 * a[1];
        }
    }
    let term: Vec<bool> = (0..n).map(|i| i % len == len - 1).collect();
    let npz = d.join("w.npz");
    write_npz(
        &npz,
        &[
            ("observations", npy(&[n as u64, 2], &obs)),
            ("actions", npy(&[n as u64, 2], &act)),
            ("terminals", npy(&[n as u64], &term)),
        ],
    );
    assert_eq!(run(&["ingest", "--input", &s(&npz), "--out", &s(&d)]).0, 0);
    let t = d.join("transitions.parquet");
    let tdr = d.join("tdr");
    let (code, _, err) = train_tdr(
        &t,
        &tdr,
        &[
            "--steps",
            "60",
            "--batch",
            "64",
            "--hidden",
            "32,32",
            "--lr",
            "0.001",
            "--checkpoint-every",
            "60",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let e = d.join("e.parquet");
    assert_eq!(
        run(&[
            "embed",
            "--tdr",
            &s(&tdr),
            "--transitions",
            &s(&t),
            "--out",
            &s(&e)
        ])
        .0,
        0
    );
    let g = d.join("g");
    assert_eq!(
        run(&[
            "cluster",
            "--embeddings",
            &s(&e),
            "--all-states",
            "--way-steps",
            "2",
            "--out",
            &s(&g)
        ])
        .0,
        0
    );
    assert_eq!(
        run(&[
            "graph",
            "--nodes",
            &s(&g.join("nodes.parquet")),
            "--way-steps",
            "2",
            "--out",
            &s(&g)
        ])
        .0,
        0
    );
    World {
        _dir: dir,
        transitions: t,
        tdr,
        graph: g,
        root: d,
    }
}

/// `policy::train` over unchecked settings (checked here, as every caller of the library does first).
fn train(
    t: &Path,
    tdr: &Path,
    out: &Path,
    p: &PolicyParams,
    resume: bool,
    pb: &ProgressBar,
) -> Result<policy::PolicyOutcome, policy::PolicyError> {
    policy::train(t, tdr, out, &p.check()?, resume, pb)
}

fn small(steps: u64) -> PolicyParams {
    PolicyParams {
        hidden: vec![32, 32],
        batch: 64,
        steps,
        way_steps: 2,
        checkpoint_every: 1000,
        log_every: 5,
        ..PolicyParams::default()
    }
}

#[test]
fn trains_resumes_exactly_and_checks_its_config() {
    let w = world();
    let pb = indicatif::ProgressBar::hidden();
    let a = w.root.join("pa");
    let cfg = PolicyParams {
        checkpoint_every: 10,
        ..small(20)
    };
    let r = train(&w.transitions, &w.tdr, &a, &cfg, false, &pb).unwrap();
    assert_eq!(r.steps, 20);
    assert!(r.last.unwrap().loss.is_finite());
    let b = w.root.join("pb");
    train(
        &w.transitions,
        &w.tdr,
        &b,
        &PolicyParams {
            steps: 10,
            ..cfg.clone()
        },
        false,
        &pb,
    )
    .unwrap();
    let r = train(&w.transitions, &w.tdr, &b, &cfg, true, &pb).unwrap();
    assert_eq!(r.resumed_from, Some(10));
    assert!(
        std::fs::read(a.join("model.bpk")).unwrap() == std::fs::read(b.join("model.bpk")).unwrap(),
        "resumed weights differ"
    );
    let e = train(
        &w.transitions,
        &w.tdr,
        &b,
        &PolicyParams {
            alpha: 3.0,
            steps: 30,
            ..cfg
        },
        true,
        &pb,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("another config"), "{e}");
    // every subgoal rule trains
    for rule in ["paper", "step:5", "random"] {
        let (code, _, err) = train_policy(
            &w.transitions,
            &w.tdr,
            &w.root.join(rule.replace(':', "-")),
            &[
                "--subgoal",
                rule,
                "--steps",
                "5",
                "--batch",
                "32",
                "--hidden",
                "16,16",
                "--way-steps",
                "2",
            ],
        );
        assert_eq!(code, 0, "{rule}: {err}");
    }
    // an actor wider than the critics trains, is recorded, and loads to act with its own widths
    let wide = w.root.join("wide-actor");
    let (code, _, err) = train_policy(
        &w.transitions,
        &w.tdr,
        &wide,
        &[
            "--steps",
            "5",
            "--batch",
            "32",
            "--hidden",
            "16",
            "--actor-hidden",
            "24,8",
            "--way-steps",
            "2",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let loaded = policy::Policy::load(&wide).unwrap();
    assert_eq!(loaded.config.params.actor_hidden, Some(vec![24, 8]));
    let widths = |m: &gas_etl::nn::mlp::Mlp| -> Vec<usize> {
        m.hidden.iter().map(|l| l.weight.dims()[1]).collect()
    };
    assert_eq!(widths(&loaded.agent.actor), [24, 8]);
    assert_eq!(widths(&loaded.agent.value), [16]);
    assert!(loaded.agent.critics.iter().all(|c| widths(c) == [16]));
    let (obs, k) = (loaded.config.obs_dim, loaded.config.psi_dim);
    let act = loaded.action(&vec![0.1; obs], &vec![0.0; k], &vec![1.0; k]);
    assert_eq!(act.len(), loaded.config.action_dim);
    assert!(act.iter().all(|x| x.is_finite() && x.abs() <= 1.0));
    let (code, _, err) = train_policy(
        &w.transitions,
        &w.tdr,
        &w.root.join("x"),
        &["--subgoal", "sideways", "--steps", "5"],
    );
    assert_eq!(code, 2);
    assert!(err.contains("unknown subgoal rule"), "{err}");
    // a ψ trained on another dataset (same observation width) is refused
    let other = w.root.join("other");
    let (code, _, err) = run(&[
        "ingest",
        "--input",
        &s(&sample("pointmaze-medium-stitch-100ep.npz")),
        "--out",
        &s(&other),
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = train_policy(
        &other.join("transitions.parquet"),
        &w.tdr,
        &w.root.join("mismatch"),
        &["--steps", "5"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("trained on another transitions table"),
        "{err}"
    );
    assert!(!w.root.join("mismatch").exists());
}

/// bf16 products in the policy (where the CPU has them): training runs through the CLI flag, the checkpoint
/// records the products, resuming is exact, and resuming with f32 is refused by name.
#[test]
fn policy_trains_in_bf16_and_refuses_another_precision() {
    use gas_etl::nn::linear::Precision;
    let Some(isa) = gas_etl::kernels::bf16::best() else {
        assert!(
            !gas_etl::kernels::isa_required("avx512-bf16"),
            "GAS_REQUIRE_ISA names avx512-bf16, but this CPU has no bf16 kernel"
        );
        // no bf16 here: the flag is refused with a usage error that names the missing CPU features, and
        // nothing is written
        let w = world();
        let out = w.root.join("bf16-refused");
        let (code, _, err) = train_policy(
            &w.transitions,
            &w.tdr,
            &out,
            &["--steps", "10", "--precision", "bf16"],
        );
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains("precision") && err.contains("amx_bf16") && err.contains("avx512_bf16"),
            "{err}"
        );
        assert!(!out.exists(), "a refused run wrote {}", out.display());
        skip(
            "bf16 policy: this CPU has neither amx_bf16 nor avx512_bf16 (checked that bf16 is refused)",
        );
        return;
    };
    let w = world();
    let pb = indicatif::ProgressBar::hidden();
    let cfg = PolicyParams {
        checkpoint_every: 10,
        precision: Precision::Bf16,
        ..small(20)
    };
    let a = w.root.join("bf16-a");
    let r = train(&w.transitions, &w.tdr, &a, &cfg, false, &pb).unwrap();
    assert!(r.last.unwrap().loss.is_finite());
    let state = std::fs::read_to_string(a.join("state.json")).unwrap();
    assert!(
        state.contains(&format!("\"matmul\":\"{}\"", isa.name())),
        "{state}"
    );
    let b = w.root.join("bf16-b");
    let half = PolicyParams {
        steps: 10,
        ..cfg.clone()
    };
    train(&w.transitions, &w.tdr, &b, &half, false, &pb).unwrap();
    train(&w.transitions, &w.tdr, &b, &cfg, true, &pb).unwrap();
    assert!(
        std::fs::read(a.join("model.bpk")).unwrap() == std::fs::read(b.join("model.bpk")).unwrap(),
        "resumed bf16 weights differ"
    );
    let (code, _, err) = train_policy(
        &w.transitions,
        &w.tdr,
        &a,
        &[
            "--config",
            &s(&a.join("config.json")),
            "--steps",
            "30",
            "--precision",
            "f32",
            "--resume",
        ],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(isa.name()) && err.contains("precision"),
        "{err}"
    );
}

#[test]
fn subgoal_rules_follow_the_spec() {
    let w = world();
    let m = gas_etl::tdr::TdrModel::load(&w.tdr).unwrap();
    let d = policy::load_data(&w.transitions, &m, 2.0, &indicatif::ProgressBar::hidden()).unwrap();
    let mut rng = <rand_chacha::ChaCha8Rng as rand_core::SeedableRng>::seed_from_u64(0);
    for i in [0usize, 7, 29, 31, 200] {
        let f = d.f_sub[i] as usize;
        assert!(f >= i && f <= d.traj_end[i] as usize);
        assert_eq!(
            policy::subgoal_index(&d, i, Subgoal::Paper, 0.99, &mut rng),
            Some(f)
        );
        let r = policy::subgoal_index(&d, i, Subgoal::Ref, 0.99, &mut rng).unwrap();
        assert!(r > i.min(f) || r == f, "ref subgoal {r} for {i}");
        assert!(r <= f);
        assert_eq!(
            policy::subgoal_index(&d, i, Subgoal::Step(3), 0.99, &mut rng),
            Some((i + 3).min(d.traj_end[i] as usize))
        );
        assert_eq!(
            policy::subgoal_index(&d, i, Subgoal::Random, 0.99, &mut rng),
            None
        );
    }
}

fn read_steps(path: &Path) -> u64 {
    let mut total = 0;
    for b in gas_etl::artifact::read_batches_parallel(path, 1024).unwrap() {
        let c = b
            .column_by_name("steps")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow_array::UInt64Array>()
            .unwrap()
            .clone();
        total += c.values().iter().sum::<u64>();
    }
    total
}

/// (rows, `end` rows, `node` rows with a subgoal position)
fn read_trajectories(path: &Path) -> (usize, usize, usize) {
    let (mut rows, mut ends, mut with_xy) = (0, 0, 0);
    for b in gas_etl::artifact::read_batches_parallel(path, 1 << 16).unwrap() {
        let aim = b
            .column_by_name("aim")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow_array::StringArray>()
            .unwrap()
            .clone();
        let sx = b
            .column_by_name("subgoal_x")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow_array::Float32Array>()
            .unwrap()
            .clone();
        for i in 0..b.num_rows() {
            rows += 1;
            match aim.value(i) {
                "end" => ends += 1,
                "node" => with_xy += usize::from(!arrow_array::Array::is_null(&sx, i)),
                "goal" => assert!(arrow_array::Array::is_null(&sx, i)),
                other => panic!("aim {other}"),
            }
        }
    }
    (rows, ends, with_xy)
}

fn read_bool_column(path: &Path, name: &str) -> Vec<bool> {
    let mut out = Vec::new();
    for b in gas_etl::artifact::read_batches_parallel(path, 1 << 16).unwrap() {
        gas_etl::artifact::table::extend_bool(&b, name, &mut out).unwrap();
    }
    out
}

fn er(python: &Path, script: &Path, timeout: Duration, workers: usize) -> eval::EvalRun {
    eval::EvalRun {
        python: python.to_path_buf(),
        script: script.to_path_buf(),
        knobs: eval::EvalKnobs {
            save_trajectories: false,
            workers,
            timeout,
        },
    }
}

fn cfg(env: &str) -> EvalConfig {
    EvalConfig {
        env: env.into(),
        tasks: vec![1, 2],
        episodes: 2,
        seed_offset: 0,
        way_steps: 2.0,
        final_goal_nodes: 2,
        stall_decisions: 0,
        goal_attempt_decisions: 0,
        stall_count: Default::default(),
        max_steps: 15,
    }
}

#[test]
fn evaluates_real_ogbench_episodes_and_refuses_mismatches() {
    let w = world();
    let pb = indicatif::ProgressBar::hidden();
    let p = w.root.join("policy");
    train(&w.transitions, &w.tdr, &p, &small(10), false, &pb).unwrap();
    let evaluate = |tdr: &Path, env: &str, python: &Path, script: &Path, secs: u64, workers| {
        let run = er(python, script, Duration::from_secs(secs), workers);
        eval::evaluate(&p, tdr, &w.graph, &cfg(env), &run, &pb)
    };
    if let Some(py) = python_with_ogbench() {
        // `gas-etl eval` on pointmaze-medium-navigate with H 2, trajectories and subgoal positions, then `extra`
        let cli_eval = |out: &Path, extra: &[&str]| {
            let (pp, tdr, graph, pys, t, o) = (
                s(&p),
                s(&w.tdr),
                s(&w.graph),
                s(&py),
                s(&w.transitions),
                s(out),
            );
            let mut args = vec![
                "eval",
                "--policy",
                &pp,
                "--tdr",
                &tdr,
                "--graph",
                &graph,
                "--env",
                "pointmaze-medium-navigate-v0",
                "--way-steps",
                "2",
                "--python",
                &pys,
                "--save-trajectories",
                "--transitions",
                &t,
                "--out",
                &o,
            ];
            args.extend_from_slice(extra);
            run(&args)
        };
        let out = w.root.join("eval");
        let (code, o, err) = cli_eval(
            &out,
            &[
                "--tasks",
                "1,3",
                "--episodes",
                "2",
                "--max-steps",
                "15",
                "--workers",
                "2",
            ],
        );
        assert_eq!(code, 0, "{err}");
        let steps: u64 = read_steps(&out.join("eval.parquet"));
        let traj = out.join("trajectories.parquet");
        let (rows, ends, nodes_with_xy) = read_trajectories(&traj);
        assert_eq!(ends, 4, "one end row per episode");
        assert_eq!(rows as u64, steps + 4, "one row per step plus the end row");
        assert!(
            nodes_with_xy > 0,
            "subgoal positions come from the transitions"
        );
        assert!(
            o.contains("task 1:") && o.contains("task 3:") && o.contains("overall:"),
            "{o}"
        );
        let info = gas_etl::artifact::table_info(&out.join("eval.parquet")).unwrap();
        assert_eq!(info.rows, 4);
        // a final-goal switch at any path length: the actor aims at the goal from the first step
        let direct = w.root.join("eval-direct");
        let (code, _, err) = cli_eval(
            &direct,
            &[
                "--tasks",
                "1",
                "--episodes",
                "1",
                "--max-steps",
                "5",
                "--final-goal-nodes",
                "1000",
            ],
        );
        assert_eq!(code, 0, "{err}");
        let (rows, ends, nodes_with_xy) = read_trajectories(&direct.join("trajectories.parquet"));
        assert_eq!(
            (ends, nodes_with_xy),
            (1, 0),
            "{rows} rows, none aimed at a node"
        );
        // stall handling with a patience of one decision (and no final-goal switch, so that every decision aims
        // at a node): subgoals held longer are taken out, the trajectories mark those decisions and plan-stats
        // counts them
        let stall = w.root.join("eval-stall");
        let (code, o, err) = cli_eval(
            &stall,
            &[
                "--tasks",
                "1",
                "--episodes",
                "1",
                "--max-steps",
                "15",
                "--stall-decisions",
                "1",
                "--final-goal-nodes",
                "0",
            ],
        );
        assert_eq!(code, 0, "{err}");
        assert!(o.contains("stall handling (1 decisions in a row): "), "{o}");
        let blocked = read_bool_column(&stall.join("trajectories.parquet"), "blocked");
        let n_blocked = blocked.iter().filter(|&&b| b).count();
        assert!(n_blocked > 0, "{o}");
        assert!(
            o.contains(&format!("{n_blocked} nodes taken out, in 1 of 1 episodes")),
            "{o}"
        );
        let (code, so, err) = run(&["plan-stats", "--eval", &s(&stall), "--way-steps", "2"]);
        assert_eq!(code, 0, "{err}");
        let st: serde_json::Value = serde_json::from_str(so.lines().last().unwrap()).unwrap();
        assert_eq!(st[0]["taken_out"].as_f64(), Some(n_blocked as f64), "{so}");
        // `plan-stats` reads the decisions back, per task
        let (code, o, err) = run(&["plan-stats", "--eval", &s(&out), "--way-steps", "2"]);
        assert_eq!(code, 0, "{err}");
        let stats: serde_json::Value = serde_json::from_str(o.lines().last().unwrap()).unwrap();
        let stats = stats.as_array().unwrap();
        assert_eq!(stats.len(), 2, "{o}");
        for t in stats {
            assert_eq!(t["episodes"], 2, "{t}");
            let lost = t["lost"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&lost), "{t}");
        }
        // without trajectories there is nothing to diagnose: the fix is named
        let bare = w.root.join("eval-bare");
        std::fs::create_dir_all(&bare).unwrap();
        std::fs::copy(out.join("eval.parquet"), bare.join("eval.parquet")).unwrap();
        let (code, _, err) = run(&["plan-stats", "--eval", &s(&bare), "--way-steps", "2"]);
        assert_eq!(code, 2);
        assert!(err.contains("trajectories.parquet"), "{err}");
        // the policy alone needs dataset states the environment can restore: the synthetic world has none
        let (code, _, err) = run(&[
            "subgoal-eval",
            "--policy",
            &s(&p),
            "--tdr",
            &s(&w.tdr),
            "--transitions",
            &s(&w.transitions),
            "--env",
            "pointmaze-medium-navigate-v0",
            "--python",
            &s(&py),
        ]);
        assert_eq!(code, 2);
        assert!(err.contains("qpos") && err.contains("fix:"), "{err}");
        // `reach` places each task's start and goal on the graph, through the same bridge
        let reach = |env: &str| {
            run(&[
                "reach",
                "--graph",
                &s(&w.graph),
                "--tdr",
                &s(&w.tdr),
                "--env",
                env,
                "--tasks",
                "1,3",
                "--way-steps",
                "2",
                "--python",
                &s(&py),
            ])
        };
        let (code, o, err) = reach("pointmaze-medium-navigate-v0");
        assert_eq!(code, 0, "{err}");
        let json: serde_json::Value = serde_json::from_str(o.lines().last().unwrap()).unwrap();
        let nodes = gas_etl::artifact::table_info(&w.graph.join("nodes.parquet"))
            .unwrap()
            .rows;
        assert_eq!(
            json["graph"]["nodes"].as_u64(),
            Some(nodes as u64),
            "{json}"
        );
        let tasks = json["tasks"].as_array().unwrap();
        assert_eq!(tasks.len(), 2);
        assert_eq!(
            (tasks[0]["task"].as_u64(), tasks[1]["task"].as_u64()),
            (Some(1), Some(3))
        );
        for t in tasks {
            assert!(t["start_gap"].as_f64().unwrap() >= 0.0, "{t}");
            assert!(
                t["path_length"].as_f64().unwrap() >= 0.999 * t["start_to_goal"].as_f64().unwrap()
                    || t["path_nodes"] == 0,
                "{t}"
            );
        }
        // an environment of another observation width is refused
        let (code, _, err) = reach("scene-play-v0");
        assert_eq!(code, 2, "{err}");
        assert!(err.contains("width 2") && err.contains("40"), "{err}");
        let r = evaluate(
            &w.tdr,
            "pointmaze-medium-navigate-v0",
            &py,
            &gas_etl::eval::env::bridge_script(),
            120,
            1,
        )
        .unwrap();
        assert!(
            r.iter()
                .all(|e| e.steps <= 15 && (e.success || e.steps == 15)),
            "{r:?}"
        );
        // same seeds → same episodes, with one environment process or two
        let again = evaluate(
            &w.tdr,
            "pointmaze-medium-navigate-v0",
            &py,
            &gas_etl::eval::env::bridge_script(),
            120,
            2,
        )
        .unwrap();
        assert_eq!(
            r.iter()
                .map(|e| (e.steps, e.success, e.ret.to_bits()))
                .collect::<Vec<_>>(),
            again
                .iter()
                .map(|e| (e.steps, e.success, e.ret.to_bits()))
                .collect::<Vec<_>>()
        );
        // an environment whose observations differ from the policy's: refused before the first episode
        let e = evaluate(
            &w.tdr,
            "scene-play-v0",
            &py,
            &gas_etl::eval::env::bridge_script(),
            120,
            1,
        )
        .err()
        .unwrap()
        .to_string();
        assert!(
            e.contains("observations of width 2") && e.contains("40"),
            "{e}"
        );
    }
    // a policy trained with another ψ: refused
    let other = w.root.join("tdr2");
    let (code, _, err) = train_tdr(
        &w.transitions,
        &other,
        &[
            "--steps", "5", "--batch", "32", "--hidden", "32,32", "--seed", "9",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let e = evaluate(
        &other,
        "x",
        Path::new("python3"),
        &gas_etl::eval::env::bridge_script(),
        5,
        1,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("another ψ"), "{e}");
    // a bridge that dies mid-episode: an error naming task and episode, and no results table
    let fake = w.root.join("die.py");
    std::fs::write(&fake, "import sys, json\nprint(json.dumps({'protocol': 'gas-bridge/1', 'env': 'x', 'obs_dim': 2, 'action_dim': 2, 'num_tasks': 5, 'max_episode_steps': 50, 'ogbench': 'fake'}), flush=True)\nsys.stdin.readline()\nprint(json.dumps({'ok': True, 'obs': [0.0, 0.0], 'goal': [1.0, 1.0]}), flush=True)\nsys.stdin.readline()\nsys.exit(1)\n").unwrap();
    let e = evaluate(&w.tdr, "x", Path::new("python3"), &fake, 10, 2)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("task 1, episode 0") && e.contains("died"), "{e}");
}

/// The policy's training loop gives the same weights on one thread and on three (`--train-threads`), at a size
/// where its products and fused kernels split their work.
#[test]
fn the_thread_count_does_not_change_the_policy() {
    let w = world();
    let pb = indicatif::ProgressBar::hidden();
    let cfg = PolicyParams {
        hidden: vec![256, 256],
        batch: 256,
        ..small(3)
    };
    let weights = |threads: usize| {
        let out = w.root.join(format!("threads{threads}"));
        let checked = cfg.check().unwrap().with_threads(Some(threads));
        policy::train(&w.transitions, &w.tdr, &out, &checked, false, &pb).unwrap();
        [
            std::fs::read(out.join("model.bpk")).unwrap(),
            std::fs::read(out.join("checkpoints/step-0000000003/target.bpk")).unwrap(),
        ]
    };
    assert!(
        weights(1) == weights(3),
        "weights differ between 1 and 3 threads"
    );
}

fn fast(p: PolicyParams) -> PolicyParams {
    PolicyParams {
        trainer: gas_etl::training::Trainer::Fast,
        ..p
    }
}

/// The agent's weights as the run in `dir` exported them.
fn weights_of(dir: &Path) -> Vec<f32> {
    gas_etl::nn::fast::flat_params(&policy::Policy::load(dir).unwrap().agent)
}

fn assert_close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * scale,
            "{what}: weight {i} is {x} against {y}"
        );
    }
}

/// The fast trainer resumes its own checkpoints bit for bit, ends near the autodiff trainer's weights, and
/// checkpoints pass between the two trainers (weights, target critics and Adam's state).
#[test]
fn the_fast_trainer_resumes_exactly_and_shares_checkpoints() {
    let w = world();
    let pb = ProgressBar::hidden();
    let cfg = PolicyParams {
        checkpoint_every: 10,
        ..small(20)
    };
    let (fa, fb, whole) = (w.root.join("fa"), w.root.join("fb"), w.root.join("whole"));
    train(&w.transitions, &w.tdr, &fa, &fast(cfg.clone()), false, &pb).unwrap();
    let half = PolicyParams {
        steps: 10,
        ..cfg.clone()
    };
    train(&w.transitions, &w.tdr, &fb, &fast(half.clone()), false, &pb).unwrap();
    let r = train(&w.transitions, &w.tdr, &fb, &fast(cfg.clone()), true, &pb).unwrap();
    assert_eq!(r.resumed_from, Some(10));
    assert!(
        std::fs::read(fa.join("model.bpk")).unwrap()
            == std::fs::read(fb.join("model.bpk")).unwrap(),
        "the fast trainer's resumed weights differ from its uninterrupted run's"
    );
    train(&w.transitions, &w.tdr, &whole, &cfg, false, &pb).unwrap();
    assert_close(
        "fast against autodiff",
        &weights_of(&fa),
        &weights_of(&whole),
        2e-3,
    );
    for (first, then, name) in [
        (half.clone(), fast(cfg.clone()), "autodiff-then-fast"),
        (fast(half.clone()), cfg.clone(), "fast-then-autodiff"),
    ] {
        let out = w.root.join(name);
        train(&w.transitions, &w.tdr, &out, &first, false, &pb).unwrap();
        let r = train(&w.transitions, &w.tdr, &out, &then, true, &pb).unwrap();
        assert_eq!(r.resumed_from, Some(10), "{name}");
        assert_close(name, &weights_of(&out), &weights_of(&whole), 2e-3);
    }
}
