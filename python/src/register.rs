//! `lfdrr.register`: the library's registration (`lfdrr register`) from Python, returning the
//! dict of the CLI's `result.json`.

use pyo3::exceptions::{PyRuntimeError, PyTypeError};
use pyo3::prelude::*;

use lfdrr::cancel::Cancel;
use lfdrr::geometry::Pose;
use lfdrr::lightfield::session::FieldSession;
use lfdrr::register::request::{
    CheckedRegistration, FieldRef, Method, NamedImage, RegisterRequest, Registration, Resources,
    XrayInput,
};
use lfdrr::register::xray::Image;
use lfdrr::request::{GeometrySpec, Limits};

use lfdrr::physics::Material;

use super::{
    as_array, gpu, interruptible, numbers_of, path_of, poses_of, raymarcher, shape_of, spectrum_of,
    to_py, value_err, volume_arg,
};
use super::{Geometry, LightField, Volume};

/// A 2-D array as an image (`what` names it in errors).
fn image_of(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Image> {
    let a = as_array(obj, what, "float32")?;
    let shape = shape_of(&a)?;
    let [rows, cols] = shape.as_slice() else {
        return Err(value_err(format!(
            "{what}: expected a 2-D image [rows, cols], got shape {shape:?}"
        )));
    };
    let pixels: Vec<f32> = a.call_method0("ravel")?.call_method0("tolist")?.extract()?;
    Ok(Image {
        cols: *cols as u32,
        rows: *rows as u32,
        pixels,
    })
}

/// One X-ray argument: a path (any format `lfdrr register` reads, with its DICOM tags) or an
/// array.
fn xray_arg(obj: &Bound<'_, PyAny>, i: usize) -> PyResult<XrayInput> {
    if let Ok(path) = path_of(obj, "xray") {
        return XrayInput::read(&path).map_err(to_py);
    }
    let what = format!("xrays[{i}]");
    Ok(XrayInput::of_image(what.clone(), image_of(obj, &what)?))
}

/// A mask: a 2-D array of weights, booleans read as 1 (inside) and 0.
fn mask_of(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Image> {
    let raw = obj.py().import("numpy")?.call_method1("asarray", (obj,))?;
    let kind: String = raw.getattr("dtype")?.getattr("kind")?.extract()?;
    let raw = if kind == "b" {
        raw.call_method1("astype", ("float32",))?
    } else {
        raw
    };
    image_of(&raw, what)
}

/// Images: one (an array, a path, or a list of rows of numbers) or a list of them.
fn images_of<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Vec<Bound<'py, PyAny>>> {
    let is_sequence =
        obj.is_instance_of::<pyo3::types::PyList>() || obj.is_instance_of::<pyo3::types::PyTuple>();
    if is_sequence {
        // A list of lists of numbers is one image, not a list of 1-D ones.
        if let Ok(a) = obj.py().import("numpy")?.call_method1("asarray", (obj,)) {
            let ndim: usize = a.getattr("ndim")?.extract()?;
            let kind: String = a.getattr("dtype")?.getattr("kind")?.extract()?;
            if ndim == 2 && matches!(kind.as_str(), "b" | "i" | "u" | "f") {
                return Ok(vec![obj.clone()]);
            }
        }
    }
    list_of(obj)
}

/// One item or a list of them.
fn list_of<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Vec<Bound<'py, PyAny>>> {
    let is_sequence =
        obj.is_instance_of::<pyo3::types::PyList>() || obj.is_instance_of::<pyo3::types::PyTuple>();
    if is_sequence {
        obj.try_iter()?.collect()
    } else {
        Ok(vec![obj.clone()])
    }
}

/// `init=`: one pose, or the identity.
fn init_of(init: Option<&Bound<'_, PyAny>>) -> PyResult<Pose> {
    let Some(p) = init else {
        return Ok(Pose::IDENTITY);
    };
    let p = poses_of(p)?;
    if p.len() != 1 {
        return Err(value_err("init: one pose [6]"));
    }
    Ok(p[0])
}

