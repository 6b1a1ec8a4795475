//! `lfdrr._lfdrr`: the Python extension of lfdrr (PyO3 + numpy), re-exported by the package
//! `lfdrr` (`python/lfdrr/__init__.py`). It owns the Python-facing conventions only; every
//! computation is the library's, so that a DRR from Python is bitwise the DRR of `lfdrr render`
//! for the same inputs.
//!
//! - One GPU device per process ([`gpu`]), created on first use and shared by every object;
//!   pipelines are built once per process, a volume is uploaded once per [`Volume`], a light
//!   field stays resident in its [`LightField`].
//! - Every render, bake and registration runs with the GIL released (`Python::detach`).
//! - Library errors become Python exceptions carrying the library's message ([`to_py`]):
//!   `OutOfSpaceError` and `FormatError` (both `ValueError`s), `GpuError` (`RuntimeError`),
//!   `FileNotFoundError` / `OSError`, `ValueError` for bad arguments.
//!
//! Units and frames are the CLI's (DESIGN §2): CT in DICOM LPS mm, poses `rx, ry, rz` (deg,
//! about the beam axes, x first) and `tx, ty, tz` (mm, beam frame), images row 0 at the top.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use glam::{DMat3, DMat4, DVec3};
use numpy::ndarray::{Array2, Array3, ShapeBuilder};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::create_exception;
use pyo3::exceptions::{
    PyFileNotFoundError, PyMemoryError, PyOSError, PyRuntimeError, PyTypeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use lfdrr::cancel::Cancel;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{Detector, Frame, Pose};
use lfdrr::gpu::GpuContext;
use lfdrr::lightfield::bake::{self as lfbake, BakeCt, BakeOptions};
use lfdrr::lightfield::field::{check_request_in, AnyField};
use lfdrr::lightfield::parameterization::{Parameterization, PlannedLayout};
use lfdrr::lightfield::plan::ct_z_range_beam;
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderDevice};
use lfdrr::lightfield::store::{SampleType, StoreMode};
use lfdrr::physics::Quantity;
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, RAYMARCH_TEXELS};
use lfdrr::render::DensityPart;
use lfdrr::request::{CheckedRender, Fallback, GeometrySpec, Limits, RenderRequest};

create_exception!(
    lfdrr,
    OutOfSpaceError,
    PyValueError,
    "A pose or detector outside a light field's projection space; the message names the bound."
);
create_exception!(
    lfdrr,
    FormatError,
    PyValueError,
    "A file that exists but cannot be read as what it claims to be (truncated, bad header...)."
);
create_exception!(
    lfdrr,
    GpuError,
    PyRuntimeError,
    "No usable GPU adapter (install Mesa lavapipe), or the device refused a request."
);

// The signatures' defaults are written as literals, so that `help()` and the stubs show them;
// they are the library's defaults.
const _: () = assert!(lfdrr::render::raymarch::STEP_DEFAULT_VOX == 0.5);
const _: () = assert!(lfdrr::physics::MU_WATER_DEFAULT == 0.02);
const _: () = assert!(lfdrr::geometry::SID_DEFAULT_MM == 1600.0);

/// The library's error as the Python exception its kind calls for, with its message.
fn to_py(e: lfdrr::Error) -> PyErr {
    use lfdrr::Error as E;
    let msg = e.to_string();
    match &e {
        E::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(msg)
        }
        E::Io { .. } => PyOSError::new_err(msg),
        E::Format { .. } | E::InvalidVolume { path: Some(_), .. } => FormatError::new_err(msg),
        E::InvalidVolume { .. } | E::InvalidParameter { .. } | E::OverLimit { .. } => {
            PyValueError::new_err(msg)
        }
        E::OutsideSpace(_) => OutOfSpaceError::new_err(msg),
        E::Coverage(_) => PyRuntimeError::new_err(msg),
        E::Gpu(_) | E::GpuTimeout(_) | E::DeviceLimit(_) => GpuError::new_err(msg),
        E::Cancelled(_) => pyo3::exceptions::PyKeyboardInterrupt::new_err(msg),
    }
}

fn value_err(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// Runs `work` on a thread of its own while this one waits for it with the GIL released,
/// checking for signals every 50 ms: Ctrl-C cancels `cancel` (the work stops at its next
/// check) and raises `KeyboardInterrupt` once it has stopped. A panic is a `RuntimeError`.
fn interruptible<T: Send>(
    py: Python<'_>,
    cancel: &Cancel,
    work: impl FnOnce() -> lfdrr::Result<T> + Send,
) -> PyResult<T> {
    let (tx, rx) = std::sync::mpsc::channel();
    let rx = std::sync::Mutex::new(rx);
    let wait = |timeout: Option<Duration>| {
        let rx = rx.lock().unwrap_or_else(|p| p.into_inner());
        match timeout {
            Some(t) => rx.recv_timeout(t).ok(),
            None => rx.recv().ok(),
        }
    };
    std::thread::scope(|s| {
        s.spawn(move || {
            let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(work));
            let _ = tx.send(out);
        });
        loop {
            if let Some(out) = py.detach(|| wait(Some(Duration::from_millis(50)))) {
                return match out {
                    Ok(r) => r.map_err(to_py),
                    Err(_) => Err(PyRuntimeError::new_err(
                        "lfdrr panicked (a bug): the call was abandoned",
                    )),
                };
            }
            if let Err(e) = py.check_signals() {
                cancel.cancel();
                py.detach(|| wait(None));
                return Err(e);
            }
        }
    })
}

/// Poses a long render submits at once: Ctrl-C is seen between two such submissions.
const RENDER_CHUNK: usize = 16;

/// Renders `poses` (`n_px` pixels each) `RENDER_CHUNK` at a time with `render`, on a thread of
/// its own, into an output allocated first: `MemoryError` naming its size when it cannot be,
/// `KeyboardInterrupt` within one chunk of Ctrl-C.
fn render_chunked(
    py: Python<'_>,
    n_px: usize,
    poses: &[Pose],
    render: impl Fn(&[Pose]) -> lfdrr::Result<Vec<f32>> + Sync,
) -> PyResult<Vec<f32>> {
    let total = poses.len().checked_mul(n_px);
    let mut out: Vec<f32> = Vec::new();
    if total.is_none_or(|t| out.try_reserve_exact(t).is_err()) {
        let bytes = poses.len() as u128 * n_px as u128 * 4;
        return Err(PyMemoryError::new_err(format!(
            "{} DRRs of {n_px} pixels need {bytes} bytes of float32, which cannot be allocated",
            poses.len()
        )));
    }
    let cancel = Cancel::new();
    interruptible(py, &cancel, || {
        for chunk in poses.chunks(RENDER_CHUNK) {
            cancel.check("the render")?;
            out.extend_from_slice(&render(chunk)?);
        }
        Ok(out)
    })
}

// ---------------------------------------------------------------------------------------------
// The process's device and pipelines.

static GPU: OnceLock<GpuContext> = OnceLock::new();
static GPU_INIT: Mutex<()> = Mutex::new(());
static MARCH: OnceLock<GpuRaymarcher> = OnceLock::new();
static RENDERERS: OnceLock<Renderers> = OnceLock::new();

/// The light-field render pipelines of the process, built once per parameterization.
fn renderers() -> &'static Renderers {
    RENDERERS.get_or_init(Renderers::default)
}

/// The process's one device, created on first use (a failure is not cached: a later call tries
/// again, e.g. after lavapipe was installed).
fn gpu() -> lfdrr::Result<&'static GpuContext> {
    if let Some(c) = GPU.get() {
        return Ok(c);
    }
    let _guard = GPU_INIT.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(c) = GPU.get() {
        return Ok(c);
    }
    lfdrr::gpu::context::quiet_headless_runtime_dir();
    let ctx = GpuContext::new_headless()?;
    Ok(GPU.get_or_init(|| ctx))
}

/// The ray-march pipelines of the CLI (its default texels, the adapter's preferred sampling).
fn raymarcher(ctx: &GpuContext) -> lfdrr::Result<&'static GpuRaymarcher> {
    if let Some(m) = MARCH.get() {
        return Ok(m);
    }
    let sampling = GpuRaymarcher::preferred_sampling(&ctx.device, RAYMARCH_TEXELS);
    let m = GpuRaymarcher::new(&ctx.device, sampling)?;
    Ok(MARCH.get_or_init(|| m))
}

/// The GPU adapter of this process (name, type, backend, driver); creates the device.
#[pyfunction]
fn adapter(py: Python<'_>) -> PyResult<String> {
    py.detach(|| gpu().map(|c| c.adapter_line())).map_err(to_py)
}

// ---------------------------------------------------------------------------------------------
// Argument conversion.

/// `obj` as a C-ordered numpy array of `dtype` through `numpy.asarray` (no copy when it already
/// is one), refusing dtypes that are not real numbers by name.
fn as_array<'py>(obj: &Bound<'py, PyAny>, what: &str, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let np = obj.py().import("numpy")?;
    // A tensor of another package that numpy cannot read through `__array__` (JAX, CuPy on the
    // host, ...) but that speaks DLPack.
    let dlpack_only = obj.hasattr("__dlpack__")? && !obj.hasattr("__array__")?;
    let raw = if dlpack_only {
        np.call_method1("from_dlpack", (obj,))?
    } else {
        np.call_method1("asarray", (obj,))?
    };
    let kind: String = raw.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "i" | "u" | "f") {
        let name: String = raw.getattr("dtype")?.str()?.extract()?;
        return Err(value_err(format!(
            "{what}: dtype {name} is not a real number type (give integers or floats)"
        )));
    }
    let kwargs = PyDict::new(obj.py());
    kwargs.set_item("dtype", dtype)?;
    np.call_method("ascontiguousarray", (raw,), Some(&kwargs))
}

fn shape_of(a: &Bound<'_, PyAny>) -> PyResult<Vec<usize>> {
    a.getattr("shape")?.extract()
}

