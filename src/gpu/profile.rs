//! Per-dispatch timings for `lfdrr profile`: while profiling is on ([`start`]), every
//! [`Kernel`] dispatch records its host setup (uniform and record buffers, bind group,
//! encoding), its submission (`queue.submit`), its GPU time (timestamp queries at the start
//! and end of its compute pass, where the device has `TIMESTAMP_QUERY`) and the wait for its
//! readback (from the submission until the output is in host memory: the GPU's work, then the
//! copy and the mapping). Off, the cost is one atomic load per dispatch.
//!
//! Also the adapter's floor ([`Floor`], `shaders/floor.wgsl`): an empty dispatch with a readback
//! of a given size, and a kernel that reads a buffer once and writes almost nothing.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use bytemuck::{Pod, Zeroable};

use super::kernel::{storage_init, Dispatch, Kernel, OnDevice, Res, Slot};
use super::readback;
use crate::error::Result;

static ON: AtomicBool = AtomicBool::new(false);
static LOG: Mutex<Vec<DispatchTiming>> = Mutex::new(Vec::new());

/// One dispatch's timings, seconds.
#[derive(Clone, Debug, PartialEq)]
pub struct DispatchTiming {
    /// The kernel's label (its shader file).
    pub stage: String,
    /// Buffers, bind group and command encoding, before `queue.submit`.
    pub setup_s: f64,
    /// `queue.submit` itself.
    pub submit_s: f64,
    /// From the end of the submission until the output is in host memory (`None` when the output
    /// stays on the device).
    pub wait_s: Option<f64>,
    /// Between the pass's start and end timestamps (`None` without `TIMESTAMP_QUERY`).
    pub gpu_s: Option<f64>,
}

/// Starts recording (clearing what was recorded).
pub fn start() {
    LOG.lock().unwrap_or_else(|p| p.into_inner()).clear();
    ON.store(true, Ordering::SeqCst);
}

/// Stops recording; the timings recorded since [`start`] or the last [`take`].
pub fn take() -> Vec<DispatchTiming> {
    ON.store(false, Ordering::SeqCst);
    std::mem::take(&mut *LOG.lock().unwrap_or_else(|p| p.into_inner()))
}

/// The timings recorded so far, recording on.
pub fn drain() -> Vec<DispatchTiming> {
    std::mem::take(&mut *LOG.lock().unwrap_or_else(|p| p.into_inner()))
}

pub(crate) fn enabled() -> bool {
    ON.load(Ordering::Relaxed)
}

pub(crate) fn record(t: DispatchTiming) {
    LOG.lock().unwrap_or_else(|p| p.into_inner()).push(t);
}

/// The two timestamps of one compute pass: a query set, its resolve buffer and a mappable copy.
pub(crate) struct PassTimer {
    queries: wgpu::QuerySet,
    resolved: wgpu::Buffer,
    read: wgpu::Buffer,
    period_ns: f32,
}

impl PassTimer {
    /// `None` when the device cannot write timestamps.
    pub(crate) fn new(device: &wgpu::Device, queue: &wgpu::Queue) -> Option<Self> {
        if !device.features().contains(wgpu::Features::TIMESTAMP_QUERY) {
            return None;
        }
        let size = 2 * wgpu::QUERY_SIZE as u64;
        Some(PassTimer {
            queries: device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("lfdrr profile"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            }),
            resolved: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("lfdrr profile resolve"),
                size,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            }),
            read: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("lfdrr profile read"),
                size,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
            period_ns: queue.get_timestamp_period(),
        })
    }

    /// The pass's timestamp writes (start at 0, end at 1).
    pub(crate) fn writes(&self) -> wgpu::ComputePassTimestampWrites<'_> {
        wgpu::ComputePassTimestampWrites {
            query_set: &self.queries,
            beginning_of_pass_write_index: Some(0),
            end_of_pass_write_index: Some(1),
        }
    }

    /// Resolves the two timestamps after the pass, into the mappable copy.
    pub(crate) fn resolve(&self, enc: &mut wgpu::CommandEncoder) {
        enc.resolve_query_set(&self.queries, 0..2, &self.resolved, 0);
        enc.copy_buffer_to_buffer(&self.resolved, 0, &self.read, 0, self.read.size());
    }

    /// The pass's GPU time, seconds (waits for the submission).
    pub(crate) fn seconds(&self, device: &wgpu::Device) -> Result<f64> {
        let bytes = readback::map_and_read_bytes(device, &self.read, self.read.size())?;
        let t: [u64; 2] = bytemuck::pod_read_unaligned(&bytes[..16]);
        Ok(t[1].saturating_sub(t[0]) as f64 * self.period_ns as f64 * 1e-9)
    }
}

