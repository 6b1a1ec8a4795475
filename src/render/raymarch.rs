//! The ray-march renderer: trilinear sampling of the CT's density texture at a step of at most
//! `h` voxels along each pixel's line, clipped to the volume box. GPU host (`GpuRaymarcher`,
//! `shaders/raymarch.wgsl`) and its CPU twin (`raymarch_cpu`), with the same math in f32.

use bytemuck::{Pod, Zeroable};
use glam::{DMat4, Vec3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::geometry::RayFanCt;
use crate::gpu::context::with_validation;
use crate::gpu::kernel::{
    images_per_dispatch, in_dispatches, Dispatch, Images, Kernel, OnDevice, Output, Res, Slot,
};
use crate::gpu::shaders::{self, Sampling};
use crate::volume::Volume;

/// Default ray-march step, voxels.
pub const STEP_DEFAULT_VOX: f32 = 0.5;

/// The texel format every ray-march samples the CT in unless told otherwise (`lfdrr render`
/// and `lfdrr register --texels`, the light-field fallback, the service, the Python package):
/// r16float keeps the ray-march's error against the exact renderer (the same as r32float's:
/// `lfdrr bench`, docs/results/bench.md) at less time on lavapipe (`lfdrr profile`,
/// docs/results/profile.md), half the texture memory, and hardware filtering on adapters that
/// cannot filter r32float. The bakes use it too (`bake::BAKE_TEXELS`), so one upload serves
/// both.
pub const RAYMARCH_TEXELS: TexelFormat = TexelFormat::R16Float;

/// Uniform of the ray-march. Keep in sync with `shaders/shared/params.wgsl` (`MarchParams`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct MarchParams {
    pub dims: [u32; 4],
    pub cols: u32,
    pub rows: u32,
    pub n_fans: u32,
    pub _pad0: u32,
    pub step_vox: f32,
    pub _pad1: f32,
    pub _pad2: f32,
    pub _pad3: f32,
}

/// One DRR's rays in voxel coordinates (plus the mm offsets that scale the integral).
/// Keep in sync with `shaders/shared/params.wgsl` (`FanParams`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct FanParams {
    pub source_vox: [f32; 4],
    pub pixel00_vox: [f32; 4],
    pub col_step_vox: [f32; 4],
    pub row_step_vox: [f32; 4],
    pub pixel00_rel_mm: [f32; 4],
    pub col_step_mm: [f32; 4],
    pub row_step_mm: [f32; 4],
}

fn v4(v: glam::DVec3) -> [f32; 4] {
    [v.x as f32, v.y as f32, v.z as f32, 0.0]
}

impl FanParams {
    /// The fan in the voxel space of a volume with transform `voxel_from_world`.
    pub fn new(voxel_from_world: &DMat4, fan: &RayFanCt) -> Self {
        FanParams {
            source_vox: v4(voxel_from_world.transform_point3(fan.source_mm)),
            pixel00_vox: v4(voxel_from_world.transform_point3(fan.pixel00_mm)),
            col_step_vox: v4(voxel_from_world.transform_vector3(fan.col_step_mm)),
            row_step_vox: v4(voxel_from_world.transform_vector3(fan.row_step_mm)),
            pixel00_rel_mm: v4(fan.pixel00_mm - fan.source_mm),
            col_step_mm: v4(fan.col_step_mm),
            row_step_mm: v4(fan.row_step_mm),
        }
    }
}

fn xyz(v: [f32; 4]) -> Vec3 {
    Vec3::new(v[0], v[1], v[2])
}