/// `[6]` or `[n, 6]` numbers (rx, ry, rz deg, tx, ty, tz mm) as `[rx, ry, rz, tx, ty, tz]`
/// arrays; refuses other shapes.
fn pose_arrays_of(obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f64; 6]>> {
    let a = as_array(obj, "poses", "float64")?;
    let shape = shape_of(&a)?;
    if !matches!(shape.as_slice(), [6] | [_, 6]) {
        return Err(value_err(format!(
            "poses: expected shape [6] or [n, 6] (rx, ry, rz deg, tx, ty, tz mm), got {shape:?}"
        )));
    }
    let flat: Vec<f64> = a.call_method0("ravel")?.call_method0("tolist")?.extract()?;
    Ok(flat
        .chunks(6)
        .map(|p| [p[0], p[1], p[2], p[3], p[4], p[5]])
        .collect())
}

/// [`pose_arrays_of`] as poses, checked by the library (at least one, every component finite).
fn poses_of(obj: &Bound<'_, PyAny>) -> PyResult<Vec<Pose>> {
    lfdrr::request::poses(&pose_arrays_of(obj)?, &Limits::default()).map_err(to_py)
}

/// A fixed count of numbers from any sequence or array (a tuple, a list, a numpy array).
fn numbers_of<const N: usize>(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<[f64; N]> {
    let a = as_array(obj, what, "float64")?;
    let v: Vec<f64> = a.call_method0("ravel")?.call_method0("tolist")?.extract()?;
    let shape = shape_of(&a)?;
    <[f64; N]>::try_from(v).map_err(|v| {
        value_err(format!(
            "{what}: expected {N} numbers, got {} (shape {shape:?})",
            v.len()
        ))
    })
}

/// One number or a pair (`A` means `A, A`).
fn pair_of(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<[f64; 2]> {
    if let Ok(v) = obj.extract::<f64>() {
        return Ok([v, v]);
    }
    numbers_of::<2>(obj, what)
}

/// An optional point or vector of 3 finite numbers.
fn point_of(obj: Option<&Bound<'_, PyAny>>, what: &str) -> PyResult<Option<DVec3>> {
    obj.map(|o| finite3(numbers_of::<3>(o, what)?, what))
        .transpose()
}

fn finite3(v: [f64; 3], what: &str) -> PyResult<DVec3> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(DVec3::from_array(v))
    } else {
        Err(value_err(format!("{what}: {v:?} is not finite")))
    }
}

fn quantity_of(quantity: &str) -> PyResult<Quantity> {
    quantity
        .parse::<Quantity>()
        .map_err(|e| value_err(format!("quantity: {e}")))
}

/// Images as an `[n, rows, cols]` float32 array, without a copy.
fn images_array<'py>(
    py: Python<'py>,
    images: Vec<f32>,
    n: usize,
    detector: &Detector,
) -> PyResult<Bound<'py, PyArray3<f32>>> {
    let shape = (n, detector.rows as usize, detector.cols as usize);
    let a = Array3::from_shape_vec(shape, images)
        .map_err(|e| PyRuntimeError::new_err(format!("image stack shape: {e}")))?;
    Ok(a.into_pyarray(py))
}

/// `images` as the array type `array` names: "numpy" (as it is) or "torch" (a CPU tensor sharing
/// its memory, `torch.from_numpy`; PyTorch is imported only then).
fn as_requested<'py>(
    images: Bound<'py, PyArray3<f32>>,
    array: &str,
) -> PyResult<Bound<'py, PyAny>> {
    match array {
        "numpy" => Ok(images.into_any()),
        "torch" => {
            let torch = images.py().import("torch").map_err(|e| {
                pyo3::exceptions::PyImportError::new_err(format!(
                    "array=\"torch\" needs PyTorch (pip install torch): {e}"
                ))
            })?;
            torch.call_method1("from_numpy", (images,))
        }
        o => Err(value_err(format!(
            "array: `{o}` is not \"numpy\" or \"torch\""
        ))),
    }
}

fn path_of(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<PathBuf> {
    obj.extract::<PathBuf>()
        .map_err(|_| PyTypeError::new_err(format!("{what}: expected a path (str or os.PathLike)")))
}

// ---------------------------------------------------------------------------------------------
// Volume.

/// A CT: Hounsfield units on a regular grid placed in DICOM LPS millimetres.
///
/// Build one with ``read_ct``, ``Volume.from_nibabel``, ``Volume.from_sitk``,
/// ``Volume.from_itk``, ``Volume.from_numpy`` or ``Volume.phantom``.
#[pyclass(frozen, module = "lfdrr")]
struct Volume {
    inner: Arc<lfdrr::volume::Volume>,
    /// Each density part uploaded on its first ray-march, then reused.
    on_device: Mutex<Vec<(DensityPart, Arc<GpuVolume>)>>,
    /// The maps of its beams (spectra's tables over its longest paths), made on first use.
    maps: std::sync::OnceLock<lfdrr::physics::beam::BeamMaps>,
}

impl Volume {
    fn of(v: lfdrr::volume::Volume) -> Self {
        Volume {
            inner: Arc::new(v),
            on_device: Mutex::new(Vec::new()),
            maps: std::sync::OnceLock::new(),
        }
    }

    /// A copy of this CT changed by `f` (nothing of this one's uploads or maps carried over).
    fn changed(&self, f: impl FnOnce(lfdrr::volume::Volume) -> lfdrr::volume::Volume) -> Self {
        Volume::of(f(self.inner.as_ref().clone()))
    }

    /// The map of `beam` for its DRRs: a spectrum's table over its longest paths, kept for
    /// the next render.
    fn beam_map(&self, beam: &lfdrr::physics::Beam) -> Arc<lfdrr::physics::beam::BeamMap> {
        if !beam.two_materials() {
            return Arc::new(beam.map_over([1.0; 2]));
        }
        let maps = self.maps.get_or_init(|| {
            lfdrr::physics::beam::BeamMaps::over(lfdrr::render::materials::path_range(&self.inner))
        });
        maps.get(beam)
    }

    fn uploaded(&self, ctx: &GpuContext, part: DensityPart) -> lfdrr::Result<Arc<GpuVolume>> {
        let mut slots = self.on_device.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, g)) = slots.iter().find(|(p, _)| *p == part) {
            return Ok(g.clone());
        }
        let g = Arc::new(GpuVolume::upload_part(
            &ctx.device,
            &ctx.queue,
            &self.inner,
            part,
            RAYMARCH_TEXELS,
            true,
        )?);
        slots.push((part, g.clone()));
        Ok(g)
    }

    /// `from_numpy` of the arguments `lfdrr._loaders.<args>(image)` reads off another package's
    /// image.
    fn loaded(image: &Bound<'_, PyAny>, args: &str) -> PyResult<Py<Volume>> {
        let py = image.py();
        let kwargs = py.import("lfdrr._loaders")?.call_method1(args, (image,))?;
        let kwargs = kwargs.cast::<PyDict>()?;
        let v = py
            .get_type::<Volume>()
            .call_method("from_numpy", (), Some(kwargs))?;
        Ok(v.cast::<Volume>()?.clone().unbind())
    }
}

/// An HU calibration argument: a built-in table's name ("water", "bilinear"), the path of a CSV
/// of `hu,density_g_cm3` rows, or an `[n, 2]` array of (hu, density) points.
fn calibration_of(obj: &Bound<'_, PyAny>) -> PyResult<lfdrr::physics::HuCalibration> {
    use lfdrr::physics::calibration::{HuCalibration, HuTable};
    if let Ok(path) = obj.extract::<PathBuf>() {
        return HuCalibration::parse(&path.to_string_lossy()).map_err(to_py);
    }
    let a = as_array(obj, "hu_table", "float32")?;
    let shape = shape_of(&a)?;
    if !matches!(shape.as_slice(), [_, 2]) {
        return Err(value_err(format!(
            "hu_table: expected a name, a CSV path or an [n, 2] array of (hu, density_g_cm3), \
             got shape {shape:?}"
        )));
    }
    let v: Vec<f32> = a.call_method0("ravel")?.call_method0("tolist")?.extract()?;
    let points = v.chunks(2).map(|p| (p[0], p[1])).collect();
    Ok(HuCalibration::Table(
        HuTable::new("an array", points).map_err(to_py)?,
    ))
}

/// A bone-fraction argument: "default", the path of a CSV of `hu,bone_fraction` rows, or an
/// `[n, 2]` array of (hu, fraction) points.
fn bone_fraction_of(obj: &Bound<'_, PyAny>) -> PyResult<lfdrr::physics::BoneFraction> {
    use lfdrr::physics::BoneFraction;
    if let Ok(path) = obj.extract::<PathBuf>() {
        return BoneFraction::parse(&path.to_string_lossy()).map_err(to_py);
    }
    let points = pairs_of(obj, "bone_fraction", "(hu, fraction)")?;
    BoneFraction::new("an array", points).map_err(to_py)
}

/// The rows of an `[n, 2]` array argument (float32), or a `ValueError` naming `what` and `rows`.
fn pairs_of(obj: &Bound<'_, PyAny>, what: &str, rows: &str) -> PyResult<Vec<(f32, f32)>> {
    let a = as_array(obj, what, "float32")?;
    let shape = shape_of(&a)?;
    if !matches!(shape.as_slice(), [_, 2]) {
        return Err(value_err(format!(
            "{what}: expected a name, a CSV path or an [n, 2] array of {rows}, got shape \
             {shape:?}"
        )));
    }
    let v: Vec<f32> = a.call_method0("ravel")?.call_method0("tolist")?.extract()?;
    Ok(v.chunks(2).map(|p| (p[0], p[1])).collect())
}

/// A spectrum argument: a built-in's name ("70kvp", "120kvp"), the path of a CSV of
/// `energy_kev,fluence` rows, or an `[n, 2]` array of (energy keV, fluence).
pub(crate) fn spectrum_of(obj: &Bound<'_, PyAny>) -> PyResult<lfdrr::physics::Spectrum> {
    use lfdrr::physics::Spectrum;
    if let Ok(path) = obj.extract::<PathBuf>() {
        return Spectrum::parse(&path.to_string_lossy()).map_err(to_py);
    }
    let rows = pairs_of(obj, "spectrum", "(energy_kev, fluence)")?;
    let (e, f) = rows.iter().map(|&(e, f)| (e as f64, f as f64)).unzip();
    Spectrum::new("an array", e, f).map_err(to_py)
}

