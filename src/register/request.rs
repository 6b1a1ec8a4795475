//! A registration as every front end asks for it. The CLI's flags, the Python arguments and the
//! service's JSON body are each turned into a [`RegisterRequest`]; [`RegisterRequest::check`]
//! makes every refusal (the same words from all three) and [`CheckedRegistration::run`] builds
//! the projectors, registers and returns the [`Registration`] (`result.json`).

use std::sync::Arc;

use serde::Serialize;

use super::similarity::{GpuSimilarity, Measure};
use super::xray::{self, Image, XrayQuantity, XrayTags};
use super::{Gpu, LevelReport, Options, Outcome, View};
use crate::cancel::Cancel;
use crate::geometry::{BeamGeometry, Pose};
use crate::lightfield::field::{check_request_in, CommonMeta};
use crate::lightfield::session::FieldSession;
use crate::physics::{Beam, DetectorResponse, Spectrum, MU_WATER_DEFAULT};
use crate::render::exact::ExactRenderer;
use crate::render::materials::{self, BeamProjector};
use crate::render::projector::{Projector, Raymarch};
use crate::render::raymarch::{GpuRaymarcher, GpuVolume, RAYMARCH_TEXELS, STEP_DEFAULT_VOX};
use crate::render::DensityPart;
use crate::request::{self, check_view_count, Fallback, GeometrySpec, Limits};
use crate::volume::Volume;
use crate::{Error, Result};

/// How the DRRs of a registration are rendered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// From the views' baked light fields.
    Lightfield,
    /// The GPU trilinear ray-march of the CT (in the fields' geometry when fields are given).
    Raymarch,
    /// The CPU f64 Siddon of the CT (slow: for reference).
    Exact,
}

crate::words!(Method as "method" {
    Lightfield => "lightfield",
    Raymarch => "raymarch",
    Exact => "exact",
});

/// An image with the name its errors and reports use (a file name, `views[0].xray`).
#[derive(Clone, Debug)]
pub struct NamedImage {
    pub name: String,
    pub image: Image,
}

/// One X-ray as given: what its pixels hold is the request's `quantity`; the tags of a DICOM
/// file replace the detector it is given.
#[derive(Clone, Debug)]
pub struct XrayInput {
    pub name: String,
    pub image: Image,
    pub tags: XrayTags,
}

impl XrayInput {
    /// An image without DICOM tags.
    pub fn of_image(name: impl Into<String>, image: Image) -> Self {
        XrayInput {
            name: name.into(),
            image,
            tags: XrayTags::default(),
        }
    }

    /// The X-ray file at `path` (`.npy`, `.exr`, `.png` or DICOM), named by its path.
    pub fn read(path: &std::path::Path) -> Result<Self> {
        let x = xray::read_xray(path)?;
        Ok(XrayInput {
            name: path.display().to_string(),
            image: x.image,
            tags: x.tags,
        })
    }
}

/// A view's light field as the check needs it: its attributes, and whether the CT it was baked
/// from is loaded (for the ray-march fallback).
#[derive(Clone, Copy, Debug)]
pub struct FieldRef<'a> {
    pub meta: &'a CommonMeta,
    pub has_ct: bool,
}

/// A registration as a front end asks for it. `None` and empty lists mean the default.
#[derive(Clone, Debug)]
pub struct RegisterRequest<'a> {
    /// One or two X-rays (e.g. an orthogonal kV pair); the pose is in the first view's frame.
    pub xrays: Vec<XrayInput>,
    /// None, or one per X-ray: its region of interest (of its shape; nonzero = used), or `None`
    /// for every pixel.
    pub masks: Vec<Option<NamedImage>>,
    /// None, or one light field per X-ray: each view's geometry is its field's frame.
    pub fields: Vec<FieldRef<'a>>,
    /// The CT: needed by the ray-march and the exact methods (and without fields).
    pub ct: Option<&'a Volume>,
    /// Default: `lightfield` with fields, `raymarch` without.
    pub method: Option<Method>,
    /// The detector (and, without fields, the beam): one for every view, or one per view. A
    /// spec without pixels takes the X-ray's shape. Default: [`GeometrySpec::default`].
    pub geometry: Vec<GeometrySpec>,
    /// Without fields: the second view's gantry angle, degrees (the first is the geometry's).
    pub gantry2_deg: Option<f64>,
    /// What the X-rays' pixels hold.
    pub quantity: XrayQuantity,
    /// The start, in the first view's beam frame.
    pub init: Pose,
    pub measure: Measure,
    /// Downsampling factors, coarse first; default [`super::default_levels`].
    pub levels: Option<Vec<u32>>,
    pub max_iters: u64,
    pub tolerance: f64,
    /// `[deg, mm]` of the initial simplex at the coarsest level.
    pub initial_step: [f64; 2],
    /// The solver's DRR budget; default: the limits' `max_register_drrs`.
    pub max_drrs: Option<u64>,
    /// `clamp` (candidate poses onto the space) or `raymarch` (through the fields' CT).
    pub fallback: Fallback,
    /// Ray-march step, voxels (the ray-march method).
    pub step_vox: f32,
    /// DRRs of a monoenergetic beam through water and bone, keV (instead of the
    /// water-equivalent model: the X-ray's contrast of bone and soft tissue at that energy).
    pub energy_kev: Option<f64>,
    /// DRRs of a polychromatic beam through water and bone (beam hardening included).
    pub spectrum: Option<Spectrum>,
    /// How the detector weighs the spectrum's energies (with `spectrum`).
    pub detector: Option<DetectorResponse>,
    /// Stops the run from another thread, or at a deadline.
    pub cancel: Cancel,
}

