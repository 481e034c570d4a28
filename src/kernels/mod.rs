//! Hand-written numeric kernels with runtime CPU-feature detection and safe APIs, and the f32 products through
//! the `gemm` crate (whose raw-pointer API is wrapped here); each has a plain reference that its tests compare
//! against. The crate's other unsafe calls live here too: the allocator setting of training loops ([`alloc`])
//! and the process-exists check of stale temporary files ([`os`]).
//!
//! A kernel test runs every instruction set the CPU has and prints `SKIP <isa>` for each it lacks. Set
//! `GAS_REQUIRE_ISA` to a comma-separated list (`avx2`, `avx512f`, `avx512-bf16`, `amx-bf16`) to make a missing
//! one a failure instead, so that a run on a CPU that has them must exercise them (`.ci/run` sets it from the
//! CPU's flags).

pub mod alloc;
pub mod bf16;
pub mod f32;
mod mat;
pub mod os;
pub mod rows;

pub use mat::MatRef;

/// Whether `GAS_REQUIRE_ISA` names the instruction set `isa` (a test that finds the CPU without it then fails).
pub fn isa_required(isa: &str) -> bool {
    let required = std::env::var("GAS_REQUIRE_ISA").unwrap_or_default();
    required.split(',').any(|r| r.trim() == isa)
}

/// What a kernel test does for an instruction set `isa` this CPU lacks (`lacks` says what is missing): a loud
/// SKIP line, or a failure when `GAS_REQUIRE_ISA` names it.
#[cfg(test)]
pub(crate) fn skip_or_require(isa: &str, lacks: &str) {
    use std::io::Write;
    if isa_required(isa) {
        panic!("GAS_REQUIRE_ISA names {isa}, but this CPU lacks {lacks}");
    }
    // straight to stderr: the harness captures `eprintln!` of a passing test, so the skip would not show
    let _ = writeln!(std::io::stderr(), "SKIP {isa}: this CPU lacks {lacks}");
}
