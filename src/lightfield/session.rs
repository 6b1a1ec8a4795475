//! A light field of any parameterization resident on a device, ready to answer render
//! requests: the CLI's `render --lf`, the bench and the DRR service share it. Holds the
//! per-field data (the uploaded [`GpuField`]) apart from the long-lived pipelines (a
//! [`FieldRenderer`] shared by every field of its kind through [`Renderers`]), and optionally
//! the CT (on the device) for the ray-march fallback. The light field alone is a
//! [`Projector`] ([`LightFieldProjector`]); with the fallback it is a [`WithFallback`] of it and
//! the ray-march.
//!
//! The light field is rendered where a [`DeviceChoice`] says: by the WGSL renderer on the wgpu
//! device, or by the native CPU renderer ([`CpuField`], bitwise the renderer's CPU twin) from
//! host memory; `auto` takes the CPU renderer when the adapter is itself a CPU (lavapipe),
//! where it is the faster. The ray-march fallback always runs on the wgpu device.

use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;

use super::cpu_render::CpuField;
use super::field::{check_request_in, ct_mismatch, AnyField, CommonMeta};
use super::layout::FanBeam;
use super::render::{FieldRenderer, GpuField, Renderers};
use super::samples::SampleData;
use crate::error::{Error, Result};
use crate::geometry::{BeamGeometry, Pose};
use crate::physics::beam::{water_part, BeamMap, BeamMaps};
use crate::physics::{Beam, Material, Quantity};
use crate::render::beam_map::GpuBeamMap;
use crate::render::projector::{Projector, Raymarch, WithFallback};
use crate::render::raymarch::{GpuRaymarcher, GpuVolume, RAYMARCH_TEXELS, STEP_DEFAULT_VOX};
use crate::render::DensityPart;
use crate::request::Fallback;
use crate::volume::Volume;

/// How a pose was rendered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RenderedBy {
    LightField,
    /// Outside the projection space; ray-marched through the CT on request.
    RaymarchFallback,
}

/// For headers and logs: how a pose of a field of `parameterization` was rendered
/// (`lightfield-2pp`, `lightfield-dpp`, `lightfield-dpp-equal-area`, `raymarch-fallback`).
pub fn method_name(how: RenderedBy, parameterization: &str) -> String {
    match how {
        RenderedBy::RaymarchFallback => "raymarch-fallback".into(),
        RenderedBy::LightField => format!("lightfield-{parameterization}"),
    }
}

/// Where a light field is to be rendered (`--device auto|gpu|cpu`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeviceChoice {
    /// The CPU renderer when the wgpu adapter is of type `Cpu` (a software driver such as
    /// lavapipe), the GPU renderer otherwise.
    #[default]
    Auto,
    /// The WGSL renderer on the wgpu device.
    Gpu,
    /// The native CPU renderer, from host memory.
    Cpu,
}

/// Where a light field is rendered: a [`DeviceChoice`] resolved for an adapter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RenderDevice {
    Gpu,
    Cpu,
}

impl DeviceChoice {
    /// Resolves the choice for an adapter of type `adapter`: `auto` is the CPU renderer
    /// exactly when the adapter is a CPU (every parameterization has a CPU renderer).
    pub fn resolve(self, adapter: wgpu::DeviceType) -> RenderDevice {
        match self {
            DeviceChoice::Gpu => RenderDevice::Gpu,
            DeviceChoice::Cpu => RenderDevice::Cpu,
            DeviceChoice::Auto if adapter == wgpu::DeviceType::Cpu => RenderDevice::Cpu,
            DeviceChoice::Auto => RenderDevice::Gpu,
        }
    }

    /// [`DeviceChoice::resolve`] for the adapter of `device`.
    pub fn resolve_for(self, device: &wgpu::Device) -> RenderDevice {
        self.resolve(device.adapter_info().device_type)
    }
}

impl FromStr for DeviceChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        [DeviceChoice::Auto, DeviceChoice::Gpu, DeviceChoice::Cpu]
            .into_iter()
            .find(|c| c.to_string() == s)
            .ok_or_else(|| Error::param("device", format!("`{s}`: one of auto, gpu, cpu")))
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DeviceChoice::Auto => "auto",
            DeviceChoice::Gpu => "gpu",
            DeviceChoice::Cpu => "cpu",
        })
    }
}

