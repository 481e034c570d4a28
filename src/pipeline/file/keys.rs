//! The reference of every pipeline key (what `gas-etl defaults` prints): each key's meaning, in file order.

use serde_json::{Value, json};

use super::Pipeline;

/// The reference of every key: (section, key, what it means). `""` is the top level. `gas-etl defaults` prints
/// the keys in this order with these comments; a test checks that it covers every field of every section.
pub(super) const KEY_DOCS: &[(&str, &str, &str)] = &[
    (
        "",
        "dataset",
        "OGBench name: the evaluation environment and the per-dataset defaults",
    ),
    (
        "",
        "file",
        "stem of the data files: data_dir/FILE.npz and (optional) data_dir/FILE-val.npz; default: dataset",
    ),
    (
        "",
        "data_dir",
        "where the data files are read from, relative to the working directory (--data-dir overrides)",
    ),
    (
        "",
        "way_steps",
        "H_TD, the one subgoal horizon of TE, cluster, graph, policy and planner (a section's own way_steps overrides it)",
    ),
    ("ingest", "", "the dataset file into transitions.parquet"),
    (
        "ingest",
        "layout",
        "regular: drop each episode's last row (as ogbench.load_dataset); compact: keep it, add `valid`",
    ),
    (
        "ingest",
        "allow_nonfinite",
        "keep NaN / inf values instead of refusing the file",
    ),
    (
        "tdr",
        "",
        "the temporal distance representation ψ (paper §3.3)",
    ),
    (
        "tdr",
        "gamma",
        "discount γ (also the goal offset Geom(1 − γ))",
    ),
    ("tdr", "expectile", "expectile τ of the value loss"),
    (
        "tdr",
        "hidden",
        "hidden widths (Linear → GELU → LayerNorm each)",
    ),
    ("tdr", "out_dim", "ψ width"),
    ("tdr", "ensemble", "ensemble members (member 0 is exported)"),
    ("tdr", "batch", "batch size"),
    ("tdr", "steps", "training steps"),
    ("tdr", "lr", "Adam learning rate"),
    (
        "tdr",
        "adam",
        "Adam's beta_1, beta_2 and epsilon (the authors' optax defaults)",
    ),
    ("tdr", "polyak", "target-network Polyak rate, every step"),
    (
        "tdr",
        "p_traj_goal",
        "goal = a future state of the same trajectory with this probability …",
    ),
    (
        "tdr",
        "p_random_goal",
        "… else a uniformly random dataset state",
    ),
    ("tdr", "seed", "initialisation and batch RNG"),
    (
        "tdr",
        "checkpoint_every",
        "steps between checkpoints (an interrupted run resumes from the last one)",
    ),
    (
        "tdr",
        "val_every",
        "steps between validation losses on FILE-val (0: never)",
    ),
    ("tdr", "log_every", "steps between metric rows"),
    ("tdr", "ln_eps", "LayerNorm epsilon"),
    (
        "tdr",
        "precision",
        "matrix products: f32, bf16 (AMX or AVX-512 BF16, f32 accumulation, f32 weights) or auto",
    ),
    ("embed", "", "ψ₀ of every state (no settings)"),
    ("te", "", "Temporal Efficiency filter (paper §4.2)"),
    ("te", "way_steps", "H_TD"),
    ("te", "thresh", "θ_TE: states with TE < θ are dropped"),
    (
        "cluster",
        "",
        "TD-aware clustering into graph nodes (paper §4.1)",
    ),
    (
        "cluster",
        "way_steps",
        "H_TD: a state joins a node within H/2",
    ),
    (
        "cluster",
        "selector",
        "leader (GAS); fps or kmeans++ are the ablations (then set `nodes`)",
    ),
    (
        "cluster",
        "all_states",
        "true: cluster every state (the \"no TE filter\" ablation)",
    ),
    ("cluster", "seed", "k-means++ seed"),
    (
        "cluster",
        "kmeans_iters",
        "Lloyd iterations after k-means++ seeding",
    ),
    (
        "cluster",
        "nodes",
        "node count for fps / kmeans++ (default: none, leader decides)",
    ),
    (
        "cluster",
        "xy",
        "transitions column whose first two values place each node on the maze (observation, qpos; none outside mazes)",
    ),
    (
        "graph",
        "",
        "edges and connectivity repair (docs/method.md, Graph edges)",
    ),
    (
        "graph",
        "way_steps",
        "H_TD: nodes within ψ-distance H are linked",
    ),
    (
        "policy",
        "",
        "value, 2 critics and the DDPG+BC actor on the frozen ψ (paper §4.3)",
    ),
    ("policy", "gamma", "discount γ"),
    ("policy", "alpha", "BC weight α"),
    ("policy", "way_steps", "H_TD (the F_sub threshold)"),
    (
        "policy",
        "subgoal",
        "ref = min(i + Geom(1 − γ), F_sub(i)); paper, step:C and random are the ablations",
    ),
    (
        "policy",
        "hidden",
        "hidden widths of value, critics and (unless actor_hidden is set) actor",
    ),
    (
        "policy",
        "actor_hidden",
        "hidden widths of the actor alone (unset: hidden)",
    ),
    ("policy", "value_expectile", "expectile of the value loss"),
    ("policy", "batch", "batch size"),
    ("policy", "steps", "training steps"),
    ("policy", "lr", "Adam learning rate"),
    (
        "policy",
        "adam",
        "Adam's beta_1, beta_2 and epsilon (ε 1e-5 as every policy so far; optax uses 1e-8)",
    ),
    ("policy", "polyak", "target-critic Polyak rate"),
    ("policy", "seed", "initialisation and batch RNG"),
    ("policy", "checkpoint_every", "steps between checkpoints"),
    ("policy", "log_every", "steps between metric rows"),
    (
        "policy",
        "precision",
        "matrix products of training: f32, bf16 or auto (acting is always f32)",
    ),
    ("eval", "", "the real OGBench environment (paper §5)"),
    ("eval", "tasks", "OGBench task ids"),
    (
        "eval",
        "episodes",
        "per task; episode e has seed seed_offset + e",
    ),
    ("eval", "seed_offset", "seed of episode 0"),
    (
        "eval",
        "final_goal_nodes",
        "switch to the true goal when the path has at most this many nodes",
    ),
    (
        "eval",
        "stall_decisions",
        "take a node out of the graph for the episode once it has been the subgoal for more than this many decisions in a row (0: off, the paper's planner)",
    ),
    (
        "eval",
        "goal_attempt_decisions",
        "when the stalled node is the path's last, aim at the true goal for this many decisions before it is taken out (0: off; needs stall_decisions)",
    ),
    (
        "eval",
        "max_steps",
        "step limit per episode (0: the environment's own)",
    ),
    (
        "eval",
        "save_trajectories",
        "also write trajectories.parquet (per-step xy and subgoals, for plots)",
    ),
    (
        "eval",
        "workers",
        "environment processes in parallel (0: one per core); does not change results",
    ),
    (
        "eval",
        "timeout_s",
        "seconds to wait for any reply of the environment bridge",
    ),
    (
        "eval",
        "way_steps",
        "H_TD of the planner (default: [graph] way_steps)",
    ),
];

