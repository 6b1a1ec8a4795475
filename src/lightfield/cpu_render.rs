//! The native CPU light-field renderer: a field held in host memory rendered by rayon over
//! image rows, for machines whose only adapter is a CPU (Mesa's lavapipe), where it is much
//! faster than the WGSL renderer run by the software driver (docs/performance.md).
//!
//! **Bit-compatible with the twin.** Every pixel is computed by the same f32 operations, in the
//! same order, as the CPU twin of the WGSL renderer (`layout::render_cpu`: each layout's
//! `render_ray`, `window_bilinear`, `blend4`, `SampleData::fetch`), so the images are equal to
//! the twin's bit for bit (tests/cpu_render.rs), NaN exactly where the twin's is. The speed
//! comes from work the twin repeats and this renderer does once, never from reordered floats:
//! - f16 and u16 samples are widened to f32 once, when the field is loaded (up to
//!   [`WIDEN_MAX_BYTES`] of f32; the same values the per-tap conversion gives); beyond that the
//!   sample type is resolved once per render (a monomorphised fetch per type, no `match` per
//!   tap) and f16 is widened inline ([`f16_to_f32`], equal to `half`'s conversion for all 65536
//!   patterns, tested);
//! - `floor` inline and branch-free ([`floor_f32`], equal to `f32::floor` for all 2^32
//!   patterns, tested; `f32::floor` is a libm call on the baseline x86-64 target);
//! - the 2PP in segments of 128 pixels of a row: the plane crossings and floors of all of them
//!   in a loop the compiler vectorises (each lane the twin's scalar operations), then the
//!   sample indices of each (st cell, uv cell) the segment enters, then all their loads in one
//!   loop of independent loads (many cache misses in flight at once, not one per cell behind
//!   the arithmetic: the loads reordered, never the arithmetic), then the taps;
//! - the DPP in segments of 128 pixels too, each step a loop over the segment: the rays, plane
//!   points, directions and direction lattice coordinates (vectorised: the twin's `atan2` is
//!   `atan2_f32`, f32 operations, no libm call), the taps' grid coordinates (vectorised), the
//!   footprints, all their loads, then the bilinears and the blend;
//! - per fan and per row: the plane offsets `z - src.z`, `row_step * y`;
//! - per pixel: the 2PP's two plane parameters `(z - src.z) / d.z` once each (the twin
//!   computes each twice, the same value);
//! - per direction (DPP): the grid steps `dpp_steps` in a table built once per field;
//! - the four windows (and DPP steps) of the last lattice cell, reused while neighbouring
//!   pixels stay in it (they mostly do: a cell spans several pixels);
//! - the 2PP's 16 samples of an (st cell, uv cell) loaded once for the run of pixels in it
//!   (most runs are several pixels: a uv cell spans several pixels and an st cell several
//!   more), and its four window bilinears in the four lanes of one `Vec4` (lane by lane the
//!   twin's scalar operations);
//! - no `Option` or `Vec` per tap; rayon over the rows of every fan of a call.

use glam::Vec2;
use rayon::prelude::*;

use super::field::AnyField;
use super::layout::{Fan, FanBeam, Layout, WindowGpu};
use super::samples::SampleData;
use crate::error::{Error, Result};

/// f16 to f32, bit for bit what `half::f16::to_f32` gives (tested over every pattern): normal
/// numbers and zeros are widened inline, branch-free (exact: rebias the exponent by 112, shift
/// the mantissa), the rare subnormals, infinities and NaNs go through `half` out of line.
#[inline(always)]
pub fn f16_to_f32(h: half::f16) -> f32 {
    let b = h.to_bits() as u32;
    let mag = b & 0x7fff;
    if mag.wrapping_sub(1) < 0x3ff || mag >= 0x7c00 {
        return f16_to_f32_rare(h);
    }
    // 0x1c000 = 112 << 10; a zero stays a zero of its sign.
    let wide = if mag == 0 { 0 } else { (mag + 0x1_c000) << 13 };
    f32::from_bits((b & 0x8000) << 16 | wide)
}

#[cold]
#[inline(never)]
fn f16_to_f32_rare(h: half::f16) -> f32 {
    h.to_f32()
}

