//! Similarity of a DRR to an X-ray: normalised cross correlation (NCC) and gradient correlation
//! (GC, the mean of the NCCs of the two Sobel gradient images), each over an optional mask.
//!
//! A [`Target`] is one X-ray at one resolution, prepared once: its values (NCC) or Sobel
//! gradients (GC), the mask weights and the target's own sums. Scoring a DRR needs only the
//! DRR's sums against it ([`Moments`]): `shaders/similarity.wgsl` computes them on the GPU from
//! DRRs that never leave the device ([`GpuSimilarity`]), [`moments_cpu`] is its CPU twin (same
//! math and names, f64), and [`Target::score`] turns either into the similarity in `[-1, 1]`.

use crate::error::{Error, Result};
use crate::gpu::kernel::{storage_init, Dispatch, Kernel, Res, Slot};

/// Which similarity measure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Measure {
    /// Normalised cross correlation of the images.
    Ncc,
    /// Gradient correlation: mean of the NCCs of the Sobel x and y gradients.
    Gc,
}

impl Measure {
    /// `ncc` or `gc`.
    pub fn name(self) -> &'static str {
        match self {
            Measure::Ncc => "ncc",
            Measure::Gc => "gc",
        }
    }

    /// How many correlations the measure averages.
    fn components(self) -> usize {
        match self {
            Measure::Ncc => 1,
            Measure::Gc => 2,
        }
    }

    /// The shader's `measure` (shaders/similarity.wgsl: ncc 0, gc 1).
    fn code(self) -> u32 {
        match self {
            Measure::Ncc => 0,
            Measure::Gc => 1,
        }
    }
}

impl std::str::FromStr for Measure {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "ncc" => Ok(Measure::Ncc),
            "gc" => Ok(Measure::Gc),
            _ => Err(Error::param(
                "similarity",
                format!("`{s}`: expected ncc or gc"),
            )),
        }
    }
}

/// The Sobel gradients (x: along columns, y: along rows) at `(row, col)`, 1 <= row < rows - 1,
/// 1 <= col < cols - 1. The same formula as `similarity.wgsl`.
fn sobel(img: &[f32], cols: usize, row: usize, col: usize) -> (f64, f64) {
    let at = |r: usize, c: usize| img[r * cols + c] as f64;
    let (up, dn, lf, rt) = (row - 1, row + 1, col - 1, col + 1);
    let gx = (at(up, rt) + 2.0 * at(row, rt) + at(dn, rt))
        - (at(up, lf) + 2.0 * at(row, lf) + at(dn, lf));
    let gy = (at(dn, lf) + 2.0 * at(dn, col) + at(dn, rt))
        - (at(up, lf) + 2.0 * at(up, col) + at(up, rt));
    (gx, gy)
}

/// One X-ray prepared for scoring at one resolution.
#[derive(Clone, Debug)]
pub struct Target {
    pub measure: Measure,
    pub cols: u32,
    pub rows: u32,
    /// `t0`, `t1`, `w`, each `cols * rows`, as the shader reads them (`t1` zero for NCC).
    values: Vec<f32>,
    /// Per component: (sum w, sum w t, sum w t^2), f64.
    sums: [(f64, f64, f64); 2],
}

/// A DRR's sums against a [`Target`], per component: (sum w d, sum w d^2, sum w d t), and the
/// number of non-finite DRR pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Moments {
    pub sums: [[f64; 3]; 2],
    pub non_finite: u64,
}

