//! The one thread that talks to the GPU. wgpu calls block (submit, map, poll), so they stay off
//! the async runtime: handlers put jobs on a bounded queue (`try_send`; full means 503) and await
//! a oneshot answer. The worker takes whatever is queued, groups the jobs that ask the same field
//! with the same geometry, and renders each group in one `FieldSession::render` call (one GPU
//! submission), so that many concurrent single-pose requests cost about one batched render.
//! Images are per-pixel independent, so batching does not change a single bit of any answer.
//!
//! Failures are classified here (see [`super::health`]): a GPU wait that timed out is a 500
//! with `cause: gpu-timeout` and stalls the device's health until a submission completes; a lost
//! device answers every later job 503 `device-lost` without touching it; each is counted in
//! `/metrics` (`lfdrr_gpu_failures_total{cause}`), and a batch that failed so is not retried job
//! by job (each retry would wait out the timeout again).

use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::sync::oneshot;

use super::api::ApiError;
use super::health::Health;
use super::metrics::Metrics;
use lfdrr::geometry::{BeamGeometry, Pose};
use lfdrr::lightfield::session::{FieldSession, RenderedBy};
use lfdrr::physics::{Beam, Quantity};
use lfdrr::register::request::{CheckedRegistration, Registration, Resources};
use lfdrr::register::similarity::GpuSimilarity;
use lfdrr::request::Fallback;

/// A render the worker answers.
pub struct Job {
    /// Index into the worker's sessions.
    pub field: usize,
    pub geo: BeamGeometry,
    pub poses: Vec<Pose>,
    pub fallback: Fallback,
    /// A beam through two materials and the quantity it renders: the worker maps the path
    /// lengths, building (or reusing) the field's table for it (such a job renders alone).
    /// `None`: the WEPL, mapped by the route.
    pub beam: Option<(Beam, Quantity)>,
    pub reply: oneshot::Sender<Result<Rendered, ApiError>>,
}

/// A registration the worker runs (between render groups; it serves the renders queued behind
/// it between its evaluations).
pub struct RegisterJob {
    /// Per view, the index of its field's session.
    pub fields: Vec<usize>,
    pub checked: CheckedRegistration,
    pub reply: oneshot::Sender<Result<Registration, ApiError>>,
}

/// What the worker's queue holds.
pub enum Work {
    Render(Job),
    Register(RegisterJob),
}

impl Work {
    fn poses(&self) -> usize {
        match self {
            Work::Render(j) => j.poses.len(),
            Work::Register(_) => 1,
        }
    }

    /// Output pixels (f32 on the device and on the host) the work asks for.
    fn pixels(&self) -> u64 {
        match self {
            Work::Render(j) => j.pixels(),
            Work::Register(_) => 0,
        }
    }
}

impl Job {
    /// Output pixels of the job: poses times the detector's pixels.
    fn pixels(&self) -> u64 {
        self.poses.len() as u64 * self.geo.detector.len() as u64
    }
}

/// A job's answer: WEPL images (mm), concatenated, and how each pose was rendered.
#[derive(Debug)]
pub struct Rendered {
    /// The WEPL (mm), or for a job with a beam its images of the quantity.
    pub images: Vec<f32>,
    pub how: Vec<RenderedBy>,
    /// Wall time of the GPU submission that rendered it (shared with its batch-mates).
    pub gpu_seconds: f64,
    /// Requests in that submission.
    pub batched_with: usize,
    /// Host copies of the images made so far (the readback; a batch's split adds one).
    pub host_copies: u32,
}

/// The device and the sessions (each with its fallback's ray-march step), moved into the worker
/// thread.
pub struct WorkerParts {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub sessions: Vec<Arc<FieldSession>>,
    /// Most poses the worker puts into one submission.
    pub max_submission_poses: usize,
    /// Most output pixels the worker puts into one submission (its device output, staging
    /// copy and host copy are 4 bytes per pixel each): a job larger than that alone is a
    /// submission of its own (each is bounded by the request limits).
    pub max_submission_pixels: u64,
    /// Written on GPU timeouts (stalled) and read before each render (device lost).
    pub health: Arc<Health>,
}