/// CPU twin of `clip_to_box` in `shaders/shared/ray.wgsl`.
pub fn clip_to_box_f32(origin: Vec3, dir: Vec3, dims: Vec3) -> (f32, f32) {
    let mut t0 = -3.0e38f32;
    let mut t1 = 3.0e38f32;
    for a in 0..3 {
        let (o, d, lo, hi) = (origin[a], dir[a], -0.5, dims[a] - 0.5);
        if d == 0.0 {
            if o < lo || o >= hi {
                return (1.0, 0.0);
            }
        } else {
            let ta = (lo - o) / d;
            let tb = (hi - o) / d;
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
    }
    (t0, t1)
}

/// CPU twin of `sample_density` (clamp-to-edge trilinear, voxel centres at integer indices).
pub fn sample_density(density: &[f32], dims: [usize; 3], p: Vec3) -> f32 {
    let fl = p.floor();
    let f = p - fl;
    let clampi = |v: f32, n: usize| -> (usize, usize) {
        let i0 = v as i64;
        let hi = n as i64 - 1;
        (i0.clamp(0, hi) as usize, (i0 + 1).clamp(0, hi) as usize)
    };
    let (x0, x1) = clampi(fl.x, dims[0]);
    let (y0, y1) = clampi(fl.y, dims[1]);
    let (z0, z1) = clampi(fl.z, dims[2]);
    let at = |x: usize, y: usize, z: usize| density[x + dims[0] * (y + dims[1] * z)];
    let mix = |a: f32, b: f32, t: f32| a * (1.0 - t) + b * t;
    let x00 = mix(at(x0, y0, z0), at(x1, y0, z0), f.x);
    let x10 = mix(at(x0, y1, z0), at(x1, y1, z0), f.x);
    let x01 = mix(at(x0, y0, z1), at(x1, y0, z1), f.x);
    let x11 = mix(at(x0, y1, z1), at(x1, y1, z1), f.x);
    mix(mix(x00, x10, f.y), mix(x01, x11, f.y), f.z)
}

/// The samples of the shader's `integrate_line`: the line clipped to the voxel box, split into
/// `n` equal sub-steps of at most `step_vox`, sampled at their midpoints `p0 + dp * k`; `dt` is
/// one sub-step in line-parameter units. `None` for a line that misses the box.
fn line_samples(
    origin: Vec3,
    dir: Vec3,
    dims: [usize; 3],
    step_vox: f32,
) -> Option<(Vec3, Vec3, u32, f32)> {
    let dims_f = Vec3::new(dims[0] as f32, dims[1] as f32, dims[2] as f32);
    let (t0, t1) = clip_to_box_f32(origin, dir, dims_f);
    // Written as the shader's `!(span.y > span.x)`: a NaN span is a miss too.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(t1 > t0) {
        return None;
    }
    let len_vox = (t1 - t0) * dir.length();
    let n = ((len_vox / step_vox).ceil() as u32).max(1);
    let dt = (t1 - t0) / n as f32;
    Some((origin + dir * (t0 + 0.5 * dt), dir * dt, n, dt))
}

/// CPU twin of the shader's `integrate_line` as it runs: the midpoint rule on equal sub-steps
/// of at most `step_vox`, with `occ` the line's leading and trailing clear blocks skipped (bit
/// for bit the same integral, tested; `None` is the definition).
#[allow(clippy::too_many_arguments)]
pub fn integrate_line(
    density: &[f32],
    dims: [usize; 3],
    occ: Option<&Occupancy>,
    origin: Vec3,
    dir: Vec3,
    mm_per_t: f32,
    step_vox: f32,
) -> f32 {
    let Some((p0, dp, n, dt)) = line_samples(origin, dir, dims, step_vox) else {
        return 0.0;
    };
    let (first, end) = occ.map_or((0, n), |o| o.span(p0, dp, n));
    let mut acc = 0.0f32;
    for k in first..end {
        acc += sample_density(density, dims, p0 + dp * k as f32);
    }
    acc * dt * mm_per_t
}

/// Voxels of a block of the occupancy grid, a side.
pub const OCCUPANCY_BLOCK: u32 = 8;

/// How far beyond its block a voxel still makes the block occupied: a trilinear sample inside a
/// block reads voxels at most 1 beyond it, 1 more covers the texture unit's rounding of the
/// sample position.
pub const OCCUPANCY_MARGIN: usize = 2;

/// Empty-space skipping (`shaders/shared/occupancy.wgsl`): one bit per block of
/// [`OCCUPANCY_BLOCK`]³ voxels, set when a voxel within [`OCCUPANCY_MARGIN`] voxels of the block
/// has a density above 0. Every sample inside a clear block is exactly 0, so the ray-march and
/// the bakers skip a line's leading and trailing clear blocks without changing a bit of any line
/// integral.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Occupancy {
    /// Blocks along x, y, z.
    pub grid: [u32; 3],
    pub block: u32,
    /// Bit `i` of word `i / 32`: block `x + gx * (y + gy * z)` is occupied.
    pub bits: Vec<u32>,
}

impl Occupancy {
    fn grid_of(dims: [usize; 3], block: u32) -> [u32; 3] {
        dims.map(|d| (d as u32).div_ceil(block).max(1))
    }

