//! Rendering from a baked 2PP light field: the per-pixel plane crossings (a homography of the
//! pixel grid) and quadrilinear interpolation of 16 samples. GPU host (`GpuSlab2pp`,
//! `Slab2ppRenderer`, `shaders/render_2pp.wgsl`) and its CPU twin (`render_2pp_cpu`).
//! The sample types (`SampleData`), the paged upload (`SamplePages`) and the render dispatch
//! (`PagedRenderer`) are shared with the DPP (`render_dpp.rs`).

use wgpu::util::DeviceExt;

use super::gpu_types::{FanBeam, RenderParams, SlabParams, WindowGpu};
use super::layout_2pp::{Slab2ppLayout, Window, PAGE_SAMPLES};
use super::store::SampleType;
use crate::error::{Error, Result};
use crate::gpu::context::with_validation;
use crate::gpu::{readback, shaders};

/// Storage pages the render shader binds.
pub const MAX_PAGES: u64 = 8;

/// The flat sample array in its stored type.
#[derive(Clone, Debug)]
pub enum SampleData {
    F32(Vec<f32>),
    F16(Vec<half::f16>),
    /// Quantized samples and the mm per step.
    U16(Vec<u16>, f32),
}

impl SampleData {
    /// The stored type.
    pub fn sample_type(&self) -> SampleType {
        match self {
            SampleData::F32(_) => SampleType::F32,
            SampleData::F16(_) => SampleType::F16,
            SampleData::U16(..) => SampleType::U16,
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        match self {
            SampleData::F32(v) => v.len(),
            SampleData::F16(v) => v.len(),
            SampleData::U16(v, _) => v.len(),
        }
    }

    /// Whether there is no sample.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The multiplier the shader applies (1 except for u16).
    pub fn scale(&self) -> f32 {
        match self {
            SampleData::U16(_, s) => *s,
            _ => 1.0,
        }
    }

    /// CPU twin of `fetch_sample` in `shaders/shared/samples_*.wgsl`: the value in mm.
    #[inline]
    pub fn fetch(&self, idx: usize) -> f32 {
        match self {
            SampleData::F32(v) => v[idx],
            SampleData::F16(v) => v[idx].to_f32(),
            SampleData::U16(v, s) => v[idx] as f32 * s,
        }
    }

    /// Little-endian bytes, as stored and uploaded.
    pub fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            SampleData::F32(v) => bytemuck::cast_slice(v).to_vec(),
            SampleData::F16(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            SampleData::U16(v, _) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    /// From little-endian bytes.
    pub fn from_le_bytes(t: SampleType, bytes: &[u8], scale: f32) -> Self {
        match t {
            SampleType::F32 => SampleData::F32(
                bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            ),
            SampleType::F16 => SampleData::F16(
                bytes
                    .chunks_exact(2)
                    .map(|c| half::f16::from_le_bytes([c[0], c[1]]))
                    .collect(),
            ),
            SampleType::U16 => SampleData::U16(
                bytes
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect(),
                scale,
            ),
        }
    }

    /// Converts baked f32 samples (mm) to `t`; u16 saturates at 65535 steps of `scale`.
    /// Returns the data and the number of saturated samples.
    pub fn quantize(values: &[f32], t: SampleType, scale: f32) -> (Self, usize) {
        match t {
            SampleType::F32 => (SampleData::F32(values.to_vec()), 0),
            SampleType::F16 => {
                let v: Vec<half::f16> = values.iter().map(|x| half::f16::from_f32(*x)).collect();
                let sat = v.iter().filter(|x| x.is_infinite()).count();
                (SampleData::F16(v), sat)
            }
            SampleType::U16 => {
                let mut sat = 0;
                let v = values
                    .iter()
                    .map(|x| {
                        let q = (x / scale).round();
                        if q > 65535.0 {
                            sat += 1;
                        }
                        q.clamp(0.0, 65535.0) as u16
                    })
                    .collect();
                (SampleData::U16(v, scale), sat)
            }
        }
    }
}

/// CPU twin of `render_2pp.wgsl` for one fan (beam frame): WEPL in mm, NaN where a tap falls
/// outside the stored windows.
pub fn render_2pp_cpu(
    layout: &Slab2ppLayout,
    samples: &SampleData,
    fan: &FanBeam,
    cols: u32,
    rows: u32,
) -> Vec<f32> {
    use rayon::prelude::*;
    let p = SlabParams::from(layout);
    let windows: Vec<WindowGpu> = layout.windows.iter().map(WindowGpu::from).collect();
    let v3 = |a: [f32; 4]| glam::Vec3::new(a[0], a[1], a[2]);
    let (src, p00, cs, rs) = (
        v3(fan.source),
        v3(fan.pixel00),
        v3(fan.col_step),
        v3(fan.row_step),
    );
    let mut out = vec![0.0f32; cols as usize * rows as usize];
    let mix = |a: f32, b: f32, t: f32| a * (1.0 - t) + b * t;
    out.par_chunks_mut(cols as usize)
        .enumerate()
        .for_each(|(y, line)| {
            for (x, px) in line.iter_mut().enumerate() {
                let pix = p00 + cs * x as f32 + rs * y as f32;
                let d = pix - src;
                let st_x = (src.x + d.x * ((p.z_st_mm - src.z) / d.z)) / p.st_step_mm
                    - p.st_first[0] as f32;
                let st_y = (src.y + d.y * ((p.z_st_mm - src.z) / d.z)) / p.st_step_mm
                    - p.st_first[1] as f32;
                let uv_x = (src.x + d.x * ((p.z_uv_mm - src.z) / d.z)) / p.uv_step_mm;
                let uv_y = (src.y + d.y * ((p.z_uv_mm - src.z) / d.z)) / p.uv_step_mm;
                let (s0, t0, u0, v0) = (st_x.floor(), st_y.floor(), uv_x.floor(), uv_y.floor());
                let (fs, ft, fu, fv) = (st_x - s0, st_y - t0, uv_x - u0, uv_y - v0);
                if s0 < 0.0
                    || t0 < 0.0
                    || s0 + 1.0 >= p.st_count[0] as f32
                    || t0 + 1.0 >= p.st_count[1] as f32
                {
                    *px = f32::NAN;
                    continue;
                }
                let (i, j, k, l) = (s0 as u32, t0 as u32, u0 as i32, v0 as i32);
                let row = p.st_count[0];
                let mut ok = true;
                let mut bilinear = |st: u32| -> f32 {
                    let w = windows[st as usize];
                    let (du, dv) = (k - w.u0, l - w.v0);
                    if du < 0 || dv < 0 || du + 1 >= w.nu as i32 || dv + 1 >= w.nv as i32 {
                        ok = false;
                        return 0.0;
                    }
                    let base = (w.offset + dv as u32 * w.nu + du as u32) as usize;
                    let a = samples.fetch(base);
                    let b = samples.fetch(base + 1);
                    let c = samples.fetch(base + w.nu as usize);
                    let d = samples.fetch(base + w.nu as usize + 1);
                    mix(mix(a, b, fu), mix(c, d, fu), fv)
                };
                let v00 = bilinear(j * row + i);
                let v10 = bilinear(j * row + i + 1);
                let v01 = bilinear((j + 1) * row + i);
                let v11 = bilinear((j + 1) * row + i + 1);
                *px = if ok {
                    mix(mix(v00, v10, fs), mix(v01, v11, fs), ft)
                } else {
                    f32::NAN
                };
            }
        });
    out
}

/// A layout's window table and samples on the device, split into storage pages of
/// `PAGE_SAMPLES` (every parameterization shares the paging).
pub struct SamplePages {
    windows: wgpu::Buffer,
    pages: Vec<wgpu::Buffer>,
    /// Bytes uploaded (windows + samples).
    pub device_bytes: u64,
}

impl SamplePages {
    /// Uploads `windows` and `samples` (`total_samples` long); refuses a field whose pages do
    /// not fit the device's storage binding or buffer limits. `what` names the field kind.
    pub fn upload(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        windows: &[Window],
        total_samples: u64,
        samples: &SampleData,
        what: &str,
    ) -> Result<Self> {
        if samples.len() as u64 != total_samples {
            return Err(Error::param(
                "samples",
                format!("{} samples for a layout of {total_samples}", samples.len()),
            ));
        }
        let bytes_per = samples.sample_type().bytes() as u64;
        let n_pages = total_samples.div_ceil(PAGE_SAMPLES).max(1);
        if n_pages > MAX_PAGES {
            return Err(Error::DeviceLimit(format!(
                "{n_pages} pages of {PAGE_SAMPLES} samples: the renderer binds at most {MAX_PAGES}"
            )));
        }
        let limits = device.limits();
        let page_bytes = (PAGE_SAMPLES * bytes_per).min(total_samples.max(1) * bytes_per);
        let limit = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        if page_bytes > limit {
            return Err(Error::DeviceLimit(format!(
                "a light-field page of {} MiB exceeds this device's storage binding limit of {} MiB",
                page_bytes >> 20,
                limit >> 20
            )));
        }
        if limits.max_storage_buffers_per_shader_stage < 3 + MAX_PAGES as u32 {
            return Err(Error::DeviceLimit(format!(
                "the {what} renderer needs {} storage buffers per stage, the device allows {}",
                3 + MAX_PAGES,
                limits.max_storage_buffers_per_shader_stage
            )));
        }
        let bytes = samples.to_le_bytes();
        let page_len = (PAGE_SAMPLES * bytes_per) as usize;
        let windows: Vec<WindowGpu> = windows.iter().map(WindowGpu::from).collect();
        let (windows_buf, pages) = with_validation(device, "light-field upload", || {
            let windows_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("lfdrr light-field windows"),
                contents: bytemuck::cast_slice(&windows),
                usage: wgpu::BufferUsages::STORAGE,
            });
            let mut pages = Vec::new();
            for chunk in bytes.chunks(page_len) {
                // Pad to whole u32 words (16-bit samples are read two per word).
                let mut padded = chunk.to_vec();
                padded.resize(chunk.len().div_ceil(4).max(1) * 4, 0);
                let buf = device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("lfdrr light-field page"),
                    size: padded.len() as u64,
                    usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                });
                queue.write_buffer(&buf, 0, &padded);
                pages.push(buf);
            }
            (windows_buf, pages)
        })?;
        Ok(SamplePages {
            device_bytes: (windows.len() * std::mem::size_of::<WindowGpu>()) as u64
                + bytes.len() as u64,
            windows: windows_buf,
            pages,
        })
    }
}