impl RenderDevice {
    /// `"gpu"` or `"cpu"`.
    pub fn name(self) -> &'static str {
        match self {
            RenderDevice::Gpu => "gpu",
            RenderDevice::Cpu => "cpu",
        }
    }

    /// For logs and tables: `GPU renderer (wgpu)` or `CPU renderer (native, N threads)`.
    pub fn describe(self) -> String {
        match self {
            RenderDevice::Gpu => "GPU renderer (WGSL on the wgpu device)".into(),
            RenderDevice::Cpu => format!(
                "CPU renderer (native, rayon over {} threads)",
                rayon::current_num_threads()
            ),
        }
    }
}

/// The light field itself, where it is rendered.
enum Backend {
    /// Uploaded, with the pipelines of its layout.
    Gpu {
        field: GpuField,
        renderer: Arc<FieldRenderer>,
    },
    /// In host memory, for the CPU renderer.
    Cpu(CpuField),
}

/// A loaded field on a device.
pub struct FieldSession {
    /// The attributes every parameterization shares (space, frame, parameterization, CT...).
    pub meta: CommonMeta,
    /// The layout's own attributes as its store holds them (the samples themselves live on the
    /// device only, the host copy dropped after the upload; or, for the CPU renderer, in host
    /// memory only).
    pub layout_attributes: serde_json::Value,
    pub bytes_on_disk: u64,
    pub total_samples: u64,
    /// Ray-march step of the fallback, voxels.
    pub fallback_step_vox: f32,
    backend: Backend,
    fallback: Option<(GpuRaymarcher, GpuVolume)>,
    /// A two-material field's bone channel, resident as a session of its own (its fallback
    /// ray-marches the CT's bone part).
    bone: Option<Box<FieldSession>>,
    /// The maps of its beams, over the longest whole-density and bone path lengths the field
    /// stores (mm; mm·g/cm³; 1 for a one-material field).
    maps: BeamMaps,
    /// The CT's bone part on the device, for the fallback of a two-material field the CPU
    /// renders (the GPU's bone channel session has its own).
    bone_fallback: Option<GpuVolume>,
    /// The beam-map pipeline of a two-material field the GPU renders (both channels mapped
    /// where they were rendered).
    beam_gpu: Option<Arc<GpuBeamMap>>,
}

impl FieldSession {
    /// Opens `path` (any parameterization), rendered where `choice` says (resolved for
    /// `device`'s adapter) with the pipelines of `renderers` (shared between sessions); with
    /// `ct`, checks the field was baked from it and keeps the CT on the device for the ray-march
    /// fallback.
    pub fn open(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        path: &Path,
        ct: Option<&Volume>,
        renderers: &Renderers,
        choice: DeviceChoice,
    ) -> Result<Self> {
        // `AnyField::open` has checked the field against `ct`.
        let field = AnyField::open(path, ct)?;
        Self::of_checked_field(device, queue, field, ct, renderers, choice)
    }

    /// A session of a field already loaded (with `ct`: the CT it was baked from, for the
    /// fallback; checked against the field's content hash).
    pub fn of_field(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        field: AnyField,
        ct: Option<&Volume>,
        renderers: &Renderers,
        choice: DeviceChoice,
    ) -> Result<Self> {
        if let Some(why) = ct_mismatch(&field.common().ct, ct) {
            return Err(Error::param("ct", why));
        }
        Self::of_checked_field(device, queue, field, ct, renderers, choice)
    }