/// `masks=`: per X-ray a mask, or `None` for none.
fn masks_of(masks: &Bound<'_, PyAny>) -> PyResult<Vec<Option<NamedImage>>> {
    images_of(masks)?
        .iter()
        .enumerate()
        .map(|(i, m)| {
            if m.is_none() {
                return Ok(None);
            }
            let name = format!("masks[{i}]");
            Ok(Some(NamedImage {
                image: mask_of(m, &name)?,
                name,
            }))
        })
        .collect()
}

/// `fields=`: light fields, one per view.
fn fields_of<'py>(fields: &Bound<'py, PyAny>) -> PyResult<Vec<Bound<'py, LightField>>> {
    list_of(fields)?
        .iter()
        .map(|f| {
            f.cast::<LightField>()
                .cloned()
                .map_err(|_| PyTypeError::new_err("fields: expected lfdrr.LightField objects"))
        })
        .collect()
}

/// `geometry=`: one for all views or one per view.
fn geometries_of(geometry: &Bound<'_, PyAny>) -> PyResult<Vec<GeometrySpec>> {
    list_of(geometry)?
        .iter()
        .map(|g| {
            g.cast::<Geometry>()
                .map(|b| b.get().spec.clone())
                .map_err(|_| PyTypeError::new_err("geometry: expected lfdrr.Geometry"))
        })
        .collect()
}

/// Runs `checked` on the process's GPU context where it needs one: the ray-march pipeline
/// and the Volume's uploads (the whole density, or with a beam through two materials its water
/// and bone parts) kept across calls.
fn run_checked(
    checked: &CheckedRegistration,
    ct: Option<&Py<Volume>>,
    sessions: &[&FieldSession],
) -> lfdrr::Result<Registration> {
    let ctx = checked.needs_gpu().then(gpu).transpose()?;
    let raymarch = checked.method == Method::Raymarch;
    let kept = match (ctx, ct) {
        (Some(c), Some(v)) if raymarch => Some((
            raymarcher(c)?,
            v.get().uploaded(c, lfdrr::render::DensityPart::Whole)?,
        )),
        _ => None,
    };
    let parts = match (ctx, ct) {
        (Some(c), Some(v)) if raymarch && checked.beam.two_materials() => {
            let of = |m| v.get().uploaded(c, lfdrr::render::DensityPart::Of(m));
            Some([of(Material::Water)?, of(Material::Bone)?])
        }
        _ => None,
    };
    let on = Resources {
        gpu: ctx.map(|c| (&c.device, &c.queue)),
        similarity: None,
        sessions,
        ct: ct.map(|c| &*c.get().inner),
        raymarch: kept.as_ref().map(|(m, v)| (*m, v.as_ref())),
        raymarch_parts: parts.as_ref().map(|[w, b]| [w.as_ref(), b.as_ref()]),
        ..Resources::default()
    };
    checked.run(on, &mut |_| {})
}

/// Registers one or two X-rays, as ``lfdrr register``; returns the dict of its
/// ``result.json`` (``pose``: rx, ry, rz deg, tx, ty, tz mm in the first view's beam frame,
/// ``similarity``, ``converged``, ``views``, ``levels``, ``method``, ``init``, ``adapter``, ``i0``,
/// ``beam``).
///
/// ``xrays``: one X-ray or a list of two, each a 2-D array ``[rows, cols]`` (a list of rows is
/// one image) or a file (.npy, .exr, .png, DICOM RT Image / DX / CR, whose tags give the
/// detector geometry). ``masks``: one per X-ray (or ``None``), weights or booleans. ``fields``: one ``LightField`` per X-ray (then
/// ``method`` defaults to "lightfield"); else ``ct`` with ``method`` "raymarch" or "exact" and,
/// for two X-rays, the second view's ``gantry2``. ``geometry``: one for all views or one per
/// view; by default a detector of the X-ray's shape covering 200 mm. ``similarity``: "ncc" or
/// "gc". ``initial_step``: the first simplex step ``(deg, mm)``, default (2, 2). ``fallback``:
/// "clamp" (poses leaving the space are clamped onto it) or "raymarch" (fields opened with
/// ``ct=``). ``xray_quantity="intensity"`` converts by -ln(I / I0), ``i0`` given or estimated
/// from the background. ``max_drrs`` bounds the DRRs the solver renders: a run that spends it
/// returns its best pose so far with ``budget_spent: True``. ``energy_kev`` or ``spectrum``
/// (and ``detector``) render the DRRs of that beam through water and bone, as ``render``
/// does (fields baked with ``materials=("water", "bone")``, or the ``ct``); ``result["beam"]``
/// names it. Ctrl-C stops a registration within
/// one evaluation (``KeyboardInterrupt``).
#[pyfunction]
#[pyo3(signature = (xrays, fields=None, ct=None, method=None, init=None, similarity="ncc",
    masks=None, geometry=None, levels=None, max_iters=400, tolerance=1e-7,
    initial_step=None, fallback="clamp", xray_quantity="line-integral", i0=None,
    gantry2=None, step_vox=0.5, max_drrs=None, energy_kev=None, spectrum=None, detector=None))]
