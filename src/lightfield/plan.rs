//! Automatic 2PP configuration (DESIGN §5, thesis §5.2): where to put the st- and uv-planes and
//! how finely to sample them so that the stored rays approximate the rays a registration asks for
//! as closely as a memory budget allows.
//!
//! The measure is the ray-approximation error `eps1` (thesis eq. 5.3): the area between an ideal
//! ray `r_i` and the stored ray `r_a` nearest to it, inside the CT's z-range,
//! `eps1 = ∫_{z0}^{z1} |r_i(z) - r_a(z)| dz` (mm²; `eps1 / (z1 - z0)` is the mean lateral
//! deviation, mm). `r_a` joins the st and uv lattice points nearest to the crossings of `r_i`.
//! It depends on the lattices only (plane positions and steps), not on the windows, so the planner
//! builds layouts only to count their samples.
//!
//! Ratios are `uv_step / st_step` throughout.

use glam::{DMat4, DVec3};
use rayon::prelude::*;

use super::layout_2pp::{Slab2ppConfig, Slab2ppLayout, SpaceBounds};
use super::space::{Line, ProjectionSpace, SplitMix};
use crate::error::{Error, Result};
use crate::volume::Volume;

/// The z_b extent `[z0, z1]` (mm, beam frame) of the CT's voxel box.
pub fn ct_z_range_beam(vol: &Volume, ct_from_beam: &DMat4) -> [f64; 2] {
    let beam_from_ct = ct_from_beam.inverse();
    vol.box_corners_mm()
        .iter()
        .map(|c| beam_from_ct.transform_point3(*c).z)
        .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], z| {
            [lo.min(z), hi.max(z)]
        })
}

/// `∫_{t0}^{t1} |a + b t| dt` for 2-D `a`, `b`, in closed form.
///
/// With `t_c` the parameter of the point nearest the origin and `k` its distance in units of `t`,
/// `|a + b t| = |b| sqrt((t - t_c)^2 + k^2)`, whose antiderivative is
/// `(τ sqrt(τ² + k²) + k² asinh(τ / k)) / 2`. When `b` is tiny against `a` the integrand is
/// nearly constant and the closed form would cancel catastrophically; a 5-point Gauss-Legendre
/// rule is then exact to rounding (the integrand's nearest singularity is > 1000 lengths away).
pub fn integrate_norm_linear(a: [f64; 2], b: [f64; 2], t0: f64, t1: f64) -> f64 {
    let b2 = b[0] * b[0] + b[1] * b[1];
    let a_len = a[0].hypot(a[1]);
    let len = (t1 - t0).abs();
    let b_len = b2.sqrt();
    if b_len * len <= 1e-3 * a_len || b2 == 0.0 {
        const X: [f64; 5] = [
            0.0,
            0.538_469_310_105_683,
            -0.538_469_310_105_683,
            0.906_179_845_938_664,
            -0.906_179_845_938_664,
        ];
        const W: [f64; 5] = [
            0.568_888_888_888_889,
            0.478_628_670_499_366,
            0.478_628_670_499_366,
            0.236_926_885_056_189,
            0.236_926_885_056_189,
        ];
        let (m, h) = (0.5 * (t0 + t1), 0.5 * (t1 - t0));
        return h * X
            .iter()
            .zip(W)
            .map(|(x, w)| {
                let t = m + h * x;
                w * (a[0] + b[0] * t).hypot(a[1] + b[1] * t)
            })
            .sum::<f64>();
    }
    let t_c = -(a[0] * b[0] + a[1] * b[1]) / b2;
    let k = (a[0] * b[1] - a[1] * b[0]).abs() / b2;
    let f = |tau: f64| {
        let r = tau.hypot(k);
        if k > 0.0 {
            0.5 * (tau * r + k * k * (tau / k).asinh())
        } else {
            0.5 * tau * r
        }
    };
    b_len * (f(t1 - t_c) - f(t0 - t_c))
}

/// eps1 of a line whose residuals (ideal minus stored crossing, mm) are `d_st` at `z_st` and
/// `d_uv` at `z_uv`: the deviation is linear in z between (and beyond) the planes.
fn eps1_from_residuals(
    d_st: [f64; 2],
    d_uv: [f64; 2],
    z_st: f64,
    z_uv: f64,
    z_range: [f64; 2],
) -> f64 {
    let dz = z_uv - z_st;
    let g = [(d_uv[0] - d_st[0]) / dz, (d_uv[1] - d_st[1]) / dz];
    integrate_norm_linear(d_st, g, z_range[0] - z_st, z_range[1] - z_st).abs()
}