/// A light field on the device: window table and sample pages, uploaded once.
pub struct GpuSlab2pp {
    pub params: SlabParams,
    pub sample_type: SampleType,
    pub scale: f32,
    pages: SamplePages,
    /// Bytes uploaded (windows + samples).
    pub device_bytes: u64,
}

impl GpuSlab2pp {
    /// Uploads a layout's windows and its samples, split into storage pages; refuses a field
    /// whose pages do not fit the device's storage binding or buffer limits.
    pub fn upload(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        layout: &Slab2ppLayout,
        samples: &SampleData,
    ) -> Result<Self> {
        let pages = SamplePages::upload(
            device,
            queue,
            &layout.windows,
            layout.total_samples,
            samples,
            "2PP",
        )?;
        Ok(GpuSlab2pp {
            params: SlabParams::from(layout),
            sample_type: samples.sample_type(),
            scale: samples.scale(),
            device_bytes: pages.device_bytes,
            pages,
        })
    }
}

/// The render pipelines of a paged light-field shader, one per sample type (built once), with
/// the bindings every such shader has: uniform, fans, output, windows, `MAX_PAGES` pages.
/// Shared by the 2PP and DPP renderers, which differ only in their shader and uniform.
pub struct PagedRenderer {
    pipelines: Vec<(SampleType, wgpu::ComputePipeline)>,
    layout: wgpu::BindGroupLayout,
    dummy: wgpu::Buffer,
    what: &'static str,
}

