//! numpy arguments checked before any arithmetic: float64, the shape the call needs,
//! finite. A list or tuple of numbers is taken as well; any other dtype is refused rather
//! than cast (an int or float32 array is a caller's mistake worth naming).

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::input_error;

/// A float64 vector of exactly `N` finite entries.
pub(crate) fn vector<const N: usize>(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<[f64; N]> {
    let v = vec_any(obj, field)?;
    if v.len() != N {
        return Err(input_error(
            field,
            format!("must have shape ({N},), got ({},)", v.len()),
        ));
    }
    finite(&v, field)?;
    let mut out = [0.0; N];
    out.copy_from_slice(&v);
    Ok(out)
}

/// A float64 vector of any length (entries not yet checked for finiteness).
pub(crate) fn vec_any(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<Vec<f64>> {
    if let Ok(a) = obj.cast::<PyArray1<f64>>() {
        let ro = a.readonly();
        return Ok(ro.as_array().to_vec());
    }
    if let Ok(u) = obj.cast::<PyUntypedArray>() {
        let dtype = u.dtype();
        if u.ndim() != 1 {
            return Err(input_error(
                field,
                format!("must be one-dimensional, got shape {:?}", u.shape()),
            ));
        }
        return Err(input_error(
            field,
            format!("must have dtype float64, got {dtype}"),
        ));
    }
    obj.extract::<Vec<f64>>()
        .map_err(|_| input_error(field, "must be a float64 array or a sequence of numbers"))
}

/// A float64 matrix of shape (R, C), finite, as rows.
pub(crate) fn matrix<const R: usize, const C: usize>(
    obj: &Bound<'_, PyAny>,
    field: &str,
) -> PyResult<[[f64; C]; R]> {
    let rows: Vec<Vec<f64>> = if let Ok(a) = obj.cast::<PyArray2<f64>>() {
        let ro = a.readonly();
        ro.as_array()
            .rows()
            .into_iter()
            .map(|r| r.to_vec())
            .collect()
    } else if let Ok(u) = obj.cast::<PyUntypedArray>() {
        return Err(input_error(
            field,
            format!(
                "must be a float64 array of shape ({R}, {C}), got dtype {} shape {:?}",
                u.dtype(),
                u.shape()
            ),
        ));
    } else {
        obj.extract::<Vec<Vec<f64>>>()
            .map_err(|_| input_error(field, format!("must be a ({R}, {C}) float64 array")))?
    };
    if rows.len() != R || rows.iter().any(|r| r.len() != C) {
        return Err(input_error(field, format!("must have shape ({R}, {C})")));
    }
    let mut out = [[0.0; C]; R];
    for (o, r) in out.iter_mut().zip(&rows) {
        finite(r, field)?;
        o.copy_from_slice(r);
    }
    Ok(out)
}

/// A finite float.
pub(crate) fn scalar(v: f64, field: &str) -> PyResult<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(input_error(field, "must be a finite number"))
    }
}

/// Every entry finite.
pub(crate) fn finite(v: &[f64], field: &str) -> PyResult<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(input_error(
            field,
            format!("must be finite (entry {i} is {})", v[i]),
        )),
        None => Ok(()),
    }
}
