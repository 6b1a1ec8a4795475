//! A light field resident on a device, ready to answer render requests: the CLI's
//! `render --field` and the DRR service share it. Holds the long-lived pipelines apart from
//! the per-request data, and optionally the CT (on the device) for the ray-march fallback.
//!
//! [`AnySession`] holds a field of either parameterization (2PP or DPP, chosen by the store's
//! `parameterization` attribute). [`FieldSession`] is the same session typed for 2PP fields
//! (its `meta` is the 2PP's [`FieldMeta`]), kept for callers written against it.

use std::path::Path;

use super::any::{read_common_meta, AnyField, AnyMeta, CommonMeta};
use super::field::{check_request_in, FieldMeta};
use super::gpu_types::FanBeam;
use super::render_2pp::{GpuSlab2pp, Slab2ppRenderer};
use super::render_dpp::{DppRenderer, GpuDpp};
use crate::error::{Error, Result};
use crate::geometry::{BeamGeometry, Pose};
use crate::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, TexelFormat};
use crate::volume::Volume;

/// How a pose was rendered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RenderedBy {
    LightField,
    /// Outside the projection space; ray-marched through the CT on request.
    RaymarchFallback,
}

impl RenderedBy {
    /// For headers and logs (a 2PP field's name; [`AnySession::method_name`] names every kind).
    pub fn name(self) -> &'static str {
        match self {
            RenderedBy::LightField => "lightfield-2pp",
            RenderedBy::RaymarchFallback => "raymarch-fallback",
        }
    }
}

/// The field's samples and renderer on the device.
enum GpuField {
    TwoPlane(GpuSlab2pp, Slab2ppRenderer),
    Dpp(GpuDpp, DppRenderer),
}

/// A loaded field of either parameterization on a device.
pub struct AnySession {
    /// The attributes every parameterization shares (space, frame, parameterization, CT...).
    pub meta: CommonMeta,
    /// The field's full metadata.
    pub field_meta: AnyMeta,
    pub bytes_on_disk: u64,
    pub total_samples: u64,
    gpu: GpuField,
    fallback: Option<(GpuRaymarcher, GpuVolume)>,
}

impl AnySession {
    /// Opens `path` (2PP or DPP) and uploads it; with `ct`, checks the field was baked from it
    /// and keeps the CT on the device for the ray-march fallback.
    pub fn open(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        path: &Path,
        ct: Option<&Volume>,
    ) -> Result<Self> {
        let field = AnyField::open(path, ct)?;
        let field_meta = field.meta();
        let gpu = match &field {
            AnyField::TwoPlane(f) => GpuField::TwoPlane(
                GpuSlab2pp::upload(device, queue, &f.layout, &f.samples)?,
                Slab2ppRenderer::new(device)?,
            ),
            AnyField::Dpp(f) => GpuField::Dpp(
                GpuDpp::upload(device, queue, &f.layout, &f.samples)?,
                DppRenderer::new(device)?,
            ),
        };
        let fallback = match ct {
            Some(vol) => {
                let format = TexelFormat::R32Float;
                let rm =
                    GpuRaymarcher::new(device, GpuRaymarcher::preferred_sampling(device, format))?;
                Some((rm, GpuVolume::upload(device, queue, vol, format)?))
            }
            None => None,
        };
        Ok(AnySession {
            meta: field_meta.common(),
            field_meta,
            bytes_on_disk: field.bytes_on_disk(),
            total_samples: field.total_samples(),
            gpu,
            fallback,
        })
    }

    /// Bytes resident on the device for the field (windows + samples).
    pub fn device_bytes(&self) -> u64 {
        match &self.gpu {
            GpuField::TwoPlane(f, _) => f.device_bytes,
            GpuField::Dpp(f, _) => f.device_bytes,
        }
    }

    /// Whether a CT is loaded for the fallback.
    pub fn has_ct(&self) -> bool {
        self.fallback.is_some()
    }

