//! `dexman._core`: the compiled module behind `dexman.geom`.
//!
//! Every function here only converts: numpy views in, one call into `dexman-geom` with the GIL
//! released, numpy arrays out, errors through `error.rs`. Argument checking that needs Python
//! (dtype coercion, defaults, docs) is in the Python façade.

// Python functions return tuples of arrays; spelling them out is clearer than aliasing each.
#![allow(clippy::type_complexity)]

mod conv;
mod error;
mod robot;
mod sim;

use conv::*;
use dexman_geom as g;
use error::{invalid, IntoPy};
use g::{types, Rigid};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyReadonlyArray, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

type F2<'py> = PyReadonlyArray2<'py, f64>;
type A1<'py, T> = Bound<'py, PyArray1<T>>;
type A2<'py, T> = Bound<'py, PyArray2<T>>;
type A3<'py, T> = Bound<'py, PyArray3<T>>;
type F3<'py> = PyReadonlyArray3<'py, f64>;

#[pyfunction]
fn nearest_vertices<'py>(
    py: Python<'py>,
    points: F2<'py>,
    vertices: F2<'py>,
) -> PyResult<(A1<'py, i64>, A1<'py, f64>)> {
    let (p, v) = (
        conv::points(&points, "points")?,
        conv::points(&vertices, "vertices")?,
    );
    let (i, d) = py.detach(|| g::nearest::nearest_vertices(p, v)).py_err()?;
    Ok((
        vec_out(py, i.into_iter().map(|x| x as i64).collect()),
        vec_out(py, d),
    ))
}

#[pyfunction]
fn closest_points_on_mesh<'py>(
    py: Python<'py>,
    points: F2<'py>,
    vertices: F2<'py>,
    faces: PyReadonlyArray2<'py, i64>,
) -> PyResult<(A2<'py, f64>, A1<'py, f64>, A1<'py, i64>, A2<'py, f64>)> {
    let (p, v, f) = (
        conv::points(&points, "points")?,
        conv::points(&vertices, "vertices")?,
        conv::faces(&faces, "faces")?,
    );
    let r = py
        .detach(|| g::mesh::Mesh::new(v, f).and_then(|m| m.closest_points(p)))
        .py_err()?;
    Ok((
        points_out(py, r.points),
        vec_out(py, r.distance),
        vec_out(py, r.triangle.into_iter().map(|x| x as i64).collect()),
        points_out(py, r.normal),
    ))
}

#[pyfunction]
fn contact_pairs<'py>(
    py: Python<'py>,
    keypoints: F3<'py>,
    objects: Vec<F2<'py>>,
    poses: PyReadonlyArray<'py, f64, numpy::Ix4>,
    thresholds: PyReadonlyArray1<'py, f64>,
) -> PyResult<(
    A1<'py, i64>,
    A1<'py, i64>,
    A1<'py, i64>,
    A1<'py, i64>,
    A1<'py, f64>,
)> {
    let ks = keypoints.shape().to_vec();
    if ks[2] != 3 {
        return Err(invalid(
            "keypoints",
            format!("expected shape (T, J, 3), got {ks:?}"),
        ));
    }
    let ps = poses.shape().to_vec();
    if ps[0] != ks[0] || ps[1] != objects.len() || ps[2] != 4 || ps[3] != 4 {
        return Err(invalid(
            "poses",
            format!(
                "expected shape ({}, {}, 4, 4) for {} frames and {} objects, got {ps:?}",
                ks[0],
                objects.len(),
                ks[0],
                objects.len()
            ),
        ));
    }
    let kp = slice(&keypoints, "keypoints")?.as_chunks::<3>().0;
    let obj: Vec<&[types::P3]> = objects
        .iter()
        .enumerate()
        .map(|(i, o)| conv::points(o, &format!("objects[{i}]")))
        .collect::<PyResult<_>>()?;
    let pz = slice(&poses, "poses")?.as_chunks::<16>().0;
    let th = slice(&thresholds, "thresholds")?;
    let cp = py
        .detach(|| g::contact::contact_pairs(kp, ks[1], &obj, pz, th))
        .py_err()?;
    let as_i64 = |v: Vec<u32>| v.into_iter().map(|x| x as i64).collect::<Vec<_>>();
    Ok((
        vec_out(py, as_i64(cp.frame)),
        vec_out(py, as_i64(cp.keypoint)),
        vec_out(py, as_i64(cp.object)),
        vec_out(py, cp.vertex.into_iter().map(|x| x as i64).collect()),
        vec_out(py, cp.distance),
    ))
}

