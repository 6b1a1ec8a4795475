//! Automatic DPP configuration (thesis §5.3.4, left open there): how finely to sample
//! directions against positions so that the stored rays approximate the rays a registration
//! asks for as closely as a memory budget allows.
//!
//! The measure is the 2PP's ray-approximation error (`plan/mod.rs`, thesis eq. 5.3): the area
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

use super::{check_ratios, integrate_norm_linear, search, table_footer, Candidate, Search, MIB};
use crate::error::Result;
use crate::geometry::space::{Line, ProjectionSpace};
use crate::lightfield::layout::dpp::{toward_source, DirGrid, DppConfig, DppLayout, PLANE_Z_MM};

/// eps1 (mm²) of `line` against the lattices of `config`: the stored ray of the nearest
/// lattice direction through the nearest point of that direction's grid. Windows are ignored.
pub fn eps1_dpp(config: &DppConfig, line: &Line, z_range: [f64; 2]) -> f64 {
    let (g, p) = config.line_coords(line);
    let (n_phi, n_w) = (g[0].round() as i64, g[1].round() as i64);
    let d_i = toward_source(line);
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

/// A DPP configuration the planner tried.
pub type DppCandidate = Candidate<DppConfig>;

impl Candidate<DppConfig> {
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
    check_ratios("ratios_mm_per_deg", &opts.ratios_mm_per_deg)?;
    let s = Search {
        budget_bytes,
        sample_bytes,
        n_rays: opts.n_rays,
        seed: opts.seed,
        start_step: 1.0,
        max_step: opts.max_dir_step_deg,
        step_rel_tol: opts.step_rel_tol,
    };
    search::<DppLayout, _>(
        space,
        z_range,
        &s,
        opts.ratios_mm_per_deg.clone(),
        |&ratio, step| DppConfig {
            grid,
            dir_step_deg: step,
            pos_step_mm: ratio * step,
        },
        |n| {
            format!(
                "fits no {} DPP of the {n} ratios tried, even at a {} deg directional step",
                grid.parameterization(),
                opts.max_dir_step_deg
            )
        },
    )
}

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
    s.push_str(&table_footer(candidates, max_rows));
    s
}
