//! Rendering from a baked light field of any layout: the field's window table and samples on
//! the device in storage pages of `PAGE_SAMPLES` ([`GpuField`], uploaded once), and the render
//! pipelines of a layout, one per sample type, built once and shared by every field of that
//! kind ([`FieldRenderer`], cached per kind by [`Renderers`]). The layout's `RENDER_SHADER`
//! (on `shaders/shared/render_lf.wgsl`) maps a pixel's ray to its 16 taps; its CPU twin is
//! `layout::render_cpu`.

use std::sync::{Arc, Mutex};

use super::layout::{FanBeam, Layout, RenderHeader, WindowGpu, PAGE_SAMPLES};
use super::samples::SampleData;
use super::store::SampleType;
use crate::error::{Error, Result};
use crate::gpu::context::with_validation;
use crate::gpu::kernel::{
    check_storage, images_per_dispatch, in_dispatches, storage_init, Dispatch, Images, Kernel,
    Output, Res, Slot,
};
use crate::gpu::shaders;

/// Storage pages the render shaders bind.
pub const MAX_PAGES: u64 = 8;

/// Sample types in the order of a renderer's pipeline variants.
const SAMPLE_TYPES: [SampleType; 3] = [SampleType::F32, SampleType::F16, SampleType::U16];

fn samples_include(t: SampleType) -> &'static str {
    match t {
        SampleType::F32 => "shared/samples_f32.wgsl",
        SampleType::F16 => "shared/samples_f16.wgsl",
        SampleType::U16 => "shared/samples_u16.wgsl",
    }
}

/// Refuses a field of `total_samples` of `sample_type` that the renderers could not bind on
/// `device`: more than [`MAX_PAGES`] pages, or a page beyond the storage binding limit. The bake
/// asks it before baking anything, the upload again.
pub fn check_renderable(
    device: &wgpu::Device,
    total_samples: u64,
    sample_type: SampleType,
    kind: &str,
) -> Result<()> {
    let bytes_per = sample_type.bytes() as u64;
    let n_pages = total_samples.div_ceil(PAGE_SAMPLES).max(1);
    if n_pages > MAX_PAGES {
        return Err(Error::DeviceLimit(format!(
            "a {kind} field of {total_samples} samples ({:.1} GiB as {sample_type}) needs \
             {n_pages} pages of {PAGE_SAMPLES} samples: the renderer binds at most {MAX_PAGES} \
             ({:.1} GiB); coarser steps or a smaller budget",
            (total_samples * bytes_per) as f64 / (1u64 << 30) as f64,
            (MAX_PAGES * PAGE_SAMPLES * bytes_per) as f64 / (1u64 << 30) as f64,
        )));
    }
    let page_bytes = (PAGE_SAMPLES * bytes_per).min(total_samples.max(1) * bytes_per);
    check_storage(device, page_bytes, &format!("a {kind} light-field page"))
}

/// A light field on the device: its lattice uniform, window table and sample pages.
pub struct GpuField {
    /// The render shader of its layout.
    pub shader: &'static str,
    pub sample_type: SampleType,
    pub scale: f32,
    lattice: Vec<u8>,
    windows: wgpu::Buffer,
    pages: Vec<wgpu::Buffer>,
    /// Bytes uploaded (windows + samples).
    pub device_bytes: u64,
}