    fn blocks(&self) -> usize {
        self.grid.iter().map(|&g| g as usize).product()
    }

    /// The grid of `density` (x fastest, `dims`): a block is occupied when a nonzero voxel
    /// lies in the block grown by [`OCCUPANCY_MARGIN`] voxels on every side (clipped to the
    /// volume). The box is separable, so it is found one axis at a time on ever smaller arrays:
    /// per x-block of every voxel row, then per y-block of every slice, then per z-block
    /// (the same bits as dilating the voxels by the margin and testing each block, tested).
    pub fn of_density(density: &[f32], dims: [usize; 3], block: u32) -> Self {
        assert_eq!(
            density.len(),
            dims.iter().product::<usize>(),
            "a density of dims"
        );
        let [nx, ny, nz] = dims;
        let grid = Self::grid_of(dims, block);
        let [gx, gy, gz] = grid.map(|g| g as usize);
        let b = block as usize;
        // The voxels [lo, hi) along an axis of n that decide block q.
        let reach = |q: usize, n: usize| {
            (
                (q * b).saturating_sub(OCCUPANCY_MARGIN),
                (q * b + b + OCCUPANCY_MARGIN).min(n),
            )
        };
        // x: for every row (y, z), which x-blocks see a nonzero voxel.
        let mut by_x = vec![0u8; gx * ny * nz];
        by_x.par_chunks_mut(gx)
            .zip(density.par_chunks(nx))
            .for_each(|(flags, row)| {
                for (q, f) in flags.iter_mut().enumerate() {
                    let (lo, hi) = reach(q, nx);
                    *f = u8::from(lo < hi && row[lo..hi].iter().any(|&d| d != 0.0));
                }
            });
        // y: for every slice z and x-block, which y-blocks see a flagged row.
        let mut by_y = vec![0u8; gx * gy * nz];
        by_y.par_chunks_mut(gx * gy)
            .zip(by_x.par_chunks(gx * ny))
            .for_each(|(flags, slice)| {
                for qy in 0..gy {
                    let (lo, hi) = reach(qy, ny);
                    for qx in 0..gx {
                        flags[qy * gx + qx] = u8::from((lo..hi).any(|y| slice[y * gx + qx] != 0));
                    }
                }
            });
        // z: the blocks.
        let mut occ = Occupancy {
            grid,
            block,
            bits: vec![0; (gx * gy * gz).div_ceil(32)],
        };
        for qz in 0..gz {
            let (lo, hi) = reach(qz, nz);
            for qxy in 0..gx * gy {
                if (lo..hi).any(|z| by_y[z * gx * gy + qxy] != 0) {
                    let i = qxy + gx * gy * qz;
                    occ.bits[i / 32] |= 1 << (i % 32);
                }
            }
        }
        occ
    }

    /// [`Occupancy::of_density`] the direct way, for tests: every voxel dilated by the margin
    /// along x, then y, then z, and each block set where a dilated voxel lies in it.
    pub fn of_density_by_voxels(density: &[f32], dims: [usize; 3], block: u32) -> Self {
        let [nx, ny, nz] = dims;
        let mut m: Vec<u8> = density.iter().map(|&d| u8::from(d != 0.0)).collect();
        let dilate = |m: &[u8], stride: usize, n: usize| -> Vec<u8> {
            (0..m.len())
                .map(|i| {
                    let c = (i / stride) % n;
                    let lo = c.saturating_sub(OCCUPANCY_MARGIN);
                    let hi = (c + OCCUPANCY_MARGIN).min(n - 1);
                    let base = i - c * stride;
                    u8::from((lo..=hi).any(|q| m[base + q * stride] != 0))
                })
                .collect()
        };
        m = dilate(&m, 1, nx);
        m = dilate(&m, nx, ny);
        m = dilate(&m, nx * ny, nz);
        let grid = Self::grid_of(dims, block);
        let mut occ = Occupancy {
            grid,
            block,
            bits: vec![0; (grid.iter().map(|&g| g as usize).product::<usize>()).div_ceil(32)],
        };
        let b = block as usize;
        for z in 0..nz {
            for y in 0..ny {
                for x in 0..nx {
                    if m[(z * ny + y) * nx + x] != 0 {
                        let i = x / b + grid[0] as usize * (y / b + grid[1] as usize * (z / b));
                        occ.bits[i / 32] |= 1 << (i % 32);
                    }
                }
            }
        }
        occ
    }

