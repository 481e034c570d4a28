//! The Rust side of `schemas/*.json`: the one place that builds each table's Arrow schema.
//! A test (`tests/schemas.rs`) checks that these match the JSON files column by column.

use std::sync::Arc;

use arrow_schema::{DataType, Field, Schema, SchemaRef};

pub const TRANSITIONS: &str = "transitions.v1";
pub const EMBEDDINGS: &str = "embeddings.v1";
pub const TE: &str = "te.v1";
pub const NODES: &str = "nodes.v2";
pub const MEMBERS: &str = "members.v1";
pub const EDGES: &str = "edges.v1";
pub const PATHS: &str = "paths.v1";
pub const EVAL: &str = "eval.v2";
pub const TRAJECTORIES: &str = "trajectories.v5";
pub const TDR_METRICS: &str = "tdr_metrics.v2";
pub const POLICY_METRICS: &str = "policy_metrics.v1";
pub const SWEEP_RESULTS: &str = "sweep_results.v1";

/// FixedSizeList<child, n> with a non-nullable `item` child.
pub fn fixed_list(child: DataType, n: usize) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", child, false)), n as i32)
}

/// Element type of a vector column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Elem {
    F32,
    U8,
    I64,
}

impl Elem {
    pub fn data_type(self) -> DataType {
        match self {
            Elem::F32 => DataType::Float32,
            Elem::U8 => DataType::UInt8,
            Elem::I64 => DataType::Int64,
        }
    }
    pub fn size(self) -> usize {
        match self {
            Elem::F32 => 4,
            Elem::U8 => 1,
            Elem::I64 => 8,
        }
    }
}

/// An optional per-state column copied from the dataset (`qpos`, `qvel`, `button_states`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExtraColumn {
    pub name: String,
    pub elem: Elem,
    pub width: usize,
}

/// transitions.v1: one row per transition, in dataset order.
pub fn transitions(
    obs: Elem,
    obs_dim: usize,
    action_dim: usize,
    extras: &[ExtraColumn],
    compact: bool,
) -> SchemaRef {
    let mut fields = vec![
        Field::new("episode", DataType::UInt32, false),
        Field::new("t", DataType::UInt32, false),
        Field::new("observation", fixed_list(obs.data_type(), obs_dim), false),
        Field::new(
            "next_observation",
            fixed_list(obs.data_type(), obs_dim),
            false,
        ),
        Field::new("action", fixed_list(DataType::Float32, action_dim), false),
        Field::new("terminal", DataType::Boolean, false),
    ];
    if compact {
        fields.push(Field::new("valid", DataType::Boolean, false));
    }
    for e in extras {
        fields.push(Field::new(
            &e.name,
            fixed_list(e.elem.data_type(), e.width),
            false,
        ));
    }
    Arc::new(Schema::new(fields))
}

/// embeddings.v1: ψ of every state, in dataset order.
pub fn embeddings(dim: usize) -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("episode", DataType::UInt32, false),
        Field::new("t", DataType::UInt32, false),
        Field::new("psi", fixed_list(DataType::Float32, dim), false),
    ]))
}

/// te.v1: Temporal Efficiency score and keep mask per state.
pub fn te() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("episode", DataType::UInt32, false),
        Field::new("t", DataType::UInt32, false),
        Field::new("te", DataType::Float64, true),
        Field::new("kept", DataType::Boolean, false),
    ]))
}

/// sweep_results.v1: one row per run of a sweep and evaluation task, then one column per axis of the sweep
/// (`axes`: its setting and type, in the sweep's order).
pub fn sweep_results(axes: &[(String, DataType)]) -> SchemaRef {
    let mut fields = vec![
        Field::new("run", DataType::Utf8, false),
        Field::new("dataset", DataType::Utf8, false),
        Field::new("file", DataType::Utf8, false),
        Field::new("seed", DataType::UInt64, false),
        Field::new("settings", DataType::Utf8, false),
        Field::new("task", DataType::UInt32, false),
        Field::new("success", DataType::Float64, true),
        Field::new("episodes", DataType::UInt32, false),
        Field::new("tdr", DataType::Utf8, false),
        Field::new("graph", DataType::Utf8, false),
        Field::new("policy", DataType::Utf8, false),
        Field::new("eval", DataType::Utf8, false),
        Field::new("tdr_s", DataType::Float64, false),
        Field::new("policy_s", DataType::Float64, false),
        Field::new("eval_s", DataType::Float64, false),
        Field::new("total_s", DataType::Float64, false),
    ];
    fields.extend(axes.iter().map(|(k, t)| Field::new(k, t.clone(), false)));
    Arc::new(Schema::new(fields))
}

