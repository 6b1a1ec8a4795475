//! The bounded two-plane light slab (2PP) layout (DESIGN §5, thesis §5.1): which (s,t,u,v) rays
//! are stored for a projection space, and where each lives in one flat sample array.
//!
//! The st-plane `z = z_st` and the uv-plane `z = z_uv` are perpendicular to `z_b`. st samples sit
//! on the lattice `s_i = (i0 + i) * st_step`; uv samples on the global lattice
//! `u_k = k * uv_step`. Each st sample owns a rectangular uv window (ragged storage): the
//! intersection of three boxes on the uv-plane (field box projected from the st cell, source box
//! projected through it, the sigma cone), computed over the whole st cell that reads the sample
//! (quadrilinear interpolation reads the four st neighbours at the same (u,v)) and dilated by the
//! bilinear footprint. Windows never straddle a page of `PAGE_SAMPLES`, so the GPU can bind the
//! samples as fixed-size storage pages. Also the lattice uniform (`SlabParams`) and the f32 CPU
//! twins of `shaders/bake_2pp.wgsl` and `shaders/render_2pp.wgsl` (`impl Layout`).

mod cpu_rows;

use bytemuck::{Pod, Zeroable};
use glam::{DVec3, Vec3};
use serde::{Deserialize, Serialize};

use super::{
    blend4, check_stored_lattice, hull, intersect, lattice_span, place_in_page, window_bilinear,
    Layout, SpaceBounds, Window, WindowGpu, PAGE_SAMPLES,
};
use crate::error::{Error, Result};
use crate::geometry::space::{Aabb, Line, ProjectionSpace};
use crate::lightfield::samples::SampleData;

/// Where the planes sit and how finely they are sampled.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Slab2ppConfig {
    /// st-plane position along z_b, mm (beam frame; the isocenter is 0, the source at +d_si).
    pub z_st_mm: f64,
    /// uv-plane position along z_b, mm.
    pub z_uv_mm: f64,
    /// st lattice step, mm.
    pub st_step_mm: f64,
    /// uv lattice step, mm.
    pub uv_step_mm: f64,
}

/// A complete 2PP layout.
#[derive(Clone, Debug)]
pub struct Slab2ppLayout {
    pub space: ProjectionSpace,
    pub config: Slab2ppConfig,
    /// First st lattice index along s and t (`s_i = (i0 + i) * st_step`).
    pub st_first: [i64; 2],
    /// st samples along s and t.
    pub st_count: [u32; 2],
    /// One window per st sample, index `j * st_count[0] + i`.
    pub windows: Vec<Window>,
    /// Length of the flat sample array (windows plus page padding).
    pub total_samples: u64,
    /// The space's sigma (rad), which the windows were computed from.
    pub sigma: [f64; 2],
}

/// Where a ray falls in a layout: fractional st and uv lattice coordinates.
#[derive(Clone, Copy, Debug)]
pub struct SlabCoords {
    /// Fractional st index relative to the layout's first sample.
    pub st: [f64; 2],
    /// Fractional global uv lattice index.
    pub uv: [f64; 2],
}

/// The beam-frame line through lattice point `st` on `z_st` and `uv` on `z_uv` (mm).
pub fn lattice_line(config: &Slab2ppConfig, st: [f64; 2], uv: [f64; 2]) -> Line {
    let p = DVec3::new(st[0], st[1], config.z_st_mm);
    let q = DVec3::new(uv[0], uv[1], config.z_uv_mm);
    Line {
        origin: p,
        dir: q - p,
    }
}

/// One axis (s/u or t/v) of a layout. Every window is separable: its u interval depends on the
/// st sample's s index only, its v interval on the t index only, so each axis is computed once.
struct AxisPlan {
    /// First st lattice index and st sample count.
    first: i64,
    count: u32,
    /// Per st index: the inclusive uv lattice range `[lo, hi]`, or `None` when empty.
    uv: Vec<Option<[i64; 2]>>,
}

fn check_config(c: &Slab2ppConfig, sb: &Aabb) -> Result<()> {
    for (name, v) in [("st_step_mm", c.st_step_mm), ("uv_step_mm", c.uv_step_mm)] {
        Error::positive(name, v, "mm")?;
    }
    if !(c.z_st_mm.is_finite() && c.z_uv_mm.is_finite()) || (c.z_st_mm - c.z_uv_mm).abs() < 1.0 {
        return Err(Error::param(
            "z_st_mm/z_uv_mm",
            format!(
                "planes at {} and {} mm: must be finite and >= 1 mm apart",
                c.z_st_mm, c.z_uv_mm
            ),
        ));
    }
    for z in [c.z_st_mm, c.z_uv_mm] {
        if z >= sb.lo[2] {
            return Err(Error::param(
                "z_st_mm/z_uv_mm",
                format!(
                    "plane at {z} mm reaches the source box (z >= {:.1} mm)",
                    sb.lo[2]
                ),
            ));
        }
    }
    Ok(())
}