#[pyfunction]
#[pyo3(signature = (p, q, weights=None))]
fn kabsch<'py>(
    py: Python<'py>,
    p: F2<'py>,
    q: F2<'py>,
    weights: Option<PyReadonlyArray1<'py, f64>>,
) -> PyResult<A2<'py, f64>> {
    let (a, b) = (conv::points(&p, "P")?, conv::points(&q, "Q")?);
    let w = weights.as_ref().map(|w| slice(w, "weights")).transpose()?;
    let t = py.detach(|| g::register::kabsch(a, b, w)).py_err()?;
    Ok(matrix_out(py, t.to_row_major()))
}

#[pyfunction]
#[pyo3(signature = (p, q, weights=None))]
fn umeyama<'py>(
    py: Python<'py>,
    p: F2<'py>,
    q: F2<'py>,
    weights: Option<PyReadonlyArray1<'py, f64>>,
) -> PyResult<(A2<'py, f64>, f64)> {
    let (a, b) = (conv::points(&p, "P")?, conv::points(&q, "Q")?);
    let w = weights.as_ref().map(|w| slice(w, "weights")).transpose()?;
    let s = py.detach(|| g::register::umeyama(a, b, w)).py_err()?;
    Ok((matrix_out(py, s.to_row_major()), s.scale))
}

#[pyfunction]
fn kabsch_ransac<'py>(
    py: Python<'py>,
    p: F2<'py>,
    q: F2<'py>,
    threshold: f64,
    max_iterations: usize,
    confidence: f64,
    seed: u64,
) -> PyResult<(A2<'py, f64>, A1<'py, bool>)> {
    let (a, b) = (conv::points(&p, "P")?, conv::points(&q, "Q")?);
    let opts = g::register::RansacOptions {
        threshold,
        max_iterations,
        confidence,
        seed,
    };
    let (t, mask) = py
        .detach(|| g::register::kabsch_ransac(a, b, &opts))
        .py_err()?;
    Ok((matrix_out(py, t.to_row_major()), vec_out(py, mask)))
}

fn batch_inputs<'a>(
    p: &'a F3<'_>,
    q: &'a F3<'_>,
) -> PyResult<(&'a [types::P3], &'a [types::P3], usize)> {
    let (sp, sq) = (p.shape(), q.shape());
    if sp[2] != 3 || sp != sq {
        return Err(invalid(
            "Q",
            format!("P and Q must both have shape (B, N, 3); got {sp:?} and {sq:?}"),
        ));
    }
    Ok((
        slice(p, "P")?.as_chunks::<3>().0,
        slice(q, "Q")?.as_chunks::<3>().0,
        sp[1],
    ))
}