/// One `key = value  # doc` line; a missing (none) value is written commented out.
fn reference_line(out: &mut String, key: &str, value: Option<&Value>, doc: &str) {
    let shown = match value {
        Some(v) if !v.is_null() => {
            let t: toml::Value = serde_json::from_value(v.clone()).expect("settings map to TOML");
            format!("{key} = {t}")
        }
        _ => format!("# {key} = (none)"),
    };
    out.push_str(&format!("{shown:<28} # {doc}\n"));
}

impl Pipeline {
    /// The sections' settings as JSON objects, in file order (the keys a pipeline file may set).
    pub fn sections(&self) -> &[(&'static str, Value)] {
        &self.sections
    }

    /// The full, commented reference of every key with this pipeline's values: what `gas-etl defaults DATASET`
    /// prints (a valid pipeline file).
    pub fn reference(&self) -> String {
        let mut out = format!(
            "# Every key of a gas-etl pipeline file for {}{}, with its value. A pipeline file needs only\n\
             # `dataset` and the keys that differ; [profile.NAME] tables override keys under --profile NAME.\n\n",
            self.dataset,
            self.profile
                .as_deref()
                .map(|p| format!(" under --profile {p}"))
                .unwrap_or_default()
        );
        let top = json!({
            "dataset": self.dataset,
            "file": self.file,
            "data_dir": self.data_dir,
            "way_steps": self.graph.way_steps as u64,
        });
        for (_, key, doc) in KEY_DOCS.iter().filter(|(s, _, _)| s.is_empty()) {
            reference_line(&mut out, key, top.get(*key), doc);
        }
        for (section, values) in self.sections() {
            let section = *section;
            let head = KEY_DOCS
                .iter()
                .find(|(s, k, _)| *s == section && k.is_empty())
                .map_or("", |d| d.2);
            out.push_str(&format!("\n{:<28} # {head}\n", format!("[{section}]")));
            for (_, key, doc) in KEY_DOCS
                .iter()
                .filter(|(s, k, _)| *s == section && !k.is_empty())
            {
                reference_line(&mut out, key, values.get(*key), doc);
            }
        }
        out
    }
}
