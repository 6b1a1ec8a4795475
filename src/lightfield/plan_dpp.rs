//! Automatic DPP configuration (thesis §5.3.4, left open there): how finely to sample
//! directions against positions so that the stored rays approximate the rays a registration
//! asks for as closely as a memory budget allows.
//!
//! The measure is the 2PP's ray-approximation error (`plan.rs`, thesis eq. 5.3): the area
//! between an ideal ray `r_i` and the stored ray `r_a` nearest to it, inside the CT's z-range,
//! `eps1 = ∫_{z0}^{z1} |r_i(z) - r_a(z)| dz`, `r(z)` a ray's (x, y) at height z. For the DPP,
//! `r_a` has the lattice direction nearest to `r_i`'s (rounded φ and w indices) and passes
//! through the lattice point of that direction's grid on P nearest to `r_i`'s crossing with P.
//! Both rays are straight, so the deviation is linear in z: `(p_i - q_a) + z (m_i - m_a)`, `p`
//! the crossings with P (z = 0) and `m = d.xy / d.z` the slopes, and the integral is closed form
//! ([`integrate_norm_linear`]). Like the 2PP's, it depends on the lattices only, not on the
//! windows. Directional errors grow with |z| (a lever arm through the CT), positional ones do
//! not: the optimum ratio depends on the CT's extent along the beam.
//!
//! Ratios are `pos_step_mm / dir_step_deg` (mm per degree) throughout.

use rayon::prelude::*;

use super::layout_2pp::SpaceBounds;
use super::layout_dpp::{DirGrid, DppConfig, DppLayout, PLANE_Z_MM};
use super::plan::{integrate_norm_linear, sample_lines, summarize_eps1, Eps1Stats};
use super::space::{Line, ProjectionSpace};
use crate::error::{Error, Result};

/// eps1 (mm²) of `line` against the lattices of `config`: the stored ray of the nearest
/// lattice direction through the nearest point of that direction's grid. Windows are ignored.
pub fn eps1_dpp(config: &DppConfig, line: &Line, z_range: [f64; 2]) -> f64 {
    let (g, p) = config.line_coords(line);
    let (n_phi, n_w) = (g[0].round() as i64, g[1].round() as i64);
    let d_i = if line.dir.z < 0.0 {
        -line.dir
    } else {
        line.dir
    };
    let d_a = config.direction(n_phi, n_w);
    let [us, vs] = config.steps(n_phi, n_w);
    let q = [(p[0] / us).round() * us, (p[1] / vs).round() * vs];
    integrate_norm_linear(
        [p[0] - q[0], p[1] - q[1]],
        [d_i.x / d_i.z - d_a.x / d_a.z, d_i.y / d_i.z - d_a.y / d_a.z],
        z_range[0] - PLANE_Z_MM,
        z_range[1] - PLANE_Z_MM,
    )
    .abs()
}

/// eps1 statistics of `config` over `n_rays` random valid rays of `space` (reproducible by
/// `seed`).
pub fn eps1_stats_dpp(
    config: &DppConfig,
    space: &ProjectionSpace,
    z_range: [f64; 2],
    n_rays: usize,
    seed: u64,
) -> Eps1Stats {
    stats_of(config, &sample_lines(space, n_rays, seed), z_range)
}

fn stats_of(config: &DppConfig, lines: &[Line], z_range: [f64; 2]) -> Eps1Stats {
    summarize_eps1(
        lines.iter().map(|l| eps1_dpp(config, l, z_range)).collect(),
        z_range,
    )
}

/// One configuration the planner tried: the finest steps of one ratio that fit the budget.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DppCandidate {
    pub config: DppConfig,
    /// `total_samples` of its layout (page padding included).
    pub samples: u64,
    /// `samples * sample_bytes`.
    pub bytes: u64,
    pub eps1: Eps1Stats,
}

impl DppCandidate {
    /// `pos_step_mm / dir_step_deg`, mm per degree.
    pub fn ratio(&self) -> f64 {
        self.config.pos_step_mm / self.config.dir_step_deg
    }
}

/// What the DPP planner searches.
#[derive(Clone, Debug, PartialEq)]
pub struct DppPlanOptions {
    /// Random valid rays per eps1 estimate, the same rays for every candidate.
    pub n_rays: usize,
    pub seed: u64,
    /// `pos_step_mm / dir_step_deg` ratios tried, mm per degree.
    pub ratios_mm_per_deg: Vec<f64>,
    /// Relative precision of the finest fitting directional step.
    pub step_rel_tol: f64,
    /// Coarsest directional step tried, degrees: a ratio that does not fit at it is skipped.
    pub max_dir_step_deg: f64,
}

impl Default for DppPlanOptions {
    fn default() -> Self {
        DppPlanOptions {
            n_rays: 20_000,
            seed: 0x5eed_2000,
            // Factors of sqrt(2) from 0.25 to 8 mm/deg.
            ratios_mm_per_deg: (0..11).map(|i| 0.25 * 2f64.powf(i as f64 * 0.5)).collect(),
            step_rel_tol: 2e-3,
            max_dir_step_deg: 8.0,
        }
    }
}

