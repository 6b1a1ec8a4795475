//! The report of `lfdrr experiment registration`: the per-registration CSV, the landscapes'
//! CSV and the Markdown, every line of it from the options and the rows of one run.

use std::fmt::Write as _;
use std::path::Path;

use super::{Config, Hooks, Method, Setup};

/// The report's builders fail only as formatting does.
type Result<T, E = std::fmt::Error> = std::result::Result<T, E>;
use crate::geometry::space::SplitMix;
use crate::geometry::BeamGeometry;
use crate::register::protocol::{bootstrap_median, capture_range, median, success_by_bin, Trial};
use crate::register::similarity::Measure;
use crate::register::simulate::Simulation;
use crate::volume::Volume;

/// Initial mTREs up to this many mm must succeed (the protocol's "success from <= 10 mm").
pub const SUCCESS_FROM_MM: f64 = 10.0;

/// One registration's outcome.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Row {
    pub method: String,
    pub views: usize,
    pub target: usize,
    /// The start's index among the target's starts (the same for every method).
    pub start: usize,
    pub mtre_start: f64,
    /// The start lay outside a field's space and was moved in by the registration.
    pub start_clamped: bool,
    pub mtre: f64,
    /// Mean projection distance in the first view (the in-plane error).
    pub mpd: f64,
    pub rot_err_deg: f64,
    pub trans_err_mm: f64,
    pub drrs: u64,
    pub seconds: f64,
    pub converged: bool,
}

/// One similarity profile through the true pose.
pub struct Landscape {
    pub method: String,
    pub measure: Measure,
    pub dof: usize,
    pub xs: Vec<f64>,
    pub profile: Vec<f64>,
}

/// A 2-D similarity slice through a target's true pose: `grid[b * n + a]` at offsets
/// `(xs[a], xs[b])` of the pair's two parameters.
pub struct Slice {
    pub method: String,
    pub measure: Measure,
    pub target: usize,
    pub pair: (usize, usize),
    pub xs: Vec<f64>,
    pub grid: Vec<f64>,
}

impl Slice {
    /// The grid's local maxima (finite, above each of its eight neighbours that is finite)
    /// within +-5 of the truth, as offsets.
    pub fn local_maxima(&self) -> Vec<(f64, f64)> {
        let n = self.xs.len();
        let at = |a: usize, b: usize| self.grid[b * n + a];
        let mut out = Vec::new();
        for b in 1..n.saturating_sub(1) {
            for a in 1..n - 1 {
                let (x, y) = (self.xs[a], self.xs[b]);
                let v = at(a, b);
                if x.abs() > 5.0 + 1e-9 || y.abs() > 5.0 + 1e-9 || !v.is_finite() {
                    continue;
                }
                let around = (b - 1..=b + 1)
                    .flat_map(|bb| (a - 1..=a + 1).map(move |aa| (aa, bb)))
                    .filter(|&k| k != (a, b));
                // A neighbour a field cannot serve (NaN) does not count against it.
                let above = |(aa, bb): (usize, usize)| {
                    let w = at(aa, bb);
                    w.is_nan() || w < v
                };
                if around.into_iter().all(above) {
                    out.push((x, y));
                }
            }
        }
        out
    }

    /// The offset of the grid's largest finite value (the slice's maximum).
    pub fn argmax(&self) -> (f64, f64) {
        let n = self.xs.len();
        let best = (0..self.grid.len())
            .filter(|&k| self.grid[k].is_finite())
            .max_by(|&p, &q| self.grid[p].total_cmp(&self.grid[q]))
            .unwrap_or(0);
        (self.xs[best % n], self.xs[best / n])
    }
}

/// Everything the report needs.
pub struct Report<'a> {
    pub setup: &'a Setup,
    pub vol: &'a Volume,
    pub full: &'a Volume,
    /// The first view's geometry.
    pub geo: &'a BeamGeometry,
    pub adapter: &'a str,
    pub lf_renderer: String,
    pub rows: &'a [Row],
    pub landscapes: &'a [Landscape],
    pub slices: &'a [Slice],
    pub bake_notes: &'a [String],
    pub seconds: f64,
}