/// `(T (B,4,4), scale (B,), errors: list[str | None])`; failed frames hold NaN.
#[pyfunction]
#[pyo3(signature = (p, q, weights=None, with_scale=false))]
fn register_batch<'py>(
    py: Python<'py>,
    p: F3<'py>,
    q: F3<'py>,
    weights: Option<PyReadonlyArray2<'py, f64>>,
    with_scale: bool,
) -> PyResult<(A3<'py, f64>, A1<'py, f64>, Vec<Option<String>>)> {
    let (a, b, n) = batch_inputs(&p, &q)?;
    if let Some(w) = &weights {
        if w.shape() != [p.shape()[0], n] {
            return Err(invalid(
                "weights",
                format!(
                    "expected shape ({}, {n}), got {:?}",
                    p.shape()[0],
                    w.shape()
                ),
            ));
        }
    }
    let w = weights.as_ref().map(|w| slice(w, "weights")).transpose()?;
    let results: Vec<Result<g::register::Similarity, String>> = py
        .detach(|| -> dexman_geom::Result<Vec<_>> {
            Ok(if with_scale {
                g::register::umeyama_batch(a, b, n, w)?
                    .into_iter()
                    .map(|r| r.map_err(|e| e.to_string()))
                    .collect()
            } else {
                g::register::kabsch_batch(a, b, n, w)?
                    .into_iter()
                    .map(|r| {
                        r.map(|rigid| g::register::Similarity { scale: 1.0, rigid })
                            .map_err(|e| e.to_string())
                    })
                    .collect()
            })
        })
        .py_err()?;
    let mut mats = Vec::with_capacity(results.len());
    let mut scales = Vec::with_capacity(results.len());
    let mut errors = Vec::with_capacity(results.len());
    for r in results {
        match r {
            Ok(s) => {
                mats.push(s.to_row_major());
                scales.push(s.scale);
                errors.push(None);
            }
            Err(e) => {
                mats.push([f64::NAN; 16]);
                scales.push(f64::NAN);
                errors.push(Some(e));
            }
        }
    }
    Ok((matrices_out(py, mats), vec_out(py, scales), errors))
}

#[pyfunction]
fn fit_plane<'py>(py: Python<'py>, points: F2<'py>) -> PyResult<(A1<'py, f64>, f64)> {
    let p = conv::points(&points, "points")?;
    let pl = py.detach(|| g::plane::fit_plane(p)).py_err()?;
    Ok((vec_out(py, pl.normal.to_vec()), pl.offset))
}

#[pyfunction]
fn fit_plane_ransac<'py>(
    py: Python<'py>,
    points: F2<'py>,
    threshold: f64,
    max_iterations: usize,
    confidence: f64,
    seed: u64,
) -> PyResult<(A1<'py, f64>, f64, A1<'py, bool>)> {
    let p = conv::points(&points, "points")?;
    let opts = g::plane::PlaneRansacOptions {
        threshold,
        max_iterations,
        confidence,
        seed,
    };
    let (pl, mask) = py
        .detach(|| g::plane::fit_plane_ransac(p, &opts))
        .py_err()?;
    Ok((
        vec_out(py, pl.normal.to_vec()),
        pl.offset,
        vec_out(py, mask),
    ))
}

#[allow(clippy::too_many_arguments)]
#[pyfunction]
#[pyo3(signature = (source, target, init, max_correspondence_distance, max_iterations, tolerance, target_normals=None, normal_neighbours=16))]
fn icp<'py>(
    py: Python<'py>,
    source: F2<'py>,
    target: F2<'py>,
    init: F2<'py>,
    max_correspondence_distance: f64,
    max_iterations: usize,
    tolerance: f64,
    target_normals: Option<F2<'py>>,
    normal_neighbours: usize,
) -> PyResult<(A2<'py, f64>, f64, f64, usize, bool)> {
    let (s, t) = (
        conv::points(&source, "source")?,
        conv::points(&target, "target")?,
    );
    let init = Rigid::from_row_major("init", &matrix4(&init, "init")?).py_err()?;
    let n = target_normals
        .as_ref()
        .map(|n| conv::points(n, "target_normals"))
        .transpose()?;
    let opts = g::icp::IcpOptions {
        max_correspondence_distance,
        max_iterations,
        tolerance,
        normal_neighbours,
    };
    let r = py.detach(|| g::icp::icp(s, t, &init, n, &opts)).py_err()?;
    Ok((
        matrix_out(py, r.transform.to_row_major()),
        r.fitness,
        r.rmse,
        r.iterations,
        r.converged,
    ))
}

#[pyfunction]
fn estimate_normals<'py>(py: Python<'py>, points: F2<'py>, k: usize) -> PyResult<A2<'py, f64>> {
    let p = conv::points(&points, "points")?;
    if k < 3 {
        return Err(invalid("k", format!("must be at least 3, got {k}")));
    }
    let n = py
        .detach(|| {
            g::nearest::PointIndex::new("points", p).map(|idx| g::icp::estimate_normals(p, &idx, k))
        })
        .py_err()?;
    Ok(points_out(py, n))
}