impl GpuField {
    /// Uploads a layout's windows and its samples, split into storage pages; refuses a field
    /// whose pages do not fit the device's storage binding or buffer limits.
    pub fn upload<L: Layout>(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        layout: &L,
        samples: &SampleData,
    ) -> Result<Self> {
        let total_samples = layout.total_samples();
        if samples.len() as u64 != total_samples {
            return Err(Error::param(
                "samples",
                format!("{} samples for a layout of {total_samples}", samples.len()),
            ));
        }
        check_renderable(device, total_samples, samples.sample_type(), L::KIND)?;
        let bytes_per = samples.sample_type().bytes() as u64;
        let bytes = samples.to_le_bytes();
        let page_len = (PAGE_SAMPLES * bytes_per) as usize;
        let windows: Vec<WindowGpu> = layout.windows().iter().map(WindowGpu::from).collect();
        let (windows_buf, pages) = with_validation(device, "light-field upload", || {
            let windows_buf = storage_init(
                device,
                "lfdrr light-field windows",
                bytemuck::cast_slice(&windows),
            );
            let pages = bytes.chunks(page_len).map(|chunk| {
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
                buf
            });
            (windows_buf, pages.collect())
        })?;
        Ok(GpuField {
            shader: L::RENDER_SHADER,
            sample_type: samples.sample_type(),
            scale: samples.scale(),
            lattice: bytemuck::bytes_of(&layout.params()).to_vec(),
            device_bytes: (windows.len() * std::mem::size_of::<WindowGpu>()) as u64
                + bytes.len() as u64,
            windows: windows_buf,
            pages,
        })
    }
}

/// The render pipelines of one layout, one per sample type (built once), with the bindings
/// every light-field renderer has: uniform, fans, output, windows, `MAX_PAGES` pages.
pub struct FieldRenderer {
    shader: &'static str,
    kernel: Kernel,
    dummy: wgpu::Buffer,
    /// Always the 8-page fetch, even for a field of one page (tests compare the variants).
    paged: bool,
}

/// The bindings of every light-field render stage: uniform, fans, output, windows, then the
/// sample pages (`shaders/shared/render_lf.wgsl`, `shared/pages.wgsl`).
pub fn render_slots() -> Vec<Slot> {
    let mut slots = vec![Slot::Uniform, Slot::Storage, Slot::StorageRw, Slot::Storage];
    slots.extend((0..MAX_PAGES).map(|_| Slot::Storage));
    slots
}

impl FieldRenderer {
    /// Bytes of buffers kept for the next render.
    pub fn pooled_bytes(&self) -> u64 {
        self.kernel.pooled_bytes()
    }

    /// Drops them.
    pub fn release_buffers(&self) {
        self.kernel.release_buffers()
    }
}

impl FieldRenderer {
    /// Builds the pipelines of layout `L` for every sample type.
    pub fn new<L: Layout>(device: &wgpu::Device) -> Result<Self> {
        Self::for_shader(device, L::RENDER_SHADER)
    }

