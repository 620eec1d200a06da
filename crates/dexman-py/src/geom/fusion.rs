//! `dexman_geom::fusion`: TSDF fusion of masked depth maps with free-space counts.

use crate::conv::{self, F2};
use crate::error::IntoPy;
use dexman_geom::fusion::{self, Grid};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray3, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::prelude::*;

type Volumes<'py> = (
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray3<u32>>,
);

/// `(tsdf, weight, free)`, each of the grid's `dims`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn fuse_tsdf<'py>(
    py: Python<'py>,
    depth: PyReadonlyArray3<'py, f64>,
    labels: PyReadonlyArray3<'py, u8>,
    t_cam_vol: PyReadonlyArray3<'py, f64>,
    k: F2<'py>,
    origin: [f64; 3],
    voxel: f64,
    dims: [usize; 3],
    trunc: f64,
) -> PyResult<Volumes<'py>> {
    let (h, w) = (depth.shape()[1], depth.shape()[2]);
    let d = conv::slice(&depth, "depth")?;
    let l = conv::slice(&labels, "labels")?;
    let t = conv::transforms(&t_cam_vol, "T_cam_vol")?;
    let kk = conv::matrix3(&k, "K")?;
    let grid = Grid {
        origin,
        voxel,
        dims,
    };
    let f = py
        .detach(|| fusion::fuse(&grid, d, l, t, &kk, h, w, trunc))
        .py_err()?;
    let shape = (dims[0], dims[1], dims[2]);
    Ok((
        Array3::from_shape_vec(shape, f.tsdf)
            .unwrap()
            .into_pyarray(py),
        Array3::from_shape_vec(shape, f.weight)
            .unwrap()
            .into_pyarray(py),
        Array3::from_shape_vec(shape, f.free)
            .unwrap()
            .into_pyarray(py),
    ))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(fuse_tsdf, m)?)
}
