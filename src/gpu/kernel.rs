//! The GPU kernel layer every compute stage (ray-march, bakers, light-field renderers) is built
//! on: its bindings declared once ([`Slot`]) and turned into both the bind-group layout and the
//! bind group, its pipelines (one per shader variant, built once), one dispatch helper that
//! checks the device's limits and workgroup counts, pooled output and staging buffers, and the
//! readback (which times out with an error instead of waiting forever: `gpu/readback.rs`).
//!
//! Every stage has the same three leading bindings: 0 a uniform, 1 a read-only record array
//! (fans, window records), 2 the f32 output; bindings from 3 on are the stage's resident
//! resources (the density texture and its sampler, a light field's windows and pages).

use std::sync::{Mutex, OnceLock};

use wgpu::util::DeviceExt;

use super::context::with_validation;
use super::profile;
use super::readback;
use super::shaders;
use crate::error::{Error, Result};

/// One binding of a stage, in binding order (binding `i` is slot `i`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    Uniform,
    /// Read-only storage buffer.
    Storage,
    /// Read-write storage buffer.
    StorageRw,
    /// A 3-D float texture, filterable when sampled by the texture unit.
    Texture3d {
        filterable: bool,
    },
    /// A filtering sampler.
    Sampler,
}

impl Slot {
    fn entry(self, binding: u32) -> wgpu::BindGroupLayoutEntry {
        let buffer = |ty| wgpu::BindingType::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        };
        let ty = match self {
            Slot::Uniform => buffer(wgpu::BufferBindingType::Uniform),
            Slot::Storage => buffer(wgpu::BufferBindingType::Storage { read_only: true }),
            Slot::StorageRw => buffer(wgpu::BufferBindingType::Storage { read_only: false }),
            Slot::Texture3d { filterable } => wgpu::BindingType::Texture {
                sample_type: wgpu::TextureSampleType::Float { filterable },
                view_dimension: wgpu::TextureViewDimension::D3,
                multisampled: false,
            },
            Slot::Sampler => wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
        };
        wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty,
            count: None,
        }
    }
}

/// A resource bound to a [`Slot`].
#[derive(Clone, Copy)]
pub enum Res<'a> {
    Buffer(&'a wgpu::Buffer),
    Texture(&'a wgpu::TextureView),
    Sampler(&'a wgpu::Sampler),
}

impl<'a> Res<'a> {
    fn resource(self) -> wgpu::BindingResource<'a> {
        match self {
            Res::Buffer(b) => b.as_entire_binding(),
            Res::Texture(v) => wgpu::BindingResource::TextureView(v),
            Res::Sampler(s) => wgpu::BindingResource::Sampler(s),
        }
    }
}

/// The largest buffer a shader may bind as storage on `device`, bytes.
pub fn max_storage_bytes(device: &wgpu::Device) -> u64 {
    let l = device.limits();
    l.max_storage_buffer_binding_size.min(l.max_buffer_size)
}

/// Refuses a dispatch of `groups` workgroups that the device does not allow.
pub fn check_workgroups(device: &wgpu::Device, groups: [u32; 3], what: &str) -> Result<()> {
    let wg = device.limits().max_compute_workgroups_per_dimension;
    if groups.iter().any(|&g| g > wg) {
        return Err(Error::DeviceLimit(format!(
            "{what} needs {}x{}x{} workgroups; this device allows {wg} per dimension",
            groups[0], groups[1], groups[2]
        )));
    }
    Ok(())
}

/// Refuses a storage buffer of `bytes` that the device cannot bind.
pub fn check_storage(device: &wgpu::Device, bytes: u64, what: &str) -> Result<()> {
    let max = max_storage_bytes(device);
    if bytes > max {
        return Err(Error::DeviceLimit(format!(
            "{what} ({bytes} bytes) exceeds this device's storage binding limit ({max} bytes)"
        )));
    }
    Ok(())
}

/// A read-only storage buffer holding `bytes` (padded to one word when empty: wgpu binds no
/// zero-sized buffer).
pub fn storage_init(device: &wgpu::Device, label: &str, bytes: &[u8]) -> wgpu::Buffer {
    let padded;
    let contents = if bytes.len() < 4 {
        padded = [bytes, &[0u8; 4][bytes.len()..]].concat();
        &padded[..]
    } else {
        bytes
    };
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
    })
}

/// Output and staging buffers kept between dispatches of one kernel (grown when too small).
#[derive(Default)]
struct Pool {
    out: Option<wgpu::Buffer>,
    staging: Option<wgpu::Buffer>,
}

fn pooled(
    device: &wgpu::Device,
    slot: &mut Option<wgpu::Buffer>,
    size: u64,
    label: &str,
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    if let Some(b) = slot.as_ref().filter(|b| b.size() >= size) {
        return b.clone();
    }
    let b = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage,
        mapped_at_creation: false,
    });
    *slot = Some(b.clone());
    b
}