const DOF: [&str; 6] = ["rx", "ry", "rz", "tx", "ty", "tz"];

/// The CSV's header: one column per [`Row`] field.
pub const CSV_HEADER: &str = "method,views,target,start,mtre_start_mm,start_clamped,mtre_mm,mpd_mm,rot_err_deg,trans_err_mm,drrs,seconds,converged";

/// The per-registration CSV.
pub fn write_rows(path: &Path, rows: &[Row]) -> crate::Result<()> {
    let csv = rows_csv(rows).expect(FORMATTING);
    crate::output::write_atomic(path, csv.as_bytes())
}

fn rows_csv(rows: &[Row]) -> Result<String> {
    let mut csv = format!("{CSV_HEADER}\n");
    for r in rows {
        writeln!(
            csv,
            "{},{},{},{},{:.4},{},{:.4},{:.4},{:.4},{:.4},{},{:.3},{}",
            r.method,
            r.views,
            r.target,
            r.start,
            r.mtre_start,
            r.start_clamped,
            r.mtre,
            r.mpd,
            r.rot_err_deg,
            r.trans_err_mm,
            r.drrs,
            r.seconds,
            r.converged
        )?;
    }
    Ok(csv)
}

/// The CSVs and the Markdown report.
pub fn write(a: &Config, hooks: &Hooks, c: &Report) -> crate::Result<()> {
    use crate::output::write_atomic;
    write_rows(&a.csv, c.rows)?;
    let mut wrote = vec![a.out.display().to_string(), a.csv.display().to_string()];
    // The landscapes' CSVs only when there are landscapes.
    if !c.landscapes.is_empty() {
        let landscapes = landscapes_csv(c.landscapes).expect(FORMATTING);
        write_atomic(&a.landscapes_csv, landscapes.as_bytes())?;
        wrote.push(a.landscapes_csv.display().to_string());
    }
    if !c.slices.is_empty() {
        let slices = slices_csv(c.slices).expect(FORMATTING);
        write_atomic(&a.landscapes_2d_csv, slices.as_bytes())?;
        wrote.push(a.landscapes_2d_csv.display().to_string());
    }
    let md = markdown(a, c).expect(FORMATTING);
    write_atomic(&a.out, md.as_bytes())?;
    let last = wrote.pop().expect("the report and its CSV");
    hooks.say(format!(
        "wrote {} and {last} in {:.0} s",
        wrote.join(", "),
        c.seconds
    ));
    Ok(())
}

/// Formatting into a `String` fails only when a `Display` does: a bug.
const FORMATTING: &str = "formatting into a String";

/// The Markdown report.
fn markdown(a: &Config, c: &Report) -> Result<String> {
    let mut md = String::new();
    md_header(&mut md, a, c)?;
    md_protocol(&mut md, c)?;
    md_bins(&mut md, c)?;
    md_paired(&mut md, a, c)?;
    md_landscapes(&mut md, a, c)?;
    md_slices(&mut md, a, c)?;
    md_limits(&mut md, a)?;
    Ok(md)
}

/// The landscape profiles, one line per point (for tools/plot_registration.py).
fn landscapes_csv(landscapes: &[Landscape]) -> Result<String> {
    let mut lcsv = String::from("method,measure,dof,offset,similarity\n");
    for l in landscapes {
        for (x, s) in l.xs.iter().zip(&l.profile) {
            writeln!(
                lcsv,
                "{},{},{},{x:.3},{s:.8}",
                l.method,
                l.measure.name(),
                DOF[l.dof]
            )?;
        }
    }
    Ok(lcsv)
}

/// A length in mm to 3 decimals, `-` for none (the median of no registrations).
fn mm3(x: f64) -> String {
    match x.is_finite() {
        true => format!("{x:.3}"),
        false => "-".into(),
    }
}