/// The floor kernel's uniform. Keep in sync with `FloorParams` in shaders/floor.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct FloorParams {
    /// Words of `words` to read.
    pub n_words: u32,
    /// Invocations that read (each a strided share) and write one output value.
    pub n_threads: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Invocations of the streaming floor (each reads every `FLOOR_THREADS`-th word).
pub const FLOOR_THREADS: u32 = 64 * 1024;

/// The bindings of `shaders/floor.wgsl` (the kernel layer's fixed prefix and one input).
pub const FLOOR_SLOTS: [Slot; 4] = [Slot::Uniform, Slot::Storage, Slot::StorageRw, Slot::Storage];

/// The adapter's floor: shaders/floor.wgsl through the kernel layer, as every stage runs.
pub struct Floor {
    kernel: Kernel,
}

impl Floor {
    pub fn new(device: &wgpu::Device) -> Result<Self> {
        Ok(Floor {
            kernel: Kernel::of_file(device, "floor.wgsl", &FLOOR_SLOTS)?,
        })
    }

    /// An empty dispatch (one workgroup, no work) whose `readback_bytes` output is read back;
    /// the wall time, seconds.
    pub fn empty(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        readback_bytes: u64,
    ) -> Result<f64> {
        let words = storage_init(device, "lfdrr floor words", &[0u8; 16]);
        let t = Instant::now();
        let params = FloorParams::zeroed();
        self.run(
            (device, queue),
            &params,
            &words,
            (readback_bytes.max(4), [1; 3]),
        )?;
        Ok(t.elapsed().as_secs_f64())
    }

    /// Reads every word of `words` once ([`FLOOR_THREADS`] invocations, each a strided share)
    /// and returns each invocation's XOR of its words (the CPU twin: [`floor_cpu`]) and the wall
    /// time, seconds.
    pub fn stream(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        words: &wgpu::Buffer,
    ) -> Result<(Vec<u32>, f64)> {
        let params = FloorParams {
            n_words: (words.size() / 4) as u32,
            n_threads: FLOOR_THREADS,
            _pad0: 0,
            _pad1: 0,
        };
        let t = Instant::now();
        let size = (FLOOR_THREADS as u64 * 4, [FLOOR_THREADS / 64, 1, 1]);
        let out = self.run((device, queue), &params, words, size)?;
        let secs = t.elapsed().as_secs_f64();
        Ok((out.iter().map(|v| v.to_bits()).collect(), secs))
    }

    /// One dispatch of the floor kernel over `words` (with 16 bytes of records, as a stage
    /// with records binds them), its `out_bytes` output read back.
    fn run(
        &self,
        (device, queue): OnDevice,
        params: &FloorParams,
        words: &wgpu::Buffer,
        (out_bytes, groups): (u64, [u32; 3]),
    ) -> Result<Vec<f32>> {
        let resident = [Res::Buffer(words)];
        let d = Dispatch::new(bytemuck::bytes_of(params), &resident, out_bytes, groups);
        (self.kernel).run(
            device,
            queue,
            &Dispatch {
                records: &[0u8; 16],
                ..d
            },
        )
    }
}

/// CPU twin of shaders/floor.wgsl: invocation `t` XORs words `t, t + n_threads, ...`.
pub fn floor_cpu(words: &[u32], n_threads: u32) -> Vec<u32> {
    (0..n_threads as usize)
        .map(|t| {
            words
                .iter()
                .skip(t)
                .step_by(n_threads as usize)
                .fold(0u32, |a, w| a ^ w)
        })
        .collect()
}