    /// [`FieldSession::of_field`] for a field already checked against `ct` (by
    /// [`AnyField::open`] with the same `ct`): the CT is not hashed again. Uploaded for the GPU
    /// renderer, or kept in host memory for the CPU renderer (nothing of the field is uploaded
    /// then; the fallback's CT still is).
    pub fn of_checked_field(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        mut field: AnyField,
        ct: Option<&Volume>,
        renderers: &Renderers,
        choice: DeviceChoice,
    ) -> Result<Self> {
        let bone_max = match &field {
            AnyField::TwoPlane(f) => f.bone.as_ref().map(SampleData::max_mm),
            AnyField::Dpp(f) => f.bone.as_ref().map(SampleData::max_mm),
        };
        let whole = DensityPart::Whole;
        let Some(bone_max) = bone_max else {
            return Self::of_channel(device, queue, field, ct, renderers, choice, whole);
        };
        let path_range = [field.samples().max_mm(), bone_max];
        let bone_part = DensityPart::Of(Material::Bone);
        let mut session = match choice.resolve_for(device) {
            // The GPU renders each channel as a field of its own.
            RenderDevice::Gpu => {
                let bone_field = field.take_bone_channel().expect("a bone channel");
                let bone =
                    Self::of_channel(device, queue, bone_field, ct, renderers, choice, bone_part)?;
                let mut s = Self::of_channel(device, queue, field, ct, renderers, choice, whole)?;
                s.bone = Some(Box::new(bone));
                s.beam_gpu = Some(renderers.beam_map(device)?);
                s
            }
            // The CPU renderer keeps both channels and renders them with the same taps; the
            // fallback ray-marches the CT's bone part too.
            RenderDevice::Cpu => {
                let mut s = Self::of_channel(device, queue, field, ct, renderers, choice, whole)?;
                s.bone_fallback = ct
                    .map(|vol| {
                        GpuVolume::upload_part(device, queue, vol, bone_part, RAYMARCH_TEXELS, true)
                    })
                    .transpose()?;
                s
            }
        };
        session.maps = BeamMaps::over(path_range);
        Ok(session)
    }

    /// The session of one channel of a field, its fallback ray-marching `part` of the CT.
    fn of_channel(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        field: AnyField,
        ct: Option<&Volume>,
        renderers: &Renderers,
        choice: DeviceChoice,
        part: DensityPart,
    ) -> Result<Self> {
        let meta = field.common().clone();
        let bytes_on_disk = field.bytes_on_disk();
        let total_samples = field.total_samples();
        let layout_attributes = field.layout_attributes();
        let backend = match choice.resolve_for(device) {
            RenderDevice::Gpu => {
                let gpu = crate::with_field!(&field, f => {
                    GpuField::upload(device, queue, &f.layout, &f.samples)
                })?;
                let renderer = renderers.for_field(device, &gpu)?;
                Backend::Gpu {
                    field: gpu,
                    renderer,
                }
            }
            RenderDevice::Cpu => Backend::Cpu(CpuField::of_field(field)?),
        };
        let fallback = ct
            .map(|vol| -> Result<_> {
                let format = RAYMARCH_TEXELS;
                let rm =
                    GpuRaymarcher::new(device, GpuRaymarcher::preferred_sampling(device, format))?;
                let gv = GpuVolume::upload_part(device, queue, vol, part, format, true)?;
                Ok((rm, gv))
            })
            .transpose()?;
        Ok(FieldSession {
            meta,
            bytes_on_disk,
            total_samples,
            fallback_step_vox: STEP_DEFAULT_VOX,
            layout_attributes,
            backend,
            fallback,
            bone: None,
            maps: BeamMaps::default(),
            bone_fallback: None,
            beam_gpu: None,
        })
    }

    /// Whether it holds a bone channel: a beam through two materials can be rendered from it.
    pub fn has_materials(&self) -> bool {
        self.bone.is_some() || matches!(&self.backend, Backend::Cpu(f) if f.has_bone())
    }

    /// What maps its path lengths to pixels under `beam` (a spectrum's table over the longest
    /// paths it stores).
    pub fn beam_map(&self, beam: &Beam) -> Arc<BeamMap> {
        self.maps.get(beam)
    }

    /// The images of `quantity` under `map` ([`FieldSession::beam_map`]) at `poses`
    /// ([`FieldSession::path_lengths`] mapped). Returns per pose how it was rendered.
    #[allow(clippy::too_many_arguments)]
    pub fn render_beam(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: Fallback,
        map: &Arc<BeamMap>,
        quantity: Quantity,
    ) -> Result<(Vec<f32>, Vec<RenderedBy>)> {
        if map.two_materials() && quantity != Quantity::Wepl {
            let how = self.plan(geo, poses, fallback)?;
            if how.iter().all(|h| *h == RenderedBy::LightField) {
                if let Backend::Cpu(f) = &self.backend {
                    if f.has_bone() {
                        // Both channels in one pass, mapped straight from the interleaved pairs.
                        let pairs = render_pairs(f, geo, poses.iter());
                        return Ok((map.images_of_pairs(quantity, &pairs)?, how));
                    }
                }
                // Both channels on the device, mapped there; only the pixels come back.
                let mapped =
                    self.with_channels_on_device(device, queue, geo, poses, |g, w, b, n| {
                        g.apply(device, queue, map, quantity, w, b, n)
                    })?;
                if let Some(pixels) = mapped {
                    return Ok((pixels, how));
                }
            }
        }
        let (lengths, how) =
            self.path_lengths(device, queue, geo, poses, fallback, map.two_materials())?;
        let images = crate::render::materials::to_quantity(map, quantity, lengths)?;
        Ok((images, how))
    }