/// nodes.v2: graph nodes (cluster means), with where they lie when the transitions were given: the mean
/// observation of the members (`obs_width`, none for pixel observations) and their mean xy (`xy`).
pub fn nodes(dim: usize, obs_width: Option<usize>, xy: bool) -> SchemaRef {
    let mut fields = vec![
        Field::new("node_id", DataType::UInt32, false),
        Field::new("psi", fixed_list(DataType::Float32, dim), false),
        Field::new("n_members", DataType::UInt32, false),
        Field::new("seed_episode", DataType::UInt32, false),
        Field::new("seed_t", DataType::UInt32, false),
        Field::new("n_episodes", DataType::UInt32, false),
    ];
    if let Some(w) = obs_width {
        fields.push(Field::new(
            "obs_mean",
            fixed_list(DataType::Float32, w),
            false,
        ));
    }
    if xy {
        fields.push(Field::new("x", DataType::Float32, false));
        fields.push(Field::new("y", DataType::Float32, false));
    }
    Arc::new(Schema::new(fields))
}

/// members.v1: which node each clustered state belongs to.
pub fn members() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("episode", DataType::UInt32, false),
        Field::new("t", DataType::UInt32, false),
        Field::new("node_id", DataType::UInt32, false),
    ]))
}

/// edges.v1: undirected edges, src < dst.
pub fn edges() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("src", DataType::UInt32, false),
        Field::new("dst", DataType::UInt32, false),
        Field::new("weight", DataType::Float32, false),
        Field::new("bridge", DataType::Boolean, false),
        Field::new("stitch", DataType::Boolean, false),
    ]))
}

/// paths.v1: shortest path from every node to an inserted goal.
pub fn paths() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("node_id", DataType::UInt32, false),
        Field::new("dist_to_goal", DataType::Float64, true),
        Field::new("next_hop", DataType::UInt32, true),
    ]))
}

/// eval.v2: one row per evaluation episode (v2 added `missed`).
pub fn eval() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("task", DataType::UInt32, false),
        Field::new("episode", DataType::UInt32, false),
        Field::new("seed", DataType::UInt64, false),
        Field::new("success", DataType::Boolean, false),
        Field::new("steps", DataType::UInt64, false),
        Field::new("return", DataType::Float64, false),
        Field::new("missed", DataType::Utf8, true),
    ]))
}

/// trajectories.v5: one row per decision of every evaluation episode, plus its final position, with how the
/// planner decided (v2 added `lost` and `remaining`, v3 `blocked`, v4 `goal_distance`, v5 `upright`).
pub fn trajectories() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("task", DataType::UInt32, false),
        Field::new("episode", DataType::UInt32, false),
        Field::new("step", DataType::UInt32, false),
        Field::new("x", DataType::Float32, false),
        Field::new("y", DataType::Float32, false),
        Field::new("aim", DataType::Utf8, false),
        Field::new("subgoal_node", DataType::UInt32, true),
        Field::new("subgoal_x", DataType::Float32, true),
        Field::new("subgoal_y", DataType::Float32, true),
        Field::new("goal_x", DataType::Float32, false),
        Field::new("goal_y", DataType::Float32, false),
        Field::new("lost", DataType::Boolean, false),
        Field::new("remaining", DataType::Float32, true),
        Field::new("blocked", DataType::Boolean, false),
        Field::new("goal_distance", DataType::Float32, false),
        Field::new("upright", DataType::Float32, true),
    ]))
}

/// tdr_metrics.v2: the TDR's training curve, one row per logging window. No wall-clock column (v1 had
/// `steps_per_s`), so the same inputs and seed give a byte-identical table; the speed stays in `state.json`.
pub fn tdr_metrics() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("step", DataType::UInt64, false),
        Field::new("loss", DataType::Float64, false),
        Field::new("mean_distance", DataType::Float64, false),
        Field::new("val_loss", DataType::Float64, true),
    ]))
}

/// policy_metrics.v1: the low-level policy's training curve, one row per logging window.
pub fn policy_metrics() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("step", DataType::UInt64, false),
        Field::new("loss", DataType::Float64, false),
        Field::new("value_loss", DataType::Float64, false),
        Field::new("critic_loss", DataType::Float64, false),
        Field::new("actor_loss", DataType::Float64, false),
    ]))
}

/// Short textual form of a data type as used in `schemas/*.json` (`FixedSizeList<Float32, D>`).
pub fn type_name(dt: &DataType) -> String {
    match dt {
        DataType::FixedSizeList(f, n) => {
            format!("FixedSizeList<{}, {}>", type_name(f.data_type()), n)
        }
        other => format!("{other}"),
    }
}