impl Target {
    /// Prepares `xray` (`cols x rows`, row-major, finite) with an optional `mask` (same shape,
    /// true = inside the region of interest). Refuses a mask too small or an X-ray without
    /// contrast inside it.
    pub fn new(
        xray: &[f32],
        mask: Option<&[bool]>,
        cols: u32,
        rows: u32,
        measure: Measure,
    ) -> Result<Self> {
        let (c, r) = (cols as usize, rows as usize);
        let n = c * r;
        let shape_err = |what, len| {
            Err(Error::param(
                what,
                format!("{len} pixels for a {cols}x{rows} detector"),
            ))
        };
        if xray.len() != n {
            return shape_err("xray", xray.len());
        }
        if let Some(m) = mask.filter(|m| m.len() != n) {
            return shape_err("mask", m.len());
        }
        if let Some(i) = xray.iter().position(|v| !v.is_finite()) {
            return Err(Error::param(
                "xray",
                format!("pixel (row {}, col {}) is {}", i / c, i % c, xray[i]),
            ));
        }
        let inside = |i: usize| mask.is_none_or(|m| m[i]);
        let mut values = vec![0.0f32; 3 * n];
        match measure {
            Measure::Ncc => {
                for i in 0..n {
                    values[i] = xray[i];
                    values[2 * n + i] = if inside(i) { 1.0 } else { 0.0 };
                }
            }
            Measure::Gc => {
                if c < 3 || r < 3 {
                    return Err(Error::param(
                        "pixels",
                        format!("{cols}x{rows}: gradient correlation needs at least 3x3 pixels"),
                    ));
                }
                for row in 1..r - 1 {
                    for col in 1..c - 1 {
                        let i = row * c + col;
                        let (gx, gy) = sobel(xray, c, row, col);
                        values[i] = gx as f32;
                        values[n + i] = gy as f32;
                        values[2 * n + i] = if inside(i) { 1.0 } else { 0.0 };
                    }
                }
            }
        }
        let mut sums = [(0.0, 0.0, 0.0); 2];
        for (k, s) in sums.iter_mut().enumerate().take(measure.components()) {
            for i in 0..n {
                let w = values[2 * n + i] as f64;
                let t = values[k * n + i] as f64;
                *s = (s.0 + w, s.1 + w * t, s.2 + w * t * t);
            }
        }
        let used = sums[0].0;
        if used < 16.0 {
            return Err(Error::param(
                "mask",
                format!("{used} pixels inside the region of interest; at least 16 are needed"),
            ));
        }
        for (k, s) in sums.iter().enumerate().take(measure.components()) {
            let var = s.2 - s.1 * s.1 / s.0;
            if var.partial_cmp(&(1e-12 * s.2.abs().max(1e-30))) != Some(std::cmp::Ordering::Greater)
            {
                return Err(Error::param(
                    "xray",
                    format!(
                        "no contrast inside the region of interest{}: nothing to register",
                        if measure == Measure::Gc {
                            [" (x gradient)", " (y gradient)"][k]
                        } else {
                            ""
                        }
                    ),
                ));
            }
        }
        Ok(Target {
            measure,
            cols,
            rows,
            values,
            sums,
        })
    }

    /// The similarity in `[-1, 1]` of a DRR with moments `m`; a DRR without contrast inside
    /// the mask scores 0 (it correlates with nothing). Refuses non-finite DRR pixels.
    pub fn score(&self, m: &Moments) -> Result<f64> {
        if m.non_finite > 0 {
            return Err(Error::Coverage(format!(
                "{} DRR pixels are not finite (read outside the light field)",
                m.non_finite
            )));
        }
        let k = self.measure.components();
        let mut total = 0.0;
        for (c, t) in self.sums.iter().enumerate().take(k) {
            let [sd, sdd, sdt] = m.sums[c];
            let (n, st, stt) = *t;
            let cov = sdt - sd * st / n;
            let var_d = sdd - sd * sd / n;
            let var_t = stt - st * st / n;
            if var_d > 1e-12 * sdd.abs() && var_d > 0.0 {
                total += cov / (var_d * var_t).sqrt();
            }
        }
        Ok(total / k as f64)
    }
}

/// The CPU twin of `similarity.wgsl`: the moments of `drr` against `target`, in f64.
pub fn moments_cpu(target: &Target, drr: &[f32]) -> Moments {
    let (c, r) = (target.cols as usize, target.rows as usize);
    let n = c * r;
    assert_eq!(drr.len(), n, "a DRR of the target's shape");
    let v = &target.values;
    let mut m = Moments::default();
    for i in 0..n {
        let d = drr[i];
        if !d.is_finite() {
            m.non_finite += 1;
            continue;
        }
        let w = v[2 * n + i] as f64;
        if w == 0.0 {
            continue;
        }
        match target.measure {
            Measure::Ncc => {
                let (d, t0) = (d as f64, v[i] as f64);
                let s = &mut m.sums[0];
                s[0] += w * d;
                s[1] += w * d * d;
                s[2] += w * d * t0;
            }
            Measure::Gc => {
                let (gx, gy) = sobel(drr, c, i / c, i % c);
                let (t0, t1) = (v[i] as f64, v[n + i] as f64);
                for (s, g, t) in [(0, gx, t0), (1, gy, t1)] {
                    let s = &mut m.sums[s];
                    s[0] += w * g;
                    s[1] += w * g * g;
                    s[2] += w * g * t;
                }
            }
        }
    }
    m
}