    /// Both channels of `poses` (checked: in the space) rendered on the device, then `then` of
    /// the beam-map pipeline, the whole's and the bone part's images and their pixel count;
    /// `None` where the GPU does not render this field's two channels or they need more than
    /// one dispatch.
    fn with_channels_on_device<R>(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        geo: &BeamGeometry,
        poses: &[Pose],
        then: impl FnOnce(&GpuBeamMap, &wgpu::Buffer, &wgpu::Buffer, usize) -> Result<R>,
    ) -> Result<Option<R>> {
        let (Backend::Gpu { field, renderer }, Some(bone), Some(beam_gpu)) =
            (&self.backend, &self.bone, &self.beam_gpu)
        else {
            return Ok(None);
        };
        let Backend::Gpu {
            field: bone_field,
            renderer: bone_renderer,
        } = &bone.backend
        else {
            return Ok(None);
        };
        let fans: Vec<FanBeam> = poses
            .iter()
            .map(|p| FanBeam::from(&geo.ray_fan_beam(p)))
            .collect();
        let (cols, rows) = (geo.detector.cols, geo.detector.rows);
        let total: Option<wgpu::Buffer> =
            renderer.render(device, queue, field, &fans, cols, rows)?;
        let Some(total) = total else {
            return Ok(None);
        };
        // The bone channel's render reuses the renderer's output: the whole's is copied first.
        let n_px = geo.detector.len() * poses.len();
        let bytes = n_px as u64 * 4;
        let whole = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("lfdrr whole-density paths"),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(&total, 0, &whole, 0, bytes);
        queue.submit([encoder.finish()]);
        let bone_paths: Option<wgpu::Buffer> =
            bone_renderer.render(device, queue, bone_field, &fans, cols, rows)?;
        let Some(bone_paths) = bone_paths else {
            return Ok(None);
        };
        then(beam_gpu, &whole, &bone_paths, n_px).map(Some)
    }

    /// The path-length images of `poses`: the WEPL (mm), or with `two_materials` the water and
    /// bone parts' (mm·g/cm³; the bone channel rendered with the same lattice and taps, the
    /// water part the whole less the bone), as [`crate::render::materials::to_quantity`] takes
    /// them. Refused for two materials by a field of one.
    pub fn path_lengths(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: Fallback,
        two_materials: bool,
    ) -> Result<(Vec<Vec<f32>>, Vec<RenderedBy>)> {
        if !two_materials {
            let (total, how) = self.render(device, queue, geo, poses, fallback)?;
            return Ok((vec![total], how));
        }
        if let Backend::Cpu(f) = &self.backend {
            if f.has_bone() {
                return self.path_lengths_cpu(f, device, queue, geo, poses, fallback);
            }
        }
        let Some(bone) = &self.bone else {
            return Err(crate::request::field_without_materials());
        };
        let (mut water, how) = self.render(device, queue, geo, poses, fallback)?;
        let step = self.fallback_step_vox;
        let bone_paths = bone.render_at(device, queue, geo, poses, fallback, step)?;
        (water.iter_mut().zip(&bone_paths)).for_each(|(w, b)| *w = water_part(*w, *b));
        Ok((vec![water, bone_paths], how))
    }