#[pyfunction]
fn rasterize<'py>(
    py: Python<'py>,
    vertices: F2<'py>,
    faces: PyReadonlyArray2<'py, i64>,
    t: PyReadonlyArray<'py, f64, numpy::IxDyn>,
    k: F2<'py>,
    height: usize,
    width: usize,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let (v, f, kk) = (
        conv::points(&vertices, "vertices")?,
        conv::faces(&faces, "faces")?,
        matrix3(&k, "K")?,
    );
    let shape = t.shape().to_vec();
    let tm = slice(&t, "T")?;
    let (r, frames) = match shape.as_slice() {
        [4, 4] => {
            let m: [f64; 16] = tm.try_into().unwrap();
            (
                py.detach(|| g::raster::rasterize(v, f, &m, &kk, height, width))
                    .py_err()?,
                None,
            )
        }
        [l, 4, 4] => {
            let ms = tm.as_chunks::<16>().0;
            (
                py.detach(|| g::raster::rasterize_batch(v, f, ms, &kk, height, width))
                    .py_err()?,
                Some(*l),
            )
        }
        _ => {
            return Err(invalid(
                "T",
                format!("expected shape (4, 4) or (L, 4, 4), got {shape:?}"),
            ))
        }
    };
    Ok((
        image_out(py, r.depth, frames, height, width),
        image_out(py, r.mask, frames, height, width),
    ))
}

#[pyfunction]
fn silhouette<'py>(
    py: Python<'py>,
    vertices: F2<'py>,
    t: F2<'py>,
    k: F2<'py>,
    height: usize,
    width: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let v = conv::points(&vertices, "vertices")?;
    types::check_points("vertices", v).py_err()?;
    types::check_image_size(height, width).py_err()?;
    let tt = Rigid::from_row_major("T", &matrix4(&t, "T")?).py_err()?;
    let kk = types::check_intrinsics("K", &matrix3(&k, "K")?).py_err()?;
    let m = py.detach(|| g::raster::project_silhouette(v, &tt, &kk, height, width));
    Ok(image_out(py, m, None, height, width))
}

fn trajectories(pred: &F3<'_>, gt: &F3<'_>) -> PyResult<(Vec<Rigid>, Vec<Rigid>)> {
    let p = Rigid::batch_from_row_major("T_pred", matrices4(pred, "T_pred")?).py_err()?;
    let g = Rigid::batch_from_row_major("T_gt", matrices4(gt, "T_gt")?).py_err()?;
    Ok((p, g))
}

#[pyfunction]
fn align_first_frame<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
) -> PyResult<A3<'py, f64>> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let a = py
        .detach(|| g::metrics::align_first_frame(&p, &g))
        .py_err()?;
    Ok(matrices_out(
        py,
        a.iter().map(|r| r.to_row_major()).collect(),
    ))
}

/// A per-frame metric over model points: `(T_pred, T_gt, model, align) -> (L,)`.
type ModelMetric = fn(&[Rigid], &[Rigid], &[types::P3], bool) -> g::Result<Vec<f64>>;

fn model_metric<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    model_points: F2<'py>,
    align: bool,
    metric: ModelMetric,
) -> PyResult<A1<'py, f64>> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let m = conv::points(&model_points, "model_points")?;
    let e = py.detach(|| metric(&p, &g, m, align)).py_err()?;
    Ok(vec_out(py, e))
}

#[pyfunction]
fn add_s<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    model_points: F2<'py>,
    align: bool,
) -> PyResult<A1<'py, f64>> {
    model_metric(py, t_pred, t_gt, model_points, align, g::metrics::add_s)
}

#[pyfunction]
fn add<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    model_points: F2<'py>,
    align: bool,
) -> PyResult<A1<'py, f64>> {
    model_metric(py, t_pred, t_gt, model_points, align, g::metrics::add)
}

#[pyfunction]
fn auc(
    py: Python<'_>,
    values: PyReadonlyArray1<'_, f64>,
    min_threshold: f64,
    max_threshold: f64,
    higher_is_better: bool,
) -> PyResult<f64> {
    let v = slice(&values, "errors")?;
    py.detach(|| g::metrics::auc(v, min_threshold, max_threshold, higher_is_better))
        .py_err()
}