/// The 2-D slices, one line per grid point.
fn slices_csv(slices: &[Slice]) -> Result<String> {
    let mut csv = String::from("method,measure,target,dof_a,dof_b,offset_a,offset_b,similarity\n");
    for s in slices {
        let n = s.xs.len();
        for (k, v) in s.grid.iter().enumerate() {
            let (i, j) = s.pair;
            writeln!(
                csv,
                "{},{},{},{},{},{:.3},{:.3},{v:.8}",
                s.method,
                s.measure.name(),
                s.target,
                DOF[i],
                DOF[j],
                s.xs[k % n],
                s.xs[k / n]
            )?;
        }
    }
    Ok(csv)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// The registrations of one method and view count.
fn group<'r>(rows: &'r [Row], m: &str, v: usize) -> Vec<&'r Row> {
    (rows.iter())
        .filter(|r| r.method == m && r.views == v)
        .collect()
}

/// The (method, views) groups of the rows, in the order of the methods and view counts.
fn groups(c: &Report) -> Vec<(String, usize)> {
    let mut out = Vec::new();
    for m in &c.setup.methods {
        for &v in &c.setup.view_counts {
            if !group(c.rows, &m.label(), v).is_empty() {
                out.push((m.label(), v));
            }
        }
    }
    out
}

fn trials(g: &[&Row]) -> Vec<Trial> {
    (g.iter())
        .map(|r| Trial {
            initial_mtre_mm: r.mtre_start,
            final_mtre_mm: r.mtre,
        })
        .collect()
}

/// The report's title, how it was made, and the setup.
fn md_header(md: &mut String, a: &Config, c: &Report) -> Result<()> {
    let (s, g) = (&c.setup, c.geo);
    writeln!(md, "# Registration on light-field DRRs\n")?;
    writeln!(
        md,
        "{}, in {:.0} s. Everything below was measured side by side in that one run.\n",
        a.written_by, c.seconds
    )?;
    let machine = crate::gpu::context::machine_line();
    writeln!(md, "- Machine: {machine}; adapter: {}", c.adapter)?;
    writeln!(
        md,
        "- Light fields rendered by the {} (`--lf-device {}`), their DRRs scored where they are \
         rendered; the ray-marches on the adapter, scored there (GPU reduction).",
        c.lf_renderer, a.lf_device
    )?;
    writeln!(
        md,
        "- CT: {:?} voxels of {:?} mm for the X-rays (exact renderer, piecewise-constant voxels); \
         {:?} voxels of {:?} mm (in-plane average of {}) for the ray-marches and the bakes (bake \
         step h = {} voxel).",
        c.full.dims, c.full.spacing_mm, c.vol.dims, c.vol.spacing_mm, a.downsample, a.step
    )?;
    let levels: Vec<String> = (s.levels.iter())
        .map(|l| format!("{}²", a.pixels / l))
        .collect();
    writeln!(
        md,
        "- Space `{}`: pd_max {:?} mm, tau {} deg, field {:?} mm. Detector {}² at SAD {} mm, \
         SID {} mm; levels {:?} ({}). Views: gantry 0 (and 90 for two views), one pose.",
        a.space,
        s.space.pd_max_mm,
        s.space.tau_deg,
        s.space.field_mm,
        a.pixels,
        g.sad_mm,
        g.sid_mm,
        s.levels,
        levels.join(", ")
    )?;
    writeln!(md, "- X-rays: {}.", xray_description(a))?;
    writeln!(
        md,
        "- DRRs: {}{}.",
        s.beam.describe(),
        match s.beam.two_materials() {
            true => ", from fields baked with water and bone, or ray-marched through both parts",
            false => "",
        }
    )?;
    writeln!(
        md,
        "- Targets: {} random poses, rotations up to 3 deg (angle) and translations up to 40% of \
         pd_max. Starts (the standard protocol): {} per target, start k of n at initial mTRE \
         (k + 0.5) / n x {} mm in a random direction of the six parameters (rotations and \
         translations mixed), the same starts for every method; a start outside a field's space \
         is moved in by the registration (counted as moved in).",
        a.targets, a.starts, a.start_mtre_max
    )?;
    writeln!(
        md,
        "- Registration: {} (Nelder-Mead, argmin); mTRE over a 9-point 100 mm cube about the \
         isocenter; mPD (mean projection distance: the in-plane error, what one view \
         determines) over the same points and the first view's source. Success: final mTRE < 1 \
         mm (and < 2 mm). Capture range: the largest initial mTRE (a 1 mm bin edge) up to which \
         every bin with starts has at least 95% successes.",
        s.measure.name().to_uppercase()
    )?;
    for n in c.bake_notes {
        writeln!(md, "- Field: {n}")?;
    }
    Ok(())
}