/// A `Volume` argument, or a path read as the CLI reads `--ct`.
fn volume_arg(py: Python<'_>, obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Py<Volume>> {
    if let Ok(v) = obj.cast::<Volume>() {
        return Ok(v.clone().unbind());
    }
    let path = path_of(obj, what).map_err(|_| {
        PyTypeError::new_err(format!(
            "{what}: expected an lfdrr.Volume or a path to a CT"
        ))
    })?;
    let v = py.detach(|| lfdrr::volume::load(&path)).map_err(to_py)?;
    Py::new(py, Volume::of(v))
}

/// A warning when the volume's extents (`dims` voxels along i, j, k times `spacing_mm`) look
/// like a real patient's only with the array read in the other `order`: the sign of a nibabel
/// array passed as "zyx" or a SimpleITK array passed as "xyz".
fn order_warning(dims: [usize; 3], spacing_mm: [f64; 3], order: &str) -> Option<String> {
    let extents = |d: [usize; 3]| [0, 1, 2].map(|a| d[a] as f64 * spacing_mm[a]);
    let elongation = |e: [f64; 3]| {
        let (lo, hi) = e
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
        hi / lo
    };
    let (given, other) = (extents(dims), extents([dims[2], dims[1], dims[0]]));
    let (eg, eo) = (elongation(given), elongation(other));
    if !(eg > 3.0 && eg > 2.0 * eo) {
        return None;
    }
    let mm = |e: [f64; 3]| format!("{:.0} x {:.0} x {:.0} mm", e[0], e[1], e[2]);
    let other_order = if order == "zyx" { "xyz" } else { "zyx" };
    Some(format!(
        "hu: read as order=\"{order}\" the volume spans {}, as order=\"{other_order}\" {}: \
         check `order` (SimpleITK's arrays are \"zyx\", nibabel's \"xyz\"; \
         Volume.from_sitk and Volume.from_nibabel read them with their geometry)",
        mm(given),
        mm(other)
    ))
}

#[pymethods]
impl Volume {
    /// A volume of ``hu`` (3-D, any integer or float dtype, converted to float32).
    ///
    /// ``order="zyx"``: ``hu[k, j, i]`` (SimpleITK's ``GetArrayFromImage``); ``"xyz"``:
    /// ``hu[i, j, k]`` (nibabel). ``spacing_mm``: along i, j, k. ``origin_mm``: LPS mm of the
    /// centre of voxel (0, 0, 0), the LPS origin if None. ``direction``: 3x3, its columns the
    /// LPS unit vectors of the axes i, j, k (ITK: ``np.array(img.GetDirection()).reshape(3, 3)``);
    /// identity if None. Warns (``UserWarning``) when the volume's extents look like a
    /// patient's only in the other ``order``. Raises ``ValueError`` naming a bad shape, dtype,
    /// order, NaN or non-orthonormal direction.
    #[staticmethod]
    #[pyo3(signature = (hu, spacing_mm, origin_mm=None, direction=None, order="zyx"))]
    fn from_numpy(
        py: Python<'_>,
        hu: &Bound<'_, PyAny>,
        spacing_mm: &Bound<'_, PyAny>,
        origin_mm: Option<&Bound<'_, PyAny>>,
        direction: Option<&Bound<'_, PyAny>>,
        order: &str,
    ) -> PyResult<Self> {
        let a = as_array(hu, "hu", "float32")?;
        let shape = shape_of(&a)?;
        let [s0, s1, s2] = shape.as_slice() else {
            return Err(value_err(format!(
                "hu: expected a 3-D array, got shape {shape:?}"
            )));
        };
        let a: PyReadonlyArray3<f32> = a.extract()?;
        let view = a.as_array();
        let (dims, values): ([usize; 3], Vec<f32>) = match order {
            // hu[k, j, i]: the logical order is already i fastest.
            "zyx" => ([*s2, *s1, *s0], view.iter().copied().collect()),
            // hu[i, j, k]: reversed axes give [k, j, i].
            "xyz" => (
                [*s0, *s1, *s2],
                view.reversed_axes().iter().copied().collect(),
            ),
            o => {
                return Err(value_err(format!(
                    "order: `{o}` is not \"zyx\" (hu[k, j, i]) or \"xyz\" (hu[i, j, k])"
                )))
            }
        };
        let spacing_mm = numbers_of::<3>(spacing_mm, "spacing_mm")?;
        if let Some(w) = order_warning(dims, spacing_mm, order) {
            let w = std::ffi::CString::new(w).expect("no NUL in the message");
            PyErr::warn(py, &py.get_type::<pyo3::exceptions::PyUserWarning>(), &w, 1)?;
        }
        let origin = point_of(origin_mm, "origin_mm")?.unwrap_or(DVec3::ZERO);
        let direction = match direction {
            None => DMat3::IDENTITY,
            Some(d) => {
                let d = as_array(d, "direction", "float64")?;
                let s = shape_of(&d)?;
                if s != [3, 3] {
                    return Err(value_err(format!(
                        "direction: expected a 3x3 matrix (columns = the i, j, k axes in LPS), \
                         got shape {s:?}"
                    )));
                }
                let m: PyReadonlyArray2<f64> = d.extract()?;
                let m = m.as_array();
                if m.iter().any(|v| !v.is_finite()) {
                    return Err(value_err("direction: not finite"));
                }
                let col = |c: usize| DVec3::new(m[[0, c]], m[[1, c]], m[[2, c]]);
                let dm = DMat3::from_cols(col(0), col(1), col(2));
                let orthonormal = (dm.transpose() * dm - DMat3::IDENTITY)
                    .to_cols_array()
                    .iter()
                    .all(|v| v.abs() < 1e-4);
                if !orthonormal {
                    return Err(value_err(
                        "direction: the columns must be orthonormal (unit axes at right angles)",
                    ));
                }
                dm
            }
        };
        let v = py
            .detach(|| {
                lfdrr::volume::Volume::new(dims, spacing_mm, origin, direction, values, None)
            })
            .map_err(to_py)?;
        Ok(Volume::of(v))
    }

    /// A volume of a nibabel image (``nibabel.load(path)``, any ``SpatialImage``): its scaled
    /// data read as ``hu[i, j, k]`` and its RAS affine turned to LPS, so the DRR is the one of
    /// ``read_ct(path)``. Raises ``ValueError`` for a sheared affine or a non-3-D image.
    #[staticmethod]
    fn from_nibabel(img: &Bound<'_, PyAny>) -> PyResult<Py<Volume>> {
        Self::loaded(img, "nibabel_args")
    }

    /// A volume of a SimpleITK image (``SimpleITK.ReadImage(path)``): its array, spacing,
    /// origin and direction (already LPS). Raises ``ValueError`` for a non-3-D or vector image.
    #[staticmethod]
    fn from_sitk(image: &Bound<'_, PyAny>) -> PyResult<Py<Volume>> {
        Self::loaded(image, "sitk_args")
    }

    /// A volume of an ITK image (``itk.imread(path)``): its array, spacing, origin and
    /// direction (already LPS). Raises ``ValueError`` for a non-3-D or vector image.
    #[staticmethod]
    fn from_itk(image: &Bound<'_, PyAny>) -> PyResult<Py<Volume>> {
        Self::loaded(image, "itk_args")
    }

    /// The built-in thorax phantom of ``lfdrr demo``, voxelized at ``voxel_mm`` (>= 0.5):
    /// 320 x 224 x 256 mm centred on the LPS origin.
    #[staticmethod]
    #[pyo3(signature = (voxel_mm=4.0))]
    fn phantom(py: Python<'_>, voxel_mm: f64) -> PyResult<Self> {
        if !(voxel_mm.is_finite() && voxel_mm >= 0.5) {
            return Err(value_err(format!("voxel_mm: {voxel_mm} must be >= 0.5")));
        }
        let dims = [
            (320.0 / voxel_mm).round() as usize,
            (224.0 / voxel_mm).round() as usize,
            (256.0 / voxel_mm).round() as usize,
        ];
        let v = py
            .detach(|| lfdrr::volume::phantom::Phantom::thorax().voxelize(dims, [voxel_mm; 3], 2))
            .map_err(to_py)?;
        Ok(Volume::of(v))
    }