    /// For headers and logs: `lightfield-2pp`, `lightfield-dpp`, `lightfield-dpp-equal-area`
    /// or `raymarch-fallback`.
    pub fn method_name(&self, how: RenderedBy) -> &'static str {
        match (how, &self.field_meta) {
            (RenderedBy::RaymarchFallback, _) => RenderedBy::RaymarchFallback.name(),
            (RenderedBy::LightField, AnyMeta::TwoPlane(_)) => "lightfield-2pp",
            (RenderedBy::LightField, AnyMeta::Dpp(m)) => match m.config.grid {
                super::layout_dpp::DirGrid::Spherical => "lightfield-dpp",
                super::layout_dpp::DirGrid::EqualArea => "lightfield-dpp-equal-area",
            },
        }
    }

    /// Checks every pose; returns, per pose, how it will be rendered. Errors name the bound.
    pub fn plan(
        &self,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: bool,
    ) -> Result<Vec<RenderedBy>> {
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

    /// Renders `poses` (WEPL mm, concatenated) in one submission per method, checking coverage.
    pub fn render(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: bool,
        step_vox: f32,
    ) -> Result<(Vec<f32>, Vec<RenderedBy>)> {
        let how = self.plan(geo, poses, fallback)?;
        let (cols, rows) = (geo.detector.cols, geo.detector.rows);
        let n_px = geo.detector.len();
        let lf: Vec<usize> = (0..poses.len())
            .filter(|&i| how[i] == RenderedBy::LightField)
            .collect();
        let rm: Vec<usize> = (0..poses.len())
            .filter(|&i| how[i] == RenderedBy::RaymarchFallback)
            .collect();
        let mut images = vec![0.0f32; n_px * poses.len()];
        if !lf.is_empty() {
            let fans: Vec<FanBeam> = lf
                .iter()
                .map(|&i| FanBeam::from(&geo.ray_fan_beam(&poses[i])))
                .collect();
            let out = match &self.gpu {
                GpuField::TwoPlane(f, r) => r.render(device, queue, f, &fans, cols, rows)?,
                GpuField::Dpp(f, r) => r.render(device, queue, f, &fans, cols, rows)?,
            };
            for (n, &i) in lf.iter().enumerate() {
                let img = &out[n * n_px..(n + 1) * n_px];
                let bad = img.iter().filter(|v| !v.is_finite()).count();
                if bad > 0 {
                    return Err(Error::Coverage(format!(
                        "pose {i} ({}): {bad} pixels read outside the stored light field",
                        poses[i]
                    )));
                }
                images[i * n_px..(i + 1) * n_px].copy_from_slice(img);
            }
        }
        if !rm.is_empty() {
            let (march, vol) = self.fallback.as_ref().expect("planned only with a CT");
            let params: Vec<_> = rm
                .iter()
                .map(|&i| FanParams::new(&vol.voxel_from_world, &geo.ray_fan(&poses[i])))
                .collect();
            let out = march.render(device, queue, vol, &params, cols, rows, step_vox)?;
            for (n, &i) in rm.iter().enumerate() {
                images[i * n_px..(i + 1) * n_px].copy_from_slice(&out[n * n_px..(n + 1) * n_px]);
            }
        }
        Ok((images, how))
    }
}

/// A loaded 2PP field on a device: an [`AnySession`] whose `meta` is the 2PP's [`FieldMeta`].
pub struct FieldSession {
    pub meta: FieldMeta,
    pub bytes_on_disk: u64,
    pub total_samples: u64,
    inner: AnySession,
}

impl FieldSession {
    /// Opens the 2PP field at `path` and uploads it; with `ct`, checks the field was baked from
    /// it and keeps the CT on the device for the ray-march fallback. A DPP field is refused
    /// before anything is uploaded (open it with [`AnySession`]).
    pub fn open(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        path: &Path,
        ct: Option<&Volume>,
    ) -> Result<Self> {
        let p = read_common_meta(path)?.parameterization;
        if p != "2pp" {
            return Err(Error::format(
                path,
                format!(
                    "a `{p}` light field: this session serves 2PP fields (AnySession serves every kind)"
                ),
            ));
        }
        let inner = AnySession::open(device, queue, path, ct)?;
        let AnyMeta::TwoPlane(meta) = inner.field_meta.clone() else {
            return Err(Error::format(path, "changed kind while it was opened"));
        };
        Ok(FieldSession {
            meta,
            bytes_on_disk: inner.bytes_on_disk,
            total_samples: inner.total_samples,
            inner,
        })
    }

    /// Bytes resident on the device for the field (windows + samples).
    pub fn device_bytes(&self) -> u64 {
        self.inner.device_bytes()
    }

    /// Whether a CT is loaded for the fallback.
    pub fn has_ct(&self) -> bool {
        self.inner.has_ct()
    }

    /// Checks every pose; returns, per pose, how it will be rendered. Errors name the bound.
    pub fn plan(
        &self,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: bool,
    ) -> Result<Vec<RenderedBy>> {
        self.inner.plan(geo, poses, fallback)
    }

    /// Renders `poses` (WEPL mm, concatenated) in one submission per method, checking coverage.
    pub fn render(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        geo: &BeamGeometry,
        poses: &[Pose],
        fallback: bool,
        step_vox: f32,
    ) -> Result<(Vec<f32>, Vec<RenderedBy>)> {
        self.inner
            .render(device, queue, geo, poses, fallback, step_vox)
    }
}
