//! `ccvnorm._ccvnorm`: the engine for Python (numpy arrays in, numpy arrays out). The GIL is released
//! while the device works; every error is a Python exception carrying the engine's message: bad
//! arguments (shape, dtype, NaN, sizes, a bad `Frame`) raise `ValueError` naming the argument, a file
//! that cannot be read `OSError`, a malformed file `ValueError`, device and weight errors `CcvnormError`.

use std::path::PathBuf;
use std::sync::Arc;

use ccvnorm::error::{GpuError, ModelError};
use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::io::{
    self, DepthToDisparity, DispMap, IoError, ProjectionOptions, StereoCalib, VeloPoint,
};
use ccvnorm::model::{Engine as RsEngine, Frame, Storage, Ticket as RsTicket};
use ccvnorm::resample;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;

pyo3::create_exception!(
    _ccvnorm,
    CcvnormError,
    PyRuntimeError,
    "An error of the device, the weights or the engine; the message is the engine's."
);

fn value_err(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

fn io_err(e: IoError) -> PyErr {
    match e {
        IoError::Read { .. } | IoError::Write { .. } => PyOSError::new_err(e.to_string()),
        other => value_err(other.to_string()),
    }
}

fn model_err(e: ModelError) -> PyErr {
    match e {
        ModelError::Input(m) => value_err(m),
        ModelError::Read { .. } => PyOSError::new_err(e.to_string()),
        other => CcvnormError::new_err(other.to_string()),
    }
}

fn gpu_err(e: GpuError) -> PyErr {
    match e {
        GpuError::BadDeviceChoice(_) | GpuError::BadStorage(_) => value_err(e.to_string()),
        other => CcvnormError::new_err(other.to_string()),
    }
}

/// "dtype float64, shape (2, 3)" of any object (or its type name when it is not an array).
fn describe(obj: &Bound<'_, PyAny>) -> String {
    match (obj.getattr("dtype"), obj.getattr("shape")) {
        (Ok(d), Ok(s)) => format!("dtype {}, shape {}", d, s),
        _ => format!(
            "a {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_else(|_| "?".into())
        ),
    }
}

/// An `(H, W, 3)` uint8 or float32 image as planar f32 in [0, 1] (uint8: value / 255, as the CLI reads
/// an 8-bit PNG). Returns (height, width, planar data).
fn image_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(usize, usize, Vec<f32>)> {
    let bad = || {
        value_err(format!(
            "{name}: expected an (H, W, 3) uint8 or float32 array in [0, 1], got {}",
            describe(obj)
        ))
    };
    if let Ok(a) = obj.extract::<PyReadonlyArray3<'_, u8>>() {
        let v = a.as_array();
        let (h, w, c) = v.dim();
        if c != 3 {
            return Err(bad());
        }
        let mut out = vec![0f32; 3 * h * w];
        for ((y, x, ch), &p) in v.indexed_iter() {
            out[(ch * h + y) * w + x] = p as f32 / 255.0;
        }
        return Ok((h, w, out));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArray3<'_, f32>>() {
        let v = a.as_array();
        let (h, w, c) = v.dim();
        if c != 3 {
            return Err(bad());
        }
        let mut out = vec![0f32; 3 * h * w];
        for ((y, x, ch), &p) in v.indexed_iter() {
            if !p.is_finite() || !(0.0..=1.0).contains(&p) {
                return Err(value_err(format!(
                    "{name}: value {p} at (row {y}, column {x}, channel {ch}); a float32 image must be \
                     finite and in [0, 1]"
                )));
            }
            out[(ch * h + y) * w + x] = p;
        }
        return Ok((h, w, out));
    }
    Err(bad())
}

