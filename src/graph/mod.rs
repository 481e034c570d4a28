//! The graph over ψ (paper §4.1–4.2), in the order the pipeline builds it: the Temporal Efficiency filter
//! ([`te`]), TD-aware clustering into nodes ([`cluster`]), and the edges, goal insertion and shortest paths
//! ([`edges`]); with the embeddings table they read ([`embeddings`]), the radius search they share ([`index`])
//! and a synthetic stand-in embedding for tests and benches ([`synth`]).

pub mod cluster;
pub mod edges;
pub mod embeddings;
pub mod index;
pub mod synth;
pub mod te;
