//! gas-etl: Graph-Assisted Stitching (GAS, ICML 2025) for offline goal-conditioned hierarchical RL, as
//! columnar pipelines around graph artifacts.
//!
//! One module per paper stage over a shared artifact layer; stages talk to each other only through
//! tables on disk (see `schemas/`, `docs/tables.md` and `docs/method.md`).

pub mod agent;
pub mod artifact;
pub mod cluster;
pub mod embeddings;
pub mod env;
pub mod eval;
pub mod graph;
pub mod index;
pub mod ingest;
pub mod kernels;
pub mod npz;
pub mod pipeline;
pub mod plan;
pub mod query;
pub mod report;
pub mod schema;
pub mod settings;
pub mod synth;
pub mod table;
pub mod tdr;
pub mod te;
pub mod training;
pub mod transitions;
pub mod validate;