/// The st range of axis `a`: first lattice index and count (`None`: a step far too fine).
fn st_span(c: &Slab2ppConfig, b: &SpaceBounds, a: usize) -> Option<(i64, i64)> {
    let (sb, fb) = (&b.source_box, &b.field_box);
    let tan_sig = b.sigma[a].tan();

    // st range: corner lines (source box -> field box) crossing z_st, intersected with the sigma
    // cones from both boxes. All three are supersets of the valid crossings.
    let lines = hull(sb.corners().into_iter().flat_map(|p| {
        fb.corners().into_iter().map(move |q| {
            Line {
                origin: p,
                dir: q - p,
            }
            .at_z(c.z_st_mm)[a]
        })
    }));
    let cone = |b: &Aabb| {
        let dz = (b.lo[2] - c.z_st_mm).abs().max((b.hi[2] - c.z_st_mm).abs());
        [b.lo[a] - tan_sig * dz, b.hi[a] + tan_sig * dz]
    };
    let r = intersect(intersect(lines, cone(sb)), cone(fb));
    lattice_span(r[0], r[1], c.st_step_mm)
}

/// The uv intervals of axis `a` for its `count` st samples from `first` (`None`: an empty
/// window); an error when a window's lattice does not fit the GPU's indices.
fn axis_plan(
    c: &Slab2ppConfig,
    b: &SpaceBounds,
    a: usize,
    (first, count): (i64, u32),
) -> Result<AxisPlan> {
    let (sb, fb) = (&b.source_box, &b.field_box);
    let tan_sig = b.sigma[a].tan();
    let dz = c.z_uv_mm - c.z_st_mm;
    let uv = (0..count)
        .map(|i| {
            let centre = (first + i as i64) as f64 * c.st_step_mm;
            // The st cell that reads this sample.
            let cell = [centre - c.st_step_mm, centre + c.st_step_mm];
            // Source box projected through the cell.
            let src = hull(cell.iter().flat_map(|&s| {
                [sb.lo[a], sb.hi[a]].into_iter().flat_map(move |px| {
                    [sb.lo[2], sb.hi[2]]
                        .into_iter()
                        .map(move |pz| s + (s - px) * dz / (c.z_st_mm - pz))
                })
            }));
            // Sigma cone.
            let cone = [cell[0] - tan_sig * dz.abs(), cell[1] + tan_sig * dz.abs()];
            let mut r = intersect(src, cone);
            // Field box projected from the cell, when the st-plane lies outside its z-range.
            if c.z_st_mm < fb.lo[2] || c.z_st_mm > fb.hi[2] {
                let fld = hull(cell.iter().flat_map(|&s| {
                    [fb.lo[a], fb.hi[a]].into_iter().flat_map(move |qx| {
                        [fb.lo[2], fb.hi[2]]
                            .into_iter()
                            .map(move |qz| s + (qx - s) * dz / (qz - c.z_st_mm))
                    })
                }));
                r = intersect(r, fld);
            }
            if r[0] > r[1] {
                return Ok(None);
            }
            match lattice_span(r[0], r[1], c.uv_step_mm) {
                Some((lo, n)) if n as u64 <= PAGE_SAMPLES => Ok(Some([lo, lo + n - 1])),
                _ => Err(Error::param(
                    "uv_step_mm",
                    format!(
                        "{} mm: a uv window of {:.3e} samples along one axis, more than a page",
                        c.uv_step_mm,
                        (r[1] - r[0]) / c.uv_step_mm
                    ),
                )),
            }
        })
        .collect::<Result<_>>()?;
    Ok(AxisPlan { first, count, uv })
}