    /// [`FieldSession::path_lengths`] of two materials on the CPU renderer: both channels in
    /// one pass for the poses the field covers, the fallback's ray-march of both parts for
    /// the others.
    fn path_lengths_cpu(
        &self,
        f: &CpuField,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: Fallback,
    ) -> Result<(Vec<Vec<f32>>, Vec<RenderedBy>)> {
        let how = self.plan(geo, poses, fallback)?;
        let n_px = geo.detector.len();
        let mut water = vec![0.0f32; n_px * poses.len()];
        let mut bone = vec![0.0f32; n_px * poses.len()];
        let (by_field, by_march): (Vec<usize>, Vec<usize>) =
            (0..poses.len()).partition(|&i| how[i] == RenderedBy::LightField);
        if !by_field.is_empty() {
            let both = render_pairs(f, geo, by_field.iter().map(|&i| &poses[i]));
            for (n, &i) in by_field.iter().enumerate() {
                let pairs = both[2 * n * n_px..2 * (n + 1) * n_px].chunks_exact(2);
                let dst = (water[i * n_px..].iter_mut()).zip(bone[i * n_px..].iter_mut());
                for ((w, b), pair) in dst.zip(pairs) {
                    (*w, *b) = (water_part(pair[0], pair[1]), pair[1]);
                }
            }
        }
        if !by_march.is_empty() {
            let (Some((march, whole)), Some(bone_volume)) = (&self.fallback, &self.bone_fallback)
            else {
                return Err(no_ct_for_fallback());
            };
            let group: Vec<Pose> = by_march.iter().map(|&i| poses[i]).collect();
            let project = |volume| {
                let rm = Raymarch::new(device, queue, march, volume, self.fallback_step_vox);
                rm.project(geo, &group)
            };
            let (total, bone_paths) = (project(whole)?, project(bone_volume)?);
            for (n, &i) in by_march.iter().enumerate() {
                for p in 0..n_px {
                    let (t, b) = (total[n * n_px + p], bone_paths[n * n_px + p]);
                    (water[i * n_px + p], bone[i * n_px + p]) = (water_part(t, b), b);
                }
            }
        }
        Ok((vec![water, bone], how))
    }

    /// [`FieldSession::render`]'s images with the fallback ray-marching at `step_vox`.
    fn render_at(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: Fallback,
        step_vox: f32,
    ) -> Result<Vec<f32>> {
        self.plan(geo, poses, fallback)?;
        if fallback == Fallback::Raymarch && self.has_ct() {
            let mut p = self.projector_with_fallback(device, queue)?;
            p.fallback.step_vox = step_vox;
            return Ok(p.project_marked(geo, poses)?.0);
        }
        self.projector(device, queue).project(geo, poses)
    }

    /// Bytes resident on the device for the field (windows + samples); 0 for the CPU renderer.
    pub fn device_bytes(&self) -> u64 {
        let bone = self.bone.as_ref().map_or(0, |b| b.device_bytes());
        bone + match &self.backend {
            Backend::Gpu { field, .. } => field.device_bytes,
            Backend::Cpu(_) => 0,
        }
    }

    /// Bytes of the field in host memory (windows + samples): the CPU renderer's; 0 for the GPU.
    pub fn host_bytes(&self) -> u64 {
        let bone = self.bone.as_ref().map_or(0, |b| b.host_bytes());
        bone + match &self.backend {
            Backend::Gpu { .. } => 0,
            Backend::Cpu(f) => f.host_bytes(),
        }
    }

    /// Where the light field is rendered.
    pub fn render_device(&self) -> RenderDevice {
        match &self.backend {
            Backend::Gpu { .. } => RenderDevice::Gpu,
            Backend::Cpu(_) => RenderDevice::Cpu,
        }
    }

    /// Bytes of output and staging buffers its renderers keep for their next render (the GPU
    /// renderer's, shared with the fields of its kind, and the fallback's ray-march).
    pub fn pooled_bytes(&self) -> u64 {
        let renderer = match &self.backend {
            Backend::Gpu { renderer, .. } => renderer.pooled_bytes(),
            Backend::Cpu(_) => 0,
        };
        renderer + self.fallback.as_ref().map_or(0, |(m, _)| m.pooled_bytes())
    }

    /// Drops those buffers: after a burst of large work (a registration).
    pub fn release_buffers(&self) {
        if let Backend::Gpu { renderer, .. } = &self.backend {
            renderer.release_buffers();
        }
        if let Some((m, _)) = &self.fallback {
            m.release_buffers();
        }
    }

    /// Whether a CT is loaded for the fallback.
    pub fn has_ct(&self) -> bool {
        self.fallback.is_some()
    }

    /// For headers and logs: `lightfield-2pp`, `lightfield-dpp`, `lightfield-dpp-equal-area`
    /// or `raymarch-fallback`.
    pub fn method_name(&self, how: RenderedBy) -> String {
        method_name(how, &self.meta.parameterization)
    }

