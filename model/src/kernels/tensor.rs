//! Reading candle tensors' values without copying them, for the kernels that work on slices, and
//! candle's matmul on those kernels.

use candle_core::{DType, Layout, Storage, Tensor};

use super::gemm::{sgemm, MatMut, MatRef};
use crate::{Error, Result};

/// A tensor's values in row-major order, read in place from its CPU storage when it is a
/// contiguous tensor of that type (the usual case), else from a converted copy.
pub enum Values<'a, T> {
    /// Read in place: candle's storage read guard (a lock_api type), held while the slice is in use.
    Borrowed(
        Box<dyn std::ops::Deref<Target = candle_core::Storage> + 'a>,
        usize,
        usize,
    ),
    /// A converted copy.
    Owned(Vec<T>),
}

impl<T: candle_core::WithDType> Values<'_, T> {
    /// The values of `t`.
    pub fn of(t: &Tensor) -> Result<Values<'_, T>> {
        if t.dtype() == T::DTYPE && t.device().is_cpu() {
            let (storage, layout) = t.storage_and_layout();
            if let Some((a, b)) = layout.contiguous_offsets() {
                return Ok(Values::Borrowed(Box::new(storage), a, b));
            }
        }
        Ok(Values::Owned(
            t.flatten_all()?.to_dtype(T::DTYPE)?.to_vec1::<T>()?,
        ))
    }

    /// The values as a slice.
    pub fn as_slice(&self) -> Result<&[T]> {
        match self {
            Values::Borrowed(g, a, b) => match &***g {
                candle_core::Storage::Cpu(c) => Ok(&T::cpu_storage_as_slice(c)?[*a..*b]),
                _ => Err(Error::InvalidInput("tensor is not on the CPU".into())),
            },
            Values::Owned(v) => Ok(v),
        }
    }
}

/// `a · b` for 2-D tensors, on [`sgemm`](super::sgemm) for untracked f32 tensors on the CPU (the
/// models' inference), else candle's `matmul`. candle's matmul looks its thread count up on
/// every call (see [`super::pin_thread_count`]); this runs the same `gemm` crate multiply on the
/// same strides, so the values are the same.
pub(crate) fn matmul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let ours = |t: &Tensor| {
        !t.track_op() && t.dtype() == DType::F32 && t.device().is_cpu() && t.rank() == 2
    };
    if !(ours(a) && ours(b)) || a.dim(1)? != b.dim(0)? {
        return Ok(a.matmul(b)?);
    }
    let ((m, k), n) = (a.dims2()?, b.dim(1)?);
    let (sa, la) = a.storage_and_layout();
    let (sb, lb) = b.storage_and_layout();
    let (Storage::Cpu(ca), Storage::Cpu(cb)) = (&*sa, &*sb) else {
        return Err(Error::InvalidInput("tensor is not on the CPU".into()));
    };
    let view = |data, l: &Layout, rows, cols| {
        MatRef::strided(
            data,
            l.start_offset(),
            rows,
            cols,
            l.stride()[0],
            l.stride()[1],
        )
    };
    let mut c = vec![0f32; m * n];
    sgemm(
        view(ca.as_slice::<f32>()?, la, m, k),
        view(cb.as_slice::<f32>()?, lb, k, n),
        MatMut::new(&mut c, m, n),
        false,
    );
    Ok(Tensor::from_vec(c, (m, n), a.device())?)
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use super::matmul;
    use crate::kernels::test_values::lcg;

    /// The models' layouts (contiguous, a transposed weight, one row, large enough for the
    /// threaded path): exactly candle's values.
    #[test]
    fn matmul_gives_candles_values() {
        for (i, (m, k, n)) in [(7, 5, 3), (1, 64, 64), (120, 192, 64), (400, 320, 160)]
            .into_iter()
            .enumerate()
        {
            let a = Tensor::from_vec(lcg(m * k, i as u32), (m, k), &Device::Cpu).unwrap();
            let w = Tensor::from_vec(lcg(n * k, 7 + i as u32), (n, k), &Device::Cpu).unwrap();
            for b in [w.t().unwrap(), w.t().unwrap().contiguous().unwrap()] {
                let want = a.matmul(&b).unwrap().to_vec2::<f32>().unwrap();
                let got = matmul(&a, &b).unwrap().to_vec2::<f32>().unwrap();
                assert_eq!(got, want, "{m}x{k}x{n}");
            }
        }
    }
}