/// The finest directional step (positional step = `ratio` times it) whose layout fits
/// `max_samples`, with its sample count; `None` when even `max_dir_step` does not fit.
/// Samples fall steeply (~ step^-4) and nearly monotonically with the step: bracket by
/// doubling or halving, then bisect on the logarithm. A refused layout (too many directions,
/// a window over a page) counts as too fine.
fn finest_fitting_step(
    bounds: &SpaceBounds,
    grid: DirGrid,
    ratio: f64,
    max_samples: u64,
    opts: &DppPlanOptions,
) -> Option<(DppConfig, u64)> {
    let config = |step: f64| DppConfig {
        grid,
        dir_step_deg: step,
        pos_step_mm: ratio * step,
    };
    let fits = |step: f64| {
        DppLayout::count_samples(bounds, &config(step))
            .ok()
            .filter(|n| *n <= max_samples)
    };
    let mut hi = opts.max_dir_step_deg.min(1.0);
    let mut n_hi = loop {
        match fits(hi) {
            Some(n) => break n,
            None if hi >= opts.max_dir_step_deg => return None,
            None => hi = (2.0 * hi).min(opts.max_dir_step_deg),
        }
    };
    let mut lo = hi;
    loop {
        lo *= 0.5;
        if lo < 1e-3 {
            return Some((config(hi), n_hi));
        }
        match fits(lo) {
            Some(n) => (hi, n_hi) = (lo, n),
            None => break,
        }
    }
    let tol = 1.0 + opts.step_rel_tol.max(1e-6);
    while hi / lo > tol {
        let mid = (lo * hi).sqrt();
        match fits(mid) {
            Some(n) => (hi, n_hi) = (mid, n),
            None => lo = mid,
        }
    }
    Some((config(hi), n_hi))
}

/// Searches directional against positional resolution for a DPP of `grid` for `space` and a CT
/// spanning `z_range` (beam frame, mm): for each ratio, the finest steps whose samples
/// (`total_samples * sample_bytes`) fit `budget_bytes`, and their eps1 over `opts.n_rays`
/// random valid rays. Returns every fitting candidate, best (lowest mean eps1) first.
pub fn plan_dpp(
    space: &ProjectionSpace,
    grid: DirGrid,
    z_range: [f64; 2],
    budget_bytes: u64,
    sample_bytes: u64,
    opts: &DppPlanOptions,
) -> Result<Vec<DppCandidate>> {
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
    if opts.n_rays == 0 || opts.ratios_mm_per_deg.is_empty() {
        return Err(Error::param(
            "plan options",
            "need rays and ratios to search",
        ));
    }
    if let Some(r) = opts
        .ratios_mm_per_deg
        .iter()
        .find(|r| !(r.is_finite() && **r > 0.0))
    {
        return Err(Error::param(
            "ratios_mm_per_deg",
            format!("{r}: must be > 0"),
        ));
    }
    if !(opts.max_dir_step_deg.is_finite() && opts.max_dir_step_deg > 0.0) {
        return Err(Error::param(
            "max_dir_step_deg",
            format!("{}: must be > 0", opts.max_dir_step_deg),
        ));
    }
    let max_samples = budget_bytes / sample_bytes;
    let bounds = SpaceBounds::of(space)?;
    let lines = sample_lines(space, opts.n_rays, opts.seed);
    let mut out: Vec<DppCandidate> = opts
        .ratios_mm_per_deg
        .par_iter()
        .filter_map(|&ratio| {
            let (config, samples) = finest_fitting_step(&bounds, grid, ratio, max_samples, opts)?;
            Some(DppCandidate {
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
                "{budget_bytes} bytes ({:.1} MiB at {sample_bytes} B/sample) fits no {} DPP of the \
                 {} ratios tried, even at a {} deg directional step: raise the budget or shrink \
                 the projection space",
                budget_bytes as f64 / MIB,
                grid.parameterization(),
                opts.ratios_mm_per_deg.len(),
                opts.max_dir_step_deg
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

/// A readable table of (at most `max_rows` of) `candidates`.
pub fn format_dpp_candidates(candidates: &[DppCandidate], max_rows: usize) -> String {
    let mut s = String::from(
        "DPP candidates; ratio = positional step / directional step (mm per degree)\n",
    );
    s.push_str(&format!(
        "{:>4} {:>15} {:>9} {:>9} {:>6} {:>12} {:>8} {:>10} {:>10} {:>9} {:>9}\n",
        "rank",
        "grid",
        "dir step",
        "pos step",
        "ratio",
        "samples",
        "MiB",
        "eps1 mean",
        "eps1 p99",
        "dev mean",
        "dev p99"
    ));
    s.push_str(&format!(
        "{:>4} {:>15} {:>9} {:>9} {:>6} {:>12} {:>8} {:>10} {:>10} {:>9} {:>9}\n",
        "", "", "deg", "mm", "", "", "", "mm²", "mm²", "mm", "mm"
    ));
    for (i, c) in candidates.iter().take(max_rows).enumerate() {
        s.push_str(&format!(
            "{:>4} {:>15} {:>9.4} {:>9.4} {:>6.2} {:>12} {:>8.1} {:>10.2} {:>10.2} {:>9.4} {:>9.4}\n",
            i + 1,
            c.config.grid.parameterization(),
            c.config.dir_step_deg,
            c.config.pos_step_mm,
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
