//! The direction-and-point light field (DPP) layout (DESIGN §6, thesis §3.2.4, §5.3): which
//! (direction, point) rays are stored for a projection space, and where each lives in the same
//! flat, paged sample array as the 2PP's.
//!
//! **Directions** (toward the source, `d.z > 0`) are spherical coordinates whose pole is the
//! beam-frame `y_b` axis, perpendicular to `z_b`:
//! `d(θ, φ) = (sin θ sin φ, cos θ, sin θ cos φ)`, so the sampled cap (lines within sigma of the
//! beam axis) lies on the equator (θ near 90°, φ near 0) where patches are nearly uniform.
//! Axis 0 of the direction lattice is φ, `φ_j = j Δ`. Axis 1 is `w`, with `d.y = sin w`:
//! - spherical (thesis eq. 5.4, re-axed): the elevation `w = e = 90° - θ`, `e_i = i Δ`;
//! - equal-area (eq. 5.6): `w = s = cos θ`, `s_i = i Δ` (Δ in radians, the same step as the
//!   spherical one at the equator, where `ds = sin θ dθ = dθ`): every cell has solid angle Δ².
//!
//! A valid ray's direction has `|φ| <= sigma_x` (`tan φ = d.x / d.z`) and `|e| <= sigma_y`
//! (`tan |e| = |d.y| / |d.xz| <= |d.y| / d.z`), so the direction lattice is a rectangle.
//!
//! **Positions**: ONE plane P, `z_b = 0`, through the isocenter. The line of direction `d`
//! through `p` on P is stored at lattice point `p = (k u_step, l v_step, 0)` of that direction's
//! own grid, `u_step = h / cos φ`, `v_step = h / sin θ`: reprojected along `d` onto the plane
//! orthogonal to `d`, the grid's x step has length `h` along `e_φ = (cos φ, 0, -sin φ)` and its y
//! step length `h` along `e_θ` (the grid is sheared, not stretched), so every cell has area
//! `u_step v_step d.z = h²` (thesis §5.3.2, fig. 5.5): lines are equally dense in every direction.
//!
//! **Windows**: direction `(i, j)` stores the points of P where a valid ray whose direction lies
//! in any of the four direction cells around `(i, j)` crosses P (rendering reads a direction for
//! every ray in those cells). Every valid ray passes through the field box and the source box,
//! so its crossing is the projection of a point of each box along its direction: the window is
//! the intersection of both boxes' projections onto P, over the slopes `d.xy / d.z` of the
//! direction neighbourhood. This is the field box projected along `d` (bounding box) plus the
//! directional-gap margins of eq. 5.7, 5.8 (the projected position moves by `z Δslope` across a
//! gap), made exact over the neighbourhood, and tightened by the source box. The lattice range
//! is then dilated for the bilinear footprint. Storage is ragged and paged exactly as the 2PP's
//! ([`Window`], [`PAGE_SAMPLES`], [`place_in_page`]), window index `i * count[0] + j`.
//!
//! Also the lattice uniform (`DppParams`) and the f32 CPU twins of `shaders/shared/dpp.wgsl`,
//! `shaders/bake_dpp.wgsl` and `shaders/render_dpp.wgsl` (`impl Layout`).

mod cpu_rows;

use bytemuck::{Pod, Zeroable};
use glam::{DVec3, Vec2, Vec3};
use serde::{Deserialize, Serialize};

use super::{
    blend4, check_stored_lattice, hull, intersect, lattice_span, place_in_page, window_bilinear,
    Layout, SpaceBounds, Window, WindowGpu, PAGE_SAMPLES,
};
use crate::error::{Error, Result};
use crate::geometry::space::{Aabb, Line, ProjectionSpace};
use crate::lightfield::samples::SampleData;

/// The plane P's position along z_b, mm: through the isocenter.
pub const PLANE_Z_MM: f64 = 0.0;

/// How directions are sampled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DirGrid {
    /// Regular in (θ, φ) (thesis eq. 5.4 with the pole perpendicular to z_b).
    Spherical,
    /// Regular in (s = cos θ, φ): equal-area cells (thesis eq. 5.6).
    EqualArea,
}