impl Default for RegisterRequest<'_> {
    fn default() -> Self {
        RegisterRequest {
            xrays: Vec::new(),
            masks: Vec::new(),
            fields: Vec::new(),
            ct: None,
            method: None,
            geometry: Vec::new(),
            gantry2_deg: None,
            quantity: XrayQuantity::LineIntegral,
            init: Pose::IDENTITY,
            measure: Measure::Ncc,
            levels: None,
            max_iters: 400,
            tolerance: 1e-7,
            initial_step: [2.0, 2.0],
            max_drrs: None,
            fallback: Fallback::Clamp,
            step_vox: STEP_DEFAULT_VOX,
            energy_kev: None,
            spectrum: None,
            detector: None,
            cancel: Cancel::default(),
        }
    }
}

/// One view, checked: its geometry (the X-ray's detector) and its line-integral X-ray.
#[derive(Clone, Debug)]
pub struct CheckedView {
    pub name: String,
    pub geometry: BeamGeometry,
    pub xray: Image,
    pub mask: Option<Vec<bool>>,
}

/// A registration every check has passed, ready to run where the DRRs are rendered (it holds
/// no reference: the service checks a body in its handler and runs it on its GPU worker).
#[derive(Clone, Debug)]
pub struct CheckedRegistration {
    pub views: Vec<CheckedView>,
    pub method: Method,
    pub init: Pose,
    pub options: Options,
    pub fallback: Fallback,
    pub step_vox: f32,
    /// The X-rays' I0 where they were intensities.
    pub i0: Vec<Option<f64>>,
    /// The beam the DRRs simulate: the water-equivalent model (its WEPL scored as it is: the
    /// similarity ignores gain and offset), or a beam through water and bone whose line
    /// integral is scored.
    pub beam: Beam,
}

/// What a registration runs on: the device (none for an exact registration on the CPU), the
/// views' field sessions (the light-field method) and the CT (the ray-march and exact methods).
#[derive(Clone, Copy, Default)]
pub struct Resources<'a> {
    pub gpu: Option<(&'a wgpu::Device, &'a wgpu::Queue)>,
    /// A similarity pipeline the caller keeps (built on the device otherwise).
    pub similarity: Option<&'a GpuSimilarity>,
    pub sessions: &'a [&'a FieldSession],
    pub ct: Option<&'a Volume>,
    /// The CT already on the device with a ray-march pipeline, as a caller that keeps them has
    /// them (the ray-march method uploads the CT for the run otherwise).
    pub raymarch: Option<(&'a GpuRaymarcher, &'a GpuVolume)>,
    /// The CT's water and bone parts on the device, for the ray-march method with a beam
    /// through two materials (uploaded for the run otherwise).
    pub raymarch_parts: Option<[&'a GpuVolume; 2]>,
    /// Called before each evaluation on the device ([`super::Gpu::between`]).
    pub between: Option<&'a dyn Fn()>,
}

impl<'a> Resources<'a> {
    /// The device and view `i`'s field session, for the light-field method.
    #[allow(clippy::type_complexity)]
    fn field_of_view(
        &self,
        i: usize,
    ) -> Result<((&'a wgpu::Device, &'a wgpu::Queue), &'a FieldSession)> {
        let gpu = self
            .gpu
            .ok_or_else(|| Error::param("method", "lightfield runs on a GPU adapter"))?;
        let s = self
            .sessions
            .get(i)
            .ok_or_else(|| Error::param("fields", format!("no field session for view {i}")))?;
        Ok((gpu, *s))
    }
}