/// `x.floor()` bit for bit for every non-NaN `x` (NaN stays NaN; tested over all 2^32
/// patterns), inline and branch-free so that it vectorises: on the baseline x86-64 target
/// `f32::floor` is a call into libm, four to ten of them per pixel. Below 2^23 in magnitude,
/// adding and subtracting 2^23 (with the sign of `x`) rounds to the nearest integer exactly;
/// step down where that rounded up; the sign is copied so that `-0.0` stays `-0.0`. From 2^23
/// on (and for infinities) every f32 is an integer already.
#[inline(always)]
pub fn floor_f32(x: f32) -> f32 {
    const TWO_23: f32 = 8_388_608.0;
    let c = TWO_23.copysign(x);
    let r = (x + c) - c;
    let r = if r > x { r - 1.0 } else { r };
    if x.abs() < TWO_23 {
        r.copysign(x)
    } else {
        x
    }
}

/// `Vec2::floor` bit for bit ([`floor_f32`] per component).
#[inline(always)]
pub(crate) fn floor2(v: Vec2) -> Vec2 {
    Vec2::new(floor_f32(v.x), floor_f32(v.y))
}

/// A sample array of one stored type: `at(i)` is `SampleData::fetch(i)` bit for bit.
pub(crate) trait Fetch: Copy + Send + Sync {
    fn at(self, i: usize) -> f32;
}

/// The samples of `K` channels at one lattice index: one channel as it is stored, or two
/// interleaved (`[total, bone]` side by side, so that one cache line serves both).
pub(crate) trait Channels<const K: usize>: Copy + Send + Sync {
    fn at(self, i: usize) -> [f32; K];
}

impl<S: Fetch> Channels<1> for S {
    #[inline(always)]
    fn at(self, i: usize) -> [f32; 1] {
        [Fetch::at(self, i)]
    }
}

/// Two channels interleaved in one array: sample `i` of channel `k` at `2 i + k`.
#[derive(Clone, Copy)]
pub(crate) struct Pairs<S>(S);
impl<S: Fetch> Channels<2> for Pairs<S> {
    #[inline(always)]
    fn at(self, i: usize) -> [f32; 2] {
        [self.0.at(2 * i), self.0.at(2 * i + 1)]
    }
}

/// The first of two interleaved channels alone (a two-material field rendered as one).
#[derive(Clone, Copy)]
pub(crate) struct FirstOfPairs<S>(S);
impl<S: Fetch> Fetch for FirstOfPairs<S> {
    #[inline(always)]
    fn at(self, i: usize) -> f32 {
        self.0.at(2 * i)
    }
}

#[derive(Clone, Copy)]
pub(crate) struct F32s<'a>(&'a [f32]);
impl Fetch for F32s<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> f32 {
        self.0[i]
    }
}

#[derive(Clone, Copy)]
pub(crate) struct F16s<'a>(&'a [half::f16]);
impl Fetch for F16s<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> f32 {
        f16_to_f32(self.0[i])
    }
}

#[derive(Clone, Copy)]
pub(crate) struct U16s<'a>(&'a [u16], f32);
impl Fetch for U16s<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> f32 {
        self.0[i] as f32 * self.1
    }
}

/// The first sample of the 2x2 footprint at lattice cell (k, l) of a window already looked up
/// (the twin's `window_bilinear` reads it, the next, and the two a window row on); `None`
/// where the footprint leaves the window (where `window_bilinear` is `None`).
#[inline(always)]
pub(crate) fn first_sample(w: &WindowGpu, k: i32, l: i32) -> Option<u32> {
    let (du, dv) = (k - w.u0, l - w.v0);
    if du < 0 || dv < 0 || du + 1 >= w.nu as i32 || dv + 1 >= w.nv as i32 {
        return None;
    }
    Some(w.offset + dv as u32 * w.nu + du as u32)
}

/// Pixels of a row handled together: first the lattice coordinates of all of them (a loop the
/// compiler vectorises: the divisions and floors in SIMD lanes, each lane the twin's scalar
/// operations), then the sample indices of every (st cell, uv cell) they enter, then the
/// loads of those cells (a loop of independent loads, so that many cache misses are in flight
/// at once instead of one per cell behind the arithmetic), then the taps' arithmetic.
pub(crate) const SEG: usize = 128;