/// eps1 (mm²) of `line` in `layout`: the stored ray through the st and uv lattice points nearest
/// to the line's crossings, read through the layout's own coordinates. Windows are ignored: the
/// nearest lattice ray is measured whether or not the layout stores it.
pub fn eps1_2pp(layout: &Slab2ppLayout, line: &Line, z_range: [f64; 2]) -> f64 {
    let sc = layout.coords(line);
    let c = &layout.config;
    let res = |x: f64, step: f64| (x - x.round()) * step;
    eps1_from_residuals(
        [res(sc.st[0], c.st_step_mm), res(sc.st[1], c.st_step_mm)],
        [res(sc.uv[0], c.uv_step_mm), res(sc.uv[1], c.uv_step_mm)],
        c.z_st_mm,
        c.z_uv_mm,
        z_range,
    )
}

/// eps1 (mm²) of `line` against the lattices of `config` alone (st lattice at multiples of
/// `st_step`, as every layout aligns it; uv lattice at multiples of `uv_step`).
pub fn eps1_lattice(config: &Slab2ppConfig, line: &Line, z_range: [f64; 2]) -> f64 {
    let res = |x: f64, step: f64| x - (x / step).round() * step;
    let st = line.at_z(config.z_st_mm);
    let uv = line.at_z(config.z_uv_mm);
    eps1_from_residuals(
        [res(st[0], config.st_step_mm), res(st[1], config.st_step_mm)],
        [res(uv[0], config.uv_step_mm), res(uv[1], config.uv_step_mm)],
        config.z_st_mm,
        config.z_uv_mm,
        z_range,
    )
}

/// eps1 over a set of rays: area (mm²) and mean deviation (mm = area / z-extent).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Eps1Stats {
    pub mean_mm2: f64,
    pub p99_mm2: f64,
    pub mean_dev_mm: f64,
    pub p99_dev_mm: f64,
    /// Standard error of `mean_mm2` (the sampling noise of the estimate; differences between
    /// candidates smaller than a few of these are not significant).
    pub sem_mm2: f64,
    /// Rays measured.
    pub n: usize,
}

fn stats_of(config: &Slab2ppConfig, lines: &[Line], z_range: [f64; 2]) -> Eps1Stats {
    summarize_eps1(
        lines
            .iter()
            .map(|l| eps1_lattice(config, l, z_range))
            .collect(),
        z_range,
    )
}

/// The statistics of eps1 values (mm²) measured within `z_range` (any parameterization).
pub fn summarize_eps1(mut e: Vec<f64>, z_range: [f64; 2]) -> Eps1Stats {
    let n = e.len();
    if n == 0 {
        return Eps1Stats {
            mean_mm2: 0.0,
            p99_mm2: 0.0,
            mean_dev_mm: 0.0,
            p99_dev_mm: 0.0,
            sem_mm2: 0.0,
            n,
        };
    }
    let mean = e.iter().sum::<f64>() / n as f64;
    let var = e.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n.max(2) - 1) as f64;
    let idx = ((0.99 * n as f64).ceil() as usize).clamp(1, n) - 1;
    let (_, p99, _) = e.select_nth_unstable_by(idx, f64::total_cmp);
    let p99 = *p99;
    let extent = (z_range[1] - z_range[0]).abs();
    Eps1Stats {
        mean_mm2: mean,
        p99_mm2: p99,
        mean_dev_mm: mean / extent,
        p99_dev_mm: p99 / extent,
        sem_mm2: (var / n as f64).sqrt(),
        n,
    }
}

/// `n_rays` random valid rays of `space`, reproducible by `seed`.
pub fn sample_lines(space: &ProjectionSpace, n_rays: usize, seed: u64) -> Vec<Line> {
    let mut rng = SplitMix(seed);
    (0..n_rays).map(|_| space.sample_ray(&mut rng).2).collect()
}

/// eps1 statistics of `config` over `n_rays` random valid rays of `space` (reproducible by `seed`).
pub fn eps1_stats(
    config: &Slab2ppConfig,
    space: &ProjectionSpace,
    z_range: [f64; 2],
    n_rays: usize,
    seed: u64,
) -> Eps1Stats {
    stats_of(config, &sample_lines(space, n_rays, seed), z_range)
}

/// One configuration the planner tried: the finest steps that fit the budget, and their eps1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    pub config: Slab2ppConfig,
    /// `total_samples` of its layout (page padding included).
    pub samples: u64,
    /// `samples * sample_bytes`.
    pub bytes: u64,
    pub eps1: Eps1Stats,
}

