//! gas-etl: Graph-Assisted Stitching (GAS, ICML 2025) for offline goal-conditioned hierarchical RL, as
//! columnar pipelines around graph artifacts.
//!
//! The folders follow the method's DAG (docs/method.md); stages talk to each other only through tables and
//! checkpoints on disk (see `schemas/` and `docs/tables.md`):
//!
//! ```text
//! ingest ──► tdr (train-tdr, embed) ──► graph (te-filter ──► cluster ──► edges) ──► policy ──► eval
//! ```
//!
//! - [`artifact`]: the layer every stage writes through (provenance, atomic writes, manifests, schemas);
//! - [`ingest`]: OGBench / D4RL `.npz` files into the transitions table;
//! - [`tdr`]: the temporal distance representation ψ (paper §3.2);
//! - [`graph`]: Temporal Efficiency, clustering and the graph's edges (paper §4.1–4.2);
//! - [`policy`]: the low-level agent (paper §4.3); [`training`]: what both trainers share;
//! - [`eval`]: the planner and the real environment (paper §5);
//! - [`pipeline`]: whole runs with a content-hash cache; [`report`]: the report page and SQL;
//! - [`sweep`]: seeds × settings on this machine or Slurm; [`results`]: `docs/results.md` from measurements;
//! - [`settings`]: the per-dataset defaults; [`ogbench`]: OGBench's observation layouts;
//! - [`nn`]: the network layer under both trainers; [`kernels`]: the hand-written numeric kernels;
//! - [`interrupt`]: graceful stops on SIGINT and SIGTERM.

// Every `unsafe` block says why it is sound (outside tests they all live in `kernels/`).
#![deny(clippy::undocumented_unsafe_blocks)]

pub mod artifact;
pub mod eval;
pub mod graph;
pub mod ingest;
pub mod interrupt;
pub mod kernels;
pub mod nn;
pub mod ogbench;
pub mod params;
pub mod pipeline;
pub mod policy;
pub mod report;
pub mod results;
pub mod settings;
pub mod sweep;
pub mod tdr;
pub mod training;