    /// Every block occupied: nothing is skipped.
    pub fn full(dims: [usize; 3], block: u32) -> Self {
        let grid = Self::grid_of(dims, block);
        let n: usize = grid.iter().map(|&g| g as usize).product();
        let mut bits = vec![u32::MAX; n.div_ceil(32)];
        if n % 32 != 0 {
            *bits.last_mut().expect("at least one block") = (1u32 << (n % 32)) - 1;
        }
        Occupancy { grid, block, bits }
    }

    /// The fraction of blocks occupied.
    pub fn occupied_fraction(&self) -> f64 {
        let ones: u32 = self.bits.iter().map(|w| w.count_ones()).sum();
        ones as f64 / self.blocks() as f64
    }

    /// The storage buffer `shaders/shared/occupancy.wgsl` reads. Keep in sync with its layout.
    pub fn words(&self) -> Vec<u32> {
        let mut w = vec![self.grid[0], self.grid[1], self.grid[2], self.block];
        w.extend_from_slice(&self.bits);
        w
    }

    /// CPU twin of `occupancy_run`: for sample `k` of the line `p0 + dp * k` (of `n`), the
    /// first sample of its block's run through `k` (at least `lo_k`), the first sample past it
    /// (at least `k + 1`, at most `n`), and whether that block is occupied.
    pub fn run(&self, p0: Vec3, dp: Vec3, k: u32, lo_k: u32, n: u32) -> (u32, u32, bool) {
        let grid = self.grid.map(|g| g as i32);
        let bs = self.block as f32;
        let p = p0 + dp * k as f32;
        let q = ((p + Vec3::splat(0.5)) / bs).floor();
        let b: [i32; 3] = std::array::from_fn(|a| (q[a] as i32).clamp(0, grid[a] - 1));
        let idx = (b[0] + grid[0] * (b[1] + grid[1] * b[2])) as u32;
        let occupied = self.bits[(idx >> 5) as usize] & (1u32 << (idx & 31)) != 0;
        let (mut t_enter, mut t_exit) = (-3.0e38f32, 3.0e38f32);
        for a in 0..3 {
            let lo = b[a] as f32 * bs - 0.5;
            let hi = lo + bs;
            if dp[a] > 0.0 {
                t_enter = t_enter.max((lo - p0[a]) / dp[a]);
                t_exit = t_exit.min((hi - p0[a]) / dp[a]);
            } else if dp[a] < 0.0 {
                t_enter = t_enter.max((hi - p0[a]) / dp[a]);
                t_exit = t_exit.min((lo - p0[a]) / dp[a]);
            }
        }
        let first = t_enter.ceil().clamp(lo_k as f32, k as f32) as u32;
        let end = (t_exit.floor() + 1.0).clamp((k + 1) as f32, n as f32) as u32;
        (first, end, occupied)
    }

    /// CPU twin of `occupied_span`: the samples `[first, end)` of a line of `n` that may be
    /// nonzero (the leading and trailing runs of clear blocks cut off).
    pub fn span(&self, p0: Vec3, dp: Vec3, n: u32) -> (u32, u32) {
        let mut first = 0;
        while first < n {
            let (_, end, occupied) = self.run(p0, dp, first, first, n);
            if occupied {
                break;
            }
            first = end;
        }
        let mut end = n;
        while end > first {
            let (run_first, _, occupied) = self.run(p0, dp, end - 1, first, n);
            if occupied {
                break;
            }
            end = run_first;
        }
        (first, end)
    }
}

/// CPU twin of `shaders/raymarch.wgsl` for one fan: water-equivalent mm per pixel.
pub fn raymarch_cpu(
    density: &[f32],
    dims: [usize; 3],
    fan: &FanParams,
    cols: u32,
    rows: u32,
    step_vox: f32,
) -> Vec<f32> {
    let mut out = vec![0.0f32; cols as usize * rows as usize];
    out.par_chunks_mut(cols as usize)
        .enumerate()
        .for_each(|(r, line)| {
            let r = r as f32;
            for (c, px) in line.iter_mut().enumerate() {
                let c = c as f32;
                let pixel_vox =
                    xyz(fan.pixel00_vox) + xyz(fan.col_step_vox) * c + xyz(fan.row_step_vox) * r;
                let rel_mm =
                    xyz(fan.pixel00_rel_mm) + xyz(fan.col_step_mm) * c + xyz(fan.row_step_mm) * r;
                let dir = pixel_vox - xyz(fan.source_vox);
                *px = integrate_line(
                    density,
                    dims,
                    None,
                    xyz(fan.source_vox),
                    dir,
                    rel_mm.length(),
                    step_vox,
                );
            }
        });
    out
}