/// The handlers' side of the worker: the queue's sender and the thread to join at shutdown.
pub struct WorkerHandle {
    sender: Mutex<Option<SyncSender<Work>>>,
    thread: Mutex<Option<JoinHandle<()>>>,
    metrics: Arc<Metrics>,
    pub capacity: usize,
}

impl WorkerHandle {
    /// Starts the worker thread with a queue of `capacity` jobs (at least 1).
    pub fn spawn(
        parts: WorkerParts,
        capacity: usize,
        metrics: Arc<Metrics>,
    ) -> std::io::Result<Self> {
        let capacity = capacity.max(1);
        let (tx, rx) = std::sync::mpsc::sync_channel(capacity);
        let m = metrics.clone();
        let thread = std::thread::Builder::new()
            .name("lfdrr-gpu".into())
            .spawn(move || run(parts, rx, &m))?;
        Ok(WorkerHandle {
            sender: Mutex::new(Some(tx)),
            thread: Mutex::new(Some(thread)),
            metrics,
            capacity,
        })
    }

    /// Queues a job without waiting: a full queue or a stopped worker is a 503.
    pub fn submit(&self, job: Job) -> Result<(), ApiError> {
        self.submit_work(Work::Render(job))
    }

    /// Queues a registration without waiting (503 as [`WorkerHandle::submit`]).
    pub fn submit_register(&self, job: RegisterJob) -> Result<(), ApiError> {
        self.submit_work(Work::Register(job))
    }