    /// A float32 copy of the HU: ``[nz, ny, nx]`` for "zyx", ``[nx, ny, nz]`` for "xyz".
    #[pyo3(signature = (order="zyx"))]
    fn to_numpy<'py>(&self, py: Python<'py>, order: &str) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let [nx, ny, nz] = self.inner.dims;
        let values = self.inner.hu.clone();
        let a = match order {
            "zyx" => Array3::from_shape_vec((nz, ny, nx), values),
            "xyz" => Array3::from_shape_vec((nx, ny, nz).f(), values),
            o => return Err(value_err(format!("order: `{o}` is not \"zyx\" or \"xyz\""))),
        }
        .map_err(|e| PyRuntimeError::new_err(format!("volume shape: {e}")))?;
        Ok(a.into_pyarray(py))
    }

    /// Voxels along i, j, k: ``(nx, ny, nz)`` (ITK's ``GetSize``; ``to_numpy()`` is
    /// ``[nz, ny, nx]``).
    #[getter]
    fn shape(&self) -> (usize, usize, usize) {
        let d = self.inner.dims;
        (d[0], d[1], d[2])
    }

    /// Voxel spacing along i, j, k, mm.
    #[getter]
    fn spacing_mm(&self) -> (f64, f64, f64) {
        let s = self.inner.spacing_mm;
        (s[0], s[1], s[2])
    }

    /// LPS mm of the centre of voxel (0, 0, 0).
    #[getter]
    fn origin_mm(&self) -> (f64, f64, f64) {
        let o = self.inner.world_from_voxel.w_axis;
        (o.x, o.y, o.z)
    }

    /// 3x3 float64: its columns are the LPS unit vectors of the voxel axes i, j, k.
    #[getter]
    fn direction<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let m = self.inner.world_from_voxel;
        let s = self.inner.spacing_mm;
        let cols = [m.x_axis / s[0], m.y_axis / s[1], m.z_axis / s[2]];
        Array2::from_shape_fn((3, 3), |(r, c)| cols[c][r]).into_pyarray(py)
    }

    /// LPS mm of the centre of the voxel box (the default isocenter).
    #[getter]
    fn center_mm(&self) -> (f64, f64, f64) {
        let c = self.inner.center_mm();
        (c.x, c.y, c.z)
    }

    /// The file it was read from, if any.
    #[getter]
    fn source(&self) -> Option<PathBuf> {
        self.inner.source.clone()
    }

    /// This CT under another HU calibration (the voxels and geometry shared): ``hu_table`` a
    /// built-in table's name ("water": (1 + HU/1000)+, the default; "bilinear":
    /// water-equivalent up to 0 HU, 0.6 times as steep above, clamped at 3071 HU), the path of a
    /// CSV of ``hu,density_g_cm3`` rows, or an ``[n, 2]`` array of (hu, density) points
    /// (piecewise linear, clamped at its ends). A light field records it and refuses a CT
    /// under another.
    fn with_hu_table(&self, hu_table: &Bound<'_, PyAny>) -> PyResult<Self> {
        let calibration = calibration_of(hu_table)?;
        Ok(self.changed(|v| v.with_calibration(calibration)))
    }

    /// The HU calibration's name: "water", "bilinear" or the table's file.
    #[getter]
    fn hu_table(&self) -> String {
        self.inner.calibration.name().to_string()
    }

    /// This CT with another split of its density into water and bone, for DRRs at an
    /// ``energy_kev`` or of a ``spectrum``: ``bone_fraction`` "default" (0 up to 100 HU, rising
    /// linearly to 1 at 1000 HU), the path of a CSV of ``hu,bone_fraction`` rows, or an
    /// ``[n, 2]`` array of (hu, fraction) points (piecewise linear, clamped at its ends).
    fn with_bone_fraction(&self, bone_fraction: &Bound<'_, PyAny>) -> PyResult<Self> {
        let f = bone_fraction_of(bone_fraction)?;
        Ok(self.changed(|v| v.with_bone_fraction(f)))
    }

    /// The bone-fraction curve's name: "default", the table's file, or "an array".
    #[getter]
    fn bone_fraction(&self) -> String {
        self.inner.bone_fraction.table.name.clone()
    }

    /// The content hash a light field baked from this CT records.
    fn content_hash(&self, py: Python<'_>) -> String {
        let v = self.inner.clone();
        py.detach(move || v.content_hash())
    }

    fn __repr__(&self) -> String {
        let v = &self.inner;
        format!(
            "lfdrr.Volume(shape={:?}, spacing_mm={:?}, origin_mm={:?}{})",
            self.shape(),
            self.spacing_mm(),
            self.origin_mm(),
            v.source
                .as_ref()
                .map(|p| format!(", source={:?}", p.display().to_string()))
                .unwrap_or_default()
        )
    }
}

/// Reads a CT: NIfTI (.nii, .nii.gz), MetaImage (.mha, .mhd) or a DICOM series directory,
/// under the HU calibration ``hu_table`` (as ``Volume.with_hu_table``; None: "water").
///
/// Raises ``FileNotFoundError``, or ``FormatError`` naming the file and the problem.
#[pyfunction]
#[pyo3(signature = (path, hu_table=None))]
fn read_ct(py: Python<'_>, path: PathBuf, hu_table: Option<&Bound<'_, PyAny>>) -> PyResult<Volume> {
    let calibration = hu_table
        .map(calibration_of)
        .transpose()?
        .unwrap_or_default();
    let v = py.detach(|| lfdrr::volume::load(&path)).map_err(to_py)?;
    Ok(Volume::of(v.with_calibration(calibration)))
}

// ---------------------------------------------------------------------------------------------
// Geometry.

/// The imaging geometry, as the CLI's flags (IEC 61217 beam frame, mm and degrees).
///
/// ``None`` means the default: for a CT, SAD 1000 mm, gantry 0 deg and the volume's centre;
/// for a light field, the field's own source distance, gantry and isocenter (giving any of the
/// three asks for another geometry, whose poses the field must still cover). ``pixels``:
/// ``(cols, rows)`` or one number (default 512); ``field_mm``: the detector's field at the
/// isocenter plane ``(x, y)`` or one number (default 200 mm), ignored when ``pitch_mm`` (pixel
/// pitch at the detector) is given; ``principal_offset_mm``: the principal point off the
/// detector centre, along the image's right and up axes (default none). Checked as the CLI
/// checks its flags (``ValueError``). Read-only once made.
#[pyclass(frozen, module = "lfdrr")]
#[derive(Clone, Debug, Default)]
struct Geometry {
    spec: GeometrySpec,
}

/// `repr(v)`: Python's spelling (`None`, `900.0`, `(512, 512)`).
fn py_repr(v: &Bound<'_, PyAny>) -> PyResult<String> {
    v.repr()?.extract()
}

fn pair_tuple(v: [f64; 2]) -> (f64, f64) {
    (v[0], v[1])
}

