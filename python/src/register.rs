//! `lfdrr.register`: the library's registration (`lfdrr register`) from Python, returning the
//! dict of the CLI's `result.json`.

use pyo3::exceptions::{PyRuntimeError, PyTypeError};
use pyo3::prelude::*;

use lfdrr::geometry::{BeamGeometry, Pose};
use lfdrr::register::similarity::{GpuSimilarity, Measure};
use lfdrr::register::xray::{self, Image, XrayQuantity, XrayTags};
use lfdrr::register::{self as reg, Gpu, Options, View};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::projector::{Projector, Raymarch};
use lfdrr::request::GeometrySpec;

use super::{
    as_array, geometry_arg, gpu, numbers_of, path_of, poses_of, raymarcher, shape_of, to_py,
    value_err, volume_arg, Geometry, LightField,
};

/// One X-ray argument: its line integral, its DICOM tags (files only), its I0 (intensities).
struct XrayArg {
    name: String,
    image: Image,
    tags: XrayTags,
    i0: Option<f64>,
}

fn xray_arg(obj: &Bound<'_, PyAny>, i: usize, quantity: XrayQuantity) -> PyResult<XrayArg> {
    let (name, mut image, tags) = if let Ok(path) = path_of(obj, "xray") {
        let x = xray::read_xray(&path).map_err(to_py)?;
        (path.display().to_string(), x.image, x.tags)
    } else {
        let a = as_array(obj, &format!("xrays[{i}]"), "float32")?;
        let shape = shape_of(&a)?;
        let [rows, cols] = shape.as_slice() else {
            return Err(value_err(format!(
                "xrays[{i}]: expected a 2-D image [rows, cols], got shape {shape:?}"
            )));
        };
        let pixels: Vec<f32> = a.call_method0("ravel")?.call_method0("tolist")?.extract()?;
        let image = Image {
            cols: *cols as u32,
            rows: *rows as u32,
            pixels,
        };
        (format!("xrays[{i}]"), image, XrayTags::default())
    };
    let i0 = xray::to_line_integral(&mut image, quantity, &name).map_err(to_py)?;
    Ok(XrayArg {
        name,
        image,
        tags,
        i0,
    })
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

/// The registration's settings as `lfdrr register`'s flags; see the stub for each.
#[pyfunction]
#[pyo3(signature = (xrays, fields=None, ct=None, method=None, init=None, similarity="ncc",
    masks=None, geometry=None, levels=None, max_iters=400, tolerance=1e-7,
    initial_step=None, fallback="clamp", xray_quantity="line-integral", i0=None,
    gantry2=None, step_vox=lfdrr::render::raymarch::STEP_DEFAULT_VOX))]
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
) -> PyResult<Bound<'py, PyAny>> {
    let measure: Measure = similarity.parse().map_err(to_py)?;
    let quantity = lfdrr::request::xray_quantity(Some(xray_quantity), i0).map_err(to_py)?;
    let init = match init {
        Some(p) => {
            let p = poses_of(p)?;
            if p.len() != 1 {
                return Err(value_err("init: one pose [6]"));
            }
            p[0]
        }
        None => Pose::IDENTITY,
    };
    let xray_objs = list_of(xrays)?;
    lfdrr::request::check_view_count(xray_objs.len()).map_err(to_py)?;
    let xs: Vec<XrayArg> = xray_objs
        .iter()
        .enumerate()
        .map(|(i, x)| xray_arg(x, i, quantity))
        .collect::<PyResult<_>>()?;
    let masks: Vec<Option<Vec<bool>>> = match masks {
        None => vec![None; xs.len()],
        Some(m) => {
            let m = list_of(m)?;
            if m.len() != xs.len() {
                return Err(value_err(format!(
                    "masks: {} for {} X-rays: none, or one per X-ray",
                    m.len(),
                    xs.len()
                )));
            }
            m.iter()
                .enumerate()
                .map(|(i, m)| -> PyResult<Option<Vec<bool>>> {
                    let a = as_array(m, &format!("masks[{i}]"), "float32")?;
                    let s = shape_of(&a)?;
                    let want = [xs[i].image.rows as usize, xs[i].image.cols as usize];
                    if s != want {
                        return Err(value_err(format!(
                            "masks[{i}]: shape {s:?} for a {want:?} X-ray"
                        )));
                    }
                    let v: Vec<f32> = a.call_method0("ravel")?.call_method0("tolist")?.extract()?;
                    Ok(Some(v.iter().map(|&p| p != 0.0).collect()))
                })
                .collect::<PyResult<_>>()?
        }
    };
    let fields: Vec<Bound<'py, LightField>> = match fields {
        None => Vec::new(),
        Some(f) => list_of(f)?
            .iter()
            .map(|f| {
                f.cast::<LightField>()
                    .cloned()
                    .map_err(|_| PyTypeError::new_err("fields: expected lfdrr.LightField objects"))
            })
            .collect::<PyResult<_>>()?,
    };
    let with_fields = !fields.is_empty();
    let method = method.unwrap_or(if with_fields {
        "lightfield"
    } else {
        "raymarch"
    });
    if !matches!(method, "lightfield" | "raymarch" | "exact") {
        return Err(value_err(format!(
            "method: `{method}` is not \"lightfield\", \"raymarch\" or \"exact\""
        )));
    }
    if with_fields {
        if fields.len() != xs.len() {
            return Err(value_err(format!(
                "{} fields for {} X-rays: one light field per view",
                fields.len(),
                xs.len()
            )));
        }
        if gantry2.is_some() {
            return Err(value_err("gantry2 is for views without light fields"));
        }
    } else if method == "lightfield" {
        return Err(value_err(
            "method=\"lightfield\" needs fields= (one lfdrr.LightField per X-ray)",
        ));
    } else if xs.len() == 2 && gantry2.is_none() {
        return Err(value_err(
            "two X-rays without light fields: give the second view's gantry2",
        ));
    }
    let use_fallback = fallback
        .parse()
        .and_then(lfdrr::request::registration_fallback)
        .map_err(to_py)?
        == lfdrr::request::Fallback::Raymarch;
    let ct = ct.map(|c| volume_arg(py, c, "ct")).transpose()?;
    if method != "lightfield" && ct.is_none() {
        return Err(value_err(format!("method=\"{method}\" needs ct=")));
    }
    if method == "lightfield" && use_fallback {
        if let Some(f) = fields.iter().position(|f| !f.get().session.has_ct()) {
            return Err(value_err(format!(
                "fallback=\"raymarch\": fields[{f}] was opened without its CT \
                 (LightField.open(path, ct=...))"
            )));
        }
    }

    // Geometry of each view: given (one for all, or one per view), else the X-ray's shape.
    let given: Vec<Option<GeometrySpec>> = match geometry {
        None => vec![None; xs.len()],
        Some(g) => {
            let g = list_of(g)?;
            let g: Vec<GeometrySpec> = g
                .iter()
                .map(|g| {
                    g.cast::<Geometry>()
                        .map(|b| b.get().spec.clone())
                        .map_err(|_| PyTypeError::new_err("geometry: expected lfdrr.Geometry"))
                })
                .collect::<PyResult<_>>()?;
            match g.len() {
                1 => vec![Some(g[0].clone()); xs.len()],
                n if n == xs.len() => g.into_iter().map(Some).collect(),
                n => {
                    return Err(value_err(format!(
                        "geometry: {n} for {} X-rays: one, or one per X-ray",
                        xs.len()
                    )))
                }
            }
        }
    };
    let mut geos: Vec<BeamGeometry> = Vec::new();
    for (i, x) in xs.iter().enumerate() {
        let mut g = given[i].clone().unwrap_or_else(|| GeometrySpec {
            pixels: Some([x.image.cols as f64, x.image.rows as f64]),
            ..geometry_arg(None)
        });
        let mut geo = if with_fields {
            g.for_field(&fields[i].get().session.meta).map_err(to_py)?
        } else {
            if i == 1 {
                g.gantry_deg = gantry2;
            }
            g.for_volume(&ct.as_ref().expect("checked above").get().inner)
                .map_err(to_py)?
        };
        xray::apply_tags(&mut geo, &x.tags, &x.image, &x.name, with_fields).map_err(to_py)?;
        geos.push(geo);
    }
    let d = geos[0].detector;
    let mut opts = Options::for_detector(measure, d.cols, d.rows);
    if let Some(l) = levels {
        opts.levels = l;
    }
    opts.max_iters = max_iters;
    opts.sd_tolerance = tolerance;
    if let Some(s) = initial_step {
        opts.initial_step = numbers_of::<2>(s, "initial_step")?;
    }

    let sessions: Vec<&LightField> = fields.iter().map(|f| f.get()).collect();
    let ct_ref = ct.as_ref().map(|c| c.get());
    let names: Vec<String> = xs.iter().map(|x| x.name.clone()).collect();
    let i0s: Vec<Option<f64>> = xs.iter().map(|x| x.i0).collect();
    let images: Vec<Image> = xs.into_iter().map(|x| x.image).collect();
    let (outcome, adapter) = py
        .detach(|| -> lfdrr::Result<(reg::Outcome, Option<String>)> {
            let ctx = if method == "exact" {
                None
            } else {
                Some(gpu()?)
            };
            let march = match (ctx, ct_ref, method) {
                (Some(c), Some(v), "raymarch") => Some((raymarcher(c)?, v.uploaded(c)?)),
                _ => None,
            };
            let projector = |i: usize| -> lfdrr::Result<Box<dyn Projector + '_>> {
                Ok(match method {
                    "lightfield" => {
                        let c = ctx.expect("a GPU for light fields");
                        let s = &sessions[i].session;
                        if use_fallback {
                            Box::new(s.projector_with_fallback(&c.device, &c.queue)?)
                        } else {
                            Box::new(s.projector(&c.device, &c.queue))
                        }
                    }
                    "raymarch" => {
                        let c = ctx.expect("a GPU for the ray-march");
                        let (march, volume) = march.as_ref().expect("uploaded above");
                        Box::new(Raymarch {
                            device: &c.device,
                            queue: &c.queue,
                            march,
                            volume,
                            step_vox,
                        })
                    }
                    _ => Box::new(ExactRenderer::new(&ct_ref.expect("checked above").inner)),
                })
            };
            let projectors = (0..images.len())
                .map(projector)
                .collect::<lfdrr::Result<Vec<_>>>()?;
            let views = images
                .into_iter()
                .zip(masks)
                .enumerate()
                .map(|(i, (img, mask))| {
                    View::new(
                        names[i].clone(),
                        projectors[i].as_ref(),
                        geos[i],
                        img,
                        mask,
                        &geos[0],
                    )
                })
                .collect::<lfdrr::Result<Vec<_>>>()?;
            let similarity = ctx.map(|c| GpuSimilarity::new(&c.device)).transpose()?;
            let gpu = match (ctx, &similarity) {
                (Some(c), Some(s)) => Some(Gpu {
                    device: &c.device,
                    queue: &c.queue,
                    similarity: s,
                }),
                _ => None,
            };
            let outcome = reg::register(gpu, &views, init, &opts, &mut |_| {})?;
            Ok((outcome, ctx.map(|c| c.adapter_line())))
        })
        .map_err(to_py)?;
    let file = reg::ResultFile {
        outcome: &outcome,
        method: method.to_string(),
        init: init.to_array(),
        adapter,
        i0: i0s,
    };
    let json = serde_json::to_string(&file)
        .map_err(|e| PyRuntimeError::new_err(format!("result: {e}")))?;
    py.import("json")?.call_method1("loads", (json,))
}