impl DirGrid {
    /// The `parameterization` attribute of a field: `"dpp"` or `"dpp-equal-area"`.
    pub fn parameterization(self) -> &'static str {
        match self {
            DirGrid::Spherical => "dpp",
            DirGrid::EqualArea => "dpp-equal-area",
        }
    }

    /// The grid of a `parameterization` attribute, if it names a DPP.
    pub fn from_parameterization(p: &str) -> Option<Self> {
        [DirGrid::Spherical, DirGrid::EqualArea]
            .into_iter()
            .find(|g| g.parameterization() == p)
    }

    /// `(cos θ, sin θ)` at axis-1 lattice value `w` (elevation, or `s`).
    #[inline]
    pub fn theta_trig(self, w: f64) -> (f64, f64) {
        match self {
            DirGrid::Spherical => (w.sin(), w.cos()),
            DirGrid::EqualArea => (w, (1.0 - w * w).max(0.0).sqrt()),
        }
    }

    /// Axis-1 value `w` of a unit direction.
    #[inline]
    pub fn axis1_of(self, d: DVec3) -> f64 {
        match self {
            DirGrid::Spherical => d.y.atan2(d.x.hypot(d.z)),
            DirGrid::EqualArea => d.y,
        }
    }

    /// Axis-1 value of elevation `e` (radians).
    fn axis1_of_elevation(self, e: f64) -> f64 {
        match self {
            DirGrid::Spherical => e,
            DirGrid::EqualArea => e.sin(),
        }
    }
}

/// The direction lattice step and the positional resolution of a DPP.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DppConfig {
    pub grid: DirGrid,
    /// Directional step, degrees: Δφ = Δe (spherical); for equal-area, Δφ and Δs = Δφ in radians.
    pub dir_step_deg: f64,
    /// Positional step `h` on the plane orthogonal to each direction, mm.
    pub pos_step_mm: f64,
}

impl DppConfig {
    /// The directional step in lattice units (radians of φ and e, or units of s).
    pub fn dir_step(&self) -> f64 {
        self.dir_step_deg.to_radians()
    }

    /// Unit direction (toward the source) of global lattice indices `(n_phi, n_w)`.
    #[inline]
    pub fn direction(&self, n_phi: i64, n_w: i64) -> DVec3 {
        let step = self.dir_step();
        let phi = n_phi as f64 * step;
        let (cos_t, sin_t) = self.grid.theta_trig(n_w as f64 * step);
        DVec3::new(sin_t * phi.sin(), cos_t, sin_t * phi.cos())
    }

    /// The steps `[u_step, v_step]` (mm) of direction `(n_phi, n_w)`'s grid on P:
    /// `h / cos φ`, `h / sin θ`.
    #[inline]
    pub fn steps(&self, n_phi: i64, n_w: i64) -> [f64; 2] {
        let step = self.dir_step();
        let (_, sin_t) = self.grid.theta_trig(n_w as f64 * step);
        [
            self.pos_step_mm / (n_phi as f64 * step).cos(),
            self.pos_step_mm / sin_t,
        ]
    }

    /// Fractional global lattice coordinates `(φ, w) / Δ` of a line's direction, and its
    /// crossing with P (mm). The line's sense does not matter.
    pub fn line_coords(&self, line: &Line) -> ([f64; 2], [f64; 2]) {
        let d = toward_source(line).normalize();
        let step = self.dir_step();
        (
            [d.x.atan2(d.z) / step, self.grid.axis1_of(d) / step],
            line.at_z(PLANE_Z_MM),
        )
    }
}

/// A line's direction, reversed if needed to point toward the source (`d.z >= 0`).
pub(crate) fn toward_source(line: &Line) -> DVec3 {
    if line.dir.z < 0.0 {
        -line.dir
    } else {
        line.dir
    }
}

/// Where a ray falls in a layout.
#[derive(Clone, Copy, Debug)]
pub struct DppCoords {
    /// Fractional direction index (φ, w) relative to the layout's first direction.
    pub dir: [f64; 2],
    /// Crossing with P, mm (x_b, y_b).
    pub pos: [f64; 2],
}

