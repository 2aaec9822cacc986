//! Reading candle tensors' values without copying them, for the kernels that work on slices.

use candle_core::Tensor;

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