/// Per method and view count: success from the starts up to 10 mm, the capture range, the
/// final mTREs, DRRs and time.
fn md_protocol(md: &mut String, c: &Report) -> Result<()> {
    writeln!(md, "\n## Success and capture range\n")?;
    writeln!(
        md,
        "Success and medians over the starts of initial mTRE <= {SUCCESS_FROM_MM} mm; ms / DRR: \
         a registration's wall time over the DRRs it rendered (rendering, scoring and the \
         solver), over all its registrations.\n"
    )?;
    writeln!(
        md,
        "| method | views | registrations | success < 1 mm | success < 2 mm | capture range < 1 mm | capture range < 2 mm | final mTRE median (successes < 1 mm) | final mTRE median | mPD median | DRRs / reg | ms / DRR | s / reg | starts moved in |"
    )?;
    writeln!(
        md,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )?;
    for (m, v) in groups(c) {
        let g = group(c.rows, &m, v);
        let t = trials(&g);
        let near: Vec<&&Row> = (g.iter())
            .filter(|r| r.mtre_start <= SUCCESS_FROM_MM)
            .collect();
        let ok = |mm: f64| near.iter().filter(|r| r.mtre < mm).count();
        let finals: Vec<f64> = near.iter().map(|r| r.mtre).collect();
        let successes: Vec<f64> = finals.iter().copied().filter(|&f| f < 1.0).collect();
        let drrs: u64 = g.iter().map(|r| r.drrs).sum();
        let secs: f64 = g.iter().map(|r| r.seconds).sum();
        writeln!(
            md,
            "| {m} | {v} | {} | {}/{} | {}/{} | {} mm | {} mm | {} | {} | {} | {:.0} | {:.3} | {:.2} | {} |",
            g.len(),
            ok(1.0),
            near.len(),
            ok(2.0),
            near.len(),
            capture_range(&t, 1.0, 1.0, 0.95),
            capture_range(&t, 1.0, 2.0, 0.95),
            mm3(median(&successes)),
            mm3(median(&finals)),
            mm3(median(&near.iter().map(|r| r.mpd).collect::<Vec<_>>())),
            median(&g.iter().map(|r| r.drrs as f64).collect::<Vec<_>>()),
            1e3 * secs / drrs.max(1) as f64,
            median(&g.iter().map(|r| r.seconds).collect::<Vec<_>>()),
            g.iter().filter(|r| r.start_clamped).count()
        )?;
    }
    Ok(())
}