/// One dispatch of a [`Kernel`]: pipeline variant `variant`, `uniform` at binding 0, `records`
/// (a read-only array) at 1, an f32 output of `out_bytes` at 2 (pooled), `resident` from 3 on,
/// `groups` workgroups.
#[derive(Clone, Copy)]
pub struct Dispatch<'a> {
    pub variant: usize,
    pub uniform: &'a [u8],
    pub records: &'a [u8],
    pub out_bytes: u64,
    pub resident: &'a [Res<'a>],
    pub groups: [u32; 3],
}

impl<'a> Dispatch<'a> {
    /// Variant 0 with `uniform`, no records, `resident` bound from 3 on, writing `out_bytes` in
    /// `groups` workgroups (a stage with records or variants sets those fields after).
    pub fn new(
        uniform: &'a [u8],
        resident: &'a [Res<'a>],
        out_bytes: u64,
        groups: [u32; 3],
    ) -> Self {
        Dispatch {
            variant: 0,
            uniform,
            records: &[],
            out_bytes,
            resident,
            groups,
        }
    }
}

/// Where a dispatch's output goes: read back to the host (`Vec<f32>`, [`Kernel::run_within`])
/// or left on the device (`wgpu::Buffer`, [`Kernel::run_on_device`]); a stage generic over it
/// is written once for both.
pub trait Output: Sized {
    /// Runs `d` on `k` and delivers its output this way; a readback waits at most `limit`
    /// (by default [`readback::timeout`]).
    fn run(k: &Kernel, on: OnDevice, d: &Dispatch, limit: Limit) -> Result<Self>;
}

/// The device and the queue a dispatch is submitted to.
pub type OnDevice<'a> = (&'a wgpu::Device, &'a wgpu::Queue);

/// The longest wait for a readback; `None` is [`readback::timeout`].
pub type Limit = Option<std::time::Duration>;

impl Output for Vec<f32> {
    fn run(k: &Kernel, (device, queue): OnDevice, d: &Dispatch, limit: Limit) -> Result<Self> {
        match limit {
            Some(l) => k.run_within(device, queue, d, l),
            None => k.run(device, queue, d),
        }
    }
}

impl Output for wgpu::Buffer {
    fn run(k: &Kernel, (device, queue): OnDevice, d: &Dispatch, _: Limit) -> Result<Self> {
        k.run_on_device(device, queue, d)
    }
}

/// How the images of work cut into dispatches come back: read back and concatenated
/// (`Vec<f32>`), or left on the device by one dispatch (`Option<wgpu::Buffer>`: `None` when the
/// work needs more than one). [`in_dispatches`] runs the work.
pub trait Images: Sized {
    /// What one dispatch delivers.
    type Part: Output;
    /// Whether the work may be cut into several dispatches.
    const SPLITS: bool;
    /// No output yet, with room for `floats` values where they are read back.
    fn empty(floats: usize) -> Self;
    /// Adds one dispatch's output after those before it.
    fn append(&mut self, part: Self::Part);
}

impl Images for Vec<f32> {
    type Part = Vec<f32>;
    const SPLITS: bool = true;
    fn empty(floats: usize) -> Self {
        Vec::with_capacity(floats)
    }
    fn append(&mut self, part: Vec<f32>) {
        if self.is_empty() && part.len() >= self.capacity() {
            *self = part; // the whole output from one dispatch: no copy
        } else {
            self.extend_from_slice(&part);
        }
    }
}

impl Images for Option<wgpu::Buffer> {
    type Part = wgpu::Buffer;
    const SPLITS: bool = false;
    fn empty(_: usize) -> Self {
        None
    }
    fn append(&mut self, part: wgpu::Buffer) {
        *self = Some(part);
    }
}

/// The output of `items` (`floats_per_item` values each) run at most `per` at a time by `run`,
/// one dispatch per call; each part is added as it comes, so that at most one part is held
/// beside the output.
pub fn in_dispatches<I: Images, T>(
    items: &[T],
    per: usize,
    floats_per_item: usize,
    mut run: impl FnMut(&[T]) -> Result<I::Part>,
) -> Result<I> {
    let mut out = I::empty(items.len() * floats_per_item);
    if items.is_empty() || (!I::SPLITS && items.len() > per) {
        return Ok(out);
    }
    for chunk in items.chunks(per) {
        out.append(run(chunk)?);
    }
    Ok(out)
}

/// One compute stage: its bind-group layout (from its slots), one pipeline per shader variant
/// (each compiled on its first dispatch: a field of one sample type never pays for the others),
/// and a pool of output/staging buffers.
pub struct Kernel {
    label: String,
    slots: Vec<Slot>,
    layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    sources: Vec<String>,
    pipelines: Vec<OnceLock<wgpu::ComputePipeline>>,
    pool: Mutex<Pool>,
}

