//! 2D/3D registration: the patient pose at which DRRs of the planning CT match one or two
//! X-rays, found by Nelder-Mead (the `argmin` crate) on a similarity measure (NCC or GC,
//! [`similarity`]), coarse to fine over the detector (box pyramid, [`xray`]).
//!
//! - A [`View`] is one X-ray with its detector geometry and the [`Projector`] that renders its
//!   DRRs (a light field, the ray-march, the exact renderer, or a light field with the
//!   ray-march as fallback). Two views (e.g. an orthogonal kV pair, each light field baked in
//!   its own frame) share one patient pose: the pose is in the beam frame of the first view
//!   (DESIGN §2, the convention of `lfdrr render --pose`) and is carried to the other view's
//!   beam frame by [`pose_in_view`]. The joint similarity is the mean over views.
//! - DRRs stay on the GPU where the projector can leave them there
//!   ([`Projector::project_on_device`]): `shaders/similarity.wgsl` reduces them and only the
//!   sums come back; elsewhere the CPU twin scores the read-back images.
//! - A pose that leaves a projector's space (a light field's projection space) is clamped onto
//!   it: moved back along the segment towards the level's start pose, by bisection, to the last
//!   pose the projector serves. Never a NaN: a field that still reads outside its samples is a
//!   coverage error.
//! - argmin's Nelder-Mead evaluates one vertex at a time, so each evaluation is one submission
//!   (one DRR per view); the initial simplex of each level (7 poses) is rendered in one
//!   submission per view and cached for the solver.

pub mod overlay;
pub mod protocol;
pub mod request;
pub mod similarity;
pub mod simulate;
pub mod xray;

use std::cell::RefCell;
use std::collections::HashMap;
use std::time::Instant;

use argmin::core::{CostFunction, Executor, State, TerminationReason, TerminationStatus};
use argmin::solver::neldermead::NelderMead;
use glam::{DMat4, DVec3};

use crate::cancel::Cancel;
use crate::error::{Error, Result};
use crate::geometry::{BeamGeometry, Detector, Pose};
use crate::render::projector::Projector;
use similarity::{score_cpu, GpuSimilarity, GpuTarget, Measure, Target};
use xray::Image;

/// One X-ray and how to render its DRRs.
pub struct View<'a> {
    /// For reports, e.g. the X-ray's file name.
    pub name: String,
    pub projector: &'a dyn Projector,
    /// The full-resolution geometry of the X-ray (its detector has the image's shape).
    pub geometry: BeamGeometry,
    /// The X-ray as a line integral (any gain and offset), row-major, row 0 at the top.
    pub xray: Image,
    /// Region of interest (same shape; true = used), or every pixel.
    pub mask: Option<Vec<bool>>,
    /// This view's beam frame from the registration's frame (the first view's beam frame).
    pub view_from_reference: DMat4,
}

impl<'a> View<'a> {
    /// A view whose geometry is `geometry`, registered in the beam frame of `reference` (the
    /// first view's geometry; `geometry` itself for the first view). Refuses an X-ray or mask
    /// whose shape is not the detector's.
    pub fn new(
        name: String,
        projector: &'a dyn Projector,
        geometry: BeamGeometry,
        xray: Image,
        mask: Option<Vec<bool>>,
        reference: &BeamGeometry,
    ) -> Result<Self> {
        geometry.validate()?;
        let d = &geometry.detector;
        if (xray.cols, xray.rows) != (d.cols, d.rows) {
            return Err(Error::param(
                "xray",
                format!(
                    "{name}: the image is {}x{} pixels, its detector {}x{} (give the detector \
                     flags of the X-ray: --pixels, --field or --pitch)",
                    xray.cols, xray.rows, d.cols, d.rows
                ),
            ));
        }
        if let Some(m) = &mask {
            if m.len() != d.len() {
                return Err(Error::param(
                    "mask",
                    format!(
                        "{name}: {} mask pixels for a {}x{} X-ray",
                        m.len(),
                        d.cols,
                        d.rows
                    ),
                ));
            }
        }
        Ok(View {
            name,
            projector,
            view_from_reference: geometry.beam_from_beam(reference),
            geometry,
            xray,
            mask,
        })
    }
}

