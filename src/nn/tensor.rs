//! Small helpers over burn's tensors shared by the layers of [`super`]: which backend a tensor lives on, and
//! contiguous f32 flex tensors in and out of plain vectors.

use burn::backend::DispatchTensorKind;
use burn::tensor::{Bytes, DType, Shape};
use burn_flex::{FlexTensor, Layout};

/// Whether a tensor lives on the flex backend, directly or under autodiff.
pub fn is_flex(kind: &DispatchTensorKind) -> bool {
    match kind {
        DispatchTensorKind::Flex(_) => true,
        DispatchTensorKind::Autodiff(inner) => is_flex(inner),
        #[allow(unreachable_patterns)]
        _ => false,
    }
}

/// `t` as a contiguous f32 tensor (panics on another dtype: the crate's networks are f32).
pub fn contiguous_f32(t: FlexTensor, what: &str) -> FlexTensor {
    assert_eq!(
        t.dtype(),
        DType::F32,
        "flex kernel: {what} must be f32, got {:?}",
        t.dtype()
    );
    if t.is_contiguous() {
        t
    } else {
        t.to_contiguous()
    }
}

/// A contiguous f32 flex tensor of `values`.
pub fn new_tensor(values: Vec<f32>, shape: Shape) -> FlexTensor {
    FlexTensor::new(
        Bytes::from_elems(values),
        Layout::contiguous(shape),
        DType::F32,
    )
}