/// An `(H, W)` float32 map, every value finite; `nonneg`: also >= 0 (disparity, 0 = none).
fn map_arg(obj: &Bound<'_, PyAny>, name: &str, nonneg: bool) -> PyResult<(usize, usize, Vec<f32>)> {
    let a = obj.extract::<PyReadonlyArray2<'_, f32>>().map_err(|_| {
        value_err(format!(
            "{name}: expected an (H, W) float32 array, got {}",
            describe(obj)
        ))
    })?;
    let v = a.as_array();
    let (h, w) = v.dim();
    let mut out = Vec::with_capacity(h * w);
    for ((y, x), &p) in v.indexed_iter() {
        if !p.is_finite() || (nonneg && p < 0.0) {
            return Err(value_err(format!(
                "{name}: value {p} at (row {y}, column {x}); {}",
                if nonneg {
                    "disparities must be finite and >= 0 (0 = no LiDAR point)"
                } else {
                    "values must be finite"
                }
            )));
        }
        out.push(p);
    }
    Ok((h, w, out))
}

/// The checked inputs of one frame, owned so the GIL can be released while they are used.
struct Inputs {
    h: usize,
    w: usize,
    left: Vec<f32>,
    right: Vec<f32>,
    lidar: Option<(Vec<f32>, Vec<f32>)>,
}

impl Inputs {
    /// The frame the model runs at for `scale` (`ccvnorm::resample`, as the CLI's `--scale`): itself
    /// at 1, else both images and LiDAR maps resampled to `scaled_size`.
    fn scaled(self, scale: f64) -> PyResult<Inputs> {
        resample::check_scale(scale).map_err(|e| value_err(format!("scale: {e}")))?;
        let (w, h) = (self.w as u32, self.h as u32);
        let (w2, h2) = resample::scaled_size(w, h, scale);
        if (w2, h2) == (w, h) {
            return Ok(self);
        }
        let img = |data| io::RgbImage {
            width: w,
            height: h,
            data,
        };
        let map = |data| DispMap {
            width: w,
            height: h,
            data,
        };
        let lidar = self.lidar.map(|(a, b)| (map(a), map(b)));
        let s = resample::resize_frame(
            &img(self.left),
            &img(self.right),
            lidar.as_ref().map(|(a, b)| (a, b)),
            w2,
            h2,
        );
        Ok(Inputs {
            h: h2 as usize,
            w: w2 as usize,
            left: s.left.data,
            right: s.right.data,
            lidar: s.left_sd.zip(s.right_sd).map(|(a, b)| (a.data, b.data)),
        })
    }

    fn frame(&self) -> Frame<'_> {
        Frame {
            width: self.w as u32,
            height: self.h as u32,
            left_rgb: &self.left,
            right_rgb: &self.right,
            left_sd: self.lidar.as_ref().map(|l| l.0.as_slice()),
            right_sd: self.lidar.as_ref().map(|l| l.1.as_slice()),
        }
    }
}

fn inputs(
    uses_lidar: bool,
    left: &Bound<'_, PyAny>,
    right: &Bound<'_, PyAny>,
    lidar_left: Option<&Bound<'_, PyAny>>,
    lidar_right: Option<&Bound<'_, PyAny>>,
) -> PyResult<Inputs> {
    let (h, w, l) = image_arg(left, "left")?;
    let (hr, wr, r) = image_arg(right, "right")?;
    if (hr, wr) != (h, w) {
        return Err(value_err(format!(
            "right: {hr}x{wr} (rows x columns), but left is {h}x{w}"
        )));
    }
    let lidar = match (lidar_left, lidar_right) {
        (None, None) => None,
        (Some(_), None) => return Err(value_err("lidar_right: missing (lidar_left is given)")),
        (None, Some(_)) => return Err(value_err("lidar_left: missing (lidar_right is given)")),
        (Some(a), Some(b)) => {
            let mut maps = Vec::new();
            for (obj, name) in [(a, "lidar_left"), (b, "lidar_right")] {
                let (mh, mw, m) = map_arg(obj, name, true)?;
                if (mh, mw) != (h, w) {
                    return Err(value_err(format!(
                        "{name}: {mh}x{mw} (rows x columns), but left is {h}x{w}"
                    )));
                }
                maps.push(m);
            }
            let r = maps.pop().unwrap();
            Some((maps.pop().unwrap(), r))
        }
    };
    if uses_lidar && lidar.is_none() {
        return Err(value_err(
            "lidar_left, lidar_right: this model uses LiDAR; give both (H, W) float32 disparity maps \
             (0 = no point), e.g. from project_velodyne",
        ));
    }
    Ok(Inputs {
        h,
        w,
        left: l,
        right: r,
        lidar: if uses_lidar { lidar } else { None },
    })
}