/// A pose of the registration's frame carried to a view's beam frame: the same motion of the
/// patient, `V M V^-1`.
pub fn pose_in_view(pose: &Pose, view_from_reference: &DMat4) -> Pose {
    let v = *view_from_reference;
    Pose::from_beam_from_moved(&(v * pose.beam_from_moved() * v.inverse()))
}

/// The GPU pieces a registration may use to score DRRs where they are rendered.
#[derive(Clone, Copy)]
pub struct Gpu<'a> {
    pub device: &'a wgpu::Device,
    pub queue: &'a wgpu::Queue,
    pub similarity: &'a GpuSimilarity,
    /// Called before each evaluation, when the registration has nothing in flight on the
    /// device: a caller that shares the device serves its other work there (the service
    /// renders the requests queued behind the registration).
    pub between: Option<&'a dyn Fn()>,
}

/// Registration settings.
#[derive(Clone, Debug)]
pub struct Options {
    pub measure: Measure,
    /// Detector downsampling factors, coarse first (e.g. `[4, 2, 1]`: 128², 256², 512²).
    pub levels: Vec<u32>,
    /// Nelder-Mead iterations of each run at most (a level restarts up to `MAX_RESTARTS` times).
    pub max_iters: u64,
    /// A level has converged when the standard deviation of the simplex's costs
    /// (`1 - similarity`) falls below this.
    pub sd_tolerance: f64,
    /// Initial simplex size at the coarsest level: degrees (rotations) and mm (translations);
    /// halved at each finer level.
    pub initial_step: [f64; 2],
    /// DRRs the solver may render in all (every view and level); `None`: no bound. A run that
    /// spends it stops with the best pose so far (`budget_spent` in the outcome). The score of
    /// each view at the result adds one DRR per view beyond it.
    pub max_drrs: Option<u64>,
    /// Checked before each evaluation: a cancelled run or one past its deadline stops with
    /// [`Error::Cancelled`] within one evaluation.
    pub cancel: Cancel,
    /// A start outside a projector's space is clamped onto it (as every candidate pose is:
    /// along the segment from the identity), and said in the outcome; refused otherwise.
    pub clamp_start: bool,
}

/// Most levels a registration may have.
pub const MAX_LEVELS: usize = 6;

/// The smallest and largest convergence tolerance (sd of the simplex's costs) a registration
/// takes: below 1e-12 the costs' own rounding keeps a level from converging.
pub const TOLERANCE_RANGE: [f64; 2] = [1e-12, 0.1];

impl Options {
    /// The defaults for a detector of `cols x rows`: levels from [`default_levels`], 400
    /// iterations per level, sd tolerance 1e-7, a simplex of 2 deg / 2 mm.
    pub fn for_detector(measure: Measure, cols: u32, rows: u32) -> Self {
        Options {
            measure,
            levels: default_levels(cols, rows),
            max_iters: 400,
            sd_tolerance: 1e-7,
            initial_step: [2.0, 2.0],
            max_drrs: None,
            cancel: Cancel::default(),
            clamp_start: false,
        }
    }

    /// Refuses levels that a view's detector (named) cannot be downsampled by, and a bad
    /// simplex size or tolerance.
    pub fn check<'d>(
        &self,
        detectors: impl Iterator<Item = (&'d str, &'d Detector)>,
    ) -> Result<()> {
        if self.levels.is_empty() || self.levels.contains(&0) {
            return Err(Error::param(
                "levels",
                format!("{:?}: factors must be >= 1", self.levels),
            ));
        }
        if self.levels.len() > MAX_LEVELS || self.levels.windows(2).any(|w| w[1] >= w[0]) {
            return Err(Error::param(
                "levels",
                format!(
                    "{:?}: at most {MAX_LEVELS} factors, strictly decreasing (coarse first, \
                     e.g. [4, 2, 1])",
                    self.levels
                ),
            ));
        }
        for (name, d) in detectors {
            for &f in &self.levels {
                if d.cols % f != 0 || d.rows % f != 0 || d.cols / f < 3 || d.rows / f < 3 {
                    return Err(Error::param(
                        "levels",
                        format!(
                            "{name}: a {}x{} X-ray cannot be downsampled by {f}",
                            d.cols, d.rows
                        ),
                    ));
                }
            }
        }
        if !self.initial_step.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(Error::param("initial-step", "must be finite and > 0"));
        }
        let [lo, hi] = TOLERANCE_RANGE;
        if !(lo..=hi).contains(&self.sd_tolerance) {
            return Err(Error::param(
                "tolerance",
                format!("{:e}: must lie between {lo:e} and {hi}", self.sd_tolerance),
            ));
        }
        if self.max_iters == 0 {
            return Err(Error::param("max-iters", "must be >= 1"));
        }
        if self.max_drrs == Some(0) {
            return Err(Error::param("max_drrs", "must be >= 1"));
        }
        Ok(())
    }
}