    fn submit_work(&self, job: Work) -> Result<(), ApiError> {
        let guard = self
            .sender
            .lock()
            .map_err(|_| ApiError::internal("worker queue lock poisoned"))?;
        let Some(tx) = guard.as_ref() else {
            return Err(ApiError::unavailable("the service is shutting down", 1));
        };
        // Count before sending so that the worker's decrement never runs first. The depth
        // counts the registrations the worker has put aside as well: it bounds them too.
        if self.metrics.queue_depth.fetch_add(1, Ordering::SeqCst) >= self.capacity {
            self.metrics.queue_depth.fetch_sub(1, Ordering::SeqCst);
            return Err(self.full());
        }
        match tx.try_send(job) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.metrics.queue_depth.fetch_sub(1, Ordering::SeqCst);
                Err(match e {
                    TrySendError::Full(_) => self.full(),
                    TrySendError::Disconnected(_) => {
                        ApiError::unavailable("the GPU worker has stopped", 1)
                            .with_cause(super::routes::WORKER_STOPPED)
                    }
                })
            }
        }
    }

    fn full(&self) -> ApiError {
        ApiError::unavailable(
            format!(
                "the GPU queue is full ({} jobs waiting): retry shortly",
                self.capacity
            ),
            1,
        )
    }

    /// Whether the worker thread is running (not shut down, not ended).
    pub fn is_running(&self) -> bool {
        self.thread
            .lock()
            .map(|t| t.as_ref().is_some_and(|h| !h.is_finished()))
            .unwrap_or(false)
    }

    /// Closes the queue and waits at most `limit` for the worker to finish what is queued: true
    /// when it did; false when it was still busy (the thread is then left to end with the
    /// process, and dropping the handle no longer waits for it).
    pub fn shutdown_within(&self, limit: Duration) -> bool {
        if let Ok(mut s) = self.sender.lock() {
            s.take();
        }
        let deadline = Instant::now() + limit;
        loop {
            let finished = self
                .thread
                .lock()
                .map(|t| t.as_ref().is_none_or(|h| h.is_finished()))
                .unwrap_or(true);
            if finished {
                self.shutdown();
                return true;
            }
            if Instant::now() >= deadline {
                if let Ok(mut t) = self.thread.lock() {
                    t.take();
                }
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Closes the queue and waits for the worker to finish every job already queued.
    pub fn shutdown(&self) {
        if let Ok(mut s) = self.sender.lock() {
            s.take();
        }
        let thread = self.thread.lock().ok().and_then(|mut t| t.take());
        if let Some(t) = thread {
            if t.join().is_err() {
                tracing::error!("the GPU worker thread panicked");
            }
        }
    }
}

impl Drop for WorkerHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The worker loop: take the next piece of work (a registration put aside first), render what
/// is queued with it by group, then run one registration. A registration serves the renders
/// queued behind it between its evaluations (and puts aside the registrations), sharing the
/// worker's time equally with them: renders wait a few evaluations, not the whole
/// registration, and a flood of renders slows a registration by half at most.
fn run(parts: WorkerParts, rx: Receiver<Work>, metrics: &Metrics) {
    // The similarity pipeline, built at the first registration.
    let mut similarity: Option<GpuSimilarity> = None;
    // Registrations taken off the queue while another ran, in arrival order (still counted in
    // the queue's depth, which bounds them with the queue).
    let waiting: RefCell<VecDeque<RegisterJob>> = RefCell::new(VecDeque::new());
    loop {
        let next = waiting.borrow_mut().pop_front();
        // `recv` fails only once every sender is gone and the queue is empty: queued work is
        // done.
        let first = match next {
            Some(r) => Work::Register(r),
            None => match rx.recv() {
                Ok(w) => w,
                Err(_) => break,
            },
        };
        let jobs = take_queued(first, &parts, &rx, &waiting, metrics);
        render_jobs(&parts, jobs, metrics);
        let next = waiting.borrow_mut().pop_front();
        let Some(r) = next else { continue };
        metrics.queue_depth.fetch_sub(1, Ordering::SeqCst);
        if r.reply.is_closed() {
            metrics.record_abandoned();
            continue;
        }
        // The registration and the renders queued behind it share the worker's time equally:
        // renders are served before an evaluation once the registration has run at least as
        // long as the renders served during it (`credit`: its seconds less theirs).
        let credit = Cell::new(0.0f64);
        let since = Cell::new(Instant::now());
        let between = || {
            credit.set(credit.get() + since.get().elapsed().as_secs_f64());
            if credit.get() >= 0.0 {
                if let Ok(w) = rx.try_recv() {
                    let t = Instant::now();
                    let jobs = take_queued(w, &parts, &rx, &waiting, metrics);
                    render_jobs(&parts, jobs, metrics);
                    credit.set(credit.get() - t.elapsed().as_secs_f64());
                }
            }
            since.set(Instant::now());
        };
        metrics.worker_busy.store(1, Ordering::SeqCst);
        let res = register_once(&parts, metrics, &mut similarity, &r, &between);
        // Its full-resolution buffers are not kept for the renders that follow.
        for s in r.fields.iter().filter_map(|&i| parts.sessions.get(i)) {
            s.release_buffers();
        }
        if let Some(s) = &similarity {
            s.release_buffers();
        }
        metrics.worker_busy.store(0, Ordering::SeqCst);
        if res
            .as_ref()
            .is_err_and(|e| e.cause == Some(super::api::CANCELLED))
        {
            metrics.record_abandoned();
        }
        let _ = r.reply.send(res);
    }
    tracing::info!("GPU worker: queue closed and drained");
}

/// `first` and what else is queued, up to a submission's worth of poses and pixels (the rest
/// waits its turn, so that queued 2048² requests cannot pile into one giant submission): the
/// renders, taken off the queue's depth; registrations go to `waiting`.
fn take_queued(
    first: Work,
    parts: &WorkerParts,
    rx: &Receiver<Work>,
    waiting: &RefCell<VecDeque<RegisterJob>>,
    metrics: &Metrics,
) -> Vec<Job> {
    let (mut poses, mut pixels) = (first.poses(), first.pixels());
    let mut work = vec![first];
    while poses < parts.max_submission_poses && pixels < parts.max_submission_pixels {
        match rx.try_recv() {
            Ok(j) => {
                poses += j.poses();
                pixels += j.pixels();
                work.push(j);
            }
            Err(_) => break,
        }
    }
    let mut jobs = Vec::new();
    for w in work {
        match w {
            Work::Render(j) => jobs.push(j),
            Work::Register(r) => waiting.borrow_mut().push_back(r),
        }
    }
    metrics.queue_depth.fetch_sub(jobs.len(), Ordering::SeqCst);
    jobs
}

/// Renders `jobs` by group, skipping those whose client gave up.
fn render_jobs(parts: &WorkerParts, jobs: Vec<Job>, metrics: &Metrics) {
    for mut group in group_jobs(
        jobs,
        parts.max_submission_poses,
        parts.max_submission_pixels,
    ) {
        // A client that gave up (its connection dropped, its request timed out) needs no
        // render: checked again before every submission.
        group.retain(|j| {
            let gone = j.reply.is_closed();
            if gone {
                metrics.record_abandoned();
            }
            !gone
        });
        if group.is_empty() {
            continue;
        }
        // Busy already when a registration lends the device between its evaluations.
        let was = metrics.worker_busy.swap(1, Ordering::SeqCst);
        render_group(parts, group, metrics);
        metrics.worker_busy.store(was, Ordering::SeqCst);
    }
}

/// Groups jobs by (field, geometry), in arrival order, each group at most `max_poses` poses and
/// `max_pixels` output pixels (a single job larger than that is a group of its own).
fn group_jobs(jobs: Vec<Job>, max_poses: usize, max_pixels: u64) -> Vec<Vec<Job>> {
    let mut groups: Vec<Vec<Job>> = Vec::new();
    for j in jobs {
        let slot = groups.iter_mut().find(|g| {
            g[0].field == j.field
                && g[0].geo == j.geo
                && g[0].beam.is_none()
                && j.beam.is_none()
                && g.iter().map(|x| x.poses.len()).sum::<usize>() + j.poses.len() <= max_poses
                && g.iter().map(Job::pixels).sum::<u64>() + j.pixels() <= max_pixels
        });
        match slot {
            Some(g) => g.push(j),
            None => groups.push(vec![j]),
        }
    }
    groups
}

/// One submission for a group; if it fails, each job is retried alone so that one bad job
/// cannot fail its batch-mates.
fn render_group(parts: &WorkerParts, group: Vec<Job>, metrics: &Metrics) {
    if group.len() > 1 {
        let poses: Vec<Pose> = group.iter().flat_map(|j| j.poses.iter().copied()).collect();
        // Every job was planned before it was queued: poses that need the ray-march belong to
        // jobs that asked for it, so enabling the fallback for the group changes no plan.
        let fallback = if group.iter().any(|j| j.fallback == Fallback::Raymarch) {
            Fallback::Raymarch
        } else {
            Fallback::Refuse
        };
        let (field, geo) = (group[0].field, group[0].geo);
        match render_once(parts, metrics, field, &geo, &poses, fallback, None) {
            Ok((images, how, secs)) => {
                metrics.record_gpu(secs, poses.len(), group.len());
                let n_px = geo.detector.len();
                let mut at = 0;
                let batched_with = group.len();
                for j in group {
                    let n = j.poses.len();
                    let r = Rendered {
                        images: images[at * n_px..(at + n) * n_px].to_vec(),
                        how: how[at..at + n].to_vec(),
                        gpu_seconds: secs,
                        batched_with,
                        host_copies: 2,
                    };
                    at += n;
                    let _ = j.reply.send(Ok(r));
                }
                return;
            }
            // The device, not a job, failed: every job gets the answer (a retry would wait out
            // the timeout again, or touch a lost device).
            Err(e) if matches!(e.cause, Some(DEVICE_LOST | GPU_TIMEOUT)) => {
                tracing::warn!(
                    "batched render of {} jobs failed: {}",
                    group.len(),
                    e.message
                );
                for j in group {
                    let _ = j.reply.send(Err(e.clone()));
                }
                return;
            }
            Err(e) => tracing::warn!(
                "batched render of {} jobs failed ({}); retrying each alone",
                group.len(),
                e.message
            ),
        }
    }
    for j in group {
        if let Some(res) = render_job(parts, metrics, &j) {
            let _ = j.reply.send(res);
        }
    }
}

/// One job alone, in submissions of at most the worker's poses and pixels each; `None` when
/// its request went away between two of them (the rest is not rendered).
fn render_job(
    parts: &WorkerParts,
    metrics: &Metrics,
    j: &Job,
) -> Option<Result<Rendered, ApiError>> {
    let per_pose = j.geo.detector.len() as u64;
    let by_pixels = (parts.max_submission_pixels / per_pose.max(1)).max(1) as usize;
    let chunk = parts.max_submission_poses.min(by_pixels).max(1);
    let chunks: Vec<&[Pose]> = j.poses.chunks(chunk).collect();
    let mut done = Rendered {
        images: Vec::new(),
        how: Vec::new(),
        gpu_seconds: 0.0,
        batched_with: 1,
        host_copies: if chunks.len() > 1 { 2 } else { 1 },
    };
    for (i, poses) in chunks.iter().enumerate() {
        if i > 0 && j.reply.is_closed() {
            metrics.record_abandoned();
            return None;
        }
        match render_once(
            parts,
            metrics,
            j.field,
            &j.geo,
            poses,
            j.fallback,
            j.beam.as_ref(),
        ) {
            Ok((images, how, secs)) => {
                metrics.record_gpu(secs, poses.len(), 1);
                if chunks.len() == 1 {
                    done.images = images;
                } else {
                    done.images.extend_from_slice(&images);
                }
                done.how.extend(how);
                done.gpu_seconds += secs;
            }
            Err(e) => return Some(Err(e)),
        }
    }
    Some(Ok(done))
}

/// The `cause` of a 503 for a lost device.
pub const DEVICE_LOST: &str = "device-lost";
/// The `cause` of a 500 for a GPU wait that timed out.
pub const GPU_TIMEOUT: &str = "gpu-timeout";
/// The `cause` of a 500 for a panic inside a GPU render or registration.
pub const GPU_PANIC: &str = "gpu-panic";

/// The answer to every job once the device is lost.
fn device_lost(why: &str) -> ApiError {
    ApiError::unavailable(
        format!("the GPU device was lost ({why}): this service cannot render until restarted"),
        30,
    )
    .with_cause(DEVICE_LOST)
}

/// The answer to a failed render or registration, counted by cause; a timeout stalls the
/// device's health. `e` is `None` for a panic.
fn failure(parts: &WorkerParts, metrics: &Metrics, e: Option<&lfdrr::Error>) -> ApiError {
    // A lost device reports itself through its callback, which a poll runs.
    let _ = parts.device.poll(wgpu::PollType::Poll);
    if let Some(why) = parts.health.device_lost() {
        metrics.record_gpu_failure("device_lost");
        return device_lost(&why);
    }
    match e {
        None => {
            metrics.record_gpu_failure("panic");
            ApiError::internal("a GPU render or registration panicked; see the service log")
                .with_cause(GPU_PANIC)
        }
        Some(e @ lfdrr::Error::GpuTimeout(_)) => {
            parts.health.set_stalled(true);
            metrics.record_gpu_failure("timeout");
            ApiError::internal(e.to_string()).with_cause(GPU_TIMEOUT)
        }
        Some(e @ lfdrr::Error::Gpu(_)) => {
            metrics.record_gpu_failure("other");
            ApiError::from_lib(e)
        }
        Some(e) => ApiError::from_lib(e),
    }
}

type RenderOut = (Vec<f32>, Vec<RenderedBy>, f64);

/// One submission of `poses`: the WEPL, or with `beam` its images of the quantity.
fn render_once(
    parts: &WorkerParts,
    metrics: &Metrics,
    field: usize,
    geo: &BeamGeometry,
    poses: &[Pose],
    fallback: Fallback,
    beam: Option<&(Beam, Quantity)>,
) -> Result<RenderOut, ApiError> {
    let Some(session) = parts.sessions.get(field) else {
        return Err(ApiError::internal(format!("no session {field}")));
    };
    if let Some(why) = parts.health.device_lost() {
        metrics.record_gpu_failure("device_lost");
        return Err(device_lost(&why));
    }
    let t = Instant::now();
    // A panic inside a render (a driver or library bug) answers these jobs with 500 and leaves
    // the worker serving the next ones.
    let (device, queue) = (&parts.device, &parts.queue);
    let out = std::panic::catch_unwind(AssertUnwindSafe(|| match beam {
        Some((b, q)) => {
            let map = session.beam_map(b);
            session.render_beam(device, queue, geo, poses, fallback, &map, *q)
        }
        None => session.render(device, queue, geo, poses, fallback),
    }));
    let secs = t.elapsed().as_secs_f64();
    match out {
        Ok(Ok((images, how))) => {
            parts.health.set_stalled(false);
            Ok((images, how, secs))
        }
        Ok(Err(e)) => Err(failure(parts, metrics, Some(&e))),
        Err(_) => Err(failure(parts, metrics, None)),
    }
}

/// Runs one registration on the worker's device (a panic answers 500 and spares the worker).
fn register_once(
    parts: &WorkerParts,
    metrics: &Metrics,
    similarity: &mut Option<GpuSimilarity>,
    r: &RegisterJob,
    between: &dyn Fn(),
) -> Result<Registration, ApiError> {
    let (device, queue) = (&parts.device, &parts.queue);
    if let Some(why) = parts.health.device_lost() {
        metrics.record_gpu_failure("device_lost");
        return Err(device_lost(&why));
    }
    if similarity.is_none() {
        *similarity =
            Some(GpuSimilarity::new(device).map_err(|e| failure(parts, metrics, Some(&e)))?);
    }
    let sim = similarity.as_ref().expect("built above");
    let out = std::panic::catch_unwind(AssertUnwindSafe(|| -> lfdrr::Result<Registration> {
        let sessions = r
            .fields
            .iter()
            .map(|&i| {
                parts
                    .sessions
                    .get(i)
                    .map(|s| s.as_ref())
                    .ok_or_else(|| lfdrr::Error::param("field", format!("no session {i}")))
            })
            .collect::<lfdrr::Result<Vec<&FieldSession>>>()?;
        let on = Resources {
            gpu: Some((device, queue)),
            similarity: Some(sim),
            sessions: &sessions,
            ct: None,
            between: Some(between),
            ..Resources::default()
        };
        r.checked.run(on, &mut |_| {})
    }));
    match out {
        Ok(Ok(o)) => {
            parts.health.set_stalled(false);
            Ok(o)
        }
        Ok(Err(e)) => Err(failure(parts, metrics, Some(&e))),
        Err(_) => Err(failure(parts, metrics, None)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lfdrr::geometry::Detector;

    fn job(side: u32, poses: usize) -> Job {
        let mut geo = BeamGeometry::reference(glam::DVec3::ZERO);
        geo.detector = Detector::from_field(side, side, [200.0, 200.0], 1000.0, 1600.0).unwrap();
        Job {
            field: 0,
            geo,
            poses: vec![Pose::IDENTITY; poses],
            fallback: Fallback::Refuse,
            beam: None,
            reply: oneshot::channel().0,
        }
    }

    #[test]
    fn a_submission_is_bounded_by_pixels_as_well_as_poses() {
        // 256 queued 2048² requests of one pose: by poses alone one submission of 4 GiB.
        let jobs: Vec<Job> = (0..256).map(|_| job(2048, 1)).collect();
        let per = 2048u64 * 2048;
        let groups = group_jobs(jobs, 256, 16 * per);
        assert_eq!(groups.len(), 16);
        assert!(groups.iter().all(|g| g.len() == 16));
        // Small requests still batch by poses.
        let jobs: Vec<Job> = (0..10).map(|_| job(64, 4)).collect();
        let groups = group_jobs(jobs, 16, 16 * per);
        assert_eq!(
            groups.iter().map(Vec::len).collect::<Vec<_>>(),
            vec![4, 4, 2]
        );
        // A job larger than the bound alone is a group of its own.
        let groups = group_jobs(vec![job(2048, 20), job(2048, 1)], 256, 16 * per);
        assert_eq!(groups.len(), 2);
    }
}
