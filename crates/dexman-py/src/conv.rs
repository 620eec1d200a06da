//! numpy ↔ Rust views. Arrays arrive C-contiguous with shapes and dtypes already checked by the
//! Python façade, and are borrowed without copying; results are moved into new numpy arrays.
//! The checks left here keep a view from reinterpreting memory: a buffer is only viewed as
//! rows of `N` values when its trailing axes hold exactly `N`.

use crate::error::invalid;
use dexman_geom::P3;
use numpy::ndarray::{Array1, Array2, Array3, Dimension};
use numpy::{
    Element, IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray, PyReadonlyArray1,
    PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

pub type F1<'py> = PyReadonlyArray1<'py, f64>;
pub type F2<'py> = PyReadonlyArray2<'py, f64>;
pub type F3<'py> = PyReadonlyArray3<'py, f64>;
pub type F4<'py> = PyReadonlyArray<'py, f64, numpy::Ix4>;
pub type FD<'py> = PyReadonlyArray<'py, f64, numpy::IxDyn>;
pub type I2<'py> = PyReadonlyArray2<'py, i64>;
pub type B1<'py> = PyReadonlyArray1<'py, bool>;
pub type B2<'py> = PyReadonlyArray2<'py, bool>;
pub type B3<'py> = PyReadonlyArray3<'py, bool>;
pub type BD<'py> = PyReadonlyArray<'py, bool, numpy::IxDyn>;
pub type A1<'py, T> = Bound<'py, PyArray1<T>>;
pub type A2<'py, T> = Bound<'py, PyArray2<T>>;
pub type A3<'py, T> = Bound<'py, PyArray3<T>>;

pub fn slice<'a, T: Element, D: Dimension>(
    a: &'a PyReadonlyArray<'_, T, D>,
    arg: &str,
) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| invalid(arg, "must be a C-contiguous array"))
}

pub fn optional_slice<'a, T: Element, D: Dimension>(
    a: &'a Option<PyReadonlyArray<'_, T, D>>,
    arg: &str,
) -> PyResult<Option<&'a [T]>> {
    a.as_ref().map(|a| slice(a, arg)).transpose()
}

/// The array as rows of its trailing axes, which must be `trailing` (their product is `N`).
fn trailing<'a, T: Element, D: Dimension, const N: usize>(
    a: &'a PyReadonlyArray<'_, T, D>,
    arg: &str,
    trailing: &[usize],
    expected: &str,
) -> PyResult<&'a [[T; N]]> {
    let shape = a.shape();
    if shape.len() < trailing.len() || !shape.ends_with(trailing) {
        return Err(invalid(
            arg,
            format!("expected shape {expected}, got {shape:?}"),
        ));
    }
    Ok(slice(a, arg)?.as_chunks::<N>().0)
}

/// `(..., N)` → `&[[T; N]]`.
pub fn rows<'a, T: Element, const N: usize>(
    a: &'a PyReadonlyArray<'_, T, impl Dimension>,
    arg: &str,
) -> PyResult<&'a [[T; N]]> {
    trailing(a, arg, &[N], &format!("(..., {N})"))
}

/// `(N, 3)` float64 → `&[P3]`.
pub fn points<'a>(a: &'a F2<'_>, arg: &str) -> PyResult<&'a [P3]> {
    trailing(a, arg, &[3], "(N, 3)")
}

/// `(F, 3)` int64 → `&[[i64; 3]]`.
pub fn faces<'a>(a: &'a I2<'_>, arg: &str) -> PyResult<&'a [[i64; 3]]> {
    trailing(a, arg, &[3], "(F, 3)")
}

/// `(..., 4, 4)` float64 → row-major `&[[f64; 16]]`.
pub fn transforms<'a>(
    a: &'a PyReadonlyArray<'_, f64, impl Dimension>,
    arg: &str,
) -> PyResult<&'a [[f64; 16]]> {
    trailing(a, arg, &[4, 4], "(..., 4, 4)")
}

/// `(4, 4)` float64 → row-major `[f64; 16]`.
pub fn matrix4(a: &F2<'_>, arg: &str) -> PyResult<[f64; 16]> {
    Ok(trailing::<_, _, 16>(a, arg, &[4, 4], "(4, 4)")?[0])
}

/// `(3, 3)` float64 → row-major `[f64; 9]`.
pub fn matrix3(a: &F2<'_>, arg: &str) -> PyResult<[f64; 9]> {
    Ok(trailing::<_, _, 9>(a, arg, &[3, 3], "(3, 3)")?[0])
}

/// Indices as numpy's int64.
pub fn to_i64<T: Into<u64>>(v: Vec<T>) -> Vec<i64> {
    v.into_iter().map(|x| x.into() as i64).collect()
}

pub fn points_out<'py>(py: Python<'py>, p: Vec<P3>) -> Bound<'py, PyArray2<f64>> {
    let n = p.len();
    Array2::from_shape_vec((n, 3), p.into_flattened())
        .unwrap()
        .into_pyarray(py)
}

pub fn matrices_out<'py>(py: Python<'py>, m: Vec<[f64; 16]>) -> Bound<'py, PyArray3<f64>> {
    let n = m.len();
    Array3::from_shape_vec((n, 4, 4), m.into_flattened())
        .unwrap()
        .into_pyarray(py)
}

pub fn matrix_out<'py>(py: Python<'py>, m: [f64; 16]) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_vec((4, 4), m.to_vec())
        .unwrap()
        .into_pyarray(py)
}

pub fn vec_out<'py, T: Element>(py: Python<'py>, v: Vec<T>) -> Bound<'py, PyArray1<T>> {
    Array1::from_vec(v).into_pyarray(py)
}

pub fn image_out<'py, T: Element>(
    py: Python<'py>,
    v: Vec<T>,
    frames: Option<usize>,
    h: usize,
    w: usize,
) -> Bound<'py, PyAny> {
    match frames {
        None => Array2::from_shape_vec((h, w), v)
            .unwrap()
            .into_pyarray(py)
            .into_any(),
        Some(l) => Array3::from_shape_vec((l, h, w), v)
            .unwrap()
            .into_pyarray(py)
            .into_any(),
    }
}