/// What a row kernel reads: the samples of one stored type, one channel (or the first of two
/// interleaved) or two interleaved; resolved once per row, so that each kernel runs
/// monomorphised for its sample type (no `match` per tap).
#[derive(Clone, Copy)]
pub(crate) enum Reader<'a> {
    F32(F32s<'a>),
    F16(F16s<'a>),
    U16(U16s<'a>),
    FirstF32(FirstOfPairs<F32s<'a>>),
    FirstF16(FirstOfPairs<F16s<'a>>),
    FirstU16(FirstOfPairs<U16s<'a>>),
    PairsF32(Pairs<F32s<'a>>),
    PairsF16(Pairs<F16s<'a>>),
    PairsU16(Pairs<U16s<'a>>),
}

/// `$body` with `$s` bound to the [`Reader`]'s concrete sample accessor (a [`Channels`] of one
/// or two channels): each layout's kernel is written once, generic, and instantiated here.
macro_rules! with_reader {
    ($reader:expr, $s:ident => $body:expr) => {{
        use $crate::lightfield::cpu_render::Reader;
        match $reader {
            Reader::F32($s) => $body,
            Reader::F16($s) => $body,
            Reader::U16($s) => $body,
            Reader::FirstF32($s) => $body,
            Reader::FirstF16($s) => $body,
            Reader::FirstU16($s) => $body,
            Reader::PairsF32($s) => $body,
            Reader::PairsF16($s) => $body,
            Reader::PairsU16($s) => $body,
        }
    }};
}
pub(crate) use with_reader;

/// A layout's native CPU row kernel (it lives with the layout, in `layout/NAME/cpu_rows.rs`).
pub(crate) trait RowKernel: Send + Sync {
    /// Row `y` of `fan` through the field of window table `windows` and samples `s`: `K`
    /// values a pixel (the reader's channels), bit for bit the layout's `render_ray` of each
    /// pixel (NaN where it is `None`).
    fn row(&self, windows: &[WindowGpu], s: Reader<'_>, fan: &Fan, y: usize, out: &mut [f32]);
}

/// A layout the CPU renderer can render: every layout has one, beside its math
/// (`layout/NAME/cpu_rows.rs`).
pub trait CpuLayout: Layout {
    #[doc(hidden)]
    fn cpu_lattice(&self) -> CpuLattice;
}

/// What a layout hands the CPU renderer (opaque): its row kernel.
pub struct CpuLattice(pub(crate) Box<dyn RowKernel>);

/// The largest f32 copy of an f16 or u16 field the CPU renderer makes (1 GiB: a 512 MiB field);
/// larger fields are widened per tap instead.
pub const WIDEN_MAX_BYTES: u64 = 1 << 30;

/// A light field in host memory, ready for the CPU renderer: its lattice, window table and
/// samples. f16 and u16 samples are widened to f32 once, when the copy is at most
/// [`WIDEN_MAX_BYTES`]: the values the per-tap conversion gives (`f16_to_f32`, `v * scale`),
/// so the images are the same bit for bit, without a conversion per tap (a large share of an
/// f16 render's time: docs/performance.md).
pub struct CpuField {
    /// `"2PP"`, `"DPP"` (for names).
    pub kind: &'static str,
    /// The layout's row kernel.
    lattice: CpuLattice,
    windows: Vec<WindowGpu>,
    samples: SampleData,
    /// Whether `samples` holds two channels interleaved (a two-material field: `[total, bone]`
    /// per lattice sample), rendered with the same taps by [`CpuField::render_two`].
    two: bool,
}

/// `samples` as f32 when they are f16 or u16 and the copy fits [`WIDEN_MAX_BYTES`]: exactly the
/// values `F16s::at` / `U16s::at` fetch.
fn widened(samples: SampleData) -> SampleData {
    if samples.len() as u64 * 4 > WIDEN_MAX_BYTES {
        return samples;
    }
    match samples {
        SampleData::F16(v) => SampleData::F32(v.par_iter().map(|&h| f16_to_f32(h)).collect()),
        SampleData::U16(v, scale) => {
            SampleData::F32(v.par_iter().map(|&q| q as f32 * scale).collect())
        }
        f32s => f32s,
    }
}

impl CpuField {
    /// The field of `layout` with `samples`; refused when the samples do not fill the layout
    /// or a window lies outside them.
    pub fn new<L: CpuLayout>(layout: &L, samples: SampleData) -> Result<Self> {
        Self::new_with(layout, samples, true)
    }

    /// [`CpuField::new`]; with `widen` false the samples stay in their stored type and are
    /// converted per tap (what a field beyond [`WIDEN_MAX_BYTES`] does; the same images).
    pub fn new_with<L: CpuLayout>(layout: &L, samples: SampleData, widen: bool) -> Result<Self> {
        if samples.len() as u64 != layout.total_samples() {
            return Err(Error::param(
                "samples",
                format!(
                    "{} samples for a {} layout of {}",
                    samples.len(),
                    L::KIND,
                    layout.total_samples()
                ),
            ));
        }
        if let Some((n, w)) =
            layout.windows().iter().enumerate().find(|(_, w)| {
                w.offset + w.len() > samples.len() as u64 || w.offset > u32::MAX as u64
            })
        {
            return Err(Error::param(
                "windows",
                format!(
                    "window {n} ({w:?}) lies outside the {} samples",
                    samples.len()
                ),
            ));
        }
        Ok(CpuField {
            kind: L::KIND,
            lattice: layout.cpu_lattice(),
            windows: layout.windows().iter().map(WindowGpu::from).collect(),
            samples: if widen { widened(samples) } else { samples },
            two: false,
        })
    }

    /// A loaded field of any parameterization, its samples moved in (not copied); a
    /// two-material field's channels interleaved.
    pub fn of_field(field: AnyField) -> Result<Self> {
        crate::with_field!(field, f => {
            let two = f.bone.is_some();
            let widen = f.samples.len() as u64 * 4 * (1 + two as u64) <= WIDEN_MAX_BYTES;
            let mut cpu = Self::new_with(&f.layout, f.samples, widen)?;
            if let Some(bone) = f.bone {
                let bone = if widen { widened(bone) } else { bone };
                let total = std::mem::replace(&mut cpu.samples, SampleData::F32(Vec::new()));
                cpu.samples = total.interleave(bone)?;
                cpu.two = true;
            }
            Ok(cpu)
        })
    }

    /// Whether it holds a bone channel.
    pub fn has_bone(&self) -> bool {
        self.two
    }

    /// Host bytes held (window table and samples, widened to f32 where they were).
    pub fn host_bytes(&self) -> u64 {
        let per = self.samples.sample_type().bytes() as u64;
        (self.windows.len() * std::mem::size_of::<WindowGpu>()) as u64
            + self.samples.len() as u64 * per
    }

    /// The WEPL (mm) images of `fans` (beam frame), `cols x rows` each, fan after fan, row 0 at
    /// the top: bit for bit `layout::render_cpu` of every fan (NaN where a tap falls outside the
    /// stored windows). Rayon over all rows of all fans.
    pub fn render(&self, fans: &[FanBeam], cols: u32, rows: u32) -> Vec<f32> {
        let (cols, rows) = (cols as usize, rows as usize);
        let mut out = vec![0.0f32; fans.len() * cols * rows];
        if cols == 0 || rows == 0 {
            return out;
        }
        let fans: Vec<Fan> = fans.iter().map(Fan::from).collect();
        let o = &mut out;
        let s = match (&self.samples, self.two) {
            (SampleData::F32(v), false) => Reader::F32(F32s(v)),
            (SampleData::F16(v), false) => Reader::F16(F16s(v)),
            (SampleData::U16(v, scale), false) => Reader::U16(U16s(v, *scale)),
            (SampleData::F32(v), true) => Reader::FirstF32(FirstOfPairs(F32s(v))),
            (SampleData::F16(v), true) => Reader::FirstF16(FirstOfPairs(F16s(v))),
            (SampleData::U16(v, scale), true) => Reader::FirstU16(FirstOfPairs(U16s(v, *scale))),
        };
        self.render_with(s, 1, &fans, rows, cols, o);
        out
    }

    /// The whole-density (mm) and bone (mm·g/cm³) images of `fans` in one pass, the same taps
    /// for both: interleaved, `[total, bone]` per pixel, each channel bit for bit
    /// [`CpuField::render`] of that channel. `None` for a field of one material.
    pub fn render_two(&self, fans: &[FanBeam], cols: u32, rows: u32) -> Option<Vec<f32>> {
        if !self.two {
            return None;
        }
        let (cols, rows) = (cols as usize, rows as usize);
        let mut out = vec![0.0f32; 2 * fans.len() * cols * rows];
        if cols == 0 || rows == 0 {
            return Some(out);
        }
        let fans: Vec<Fan> = fans.iter().map(Fan::from).collect();
        let o = &mut out;
        let s = match &self.samples {
            SampleData::F32(v) => Reader::PairsF32(Pairs(F32s(v))),
            SampleData::F16(v) => Reader::PairsF16(Pairs(F16s(v))),
            SampleData::U16(v, scale) => Reader::PairsU16(Pairs(U16s(v, *scale))),
        };
        self.render_with(s, 2, &fans, rows, cols, o);
        Some(out)
    }

    /// Every row of every fan by the layout's kernel, rayon over them all; `k` values a pixel.
    fn render_with(
        &self,
        s: Reader<'_>,
        k: usize,
        fans: &[Fan],
        rows: usize,
        cols: usize,
        out: &mut [f32],
    ) {
        let (w, kernel) = (&self.windows[..], &*self.lattice.0);
        (out.par_chunks_mut(cols * k).enumerate()).for_each(|(n, line)| {
            kernel.row(w, s, &fans[n / rows], n % rows, line);
        });
    }
}