/// How the density texture is stored on the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TexelFormat {
    R32Float,
    R16Float,
}

impl TexelFormat {
    fn wgpu(self) -> wgpu::TextureFormat {
        match self {
            TexelFormat::R32Float => wgpu::TextureFormat::R32Float,
            TexelFormat::R16Float => wgpu::TextureFormat::R16Float,
        }
    }
    /// Name used in tables and flags.
    pub fn name(self) -> &'static str {
        match self {
            TexelFormat::R32Float => "r32float",
            TexelFormat::R16Float => "r16float",
        }
    }
}

/// `density` as r16float texels: `half::f16::from_f32` of each (round to nearest even),
/// converted in bulk (F16C where the CPU has it) and in parallel.
pub fn f16_texels(density: &[f32]) -> Vec<half::f16> {
    use half::slice::HalfFloatSliceExt;
    let mut out = vec![half::f16::ZERO; density.len()];
    out.par_chunks_mut(1 << 16)
        .zip(density.par_chunks(1 << 16))
        .for_each(|(o, d)| o.convert_from_f32_slice(d));
    out
}

/// The CT's water-equivalent density as a 3-D texture on the device, uploaded once.
pub struct GpuVolume {
    pub texture: wgpu::Texture,
    pub view: wgpu::TextureView,
    /// The occupancy grid the ray-marching stages skip clear blocks by (binding 4).
    pub occupancy: wgpu::Buffer,
    /// The fraction of its blocks that are occupied (1: nothing is skipped).
    pub occupied_fraction: f64,
    pub dims: [usize; 3],
    pub format: TexelFormat,
    pub voxel_from_world: DMat4,
}

impl GpuVolume {
    /// Uploads `vol` (densities computed here), slab by slab to bound staging memory, with its
    /// occupancy grid (empty-space skipping on).
    pub fn upload(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        vol: &Volume,
        format: TexelFormat,
    ) -> Result<Self> {
        Self::upload_with(device, queue, vol, format, true)
    }

    /// [`GpuVolume::upload`]; with `skipping` false every block is marked occupied, so the
    /// stages sample every step (the same sums, for comparisons and timing).
    pub fn upload_with(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        vol: &Volume,
        format: TexelFormat,
        skipping: bool,
    ) -> Result<Self> {
        Self::upload_part(
            device,
            queue,
            vol,
            super::DensityPart::Whole,
            format,
            skipping,
        )
    }

    /// [`GpuVolume::upload_with`] of `part` of the volume's density (its water or bone part).
    pub fn upload_part(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        vol: &Volume,
        part: super::DensityPart,
        format: TexelFormat,
        skipping: bool,
    ) -> Result<Self> {
        let max3d = device.limits().max_texture_dimension_3d as usize;
        if vol.dims.iter().any(|&d| d > max3d) {
            return Err(Error::DeviceLimit(format!(
                "volume {:?} exceeds the device's 3-D texture limit {max3d}",
                vol.dims
            )));
        }
        let [nx, ny, nz] = vol.dims;
        let size = wgpu::Extent3d {
            width: nx as u32,
            height: ny as u32,
            depth_or_array_layers: nz as u32,
        };
        let texture = with_validation(device, "volume texture", || {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some("lfdrr density"),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D3,
                format: format.wgpu(),
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            })
        })?;
        let density = super::density_part(vol, part);
        let slice = nx * ny;
        let slabs = ((16usize << 20) / (slice * 4).max(1)).max(1);
        let texel = match format {
            TexelFormat::R32Float => 4,
            TexelFormat::R16Float => 2,
        };
        for z0 in (0..nz).step_by(slabs) {
            let z1 = (z0 + slabs).min(nz);
            let part = &density[z0 * slice..z1 * slice];
            let bytes: Vec<u8> = match format {
                TexelFormat::R32Float => bytemuck::cast_slice(part).to_vec(),
                TexelFormat::R16Float => bytemuck::cast_slice(&f16_texels(part)).to_vec(),
            };
            queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: 0,
                        y: 0,
                        z: z0 as u32,
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                &bytes,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some((nx * texel) as u32),
                    rows_per_image: Some(ny as u32),
                },
                wgpu::Extent3d {
                    width: nx as u32,
                    height: ny as u32,
                    depth_or_array_layers: (z1 - z0) as u32,
                },
            );
        }
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let occ = if skipping {
            Occupancy::of_density(&density, vol.dims, OCCUPANCY_BLOCK)
        } else {
            Occupancy::full(vol.dims, OCCUPANCY_BLOCK)
        };
        let occupancy = crate::gpu::kernel::storage_init(
            device,
            "lfdrr occupancy",
            bytemuck::cast_slice(&occ.words()),
        );
        Ok(GpuVolume {
            texture,
            view,
            occupancy,
            occupied_fraction: occ.occupied_fraction(),
            dims: vol.dims,
            format,
            voxel_from_world: vol.voxel_from_world(),
        })
    }
}