    /// Checks every pose; returns, per pose, how it will be rendered. Errors name the bound.
    /// [`Fallback::Clamp`] is a registration's (it moves the pose before it is rendered): here it
    /// refuses as [`Fallback::Refuse`] does.
    pub fn plan(
        &self,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: Fallback,
    ) -> Result<Vec<RenderedBy>> {
        let fallback = fallback == Fallback::Raymarch;
        poses
            .iter()
            .enumerate()
            .map(
                |(i, p)| match check_request_in(&self.meta.space, &self.meta.frame, geo, p) {
                    Ok(()) => Ok(RenderedBy::LightField),
                    Err(Error::OutsideSpace(why)) if fallback && self.has_ct() => {
                        tracing::debug!("pose {i}: {why}; ray-march fallback");
                        Ok(RenderedBy::RaymarchFallback)
                    }
                    Err(Error::OutsideSpace(why)) if fallback => Err(Error::OutsideSpace(format!(
                        "{why} (the fallback needs the CT, none is loaded)"
                    ))),
                    Err(e) => Err(e),
                },
            )
            .collect()
    }

    /// The light field alone as a [`Projector`] (no fallback).
    pub fn projector<'a>(
        &'a self,
        device: &'a wgpu::Device,
        queue: &'a wgpu::Queue,
    ) -> LightFieldProjector<'a> {
        LightFieldProjector {
            device,
            queue,
            session: self,
        }
    }

    /// The light field with the ray-march of the loaded CT as its fallback, as one
    /// [`Projector`]; refused when no CT is loaded.
    pub fn projector_with_fallback<'a>(
        &'a self,
        device: &'a wgpu::Device,
        queue: &'a wgpu::Queue,
    ) -> Result<WithFallback<LightFieldProjector<'a>, Raymarch<'a>>> {
        let Some((march, volume)) = self.fallback.as_ref() else {
            return Err(no_ct_for_fallback());
        };
        Ok(WithFallback {
            primary: self.projector(device, queue),
            fallback: Raymarch::new(device, queue, march, volume, self.fallback_step_vox),
        })
    }

    /// The line integral of `beam` (two materials) as a [`Projector`]: both channels with the
    /// same taps, mapped by the beam's map; poses outside the space ray-marched through the
    /// CT's parts with [`Fallback::Raymarch`] (refused otherwise, for a registration to clamp).
    /// Refused by a field of one material.
    pub fn beam_projector<'a>(
        &'a self,
        device: &'a wgpu::Device,
        queue: &'a wgpu::Queue,
        beam: &Beam,
        fallback: Fallback,
    ) -> Result<FieldBeamProjector<'a>> {
        if beam.two_materials() && !self.has_materials() {
            return Err(crate::request::field_without_materials());
        }
        Ok(FieldBeamProjector {
            device,
            queue,
            session: self,
            map: self.beam_map(beam),
            label: beam.describe(),
            fallback,
        })
    }

    /// Renders `poses` (WEPL mm, concatenated) in one submission per method, checking coverage;
    /// with [`Fallback::Raymarch`], poses outside the space are ray-marched through the CT (which must be
    /// loaded). Returns per pose how it was rendered.
    pub fn render(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: Fallback,
    ) -> Result<(Vec<f32>, Vec<RenderedBy>)> {
        let how = self.plan(geo, poses, fallback)?;
        let images = if fallback == Fallback::Raymarch && self.has_ct() {
            self.projector_with_fallback(device, queue)?
                .project_marked(geo, poses)?
                .0
        } else {
            self.projector(device, queue).project(geo, poses)?
        };
        Ok((images, how))
    }
}

/// The refusal of a fallback with no CT loaded.
fn no_ct_for_fallback() -> Error {
    Error::param(
        "fallback",
        "the ray-march fallback needs the CT the field was baked from; none is loaded",
    )
}

/// Both channels of a two-material CPU field at `poses` (checked), interleaved per pixel.
fn render_pairs<'a>(
    f: &CpuField,
    geo: &BeamGeometry,
    poses: impl Iterator<Item = &'a Pose>,
) -> Vec<f32> {
    let fans: Vec<FanBeam> = poses.map(|p| FanBeam::from(&geo.ray_fan_beam(p))).collect();
    let (cols, rows) = (geo.detector.cols, geo.detector.rows);
    f.render_two(&fans, cols, rows).expect("a bone channel")
}

/// A resident light field as a [`Projector`]: every pose must lie in its projection space.
pub struct LightFieldProjector<'a> {
    device: &'a wgpu::Device,
    queue: &'a wgpu::Queue,
    session: &'a FieldSession,
}