/// A complete DPP layout.
#[derive(Clone, Debug)]
pub struct DppLayout {
    pub space: ProjectionSpace,
    pub config: DppConfig,
    /// First global lattice index along φ and w.
    pub dir_first: [i64; 2],
    /// Directions along φ and w.
    pub dir_count: [u32; 2],
    /// One window per direction, index `i * dir_count[0] + j` (i along w, j along φ); its
    /// `u0, v0, nu, nv` count that direction's own grid steps.
    pub windows: Vec<Window>,
    /// Length of the flat sample array (windows plus page padding).
    pub total_samples: u64,
    /// The space's sigma (rad), which the windows were computed from.
    pub sigma: [f64; 2],
}

/// An inclusive interval.
type Interval = [f64; 2];

/// The projections onto P, along every slope in `slope` (`d.x / d.z` or `d.y / d.z`), of the
/// box's extent on axis `a`: `X_a - X_z m` is bilinear in (X_z, m), so its extremes are at
/// the corners.
fn projected(b: &Aabb, a: usize, slope: Interval) -> Interval {
    hull([b.lo[a], b.hi[a]].into_iter().flat_map(|x| {
        [b.lo[2], b.hi[2]]
            .into_iter()
            .flat_map(move |z| slope.map(|m| x - (z - PLANE_Z_MM) * m))
    }))
}

fn check_config(c: &DppConfig, sigma: [f64; 2]) -> Result<()> {
    if !(c.dir_step_deg.is_finite() && c.dir_step_deg > 0.0 && c.dir_step_deg <= 10.0) {
        return Err(Error::param(
            "dir_step_deg",
            format!("{} deg: must be in (0, 10]", c.dir_step_deg),
        ));
    }
    Error::positive("pos_step_mm", c.pos_step_mm, "mm")?;
    // The cap plus the dilation must stay well away from the poles and from d.z = 0.
    let reach = sigma[0].max(sigma[1]) + 2.0 * c.dir_step();
    if reach >= 80f64.to_radians() {
        return Err(Error::param(
            "dir_step_deg",
            format!(
                "the direction cap reaches {:.1} deg from the beam axis: too close to 90 deg",
                reach.to_degrees()
            ),
        ));
    }
    Ok(())
}

/// First global lattice index and count covering `[lo, hi]` so that `floor(x)` and
/// `floor(x) + 1` exist for every `x` in it (the bilinear interpolation), when the count is at
/// most `max` (checked before any cast).
fn lattice_range(lo: f64, hi: f64, step: f64, max: u64) -> Option<(i64, u32)> {
    lattice_span(lo, hi, step)
        .filter(|(_, n)| *n as u64 <= max)
        .map(|(first, n)| (first, n as u32))
}

/// The direction lattice of `config` for `sigma`: `(first, count)` along φ and w.
fn direction_lattice(c: &DppConfig, sigma: [f64; 2]) -> Result<[(i64, u32); 2]> {
    check_config(c, sigma)?;
    let step = c.dir_step();
    let w = c.grid.axis1_of_elevation(sigma[1]);
    const MAX_DIRECTIONS: u64 = 4_000_000;
    let too_many = |n: String| {
        Error::param(
            "dir_step_deg",
            format!("{} deg: {n} directions, far too many", c.dir_step_deg),
        )
    };
    let (Some(a0), Some(a1)) = (
        lattice_range(-sigma[0], sigma[0], step, MAX_DIRECTIONS),
        lattice_range(-w, w, step, MAX_DIRECTIONS),
    ) else {
        return Err(too_many(format!(
            "{:.3e}",
            (2.0 * sigma[0] / step) * (2.0 * w / step)
        )));
    };
    let n = a0.1 as u64 * a1.1 as u64;
    if n > MAX_DIRECTIONS {
        return Err(too_many(n.to_string()));
    }
    Ok([a0, a1])
}