/// The similarity of each of the `drrs` (concatenated) to `target`, on the CPU.
pub fn score_cpu(target: &Target, drrs: &[f32]) -> Result<Vec<f64>> {
    let n = (target.cols * target.rows) as usize;
    drrs.chunks(n)
        .map(|d| target.score(&moments_cpu(target, d)))
        .collect()
}

/// The uniform of `similarity.wgsl`. Keep in sync with `SimParams` there.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SimParams {
    pub cols: u32,
    pub rows: u32,
    pub n_images: u32,
    pub measure: u32,
    pub groups_per_image: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// Workgroups per image: each thread adds `cols * rows / (64 * 256)` pixels in f32 (16 at
/// 512²) before the tree reduction; the 64 partial sums come back and are added in f64.
pub const GROUPS_PER_IMAGE: u32 = 64;

/// A [`Target`] resident on the device.
pub struct GpuTarget {
    pub target: Target,
    buffer: wgpu::Buffer,
}

impl GpuTarget {
    /// Uploads `target` once (per level and view of a registration).
    pub fn upload(device: &wgpu::Device, target: Target) -> Self {
        let buffer = storage_init(
            device,
            "lfdrr similarity target",
            bytemuck::cast_slice(&target.values),
        );
        GpuTarget { target, buffer }
    }
}

/// The bindings of `shaders/similarity.wgsl`: uniform, records, output, DRRs, target.
pub const SIMILARITY_SLOTS: [Slot; 5] = [
    Slot::Uniform,
    Slot::Storage,
    Slot::StorageRw,
    Slot::Storage,
    Slot::Storage,
];

/// The similarity reduction pipeline (long-lived).
pub struct GpuSimilarity {
    kernel: Kernel,
}

impl GpuSimilarity {
    pub fn new(device: &wgpu::Device) -> Result<Self> {
        let kernel = Kernel::of_file(device, "similarity.wgsl", &SIMILARITY_SLOTS)?;
        Ok(GpuSimilarity { kernel })
    }

    /// Bytes of buffers kept for the next reduction.
    pub fn pooled_bytes(&self) -> u64 {
        self.kernel.pooled_bytes()
    }

    /// Drops them.
    pub fn release_buffers(&self) {
        self.kernel.release_buffers()
    }

    /// The moments of the `n_images` DRRs in `drrs` (on the device, e.g. from
    /// [`Projector::project_on_device`]) against `target`; only the partial sums come back
    /// (`n_images * 64 * 32` bytes instead of `n_images * cols * rows * 4`).
    ///
    /// [`Projector::project_on_device`]: crate::render::projector::Projector::project_on_device
    pub fn moments(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        target: &GpuTarget,
        drrs: &wgpu::Buffer,
        n_images: usize,
    ) -> Result<Vec<Moments>> {
        let t = &target.target;
        let n_px = t.cols as u64 * t.rows as u64;
        if drrs.size() < n_px * 4 * n_images as u64 {
            return Err(Error::param(
                "drrs",
                format!(
                    "a buffer of {} bytes holds fewer than {n_images} {}x{} images",
                    drrs.size(),
                    t.cols,
                    t.rows
                ),
            ));
        }
        let params = SimParams {
            cols: t.cols,
            rows: t.rows,
            n_images: n_images as u32,
            measure: t.measure.code(),
            groups_per_image: GROUPS_PER_IMAGE,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
        };
        let resident = [Res::Buffer(drrs), Res::Buffer(&target.buffer)];
        let out_bytes = n_images as u64 * GROUPS_PER_IMAGE as u64 * 32;
        let groups = [GROUPS_PER_IMAGE, n_images as u32, 1];
        let d = Dispatch::new(bytemuck::bytes_of(&params), &resident, out_bytes, groups);
        let partials = self.kernel.run(device, queue, &d)?;
        Ok(partials
            .chunks(GROUPS_PER_IMAGE as usize * 8)
            .map(|img| {
                let mut m = Moments::default();
                for g in img.chunks(8) {
                    for k in 0..3 {
                        m.sums[0][k] += g[k] as f64;
                        m.sums[1][k] += g[4 + k] as f64;
                    }
                    m.non_finite += g[7] as u64;
                }
                m
            })
            .collect())
    }
}