/// Success (< 1 mm) per 1 mm bin of initial mTRE, one table per view count.
fn md_bins(md: &mut String, c: &Report) -> Result<()> {
    writeln!(
        md,
        "\n## Success per 1 mm bin of initial mTRE\n\nSuccesses (final mTRE < 1 mm) of the \
         registrations whose start lies in the bin.\n"
    )?;
    for &v in &c.setup.view_counts {
        let all: Vec<&Row> = c.rows.iter().filter(|r| r.views == v).collect();
        let top = all.iter().map(|r| r.mtre_start).fold(0.0, f64::max);
        let n_bins = top.floor() as usize + 1;
        let used: Vec<usize> = (0..n_bins)
            .filter(|&k| all.iter().any(|r| r.mtre_start.floor() as usize == k))
            .collect();
        let head: Vec<String> = used.iter().map(|k| format!("{k}-{}", k + 1)).collect();
        writeln!(md, "| {v} view(s): method | {} |", head.join(" | "))?;
        writeln!(md, "|---|{}", "---|".repeat(used.len()))?;
        for (m, gv) in groups(c) {
            if gv != v {
                continue;
            }
            let bins = success_by_bin(&trials(&group(c.rows, &m, v)), 1.0, 1.0);
            let cells: Vec<String> = (used.iter())
                .map(|&k| {
                    bins.get(k)
                        .map_or("-".into(), |(n, ok)| format!("{ok}/{n}"))
                })
                .collect();
            writeln!(md, "| {m} | {} |", cells.join(" | "))?;
        }
        writeln!(md)?;
    }
    Ok(())
}

/// One paired comparison: method `m` against ray-march `r`, `v` views, over the starts up to
/// [`SUCCESS_FROM_MM`].
struct Pairs<'r> {
    me: Vec<&'r Row>,
    rm: Vec<&'r Row>,
}

impl<'r> Pairs<'r> {
    fn of(rows: &'r [Row], m: &str, r: &str, v: usize) -> Self {
        let (mut me, mut rm) = (Vec::new(), Vec::new());
        for a in group(rows, m, v) {
            let b = (rows.iter()).find(|b| {
                b.method == r && b.views == v && b.target == a.target && b.start == a.start
            });
            if let Some(b) = b.filter(|b| b.mtre_start <= SUCCESS_FROM_MM) {
                me.push(a);
                rm.push(b);
            }
        }
        Pairs { me, rm }
    }

    /// Paired differences (method less ray-march) where `keep(method, ray-march)`.
    fn differences(&self, keep: impl Fn(&Row, &Row) -> bool) -> Vec<f64> {
        (self.me.iter().zip(&self.rm))
            .filter(|(a, b)| keep(a, b))
            .map(|(a, b)| a.mtre - b.mtre)
            .collect()
    }

    fn ms_per_drr(rows: &[&Row]) -> f64 {
        let drrs: u64 = rows.iter().map(|r| r.drrs).sum();
        1e3 * rows.iter().map(|r| r.seconds).sum::<f64>() / drrs.max(1) as f64
    }
}

