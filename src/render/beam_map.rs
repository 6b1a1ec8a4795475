//! [`BeamMap`] on the device (`shaders/beam_map.wgsl`): a two-material DRR's whole and bone
//! path-length images, where a renderer left them, mapped to the beam's pixels in one pass;
//! only the pixels come back (or stay there, for a reduction that reads them in place). A
//! spectrum's table is the one the CPU renderer reads, in a storage buffer and interpolated in
//! the shader with the CPU's arithmetic (a filtering texture would round the weights to 8 bits
//! on many adapters: 4e-3 of a cell, above the table's own error).

use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::gpu::kernel::{storage_init, Dispatch, Kernel, Output, Res, Slot};
use crate::physics::beam::{BeamMap, LineIntegralLut};
use crate::physics::Quantity;

/// The uniform of `beam_map.wgsl`. Keep in sync with `BeamParams` there.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct BeamParams {
    pub n_px: u32,
    /// 0: one energy (`mu` per material); 1: a spectrum's table.
    pub map: u32,
    /// 0: line integral; 1: intensity.
    pub quantity: u32,
    pub side: u32,
    /// Pixels between one thread's successive pixels (threads in the dispatch).
    pub stride: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
    pub range: [f32; 2],
    pub mu: [f32; 2],
}

/// The bindings of `shaders/beam_map.wgsl`: uniform, records, pixels, whole, bone, table.
pub const BEAM_MAP_SLOTS: [Slot; 6] = [
    Slot::Uniform,
    Slot::Storage,
    Slot::StorageRw,
    Slot::Storage,
    Slot::Storage,
    Slot::Storage,
];

/// Workgroups of one dispatch at most; each thread then maps `n_px / (4096 * 256)` pixels.
const MAX_GROUPS: u32 = 4096;

/// The beam-map pipeline (long-lived), with the table it uploaded last.
pub struct GpuBeamMap {
    kernel: Kernel,
    /// The map whose table is on the device, and that buffer.
    table: Mutex<Option<(Arc<BeamMap>, Arc<wgpu::Buffer>)>>,
}

impl GpuBeamMap {
    pub fn new(device: &wgpu::Device) -> Result<Self> {
        Ok(GpuBeamMap {
            kernel: Kernel::of_file(device, "beam_map.wgsl", &BEAM_MAP_SLOTS)?,
            table: Mutex::new(None),
        })
    }

    /// The pixels of `quantity` under `map` from `n_px` path lengths of the whole density
    /// (`total`) and of its bone part (`bone`), both on the device: read back (`Vec<f32>`) or
    /// left on the device (`wgpu::Buffer`, valid until this pipeline's next dispatch).
    #[allow(clippy::too_many_arguments)]
    pub fn apply<O: Output>(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        map: &Arc<BeamMap>,
        quantity: Quantity,
        total: &wgpu::Buffer,
        bone: &wgpu::Buffer,
        n_px: usize,
    ) -> Result<O> {
        let params = params_of(map, quantity, [total.size(), bone.size()], n_px)?;
        let table = self.table_of(device, map);
        let resident = [Res::Buffer(total), Res::Buffer(bone), Res::Buffer(&table)];
        O::run(
            &self.kernel,
            (device, queue),
            &dispatch(&params, &resident),
            None,
        )
    }

    /// `map`'s table on the device: the last one uploaded when it is the same map.
    fn table_of(&self, device: &wgpu::Device, map: &Arc<BeamMap>) -> Arc<wgpu::Buffer> {
        let mut kept = self.table.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((m, buffer)) = kept.as_ref() {
            if Arc::ptr_eq(m, map) || m == map {
                return buffer.clone();
            }
        }
        let values: &[f32] = match map.as_ref() {
            BeamMap::Table(lut) => &lut.values,
            _ => &[0.0],
        };
        let label = "lfdrr beam-map table";
        let buffer = Arc::new(storage_init(device, label, bytemuck::cast_slice(values)));
        *kept = Some((map.clone(), buffer.clone()));
        buffer
    }
}

/// The dispatch's uniform; refuses a water-equivalent map (nothing to map), a WEPL, and
/// buffers (`sizes`, bytes of the whole's and the bone's) smaller than `n_px` pixels.
fn params_of(
    map: &BeamMap,
    quantity: Quantity,
    sizes: [u64; 2],
    n_px: usize,
) -> Result<BeamParams> {
    let bytes = n_px as u64 * 4;
    if n_px == 0 || sizes.iter().any(|s| *s < bytes) {
        let [total, bone] = sizes;
        return Err(Error::param(
            "pixels",
            format!("{n_px} pixels from buffers of {total} and {bone} bytes"),
        ));
    }
    let quantity = match quantity {
        Quantity::LineIntegral => 0,
        Quantity::Intensity => 1,
        Quantity::Wepl => return Err(crate::physics::beam::wepl_refused()),
    };
    let n = u32::try_from(n_px)
        .map_err(|_| Error::DeviceLimit(format!("{n_px} pixels in one beam-map dispatch")))?;
    let groups = n.div_ceil(256).min(MAX_GROUPS);
    let mut params = BeamParams {
        n_px: n,
        map: 0,
        quantity,
        side: LineIntegralLut::SIDE as u32,
        stride: groups * 256,
        _pad0: 0,
        _pad1: 0,
        _pad2: 0,
        range: [1.0; 2],
        mu: [0.0; 2],
    };
    match map {
        BeamMap::WaterEquivalent(_) => {
            return Err(Error::param(
                "beam",
                "the water-equivalent model maps one path length: nothing to map on the \
                 device",
            ))
        }
        BeamMap::Linear(mu) => params.mu = *mu,
        BeamMap::Table(lut) => {
            params.map = 1;
            params.range = lut.range;
            params.mu = lut.mean_mu;
        }
    }
    Ok(params)
}

/// One dispatch of the map over `params.n_px` pixels; `resident`: whole, bone, table.
fn dispatch<'a>(params: &'a BeamParams, resident: &'a [Res<'a>]) -> Dispatch<'a> {
    let (out_bytes, groups) = (params.n_px as u64 * 4, [params.stride / 256, 1, 1]);
    Dispatch::new(bytemuck::bytes_of(params), resident, out_bytes, groups)
}