/// Factors 4, 2, 1 where the image divides by them and keeps at least 32 pixels a side.
pub fn default_levels(cols: u32, rows: u32) -> Vec<u32> {
    [4, 2]
        .into_iter()
        .filter(|&f| cols % f == 0 && rows % f == 0 && cols.min(rows) / f >= 32)
        .chain([1])
        .collect()
}

/// What one level did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LevelReport {
    pub factor: u32,
    pub cols: u32,
    pub rows: u32,
    pub iterations: u64,
    pub drrs: u64,
    pub similarity: f64,
    pub converged: bool,
    /// Why the solver stopped.
    pub stopped: String,
    /// Evaluations whose pose was clamped onto a projector's space.
    pub clamped: u64,
    pub seconds: f64,
    /// The best pose at the end of the level.
    pub pose: [f64; 6],
}

/// One view's part of the result.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ViewReport {
    pub name: String,
    pub projector: String,
    /// The similarity of this view at the result pose (finest level).
    pub similarity: f64,
    /// The result pose in this view's beam frame.
    pub pose_in_view: [f64; 6],
}

/// The result of a registration (`lfdrr register`'s `result.json`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct Outcome {
    /// rx, ry, rz (deg), tx, ty, tz (mm) in the first view's beam frame, as `--pose`.
    pub pose: [f64; 6],
    pub similarity: f64,
    pub measure: Measure,
    /// Whether the finest level converged (the simplex's costs agree within the tolerance).
    pub converged: bool,
    pub iterations: u64,
    /// DRRs rendered, all views and levels.
    pub drrs: u64,
    /// Whether the solver stopped on its DRR budget (`max_drrs`) before the last level ended.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub budget_spent: bool,
    pub seconds: f64,
    /// The start the solver used when the one given lay outside a projector's space and was
    /// clamped onto it ([`Options::clamp_start`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_clamped: Option<[f64; 6]>,
    pub views: Vec<ViewReport>,
    pub levels: Vec<LevelReport>,
}

/// Pose as the solver's parameter vector.
fn to_x(p: &Pose) -> Vec<f64> {
    p.to_array().to_vec()
}

fn to_pose(x: &[f64]) -> Pose {
    Pose::new([x[0], x[1], x[2]], [x[3], x[4], x[5]])
}

/// The geometry of a level: `f` times fewer pixels of `f` times the pitch (same coverage and
/// principal point; the coarse pixel centre is the mean of its fine pixels' centres).
fn level_geometry(geo: &BeamGeometry, f: u32) -> BeamGeometry {
    let d = geo.detector;
    BeamGeometry {
        detector: Detector {
            cols: d.cols / f,
            rows: d.rows / f,
            pitch_mm: [d.pitch_mm[0] * f as f64, d.pitch_mm[1] * f as f64],
            principal_offset_mm: d.principal_offset_mm,
        },
        ..*geo
    }
}

/// One view at one level.
struct LevelView<'v, 'a> {
    view: &'v View<'a>,
    geo: BeamGeometry,
    target: Target,
    gpu_target: Option<GpuTarget>,
}

/// The scorer of one level: renders and scores batches of poses over every view.
struct Level<'v, 'a> {
    views: Vec<LevelView<'v, 'a>>,
    gpu: Option<Gpu<'a>>,
    drrs: u64,
    clamped: u64,
    /// DRRs this level may render (what the run's budget has left).
    budget: Option<u64>,
    cancel: Cancel,
}