fn to_2d<'py>(py: Python<'py>, h: usize, w: usize, v: Vec<f32>) -> Bound<'py, PyArray2<f32>> {
    Array2::from_shape_vec((h, w), v)
        .expect("h * w values")
        .into_pyarray(py)
}

/// A loaded model on a device.
///
/// Engine(weights, device="auto", storage="f32"): `weights` is a safetensors file of the authors'
/// state_dict names; `device` is "auto" (a real GPU if there is one, else lavapipe), "gpu" or "cpu";
/// `storage` "f32" (exact) or "f16" (half the activation memory; needs SHADER_F16).
#[pyclass(module = "ccvnorm")]
struct Engine {
    engine: RsEngine,
}

/// A frame submitted with Engine.submit; pass it to Engine.collect (once).
#[pyclass(module = "ccvnorm")]
struct Ticket {
    ticket: Option<RsTicket>,
    h: usize,
    w: usize,
    /// The size the model runs at (the frame's own unless `scale` is not 1).
    model: (usize, usize),
}

/// The model's (disparity, confidence) at `model` = (h, w) as (H, W) arrays of the frame's size
/// `(h, w)`, grown back where the frame was shrunk.
fn outputs<'py>(
    py: Python<'py>,
    (h, w): (usize, usize),
    model: (usize, usize),
    disparity: Vec<f32>,
    confidence: Vec<f32>,
) -> PyResult<Bound<'py, PyTuple>> {
    let small = (model.1 as u32, model.0 as u32);
    let (d, c) = resample::grow_output(disparity, confidence, small, (w as u32, h as u32));
    let d = to_2d(py, h, w, d);
    let c = to_2d(py, h, w, c);
    PyTuple::new(py, [d.into_any(), c.into_any()])
}

#[pymethods]
impl Engine {
    #[new]
    #[pyo3(signature = (weights, device = "auto", storage = "f32"))]
    fn new(py: Python<'_>, weights: PathBuf, device: &str, storage: &str) -> PyResult<Self> {
        let choice: DeviceChoice = device
            .parse()
            .map_err(|e: GpuError| value_err(format!("device: {e}")))?;
        let storage: Storage = storage
            .parse()
            .map_err(|e: GpuError| value_err(format!("storage: {e}")))?;
        let engine = py.detach(move || -> PyResult<RsEngine> {
            let gpu: Arc<Gpu> = Gpu::new(&GpuOptions {
                choice,
                ..Default::default()
            })
            .map_err(gpu_err)?;
            let mut e = RsEngine::from_file(gpu, &weights).map_err(model_err)?;
            e.set_storage(storage).map_err(gpu_err)?;
            Ok(e)
        })?;
        Ok(Engine { engine })
    }

