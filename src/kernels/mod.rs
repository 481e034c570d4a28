//! Hand-written numeric kernels with runtime CPU-feature detection and safe APIs, and the f32 products through
//! the `gemm` crate (whose raw-pointer API is wrapped here); each has a plain reference that its tests compare
//! against. The crate's other unsafe call, the allocator setting of training loops
//! ([`alloc`]), lives here too.

pub mod alloc;
pub mod bf16;
pub mod f32;
mod mat;

pub use mat::MatRef;
