//! Automatic 2PP configuration (DESIGN §5, thesis §5.2): where to put the st- and uv-planes and
//! how finely to sample them so that the stored rays approximate the rays a registration asks for
//! as closely as a memory budget allows (the search shared with the DPP is in `plan/mod.rs`).
//!
//! The measure is the ray-approximation error `eps1` (thesis eq. 5.3): the area between an ideal
//! ray `r_i` and the stored ray `r_a` nearest to it, inside the CT's z-range,
//! `eps1 = ∫_{z0}^{z1} |r_i(z) - r_a(z)| dz` (mm²; `eps1 / (z1 - z0)` is the mean lateral
//! deviation, mm). `r_a` joins the st and uv lattice points nearest to the crossings of `r_i`.
//! It depends on the lattices only (plane positions and steps), not on the windows, so the planner
//! builds layouts only to count their samples.
//!
//! Ratios are `uv_step / st_step` throughout.

use super::{
    check_inputs, check_ratios, integrate_norm_linear, search, table_footer, Candidate, Search, MIB,
};
use crate::error::{Error, Result};
use crate::geometry::space::{Line, ProjectionSpace};
/// The layout's line through two lattice points, which the planner measures against.
pub use crate::lightfield::layout::two_plane::lattice_line;
use crate::lightfield::layout::{Slab2ppConfig, Slab2ppLayout, SpaceBounds};

/// eps1 of a line whose residuals (ideal minus stored crossing, mm) are `d_st` at the st-plane
/// of `c` and `d_uv` at its uv-plane: the deviation is linear in z between (and beyond) the planes.
fn eps1_from_residuals(
    d_st: [f64; 2],
    d_uv: [f64; 2],
    c: &Slab2ppConfig,
    z_range: [f64; 2],
) -> f64 {
    let (z_st, z_uv) = (c.z_st_mm, c.z_uv_mm);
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
        c,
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
        config,
        z_range,
    )
}

/// A 2PP configuration the planner tried.
pub type Candidate2pp = Candidate<Slab2ppConfig>;

impl Candidate<Slab2ppConfig> {
    /// `uv_step / st_step`.
    pub fn ratio(&self) -> f64 {
        self.config.uv_step_mm / self.config.st_step_mm
    }
}

/// What the planner searches.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanOptions {
    /// Random valid rays per eps1 estimate, the same rays for every candidate. The estimate's
    /// noise is [`Eps1Stats::sem_mm2`](super::Eps1Stats::sem_mm2), ~0.3% of the mean at 20000
    /// rays: the best candidates of the reference space lie closer together than that, so their
    /// order among themselves is noise (the landscape is flat near the optimum).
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
) -> Result<Vec<Candidate2pp>> {
    check_inputs(space, z_range, sample_bytes)?;
    if opts.separations_mm.is_empty() || opts.anchors.is_empty() {
        return Err(Error::param(
            "plan options",
            "need rays, ratios, separations and anchors to search",
        ));
    }
    check_ratios("ratios", &opts.ratios)?;
    // Planes must stay below the source box, and >= 1 mm apart (Slab2ppLayout refuses otherwise).
    let z_top = SpaceBounds::of(space)?.source_box.lo[2];
    let jobs: Vec<(f64, f64, f64)> = plane_pairs(z_range, opts)
        .into_iter()
        .filter(|(a, b)| *a < z_top && *b < z_top && (a - b).abs() >= 1.0)
        .flat_map(|(a, b)| opts.ratios.iter().map(move |&r| (a, b, r)))
        .collect();
    let s = Search {
        budget_bytes,
        sample_bytes,
        n_rays: opts.n_rays,
        seed: opts.seed,
        start_step: 8.0,
        max_step: opts.max_step_mm,
        step_rel_tol: opts.step_rel_tol,
    };
    search::<Slab2ppLayout, _>(
        space,
        z_range,
        &s,
        jobs,
        |&(z_st, z_uv, ratio), h| Slab2ppConfig {
            z_st_mm: z_st,
            z_uv_mm: z_uv,
            st_step_mm: h,
            uv_step_mm: ratio * h,
        },
        |n| {
            format!(
                "fits none of the {n} configurations tried, even at a {} mm st step",
                opts.max_step_mm
            )
        },
    )
}

/// A readable table of (at most `max_rows` of) `candidates`, plane positions relative to the CT
/// centre (+ toward the source).
pub fn format_candidates(
    candidates: &[Candidate2pp],
    z_range: [f64; 2],
    max_rows: usize,
) -> String {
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
    s.push_str(&table_footer(candidates, max_rows));
    s
}
