//! Element-wise activations, vectorisable, with run-time CPU feature dispatch.

/// Runs `$body` (an `#[inline(always)]` fn over `&mut [f32]`) compiled for the best
/// instruction set this CPU has. The baseline build is SSE2 only.
macro_rules! dispatch {
    ($name:ident, $body:ident) => {
        pub(crate) fn $name(x: &mut [f32]) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512(x: &mut [f32]) {
                    $body(x)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2(x: &mut [f32]) {
                    $body(x)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the feature was detected on this CPU.
                    return unsafe { avx512(x) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the features were detected on this CPU.
                    return unsafe { avx2(x) };
                }
            }
            $body(x)
        }
    };
}

/// erf(x) for f32 by a rational approximation (odd degree-13 numerator over even
/// degree-8 denominator on x clamped to [-4, 4], the form Eigen and XLA use); max abs
/// error 3.3e-7 measured against f64 erf (the test bounds it), branch-free so it vectorises.
#[inline(always)]
pub fn erf_f32(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = x2 * -2.726_142_3e-10 + 2.770_681_4e-8;
    p = x2 * p + -2.101_024e-6;
    p = x2 * p + -5.692_506_4e-5;
    p = x2 * p + -7.349_906_3e-4;
    p = x2 * p + -2.954_6e-3;
    p = x2 * p + -1.609_603_3e-2;
    p *= x;
    let mut q = x2 * -1.456_607_2e-5 + -2.133_740_6e-4;
    q = x2 * q + -1.682_827e-3;
    q = x2 * q + -7.373_329e-3;
    q = x2 * q + -1.426_473_9e-2;
    p / q
}

/// Exact (erf) GELU, `0.5·x·(1 + erf(x/√2))`: Hugging Face's `"gelu"`.
#[inline(always)]
pub fn gelu_erf_scalar(x: f32) -> f32 {
    0.5 * x * (1.0 + erf_f32(x * std::f32::consts::FRAC_1_SQRT_2))
}

#[inline(always)]
fn gelu_erf_body(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = gelu_erf_scalar(*v);
    }
}

#[inline(always)]
fn relu_body(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = v.max(0.0);
    }
}

#[inline(always)]
fn silu_body(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = *v / (1.0 + (-*v).exp());
    }
}

#[inline(always)]
fn gelu_tanh_body(x: &mut [f32]) {
    for v in x.iter_mut() {
        let u = 0.797_884_6 * (*v + 0.044_715 * *v * *v * *v);
        *v = 0.5 * *v * (1.0 + u.tanh());
    }
}

dispatch!(gelu_erf, gelu_erf_body);
dispatch!(relu, relu_body);
dispatch!(silu, silu_body);
dispatch!(gelu_tanh, gelu_tanh_body);

/// The activations Hugging Face configs name that facecast supports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Activation {
    /// `"gelu"`: exact erf GELU.
    GeluErf,
    /// `"gelu_new"`, `"gelu_pytorch_tanh"`: the tanh approximation.
    GeluTanh,
    Relu,
    /// `"silu"` / `"swish"`.
    Silu,
}

impl Activation {
    /// Parses a Hugging Face `ACT2FN` name; `None` for names facecast does not implement.
    pub fn from_hf(name: &str) -> Option<Self> {
        match name {
            "gelu" => Some(Self::GeluErf),
            "gelu_new" | "gelu_pytorch_tanh" => Some(Self::GeluTanh),
            "relu" => Some(Self::Relu),
            "silu" | "swish" => Some(Self::Silu),
            _ => None,
        }
    }

    pub fn apply(self, x: &mut [f32]) {
        match self {
            Self::GeluErf => gelu_erf(x),
            Self::GeluTanh => gelu_tanh(x),
            Self::Relu => relu(x),
            Self::Silu => silu(x),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_f64_reference() {
        let mut worst = 0f64;
        let mut x = -6.0f32;
        while x <= 6.0 {
            let want = candle_core::cpu::erf::erf_f64(x as f64);
            worst = worst.max((erf_f32(x) as f64 - want).abs());
            x += 1.0 / 1024.0;
        }
        assert!(worst < 5e-7, "erf max abs error {worst}");
    }

    #[test]
    fn gelu_dispatch_matches_scalar_reference() {
        let mut v: Vec<f32> = (0..5000).map(|i| (i as f32 - 2500.0) / 300.0).collect();
        let orig = v.clone();
        gelu_erf(&mut v);
        for (y, x) in v.iter().zip(&orig) {
            let want =
                0.5 * *x as f64 * (1.0 + candle_core::cpu::erf::erf_f64(*x as f64 / 2f64.sqrt()));
            assert!(
                (*y as f64 - want).abs() < 1e-6 * (1.0 + x.abs() as f64),
                "{x}: {y} vs {want}"
            );
        }
    }
}