/// The ray-march pipeline (long-lived; per-request buffers are pooled by its kernel).
pub struct GpuRaymarcher {
    inner: MarchKernel,
    pub sampling: Sampling,
}

/// The bindings of every ray-marching stage (ray-march and bakers): uniform, fans/records,
/// output, density texture, occupancy grid, and the sampler when the texture unit filters.
pub fn march_slots(sampling: Sampling) -> Vec<Slot> {
    let hw = sampling == Sampling::Hardware;
    let mut slots = vec![
        Slot::Uniform,
        Slot::Storage,
        Slot::StorageRw,
        Slot::Texture3d { filterable: hw },
        Slot::Storage,
    ];
    if hw {
        slots.push(Slot::Sampler);
    }
    slots
}

/// The clamp-to-edge trilinear sampler of the density texture.
pub fn volume_sampler(device: &wgpu::Device) -> wgpu::Sampler {
    device.create_sampler(&wgpu::SamplerDescriptor {
        label: Some("lfdrr density sampler"),
        address_mode_u: wgpu::AddressMode::ClampToEdge,
        address_mode_v: wgpu::AddressMode::ClampToEdge,
        address_mode_w: wgpu::AddressMode::ClampToEdge,
        mag_filter: wgpu::FilterMode::Linear,
        min_filter: wgpu::FilterMode::Linear,
        mipmap_filter: wgpu::MipmapFilterMode::Nearest,
        ..Default::default()
    })
}

/// A ray-marching stage: the kernel of `entry_file` composed with `sampling`, and the sampler
/// it binds (hardware sampling only). The ray-march and every baker are one of these.
pub struct MarchKernel {
    kernel: Kernel,
    sampler: Option<wgpu::Sampler>,
    pub sampling: Sampling,
    /// The readback wait, when not [`crate::gpu::readback::timeout`].
    readback_limit: Option<std::time::Duration>,
}

impl MarchKernel {
    /// Builds the pipeline of `entry_file`.
    pub fn new(device: &wgpu::Device, entry_file: &str, sampling: Sampling) -> Result<Self> {
        let wgsl = shaders::compose(entry_file, sampling)?;
        Ok(MarchKernel {
            kernel: Kernel::new(device, entry_file, &march_slots(sampling), &[wgsl])?,
            sampler: (sampling == Sampling::Hardware).then(|| volume_sampler(device)),
            sampling,
            readback_limit: None,
        })
    }

    /// This kernel with its readbacks waiting at most `limit` (instead of
    /// [`crate::gpu::readback::timeout`]): a bake block's longer
    /// [`crate::gpu::readback::bake_timeout`].
    pub fn with_readback_limit(mut self, limit: std::time::Duration) -> Self {
        self.readback_limit = Some(limit);
        self
    }

