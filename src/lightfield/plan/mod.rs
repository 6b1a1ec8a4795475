//! Automatic configuration of a light field (DESIGN §5, thesis §5.2): the lattice resolutions
//! (and, for the 2PP, plane positions) whose stored rays approximate the rays a registration
//! asks for as closely as a memory budget allows. What every planner shares lives here: the
//! ray-approximation error's closed-form integral and statistics, the random valid rays, and the
//! one "finest step that fits the budget" search; `two_plane.rs` and `dpp.rs` hold each
//! parameterization's search grid.
//!
//! The measure is the ray-approximation error `eps1` (thesis eq. 5.3): the area between an ideal
//! ray `r_i` and the stored ray `r_a` nearest to it, inside the CT's z-range,
//! `eps1 = ∫_{z0}^{z1} |r_i(z) - r_a(z)| dz` (mm²; `eps1 / (z1 - z0)` is the mean lateral
//! deviation, mm). Each layout computes it ([`Layout::eps1`]) from its lattices only, not its
//! windows, so the planners build layouts only to count their samples.

pub mod dpp;
pub mod two_plane;

use glam::DMat4;
use rayon::prelude::*;

use super::layout::{hull, Layout, SpaceBounds};
use crate::error::{Error, Result};
use crate::geometry::space::{Line, ProjectionSpace, SplitMix};
use crate::volume::Volume;

pub use dpp::{eps1_dpp, format_dpp_candidates, plan_dpp, DppCandidate, DppPlanOptions};
pub use two_plane::{
    eps1_2pp, eps1_lattice, format_candidates, lattice_line, plan_2pp, Candidate2pp, PlanOptions,
};

/// Parses `512MiB`, `1GiB`, `300MB`, `1000000` into bytes.
pub fn parse_bytes(s: &str) -> Result<u64> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .parse()
        .map_err(|_| Error::param("size", format!("`{s}`: not a size (e.g. 512MiB)")))?;
    let mult = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "kib" => 1024.0,
        "mib" => 1024.0 * 1024.0,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        "kb" => 1e3,
        "mb" => 1e6,
        "gb" => 1e9,
        u => {
            return Err(Error::param(
                "size",
                format!("`{s}`: unknown unit `{u}` (B, KiB, MiB, GiB, kB, MB, GB)"),
            ))
        }
    };
    if !(v > 0.0 && v.is_finite()) {
        return Err(Error::param("size", format!("`{s}`: must be > 0")));
    }
    Ok((v * mult) as u64)
}