/// The 2PP render pipelines, one per sample type (built once).
pub struct Slab2ppRenderer {
    inner: PagedRenderer,
}

fn samples_include(t: SampleType) -> &'static str {
    match t {
        SampleType::F32 => "shared/samples_f32.wgsl",
        SampleType::F16 => "shared/samples_f16.wgsl",
        SampleType::U16 => "shared/samples_u16.wgsl",
    }
}

impl PagedRenderer {
    /// Builds the pipelines of `shader` for every sample type; `what` names the field kind in
    /// labels and errors.
    pub fn new(device: &wgpu::Device, shader: &str, what: &'static str) -> Result<Self> {
        let entry = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let ro = wgpu::BufferBindingType::Storage { read_only: true };
        let mut entries = vec![
            entry(0, wgpu::BufferBindingType::Uniform),
            entry(1, ro),
            entry(2, wgpu::BufferBindingType::Storage { read_only: false }),
            entry(3, ro),
        ];
        for p in 0..MAX_PAGES as u32 {
            entries.push(entry(4 + p, ro));
        }
        let mut wgsl = Vec::new();
        for t in [SampleType::F32, SampleType::F16, SampleType::U16] {
            wgsl.push((
                t,
                shaders::compose_with(shader, &[("SAMPLES", samples_include(t))])?,
            ));
        }
        with_validation(device, &format!("{what} render pipelines"), || {
            let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(shader),
                entries: &entries,
            });
            let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(shader),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
            let mut pipelines = Vec::new();
            for (t, source) in &wgsl {
                let module = shaders::create_module(device, shader, source);
                let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(shader),
                    layout: Some(&pl),
                    module: &module,
                    entry_point: Some("main"),
                    compilation_options: Default::default(),
                    cache: None,
                });
                pipelines.push((*t, pipeline));
            }
            let dummy = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("lfdrr unused page"),
                size: 16,
                usage: wgpu::BufferUsages::STORAGE,
                mapped_at_creation: false,
            });
            PagedRenderer {
                pipelines,
                layout,
                dummy,
                what,
            }
        })
    }

    /// Renders the fans (beam frame) from `field`'s pages: WEPL in mm, fan after fan. `params`
    /// gives the shader's uniform for a dispatch of `n` fans. Output chunked to the storage
    /// binding limit. A NaN pixel means a tap fell outside the stored windows.
    pub fn render<P: bytemuck::Pod>(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        field: &SamplePages,
        sample_type: SampleType,
        params: impl Fn(u32) -> P,
        fans: &[FanBeam],
        cols: u32,
        rows: u32,
    ) -> Result<Vec<f32>> {
        if cols == 0 || rows == 0 {
            return Err(Error::param("pixels", "both counts must be > 0"));
        }
        let limits = device.limits();
        let image_bytes = cols as u64 * rows as u64 * 4;
        let max_out = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        if image_bytes > max_out {
            return Err(Error::DeviceLimit(format!(
                "one {cols}x{rows} image exceeds the device's storage binding limit ({max_out} bytes)"
            )));
        }
        let wg = limits.max_compute_workgroups_per_dimension;
        if cols.div_ceil(8) > wg || rows.div_ceil(8) > wg {
            return Err(Error::DeviceLimit(format!(
                "{cols}x{rows} pixels exceed {wg} workgroups"
            )));
        }
        let per = ((max_out / image_bytes) as usize).min(wg as usize).max(1);
        let pipeline = &self
            .pipelines
            .iter()
            .find(|(t, _)| *t == sample_type)
            .expect("a pipeline per sample type")
            .1;
        let mut out = Vec::with_capacity(fans.len() * (cols * rows) as usize);
        for chunk in fans.chunks(per) {
            let n = chunk.len() as u32;
            let uniform_data = params(n);
            let size = image_bytes * n as u64;
            let out_buf = with_validation(device, &format!("{} render", self.what), || {
                let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("lfdrr light-field render params"),
                    contents: bytemuck::bytes_of(&uniform_data),
                    usage: wgpu::BufferUsages::UNIFORM,
                });
                let fan_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("lfdrr light-field fans"),
                    contents: bytemuck::cast_slice(chunk),
                    usage: wgpu::BufferUsages::STORAGE,
                });
                let out_buf = device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("lfdrr light-field out"),
                    size,
                    usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                });
                let mut entries = vec![
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: uniform.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: fan_buf.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: out_buf.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: field.windows.as_entire_binding(),
                    },
                ];
                for p in 0..MAX_PAGES as usize {
                    let buf = field.pages.get(p).unwrap_or(&self.dummy);
                    entries.push(wgpu::BindGroupEntry {
                        binding: 4 + p as u32,
                        resource: buf.as_entire_binding(),
                    });
                }
                let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("lfdrr light-field render"),
                    layout: &self.layout,
                    entries: &entries,
                });
                let mut enc = device.create_command_encoder(&Default::default());
                {
                    let mut pass = enc.begin_compute_pass(&Default::default());
                    pass.set_pipeline(pipeline);
                    pass.set_bind_group(0, &bind, &[]);
                    pass.dispatch_workgroups(cols.div_ceil(8), rows.div_ceil(8), n);
                }
                queue.submit([enc.finish()]);
                out_buf
            })?;
            out.extend(readback::read_f32(device, queue, &out_buf, size)?);
        }
        Ok(out)
    }
}

impl Slab2ppRenderer {
    /// Builds the pipelines for every sample type.
    pub fn new(device: &wgpu::Device) -> Result<Self> {
        Ok(Slab2ppRenderer {
            inner: PagedRenderer::new(device, "render_2pp.wgsl", "2PP")?,
        })
    }

    /// Renders the fans (beam frame) from `field`: WEPL in mm, fan after fan. Output chunked to
    /// the storage binding limit. A NaN pixel means a tap fell outside the stored windows.
    pub fn render(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        field: &GpuSlab2pp,
        fans: &[FanBeam],
        cols: u32,
        rows: u32,
    ) -> Result<Vec<f32>> {
        self.inner.render(
            device,
            queue,
            &field.pages,
            field.sample_type,
            |n| RenderParams {
                slab: field.params,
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
