//! The neural-network layer under both trainers (ψ in [`crate::tdr`], the policy in [`crate::policy`]): the dense
//! layer with its precision ([`linear`]), the fused GELU → LayerNorm ([`fused`]), the MLP ([`mlp`]) and the tensor
//! helpers they share ([`tensor`]). It builds on [`crate::kernels`] and on burn; nothing here knows a stage.

pub mod fast;
pub mod fused;
pub mod linear;
pub mod mlp;
pub mod tensor;