/// The lattice window of direction `(n_phi, n_w)` (global indices): `[k0, l0, nu, nv]`, or
/// `None` when no valid ray near that direction exists; an error when it holds more than a page.
fn direction_window(
    c: &DppConfig,
    b: &SpaceBounds,
    n_phi: i64,
    n_w: i64,
) -> Result<Option<[i64; 4]>> {
    let step = c.dir_step();
    // The direction neighbourhood: the four cells around the sample.
    let phi = [(n_phi - 1) as f64 * step, (n_phi + 1) as f64 * step];
    let w = [(n_w - 1) as f64 * step, (n_w + 1) as f64 * step];
    let mx = [phi[0].tan(), phi[1].tan()];
    // cot θ is increasing in w for both grids; 1 / cos φ is smallest at the φ nearest 0.
    let cot = w.map(|w| {
        let (cos_t, sin_t) = c.grid.theta_trig(w);
        cos_t / sin_t
    });
    let phi_min = if phi[0] <= 0.0 && phi[1] >= 0.0 {
        0.0
    } else {
        phi[0].abs().min(phi[1].abs())
    };
    let sec = [
        1.0 / phi_min.cos(),
        1.0 / phi[0].abs().max(phi[1].abs()).cos(),
    ];
    let my = hull([
        cot[0] * sec[0],
        cot[0] * sec[1],
        cot[1] * sec[0],
        cot[1] * sec[1],
    ]);
    let x = intersect(
        projected(&b.field_box, 0, mx),
        projected(&b.source_box, 0, mx),
    );
    let y = intersect(
        projected(&b.field_box, 1, my),
        projected(&b.source_box, 1, my),
    );
    if x[0] > x[1] || y[0] > y[1] {
        return Ok(None);
    }
    let [us, vs] = c.steps(n_phi, n_w);
    match (
        lattice_range(x[0], x[1], us, PAGE_SAMPLES),
        lattice_range(y[0], y[1], vs, PAGE_SAMPLES),
    ) {
        (Some((k0, nu)), Some((l0, nv))) if nu as u64 * nv as u64 <= PAGE_SAMPLES => {
            Ok(Some([k0, l0, nu as i64, nv as i64]))
        }
        _ => Err(Error::param(
            "pos_step_mm",
            format!(
                "{} mm: one direction's window holds {:.3e} samples, more than a page",
                c.pos_step_mm,
                ((x[1] - x[0]) / us + 2.0) * ((y[1] - y[0]) / vs + 2.0)
            ),
        )),
    }
}

/// Computes every window in storage order, placing them in pages; hands each to `emit` and
/// returns the total (padded) sample count.
fn place_windows(
    c: &DppConfig,
    b: &SpaceBounds,
    axes: &[(i64, u32); 2],
    mut emit: impl FnMut(Window),
) -> Result<u64> {
    let mut offset = 0u64;
    for i in 0..axes[1].1 as i64 {
        for j in 0..axes[0].1 as i64 {
            let mut w = Window::default();
            if let Some([k0, l0, nu, nv]) = direction_window(c, b, axes[0].0 + j, axes[1].0 + i)? {
                w.u0 = k0 as i32;
                w.v0 = l0 as i32;
                w.nu = nu as u32;
                w.nv = nv as u32;
                offset = place_in_page(offset, w.len());
            }
            w.offset = offset;
            offset += w.len();
            emit(w);
        }
    }
    Ok(offset)
}

impl DppLayout {
    /// Computes the layout of `space` for `config`.
    pub fn new(space: &ProjectionSpace, config: DppConfig) -> Result<Self> {
        let b = SpaceBounds::of(space)?;
        let axes = direction_lattice(&config, b.sigma)?;
        let mut windows = Vec::with_capacity(axes[0].1 as usize * axes[1].1 as usize);
        let total = place_windows(&config, &b, &axes, |w| windows.push(w))?;
        Ok(Self::assemble(space, config, &b, &axes, windows, total))
    }

    fn assemble(
        space: &ProjectionSpace,
        config: DppConfig,
        bounds: &SpaceBounds,
        axes: &[(i64, u32); 2],
        windows: Vec<Window>,
        total_samples: u64,
    ) -> Self {
        DppLayout {
            space: *space,
            config,
            dir_first: [axes[0].0, axes[1].0],
            dir_count: [axes[0].1, axes[1].1],
            windows,
            total_samples,
            sigma: bounds.sigma,
        }
    }

    /// Number of directions.
    pub fn directions(&self) -> usize {
        self.windows.len()
    }