/// `result.json` of a registration (the Python dict, the service's answer): the outcome with
/// how it was obtained.
#[derive(Clone, Debug, Serialize)]
pub struct Registration {
    #[serde(flatten)]
    pub outcome: Outcome,
    pub method: Method,
    /// The start, as `--init`.
    pub init: [f64; 6],
    /// The GPU adapter (none for an exact registration on the CPU).
    pub adapter: Option<String>,
    /// The X-rays' I0 when they were intensities.
    pub i0: Vec<Option<f64>>,
    /// The beam the DRRs simulated ([`Beam::describe`]).
    pub beam: String,
}

/// Whether `n` items given for `views` views are none, or one per view.
fn none_or_one_each(what: &'static str, n: usize, views: usize, per: &str) -> Result<()> {
    if n == 0 || n == views {
        return Ok(());
    }
    Err(Error::param(
        what,
        format!("{n} for {views} X-rays: none, or one {per} per X-ray"),
    ))
}

impl RegisterRequest<'_> {
    /// The method asked for, or the default of the sources given.
    pub fn method(&self) -> Method {
        self.method.unwrap_or(if self.fields.is_empty() {
            Method::Raymarch
        } else {
            Method::Lightfield
        })
    }

    /// Every refusal of a registration: the counts (one or two views; none or one mask, field
    /// and geometry per view), what the method and the fallback need, the X-rays (finite, their
    /// quantity), the masks' shapes, each view's geometry within `limits`, the solver's
    /// settings and the start pose (inside every field's space unless it falls back to the CT).
    pub fn check(mut self, limits: &Limits) -> Result<CheckedRegistration> {
        let n = self.xrays.len();
        check_view_count(n)?;
        none_or_one_each("masks", self.masks.len(), n, "mask")?;
        none_or_one_each("fields", self.fields.len(), n, "light field")?;
        if self.geometry.len() > 1 && self.geometry.len() != n {
            return Err(Error::param(
                "geometry",
                format!(
                    "{} for {n} X-rays: one, or one per X-ray",
                    self.geometry.len()
                ),
            ));
        }
        let method = self.method();
        self.check_sources(method)?;
        let beam = self.beam(method)?;
        let xrays = std::mem::take(&mut self.xrays);
        let (views, i0) = self.views(xrays, limits)?;
        let options = self.options(&views, limits)?;
        self.init.validate()?;
        if method == Method::Lightfield {
            self.check_init(&views)?;
        }
        let reference = views[0].geometry;
        for (i, v) in views.iter().enumerate() {
            let p = super::pose_in_view(&self.init, &v.geometry.beam_from_beam(&reference));
            let fan = v.geometry.ray_fan(&p);
            match self.fields.get(i) {
                Some(f) => crate::render::check_fan_clear_of(&f.meta.ct.box_corners_mm(), &fan)?,
                None => {
                    let ct = self.ct.expect("checked: a CT without fields");
                    crate::render::check_fan_clear_of_box(ct, &fan)?
                }
            }
        }
        Ok(CheckedRegistration {
            views,
            method,
            init: self.init,
            options,
            fallback: request::registration_fallback(self.fallback)?,
            step_vox: self.step_vox,
            i0,
            beam,
        })
    }

    /// The beam asked for; one through two materials needs fields that hold both (or the CT).
    fn beam(&self, method: Method) -> Result<Beam> {
        let beam = Beam::new(
            MU_WATER_DEFAULT,
            self.energy_kev,
            self.spectrum.clone(),
            self.detector,
        )?;
        let one_material = self.fields.iter().any(|f| f.meta.materials.is_none());
        if beam.two_materials() && method == Method::Lightfield && one_material {
            return Err(crate::request::field_without_materials());
        }
        Ok(beam)
    }

    /// What the method and the fallback need: fields or a CT, a second gantry only without
    /// fields, the CT of every field for the ray-march fallback.
    fn check_sources(&self, method: Method) -> Result<()> {
        let with_fields = !self.fields.is_empty();
        if with_fields && self.gantry2_deg.is_some() {
            return Err(Error::param(
                "gantry2",
                "the second view's gantry is for views without light fields (a field's view is \
                 its frame)",
            ));
        }
        if !with_fields && method == Method::Lightfield {
            return Err(Error::param(
                "method",
                "lightfield needs the light fields (one baked light field per X-ray)",
            ));
        }
        if !with_fields && self.xrays.len() == 2 && self.gantry2_deg.is_none() {
            return Err(Error::param(
                "gantry2",
                "two X-rays without light fields: give the second view's gantry",
            ));
        }
        if method != Method::Lightfield && self.ct.is_none() {
            return Err(Error::param("ct", format!("method {method} needs the CT")));
        }
        let raymarch = request::registration_fallback(self.fallback)? == Fallback::Raymarch;
        if method == Method::Lightfield && raymarch {
            if let Some(i) = self.fields.iter().position(|f| !f.has_ct) {
                return Err(Error::param(
                    "fallback",
                    format!(
                        "raymarch: the light field of view {i} has no CT loaded (the fallback \
                         ray-marches the CT the field was baked from)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Each view's geometry (with its DICOM tags), line-integral X-ray and mask; the I0s.
    fn views(
        &self,
        xrays: Vec<XrayInput>,
        limits: &Limits,
    ) -> Result<(Vec<CheckedView>, Vec<Option<f64>>)> {
        let mut views = Vec::new();
        let mut i0s = Vec::new();
        for (i, x) in xrays.into_iter().enumerate() {
            let mut image = x.image;
            i0s.push(xray::to_line_integral(&mut image, self.quantity, &x.name)?);
            let mut geometry = self.geometry_of(i, &image, limits)?;
            xray::apply_tags(
                &mut geometry,
                &x.tags,
                &image,
                &x.name,
                !self.fields.is_empty(),
            )?;
            let mask = self
                .masks
                .get(i)
                .and_then(Option::as_ref)
                .map(|m| {
                    let (c, r) = (m.image.cols, m.image.rows);
                    if (c, r) != (image.cols, image.rows) {
                        return Err(Error::param(
                            "mask",
                            format!(
                                "{}: {c}x{r} pixels for a {}x{} X-ray",
                                m.name, image.cols, image.rows
                            ),
                        ));
                    }
                    Ok(xray::mask_of(&m.image))
                })
                .transpose()?;
            views.push(CheckedView {
                name: x.name,
                geometry,
                xray: image,
                mask,
            });
        }
        Ok((views, i0s))
    }

    /// View `i`'s geometry: its spec (the X-ray's shape where it names no pixels) in its
    /// field's frame, or about the CT (the second view at `gantry2_deg`).
    fn geometry_of(&self, i: usize, image: &Image, limits: &Limits) -> Result<BeamGeometry> {
        let mut spec = match self.geometry.len() {
            0 => GeometrySpec::default(),
            1 => self.geometry[0].clone(),
            _ => self.geometry[i].clone(),
        };
        if spec.pixels.is_none() {
            spec.pixels = Some([image.cols as f64, image.rows as f64]);
        }
        spec.check(limits)?;
        if let Some(f) = self.fields.get(i) {
            return spec.for_field(f.meta);
        }
        let ct = self.ct.expect("checked: a CT without fields");
        let mut geo = spec.for_volume(ct)?;
        if i == 1 {
            geo.gantry_deg = self.gantry2_deg.expect("checked: two views without fields");
            geo.validate()?;
        }
        Ok(geo)
    }

    /// The solver's settings for the first view's detector, within `limits`.
    fn options(&self, views: &[CheckedView], limits: &Limits) -> Result<Options> {
        let d = views[0].geometry.detector;
        let mut o = Options::for_detector(self.measure, d.cols, d.rows);
        if let Some(l) = &self.levels {
            o.levels = l.clone();
        }
        o.max_iters = self.max_iters;
        o.sd_tolerance = self.tolerance;
        o.initial_step = self.initial_step;
        o.cancel = self.cancel.clone();
        o.clamp_start = self.fallback == Fallback::Clamp;
        // Settings of the solver, not sizes of the request: out of range (422), not over a
        // size limit (413).
        if self.max_iters > limits.max_register_iters {
            return Err(Error::param(
                "max_iters",
                format!(
                    "{} iterations per level exceeds the limit of {}",
                    self.max_iters, limits.max_register_iters
                ),
            ));
        }
        o.max_drrs = match (self.max_drrs, limits.max_register_drrs) {
            (Some(n), Some(max)) if n > max => {
                return Err(Error::param(
                    "max_drrs",
                    format!("{n} DRRs exceeds the limit of {max}"),
                ))
            }
            (n, max) => n.or(max),
        };
        let named = views
            .iter()
            .map(|v| (v.name.as_str(), &v.geometry.detector));
        o.check(named)?;
        Ok(o)
    }

    /// The start's checks in every field's frame but its space: a start outside a field's
    /// space is ray-marched (`raymarch`) or clamped onto it by the run (`clamp`, said in the
    /// outcome's `start_clamped`).
    fn check_init(&self, views: &[CheckedView]) -> Result<()> {
        let reference = views[0].geometry;
        for (v, f) in views.iter().zip(&self.fields) {
            let p = super::pose_in_view(&self.init, &v.geometry.beam_from_beam(&reference));
            match check_request_in(&f.meta.space, &f.meta.frame, &v.geometry, &p) {
                Ok(()) | Err(Error::OutsideSpace(_)) => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

impl CheckedRegistration {
    /// Whether the run renders on a GPU adapter (all but the exact method, which scores on
    /// the CPU).
    pub fn needs_gpu(&self) -> bool {
        self.method != Method::Exact
    }

    /// Renders and registers on `on`; `progress` hears of each level as it ends. A run that
    /// does not converge returns its result with `converged: false`.
    pub fn run(
        &self,
        on: Resources<'_>,
        progress: &mut dyn FnMut(&LevelReport),
    ) -> Result<Registration> {
        let adapter = on
            .gpu
            .map(|(d, _)| crate::gpu::context::adapter_line(&d.adapter_info()));
        let owned = self.raymarch_upload(&on)?;
        let projectors = self.projectors(&on, owned.refs(&on, &self.beam))?;
        let views = self.views_on(&projectors)?;
        let built = match (on.gpu, on.similarity) {
            (Some((device, _)), None) => Some(GpuSimilarity::new(device)?),
            _ => None,
        };
        let gpu = on.gpu.map(|(device, queue)| Gpu {
            device,
            queue,
            similarity: on.similarity.or(built.as_ref()).expect("built above"),
            between: on.between,
        });
        let outcome = super::register(gpu, &views, self.init, &self.options, progress)?;
        Ok(Registration {
            outcome,
            method: self.method,
            init: self.init.to_array(),
            adapter,
            i0: self.i0.clone(),
            beam: self.beam.describe(),
        })
    }

    /// The registration's views rendered by `projectors` (one per view).
    fn views_on<'p>(&self, projectors: &'p [Box<dyn Projector + 'p>]) -> Result<Vec<View<'p>>> {
        let reference = self.views[0].geometry;
        self.views
            .iter()
            .zip(projectors)
            .map(|(v, p)| {
                let (name, xray, mask) = (v.name.clone(), v.xray.clone(), v.mask.clone());
                View::new(name, p.as_ref(), v.geometry, xray, mask, &reference)
            })
            .collect()
    }

    /// A checkerboard of each view's DRR at `pose` (the first view's frame) and its X-ray,
    /// the views side by side ([`super::overlay`]).
    pub fn overlay(&self, on: Resources<'_>, pose: &Pose) -> Result<Image> {
        let owned = self.raymarch_upload(&on)?;
        let projectors = self.projectors(&on, owned.refs(&on, &self.beam))?;
        let mut tiles = Vec::new();
        for v in self.views_on(&projectors)? {
            let p = super::pose_in_view(pose, &v.view_from_reference);
            let drr = v.projector.project(&v.geometry, &[p])?;
            let d = v.geometry.detector;
            let (cols, rows) = (d.cols as usize, d.rows as usize);
            tiles.push(Image {
                cols: d.cols,
                rows: d.rows,
                pixels: super::overlay::checkerboard(&drr, &v.xray.pixels, cols, rows),
            });
        }
        Ok(super::overlay::side_by_side(&tiles))
    }

    /// The CT on the device for the ray-march method, what the caller has not there already:
    /// the pipeline and the whole density, or the water and bone parts for a beam through two
    /// materials.
    fn raymarch_upload(&self, on: &Resources<'_>) -> Result<Uploaded> {
        let mut up = Uploaded::default();
        if self.method != Method::Raymarch {
            return Ok(up);
        }
        let parts_kept = !self.beam.two_materials() || on.raymarch_parts.is_some();
        if on.raymarch.is_some() && parts_kept {
            return Ok(up);
        }
        let ((device, queue), ct) = on
            .gpu
            .zip(on.ct)
            .ok_or_else(|| Error::param("method", "raymarch runs on a GPU adapter, of the CT"))?;
        if on.raymarch.is_none() {
            // The caller's parts, if any, are of its own pipeline's format: upload them too.
            let sampling = GpuRaymarcher::preferred_sampling(device, RAYMARCH_TEXELS);
            up.march = Some(GpuRaymarcher::new(device, sampling)?);
        }
        for part in DensityPart::for_beam(&self.beam) {
            let skipping = true;
            let format = RAYMARCH_TEXELS;
            up.volumes.push(GpuVolume::upload_part(
                device, queue, ct, part, format, skipping,
            )?);
        }
        Ok(up)
    }

    /// One projector per view: of the density's line integral, or of a beam's through two
    /// materials. A ray-march or an exact registration makes its projectors of the parts once,
    /// shared by the views.
    fn projectors<'a>(&self, on: &Resources<'a>, march: Marched<'a>) -> Result<Projectors<'a>> {
        let beam = &self.beam;
        match self.method {
            Method::Lightfield => (0..self.views.len())
                .map(|i| self.field_projector(on, i))
                .collect(),
            Method::Raymarch => {
                let ((device, queue), (march, volumes)) =
                    on.gpu.zip(march).expect("uploaded by raymarch_upload");
                let parts = (volumes.into_iter())
                    .map(|volume| Raymarch::new(device, queue, march, volume, self.step_vox))
                    .collect();
                self.per_view(on.ct, parts)
            }
            Method::Exact => {
                let ct = on
                    .ct
                    .ok_or_else(|| Error::param("ct", "method exact needs the CT"))?;
                let parts = if beam.two_materials() {
                    (DensityPart::for_beam(beam).into_iter())
                        .map(|p| ExactRenderer::of_part(ct, p))
                        .collect()
                } else {
                    vec![ExactRenderer::new(ct)]
                };
                self.per_view(Some(ct), parts)
            }
        }
    }

    /// The light-field projector of view `i`.
    fn field_projector<'a>(&self, on: &Resources<'a>, i: usize) -> Result<Box<dyn Projector + 'a>> {
        let ((device, queue), s) = on.field_of_view(i)?;
        Ok(if self.beam.two_materials() {
            Box::new(s.beam_projector(device, queue, &self.beam, self.fallback)?)
        } else if self.fallback == Fallback::Raymarch {
            Box::new(s.projector_with_fallback(device, queue)?)
        } else {
            Box::new(s.projector(device, queue))
        })
    }

    /// Every view's projector from one projector per density part ([`DensityPart::for_beam`]):
    /// that one, or the beam's line integral from the two (its map made once, on the host).
    fn per_view<'a, P: Projector + Clone + 'a>(
        &self,
        ct: Option<&Volume>,
        parts: Vec<P>,
    ) -> Result<Projectors<'a>> {
        let map = match self.beam.two_materials() {
            true => {
                let ct = ct.ok_or_else(|| Error::param("ct", "raymarch needs the CT"))?;
                Some(Arc::new(materials::beam_map(&self.beam, ct)))
            }
            false => None,
        };
        let view = |_| -> Box<dyn Projector + 'a> {
            match &map {
                None => Box::new(parts[0].clone()),
                Some(map) => Box::new(BeamProjector::new(&self.beam, parts.clone(), map.clone())),
            }
        };
        Ok((0..self.views.len()).map(view).collect())
    }
}

/// The ray-marcher and the density textures (the whole, or the water and bone parts) a
/// ray-marching registration projects with.
type Marched<'a> = Option<(&'a GpuRaymarcher, Vec<&'a GpuVolume>)>;

/// One projector per view.
type Projectors<'a> = Vec<Box<dyn Projector + 'a>>;

/// What a registration uploads for its run where the caller keeps nothing on the device.
#[derive(Default)]
struct Uploaded {
    march: Option<GpuRaymarcher>,
    /// The whole density, or the water and bone parts.
    volumes: Vec<GpuVolume>,
}

impl Uploaded {
    /// The ray-march pipeline and the CT's volumes (`beam`'s parts), the caller's where it
    /// keeps them; `None` where nothing is there (a method without the ray-march).
    fn refs<'b>(
        &'b self,
        on: &Resources<'b>,
        beam: &Beam,
    ) -> Option<(&'b GpuRaymarcher, Vec<&'b GpuVolume>)> {
        let march = self.march.as_ref().or(on.raymarch.map(|(m, _)| m))?;
        let volumes: Vec<&GpuVolume> = if !self.volumes.is_empty() {
            self.volumes.iter().collect()
        } else if beam.two_materials() {
            on.raymarch_parts?.to_vec()
        } else {
            vec![on.raymarch?.1]
        };
        Some((march, volumes))
    }
}
