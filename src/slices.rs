//! Raw `f32` slices over the memory of contiguous CPU tensors, for the few hot loops
//! (Adam's step, the GRU's gates) that run faster as one Rust pass than as many small
//! libtorch ops.
use tch::Tensor;

/// The elements of a contiguous f32 CPU tensor.
///
/// # Safety
/// `t` must be a contiguous f32 CPU tensor that nothing writes while the slice lives.
pub(crate) unsafe fn slice(t: &Tensor) -> &[f32] {
    std::slice::from_raw_parts(t.data_ptr() as *const f32, t.numel())
}

/// The elements of a contiguous f32 CPU tensor, for writing.
///
/// # Safety
/// `t` must be a contiguous f32 CPU tensor that nothing else reads or writes while the
/// slice lives.
#[allow(clippy::mut_from_ref)]
pub(crate) unsafe fn slice_mut(t: &Tensor) -> &mut [f32] {
    std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, t.numel())
}