fn image_stack<'a, T: numpy::Element>(
    a: &'a PyReadonlyArray3<'_, T>,
    arg: &str,
    frames: usize,
) -> PyResult<(&'a [T], usize, usize)> {
    let s = a.shape();
    if s[0] != frames {
        return Err(invalid(
            arg,
            format!("expected {frames} frames (one per pose), got shape {s:?}"),
        ));
    }
    Ok((slice(a, arg)?, s[1], s[2]))
}

#[allow(clippy::too_many_arguments)]
#[pyfunction]
fn vsd<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    vertices: F2<'py>,
    faces: PyReadonlyArray2<'py, i64>,
    depth: F3<'py>,
    masks: PyReadonlyArray3<'py, bool>,
    k: F2<'py>,
    delta: f64,
    align: bool,
) -> PyResult<A1<'py, f64>> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let (v, f) = (
        conv::points(&vertices, "vertices")?,
        conv::faces(&faces, "faces")?,
    );
    let (d, h, w) = image_stack(&depth, "depth", p.len())?;
    let (m, hm, wm) = image_stack(&masks, "masks", p.len())?;
    if (hm, wm) != (h, w) {
        return Err(invalid(
            "masks",
            format!("image size {hm}×{wm} differs from depth's {h}×{w}"),
        ));
    }
    types::check_image_size(h, w).py_err()?;
    let kk = types::check_intrinsics("K", &matrix3(&k, "K")?).py_err()?;
    Ok(vec_out(
        py,
        py.detach(|| g::metrics::vsd(&p, &g, v, f, d, m, &kk, h, w, delta, align))
            .py_err()?,
    ))
}

#[pyfunction]
fn mask_iou<'py>(
    py: Python<'py>,
    mask_pred: PyReadonlyArray3<'py, bool>,
    mask_gt: PyReadonlyArray3<'py, bool>,
) -> PyResult<A1<'py, f64>> {
    let s = mask_pred.shape().to_vec();
    if mask_gt.shape() != s.as_slice() {
        return Err(invalid(
            "mask_gt",
            format!("shape {:?} differs from mask_pred's {s:?}", mask_gt.shape()),
        ));
    }
    let (a, b) = (slice(&mask_pred, "mask_pred")?, slice(&mask_gt, "mask_gt")?);
    Ok(vec_out(
        py,
        py.detach(|| g::metrics::mask_iou(a, b, s[0], s[1], s[2]))
            .py_err()?,
    ))
}

#[allow(clippy::too_many_arguments)]
#[pyfunction]
#[pyo3(signature = (t_pred, t_gt, vertices, masks, k, valid, iou_threshold, align))]
fn failure_rate<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    vertices: F2<'py>,
    masks: PyReadonlyArray3<'py, bool>,
    k: F2<'py>,
    valid: Option<PyReadonlyArray1<'py, bool>>,
    iou_threshold: f64,
    align: bool,
) -> PyResult<(f64, A1<'py, f64>, A1<'py, bool>)> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let v = conv::points(&vertices, "vertices")?;
    let (m, h, w) = image_stack(&masks, "masks", p.len())?;
    types::check_image_size(h, w).py_err()?;
    let kk = types::check_intrinsics("K", &matrix3(&k, "K")?).py_err()?;
    let val = valid.as_ref().map(|x| slice(x, "valid")).transpose()?;
    let r = py
        .detach(|| g::metrics::failure_rate(&p, &g, v, m, val, &kk, h, w, iou_threshold, align))
        .py_err()?;
    Ok((r.rate, vec_out(py, r.iou), vec_out(py, r.failed)))
}

#[pyfunction]
fn temporal_stability<'py>(
    py: Python<'py>,
    t_pred: F3<'py>,
    t_gt: F3<'py>,
    align: bool,
) -> PyResult<(f64, f64, A1<'py, f64>)> {
    let (p, g) = trajectories(&t_pred, &t_gt)?;
    let (mean, std, s) = py
        .detach(|| g::metrics::temporal_stability(&p, &g, align))
        .py_err()?;
    Ok((mean, std, vec_out(py, s)))
}