/// Each method paired against each ray-march on the same targets and starts.
fn md_paired(md: &mut String, a: &Config, c: &Report) -> Result<()> {
    writeln!(md, "\n## Paired against the ray-marches\n")?;
    writeln!(
        md,
        "The same targets and starts (initial mTRE <= {SUCCESS_FROM_MM} mm); difference: the \
         method's final mTRE less the ray-march's, median and its 95% bootstrap interval ({} \
         resamples), over all pairs and over the pairs where both end below 2 mm. Per-DRR ratio: \
         the ray-march's ms / DRR over the method's.\n",
        a.bootstrap
    )?;
    writeln!(
        md,
        "| method | against | views | pairs | difference (mm) | pairs both < 2 mm | difference there (mm) | < 1 mm: both / method only / ray-march only | ms / DRR | ray-march ms / DRR | per-DRR ratio | DRRs / reg (method, ray-march) | wall time ratio |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|")?;
    let mut rng = SplitMix(a.seed ^ 0x5eed_b007);
    let rms: Vec<String> = (c.setup.methods.iter())
        .filter(|m| m.is_raymarch())
        .map(Method::label)
        .collect();
    for r in &rms {
        for (m, v) in groups(c).into_iter().filter(|(m, _)| m != r) {
            let p = Pairs::of(c.rows, &m, r, v);
            if p.me.is_empty() {
                continue;
            }
            let mut ci = |d: &[f64]| {
                let (med, lo, hi) = bootstrap_median(d, a.bootstrap.max(1), 0.95, &mut rng);
                format!("{med:+.3} [{lo:+.3}, {hi:+.3}]")
            };
            let all = p.differences(|_, _| true);
            let good = p.differences(|a, b| a.mtre < 2.0 && b.mtre < 2.0);
            let count = |f: &dyn Fn(&Row, &Row) -> bool| p.differences(f).len();
            let both = count(&|a, b| a.mtre < 1.0 && b.mtre < 1.0);
            let me_only = count(&|a, b| a.mtre < 1.0 && b.mtre >= 1.0);
            let rm_only = count(&|a, b| a.mtre >= 1.0 && b.mtre < 1.0);
            let (ms_me, ms_rm) = (Pairs::ms_per_drr(&p.me), Pairs::ms_per_drr(&p.rm));
            let drrs = |g: &[&Row]| median(&g.iter().map(|r| r.drrs as f64).collect::<Vec<_>>());
            let secs = |g: &[&Row]| mean(&g.iter().map(|r| r.seconds).collect::<Vec<_>>());
            writeln!(
                md,
                "| {m} | {r} | {v} | {} | {} | {} | {} | {both} / {me_only} / {rm_only} | {ms_me:.3} | {ms_rm:.3} | {:.1}x | {:.0}, {:.0} | {:.1}x |",
                all.len(),
                ci(&all),
                good.len(),
                if good.is_empty() { "-".into() } else { ci(&good) },
                ms_rm / ms_me,
                drrs(&p.me),
                drrs(&p.rm),
                secs(&p.rm) / secs(&p.me)
            )?;
        }
    }
    Ok(())
}

/// Local maxima of `profile` (interior points above both neighbours) within `|x| <= 5`.
fn local_maxima(xs: &[f64], profile: &[f64]) -> Vec<f64> {
    (1..profile.len().saturating_sub(1))
        .filter(|&i| {
            xs[i].abs() <= 5.0 + 1e-9
                && profile[i].is_finite()
                && profile[i] > profile[i - 1]
                && profile[i] > profile[i + 1]
        })
        .map(|i| xs[i])
        .collect()
}

/// The landscapes' local maxima and their difference to the first ray-march's.
fn md_landscapes(md: &mut String, a: &Config, c: &Report) -> Result<()> {
    if c.landscapes.is_empty() {
        return Ok(());
    }
    let reference = (c.setup.methods.iter()).find(|m| m.is_raymarch());
    let rm_label = reference.map(Method::label).unwrap_or_default();
    writeln!(md, "\n## Similarity landscapes\n")?;
    writeln!(
        md,
        "One view, through the identity pose, each degree of freedom over +-10 (mm or deg), \
         {} steps; poses a field cannot serve are left out. Local maxima: interior points above \
         both neighbours within +-5; RMS: difference to the {} profile where both exist. Plot: \
         `tools/plot_registration.py` -> docs/results/registration.png.\n",
        a.landscape_steps,
        if rm_label.is_empty() {
            "(no ray-march)".to_string()
        } else {
            format!("{rm_label}'s")
        }
    )?;
    writeln!(md, "| method | measure | local maxima within +-5 (rx ry rz tx ty tz) | extra maxima vs ray-march | RMS difference to ray-march |")?;
    writeln!(md, "|---|---|---|---|---|")?;
    for m in &c.setup.methods {
        for ms in [Measure::Ncc, Measure::Gc] {
            let line = landscape_line(c.landscapes, &m.label(), &rm_label, ms);
            writeln!(md, "| {} | {} | {line} |", m.label(), ms.name())?;
        }
    }
    Ok(())
}

