//! The precision of the update's matrix products, and of the first call of each of MKL's
//! vector-math kernels ([`resolve_unary_kernels`]). With `bf16`, libtorch's float32 products on
//! the CPU go through oneDNN with their inputs rounded to bf16, accumulated and stored in f32
//! (AMX or AVX512-BF16 do that several times faster than f32 FMA). Tensors, parameters,
//! optimizer state and every other op stay f32.
//!
//! libtorch's switch is process-wide, not per thread: while a [`Bf16Products`] lives, every
//! thread's products are bf16. The trainer holds one only around its update, when nothing
//! else in the process multiplies.

use serde::{Deserialize, Serialize};

extern "C" {
    fn gruppo_set_onednn_matmul_bf16(on: bool);
    fn gruppo_onednn_matmul_bf16() -> bool;
}

/// Precision of the PPO update's matrix products on the CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpdatePrecision {
    /// Plain f32 products (MKL).
    #[default]
    F32,
    /// Inputs rounded to bf16, f32 accumulation and output (oneDNN).
    Bf16,
}

impl UpdatePrecision {
    /// The name used in configs and reports.
    pub fn name(self) -> &'static str {
        match self {
            UpdatePrecision::F32 => "f32",
            UpdatePrecision::Bf16 => "bf16",
        }
    }
}

/// While it lives, libtorch's float32 matrix products on the CPU take bf16 inputs.
pub struct Bf16Products(());

impl Bf16Products {
    /// Turns bf16 products on for the whole process, until the guard drops. Call it only
    /// when no other thread is multiplying, or that thread's products change too. Guards do
    /// not nest: the first to drop turns the switch off.
    pub fn on() -> Self {
        // SAFETY: the shim sets one entry of libtorch's global context; it takes no pointer.
        unsafe { gruppo_set_onednn_matmul_bf16(true) };
        Bf16Products(())
    }
}

impl Drop for Bf16Products {
    fn drop(&mut self) {
        // SAFETY: as in `on`.
        unsafe { gruppo_set_onednn_matmul_bf16(false) };
    }
}

/// Whether libtorch's float32 products are bf16 at this moment.
pub fn bf16_products_on() -> bool {
    // SAFETY: the shim reads one entry of libtorch's global context.
    unsafe { gruppo_onednn_matmul_bf16() }
}

/// Whether this CPU multiplies bf16 in hardware (AVX512-BF16, which every AMX CPU also has).
/// Without it oneDNN emulates bf16 products or libtorch keeps f32 ones, and `bf16` is no
/// faster than `f32`.
pub fn cpu_has_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Makes libtorch's MKL-backed float unary kernels (`exp`, `log`, `tanh`, `sqrt`, ...) pick
/// their CPU kernel once, on one thread, before anything computes with them. oneMKL picks each
/// function's kernel on its first call, and first calls made at once from two threads can run
/// a low-accuracy kernel for one of them (pytorch/pytorch#188792). Callers block until it is
/// done; later calls return at once.
pub fn resolve_unary_kernels() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _no_grad = tch::no_grad_guard();
        for kind in [tch::Kind::Float, tch::Kind::Double] {
            // A superset of the ops ATen's `cpu/vml.h` sends to MKL's vector math.
            let x = tch::Tensor::from_slice(&[0.5f64]).to_kind(kind);
            let _ = [
                x.abs(),
                x.acos(),
                x.asin(),
                x.atan(),
                x.cos(),
                x.cosh(),
                x.erf(),
                x.erfc(),
                x.erfinv(),
                x.exp(),
                x.expm1(),
                x.lgamma(),
                x.log(),
                x.log10(),
                x.log1p(),
                x.log2(),
                x.sin(),
                x.sinh(),
                x.sqrt(),
                x.tan(),
                x.tanh(),
                x.trunc(),
            ];
        }
    });
}