    /// The model variant: "categorical_hier", "categorical", "continuous" or "gcnet".
    #[getter]
    fn variant(&self) -> &'static str {
        self.engine.spec.variant.name()
    }

    /// Whether the model needs lidar_left/lidar_right.
    #[getter]
    fn uses_lidar(&self) -> bool {
        self.engine.spec.variant.uses_lidar()
    }

    /// The adapter the engine runs on.
    #[getter]
    fn device(&self) -> String {
        self.engine.gpu().describe()
    }

    /// "f32" or "f16".
    #[getter]
    fn storage(&self) -> &'static str {
        self.engine.storage().name()
    }

    /// Runs one frame: returns (disparity, confidence), both (H, W) float32. `scale` in (0, 4] runs the
    /// model at that multiple of the size (as the CLI's `--scale S`); the outputs keep the frame's size
    /// and pixels.
    #[pyo3(signature = (left, right, lidar_left = None, lidar_right = None, scale = 1.0))]
    fn infer<'py>(
        &mut self,
        py: Python<'py>,
        left: &Bound<'py, PyAny>,
        right: &Bound<'py, PyAny>,
        lidar_left: Option<&Bound<'py, PyAny>>,
        lidar_right: Option<&Bound<'py, PyAny>>,
        scale: f64,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let inp = inputs(
            self.engine.spec.variant.uses_lidar(),
            left,
            right,
            lidar_left,
            lidar_right,
        )?;
        let size = (inp.h, inp.w);
        let inp = py.detach(|| inp.scaled(scale))?;
        let engine = &mut self.engine;
        let out = py
            .detach(|| engine.infer_output(&inp.frame()))
            .map_err(model_err)?;
        outputs(py, size, (inp.h, inp.w), out.disparity, out.confidence)
    }

    /// Uploads a frame and queues its work; returns a Ticket at once. Up to two frames of one size can
    /// be in flight, so the next frame can be prepared and uploaded while the device runs this one.
    #[pyo3(signature = (left, right, lidar_left = None, lidar_right = None, scale = 1.0))]
    fn submit<'py>(
        &mut self,
        py: Python<'py>,
        left: &Bound<'py, PyAny>,
        right: &Bound<'py, PyAny>,
        lidar_left: Option<&Bound<'py, PyAny>>,
        lidar_right: Option<&Bound<'py, PyAny>>,
        scale: f64,
    ) -> PyResult<Ticket> {
        let inp = inputs(
            self.engine.spec.variant.uses_lidar(),
            left,
            right,
            lidar_left,
            lidar_right,
        )?;
        let (h, w) = (inp.h, inp.w);
        let inp = py.detach(|| inp.scaled(scale))?;
        let engine = &mut self.engine;
        let t = py
            .detach(|| engine.submit(&inp.frame()))
            .map_err(model_err)?;
        Ok(Ticket {
            ticket: Some(t),
            h,
            w,
            model: (inp.h, inp.w),
        })
    }

    /// Waits for a submitted frame; returns (disparity, confidence), both (H, W) float32.
    fn collect<'py>(
        &mut self,
        py: Python<'py>,
        ticket: &Bound<'py, Ticket>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let (t, h, w, model) = {
            let mut tk = ticket.borrow_mut();
            let t = tk
                .ticket
                .take()
                .ok_or_else(|| value_err("ticket: already collected"))?;
            (t, tk.h, tk.w, tk.model)
        };
        let engine = &mut self.engine;
        let out = py.detach(|| engine.collect_output(t)).map_err(model_err)?;
        outputs(py, (h, w), model, out.disparity, out.confidence)
    }

    fn __repr__(&self) -> String {
        format!(
            "Engine({}, device={:?}, storage={:?})",
            self.engine.spec.variant.name(),
            self.engine.gpu().describe(),
            self.engine.storage().name()
        )
    }
}

#[pymethods]
impl Ticket {
    /// (height, width) of the submitted frame.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.h, self.w)
    }

    /// False once collected.
    #[getter]
    fn pending(&self) -> bool {
        self.ticket.is_some()
    }
}

/// A KITTI stereo calibration (from read_calib).
#[pyclass(module = "ccvnorm", frozen)]
struct Calib {
    calib: StereoCalib,
}