/// The name of the [`Error::OverLimit`] a level's scorer returns when the DRR budget is spent
/// (caught by [`nelder_mead`], which ends the level with its best pose).
const BUDGET: &str = "max_drrs";

impl<'v, 'a> Level<'v, 'a> {
    fn new(
        views: &'v [View<'a>],
        factor: u32,
        measure: Measure,
        gpu: Option<Gpu<'a>>,
    ) -> Result<Self> {
        Self::within(views, factor, measure, gpu, None, Cancel::default())
    }

    /// A level that renders at most `budget` DRRs and checks `cancel` before each submission.
    fn within(
        views: &'v [View<'a>],
        factor: u32,
        measure: Measure,
        gpu: Option<Gpu<'a>>,
        budget: Option<u64>,
        cancel: Cancel,
    ) -> Result<Self> {
        let mut out = Vec::new();
        for v in views {
            let d = v.geometry.detector;
            let geo = level_geometry(&v.geometry, factor);
            let px = xray::downsample(&v.xray.pixels, d.cols, d.rows, factor);
            let mask = v
                .mask
                .as_ref()
                .map(|m| xray::downsample_mask(m, d.cols, d.rows, factor));
            let target = Target::new(
                &px,
                mask.as_deref(),
                geo.detector.cols,
                geo.detector.rows,
                measure,
            )
            .map_err(|e| Error::param("xray", format!("{}: {e}", v.name)))?;
            let gpu_target = gpu.map(|g| GpuTarget::upload(g.device, target.clone()));
            out.push(LevelView {
                view: v,
                geo,
                target,
                gpu_target,
            });
        }
        Ok(Level {
            views: out,
            gpu,
            drrs: 0,
            clamped: 0,
            budget,
            cancel,
        })
    }

    /// Whether every view's projector serves `pose`: `Ok(false)` for a pose outside a space.
    fn serves(&self, pose: &Pose) -> Result<bool> {
        for lv in &self.views {
            match lv
                .view
                .projector
                .check(&lv.geo, &pose_in_view(pose, &lv.view.view_from_reference))
            {
                Ok(()) => {}
                Err(Error::OutsideSpace(_)) => return Ok(false),
                Err(e) => return Err(e),
            }
        }
        Ok(true)
    }

    /// `pose`, or where the segment from `anchor` (served) towards it leaves the spaces.
    fn clamp(&mut self, anchor: &Pose, pose: &Pose) -> Result<Pose> {
        if self.serves(pose)? {
            return Ok(*pose);
        }
        self.clamped += 1;
        let level = &*self;
        last_along(anchor, pose, |p| level.serves(p))
    }

    /// Per pose (already served), the similarity of each view.
    fn score(&mut self, poses: &[Pose]) -> Result<Vec<Vec<f64>>> {
        if let Some(between) = self.gpu.and_then(|g| g.between) {
            between();
        }
        self.cancel.check("the registration")?;
        let wanted = (poses.len() * self.views.len()) as u64;
        if let Some(left) = self.budget {
            if self.drrs + wanted > left {
                return Err(Error::OverLimit {
                    name: BUDGET,
                    reason: format!("{left} DRRs spent"),
                });
            }
        }
        let mut per_view = Vec::with_capacity(self.views.len());
        for lv in &self.views {
            let in_view: Vec<Pose> = poses
                .iter()
                .map(|p| pose_in_view(p, &lv.view.view_from_reference))
                .collect();
            let p = lv.view.projector;
            let on_device = match (self.gpu, &lv.gpu_target) {
                (Some(g), Some(t)) => p
                    .project_on_device(&lv.geo, &in_view)?
                    .map(|buf| -> Result<Vec<f64>> {
                        g.similarity
                            .moments(g.device, g.queue, t, &buf, in_view.len())?
                            .iter()
                            .map(|m| lv.target.score(m))
                            .collect()
                    })
                    .transpose()?,
                _ => None,
            };
            let scores = match on_device {
                Some(s) => s,
                None => score_cpu(&lv.target, &p.project(&lv.geo, &in_view)?)?,
            };
            self.drrs += poses.len() as u64;
            per_view.push(scores);
        }
        Ok((0..poses.len())
            .map(|i| per_view.iter().map(|v| v[i]).collect())
            .collect())
    }
}