    /// Global lattice indices `(n_phi, n_w)` of direction `(i, j)` (i along w, j along φ).
    pub fn global(&self, i: u32, j: u32) -> (i64, i64) {
        (self.dir_first[0] + j as i64, self.dir_first[1] + i as i64)
    }

    /// The beam-frame line of stored sample (direction i, j; lattice point k, l of its grid).
    pub fn sample_line(&self, i: u32, j: u32, k: i64, l: i64) -> Line {
        let (n_phi, n_w) = self.global(i, j);
        let [us, vs] = self.config.steps(n_phi, n_w);
        Line {
            origin: DVec3::new(k as f64 * us, l as f64 * vs, PLANE_Z_MM),
            dir: self.config.direction(n_phi, n_w),
        }
    }

    /// Where a beam-frame line falls in the layout.
    pub fn coords(&self, line: &Line) -> DppCoords {
        let (g, pos) = self.config.line_coords(line);
        DppCoords {
            dir: [
                g[0] - self.dir_first[0] as f64,
                g[1] - self.dir_first[1] as f64,
            ],
            pos,
        }
    }

    /// Whether every one of the 16 taps of a ray lies in a stored window.
    pub fn covers(&self, dc: &DppCoords) -> bool {
        let j0 = dc.dir[0].floor();
        let i0 = dc.dir[1].floor();
        if !(i0 >= 0.0 && j0 >= 0.0)
            || j0 + 1.0 >= self.dir_count[0] as f64
            || i0 + 1.0 >= self.dir_count[1] as f64
        {
            return false;
        }
        let (i0, j0) = (i0 as u32, j0 as u32);
        for di in 0..2 {
            for dj in 0..2 {
                let (i, j) = (i0 + di, j0 + dj);
                let (n_phi, n_w) = self.global(i, j);
                let [us, vs] = self.config.steps(n_phi, n_w);
                let w = &self.windows[(i * self.dir_count[0] + j) as usize];
                let (k, l) = (
                    (dc.pos[0] / us).floor() as i64,
                    (dc.pos[1] / vs).floor() as i64,
                );
                if !w.holds_footprint(k, l) {
                    return false;
                }
            }
        }
        true
    }

    /// [`patch_area_ratio`] of this layout's direction lattice.
    pub fn patch_area_ratio(&self) -> f64 {
        patch_area_ratio(
            self.config.grid,
            self.config.dir_step_deg,
            self.dir_first[1],
            self.dir_count[1],
        )
    }
}

/// Solid angle (sr) of the direction cell between global axis-1 samples `n_w` and `n_w + 1`
/// (and two adjacent φ samples): `Δφ |cos θ(n_w) - cos θ(n_w + 1)|`, the exact area of a
/// spherical rectangle. It does not depend on φ.
pub fn patch_area(grid: DirGrid, dir_step_deg: f64, n_w: i64) -> f64 {
    let step = dir_step_deg.to_radians();
    let (c0, _) = grid.theta_trig(n_w as f64 * step);
    let (c1, _) = grid.theta_trig((n_w + 1) as f64 * step);
    step * (c1 - c0).abs()
}

/// Smallest over largest cell area across the sampled cap: the axis-1 cells between the
/// `count` samples from global index `first` (thesis §5.3.1: about 1 : 0.935 for a spherical
/// grid at 1° steps; 1 for the equal-area grid). The line density of a DPP varies by as much.
pub fn patch_area_ratio(grid: DirGrid, dir_step_deg: f64, first: i64, count: u32) -> f64 {
    let areas =
        (0..count.saturating_sub(1) as i64).map(|i| patch_area(grid, dir_step_deg, first + i));
    let [lo, hi] = hull(areas);
    if hi > 0.0 {
        lo / hi
    } else {
        1.0
    }
}

/// `DppParams` of `shaders/shared/dpp.wgsl`: the lattices of a DPP layout. Keep in sync.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct DppParams {
    /// First global lattice index along φ and w.
    pub dir_first: [i32; 2],
    pub dir_count: [u32; 2],
    /// Directional step in lattice units (radians of φ and e, or units of s = cos θ).
    pub dir_step: f32,
    /// Positional step h on the plane orthogonal to each direction, mm.
    pub pos_step_mm: f32,
    /// 1 for the equal-area grid, 0 for the spherical one.
    pub equal_area: u32,
    pub _pad: u32,
}