impl Kernel {
    /// One pipeline (entry point `main`) per composed WGSL source in `variants`, built on its
    /// first dispatch; slot `i` is binding `i` of group 0.
    pub fn new(
        device: &wgpu::Device,
        label: &str,
        slots: &[Slot],
        variants: &[String],
    ) -> Result<Self> {
        let storage = slots
            .iter()
            .filter(|s| matches!(s, Slot::Storage | Slot::StorageRw))
            .count() as u32;
        let allowed = device.limits().max_storage_buffers_per_shader_stage;
        if storage > allowed {
            return Err(Error::DeviceLimit(format!(
                "{label} needs {storage} storage buffers per stage, the device allows {allowed}"
            )));
        }
        let entries: Vec<_> = slots
            .iter()
            .enumerate()
            .map(|(i, s)| s.entry(i as u32))
            .collect();
        with_validation(device, label, || {
            let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(label),
                entries: &entries,
            });
            let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(label),
                bind_group_layouts: &[Some(&layout)],
                immediate_size: 0,
            });
            Kernel {
                label: label.to_string(),
                slots: slots.to_vec(),
                layout,
                pipeline_layout: pl,
                sources: variants.to_vec(),
                pipelines: variants.iter().map(|_| OnceLock::new()).collect(),
                pool: Mutex::new(Pool::default()),
            }
        })
    }

    /// The kernel of one WGSL file (composed with no options), named after it.
    pub fn of_file(device: &wgpu::Device, file: &str, slots: &[Slot]) -> Result<Self> {
        Kernel::new(device, file, slots, &[shaders::compose_with(file, &[])?])
    }

    /// Pipeline `variant`, compiled now if this is its first use.
    fn pipeline(&self, device: &wgpu::Device, variant: usize) -> Result<&wgpu::ComputePipeline> {
        let cell = &self.pipelines[variant];
        if let Some(p) = cell.get() {
            return Ok(p);
        }
        let p = with_validation(device, &self.label, || {
            let module = shaders::create_module(device, &self.label, &self.sources[variant]);
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(&self.label),
                layout: Some(&self.pipeline_layout),
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            })
        })?;
        // Another thread may have built it meanwhile: either is the same pipeline.
        Ok(cell.get_or_init(|| p))
    }

    /// The stage's name (its shader file).
    pub fn label(&self) -> &str {
        &self.label
    }

    /// Bytes of the output and staging buffers this stage keeps for its next dispatch.
    pub fn pooled_bytes(&self) -> u64 {
        let pool = self.pool.lock().unwrap_or_else(|p| p.into_inner());
        [&pool.out, &pool.staging]
            .iter()
            .filter_map(|b| b.as_ref().map(wgpu::Buffer::size))
            .sum()
    }

    /// Drops the kept buffers (a later dispatch allocates what it needs): after a burst of large
    /// work (a registration), so that its memory does not stay held.
    pub fn release_buffers(&self) {
        let mut pool = self.pool.lock().unwrap_or_else(|p| p.into_inner());
        pool.out = None;
        pool.staging = None;
    }

    /// Runs one [`Dispatch`] and reads its output back. Checks the output and records against
    /// the storage limit and the workgroup counts against the device's before anything is
    /// submitted.
    pub fn run(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        d: &Dispatch,
    ) -> Result<Vec<f32>> {
        self.run_within(device, queue, d, readback::timeout()?)
    }

    /// [`Kernel::run`], waiting at most `limit` for the readback.
    pub fn run_within(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        d: &Dispatch,
        limit: std::time::Duration,
    ) -> Result<Vec<f32>> {
        if d.out_bytes == 0 {
            return Ok(Vec::new());
        }
        let (_, staging, timing) = self.submit(device, queue, d, true)?;
        let staging = staging.expect("a staging buffer when reading back");
        let t = std::time::Instant::now();
        let out = readback::map_and_read_within(device, &staging, d.out_bytes, limit)?;
        if let Some(timing) = timing {
            timing.record(device, Some(t.elapsed().as_secs_f64()))?;
        }
        Ok(out)
    }

    /// Runs one [`Dispatch`] and leaves its output on the device: the returned buffer (pooled,
    /// `STORAGE | COPY_SRC`, at least `out_bytes` long) holds it until this kernel's next
    /// dispatch, and later submissions on `queue` see it (a reduction reads it in place, e.g.
    /// the registration's similarity, so that only scores come back).
    pub fn run_on_device(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        d: &Dispatch,
    ) -> Result<wgpu::Buffer> {
        if d.out_bytes == 0 {
            return Err(Error::param("pixels", "an empty output"));
        }
        let (out, _, timing) = self.submit(device, queue, d, false)?;
        if let Some(timing) = timing {
            timing.record(device, None)?;
        }
        Ok(out)
    }

    /// Refuses a dispatch beyond the device's limits (its buffers, its workgroup counts); a
    /// resource list that does not match the slots is a bug.
    fn check(&self, device: &wgpu::Device, d: &Dispatch) -> Result<()> {
        check_storage(device, d.out_bytes, &format!("{} output", self.label))?;
        check_storage(
            device,
            d.records.len() as u64,
            &format!("{} records", self.label),
        )?;
        check_workgroups(device, d.groups, &self.label)?;
        assert_eq!(
            3 + d.resident.len(),
            self.slots.len(),
            "{}: resources do not match the declared slots",
            self.label
        );
        Ok(())
    }

    /// Checks, binds, dispatches and (with `readback`) copies the output to a staging buffer;
    /// while profiling, also times the setup and submission and the pass on the GPU.
    fn submit(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        d: &Dispatch,
        readback: bool,
    ) -> Result<(wgpu::Buffer, Option<wgpu::Buffer>, Option<Timing>)> {
        let t0 = std::time::Instant::now();
        let profiling = profile::enabled();
        let Dispatch {
            variant,
            uniform,
            records,
            out_bytes,
            resident,
            groups,
        } = *d;
        self.check(device, d)?;
        let pipeline = self.pipeline(device, variant)?;
        let mut pool = self.pool.lock().unwrap_or_else(|p| p.into_inner());
        with_validation(device, &self.label, || {
            let uniform = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("lfdrr uniform"),
                contents: uniform,
                usage: wgpu::BufferUsages::UNIFORM,
            });
            let records = storage_init(device, "lfdrr records", records);
            let out = pooled(
                device,
                &mut pool.out,
                out_bytes,
                "lfdrr output",
                wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            );
            let staging = readback.then(|| {
                pooled(
                    device,
                    &mut pool.staging,
                    out_bytes,
                    "lfdrr readback",
                    wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                )
            });
            let leading = [&uniform, &records, &out].map(Res::Buffer);
            let entries: Vec<_> = leading
                .iter()
                .chain(resident)
                .enumerate()
                .map(|(i, r)| wgpu::BindGroupEntry {
                    binding: i as u32,
                    resource: r.resource(),
                })
                .collect();
            let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(&self.label),
                layout: &self.layout,
                entries: &entries,
            });
            let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some(&self.label),
            });
            let timer = profiling
                .then(|| profile::PassTimer::new(device, queue))
                .flatten();
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: None,
                    timestamp_writes: timer.as_ref().map(|t| t.writes()),
                });
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, &bind, &[]);
                pass.dispatch_workgroups(groups[0].max(1), groups[1].max(1), groups[2].max(1));
            }
            if let Some(timer) = &timer {
                timer.resolve(&mut enc);
            }
            if let Some(staging) = &staging {
                enc.copy_buffer_to_buffer(&out, 0, staging, 0, out_bytes);
            }
            let t1 = std::time::Instant::now();
            queue.submit([enc.finish()]);
            let timing = profiling.then(|| Timing {
                stage: self.label.clone(),
                setup_s: (t1 - t0).as_secs_f64(),
                submit_s: t1.elapsed().as_secs_f64(),
                timer,
            });
            (out, staging, timing)
        })
    }
}