/// The z_b extent `[z0, z1]` (mm, beam frame) of the CT's voxel box.
pub fn ct_z_range_beam(vol: &Volume, ct_from_beam: &DMat4) -> [f64; 2] {
    let beam_from_ct = ct_from_beam.inverse();
    hull(
        vol.box_corners_mm()
            .iter()
            .map(|c| beam_from_ct.transform_point3(*c).z),
    )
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

/// eps1 over a set of rays: area (mm²) and mean deviation (mm = area / z-extent).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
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

/// The statistics of eps1 values (mm²) measured within `z_range` (any parameterization).
pub fn summarize_eps1(mut e: Vec<f64>, z_range: [f64; 2]) -> Eps1Stats {
    let n = e.len();
    if n == 0 {
        return Eps1Stats::default();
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

/// The finest step in `(0, max_step]` whose layout fits `max_samples`, with its sample count
/// (`count(step)` is `None` for a refused layout, which counts as too fine), starting the
/// search at `start`; `None` when even `max_step` does not fit. Every planner uses it.
///
/// Samples grow roughly as `step^-4`, so the search runs on `ln samples` against `ln step`:
/// power-law steps from the coarse side until a too-fine step is seen, then regula falsi
/// (Illinois) on that nearly straight line inside the bracket. Page padding makes samples a step
/// function, not a strictly monotone one; the result fits in any case.
pub fn finest_fitting_step(
    count: impl Fn(f64) -> Option<u64>,
    max_samples: u64,
    start: f64,
    max_step: f64,
    step_rel_tol: f64,
) -> Option<(f64, u64)> {
    let target = (max_samples as f64).ln();
    let g = |n: Option<u64>| match n {
        Some(n) => (n.max(1) as f64).ln() - target,
        None => f64::INFINITY,
    };
    let tol = 1.0 + step_rel_tol.max(1e-6);

    // A fitting start, coarser if needed, up to max_step.
    let mut hi = max_step.min(start);
    let mut n_hi = loop {
        match count(hi) {
            Some(n) if n <= max_samples => break n,
            _ if hi >= max_step => return None,
            _ => hi = (2.0 * hi).min(max_step),
        }
    };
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
        let n = count(h);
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
    Some((hi, n_hi))
}

/// eps1 statistics of layout `L`'s `config` over `lines` within `z_range`.
pub fn stats_of<L: Layout>(config: &L::Config, lines: &[Line], z_range: [f64; 2]) -> Eps1Stats {
    summarize_eps1(
        lines.iter().map(|l| L::eps1(config, l, z_range)).collect(),
        z_range,
    )
}

/// eps1 statistics of layout `L`'s `config` over `n_rays` random valid rays of `space`
/// (reproducible by `seed`).
pub fn eps1_stats<L: Layout>(
    config: &L::Config,
    space: &ProjectionSpace,
    z_range: [f64; 2],
    n_rays: usize,
    seed: u64,
) -> Eps1Stats {
    stats_of::<L>(config, &sample_lines(space, n_rays, seed), z_range)
}

/// One configuration a planner tried: the finest steps that fit the budget, and their eps1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate<C> {
    pub config: C,
    /// `total_samples` of its layout (page padding included).
    pub samples: u64,
    /// `samples * sample_bytes`.
    pub bytes: u64,
    pub eps1: Eps1Stats,
}

/// What a planner's search runs over, whatever the layout.
#[derive(Clone, Copy, Debug)]
pub struct Search {
    pub budget_bytes: u64,
    pub sample_bytes: u64,
    /// Random valid rays per eps1 estimate (the same for every candidate) and their seed.
    pub n_rays: usize,
    pub seed: u64,
    /// Where the step search starts, the coarsest step, the relative precision of the result.
    pub start_step: f64,
    pub max_step: f64,
    pub step_rel_tol: f64,
}

/// The search every planner runs: for each job (`config_of(job, step)` is its configuration at
/// a step), the finest step whose layout fits the budget, and its eps1 over random valid rays of
/// `space` within `z_range`. Returns every fitting candidate, best (lowest mean eps1, then
/// fewest bytes) first; when none fits, the error `none_fits(jobs tried)` says why.
pub fn search<L: Layout, J: Send + Sync>(
    space: &ProjectionSpace,
    z_range: [f64; 2],
    s: &Search,
    jobs: Vec<J>,
    config_of: impl Fn(&J, f64) -> L::Config + Sync,
    none_fits: impl FnOnce(usize) -> String,
) -> Result<Vec<Candidate<L::Config>>> {
    check_inputs(space, z_range, s.sample_bytes)?;
    if s.n_rays == 0 || jobs.is_empty() {
        return Err(Error::param(
            "plan options",
            "need rays and configurations to search",
        ));
    }
    for (name, v) in [("max_step", s.max_step), ("start_step", s.start_step)] {
        Error::positive(name, v, "")?;
    }
    let max_samples = s.budget_bytes / s.sample_bytes;
    let bounds = SpaceBounds::of(space)?;
    let lines = sample_lines(space, s.n_rays, s.seed);
    let n_jobs = jobs.len();
    let mut out: Vec<Candidate<L::Config>> = jobs
        .par_iter()
        .filter_map(|job| {
            let (step, samples) = finest_fitting_step(
                |h| L::count_samples(&bounds, &config_of(job, h)).ok(),
                max_samples,
                s.start_step,
                s.max_step,
                s.step_rel_tol,
            )?;
            let config = config_of(job, step);
            Some(Candidate {
                config,
                samples,
                bytes: samples * s.sample_bytes,
                eps1: stats_of::<L>(&config, &lines, z_range),
            })
        })
        .collect();
    if out.is_empty() {
        return Err(Error::param(
            "budget_bytes",
            format!(
                "{} bytes ({:.1} MiB at {} B/sample) {}: raise the budget or shrink the \
                 projection space",
                s.budget_bytes,
                s.budget_bytes as f64 / MIB,
                s.sample_bytes,
                none_fits(n_jobs)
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

/// The lines every candidate table ends with: the eps1 sampling noise, and how many rows were
/// left out.
pub fn table_footer<C>(candidates: &[Candidate<C>], max_rows: usize) -> String {
    let mut s = String::new();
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

/// Refuses a ratio grid with a ratio that is not finite and > 0.
pub fn check_ratios(name: &'static str, ratios: &[f64]) -> Result<()> {
    match ratios.iter().find(|r| !(r.is_finite() && **r > 0.0)) {
        Some(r) => Err(Error::param(name, format!("{r}: must be > 0"))),
        None => Ok(()),
    }
}

/// Checks a planner's common inputs.
pub fn check_inputs(space: &ProjectionSpace, z_range: [f64; 2], sample_bytes: u64) -> Result<()> {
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
    Ok(())
}

pub(crate) const MIB: f64 = 1024.0 * 1024.0;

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
