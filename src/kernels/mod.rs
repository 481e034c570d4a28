//! Hand-written numeric kernels with runtime CPU-feature detection and safe APIs; each has a plain reference
//! that its tests compare against.

pub mod bf16;
