//! numpy ↔ Rust views. Arrays arrive C-contiguous (the Python façade makes them so) and are
//! borrowed without copying; results are moved into new numpy arrays.

use crate::error::invalid;
use dexman_geom::P3;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    Element, IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

pub fn slice<'a, T: Element, D: numpy::ndarray::Dimension>(
    a: &'a PyReadonlyArray<'_, T, D>,
    arg: &str,
) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| invalid(arg, "must be a C-contiguous array"))
}

/// `(N, 3)` float64 → `&[P3]`.
pub fn points<'a>(a: &'a PyReadonlyArray<'_, f64, numpy::Ix2>, arg: &str) -> PyResult<&'a [P3]> {
    let shape = a.shape();
    if shape[1] != 3 {
        return Err(invalid(
            arg,
            format!("expected shape (N, 3), got {shape:?}"),
        ));
    }
    Ok(slice(a, arg)?.as_chunks::<3>().0)
}

/// `(4, 4)` float64 → row-major `[f64; 16]`.
pub fn matrix4(a: &PyReadonlyArray<'_, f64, numpy::Ix2>, arg: &str) -> PyResult<[f64; 16]> {
    if a.shape() != [4, 4] {
        return Err(invalid(
            arg,
            format!("expected shape (4, 4), got {:?}", a.shape()),
        ));
    }
    Ok(slice(a, arg)?.try_into().unwrap())
}

/// `(3, 3)` float64 → row-major `[f64; 9]`.
pub fn matrix3(a: &PyReadonlyArray<'_, f64, numpy::Ix2>, arg: &str) -> PyResult<[f64; 9]> {
    if a.shape() != [3, 3] {
        return Err(invalid(
            arg,
            format!("expected shape (3, 3), got {:?}", a.shape()),
        ));
    }
    Ok(slice(a, arg)?.try_into().unwrap())
}

/// `(L, 4, 4)` float64 → `&[[f64; 16]]`.
pub fn matrices4<'a>(
    a: &'a PyReadonlyArray<'_, f64, numpy::Ix3>,
    arg: &str,
) -> PyResult<&'a [[f64; 16]]> {
    let shape = a.shape();
    if shape[1] != 4 || shape[2] != 4 {
        return Err(invalid(
            arg,
            format!("expected shape (L, 4, 4), got {shape:?}"),
        ));
    }
    Ok(slice(a, arg)?.as_chunks::<16>().0)
}

/// `(F, 3)` int64 → `&[[i64; 3]]`.
pub fn faces<'a>(
    a: &'a PyReadonlyArray<'_, i64, numpy::Ix2>,
    arg: &str,
) -> PyResult<&'a [[i64; 3]]> {
    let shape = a.shape();
    if shape[1] != 3 {
        return Err(invalid(
            arg,
            format!("expected shape (F, 3), got {shape:?}"),
        ));
    }
    Ok(slice(a, arg)?.as_chunks::<3>().0)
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