/// The 2-D slices' local maxima, where their maximum lies and their difference to the first
/// ray-march's slices.
fn md_slices(md: &mut String, a: &Config, c: &Report) -> Result<()> {
    if c.slices.is_empty() {
        return Ok(());
    }
    let rm_label = (c.setup.methods.iter())
        .find(|m| m.is_raymarch())
        .map(Method::label)
        .unwrap_or_default();
    let pairs: Vec<String> = (super::PAIRS.iter())
        .map(|&(i, j)| format!("{}-{}", DOF[i], DOF[j]))
        .collect();
    writeln!(md, "\n## 2-D similarity slices\n")?;
    writeln!(
        md,
        "One view, through the true poses of the first {} targets (their X-rays), the pairs {} \
         each over +-10 (mm or deg) in {}² steps; poses a field cannot serve are left out. Local \
         maxima: grid points above their eight neighbours within +-5; maximum off: the distance \
         of the slice's largest value from the truth (mm or deg; the grid steps by {}); RMS: \
         difference to the {rm_label} slice where both exist.\n",
        a.landscape_poses.min(a.targets),
        pairs.join(", "),
        a.landscape_2d_steps,
        20.0 / (a.landscape_2d_steps.max(2) - 1) as f64
    )?;
    writeln!(
        md,
        "| method | measure | slices | local maxima per slice | slices with one maximum | maximum off (mean) | RMS difference to ray-march |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for m in &c.setup.methods {
        for ms in [Measure::Ncc, Measure::Gc] {
            let mine: Vec<&Slice> = (c.slices.iter())
                .filter(|s| s.method == m.label() && s.measure == ms)
                .collect();
            let maxima: Vec<usize> = mine.iter().map(|s| s.local_maxima().len()).collect();
            let off: Vec<f64> = (mine.iter())
                .map(|s| {
                    let (x, y) = s.argmax();
                    x.hypot(y)
                })
                .collect();
            let (mut d2, mut n) = (0.0, 0usize);
            for s in &mine {
                let rm = (c.slices.iter()).find(|r| {
                    r.method == rm_label
                        && r.measure == ms
                        && r.target == s.target
                        && r.pair == s.pair
                });
                for (x, y) in s.grid.iter().zip(rm.map_or(&[][..], |r| &r.grid[..])) {
                    if x.is_finite() && y.is_finite() {
                        d2 += (x - y) * (x - y);
                        n += 1;
                    }
                }
            }
            writeln!(
                md,
                "| {} | {} | {} | {:.2} | {}/{} | {:.2} | {:.2e} |",
                m.label(),
                ms.name(),
                mine.len(),
                mean(&maxima.iter().map(|&k| k as f64).collect::<Vec<_>>()),
                maxima.iter().filter(|&&k| k == 1).count(),
                mine.len(),
                mean(&off),
                (d2 / n.max(1) as f64).sqrt()
            )?;
        }
    }
    Ok(())
}

/// A method's landscape row: maxima per degree of freedom, extra maxima and RMS difference.
fn landscape_line(landscapes: &[Landscape], label: &str, rm_label: &str, ms: Measure) -> String {
    let mut counts = Vec::new();
    let (mut extra, mut d2, mut n) = (0usize, 0.0, 0usize);
    for dof in 0..6 {
        let find = |label: &str| {
            (landscapes.iter()).find(|l| l.method == label && l.measure == ms && l.dof == dof)
        };
        let Some(l) = find(label) else { continue };
        let maxima = local_maxima(&l.xs, &l.profile);
        counts.push(maxima.len().to_string());
        if let Some(rm) = find(rm_label) {
            let rm_max = local_maxima(&rm.xs, &rm.profile);
            extra += (maxima.iter())
                .filter(|x| !rm_max.iter().any(|y| (*x - y).abs() <= 0.5 + 1e-9))
                .count();
            for (a, b) in l.profile.iter().zip(&rm.profile) {
                if a.is_finite() && b.is_finite() {
                    d2 += (a - b) * (a - b);
                    n += 1;
                }
            }
        }
    }
    format!(
        "{} | {extra} | {:.2e}",
        counts.join(" "),
        (d2 / n.max(1) as f64).sqrt()
    )
}