/// `init` where every view's projector serves it; else, with `clamp`, the last pose on the
/// segment from the identity towards it whose first simplex (`step`) the spaces hold (where
/// it leaves them, if the identity's simplex does not fit); else the refusal, naming the view
/// and the bound.
fn served_start(level: &mut Level, init: Pose, clamp: bool, step: [f64; 2]) -> Result<Pose> {
    let mut refusal = None;
    for lv in &level.views {
        let p = pose_in_view(&init, &lv.view.view_from_reference);
        match lv.view.projector.check(&lv.geo, &p) {
            Ok(()) => {}
            Err(Error::OutsideSpace(why)) => {
                refusal.get_or_insert(Error::OutsideSpace(format!(
                    "the initial pose {init} ({}): {why}",
                    lv.view.name
                )));
            }
            Err(e) => return Err(e),
        }
    }
    match refusal {
        None => Ok(init),
        Some(e) if !clamp || !level.serves(&Pose::IDENTITY)? => Err(e),
        Some(_) if !fits(level, &Pose::IDENTITY, step)? => level.clamp(&Pose::IDENTITY, &init),
        Some(_) => {
            // The last pose along the segment whose first simplex fits too: a start on the
            // bound would see its simplex clamped back onto itself, and stop there.
            level.clamped += 1;
            let level = &*level;
            last_along(&Pose::IDENTITY, &init, |p| fits(level, p, step))
        }
    }
}

/// The last pose on the segment from `anchor` (where `ok` holds) towards `pose` where `ok`
/// holds, by bisection of the segment's parameter (40 halvings).
fn last_along(anchor: &Pose, pose: &Pose, ok: impl Fn(&Pose) -> Result<bool>) -> Result<Pose> {
    let (a, b) = (to_x(anchor), to_x(pose));
    let at = |t: f64| {
        to_pose(
            &a.iter()
                .zip(&b)
                .map(|(a, b)| a + t * (b - a))
                .collect::<Vec<_>>(),
        )
    };
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if ok(&at(mid))? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(at(lo))
}

/// Whether every view serves `pose` and the first simplex about it (`step`: deg, mm).
fn fits(level: &Level, pose: &Pose, [sr, st]: [f64; 2]) -> Result<bool> {
    let x0 = to_x(pose);
    for i in 0..7 {
        let mut x = x0.clone();
        if i > 0 {
            x[i - 1] += if i <= 3 { sr } else { st };
        }
        if !level.serves(&to_pose(&x))? {
            return Ok(false);
        }
    }
    Ok(true)
}

fn joint(scores: &[f64]) -> f64 {
    scores.iter().sum::<f64>() / scores.len() as f64
}

/// The cost function the solver sees: `1 - joint similarity` of the clamped pose, cached.
struct Cost<'l, 'v, 'a> {
    level: RefCell<&'l mut Level<'v, 'a>>,
    anchor: Pose,
    cache: &'l RefCell<HashMap<[u64; 6], f64>>,
}

fn key(x: &[f64]) -> [u64; 6] {
    std::array::from_fn(|i| x[i].to_bits())
}

fn is_budget(e: &Error) -> bool {
    matches!(e, Error::OverLimit { name, .. } if *name == BUDGET)
}

impl CostFunction for Cost<'_, '_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Self::Param) -> std::result::Result<f64, argmin::core::Error> {
        if let Some(c) = self.cache.borrow().get(&key(x)) {
            return Ok(*c);
        }
        let mut level = self.level.borrow_mut();
        let pose = level.clamp(&self.anchor, &to_pose(x))?;
        let s = level.score(&[pose])?;
        let c = 1.0 - joint(&s[0]);
        self.cache.borrow_mut().insert(key(x), c);
        Ok(c)
    }
}

/// The best pose a level evaluated before its budget was spent (clamped as it was scored).
fn budget_best(
    level: &mut Level,
    start: Pose,
    cache: &HashMap<[u64; 6], f64>,
) -> Result<(Pose, f64, u64, TerminationReason)> {
    let (bits, cost) = cache
        .iter()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .expect("the initial simplex is cached");
    let x: Vec<f64> = bits.iter().map(|b| f64::from_bits(*b)).collect();
    let pose = level.clamp(&start, &to_pose(&x))?;
    let why = TerminationReason::SolverExit(BUDGET_SPENT.into());
    Ok((pose, *cost, cache.len() as u64, why))
}

