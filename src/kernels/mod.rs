//! Hand-written numeric kernels with runtime CPU-feature detection and safe APIs; each has a plain reference
//! that its tests compare against. The crate's other unsafe call, the allocator setting of training loops
//! ([`alloc`]), lives here too.

pub mod alloc;
pub mod bf16;
pub mod f32;
mod mat;

pub use mat::MatRef;