#[pymethods]
impl Geometry {
    #[new]
    #[pyo3(signature = (sad_mm=None, sid_mm=1600.0, pixels=None,
        field_mm=None, pitch_mm=None, principal_offset_mm=None, gantry_deg=None,
        isocenter_mm=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        sad_mm: Option<f64>,
        sid_mm: f64,
        pixels: Option<&Bound<'_, PyAny>>,
        field_mm: Option<&Bound<'_, PyAny>>,
        pitch_mm: Option<&Bound<'_, PyAny>>,
        principal_offset_mm: Option<&Bound<'_, PyAny>>,
        gantry_deg: Option<f64>,
        isocenter_mm: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let spec = GeometrySpec {
            sad_mm,
            sid_mm: Some(sid_mm),
            pixels: pixels.map(|p| pair_of(p, "pixels")).transpose()?,
            field_mm: field_mm.map(|f| pair_of(f, "field_mm")).transpose()?,
            pitch_mm: pitch_mm.map(|p| pair_of(p, "pitch_mm")).transpose()?,
            principal_offset_mm: principal_offset_mm
                .map(|o| numbers_of::<2>(o, "principal_offset_mm"))
                .transpose()?,
            gantry_deg,
            isocenter_mm: isocenter_mm
                .map(|o| numbers_of::<3>(o, "isocenter_mm"))
                .transpose()?,
            plan_beam: None,
        };
        // Everything the geometry can check without a volume or a field, now.
        spec.build(DVec3::ZERO, 0.0, lfdrr::geometry::SAD_DEFAULT_MM)
            .map_err(to_py)?;
        Ok(Geometry { spec })
    }

    /// The geometry of ``beam`` (BeamNumber or BeamName) of the DICOM RT Plan ``plan``: its
    /// SAD, gantry angle and isocenter (first control point), with the detector given here.
    /// With ``ct`` (a DICOM series directory) the plan's FrameOfReferenceUID must be the CT's;
    /// couch or table-top rotations and patient positions other than HFS raise ``ValueError``
    /// naming the attribute (as ``lfdrr render --plan --beam``). A light field rendered with it
    /// must have been baked in the beam's frame.
    #[staticmethod]
    #[pyo3(signature = (plan, beam, ct=None, sid_mm=1600.0,
        pixels=None, field_mm=None, pitch_mm=None, principal_offset_mm=None))]
    #[allow(clippy::too_many_arguments)]
    fn from_plan(
        plan: std::path::PathBuf,
        beam: &Bound<'_, PyAny>,
        ct: Option<std::path::PathBuf>,
        sid_mm: f64,
        pixels: Option<&Bound<'_, PyAny>>,
        field_mm: Option<&Bound<'_, PyAny>>,
        pitch_mm: Option<&Bound<'_, PyAny>>,
        principal_offset_mm: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let beam: String = match beam.extract::<i64>() {
            Ok(n) => n.to_string(),
            Err(_) => beam
                .extract::<String>()
                .map_err(|_| value_err("beam: a BeamNumber (int) or a BeamName (str)"))?,
        };
        let b = lfdrr::clinical::plan::read_plan_beam(&plan, &beam).map_err(to_py)?;
        let refs = match &ct {
            Some(p) => lfdrr::clinical::ct_refs(p).map_err(to_py)?,
            None => None,
        };
        b.check_ct(refs.as_ref()).map_err(to_py)?;
        let g = Self::new(
            None,
            sid_mm,
            pixels,
            field_mm,
            pitch_mm,
            principal_offset_mm,
            None,
            None,
        )?;
        let spec = g.spec.with_plan(b);
        spec.build(DVec3::ZERO, 0.0, lfdrr::geometry::SAD_DEFAULT_MM)
            .map_err(to_py)?;
        Ok(Geometry { spec })
    }

    /// The geometry and pose (``[6]``) that see a CT as a pinhole camera does, ray for ray: the
    /// source at the camera's origin, ``+z`` toward the detector (the plane ``z = sdd_mm``),
    /// ``+x`` along the image's columns and ``+y`` down its rows; ``lps_from_camera`` (4x4)
    /// places the camera in the CT's LPS millimetres. ``principal_point_mm``: nanodrr's
    /// ``(x0, y0)``, the principal point's offset from the detector's centre. The isocenter is
    /// the point of the camera's axis nearest ``near_mm`` (e.g. the CT's ``center_mm``), and the
    /// beam frame the one of ``gantry_deg``; the camera's placement becomes the pose.
    /// ``lfdrr.cameras`` converts intrinsic matrices and RAS placements (nanodrr, DiffDRR).
    #[staticmethod]
    #[pyo3(signature = (lps_from_camera, sdd_mm, pixels, pitch_mm, near_mm,
        principal_point_mm=None, gantry_deg=0.0))]
    #[allow(clippy::too_many_arguments)]
    fn from_camera<'py>(
        py: Python<'py>,
        lps_from_camera: &Bound<'py, PyAny>,
        sdd_mm: f64,
        pixels: &Bound<'py, PyAny>,
        pitch_mm: &Bound<'py, PyAny>,
        near_mm: &Bound<'py, PyAny>,
        principal_point_mm: Option<&Bound<'py, PyAny>>,
        gantry_deg: f64,
    ) -> PyResult<(Geometry, Bound<'py, PyAny>)> {
        let m = numbers_of::<16>(lps_from_camera, "lps_from_camera")?;
        // Row-major 4x4 as numpy holds it.
        let lps_from_camera = DMat4::from_cols_array(&m).transpose();
        let [cols, rows] = pair_of(pixels, "pixels")?;
        let counts = GeometrySpec {
            pixels: Some([cols, rows]),
            ..GeometrySpec::default()
        }
        .pixel_counts()
        .map_err(to_py)?;
        let camera = lfdrr::geometry::PinholeCamera {
            lps_from_camera,
            sdd_mm,
            cols: counts[0],
            rows: counts[1],
            pitch_mm: pair_of(pitch_mm, "pitch_mm")?,
            principal_point_mm: principal_point_mm
                .map(|p| numbers_of::<2>(p, "principal_point_mm"))
                .transpose()?
                .unwrap_or([0.0; 2]),
        };
        let near = finite3(numbers_of::<3>(near_mm, "near_mm")?, "near_mm")?;
        let (geo, pose) = camera.to_beam(near, gantry_deg).map_err(to_py)?;
        let d = &geo.detector;
        let spec = GeometrySpec {
            sad_mm: Some(geo.sad_mm),
            sid_mm: Some(geo.sid_mm),
            pixels: Some([d.cols as f64, d.rows as f64]),
            field_mm: None,
            pitch_mm: Some(d.pitch_mm),
            principal_offset_mm: Some(d.principal_offset_mm),
            gantry_deg: Some(geo.gantry_deg),
            isocenter_mm: Some(geo.isocenter_mm.to_array()),
            plan_beam: None,
        };
        let pose = numpy::PyArray1::from_slice(py, &pose.to_array()).into_any();
        Ok((Geometry { spec }, pose))
    }

    /// The pinhole camera of this geometry with the patient moved by ``pose`` (default none):
    /// a dict of ``lps_from_camera`` (4x4 float64), ``sdd_mm``, ``pixels`` ``(cols, rows)``,
    /// ``pitch_mm`` and ``principal_point_mm``, as ``from_camera`` takes them. Needs the
    /// isocenter (``isocenter_mm``, or a plan's), since the default one is the CT's centre.
    #[pyo3(signature = (pose=None))]
    fn to_camera<'py>(
        &self,
        py: Python<'py>,
        pose: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        if self.spec.named_source().2.is_none() {
            return Err(value_err(
                "isocenter_mm: to_camera needs the isocenter (the default one is the CT's centre)",
            ));
        }
        let pose = match pose {
            Some(p) => {
                let p = poses_of(p)?;
                if p.len() != 1 {
                    return Err(value_err("pose: one pose [6]"));
                }
                p[0]
            }
            None => Pose::IDENTITY,
        };
        let geo = self
            .spec
            .build(DVec3::ZERO, 0.0, lfdrr::geometry::SAD_DEFAULT_MM)
            .map_err(to_py)?;
        let c = lfdrr::geometry::PinholeCamera::of_beam(&geo, &pose);
        let m = c.lps_from_camera.transpose().to_cols_array();
        let out = PyDict::new(py);
        let matrix = Array2::from_shape_vec((4, 4), m.to_vec())
            .map_err(|e| PyRuntimeError::new_err(format!("camera matrix: {e}")))?;
        out.set_item("lps_from_camera", matrix.into_pyarray(py))?;
        out.set_item("sdd_mm", c.sdd_mm)?;
        out.set_item("pixels", (c.cols, c.rows))?;
        out.set_item("pitch_mm", pair_tuple(c.pitch_mm))?;
        out.set_item("principal_point_mm", pair_tuple(c.principal_point_mm))?;
        Ok(out)
    }

    /// Source-to-isocenter distance, mm (``None``: the default, or the light field's).
    #[getter]
    fn sad_mm(&self) -> Option<f64> {
        self.spec.named_source().0
    }

    /// Source-to-detector distance, mm.
    #[getter]
    fn sid_mm(&self) -> f64 {
        self.spec.sid_mm.unwrap_or(lfdrr::geometry::SID_DEFAULT_MM)
    }

    /// Detector pixels ``(cols, rows)``.
    #[getter]
    fn pixels(&self) -> (u32, u32) {
        let [c, r] = self.spec.pixel_counts().unwrap_or([0, 0]);
        (c, r)
    }

    /// Field covered at the isocenter plane ``(x, y)``, mm.
    #[getter]
    fn field_mm(&self) -> (f64, f64) {
        pair_tuple(
            self.spec
                .field_mm
                .unwrap_or([lfdrr::geometry::FIELD_DEFAULT_MM; 2]),
        )
    }

    /// Pixel pitch at the detector ``(x, y)``, mm, when given (it overrides the field).
    #[getter]
    fn pitch_mm(&self) -> Option<(f64, f64)> {
        self.spec.pitch_mm.map(pair_tuple)
    }

    /// Principal-point offset at the detector ``(x, y)``, mm.
    #[getter]
    fn principal_offset_mm(&self) -> (f64, f64) {
        pair_tuple(self.spec.principal_offset_mm.unwrap_or([0.0; 2]))
    }

    /// Gantry angle, degrees (``None``: 0, or the light field's).
    #[getter]
    fn gantry_deg(&self) -> Option<f64> {
        self.spec.named_source().1
    }

    /// Isocenter, LPS mm (``None``: the volume's centre, or the light field's).
    #[getter]
    fn isocenter_mm(&self) -> Option<(f64, f64, f64)> {
        self.spec.named_source().2.map(|[x, y, z]| (x, y, z))
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!(
            "lfdrr.Geometry(sad_mm={}, sid_mm={}, pixels={}, field_mm={}, pitch_mm={}, \
             principal_offset_mm={}, gantry_deg={}, isocenter_mm={})",
            py_repr(self.sad_mm().into_pyobject(py)?.as_any())?,
            py_repr(self.sid_mm().into_pyobject(py)?.as_any())?,
            py_repr(self.pixels().into_pyobject(py)?.as_any())?,
            py_repr(self.field_mm().into_pyobject(py)?.as_any())?,
            py_repr(self.pitch_mm().into_pyobject(py)?.as_any())?,
            py_repr(self.principal_offset_mm().into_pyobject(py)?.as_any())?,
            py_repr(self.gantry_deg().into_pyobject(py)?.as_any())?,
            py_repr(self.isocenter_mm().into_pyobject(py)?.as_any())?,
        ))
    }
}

/// The library's render request of a call's arguments (checked by the library).
fn render_request(
    geometry: Option<&Bound<'_, Geometry>>,
    poses: &Bound<'_, PyAny>,
    quantity: &str,
    mu_water: f64,
    fallback: Fallback,
) -> PyResult<RenderRequest> {
    Ok(RenderRequest {
        geometry: geometry_arg(geometry),
        poses: pose_arrays_of(poses)?,
        quantity: quantity_of(quantity)?,
        mu_water,
        fallback,
        ..RenderRequest::default()
    })
}

/// The beam arguments of a render (checked by the library with the rest of the request).
fn with_beam(
    mut request: RenderRequest,
    energy_kev: Option<f64>,
    spectrum: Option<&Bound<'_, PyAny>>,
    detector: Option<&str>,
) -> PyResult<RenderRequest> {
    request.energy_kev = energy_kev;
    request.spectrum = spectrum.map(spectrum_of).transpose()?;
    request.detector = detector
        .map(|d| d.parse::<lfdrr::physics::DetectorResponse>())
        .transpose()
        .map_err(to_py)?;
    Ok(request)
}

fn geometry_arg(g: Option<&Bound<'_, Geometry>>) -> GeometrySpec {
    g.map(|g| g.get().spec.clone()).unwrap_or_default()
}

// ---------------------------------------------------------------------------------------------
// CT renders.

/// DRRs of a CT at ``poses``: float32 ``[n, rows, cols]``, row 0 at the top.
///
/// ``method``: "raymarch" (GPU, trilinear, ``step_vox`` voxels) or "exact" (CPU Siddon, the
/// reference). ``quantity``: "line-integral" (mu_water * WEPL), "wepl" (mm) or "intensity"
/// (exp(-mu_water * WEPL)); ``mu_water`` in 1/mm. Bitwise the DRRs of ``lfdrr render``.
/// ``energy_kev`` (1-150) renders a monoenergetic DRR and ``spectrum`` (a built-in name
/// "70kvp" / "120kvp", a CSV path of ``energy_kev,fluence`` rows or an ``[n, 2]`` array) a
/// polychromatic one, through water and bone (``Volume.with_bone_fraction``), seen by a
/// ``detector`` "energy-integrating" (the default) or "photon-counting"; their quantity is
/// "line-integral" (-ln(I/I0), beam hardening included) or "intensity" (I/I0).
/// ``array``: "numpy" (an ndarray) or "torch" (a CPU ``torch.Tensor`` sharing its memory;
/// PyTorch is imported only then). An output too large to allocate raises ``MemoryError``;
/// Ctrl-C raises ``KeyboardInterrupt`` within one batch of poses.
#[pyfunction]
#[pyo3(signature = (volume, poses, geometry=None, method="raymarch", step_vox=0.5, quantity="line-integral", mu_water=0.02, energy_kev=None, spectrum=None, detector=None, array="numpy"))]
#[allow(clippy::too_many_arguments)]
fn render<'py>(
    py: Python<'py>,
    volume: &Bound<'py, PyAny>,
    poses: &Bound<'py, PyAny>,
    geometry: Option<&Bound<'py, Geometry>>,
    method: &str,
    step_vox: f32,
    quantity: &str,
    mu_water: f64,
    energy_kev: Option<f64>,
    spectrum: Option<&Bound<'py, PyAny>>,
    detector: Option<&str>,
    array: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let request = render_request(geometry, poses, quantity, mu_water, Fallback::Refuse)?;
    let request = with_beam(request, energy_kev, spectrum, detector)?;
    request.validate(&Limits::default()).map_err(to_py)?;
    if !matches!(method, "raymarch" | "exact") {
        return Err(value_err(format!(
            "method: `{method}` is not \"raymarch\" (GPU) or \"exact\" (CPU Siddon)"
        )));
    }
    let vol = volume_arg(py, volume, "volume")?;
    let vol = vol.get();
    let CheckedRender {
        geo,
        poses,
        quantity,
        beam,
        ..
    } = request
        .for_volume(&vol.inner, &Limits::default())
        .map_err(to_py)?;
    let parts = DensityPart::for_beam(&beam);
    let map = py.detach(|| vol.beam_map(&beam));
    let exact: Option<Vec<ExactRenderer>> = (method == "exact").then(|| {
        (parts.iter())
            .map(|&p| ExactRenderer::of_part(&vol.inner, p))
            .collect()
    });
    let images = render_chunked(py, geo.detector.len(), &poses, |chunk| {
        let fans: Vec<_> = chunk.iter().map(|p| geo.ray_fan(p)).collect();
        let lengths = parts
            .iter()
            .enumerate()
            .map(|(k, &part)| {
                if let Some(r) = &exact {
                    return Ok(fans.iter().flat_map(|f| r[k].render(f)).collect());
                }
                let ctx = gpu()?;
                let march = raymarcher(ctx)?;
                let gv = vol.uploaded(ctx, part)?;
                let params: Vec<_> = fans
                    .iter()
                    .map(|f| FanParams::new(&gv.voxel_from_world, f))
                    .collect();
                march.render(
                    &ctx.device,
                    &ctx.queue,
                    &gv,
                    &params,
                    [geo.detector.cols, geo.detector.rows],
                    step_vox,
                )
            })
            .collect::<lfdrr::Result<Vec<_>>>()?;
        lfdrr::render::materials::to_quantity(&map, quantity, lengths)
    })?;
    let images = images_array(py, images, poses.len(), &geo.detector)?;
    as_requested(images, array)
}