/// Why a level stopped on the DRR budget (its report's `stopped`).
const BUDGET_SPENT: &str = "the DRR budget (max_drrs) was spent";

/// Nelder-Mead restarts per level at most.
const MAX_RESTARTS: usize = 6;

/// One Nelder-Mead run from `start` with a simplex of `step` (deg, mm) on `level`: the best
/// pose (clamped), its cost, the iterations and why the solver stopped.
fn nelder_mead(
    level: &mut Level,
    start: Pose,
    [sr, st]: [f64; 2],
    opts: &Options,
) -> Result<(Pose, f64, u64, TerminationReason)> {
    let x0 = to_x(&start);
    let mut simplex = vec![x0.clone()];
    for i in 0..6 {
        let mut x = x0.clone();
        x[i] += if i < 3 { sr } else { st };
        simplex.push(x);
    }
    // The initial simplex in one submission per view (clamped), cached for the solver.
    let clamped: Vec<Pose> = simplex
        .iter()
        .map(|x| level.clamp(&start, &to_pose(x)))
        .collect::<Result<_>>()?;
    let first = level.score(&clamped)?;
    let cache: RefCell<HashMap<[u64; 6], f64>> = RefCell::new(
        simplex
            .iter()
            .zip(&first)
            .map(|(x, s)| (key(x), 1.0 - joint(s)))
            .collect(),
    );
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(opts.sd_tolerance)
        .map_err(|e| Error::param("sd-tolerance", e.to_string()))?;
    let cost = Cost {
        level: RefCell::new(&mut *level),
        anchor: start,
        cache: &cache,
    };
    let run = Executor::new(cost, solver)
        .configure(|s| s.max_iters(opts.max_iters))
        .run()
        .map_err(|e| match e.downcast::<Error>() {
            Ok(e) => e,
            Err(e) => Error::param("registration", e.to_string()),
        });
    let res = match run {
        Err(e) if is_budget(&e) => return budget_best(level, start, &cache.into_inner()),
        r => r?,
    };
    let state = res.state();
    let x = state
        .get_best_param()
        .cloned()
        .expect("Nelder-Mead keeps a best vertex");
    let iters = state.get_iter();
    let stopped = match state.get_termination_status() {
        TerminationStatus::Terminated(r) => r.clone(),
        TerminationStatus::NotTerminated => TerminationReason::SolverExit("running".into()),
    };
    let best_cost = state.get_best_cost();
    drop(res);
    let pose = level.clamp(&start, &to_pose(&x))?;
    Ok((pose, best_cost, iters, stopped))
}

/// Nelder-Mead on `level` from `start`. It stops when its simplex's costs agree, which a
/// simplex lying along a flat valley (depth, for one view) does early: restarted from the best
/// vertex with a fresh simplex until a restart gains less than the tolerance (at most
/// `MAX_RESTARTS` runs). The best pose, its cost, the iterations and why the last run stopped.
fn with_restarts(
    level: &mut Level,
    start: Pose,
    step: [f64; 2],
    opts: &Options,
) -> Result<(Pose, f64, u64, TerminationReason)> {
    let (mut best, mut iters, mut best_cost) = (start, 0, f64::INFINITY);
    let mut stopped = TerminationReason::SolverExit("not run".into());
    for _ in 0..MAX_RESTARTS {
        let (pose, cost, n, why) = nelder_mead(level, best, step, opts)?;
        iters += n;
        let gain = best_cost - cost;
        if cost < best_cost {
            best = pose;
            best_cost = cost;
        }
        stopped = why;
        if stopped != TerminationReason::SolverConverged || gain < opts.sd_tolerance {
            break;
        }
    }
    Ok((best, best_cost, iters, stopped))
}