#[pyfunction]
#[pyo3(signature = (d_src, d_dst, mask=None))]
fn affine_align(
    py: Python<'_>,
    d_src: PyReadonlyArray<'_, f64, numpy::IxDyn>,
    d_dst: PyReadonlyArray<'_, f64, numpy::IxDyn>,
    mask: Option<PyReadonlyArray<'_, bool, numpy::IxDyn>>,
) -> PyResult<(f64, f64)> {
    if d_src.shape() != d_dst.shape() {
        return Err(invalid(
            "d_dst",
            format!(
                "shape {:?} differs from d_src's {:?}",
                d_dst.shape(),
                d_src.shape()
            ),
        ));
    }
    if let Some(m) = &mask {
        if m.shape() != d_src.shape() {
            return Err(invalid(
                "mask",
                format!(
                    "shape {:?} differs from the depth maps' {:?}",
                    m.shape(),
                    d_src.shape()
                ),
            ));
        }
    }
    let m = mask.as_ref().map(|m| slice(m, "mask")).transpose()?;
    let (a, b) = (slice(&d_src, "d_src")?, slice(&d_dst, "d_dst")?);
    py.detach(|| g::depth::affine_align(a, b, m)).py_err()
}

#[pyfunction]
#[pyo3(signature = (depth_map, k, mask=None))]
fn unproject_depth<'py>(
    py: Python<'py>,
    depth_map: F2<'py>,
    k: F2<'py>,
    mask: Option<PyReadonlyArray2<'py, bool>>,
) -> PyResult<A2<'py, f64>> {
    let s = depth_map.shape().to_vec();
    if let Some(m) = &mask {
        if m.shape() != s.as_slice() {
            return Err(invalid(
                "mask",
                format!("shape {:?} differs from depth's {s:?}", m.shape()),
            ));
        }
    }
    let kk = types::check_intrinsics("K", &matrix3(&k, "K")?).py_err()?;
    let m = mask.as_ref().map(|m| slice(m, "mask")).transpose()?;
    let d = slice(&depth_map, "depth")?;
    let p = py
        .detach(|| g::depth::unproject(d, m, &kk, s[0], s[1]))
        .py_err()?;
    Ok(points_out(py, p))
}

#[pyfunction]
fn hand_width_scale(py: Python<'_>, hand_points: F2<'_>, depth_points: F2<'_>) -> PyResult<f64> {
    let h = conv::points(&hand_points, "hand_points")?;
    let d = conv::points(&depth_points, "depth_points")?;
    py.detach(|| g::depth::hand_width_scale(h, d)).py_err()
}

#[pyfunction]
#[pyo3(signature = (n=None))]
fn set_num_threads(n: Option<usize>) -> PyResult<()> {
    if n == Some(0) {
        return Err(invalid("n", "must be at least 1 (or None for the default)"));
    }
    g::parallel::set_num_threads(n);
    Ok(())
}

#[pyfunction]
fn get_num_threads() -> usize {
    g::parallel::num_threads()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<robot::RobotModel>()?;
    m.add_class::<sim::VecEnvCore>()?;
    macro_rules! add_functions {
        ($($f:ident),* $(,)?) => { $(m.add_function(wrap_pyfunction!($f, m)?)?;)* };
    }
    // In dexman.sim:
    m.add_function(wrap_pyfunction!(sim::sample_stable_pose, m)?)?;
    m.add_function(wrap_pyfunction!(sim::rollout_objects, m)?)?;
    add_functions!(
        nearest_vertices,
        closest_points_on_mesh,
        contact_pairs,
        kabsch,
        umeyama,
        kabsch_ransac,
        register_batch,
        fit_plane,
        fit_plane_ransac,
        icp,
        estimate_normals,
        rasterize,
        silhouette,
        align_first_frame,
        add_s,
        add,
        auc,
        vsd,
        mask_iou,
        failure_rate,
        temporal_stability,
        affine_align,
        unproject_depth,
        hand_width_scale,
        set_num_threads,
        get_num_threads,
    );
    Ok(())
}