impl LightFieldProjector<'_> {
    /// The fans of `poses` in the beam (light-field) frame, once every pose is checked.
    fn checked_fans(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<FanBeam>> {
        for p in poses {
            self.check(geo, p)?;
        }
        Ok(poses
            .iter()
            .map(|p| FanBeam::from(&geo.ray_fan_beam(p)))
            .collect())
    }
}

impl Projector for LightFieldProjector<'_> {
    fn name(&self) -> String {
        let m = &self.session.meta;
        let cpu = match self.session.render_device() {
            RenderDevice::Gpu => "",
            RenderDevice::Cpu => ", CPU renderer",
        };
        format!(
            "{} light field ({}{cpu})",
            m.parameterization, m.sample_type
        )
    }

    fn check(&self, geo: &BeamGeometry, pose: &Pose) -> Result<()> {
        let m = &self.session.meta;
        check_request_in(&m.space, &m.frame, geo, pose)
    }

    fn project(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<f32>> {
        let fans = self.checked_fans(geo, poses)?;
        let s = self.session;
        let (cols, rows) = (geo.detector.cols, geo.detector.rows);
        let out = match &s.backend {
            Backend::Gpu { field, renderer } => {
                renderer.render(self.device, self.queue, field, &fans, cols, rows)?
            }
            Backend::Cpu(field) => field.render(&fans, cols, rows),
        };
        check_finite(&out, geo, poses)?;
        Ok(out)
    }

    fn project_on_device(
        &self,
        geo: &BeamGeometry,
        poses: &[Pose],
    ) -> Result<Option<wgpu::Buffer>> {
        let fans = self.checked_fans(geo, poses)?;
        let Backend::Gpu { field, renderer } = &self.session.backend else {
            // Rendered on the host: the caller projects instead.
            return Ok(None);
        };
        let (cols, rows) = (geo.detector.cols, geo.detector.rows);
        renderer.render(self.device, self.queue, field, &fans, cols, rows)
    }
}

/// A coverage error for the first image of `poses` with a pixel read outside the stored
/// windows (NaN), image by image, in parallel.
fn check_finite(images: &[f32], geo: &BeamGeometry, poses: &[Pose]) -> Result<()> {
    use rayon::prelude::*;
    let bad = images
        .par_chunks(geo.detector.len().max(1))
        .zip(poses)
        .map(|(img, p)| (p, img.iter().filter(|v| !v.is_finite()).count()))
        .find_first(|(_, bad)| *bad > 0);
    match bad {
        Some((p, bad)) => Err(Error::Coverage(format!(
            "pose {p}: {bad} pixels read outside the stored light field"
        ))),
        None => Ok(()),
    }
}

/// A two-material field's line integral of one beam as a [`Projector`]
/// ([`FieldSession::beam_projector`]): rendered and mapped on the host.
pub struct FieldBeamProjector<'a> {
    device: &'a wgpu::Device,
    queue: &'a wgpu::Queue,
    session: &'a FieldSession,
    map: Arc<BeamMap>,
    label: String,
    fallback: Fallback,
}

impl Projector for FieldBeamProjector<'_> {
    fn name(&self) -> String {
        let lf = self.session.projector(self.device, self.queue).name();
        match self.fallback {
            Fallback::Raymarch => format!("{lf} (else ray-march), {}", self.label),
            _ => format!("{lf}, {}", self.label),
        }
    }

    fn check(&self, geo: &BeamGeometry, pose: &Pose) -> Result<()> {
        self.session
            .plan(geo, std::slice::from_ref(pose), self.fallback)
            .map(drop)
    }

    /// On the device where the GPU renders both channels and every pose is in the space.
    fn project_on_device(
        &self,
        geo: &BeamGeometry,
        poses: &[Pose],
    ) -> Result<Option<wgpu::Buffer>> {
        let how = self.session.plan(geo, poses, self.fallback)?;
        if how.iter().any(|h| *h != RenderedBy::LightField) {
            return Ok(None);
        }
        let (device, queue) = (self.device, self.queue);
        let line = Quantity::LineIntegral;
        self.session
            .with_channels_on_device(device, queue, geo, poses, |g, w, b, n| {
                g.apply(device, queue, &self.map, line, w, b, n)
            })
    }

    fn project(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<f32>> {
        let s = self.session;
        let quantity = Quantity::LineIntegral;
        let (out, _) = s.render_beam(
            self.device,
            self.queue,
            geo,
            poses,
            self.fallback,
            &self.map,
            quantity,
        )?;
        check_finite(&out, geo, poses)?;
        Ok(out)
    }
}
