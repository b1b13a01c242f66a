//! Python buffers (numpy arrays) as Rust slices: checked once per call (element type,
//! C-contiguity, writability, length), then read or written in place, also while the GIL is
//! released.

use pyo3::buffer::{Element, PyBuffer};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// A checked buffer and its length in elements.
pub struct Buf<T: Element> {
    buf: PyBuffer<T>,
    len: usize,
}

/// Raw parts of a buffer, to be used inside `Python::detach` (a raw pointer is not `Send`; the
/// buffer object it came from is held by the caller for the whole call, so the memory stays
/// valid and is not resized: an exported numpy buffer cannot be resized).
pub struct Raw<T> {
    ptr: *mut T,
    len: usize,
}

// SAFETY: the pointer is only dereferenced by the thread that made the call, inside the call,
// while the `Buf` it came from (and thus the exporter's buffer) is alive.
unsafe impl<T> Send for Raw<T> {}

impl<T> Raw<T> {
    /// The elements, read-only, for as long as the caller says.
    ///
    /// # Safety
    /// The `Buf` this came from must outlive the slice and nothing else may write it meanwhile.
    pub unsafe fn slice<'a>(&self) -> &'a [T] {
        // SAFETY: the caller's contract; len was checked against the buffer's item count.
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }

    /// The elements, writable, for as long as the caller says.
    ///
    /// # Safety
    /// The `Buf` this came from must outlive the slice, be writable, and not be aliased by
    /// another slice.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn slice_mut<'a>(&self) -> &'a mut [T] {
        // SAFETY: the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr, self.len) }
    }
}

fn kind<T: Element>() -> &'static str {
    let name = std::any::type_name::<T>();
    match name {
        "f32" => "float32",
        "u8" => "uint8 (a bool array's .view(np.uint8))",
        _ => name,
    }
}

impl<T: Element> Buf<T> {
    /// `obj` as a C-contiguous buffer of `T` with `len` elements (any shape), writable if
    /// `write`. `name` is the argument's name for the error.
    pub fn get(obj: &Bound<'_, PyAny>, name: &str, len: usize, write: bool) -> PyResult<Self> {
        let buf = PyBuffer::<T>::get(obj).map_err(|e| {
            PyValueError::new_err(format!(
                "{name}: expected a numpy array of {}: {e}",
                kind::<T>()
            ))
        })?;
        if !buf.is_c_contiguous() {
            return Err(PyValueError::new_err(format!(
                "{name}: expected a C-contiguous array (np.ascontiguousarray)"
            )));
        }
        if write && buf.readonly() {
            return Err(PyValueError::new_err(format!(
                "{name}: the array is read-only; expected a writable one"
            )));
        }
        if buf.item_count() != len {
            return Err(PyValueError::new_err(format!(
                "{name}: {} elements (shape {:?}), expected {len}",
                buf.item_count(),
                buf.shape()
            )));
        }
        Ok(Buf { buf, len })
    }

    /// Like [`Buf::get`] for any length; returns the buffer and its shape.
    pub fn get_any(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Self, Vec<usize>)> {
        let probe = PyBuffer::<T>::get(obj).map_err(|e| {
            PyValueError::new_err(format!(
                "{name}: expected a numpy array of {}: {e}",
                kind::<T>()
            ))
        })?;
        let (n, shape) = (probe.item_count(), probe.shape().to_vec());
        drop(probe);
        Ok((Self::get(obj, name, n, false)?, shape))
    }

    /// The byte range the buffer occupies, for [`disjoint`].
    pub fn span(&self) -> (usize, usize) {
        let start = self.buf.buf_ptr() as usize;
        (start, start + self.len * std::mem::size_of::<T>())
    }

    /// The raw parts, for use while the GIL is released.
    pub fn raw(&self) -> Raw<T> {
        Raw {
            ptr: self.buf.buf_ptr() as *mut T,
            len: self.len,
        }
    }

    /// A copy of the elements.
    pub fn to_vec(&self) -> Vec<T>
    where
        T: Copy,
    {
        // SAFETY: the buffer is alive (self) and the GIL is held, so no Python code writes it.
        unsafe { self.raw().slice().to_vec() }
    }
}

/// Refuses output arrays that share memory (two `&mut` slices over one byte would be undefined
/// behaviour in Rust): `spans` are (name, byte range) of every array one call writes.
pub fn disjoint(spans: &[(&str, (usize, usize))]) -> PyResult<()> {
    for (i, (a, (a0, a1))) in spans.iter().enumerate() {
        for (b, (b0, b1)) in &spans[i + 1..] {
            if a0 < b1 && b0 < a1 {
                return Err(PyValueError::new_err(format!(
                    "{a} and {b} share memory; expected separate arrays"
                )));
            }
        }
    }
    Ok(())
}
