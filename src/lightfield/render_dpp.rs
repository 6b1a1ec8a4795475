//! Rendering from a baked DPP light field: per pixel, the ray's direction gives fractional
//! (φ, w) lattice indices and its crossing with the plane P gives (u, v) in each of the four
//! neighbouring directions' own grids; bilinear in each, bilinear across them: 16 taps.
//! GPU host (`GpuDpp`, `DppRenderer`, `shaders/render_dpp.wgsl`) and its CPU twin
//! (`render_dpp_cpu`); the paged upload and the dispatch are the 2PP's (`render_2pp.rs`).

use glam::{Vec2, Vec3};

use super::bake_dpp::dpp_steps;
use super::gpu_types::{DppParams, FanBeam, RenderParamsDpp, WindowGpu};
use super::layout_dpp::DppLayout;
use super::render_2pp::{PagedRenderer, SampleData, SamplePages};
use super::store::SampleType;
use crate::error::Result;

/// CPU twin of `dpp_dir_coords` (shaders/shared/dpp.wgsl): fractional direction index (φ, w)
/// relative to the first direction of a unit direction `d` (d.z > 0).
pub fn dpp_dir_coords(p: &DppParams, d: Vec3) -> Vec2 {
    let w = if p.equal_area == 0 {
        d.y.atan2(Vec2::new(d.x, d.z).length())
    } else {
        d.y
    };
    Vec2::new(d.x.atan2(d.z), w) / p.dir_step
        - Vec2::new(p.dir_first[0] as f32, p.dir_first[1] as f32)
}

/// CPU twin of `render_dpp.wgsl` for one fan (beam frame): WEPL in mm, NaN where a tap falls
/// outside the stored windows.
pub fn render_dpp_cpu(
    layout: &DppLayout,
    samples: &SampleData,
    fan: &FanBeam,
    cols: u32,
    rows: u32,
) -> Vec<f32> {
    use rayon::prelude::*;
    let p = DppParams::from(layout);
    let windows: Vec<WindowGpu> = layout.windows.iter().map(WindowGpu::from).collect();
    let v3 = |a: [f32; 4]| Vec3::new(a[0], a[1], a[2]);
    let (src, p00, cs, rs) = (
        v3(fan.source),
        v3(fan.pixel00),
        v3(fan.col_step),
        v3(fan.row_step),
    );
    let mix = |a: f32, b: f32, t: f32| a * (1.0 - t) + b * t;
    let mut out = vec![0.0f32; cols as usize * rows as usize];
    out.par_chunks_mut(cols as usize)
        .enumerate()
        .for_each(|(y, line)| {
            for (x, px) in line.iter_mut().enumerate() {
                let pix = p00 + cs * x as f32 + rs * y as f32;
                let ray = pix - src;
                let fd = dpp_dir_coords(&p, if ray.z < 0.0 { -ray } else { ray }.normalize());
                let fd0 = fd.floor();
                let f = fd - fd0;
                if fd0.x < 0.0
                    || fd0.y < 0.0
                    || fd0.x + 1.0 >= p.dir_count[0] as f32
                    || fd0.y + 1.0 >= p.dir_count[1] as f32
                {
                    *px = f32::NAN;
                    continue;
                }
                let pos =
                    Vec2::new(src.x, src.y) + Vec2::new(ray.x, ray.y) * ((0.0 - src.z) / ray.z);
                let (j, i) = (fd0.x as u32, fd0.y as u32);
                let n_phi = p.dir_first[0] + j as i32;
                let n_w = p.dir_first[1] + i as i32;
                let row = p.dir_count[0];
                let mut ok = true;
                let mut bilinear = |dir: u32, steps: Vec2| -> f32 {
                    let w = windows[dir as usize];
                    let uv = pos / steps;
                    let uv0 = uv.floor();
                    let fuv = uv - uv0;
                    let (du, dv) = (uv0.x as i32 - w.u0, uv0.y as i32 - w.v0);
                    if du < 0 || dv < 0 || du + 1 >= w.nu as i32 || dv + 1 >= w.nv as i32 {
                        ok = false;
                        return 0.0;
                    }
                    let base = (w.offset + dv as u32 * w.nu + du as u32) as usize;
                    let a = samples.fetch(base);
                    let b = samples.fetch(base + 1);
                    let c = samples.fetch(base + w.nu as usize);
                    let d = samples.fetch(base + w.nu as usize + 1);
                    mix(mix(a, b, fuv.x), mix(c, d, fuv.x), fuv.y)
                };
                let v00 = bilinear(i * row + j, dpp_steps(&p, n_phi, n_w));
                let v10 = bilinear(i * row + j + 1, dpp_steps(&p, n_phi + 1, n_w));
                let v01 = bilinear((i + 1) * row + j, dpp_steps(&p, n_phi, n_w + 1));
                let v11 = bilinear((i + 1) * row + j + 1, dpp_steps(&p, n_phi + 1, n_w + 1));
                *px = if ok {
                    mix(mix(v00, v10, f.x), mix(v01, v11, f.x), f.y)
                } else {
                    f32::NAN
                };
            }
        });
    out
}

/// A DPP field on the device: window table and sample pages, uploaded once.
pub struct GpuDpp {
    pub params: DppParams,
    pub sample_type: SampleType,
    pub scale: f32,
    pages: SamplePages,
    /// Bytes uploaded (windows + samples).
    pub device_bytes: u64,
}

impl GpuDpp {
    /// Uploads a layout's windows and its samples, split into storage pages; refuses a field
    /// whose pages do not fit the device's storage binding or buffer limits.
    pub fn upload(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        layout: &DppLayout,
        samples: &SampleData,
    ) -> Result<Self> {
        let pages = SamplePages::upload(
            device,
            queue,
            &layout.windows,
            layout.total_samples,
            samples,
            "DPP",
        )?;
        Ok(GpuDpp {
            params: DppParams::from(layout),
            sample_type: samples.sample_type(),
            scale: samples.scale(),
            device_bytes: pages.device_bytes,
            pages,
        })
    }
}

/// The DPP render pipelines, one per sample type (built once).
pub struct DppRenderer {
    inner: PagedRenderer,
}

impl DppRenderer {
    /// Builds the pipelines for every sample type.
    pub fn new(device: &wgpu::Device) -> Result<Self> {
        Ok(DppRenderer {
            inner: PagedRenderer::new(device, "render_dpp.wgsl", "DPP")?,
        })
    }

    /// Renders the fans (beam frame) from `field`: WEPL in mm, fan after fan. Output chunked to
    /// the storage binding limit. A NaN pixel means a tap fell outside the stored windows.
    pub fn render(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        field: &GpuDpp,
        fans: &[FanBeam],
        cols: u32,
        rows: u32,
    ) -> Result<Vec<f32>> {
        self.inner.render(
            device,
            queue,
            &field.pages,
            field.sample_type,
            |n| RenderParamsDpp {
                dpp: field.params,
                cols,
                rows,
                n_fans: n,
                scale: field.scale,
            },
            fans,
            cols,
            rows,
        )
    }
}