    /// One dispatch over `volume` (uniform, records, output bytes, workgroups: see
    /// [`Dispatch`]; the volume's texture and sampler are bound here), read back (`Vec<f32>`)
    /// or left on the device (`wgpu::Buffer`, [`Kernel::run_on_device`]).
    pub fn run<O: Output>(
        &self,
        (device, queue): OnDevice,
        volume: &GpuVolume,
        (uniform, records): (&[u8], &[u8]),
        (out_bytes, groups): (u64, [u32; 3]),
    ) -> Result<O> {
        if self.sampling == Sampling::Hardware
            && volume.format == TexelFormat::R32Float
            && !device
                .features()
                .contains(wgpu::Features::FLOAT32_FILTERABLE)
        {
            return Err(Error::Gpu(
                "hardware sampling of r32float needs FLOAT32_FILTERABLE, absent on this device"
                    .into(),
            ));
        }
        let mut resident = vec![Res::Texture(&volume.view), Res::Buffer(&volume.occupancy)];
        if let Some(s) = &self.sampler {
            resident.push(Res::Sampler(s));
        }
        let d = Dispatch::new(uniform, &resident, out_bytes, groups);
        let d = Dispatch { records, ..d };
        O::run(&self.kernel, (device, queue), &d, self.readback_limit)
    }
}

impl MarchKernel {
    /// Bytes of buffers kept for the next dispatch ([`Kernel::pooled_bytes`]).
    pub fn pooled_bytes(&self) -> u64 {
        self.kernel.pooled_bytes()
    }

    /// Drops them ([`Kernel::release_buffers`]).
    pub fn release_buffers(&self) {
        self.kernel.release_buffers()
    }
}

impl GpuRaymarcher {
    /// Bytes of buffers kept for the next render.
    pub fn pooled_bytes(&self) -> u64 {
        self.inner.pooled_bytes()
    }

    /// Drops them.
    pub fn release_buffers(&self) {
        self.inner.release_buffers()
    }

    /// Builds the pipeline. `Sampling::Hardware` needs `FLOAT32_FILTERABLE` for r32float volumes.
    pub fn new(device: &wgpu::Device, sampling: Sampling) -> Result<Self> {
        Ok(GpuRaymarcher {
            inner: MarchKernel::new(device, "raymarch.wgsl", sampling)?,
            sampling,
        })
    }

    /// The best sampling for this device and texel format.
    pub fn preferred_sampling(device: &wgpu::Device, format: TexelFormat) -> Sampling {
        if format == TexelFormat::R16Float
            || device
                .features()
                .contains(wgpu::Features::FLOAT32_FILTERABLE)
        {
            Sampling::Hardware
        } else {
            Sampling::Manual
        }
    }

    /// Renders the fans (water-equivalent mm), fan after fan: read back (`Vec<f32>`, in
    /// dispatches whose output fits `max_storage_buffer_binding_size` and the workgroup limits)
    /// or left on the device (`Option<wgpu::Buffer>`, one dispatch: the images one after the
    /// other, valid until this ray-marcher's next render; `None` when they need more than one).
    pub fn render<I: Images>(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        volume: &GpuVolume,
        fans: &[FanParams],
        [cols, rows]: [u32; 2],
        step_vox: f32,
    ) -> Result<I> {
        let per_dispatch = self.check(device, [cols, rows], step_vox)?;
        in_dispatches(fans, per_dispatch, (cols * rows) as usize, |chunk| {
            let (params, bytes, groups) = Self::dispatch_of(volume, chunk, [cols, rows], step_vox);
            let data = (bytemuck::bytes_of(&params), bytemuck::cast_slice(chunk));
            (self.inner).run::<I::Part>((device, queue), volume, data, (bytes, groups))
        })
    }

    /// Checks the step; the number of images one dispatch may hold.
    fn check(&self, device: &wgpu::Device, [cols, rows]: [u32; 2], step_vox: f32) -> Result<usize> {
        Error::positive("step", step_vox, "voxels")?;
        images_per_dispatch(device, cols, rows, "the ray-march")
    }

    /// The uniform, output bytes and workgroups of one dispatch of `fans`.
    fn dispatch_of(
        volume: &GpuVolume,
        fans: &[FanParams],
        [cols, rows]: [u32; 2],
        step_vox: f32,
    ) -> (MarchParams, u64, [u32; 3]) {
        let n = fans.len() as u32;
        let [nx, ny, nz] = volume.dims.map(|d| d as u32);
        let params = MarchParams {
            dims: [nx, ny, nz, 0],
            cols,
            rows,
            n_fans: n,
            _pad0: 0,
            step_vox,
            _pad1: 0.0,
            _pad2: 0.0,
            _pad3: 0.0,
        };
        (
            params,
            cols as u64 * rows as u64 * 4 * n as u64,
            [cols.div_ceil(8), rows.div_ceil(8), n],
        )
    }
}