/// A material argument: "water" or "bone".
fn material_of(name: &str) -> PyResult<lfdrr::physics::Material> {
    name.parse().map_err(to_py)
}

/// Mass attenuation coefficients (cm²/g) of ``material`` ("water" or "bone", ICRU-44
/// cortical bone) at ``energy_kev`` (1-150 keV; clamped beyond): the NIST tables (Hubbell &
/// Seltzer, SRD 126) lfdrr renders with, interpolated log-log.
#[pyfunction]
fn mass_attenuation<'py>(
    py: Python<'py>,
    material: &str,
    energy_kev: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let m = material_of(material)?;
    let np = py.import("numpy")?;
    let e = np.call_method1("asarray", (energy_kev, "float64"))?;
    let flat: Vec<f64> = e.call_method0("ravel")?.call_method0("tolist")?.extract()?;
    let mu: Vec<f64> = flat.iter().map(|&x| m.mass_attenuation(x)).collect();
    np.call_method1("asarray", (mu,))?
        .call_method1("reshape", (e.getattr("shape")?,))
}

/// The NIST table of ``material`` as lfdrr holds it: ``[n, 2]`` of (energy keV, mu/rho
/// cm²/g), 1-150 keV, an absorption edge's energy listed twice (below, then above it).
#[pyfunction]
fn attenuation_table<'py>(py: Python<'py>, material: &str) -> PyResult<Bound<'py, PyAny>> {
    let m = material_of(material)?;
    let rows: Vec<[f64; 2]> = m.table().iter().map(|&(e, mu)| [e, mu]).collect();
    py.import("numpy")?.call_method1("asarray", (rows,))
}

// ---------------------------------------------------------------------------------------------
// Light fields.

/// A baked light field (the Zarr store of ``lfdrr bake``), resident where it is rendered: on
/// the device (GPU renderer) or in host memory (CPU renderer).
#[pyclass(frozen, module = "lfdrr")]
struct LightField {
    session: FieldSession,
    path: PathBuf,
    /// eps1 over random valid rays of its space (the service's `X-Error-Estimate` header).
    error_estimate: lfdrr::lightfield::field::Eps1Estimate,
    /// Seconds of the last render inside the library (for the overhead bench).
    last_render_seconds: AtomicU64,
}

#[pymethods]
impl LightField {
    /// Opens a field for the renderer ``device`` chooses, as ``lfdrr render --device``:
    /// "auto" (the native CPU renderer when the GPU adapter is itself a CPU, e.g. lavapipe,
    /// the GPU renderer otherwise), "gpu" (uploaded, WGSL) or "cpu" (host memory; bitwise the
    /// GPU renderer's CPU twin). With ``ct``, checks it was baked from that CT (by content hash)
    /// and keeps the CT for ``fallback="raymarch"`` (ray-marched on the GPU adapter).
    #[staticmethod]
    #[pyo3(signature = (path, ct=None, device="auto"))]
    fn open(
        py: Python<'_>,
        path: PathBuf,
        ct: Option<&Bound<'_, PyAny>>,
        device: &str,
    ) -> PyResult<Self> {
        let choice: DeviceChoice = device.parse().map_err(to_py)?;
        if !lfdrr::lightfield::store::exists(&path).map_err(to_py)? {
            return Err(PyFileNotFoundError::new_err(format!(
                "{}: no such light field (bake one with lfdrr.bake)",
                path.display()
            )));
        }
        let ct = ct.map(|c| volume_arg(py, c, "ct")).transpose()?;
        let (session, error_estimate) = py
            .detach(|| {
                let ctx = gpu()?;
                let vol = ct.as_ref().map(|c| c.get().inner.as_ref());
                // Checked against the CT here, so the session does not hash it again.
                let field = AnyField::open(&path, vol)?;
                let estimate = lfdrr::lightfield::field::eps1_estimate(&field);
                let session = FieldSession::of_checked_field(
                    &ctx.device,
                    &ctx.queue,
                    field,
                    vol,
                    renderers(),
                    choice,
                )?;
                Ok((session, estimate))
            })
            .map_err(to_py)?;
        Ok(LightField {
            session,
            path,
            error_estimate,
            last_render_seconds: AtomicU64::new(0),
        })
    }

    /// DRRs at ``poses``: float32 ``[n, rows, cols]``. A pose outside the projection space
    /// raises ``OutOfSpaceError`` naming the bound (``fallback="refuse"``, or ``"none"``), or
    /// with ``fallback="raymarch"`` (opened with ``ct=``) is ray-marched through the CT;
    /// ``contains(poses)`` says which poses it covers. ``energy_kev``, ``spectrum`` and
    /// ``detector``: as ``lfdrr.render``'s, for a field baked with ``materials="water,bone"``
    /// (a field of one material raises ``ValueError``). ``array``: as ``lfdrr.render``'s.
    #[pyo3(signature = (poses, geometry=None, quantity="line-integral", mu_water=0.02, fallback="refuse", energy_kev=None, spectrum=None, detector=None, array="numpy"))]
    #[allow(clippy::too_many_arguments)]
    fn render<'py>(
        &self,
        py: Python<'py>,
        poses: &Bound<'py, PyAny>,
        geometry: Option<&Bound<'py, Geometry>>,
        quantity: &str,
        mu_water: f64,
        fallback: &str,
        energy_kev: Option<f64>,
        spectrum: Option<&Bound<'py, PyAny>>,
        detector: Option<&str>,
        array: &str,
    ) -> PyResult<Bound<'py, PyAny>> {
        let fallback = fallback.parse().map_err(to_py)?;
        let request = render_request(geometry, poses, quantity, mu_water, fallback)?;
        let request = with_beam(request, energy_kev, spectrum, detector)?;
        let CheckedRender {
            geo,
            poses,
            quantity,
            fallback,
            beam,
            ..
        } = request
            .for_field(
                &self.session.meta,
                self.session.has_ct(),
                &Limits::default(),
            )
            .map_err(to_py)?;
        let seconds = AtomicU64::new(0f64.to_bits());
        let map = py.detach(|| self.session.beam_map(&beam));
        let images = render_chunked(py, geo.detector.len(), &poses, |chunk| {
            let ctx = gpu()?;
            let t = Instant::now();
            let (images, _) = self.session.render_beam(
                &ctx.device,
                &ctx.queue,
                &geo,
                chunk,
                fallback,
                &map,
                quantity,
            )?;
            let s = f64::from_bits(seconds.load(Ordering::Relaxed)) + t.elapsed().as_secs_f64();
            seconds.store(s.to_bits(), Ordering::Relaxed);
            Ok(images)
        })?;
        let seconds = f64::from_bits(seconds.into_inner());
        self.last_render_seconds
            .store(seconds.to_bits(), Ordering::Relaxed);
        let images = images_array(py, images, poses.len(), &geo.detector)?;
        as_requested(images, array)
    }

    /// Whether the field covers ``pose`` with ``geometry`` (the field's by default): a bool
    /// for one pose ([6]), a bool array ``[n]`` for ``[n, 6]`` poses (render
    /// ``poses[lf.contains(poses)]`` to leave out the ones it does not cover).
    #[pyo3(signature = (pose, geometry=None))]
    fn contains<'py>(
        &self,
        py: Python<'py>,
        pose: &Bound<'py, PyAny>,
        geometry: Option<&Bound<'py, Geometry>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let one = shape_of(&as_array(pose, "poses", "float64")?)?.len() == 1;
        let poses = poses_of(pose)?;
        let m = &self.session.meta;
        let geo = geometry_arg(geometry).for_field(m).map_err(to_py)?;
        let covered = poses
            .iter()
            .map(|p| match check_request_in(&m.space, &m.frame, &geo, p) {
                Ok(()) => Ok(true),
                Err(lfdrr::Error::OutsideSpace(_)) => Ok(false),
                Err(e) => Err(to_py(e)),
            })
            .collect::<PyResult<Vec<bool>>>()?;
        if one {
            return Ok(pyo3::types::PyBool::new(py, covered[0])
                .to_owned()
                .into_any());
        }
        Ok(covered.into_pyarray(py).into_any())
    }

    /// What the store records (parameterization, space, frame, CT, bake, the layout's planes
    /// or steps, sample type), with ``device`` ("gpu" or "cpu": where it renders), ``renderer``,
    /// ``bytes_on_disk``, ``device_bytes``, ``host_bytes``, ``total_samples``, ``has_ct`` and
    /// ``error_estimate``: eps1 over random valid rays, a dict of ``eps1_mean_dev_mm``,
    /// ``eps1_p99_dev_mm`` (floats, mm) and ``rays`` (int); a field of two materials also has
    /// ``materials`` (its ``channels``, ["total", "bone"], and the ``bone_fraction`` digest).
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let s = &self.session;
        let mut v = serde_json::to_value(&s.meta)
            .map_err(|e| PyRuntimeError::new_err(format!("field metadata: {e}")))?;
        if let (Some(obj), Some(layout)) = (v.as_object_mut(), s.layout_attributes.as_object()) {
            for (k, val) in layout {
                obj.entry(k.clone()).or_insert(val.clone());
            }
            obj.insert("path".into(), self.path.display().to_string().into());
            obj.insert("bytes_on_disk".into(), s.bytes_on_disk.into());
            obj.insert("device_bytes".into(), s.device_bytes().into());
            obj.insert("host_bytes".into(), s.host_bytes().into());
            let (device, renderer) = match s.render_device() {
                RenderDevice::Gpu => ("gpu", RenderDevice::Gpu.describe()),
                RenderDevice::Cpu => ("cpu", RenderDevice::Cpu.describe()),
            };
            obj.insert("device".into(), device.into());
            obj.insert("renderer".into(), renderer.into());
            obj.insert("total_samples".into(), s.total_samples.into());
            obj.insert("has_ct".into(), s.has_ct().into());
            obj.insert(
                "error_estimate".into(),
                serde_json::to_value(self.error_estimate).expect("numbers serialize"),
            );
        }
        py.import("json")?.call_method1("loads", (v.to_string(),))
    }

    /// The store it was opened from: a path, or the ``s3://bucket/key`` URL as a ``str``
    /// (pathlib would fold its ``//``).
    #[getter]
    fn path<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        // An s3:// URL stays a str: pathlib would fold its `//`.
        match self.path.to_str() {
            Some(url) if lfdrr::lightfield::store::is_object_url(&self.path) => {
                Ok(url.into_pyobject(py)?.into_any())
            }
            _ => Ok(self.path.clone().into_pyobject(py)?.into_any()),
        }
    }

    /// Seconds the last ``render`` spent in the library (rendering, and the readback on the
    /// GPU).
    #[getter]
    fn last_render_seconds(&self) -> f64 {
        f64::from_bits(self.last_render_seconds.load(Ordering::Relaxed))
    }

    fn __repr__(&self) -> String {
        format!(
            "lfdrr.LightField({:?}, parameterization={:?}, samples={})",
            self.path.display().to_string(),
            self.session.meta.parameterization,
            self.session.total_samples
        )
    }
}