/// Each view's similarity at the result `best`, at full resolution: the scores, the views'
/// reports and the DRRs it took.
fn at_result(
    gpu: Option<Gpu>,
    views: &[View],
    best: &Pose,
    measure: Measure,
) -> Result<(Vec<f64>, Vec<ViewReport>, u64)> {
    let mut last = Level::new(views, 1, measure, gpu)?;
    let per_view = last.score(&[*best])?.remove(0);
    let reports = views
        .iter()
        .zip(&per_view)
        .map(|(v, &s)| ViewReport {
            name: v.name.clone(),
            projector: v.projector.name(),
            similarity: s,
            pose_in_view: pose_in_view(best, &v.view_from_reference).to_array(),
        })
        .collect();
    Ok((per_view, reports, last.drrs))
}

/// Registers `views` starting from `init` (in the first view's beam frame); `progress` is told
/// about each level as it ends. A run that ends without converging returns its result with
/// `converged: false` (the caller decides what that means).
pub fn register(
    gpu: Option<Gpu>,
    views: &[View],
    init: Pose,
    opts: &Options,
    progress: &mut dyn FnMut(&LevelReport),
) -> Result<Outcome> {
    let t0 = Instant::now();
    init.validate()?;
    if views.is_empty() {
        return Err(Error::param("xray", "no view to register"));
    }
    opts.check(
        views
            .iter()
            .map(|v| (v.name.as_str(), &v.geometry.detector)),
    )?;
    let mut best = init;
    let mut reports = Vec::new();
    let (mut iterations, mut drrs) = (0, 0);
    let mut budget_spent = false;
    let mut start_clamped = None;
    // A level needs its initial simplex (7 poses) at least.
    let simplex_drrs = 7 * views.len() as u64;
    for (li, &factor) in opts.levels.iter().enumerate() {
        let t = Instant::now();
        let budget = opts.max_drrs.map(|b| b.saturating_sub(drrs));
        if budget.is_some_and(|b| b < simplex_drrs) {
            budget_spent = true;
            break;
        }
        let cancel = opts.cancel.clone();
        let mut level = Level::within(views, factor, opts.measure, gpu, budget, cancel)?;
        if li == 0 {
            best = served_start(&mut level, init, opts.clamp_start, opts.initial_step)?;
            if best != init {
                tracing::info!("the initial pose {init} lies outside the space: clamped to {best}");
                start_clamped = Some(best.to_array());
            }
        }
        let scale = 0.5f64.powi(li as i32);
        let step = [opts.initial_step[0] * scale, opts.initial_step[1] * scale];
        let (pose, best_cost, iters, stopped) = with_restarts(&mut level, best, step, opts)?;
        best = pose;
        budget_spent = stopped.text() == BUDGET_SPENT;
        let converged = stopped == TerminationReason::SolverConverged;
        let report = LevelReport {
            factor,
            cols: level.views[0].geo.detector.cols,
            rows: level.views[0].geo.detector.rows,
            iterations: iters,
            drrs: level.drrs,
            similarity: 1.0 - best_cost,
            converged,
            stopped: stopped.text().to_string(),
            clamped: level.clamped,
            seconds: t.elapsed().as_secs_f64(),
            pose: best.to_array(),
        };
        iterations += iters;
        drrs += level.drrs;
        progress(&report);
        reports.push(report);
        if budget_spent {
            break;
        }
    }
    let (per_view, view_reports, last_drrs) = at_result(gpu, views, &best, opts.measure)?;
    drrs += last_drrs;
    Ok(Outcome {
        start_clamped,
        pose: best.to_array(),
        similarity: joint(&per_view),
        measure: opts.measure,
        converged: !budget_spent && reports.last().is_some_and(|r| r.converged),
        iterations,
        drrs,
        budget_spent,
        seconds: t0.elapsed().as_secs_f64(),
        views: view_reports,
        levels: reports,
    })
}

/// The 9 points of a cube of side `side_mm` about the isocenter (its 8 corners and its
/// centre, beam frame), where the mean target registration error is measured.
pub fn mtre_points(side_mm: f64) -> Vec<DVec3> {
    let h = side_mm * 0.5;
    // Corner `i`'s coordinate along the axis of `bit` (1: x, 2: y, 4: z).
    let at = |i: u32, bit: u32| if i & bit == 0 { -h } else { h };
    std::iter::once(DVec3::ZERO)
        .chain((0..8).map(|i| DVec3::new(at(i, 1), at(i, 2), at(i, 4))))
        .collect()
}