impl Candidate {
    /// `uv_step / st_step`.
    pub fn ratio(&self) -> f64 {
        self.config.uv_step_mm / self.config.st_step_mm
    }
}

/// What the planner searches.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanOptions {
    /// Random valid rays per eps1 estimate, the same rays for every candidate. The estimate's
    /// noise is [`Eps1Stats::sem_mm2`], ~0.3% of the mean at 20000 rays: the best candidates of
    /// the reference space lie closer together than that, so their order among themselves is
    /// noise (the landscape is flat near the optimum).
    pub n_rays: usize,
    pub seed: u64,
    /// `uv_step / st_step` ratios tried.
    pub ratios: Vec<f64>,
    /// Plane separations tried, mm.
    pub separations_mm: Vec<f64>,
    /// Positions of the anchored plane, as fractions of the CT's half-extent from its centre
    /// (-1 the back face, 0 the centre, +1 the front face, toward the source). Either plane is
    /// anchored in turn and the other sits `separation` in front of or behind it.
    pub anchors: Vec<f64>,
    /// Relative precision of the finest fitting st step.
    pub step_rel_tol: f64,
    /// Coarsest st step tried, mm: a configuration that does not fit at this step is skipped.
    pub max_step_mm: f64,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            n_rays: 20_000,
            seed: 0x5eed_2000,
            ratios: vec![0.5, 0.75, 1.0, 1.5, 2.0],
            separations_mm: (1..=10).map(|i| 50.0 * i as f64).collect(),
            anchors: vec![-1.0, -0.5, 0.0, 0.5, 1.0],
            step_rel_tol: 2e-3,
            max_step_mm: 32.0,
        }
    }
}

/// Plane pairs `(z_st, z_uv)` of the search grid, deduplicated, in a fixed order.
fn plane_pairs(z_range: [f64; 2], opts: &PlanOptions) -> Vec<(f64, f64)> {
    let centre = 0.5 * (z_range[0] + z_range[1]);
    let half = 0.5 * (z_range[1] - z_range[0]).abs();
    let mut out: Vec<(f64, f64)> = Vec::new();
    for &f in &opts.anchors {
        let anchor = centre + f * half;
        for &sep in &opts.separations_mm {
            for other in [anchor + sep, anchor - sep] {
                for pair in [(anchor, other), (other, anchor)] {
                    let dup = out
                        .iter()
                        .any(|p| (p.0 - pair.0).abs() < 1e-6 && (p.1 - pair.1).abs() < 1e-6);
                    if !dup {
                        out.push(pair);
                    }
                }
            }
        }
    }
    out
}