/// `budget`: bytes as a number or a size such as `"128MiB"`.
fn budget_of(obj: &Bound<'_, PyAny>) -> PyResult<u64> {
    if let Ok(n) = obj.extract::<u64>() {
        if n == 0 {
            return Err(value_err("budget: must be > 0 bytes"));
        }
        return Ok(n);
    }
    let s: String = obj
        .extract()
        .map_err(|_| PyTypeError::new_err("budget: bytes (int) or a size such as \"128MiB\""))?;
    lfdrr::lightfield::plan::parse_bytes(&s).map_err(to_py)
}

/// A bar on stderr for `bake(progress=True)` when stderr is a terminal.
fn bake_progress(show: bool) -> lfbake::Progress {
    use lfbake::BakeEvent as E;
    if !(show && std::io::stderr().is_terminal()) {
        return lfbake::Progress::default();
    }
    let style = indicatif::ProgressStyle::with_template(
        "lfdrr.bake [{bar:40}] {percent}% of {human_len} rays, {per_sec}, ETA {eta}",
    );
    let bar = indicatif::ProgressBar::new(0).with_style(style.expect("valid template"));
    lfbake::Progress::new(move |e| match e {
        E::Start { samples } => bar.set_length(samples),
        E::Advance { samples } => bar.inc(samples),
        E::Finish { completed } if completed => bar.finish_and_clear(),
        E::Finish { .. } => bar.abandon(),
    })
}

/// Plans (eps1 under ``budget``: bytes or a size such as "128MiB", default 128 MiB) and bakes
/// a light field of ``ct`` into the Zarr store ``out``, as ``lfdrr bake``. ``space``:
/// "reference", "quality-test" or a TOML file; ``param``: "2pp", "dpp" or "dpp-equal-area";
/// ``sample``: "f32", "f16" or "u16". ``mode``: what to do with a field already at ``out``:
/// "create" refuses it (``FormatError``), "resume" keeps it when its settings are these (and
/// refuses it otherwise, naming what differs), "overwrite" replaces it; each continues an
/// interrupted bake of the same settings. ``overwrite=True`` is the deprecated spelling of
/// ``mode="overwrite"``. ``step_vox``: the baker's ray-march step in voxels; ``None`` chooses
/// it as ``lfdrr bake --step auto`` does (half the lattice's finest step, 0.5 to 2 voxels). A
/// progress bar is drawn on a terminal only; Ctrl-C stops the bake within one block, leaving it
/// to resume. ``materials="water,bone"`` also stores the bone part's path lengths (by the
/// CT's ``Volume.with_bone_fraction`` curve; twice the samples and the bake time), so that
/// ``LightField.render`` takes an ``energy_kev`` or a ``spectrum``. ``block_samples``: rays
/// per block (one store chunk, one GPU dispatch). Returns the field opened with ``ct``.
///
/// ``shard=(i, n)`` (or ``"i/n"``, 1-based) bakes only share ``i`` of ``n`` of the blocks into
/// ``out`` (``lfdrr bake --shard``): shards of one bake, given the same settings, may run at
/// once in any processes or machines sharing ``out``; the first creates the store, a shard of
/// other settings is refused naming what differs, a killed one run again resumes. A shard
/// returns ``None``; ``finish_bake(out)`` finishes the store once all are done
/// (``lfdrr.distributed.bake`` runs the shards on a Dask cluster).
#[pyfunction]
#[pyo3(signature = (ct, out, space="reference", budget=None, param="2pp", sample="f16",
    gantry_deg=0.0, isocenter_mm=None, progress=true, mode="create", step_vox=None,
    overwrite=None, materials="water", shard=None, block_samples=4194304))]
#[allow(clippy::too_many_arguments)]
fn bake(
    py: Python<'_>,
    ct: &Bound<'_, PyAny>,
    out: PathBuf,
    space: &str,
    budget: Option<&Bound<'_, PyAny>>,
    param: &str,
    sample: &str,
    gantry_deg: f64,
    isocenter_mm: Option<&Bound<'_, PyAny>>,
    progress: bool,
    mode: &str,
    step_vox: Option<f32>,
    overwrite: Option<bool>,
    materials: &str,
    shard: Option<&Bound<'_, PyAny>>,
    block_samples: u64,
) -> PyResult<Option<LightField>> {
    let shard = shard.map(shard_of).transpose()?;
    if block_samples == 0 {
        return Err(value_err("block_samples: must be > 0"));
    }
    let two_materials = lfdrr::physics::attenuation::parse_materials(materials)
        .map_err(to_py)?
        .len()
        == 2;
    let mode = store_mode_of(py, mode, overwrite)?;
    let step = match step_vox {
        None => lfbake::BakeStep::Auto,
        Some(v) if v.is_finite() && v > 0.0 => lfbake::BakeStep::Voxels(v),
        Some(v) => return Err(value_err(format!("step_vox: {v} voxels: must be > 0"))),
    };
    let budget = match budget {
        Some(b) => budget_of(b)?,
        None => 128 << 20,
    };
    let sample_type: SampleType = sample.parse().map_err(to_py)?;
    let param: Parameterization = param.parse().map_err(to_py)?;
    if !gantry_deg.is_finite() {
        return Err(value_err(format!("gantry_deg: {gantry_deg} is not finite")));
    }
    let space = ProjectionSpace::load(space).map_err(to_py)?;
    let vol_obj = volume_arg(py, ct, "ct")?;
    let vol = vol_obj.get();
    let iso = point_of(isocenter_mm, "isocenter_mm")?.unwrap_or(vol.inner.center_mm());
    let frame = Frame {
        gantry_deg,
        isocenter_mm: iso.to_array(),
    };
    let cancel = Cancel::new();
    let opts = BakeOptions {
        sample_type,
        mode,
        shard,
        block_samples,
        progress: bake_progress(progress),
        cancel: cancel.clone(),
        ..BakeOptions::default()
    };
    interruptible(py, &cancel, || -> lfdrr::Result<()> {
        let v = &vol.inner;
        let z_range = ct_z_range_beam(v, &frame.ct_from_beam());
        let bytes = sample_type.bytes() as u64;
        let ctx = gpu()?;
        // Baked from the CT in `lfdrr bake`'s default texels: the ray-march's, so the Volume's
        // cached upload serves (uploaded now if it was not).
        debug_assert_eq!(lfbake::BAKE_TEXELS, RAYMARCH_TEXELS);
        let gv = vol.uploaded(ctx, DensityPart::Whole)?;
        let plan = PlannedLayout::plan(param, &space, z_range, budget, bytes)?;
        let opts = BakeOptions {
            step_vox: plan.layout.step_vox(step, v, &frame),
            ..opts
        };
        let sampling = GpuRaymarcher::preferred_sampling(&ctx.device, gv.format);
        let bone = two_materials
            .then(|| vol.uploaded(ctx, DensityPart::Of(lfdrr::physics::Material::Bone)))
            .transpose()?;
        let mut ct = BakeCt::new(v, &gv, &frame);
        if let Some(bone) = &bone {
            ct = ct.with_bone(bone);
        }
        plan.layout
            .bake(&ctx.device, &ctx.queue, sampling, &ct, &out, &opts)?;
        Ok(())
    })?;
    if shard.is_some() {
        return Ok(None);
    }
    let ct_any = vol_obj.into_bound(py).into_any();
    LightField::open(py, out, Some(&ct_any), "auto").map(Some)
}