/// The st axes of `config`, refusing far too many st samples.
fn axis_plans(c: &Slab2ppConfig, b: &SpaceBounds) -> Result<[AxisPlan; 2]> {
    check_config(c, &b.source_box)?;
    // The st counts first, in f64: a far too fine step is refused before anything is allocated.
    let too_many = |n: f64| {
        Error::param(
            "st_step_mm",
            format!("{} mm: {n:.3e} st samples, far too many", c.st_step_mm),
        )
    };
    let spans = [st_span(c, b, 0), st_span(c, b, 1)];
    let [Some(s0), Some(s1)] = spans else {
        return Err(too_many(f64::INFINITY));
    };
    let n_st = s0.1 as f64 * s1.1 as f64;
    if n_st > 50_000_000.0 {
        return Err(too_many(n_st));
    }
    Ok([
        axis_plan(c, b, 0, (s0.0, s0.1 as u32))?,
        axis_plan(c, b, 1, (s1.0, s1.1 as u32))?,
    ])
}

/// Places the windows in st order (index `j * count_s + i`), never straddling a page; hands each
/// to `emit` and returns the total (padded) sample count.
fn place_windows(axes: &[AxisPlan; 2], mut emit: impl FnMut(Window)) -> Result<u64> {
    let mut offset = 0u64;
    for vj in &axes[1].uv {
        for ui in &axes[0].uv {
            let mut w = Window::default();
            if let (Some(u), Some(v)) = (ui, vj) {
                w.u0 = u[0] as i32;
                w.v0 = v[0] as i32;
                w.nu = (u[1] - u[0] + 1) as u32;
                w.nv = (v[1] - v[0] + 1) as u32;
                if w.len() > PAGE_SAMPLES {
                    return Err(Error::param(
                        "uv_step_mm",
                        format!("one uv window holds {} samples, more than a page", w.len()),
                    ));
                }
                offset = place_in_page(offset, w.len());
                w.offset = offset;
                offset += w.len();
            } else {
                w.offset = offset;
            }
            emit(w);
        }
    }
    Ok(offset)
}

impl Slab2ppLayout {
    /// Computes the layout of `space` for `config`.
    pub fn new(space: &ProjectionSpace, config: Slab2ppConfig) -> Result<Self> {
        let b = SpaceBounds::of(space)?;
        let axes = axis_plans(&config, &b)?;
        let mut windows = Vec::with_capacity(axes[0].count as usize * axes[1].count as usize);
        let total = place_windows(&axes, |w| windows.push(w))?;
        Ok(Self::assemble(space, config, &b, &axes, windows, total))
    }

    fn assemble(
        space: &ProjectionSpace,
        config: Slab2ppConfig,
        bounds: &SpaceBounds,
        axes: &[AxisPlan; 2],
        windows: Vec<Window>,
        total_samples: u64,
    ) -> Self {
        Slab2ppLayout {
            space: *space,
            config,
            st_first: [axes[0].first, axes[1].first],
            st_count: [axes[0].count, axes[1].count],
            windows,
            total_samples,
            sigma: bounds.sigma,
        }
    }

    /// Samples a classic (unbounded-window) slab of the same resolutions would store: every st
    /// sample holding the union of all uv windows.
    pub fn classic_samples(&self) -> u64 {
        let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) = (i64::MAX, i64::MIN, i64::MAX, i64::MIN);
        for w in self.windows.iter().filter(|w| !w.is_empty()) {
            u_lo = u_lo.min(w.u0 as i64);
            v_lo = v_lo.min(w.v0 as i64);
            u_hi = u_hi.max(w.u0 as i64 + w.nu as i64);
            v_hi = v_hi.max(w.v0 as i64 + w.nv as i64);
        }
        let n_st = self.windows.len() as u64;
        n_st * (u_hi - u_lo).max(0) as u64 * (v_hi - v_lo).max(0) as u64
    }

    /// st lattice coordinate (mm) of st sample (i, j).
    pub fn st_mm(&self, i: u32, j: u32) -> [f64; 2] {
        [
            (self.st_first[0] + i as i64) as f64 * self.config.st_step_mm,
            (self.st_first[1] + j as i64) as f64 * self.config.st_step_mm,
        ]
    }

    /// The beam-frame line of stored sample (st sample i, j; uv lattice k, l).
    pub fn sample_line(&self, i: u32, j: u32, k: i64, l: i64) -> Line {
        let uv = self.config.uv_step_mm;
        lattice_line(
            &self.config,
            self.st_mm(i, j),
            [k as f64 * uv, l as f64 * uv],
        )
    }

    /// Fractional lattice coordinates of a beam-frame line.
    pub fn coords(&self, line: &Line) -> SlabCoords {
        let st = line.at_z(self.config.z_st_mm);
        let uv = line.at_z(self.config.z_uv_mm);
        let c = &self.config;
        SlabCoords {
            st: [
                st[0] / c.st_step_mm - self.st_first[0] as f64,
                st[1] / c.st_step_mm - self.st_first[1] as f64,
            ],
            uv: [uv[0] / c.uv_step_mm, uv[1] / c.uv_step_mm],
        }
    }

    /// Whether every one of the 16 taps of a ray lies in a stored window.
    pub fn covers(&self, sc: &SlabCoords) -> bool {
        let i0 = sc.st[0].floor();
        let j0 = sc.st[1].floor();
        if !(i0 >= 0.0 && j0 >= 0.0)
            || i0 + 1.0 >= self.st_count[0] as f64
            || j0 + 1.0 >= self.st_count[1] as f64
        {
            return false;
        }
        let (k, l) = (sc.uv[0].floor() as i64, sc.uv[1].floor() as i64);
        for dj in 0..2 {
            for di in 0..2 {
                let w = &self.windows
                    [(j0 as usize + dj) * self.st_count[0] as usize + i0 as usize + di];
                if !w.holds_footprint(k, l) {
                    return false;
                }
            }
        }
        true
    }
}