/// What the simulated X-rays leave out of a patient's radiograph.
fn md_limits(md: &mut String, a: &Config) -> Result<()> {
    writeln!(md, "\n## What the simulated X-rays leave out\n")?;
    let mut limits = vec![
        "the X-ray is of the planning CT itself: no change of anatomy, breathing or deformation \
         between the CT and the X-ray (the pose is rigid)",
        "the X-rays come from the same CT at full resolution (piecewise-constant voxels), the \
         DRRs from its in-plane average (trilinear): a smaller model gap than a real patient's",
    ];
    match a.xray_model.as_str() {
        "simple" => limits.extend([
            "one energy and one material (the water model's WEPL, the DRRs' own model), no \
             calibration mismatch",
            "no blur, no scatter, a flat field that is given",
        ]),
        _ => limits.extend([
            "scatter is a smooth low-passed fraction of the primary, not transported (no \
             anti-scatter grid, no shape of its own)",
            "the focal spot and the detector blur are Gaussian; no heel effect, detector lag, bad \
             pixels or metal",
            "one HU calibration mismatch (the X-rays' table against the CT's)",
        ]),
    }
    for l in limits {
        writeln!(md, "- {l}.")?;
    }
    Ok(())
}

/// The X-rays' model in words, for the log and the report.
pub fn xray_description(a: &Config) -> String {
    if a.xray_model == "simple" {
        return format!(
            "intensity = {} x Poisson({} exp(-mu W)) + {}, the water model's WEPL W by the exact \
             renderer, converted by -ln(I / I0) with the flat field I0 = {}",
            a.gain,
            a.photons,
            a.offset,
            a.gain * a.photons + a.offset
        );
    }
    let s = Simulation::realistic();
    format!(
        "the {} spectrum's -ln(I/I0) through water and bone (energy-integrating detector) by the \
         exact renderer of the full CT read under the `{}` HU calibration (the DRRs: the CT's \
         own), then a focal-spot blur of sigma {} mm and a detector blur of {} mm at the \
         detector, scatter {} of the primary low-passed over {} mm, Poisson noise of {} photons \
         per unattenuated pixel, a {}% flat field, gain {} and offset {} \
         (`Simulation::realistic`); converted by -ln(I / I0) with I0 estimated as the 99.5th \
         percentile (neither the flat field nor the scatter given)",
        a.xray_spectrum,
        a.xray_hu_table,
        s.focal_blur_mm,
        s.detector_blur_mm,
        s.scatter_to_primary,
        s.scatter_width_mm,
        a.photons,
        100.0 * s.flat_field,
        a.gain,
        a.offset
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_slice_finds_its_maxima_and_its_peak() {
        let xs: Vec<f64> = (0..5).map(|i| -10.0 + 5.0 * i as f64).collect();
        // A peak at (+5, 0) and a lower one at (-5, -5); NaN where a field cannot serve.
        let mut grid = vec![0.0; 25];
        grid[2 * 5 + 3] = 2.0;
        grid[5 + 1] = 1.0;
        grid[0] = f64::NAN;
        let s = Slice {
            method: "m".into(),
            measure: Measure::Ncc,
            target: 0,
            pair: (3, 4),
            xs,
            grid,
        };
        assert_eq!(s.local_maxima(), vec![(-5.0, -5.0), (5.0, 0.0)]);
        assert_eq!(s.argmax(), (5.0, 0.0));
    }

    #[test]
    fn local_maxima_are_interior_and_near() {
        let xs = [-6.0, -4.0, -2.0, 0.0, 2.0, 4.0, 6.0];
        let p = [0.0, 1.0, 0.0, 2.0, 1.0, 0.5, 3.0];
        assert_eq!(local_maxima(&xs, &p), vec![-4.0, 0.0]);
    }
}