/// `bake`'s `mode=`, and the deprecated `overwrite=` (a warning; `True` overwrites).
fn store_mode_of(py: Python<'_>, mode: &str, overwrite: Option<bool>) -> PyResult<StoreMode> {
    let mode: StoreMode = mode.parse().map_err(to_py)?;
    let Some(o) = overwrite else {
        return Ok(mode);
    };
    PyErr::warn(
        py,
        &py.get_type::<pyo3::exceptions::PyDeprecationWarning>(),
        c"bake(overwrite=...) is deprecated: pass mode=\"overwrite\" (or \"create\")",
        1,
    )?;
    Ok(if o { StoreMode::Overwrite } else { mode })
}

/// A shard given as ``(index, count)`` or ``"index/count"`` (1-based).
fn shard_of(shard: &Bound<'_, PyAny>) -> PyResult<lfdrr::lightfield::store::Shard> {
    use lfdrr::lightfield::store::Shard;
    if let Ok(text) = shard.extract::<String>() {
        return text.parse::<Shard>().map_err(to_py);
    }
    let (index, count): (usize, usize) = shard.extract().map_err(|_| {
        value_err("shard: give (index, count) or \"index/count\" (1-based, e.g. (2, 4))")
    })?;
    Shard::new(index, count).map_err(to_py)
}

/// Finishes the sharded bake at ``store`` once every shard is done (``lfdrr bake
/// --finish``): every block is decoded and verified, the per-block digests written and
/// ``store.partial`` renamed to ``store``, byte-identical to a bake in one process. Raises
/// ``FormatError`` naming the blocks while any is missing or damaged (run their shards again:
/// each bakes only its blocks still missing). A store already finished is opened and verified.
/// Returns the field opened with ``ct``.
#[pyfunction]
#[pyo3(signature = (store, ct=None))]
fn finish_bake(
    py: Python<'_>,
    store: PathBuf,
    ct: Option<&Bound<'_, PyAny>>,
) -> PyResult<LightField> {
    py.detach(|| lfdrr::lightfield::store::StoreWriter::finish_partial(&store))
        .map_err(to_py)?;
    LightField::open(py, store, ct, "auto")
}

// ---------------------------------------------------------------------------------------------
// Simulated X-rays and overlays.

/// A simulated kV X-ray of WEPL images (mm, any shape): each pixel reads
/// ``gain * Poisson(photons * exp(-mu_water * W)) + offset``, drawn from ``seed`` (the same
/// seed gives the same image). Returns the detector's reading (an intensity; its I0 is
/// ``gain * photons + offset``), float32, the same shape.
#[pyfunction]
#[pyo3(signature = (wepl_mm, photons, gain=1.0, offset=0.0, mu_water=0.02, seed=0))]
fn simulate_xray<'py>(
    py: Python<'py>,
    wepl_mm: &Bound<'py, PyAny>,
    photons: f64,
    gain: f64,
    offset: f64,
    mu_water: f64,
    seed: u64,
) -> PyResult<Bound<'py, PyAny>> {
    let exposure = lfdrr::register::simulate::Exposure {
        photons,
        gain,
        offset,
        mu_water,
    };
    exposure.check().map_err(to_py)?;
    let a = as_array(wepl_mm, "wepl_mm", "float32")?;
    let shape = shape_of(&a)?;
    let wepl: numpy::PyReadonlyArrayDyn<f32> = a.extract()?;
    let wepl = wepl
        .as_slice()
        .map_err(|e| value_err(format!("wepl_mm: {e}")))?;
    let mut rng = lfdrr::geometry::space::SplitMix(seed);
    let reading = py.detach(|| exposure.read(wepl, &mut rng));
    reading.into_pyarray(py).call_method1("reshape", (shape,))
}

/// A realistic kV X-ray of a line-integral DRR ``[rows, cols]`` (``-ln(I/I0)`` of any beam,
/// e.g. ``render(..., spectrum="70kvp")``) with pixels of ``pitch_mm`` (one value, or
/// ``(across, down)``): the primary ``photons * exp(-line_integral)`` blurred by the focal
/// spot (``focal_blur_mm``, Gaussian sigma at the detector), plus scatter (its mean
/// ``scatter_to_primary`` times the primary's, the primary low-passed over
/// ``scatter_width_mm``), Poisson noise (``noise``), the detector's blur
/// (``detector_blur_mm``), a flat field (the gain varying by up to ``flat_field`` over the
/// detector), then ``gain * counts + offset``. An effect not given is off (the scatter's
/// width 50 mm); with ``realistic=True`` it takes the registration study's setting instead
/// (focal 0.11 mm, detector 0.15 mm, scatter 0.5 over 40 mm, flat field 0.05). Returns the
/// reading, float32 ``[rows, cols]``; the same seed gives the same image.
#[pyfunction]
#[pyo3(signature = (line_integral, pitch_mm, photons=1e4, noise=true, focal_blur_mm=None,
    detector_blur_mm=None, scatter_to_primary=None, scatter_width_mm=None, flat_field=None,
    gain=1.0, offset=0.0, seed=0, realistic=false))]
#[allow(clippy::too_many_arguments)]
fn simulate_radiograph<'py>(
    py: Python<'py>,
    line_integral: &Bound<'py, PyAny>,
    pitch_mm: &Bound<'py, PyAny>,
    photons: f64,
    noise: bool,
    focal_blur_mm: Option<f64>,
    detector_blur_mm: Option<f64>,
    scatter_to_primary: Option<f64>,
    scatter_width_mm: Option<f64>,
    flat_field: Option<f64>,
    gain: f64,
    offset: f64,
    seed: u64,
    realistic: bool,
) -> PyResult<Bound<'py, PyAny>> {
    use lfdrr::register::simulate::Simulation;
    let start = if realistic {
        Simulation::realistic()
    } else {
        Simulation::default()
    };
    let sim = Simulation {
        photons,
        noise,
        focal_blur_mm: focal_blur_mm.unwrap_or(start.focal_blur_mm),
        detector_blur_mm: detector_blur_mm.unwrap_or(start.detector_blur_mm),
        scatter_to_primary: scatter_to_primary.unwrap_or(start.scatter_to_primary),
        scatter_width_mm: scatter_width_mm.unwrap_or(start.scatter_width_mm),
        flat_field: flat_field.unwrap_or(start.flat_field),
        gain,
        offset,
        seed,
    };
    let pitch = match pitch_mm.extract::<f64>() {
        Ok(p) => [p, p],
        Err(_) => numbers_of::<2>(pitch_mm, "pitch_mm")?,
    };
    if !pitch.iter().all(|p| p.is_finite() && *p > 0.0) {
        return Err(value_err(format!(
            "pitch_mm: {pitch:?} must be finite and > 0"
        )));
    }
    let a = as_array(line_integral, "line_integral", "float32")?;
    let shape = shape_of(&a)?;
    let [rows, cols] = shape[..] else {
        return Err(value_err(format!(
            "line_integral: a 2-D image [rows, cols], not of shape {shape:?}"
        )));
    };
    let li: numpy::PyReadonlyArrayDyn<f32> = a.extract()?;
    let li = li
        .as_slice()
        .map_err(|e| value_err(format!("line_integral: {e}")))?;
    let reading = py
        .detach(|| sim.read(li, cols, rows, pitch))
        .map_err(to_py)?;
    reading.into_pyarray(py).call_method1("reshape", (shape,))
}

/// A checkerboard of a DRR and an X-ray (2-D, the same shape), each standardised to [0, 1]
/// over +-2.5 standard deviations, 8 squares across the longer side: ``lfdrr register
/// --overlay``'s picture, float32 ``[rows, cols]``.
#[pyfunction]
fn checkerboard<'py>(
    py: Python<'py>,
    drr: &Bound<'py, PyAny>,
    xray: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let image = |obj: &Bound<'py, PyAny>, what: &str| -> PyResult<(Vec<usize>, Vec<f32>)> {
        let a = as_array(obj, what, "float32")?;
        let shape = shape_of(&a)?;
        if shape.len() != 2 {
            return Err(value_err(format!(
                "{what}: expected a 2-D image, got shape {shape:?}"
            )));
        }
        let px: PyReadonlyArray2<f32> = a.extract()?;
        Ok((
            shape,
            px.as_slice()
                .map_err(|e| value_err(format!("{what}: {e}")))?
                .to_vec(),
        ))
    };
    let (shape, d) = image(drr, "drr")?;
    let (xshape, x) = image(xray, "xray")?;
    if shape != xshape {
        return Err(value_err(format!(
            "xray: shape {xshape:?}, but the DRR's is {shape:?}"
        )));
    }
    let out = lfdrr::register::overlay::checkerboard(&d, &x, shape[1], shape[0]);
    Array2::from_shape_vec((shape[0], shape[1]), out)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| PyRuntimeError::new_err(format!("overlay shape: {e}")))
}

// ---------------------------------------------------------------------------------------------
// Registration.

mod experiment;
mod register;

/// The module `lfdrr._lfdrr`.
#[pymodule]
fn _lfdrr(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("OutOfSpaceError", py.get_type::<OutOfSpaceError>())?;
    m.add("FormatError", py.get_type::<FormatError>())?;
    m.add("GpuError", py.get_type::<GpuError>())?;
    m.add_class::<Volume>()?;
    m.add_class::<Geometry>()?;
    m.add_class::<LightField>()?;
    m.add_function(wrap_pyfunction!(adapter, m)?)?;
    m.add_function(wrap_pyfunction!(read_ct, m)?)?;
    m.add_function(wrap_pyfunction!(render, m)?)?;
    m.add_function(wrap_pyfunction!(mass_attenuation, m)?)?;
    m.add_function(wrap_pyfunction!(attenuation_table, m)?)?;
    m.add_function(wrap_pyfunction!(bake, m)?)?;
    m.add_function(wrap_pyfunction!(finish_bake, m)?)?;
    m.add_function(wrap_pyfunction!(register::register, m)?)?;
    m.add_function(wrap_pyfunction!(simulate_xray, m)?)?;
    m.add_function(wrap_pyfunction!(simulate_radiograph, m)?)?;
    m.add_function(wrap_pyfunction!(checkerboard, m)?)?;
    m.add_function(wrap_pyfunction!(experiment::run_experiment, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "__build_profile__",
        if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        },
    )?;
    Ok(())
}