/// CPU twin of `dpp_theta_trig` (shaders/shared/dpp.wgsl): `(cos θ, sin θ)` at global axis-1
/// lattice index `n`, in f32.
pub fn dpp_theta_trig(p: &DppParams, n: i32) -> Vec2 {
    let w = n as f32 * p.dir_step;
    if p.equal_area != 0 {
        return Vec2::new(w, (1.0 - w * w).max(0.0).sqrt());
    }
    Vec2::new(w.sin(), w.cos())
}

/// CPU twin of `dpp_direction`: the unit direction (toward the source) of `(n_phi, n_w)`.
pub fn dpp_direction(p: &DppParams, n_phi: i32, n_w: i32) -> Vec3 {
    let phi = n_phi as f32 * p.dir_step;
    let t = dpp_theta_trig(p, n_w);
    Vec3::new(t.y * phi.sin(), t.x, t.y * phi.cos())
}

/// CPU twin of `dpp_steps`: grid steps on P of direction `(n_phi, n_w)`, mm.
pub fn dpp_steps(p: &DppParams, n_phi: i32, n_w: i32) -> Vec2 {
    let phi = n_phi as f32 * p.dir_step;
    Vec2::new(
        p.pos_step_mm / phi.cos(),
        p.pos_step_mm / dpp_theta_trig(p, n_w).y,
    )
}

/// CPU twin of `dpp_dir_coords`: fractional direction index (φ, w) relative to the first
/// direction of a unit direction `d` (d.z > 0): [`dpp_coords_of_angles`] of
/// [`dpp_dir_angles`].
pub fn dpp_dir_coords(p: &DppParams, d: Vec3) -> Vec2 {
    dpp_coords_of_angles(p, dpp_dir_angles(p, d))
}

/// The first half of [`dpp_dir_coords`]: the direction's φ (rad) and w (θ in rad on the
/// spherical grid, sin θ on the equal-area one), by [`atan2_f32`].
#[inline(always)]
pub fn dpp_dir_angles(p: &DppParams, d: Vec3) -> Vec2 {
    let w = if p.equal_area == 0 {
        atan2_f32(d.y, Vec2::new(d.x, d.z).length())
    } else {
        d.y
    };
    Vec2::new(atan2_f32(d.x, d.z), w)
}

/// `atan2(y, x)` in f32 operations only (no libm call), so that a loop of them vectorises and
/// every platform gives the same bits: the CPU twin's and the CPU renderer's (the WGSL
/// renderer uses the GPU's `atan2`, within WGSL's bound). Within 3 ulp of the exact angle
/// (2e-7 relative; checked against f64 `atan2` in tests/cpu_render.rs), with the signs and
/// quadrants of `atan2`: `atan2(±0, +0) = ±0`, `atan2(±0, -0) = ±π`, NaN for NaN; both inputs
/// infinite give NaN. Octant reduction to `t = min / max` of |x|, |y| in [0, 1], then `t`
/// above tan(π/8) mapped by `(t - 1) / (t + 1)` (offset π/4), and the minimax polynomial of
/// Cephes' `atanf` on |t| <= tan(π/8).
#[inline(always)]
pub fn atan2_f32(y: f32, x: f32) -> f32 {
    const FRAC_PI_2: f32 = std::f32::consts::FRAC_PI_2;
    const FRAC_PI_4: f32 = std::f32::consts::FRAC_PI_4;
    const TAN_PI_8: f32 = 0.414_213_57;
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = if ay > ax { (ax, ay) } else { (ay, ax) };
    let t = if hi == 0.0 { 0.0 } else { lo / hi };
    let big = t > TAN_PI_8;
    let u = if big { (t - 1.0) / (t + 1.0) } else { t };
    let z = u * u;
    let poly =
        (((8.053_744_6e-2 * z - 1.387_768_5e-1) * z + 1.997_771_1e-1) * z - 3.333_295e-1) * z * u
            + u;
    let a = if big { FRAC_PI_4 + poly } else { poly };
    let a = if ay > ax { FRAC_PI_2 - a } else { a };
    let a = if x.is_sign_negative() {
        std::f32::consts::PI - a
    } else {
        a
    };
    // A NaN input makes `t` NaN, and NaN stays NaN through the rest.
    a.copysign(y)
}