#[pymethods]
impl Calib {
    /// 3x4 rectified projection of the left colour camera, as nested lists.
    #[getter]
    fn p2(&self) -> Vec<Vec<f64>> {
        self.calib.p2.iter().map(|r| r.to_vec()).collect()
    }
    /// 3x4 rectified projection of the right colour camera.
    #[getter]
    fn p3(&self) -> Vec<Vec<f64>> {
        self.calib.p3.iter().map(|r| r.to_vec()).collect()
    }
    /// fx = P2[0][0] in pixels.
    #[getter]
    fn focal(&self) -> f64 {
        self.calib.focal()
    }
    /// Baseline in metres.
    #[getter]
    fn baseline(&self) -> f64 {
        self.calib.baseline()
    }
    /// focal * baseline in px*m (depth = fb / disparity).
    #[getter]
    fn fb(&self) -> f64 {
        self.calib.fb()
    }
    fn __repr__(&self) -> String {
        format!(
            "Calib(focal={:.4} px, baseline={:.5} m)",
            self.calib.focal(),
            self.calib.baseline()
        )
    }
}

/// Reads a KITTI calibration: an object-format file (P2, P3, R0_rect, Tr_velo_to_cam), a raw
/// calib_cam_to_cam.txt (with calib_velo_to_cam.txt beside it), or the folder holding that pair.
#[pyfunction]
fn read_calib(path: PathBuf) -> PyResult<Calib> {
    Ok(Calib {
        calib: io::load_calib(&path).map_err(io_err)?,
    })
}

/// Projects a Velodyne sweep (N x 4 float32: x, y, z, reflectance, as in a .bin) into the left view with
/// P2 and the right view with P3, as disparity maps of `size` = (height, width) with f*B from the
/// calibration (0 = no point): exactly what `ccvnorm infer --velodyne V --calib C` feeds the model.
#[pyfunction]
fn project_velodyne<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    calib: &Calib,
    size: (usize, usize),
) -> PyResult<Bound<'py, PyTuple>> {
    let a = points.extract::<PyReadonlyArray2<'_, f32>>().map_err(|_| {
        value_err(format!(
            "points: expected an (N, 4) float32 array, got {}",
            describe(points)
        ))
    })?;
    let v = a.as_array();
    if v.ncols() != 4 {
        return Err(value_err(format!(
            "points: expected an (N, 4) float32 array, got {}",
            describe(points)
        )));
    }
    let (h, w) = size;
    if h == 0 || w == 0 || h > u16::MAX as usize || w > u16::MAX as usize {
        return Err(value_err(format!(
            "size: ({h}, {w}) is not a valid (height, width)"
        )));
    }
    let mut pts = Vec::with_capacity(v.nrows());
    for (i, r) in v.rows().into_iter().enumerate() {
        if r.iter().any(|x| !x.is_finite()) {
            return Err(value_err(format!("points: row {i} has a non-finite value")));
        }
        pts.push(VeloPoint {
            x: r[0],
            y: r[1],
            z: r[2],
            reflectance: r[3],
        });
    }
    let c = calib.calib;
    let (l, r) = py.detach(|| {
        io::project_stereo_disparity(
            &pts,
            &c,
            w as u32,
            h as u32,
            &ProjectionOptions::default(),
            DepthToDisparity::from_calib(&c),
        )
    });
    let l = to_2d(py, h, w, l.data);
    let r = to_2d(py, h, w, r.data);
    PyTuple::new(py, [l.into_any(), r.into_any()])
}

/// Reads a KITTI 16-bit PNG map (disparity in px or depth in m = value / 256; 0 = none) as (H, W)
/// float32.
#[pyfunction]
fn read_kitti_png<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let m = io::read_kitti_png(&path).map_err(io_err)?;
    Ok(to_2d(py, m.height as usize, m.width as usize, m.data))
}