/// `SlabParams` of `shaders/shared/slab_2pp.wgsl`: the lattice of a 2PP layout. Keep in sync.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct SlabParams {
    pub st_first: [i32; 2],
    pub st_count: [u32; 2],
    pub st_step_mm: f32,
    pub uv_step_mm: f32,
    pub z_st_mm: f32,
    pub z_uv_mm: f32,
}

/// A 2PP field's own attributes in its store (beside the shared ones).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Slab2ppStored {
    pub config: Slab2ppConfig,
    pub st_first: [i64; 2],
    pub st_count: [u32; 2],
}

impl Layout for Slab2ppLayout {
    type Config = Slab2ppConfig;
    type Stored = Slab2ppStored;
    type Params = SlabParams;
    const KIND: &'static str = "2PP";
    const MATH_VERSION: u32 = 1;
    const BAKE_SHADER: &'static str = "bake_2pp.wgsl";
    const RENDER_SHADER: &'static str = "render_2pp.wgsl";
    /// The same uv samples of neighbouring st points are lines a voxel or two apart; a
    /// window's own lines fan out over the whole CT.
    const BAKE_ACROSS_WINDOWS: bool = true;

    fn parameterization_of(_: &Slab2ppConfig) -> &'static str {
        "2pp"
    }
    fn accepts(parameterization: &str) -> bool {
        parameterization == "2pp"
    }
    fn new(space: &ProjectionSpace, config: Slab2ppConfig) -> Result<Self> {
        Slab2ppLayout::new(space, config)
    }
    fn count_samples(bounds: &SpaceBounds, config: &Slab2ppConfig) -> Result<u64> {
        place_windows(&axis_plans(config, bounds)?, |_| {})
    }
    fn from_stored(
        space: &ProjectionSpace,
        stored: &Slab2ppStored,
        windows: Vec<Window>,
        total: u64,
    ) -> Result<Self> {
        let (b, c) = (SpaceBounds::of(space)?, stored.config);
        let axes = axis_plans(&c, &b)?;
        check_stored_lattice(
            "st lattice",
            (stored.st_first, stored.st_count),
            (
                [axes[0].first, axes[1].first],
                [axes[0].count, axes[1].count],
            ),
            windows.len(),
        )?;
        Ok(Self::assemble(space, c, &b, &axes, windows, total))
    }
    fn stored(&self) -> Slab2ppStored {
        Slab2ppStored {
            config: self.config,
            st_first: self.st_first,
            st_count: self.st_count,
        }
    }
    fn space(&self) -> &ProjectionSpace {
        &self.space
    }
    fn config(&self) -> &Slab2ppConfig {
        &self.config
    }
    fn windows(&self) -> &[Window] {
        &self.windows
    }
    fn row_len(&self) -> usize {
        self.st_count[0] as usize
    }
    fn total_samples(&self) -> u64 {
        self.total_samples
    }
    fn params(&self) -> SlabParams {
        SlabParams {
            st_first: [self.st_first[0] as i32, self.st_first[1] as i32],
            st_count: self.st_count,
            st_step_mm: self.config.st_step_mm as f32,
            uv_step_mm: self.config.uv_step_mm as f32,
            z_st_mm: self.config.z_st_mm as f32,
            z_uv_mm: self.config.z_uv_mm as f32,
        }
    }
    fn covers_line(&self, line: &Line) -> bool {
        self.covers(&self.coords(line))
    }
    fn eps1(config: &Slab2ppConfig, line: &Line, z_range: [f64; 2]) -> f64 {
        crate::lightfield::plan::two_plane::eps1_lattice(config, line, z_range)
    }

    fn finest_step_mm(config: &Slab2ppConfig) -> f64 {
        config.st_step_mm.min(config.uv_step_mm)
    }

    fn bake_line(slab: &SlabParams, win: u32, w: &WindowGpu, local: u32) -> (Vec3, Vec3) {
        let i = win % slab.st_count[0];
        let j = win / slab.st_count[0];
        let k = w.u0 + (local % w.nu) as i32;
        let l = w.v0 + (local / w.nu) as i32;
        let p = Vec3::new(
            (slab.st_first[0] + i as i32) as f32 * slab.st_step_mm,
            (slab.st_first[1] + j as i32) as f32 * slab.st_step_mm,
            slab.z_st_mm,
        );
        let q = Vec3::new(
            k as f32 * slab.uv_step_mm,
            l as f32 * slab.uv_step_mm,
            slab.z_uv_mm,
        );
        (p, q - p)
    }

    fn render_ray(
        p: &SlabParams,
        windows: &[WindowGpu],
        samples: &SampleData,
        src: Vec3,
        d: Vec3,
    ) -> Option<f32> {
        let st_x =
            (src.x + d.x * ((p.z_st_mm - src.z) / d.z)) / p.st_step_mm - p.st_first[0] as f32;
        let st_y =
            (src.y + d.y * ((p.z_st_mm - src.z) / d.z)) / p.st_step_mm - p.st_first[1] as f32;
        let uv_x = (src.x + d.x * ((p.z_uv_mm - src.z) / d.z)) / p.uv_step_mm;
        let uv_y = (src.y + d.y * ((p.z_uv_mm - src.z) / d.z)) / p.uv_step_mm;
        let (s0, t0, u0, v0) = (st_x.floor(), st_y.floor(), uv_x.floor(), uv_y.floor());
        let (fs, ft, fu, fv) = (st_x - s0, st_y - t0, uv_x - u0, uv_y - v0);
        if s0 < 0.0
            || t0 < 0.0
            || s0 + 1.0 >= p.st_count[0] as f32
            || t0 + 1.0 >= p.st_count[1] as f32
        {
            return None;
        }
        let (i, j, k, l) = (s0 as u32, t0 as u32, u0 as i32, v0 as i32);
        let row = p.st_count[0];
        let tap = |st: u32| window_bilinear(windows, samples, st, k, l, fu, fv);
        Some(blend4(
            tap(j * row + i)?,
            tap(j * row + i + 1)?,
            tap((j + 1) * row + i)?,
            tap((j + 1) * row + i + 1)?,
            fs,
            ft,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::space::SplitMix;

    fn layout() -> Slab2ppLayout {
        Slab2ppLayout::new(
            &ProjectionSpace::REFERENCE,
            Slab2ppConfig {
                z_st_mm: 0.0,
                z_uv_mm: 250.0,
                st_step_mm: 4.0,
                uv_step_mm: 4.0,
            },
        )
        .unwrap()
    }

    #[test]
    fn random_valid_rays_are_covered() {
        let l = layout();
        let mut rng = SplitMix(42);
        for _ in 0..100_000 {
            let (pose, f, line) = l.space.sample_ray(&mut rng);
            assert!(l.covers(&l.coords(&line)), "pose {pose} field {f:?}");
        }
    }

    #[test]
    fn bounded_slab_saves_storage() {
        let l = layout();
        let saved = 1.0 - l.stored_samples() as f64 / l.classic_samples() as f64;
        assert!(saved > 0.5, "saved only {saved}");
    }

    #[test]
    fn bad_configs_are_refused() {
        let sp = ProjectionSpace::REFERENCE;
        let base = Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 250.0,
            st_step_mm: 4.0,
            uv_step_mm: 4.0,
        };
        for bad in [
            Slab2ppConfig {
                st_step_mm: 0.0,
                ..base
            },
            Slab2ppConfig {
                z_uv_mm: 0.0,
                ..base
            },
            Slab2ppConfig {
                z_uv_mm: 990.0,
                ..base
            },
        ] {
            assert!(Slab2ppLayout::new(&sp, bad).is_err(), "{bad:?}");
        }
    }
}