#[allow(clippy::too_many_arguments)]
pub fn register<'py>(
    py: Python<'py>,
    xrays: &Bound<'py, PyAny>,
    fields: Option<&Bound<'py, PyAny>>,
    ct: Option<&Bound<'py, PyAny>>,
    method: Option<&str>,
    init: Option<&Bound<'py, PyAny>>,
    similarity: &str,
    masks: Option<&Bound<'py, PyAny>>,
    geometry: Option<&Bound<'py, PyAny>>,
    levels: Option<Vec<u32>>,
    max_iters: u64,
    tolerance: f64,
    initial_step: Option<&Bound<'py, PyAny>>,
    fallback: &str,
    xray_quantity: &str,
    i0: Option<f64>,
    gantry2: Option<f64>,
    step_vox: f32,
    max_drrs: Option<u64>,
    energy_kev: Option<f64>,
    spectrum: Option<&Bound<'py, PyAny>>,
    detector: Option<&str>,
) -> PyResult<Bound<'py, PyAny>> {
    let init = init_of(init)?;
    let xrays = images_of(xrays)?
        .iter()
        .enumerate()
        .map(|(i, x)| xray_arg(x, i))
        .collect::<PyResult<Vec<_>>>()?;
    let masks = masks.map(masks_of).transpose()?.unwrap_or_default();
    let fields = fields.map(fields_of).transpose()?.unwrap_or_default();
    let geometry = geometry.map(geometries_of).transpose()?.unwrap_or_default();
    let ct = ct.map(|c| volume_arg(py, c, "ct")).transpose()?;
    let sessions: Vec<&FieldSession> = fields.iter().map(|f| &f.get().session).collect();
    let ct_ref: Option<&lfdrr::volume::Volume> = ct.as_ref().map(|c| &*c.get().inner);
    let defaults = RegisterRequest::default();
    let cancel = Cancel::new();
    let req = RegisterRequest {
        xrays,
        masks,
        fields: sessions
            .iter()
            .map(|s| FieldRef {
                meta: &s.meta,
                has_ct: s.has_ct(),
            })
            .collect(),
        ct: ct_ref,
        method: method.map(str::parse).transpose().map_err(to_py)?,
        geometry,
        gantry2_deg: gantry2,
        quantity: lfdrr::request::xray_quantity(Some(xray_quantity), i0).map_err(to_py)?,
        init,
        measure: similarity.parse().map_err(to_py)?,
        levels,
        max_iters,
        tolerance,
        initial_step: initial_step
            .map(|s| numbers_of::<2>(s, "initial_step"))
            .transpose()?
            .unwrap_or(defaults.initial_step),
        max_drrs,
        fallback: fallback.parse().map_err(to_py)?,
        step_vox,
        energy_kev,
        spectrum: spectrum.map(spectrum_of).transpose()?,
        detector: detector
            .map(|d| d.parse::<lfdrr::physics::DetectorResponse>())
            .transpose()
            .map_err(to_py)?,
        cancel: cancel.clone(),
    };
    let checked = req.check(&Limits::default()).map_err(to_py)?;
    let result = interruptible(py, &cancel, || {
        run_checked(&checked, ct.as_ref(), &sessions)
    })?;
    let json = serde_json::to_string(&result)
        .map_err(|e| PyRuntimeError::new_err(format!("result: {e}")))?;
    py.import("json")?.call_method1("loads", (json,))
}
