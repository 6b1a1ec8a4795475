//! A light field resident on a device, ready to answer render requests: the CLI's
//! `render --field` and the DRR service share it. Holds the long-lived pipelines apart from
//! the per-request data, and optionally the CT (on the device) for the ray-march fallback.

use std::path::Path;

use super::field::{check_request, FieldMeta, LightField2pp};
use super::gpu_types::FanBeam;
use super::render_2pp::{GpuSlab2pp, Slab2ppRenderer};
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
    /// For headers and logs.
    pub fn name(self) -> &'static str {
        match self {
            RenderedBy::LightField => "lightfield-2pp",
            RenderedBy::RaymarchFallback => "raymarch-fallback",
        }
    }
}

/// A loaded field on a device.
pub struct FieldSession {
    pub meta: FieldMeta,
    pub bytes_on_disk: u64,
    pub total_samples: u64,
    gpu: GpuSlab2pp,
    renderer: Slab2ppRenderer,
    fallback: Option<(GpuRaymarcher, GpuVolume)>,
}

impl FieldSession {
    /// Opens `path` and uploads it; with `ct`, checks the field was baked from it and keeps the
    /// CT on the device for the ray-march fallback.
    pub fn open(device: &wgpu::Device, queue: &wgpu::Queue, path: &Path, ct: Option<&Volume>) -> Result<Self> {
        let field = LightField2pp::open(path, ct)?;
        let gpu = GpuSlab2pp::upload(device, queue, &field.layout, &field.samples)?;
        let renderer = Slab2ppRenderer::new(device)?;
        let fallback = match ct {
            Some(vol) => {
                let format = TexelFormat::R32Float;
                let rm = GpuRaymarcher::new(device, GpuRaymarcher::preferred_sampling(device, format))?;
                Some((rm, GpuVolume::upload(device, queue, vol, format)?))
            }
            None => None,
        };
        Ok(FieldSession {
            meta: field.meta,
            bytes_on_disk: field.bytes_on_disk,
            total_samples: field.layout.total_samples,
            gpu,
            renderer,
            fallback,
        })
    }

    /// Bytes resident on the device for the field (windows + samples).
    pub fn device_bytes(&self) -> u64 {
        self.gpu.device_bytes
    }

    /// Whether a CT is loaded for the fallback.
    pub fn has_ct(&self) -> bool {
        self.fallback.is_some()
    }

    /// Checks every pose; returns, per pose, how it will be rendered. Errors name the bound.
    pub fn plan(&self, geo: &BeamGeometry, poses: &[Pose], fallback: bool) -> Result<Vec<RenderedBy>> {
        poses
            .iter()
            .enumerate()
            .map(|(i, p)| match check_request(&self.meta, geo, p) {
                Ok(()) => Ok(RenderedBy::LightField),
                Err(Error::OutsideSpace(why)) if fallback && self.has_ct() => {
                    tracing::debug!("pose {i}: {why}; ray-march fallback");
                    Ok(RenderedBy::RaymarchFallback)
                }
                Err(Error::OutsideSpace(why)) if fallback => {
                    Err(Error::OutsideSpace(format!("{why} (the fallback needs the CT, none is loaded)")))
                }
                Err(e) => Err(e),
            })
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
        let lf: Vec<usize> = (0..poses.len()).filter(|&i| how[i] == RenderedBy::LightField).collect();
        let rm: Vec<usize> = (0..poses.len()).filter(|&i| how[i] == RenderedBy::RaymarchFallback).collect();
        let mut images = vec![0.0f32; n_px * poses.len()];
        if !lf.is_empty() {
            let fans: Vec<FanBeam> = lf.iter().map(|&i| FanBeam::from(&geo.ray_fan_beam(&poses[i]))).collect();
            let out = self.renderer.render(device, queue, &self.gpu, &fans, cols, rows)?;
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