/// The finest st step (uv step = `ratio` times it) whose layout fits `max_samples`, with its
/// sample count; `None` when even `max_step` does not fit or the planes are refused.
///
/// Samples grow roughly as `step^-4`, so the search runs on `ln samples` against `ln step`:
/// power-law steps from the coarse side until a too-fine step is seen, then regula falsi
/// (Illinois) on that nearly straight line inside the bracket. A refused layout (too many st
/// samples, a window over a page) counts as too fine. Page padding makes samples a step
/// function, not a strictly monotone one; the result fits in any case.
fn finest_fitting_step(
    bounds: &SpaceBounds,
    z_st: f64,
    z_uv: f64,
    ratio: f64,
    max_samples: u64,
    opts: &PlanOptions,
) -> Option<(Slab2ppConfig, u64)> {
    let config = |h: f64| Slab2ppConfig {
        z_st_mm: z_st,
        z_uv_mm: z_uv,
        st_step_mm: h,
        uv_step_mm: ratio * h,
    };
    let samples = |h: f64| Slab2ppLayout::count_samples(bounds, &config(h)).ok();
    let target = (max_samples as f64).ln();
    let g = |n: Option<u64>| match n {
        Some(n) => (n.max(1) as f64).ln() - target,
        None => f64::INFINITY,
    };
    let tol = 1.0 + opts.step_rel_tol.max(1e-6);

    // A fitting start: 8 mm (cheap to count), coarser if needed, up to max_step.
    let mut hi = opts.max_step_mm.min(8.0);
    let mut n_hi = samples(hi)?;
    while n_hi > max_samples {
        if hi >= opts.max_step_mm {
            return None;
        }
        hi = (2.0 * hi).min(opts.max_step_mm);
        n_hi = samples(hi)?;
    }
    let mut g_hi = g(Some(n_hi));
    // The too-fine end, once one is seen (its g is infinite when the layout was refused).
    let mut lo: Option<(f64, f64)> = None;
    let mut side = 0i32;
    for _ in 0..60 {
        // Within a fraction of the budget: the step is as fine as it usefully gets.
        if n_hi as f64 >= 0.999 * max_samples as f64 {
            break;
        }
        let h = match lo {
            Some((l, _)) if hi / l <= tol => break,
            // From the coarse side, the step^-4 law: samples grow more slowly than that at
            // coarse steps (the window margins), so the guess lands on the fitting side, where
            // counting is cheaper; it always moves by at least the tolerance.
            None => {
                hi * (n_hi.max(1) as f64 / max_samples as f64)
                    .powf(0.25)
                    .min(1.0 / tol)
            }
            Some((l, g_lo)) => {
                let (x_lo, x_hi) = (l.ln(), hi.ln());
                let x = if g_lo.is_finite() {
                    x_hi - g_hi * (x_hi - x_lo) / (g_hi - g_lo)
                } else {
                    0.5 * (x_lo + x_hi)
                };
                // Strictly inside, away from the ends, so the bracket always shrinks.
                let margin = 0.02 * (x_hi - x_lo);
                x.clamp(x_lo + margin, x_hi - margin).exp()
            }
        };
        let n = samples(h);
        let gx = g(n);
        match n {
            Some(n) if n <= max_samples => {
                (hi, n_hi, g_hi) = (h, n, gx);
                // Illinois: the same end moved twice, so halve the other end's g.
                if let (1, Some((_, g_lo))) = (side, lo.as_mut()) {
                    *g_lo *= 0.5;
                }
                side = 1;
            }
            _ => {
                if side == -1 {
                    g_hi *= 0.5;
                }
                lo = Some((h, gx));
                side = -1;
            }
        }
    }
    Some((config(hi), n_hi))
}

/// Searches plane positions and step ratios for `space` and a CT spanning `z_range` (beam frame,
/// mm): for each pair of planes and each ratio, the finest steps whose samples
/// (`total_samples * sample_bytes`) fit `budget_bytes`, and their eps1 over `opts.n_rays` random
/// valid rays. Returns every fitting candidate, best (lowest mean eps1) first.
pub fn plan_2pp(
    space: &ProjectionSpace,
    z_range: [f64; 2],
    budget_bytes: u64,
    sample_bytes: u64,
    opts: &PlanOptions,
) -> Result<Vec<Candidate>> {
    space.validate()?;
    if !(z_range[0].is_finite() && z_range[1].is_finite() && z_range[1] > z_range[0]) {
        return Err(Error::param(
            "z_range",
            format!("{z_range:?} mm: must be finite with z0 < z1"),
        ));
    }
    if sample_bytes == 0 {
        return Err(Error::param("sample_bytes", "must be > 0"));
    }
    if opts.n_rays == 0
        || opts.ratios.is_empty()
        || opts.separations_mm.is_empty()
        || opts.anchors.is_empty()
    {
        return Err(Error::param(
            "plan options",
            "need rays, ratios, separations and anchors to search",
        ));
    }
    if let Some(r) = opts.ratios.iter().find(|r| !(r.is_finite() && **r > 0.0)) {
        return Err(Error::param("ratios", format!("{r}: must be > 0")));
    }
    if !(opts.max_step_mm.is_finite() && opts.max_step_mm > 0.0) {
        return Err(Error::param(
            "max_step_mm",
            format!("{}: must be > 0", opts.max_step_mm),
        ));
    }
    let max_samples = budget_bytes / sample_bytes;
    let bounds = SpaceBounds::of(space)?;
    let lines = sample_lines(space, opts.n_rays, opts.seed);
    // Planes must stay below the source box, and >= 1 mm apart (Slab2ppLayout refuses otherwise).
    let z_top = bounds.source_box.lo[2];
    let jobs: Vec<(f64, f64, f64)> = plane_pairs(z_range, opts)
        .into_iter()
        .filter(|(a, b)| *a < z_top && *b < z_top && (a - b).abs() >= 1.0)
        .flat_map(|(a, b)| opts.ratios.iter().map(move |&r| (a, b, r)))
        .collect();
    let n_jobs = jobs.len();
    let mut out: Vec<Candidate> = jobs
        .into_par_iter()
        .filter_map(|(z_st, z_uv, ratio)| {
            let (config, samples) =
                finest_fitting_step(&bounds, z_st, z_uv, ratio, max_samples, opts)?;
            Some(Candidate {
                config,
                samples,
                bytes: samples * sample_bytes,
                eps1: stats_of(&config, &lines, z_range),
            })
        })
        .collect();
    if out.is_empty() {
        return Err(Error::param(
            "budget_bytes",
            format!(
                "{budget_bytes} bytes ({:.1} MiB at {sample_bytes} B/sample) fits none of the {n_jobs} \
                 configurations tried, even at a {} mm st step: raise the budget or shrink the \
                 projection space",
                budget_bytes as f64 / MIB,
                opts.max_step_mm
            ),
        ));
    }
    out.sort_by(|a, b| {
        a.eps1
            .mean_mm2
            .total_cmp(&b.eps1.mean_mm2)
            .then(a.bytes.cmp(&b.bytes))
    });
    Ok(out)
}