/// The second half of [`dpp_dir_coords`]: the angles as a fractional direction index.
#[inline]
pub fn dpp_coords_of_angles(p: &DppParams, angles: Vec2) -> Vec2 {
    angles / p.dir_step - Vec2::new(p.dir_first[0] as f32, p.dir_first[1] as f32)
}

/// A DPP field's own attributes in its store (beside the shared ones).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DppStored {
    /// Direction grid, directional step, positional step.
    pub config: DppConfig,
    /// The plane P along z_b, mm (the isocenter: 0).
    pub plane_z_mm: f64,
    /// First global direction lattice index along φ and w, and the direction counts.
    pub dir_first: [i64; 2],
    pub dir_count: [u32; 2],
}

impl Layout for DppLayout {
    type Config = DppConfig;
    type Stored = DppStored;
    type Params = DppParams;
    const KIND: &'static str = "DPP";
    const MATH_VERSION: u32 = 1;
    const BAKE_SHADER: &'static str = "bake_dpp.wgsl";
    const RENDER_SHADER: &'static str = "render_dpp.wgsl";
    /// A window's lines are parallel neighbours; across windows (directions) the walk is
    /// slower (docs/performance.md).
    const BAKE_ACROSS_WINDOWS: bool = false;

    fn parameterization_of(config: &DppConfig) -> &'static str {
        config.grid.parameterization()
    }
    fn accepts(parameterization: &str) -> bool {
        DirGrid::from_parameterization(parameterization).is_some()
    }
    fn new(space: &ProjectionSpace, config: DppConfig) -> Result<Self> {
        DppLayout::new(space, config)
    }
    fn count_samples(bounds: &SpaceBounds, config: &DppConfig) -> Result<u64> {
        let axes = direction_lattice(config, bounds.sigma)?;
        place_windows(config, bounds, &axes, |_| {})
    }
    fn from_stored(
        space: &ProjectionSpace,
        stored: &DppStored,
        windows: Vec<Window>,
        total: u64,
    ) -> Result<Self> {
        if stored.plane_z_mm != PLANE_Z_MM {
            return Err(Error::param(
                "plane_z_mm",
                format!(
                    "plane P at z = {} mm; this code places it at {PLANE_Z_MM} mm",
                    stored.plane_z_mm
                ),
            ));
        }
        let (b, c) = (SpaceBounds::of(space)?, stored.config);
        let axes = direction_lattice(&c, b.sigma)?;
        check_stored_lattice(
            "direction lattice",
            (stored.dir_first, stored.dir_count),
            ([axes[0].0, axes[1].0], [axes[0].1, axes[1].1]),
            windows.len(),
        )?;
        Ok(Self::assemble(space, c, &b, &axes, windows, total))
    }
    fn stored(&self) -> DppStored {
        DppStored {
            config: self.config,
            plane_z_mm: PLANE_Z_MM,
            dir_first: self.dir_first,
            dir_count: self.dir_count,
        }
    }
    fn space(&self) -> &ProjectionSpace {
        &self.space
    }
    fn config(&self) -> &DppConfig {
        &self.config
    }
    fn windows(&self) -> &[Window] {
        &self.windows
    }
    fn row_len(&self) -> usize {
        self.dir_count[0] as usize
    }
    fn total_samples(&self) -> u64 {
        self.total_samples
    }
    fn params(&self) -> DppParams {
        DppParams {
            dir_first: [self.dir_first[0] as i32, self.dir_first[1] as i32],
            dir_count: self.dir_count,
            dir_step: self.config.dir_step() as f32,
            pos_step_mm: self.config.pos_step_mm as f32,
            equal_area: (self.config.grid == DirGrid::EqualArea) as u32,
            _pad: 0,
        }
    }
    fn covers_line(&self, line: &Line) -> bool {
        self.covers(&self.coords(line))
    }
    fn eps1(config: &DppConfig, line: &Line, z_range: [f64; 2]) -> f64 {
        crate::lightfield::plan::dpp::eps1_dpp(config, line, z_range)
    }

    fn finest_step_mm(config: &DppConfig) -> f64 {
        config.pos_step_mm
    }

    fn bake_line(p: &DppParams, win: u32, w: &WindowGpu, local: u32) -> (Vec3, Vec3) {
        let n_phi = p.dir_first[0] + (win % p.dir_count[0]) as i32;
        let n_w = p.dir_first[1] + (win / p.dir_count[0]) as i32;
        let d = dpp_direction(p, n_phi, n_w);
        let steps = dpp_steps(p, n_phi, n_w);
        let k = w.u0 + (local % w.nu) as i32;
        let l = w.v0 + (local / w.nu) as i32;
        (Vec3::new(k as f32 * steps.x, l as f32 * steps.y, 0.0), d)
    }

    fn render_ray(
        p: &DppParams,
        windows: &[WindowGpu],
        samples: &SampleData,
        src: Vec3,
        ray: Vec3,
    ) -> Option<f32> {
        let fd = dpp_dir_coords(p, if ray.z < 0.0 { -ray } else { ray }.normalize());
        let fd0 = fd.floor();
        let f = fd - fd0;
        if fd0.x < 0.0
            || fd0.y < 0.0
            || fd0.x + 1.0 >= p.dir_count[0] as f32
            || fd0.y + 1.0 >= p.dir_count[1] as f32
        {
            return None;
        }
        let pos = Vec2::new(src.x, src.y) + Vec2::new(ray.x, ray.y) * ((0.0 - src.z) / ray.z);
        let (j, i) = (fd0.x as u32, fd0.y as u32);
        let n_phi = p.dir_first[0] + j as i32;
        let n_w = p.dir_first[1] + i as i32;
        let row = p.dir_count[0];
        let tap = |dir: u32, steps: Vec2| {
            let uv = pos / steps;
            let uv0 = uv.floor();
            let fuv = uv - uv0;
            window_bilinear(
                windows,
                samples,
                dir,
                uv0.x as i32,
                uv0.y as i32,
                fuv.x,
                fuv.y,
            )
        };
        Some(blend4(
            tap(i * row + j, dpp_steps(p, n_phi, n_w))?,
            tap(i * row + j + 1, dpp_steps(p, n_phi + 1, n_w))?,
            tap((i + 1) * row + j, dpp_steps(p, n_phi, n_w + 1))?,
            tap((i + 1) * row + j + 1, dpp_steps(p, n_phi + 1, n_w + 1))?,
            f.x,
            f.y,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_are_unit_and_on_the_equator() {
        for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
            let c = DppConfig {
                grid,
                dir_step_deg: 1.0,
                pos_step_mm: 2.0,
            };
            assert!((c.direction(0, 0) - DVec3::Z).length() < 1e-15);
            let d = c.direction(7, -5);
            assert!((d.length() - 1.0).abs() < 1e-12);
            let line = Line {
                origin: DVec3::new(3.0, -2.0, 0.0),
                dir: -d * 5.0,
            };
            let (g, pos) = c.line_coords(&line);
            assert!(
                (g[0] - 7.0).abs() < 1e-9 && (g[1] + 5.0).abs() < 1e-9,
                "{g:?}"
            );
            assert!((pos[0] - 3.0).abs() < 1e-12 && (pos[1] + 2.0).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_configs_are_refused() {
        let sp = ProjectionSpace::REFERENCE;
        let ok = DppConfig {
            grid: DirGrid::Spherical,
            dir_step_deg: 2.0,
            pos_step_mm: 4.0,
        };
        assert!(DppLayout::new(&sp, ok).is_ok());
        for bad in [
            DppConfig {
                dir_step_deg: 0.0,
                ..ok
            },
            DppConfig {
                dir_step_deg: f64::NAN,
                ..ok
            },
            DppConfig {
                pos_step_mm: -1.0,
                ..ok
            },
            DppConfig {
                dir_step_deg: 1e-3,
                ..ok
            },
        ] {
            assert!(DppLayout::new(&sp, bad).is_err(), "{bad:?}");
        }
    }
}