/// A profiled dispatch's host timings and its pass timer, recorded once its output is read.
struct Timing {
    stage: String,
    setup_s: f64,
    submit_s: f64,
    timer: Option<profile::PassTimer>,
}

impl Timing {
    fn record(self, device: &wgpu::Device, wait_s: Option<f64>) -> Result<()> {
        let gpu_s = self.timer.as_ref().map(|t| t.seconds(device)).transpose()?;
        profile::record(profile::DispatchTiming {
            stage: self.stage,
            setup_s: self.setup_s,
            submit_s: self.submit_s,
            wait_s,
            gpu_s,
        });
        Ok(())
    }
}

/// How many images of `cols x rows` f32 one dispatch may write (the storage limit and the
/// workgroup limit of the z dimension), refusing an image that alone exceeds either.
pub fn images_per_dispatch(
    device: &wgpu::Device,
    cols: u32,
    rows: u32,
    what: &str,
) -> Result<usize> {
    if cols == 0 || rows == 0 {
        return Err(Error::param("pixels", "both counts must be > 0"));
    }
    let image_bytes = cols as u64 * rows as u64 * 4;
    check_storage(
        device,
        image_bytes,
        &format!("one {cols}x{rows} image of {what}"),
    )?;
    check_workgroups(device, [cols.div_ceil(8), rows.div_ceil(8), 1], what)?;
    let wg = device.limits().max_compute_workgroups_per_dimension as u64;
    Ok((max_storage_bytes(device) / image_bytes).min(wg).max(1) as usize)
}