const MIB: f64 = 1024.0 * 1024.0;

/// A readable table of (at most `max_rows` of) `candidates`, plane positions relative to the CT
/// centre (+ toward the source).
pub fn format_candidates(candidates: &[Candidate], z_range: [f64; 2], max_rows: usize) -> String {
    let centre = 0.5 * (z_range[0] + z_range[1]);
    let mut s = format!(
        "CT z-range [{:.1}, {:.1}] mm (beam frame), centre {:.1} mm; planes relative to the \
         centre, + toward the source; ratio = uv step / st step\n",
        z_range[0], z_range[1], centre
    );
    s.push_str(&format!(
        "{:>4} {:>8} {:>8} {:>7} {:>8} {:>8} {:>5} {:>12} {:>8} {:>10} {:>10} {:>9} {:>9}\n",
        "rank",
        "st mm",
        "uv mm",
        "sep mm",
        "st step",
        "uv step",
        "ratio",
        "samples",
        "MiB",
        "eps1 mean",
        "eps1 p99",
        "dev mean",
        "dev p99"
    ));
    s.push_str(&format!(
        "{:>4} {:>8} {:>8} {:>7} {:>8} {:>8} {:>5} {:>12} {:>8} {:>10} {:>10} {:>9} {:>9}\n",
        "", "", "", "", "mm", "mm", "", "", "", "mm²", "mm²", "mm", "mm"
    ));
    for (i, c) in candidates.iter().take(max_rows).enumerate() {
        let cf = &c.config;
        s.push_str(&format!(
            "{:>4} {:>+8.1} {:>+8.1} {:>7.1} {:>8.3} {:>8.3} {:>5.2} {:>12} {:>8.1} {:>10.2} {:>10.2} {:>9.4} {:>9.4}\n",
            i + 1,
            cf.z_st_mm - centre,
            cf.z_uv_mm - centre,
            (cf.z_uv_mm - cf.z_st_mm).abs(),
            cf.st_step_mm,
            cf.uv_step_mm,
            c.ratio(),
            c.samples,
            c.bytes as f64 / MIB,
            c.eps1.mean_mm2,
            c.eps1.p99_mm2,
            c.eps1.mean_dev_mm,
            c.eps1.p99_dev_mm
        ));
    }
    if let Some(c) = candidates.first() {
        s.push_str(&format!(
            "eps1 sampling noise (standard error of the mean): ±{:.2} mm² over {} rays\n",
            c.eps1.sem_mm2, c.eps1.n
        ));
    }
    if candidates.len() > max_rows {
        s.push_str(&format!(
            "({} more candidates not shown)\n",
            candidates.len() - max_rows
        ));
    }
    s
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_form_matches_quadrature_in_every_regime() {
        let cases = [
            ([1.0, -0.5], [0.01, 0.02], -100.0, 300.0),
            ([0.3, 0.1], [-0.003, -0.001], -100.0, 300.0), // passes through zero
            ([1.0, 0.0], [1e-9, 0.0], 0.0, 360.0),         // nearly constant
            ([0.0, 0.0], [0.002, -0.001], -50.0, 50.0),    // a V through the origin
        ];
        for (a, b, t0, t1) in cases {
            let n = 200_000;
            let h = (t1 - t0) / n as f64;
            let brute: f64 = (0..n)
                .map(|i| {
                    let t = t0 + (i as f64 + 0.5) * h;
                    (a[0] + b[0] * t).hypot(a[1] + b[1] * t) * h
                })
                .sum();
            let cf = integrate_norm_linear(a, b, t0, t1);
            assert!(
                (cf - brute).abs() <= 1e-6 * brute.max(1e-9),
                "{a:?} {b:?}: {cf} vs {brute}"
            );
        }
    }
}