/// The scale `ccvnorm infer --scale auto` runs a frame at, from its left LiDAR map ((H, W) float32
/// disparity, 0 = no point): the 99th percentile of its points filling at most 3/4 of the model's
/// `maxdisp`, in steps of 0.25, from 1 up to `max_scale`; where that percentile lies beyond
/// `maxdisp`, the largest multiple of 0.05 (at least 0.25) that brings it within; 1 when the map has
/// no point. Pass it as `scale=` to `Engine.infer` / `submit`. (The CLI also lowers it when the
/// frame would not fit the device; a scale that does not fit raises CcvnormError here.)
#[pyfunction]
#[pyo3(signature = (lidar_left, maxdisp = 192, max_scale = 2.0))]
fn auto_scale(lidar_left: &Bound<'_, PyAny>, maxdisp: usize, max_scale: f64) -> PyResult<f64> {
    let a = lidar_left
        .extract::<PyReadonlyArray2<'_, f32>>()
        .map_err(|_| {
            value_err(format!(
                "lidar_left: expected an (H, W) float32 array, got {}",
                describe(lidar_left)
            ))
        })?;
    if !(1.0..=resample::MAX_SCALE).contains(&max_scale) {
        return Err(value_err(format!(
            "max_scale: {max_scale} is not in [1, {}]",
            resample::MAX_SCALE
        )));
    }
    let v: Vec<f32> = a.as_array().iter().copied().collect();
    Ok(resample::high_disparity(&v)
        .map_or(1.0, |top| resample::auto_scale(top, maxdisp, max_scale)))
}

/// Writes an (H, W) float32 map as a KITTI 16-bit PNG (value * 256, rounded; values <= 0 or NaN are
/// written as 0 = none), atomically.
#[pyfunction]
fn write_kitti_png(path: PathBuf, array: &Bound<'_, PyAny>) -> PyResult<()> {
    let a = array.extract::<PyReadonlyArray2<'_, f32>>().map_err(|_| {
        value_err(format!(
            "array: expected an (H, W) float32 array, got {}",
            describe(array)
        ))
    })?;
    let v = a.as_array();
    let (h, w) = v.dim();
    if h == 0 || w == 0 {
        return Err(value_err("array: empty map"));
    }
    let map = DispMap {
        width: w as u32,
        height: h as u32,
        data: v.iter().copied().collect(),
    };
    io::write_kitti_png(&path, &map).map_err(io_err)
}

/// Reads an RGB PNG or JPEG exactly as the CLI does: (H, W, 3) float32 in [0, 1] (8-bit: value / 255;
/// 16-bit: value / 65535).
#[pyfunction]
fn read_rgb<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let img = io::read_rgb(&path).map_err(io_err)?;
    let (h, w) = (img.height as usize, img.width as usize);
    let n = h * w;
    let mut hwc = vec![0f32; 3 * n];
    for c in 0..3 {
        for i in 0..n {
            hwc[i * 3 + c] = img.data[c * n + i];
        }
    }
    let a = numpy::ndarray::Array3::from_shape_vec((h, w, 3), hwc).expect("3 h w values");
    Ok(a.into_pyarray(py).into_any())
}

/// Reads a Velodyne .bin sweep as (N, 4) float32.
#[pyfunction]
fn read_velodyne<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let pts = io::read_velodyne(&path).map_err(io_err)?;
    let flat: Vec<f32> = pts
        .iter()
        .flat_map(|p| [p.x, p.y, p.z, p.reflectance])
        .collect();
    let a = Array2::from_shape_vec((pts.len(), 4), flat).expect("4 values per point");
    Ok(a.into_pyarray(py))
}

#[pymodule]
fn _ccvnorm(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Engine>()?;
    m.add_class::<Ticket>()?;
    m.add_class::<Calib>()?;
    m.add("CcvnormError", m.py().get_type::<CcvnormError>())?;
    m.add_function(wrap_pyfunction!(read_calib, m)?)?;
    m.add_function(wrap_pyfunction!(auto_scale, m)?)?;
    m.add_function(wrap_pyfunction!(project_velodyne, m)?)?;
    m.add_function(wrap_pyfunction!(read_kitti_png, m)?)?;
    m.add_function(wrap_pyfunction!(write_kitti_png, m)?)?;
    m.add_function(wrap_pyfunction!(read_rgb, m)?)?;
    m.add_function(wrap_pyfunction!(read_velodyne, m)?)?;
    m.add(
        "CONFIDENCE_RADIUS",
        ccvnorm::kernels::soft_argmin::CONF_RADIUS,
    )?;
    Ok(())
}