    /// The pipelines of the render shader `shader` for every sample type, each for a field of
    /// several pages and for one of a single page (no switch per tap: `shared/pages_one.wgsl`);
    /// each built on its first use.
    pub fn for_shader(device: &wgpu::Device, shader: &'static str) -> Result<Self> {
        let slots = render_slots();
        let variants = SAMPLE_TYPES
            .iter()
            .flat_map(|t| {
                ["shared/pages.wgsl", "shared/pages_one.wgsl"].map(|pages| {
                    shaders::compose_with(
                        shader,
                        &[
                            ("SAMPLES", samples_include(*t)),
                            ("shared/pages.wgsl", pages),
                        ],
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let kernel = Kernel::new(device, shader, &slots, &variants)?;
        let dummy = storage_init(device, "lfdrr unused page", &[0u8; 16]);
        Ok(FieldRenderer {
            shader,
            kernel,
            dummy,
            paged: false,
        })
    }

    /// This renderer with the 8-page fetch for every field (`shared/pages.wgsl`'s switch, what
    /// a field of several pages runs), so that tests can run it on small fields: the same
    /// images as the one-page variant, bit for bit.
    pub fn always_paged(mut self) -> Self {
        self.paged = true;
        self
    }

    /// Renders the fans (beam frame) from `field`: WEPL in mm, fan after fan. A NaN pixel means
    /// a tap fell outside the stored windows. Read back (`Vec<f32>`, in dispatches that fit the
    /// storage binding limit) or left on the device (`Option<wgpu::Buffer>`, one dispatch: the
    /// images one after the other, valid until this renderer's next render; `None` when they
    /// need more than one).
    pub fn render<I: Images>(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        field: &GpuField,
        fans: &[FanBeam],
        cols: u32,
        rows: u32,
    ) -> Result<I> {
        let per = self.check(device, field, cols, rows)?;
        in_dispatches(fans, per, (cols * rows) as usize, |chunk| {
            self.with_dispatch(field, chunk, cols, rows, |k, d| {
                I::Part::run(k, (device, queue), d, None)
            })
        })
    }

    /// Checks the field is of this renderer's kind; the number of images one dispatch may hold.
    fn check(
        &self,
        device: &wgpu::Device,
        field: &GpuField,
        cols: u32,
        rows: u32,
    ) -> Result<usize> {
        if field.shader != self.shader {
            return Err(Error::param(
                "field",
                format!(
                    "a field for {} given to the renderer of {}",
                    field.shader, self.shader
                ),
            ));
        }
        images_per_dispatch(device, cols, rows, self.shader)
    }

    /// One dispatch of `fans` (at most what [`FieldRenderer::check`] allows).
    fn with_dispatch<R>(
        &self,
        field: &GpuField,
        fans: &[FanBeam],
        cols: u32,
        rows: u32,
        then: impl FnOnce(&Kernel, &Dispatch) -> Result<R>,
    ) -> Result<R> {
        let variant = 2 * SAMPLE_TYPES
            .iter()
            .position(|t| *t == field.sample_type)
            .expect("a pipeline per sample type")
            + usize::from(field.pages.len() == 1 && !self.paged);
        let mut resident = vec![Res::Buffer(&field.windows)];
        for p in 0..MAX_PAGES as usize {
            resident.push(Res::Buffer(field.pages.get(p).unwrap_or(&self.dummy)));
        }
        let n = fans.len() as u32;
        let header = RenderHeader {
            cols,
            rows,
            n_fans: n,
            scale: field.scale,
        };
        let uniform = [&field.lattice[..], bytemuck::bytes_of(&header)].concat();
        debug_assert_eq!(uniform.len(), field.lattice.len() + 16);
        let out_bytes = cols as u64 * rows as u64 * 4 * n as u64;
        let d = Dispatch::new(
            &uniform,
            &resident,
            out_bytes,
            [cols.div_ceil(8), rows.div_ceil(8), n],
        );
        let records = bytemuck::cast_slice(fans);
        then(
            &self.kernel,
            &Dispatch {
                variant,
                records,
                ..d
            },
        )
    }
}

/// The render pipelines of every layout, built on first use and shared by every field of a
/// kind (a service holding many fields compiles each kind once).
#[derive(Default)]
pub struct Renderers {
    built: Mutex<Vec<Arc<FieldRenderer>>>,
    /// The beam-map stage of two-material fields, built on first use.
    beam_map: Mutex<Option<Arc<crate::render::beam_map::GpuBeamMap>>>,
}

impl Renderers {
    /// The beam-map pipeline (`shaders/beam_map.wgsl`) every two-material field shares.
    pub fn beam_map(
        &self,
        device: &wgpu::Device,
    ) -> Result<Arc<crate::render::beam_map::GpuBeamMap>> {
        let mut kept = self.beam_map.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(b) = kept.as_ref() {
            return Ok(b.clone());
        }
        let b = Arc::new(crate::render::beam_map::GpuBeamMap::new(device)?);
        *kept = Some(b.clone());
        Ok(b)
    }

    /// The renderer of `field`'s layout.
    pub fn for_field(&self, device: &wgpu::Device, field: &GpuField) -> Result<Arc<FieldRenderer>> {
        let mut built = self.built.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(r) = built.iter().find(|r| r.shader == field.shader) {
            return Ok(r.clone());
        }
        let r = Arc::new(FieldRenderer::for_shader(device, field.shader)?);
        built.push(r.clone());
        Ok(r)
    }
}
