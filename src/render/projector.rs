//! One interface for every way lfdrr renders a DRR (RTK's forward-projector family): the exact
//! CPU renderer, the GPU ray-march, a light field of any parameterization
//! (`lightfield::session::FieldSession`), and [`WithFallback`], which renders what one cannot
//! with the other. Geometry objects stay apart from projectors, and each projector borrows its
//! long-lived parts (pipelines, uploaded volumes, resident fields): building one is free.

use crate::error::Result;
use crate::geometry::{BeamGeometry, Pose};
use crate::render::exact::ExactRenderer;
use crate::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume};

/// A DRR renderer: water-equivalent path length images (mm) of a CT at patient poses.
pub trait Projector {
    /// For tables and logs, e.g. `exact (CPU f64 Siddon)`.
    fn name(&self) -> String;

    /// Whether this projector serves `pose` under `geo`: an [`Error::OutsideSpace`] naming the
    /// bound when not (the exact renderer and the ray-march serve every pose).
    ///
    /// [`Error::OutsideSpace`]: crate::Error::OutsideSpace
    fn check(&self, _geo: &BeamGeometry, _pose: &Pose) -> Result<()> {
        Ok(())
    }

    /// The WEPL (mm) images of `poses` under `geo`, concatenated, each row-major with row 0 at
    /// the top; in as few submissions as the device allows.
    fn project(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<f32>>;

    /// The same images left on the GPU, in one submission: a buffer holding them one after the
    /// other (valid until this projector's next render), for a reduction that reads them in place
    /// (the registration's similarity). `None` where this projector renders on the host, or
    /// where the images need more than one dispatch: call [`Projector::project`] then. Pixels
    /// are not checked for NaN here; the consumer must (the similarity counts them).
    fn project_on_device(
        &self,
        _geo: &BeamGeometry,
        _poses: &[Pose],
    ) -> Result<Option<wgpu::Buffer>> {
        Ok(None)
    }
}

impl Projector for ExactRenderer {
    fn name(&self) -> String {
        "exact (CPU f64 Siddon)".into()
    }

    fn project(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<f32>> {
        Ok(poses
            .iter()
            .flat_map(|p| self.render(&geo.ray_fan(p)))
            .collect())
    }
}

/// The GPU ray-march of an uploaded CT as a [`Projector`].
#[derive(Clone, Copy)]
pub struct Raymarch<'a> {
    pub device: &'a wgpu::Device,
    pub queue: &'a wgpu::Queue,
    pub march: &'a GpuRaymarcher,
    pub volume: &'a GpuVolume,
    /// Largest step along a ray, voxels.
    pub step_vox: f32,
}

impl<'a> Raymarch<'a> {
    /// The ray-march of `volume` by `march` at steps of at most `step_vox` voxels.
    pub fn new(
        device: &'a wgpu::Device,
        queue: &'a wgpu::Queue,
        march: &'a GpuRaymarcher,
        volume: &'a GpuVolume,
        step_vox: f32,
    ) -> Self {
        Raymarch {
            device,
            queue,
            march,
            volume,
            step_vox,
        }
    }

    /// The fans of `poses` in the volume's voxel frame, and the detector's size.
    fn fans(&self, geo: &BeamGeometry, poses: &[Pose]) -> (Vec<FanParams>, [u32; 2]) {
        let fans = (poses.iter())
            .map(|p| FanParams::new(&self.volume.voxel_from_world, &geo.ray_fan(p)))
            .collect();
        (fans, [geo.detector.cols, geo.detector.rows])
    }
}

impl Projector for Raymarch<'_> {
    fn name(&self) -> String {
        format!(
            "ray-march ({}, {} trilinear, h = {} vox)",
            self.volume.format.name(),
            format!("{:?}", self.march.sampling).to_lowercase(),
            self.step_vox
        )
    }

    fn project_on_device(
        &self,
        geo: &BeamGeometry,
        poses: &[Pose],
    ) -> Result<Option<wgpu::Buffer>> {
        let (fans, size) = self.fans(geo, poses);
        let (m, step) = (self.march, self.step_vox);
        m.render(self.device, self.queue, self.volume, &fans, size, step)
    }

    fn project(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<f32>> {
        let (fans, size) = self.fans(geo, poses);
        let (m, step) = (self.march, self.step_vox);
        m.render(self.device, self.queue, self.volume, &fans, size, step)
    }
}

/// `primary` where it serves the pose, `fallback` elsewhere (e.g. a light field, ray-marched
/// outside its projection space). Each group is rendered in one call.
pub struct WithFallback<P, F> {
    pub primary: P,
    pub fallback: F,
}

impl<P: Projector, F: Projector> WithFallback<P, F> {
    /// The images of `poses`, and per pose whether the fallback rendered it. A pose that
    /// neither serves is refused with the primary's reason.
    pub fn project_marked(
        &self,
        geo: &BeamGeometry,
        poses: &[Pose],
    ) -> Result<(Vec<f32>, Vec<bool>)> {
        let mut fell_back = Vec::with_capacity(poses.len());
        for (i, p) in poses.iter().enumerate() {
            match self.primary.check(geo, p) {
                Ok(()) => fell_back.push(false),
                Err(crate::Error::OutsideSpace(why)) => {
                    self.fallback.check(geo, p)?;
                    tracing::debug!("pose {i}: {why}; {}", self.fallback.name());
                    fell_back.push(true);
                }
                Err(e) => return Err(e),
            }
        }
        let n_px = geo.detector.len();
        let mut images = vec![0.0f32; n_px * poses.len()];
        for (by_fallback, projector) in [
            (false, &self.primary as &dyn Projector),
            (true, &self.fallback as &dyn Projector),
        ] {
            let idx: Vec<usize> = (0..poses.len())
                .filter(|&i| fell_back[i] == by_fallback)
                .collect();
            if idx.is_empty() {
                continue;
            }
            let group: Vec<Pose> = idx.iter().map(|&i| poses[i]).collect();
            let out = projector.project(geo, &group)?;
            for (n, &i) in idx.iter().enumerate() {
                images[i * n_px..(i + 1) * n_px].copy_from_slice(&out[n * n_px..(n + 1) * n_px]);
            }
        }
        Ok((images, fell_back))
    }
}

impl<P: Projector, F: Projector> Projector for WithFallback<P, F> {
    fn name(&self) -> String {
        format!("{} (else {})", self.primary.name(), self.fallback.name())
    }

    fn check(&self, geo: &BeamGeometry, pose: &Pose) -> Result<()> {
        match self.primary.check(geo, pose) {
            Err(crate::Error::OutsideSpace(_)) => self.fallback.check(geo, pose),
            other => other,
        }
    }

    fn project(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<f32>> {
        Ok(self.project_marked(geo, poses)?.0)
    }

    /// On the device when one projector serves every pose; `None` for a mixed batch.
    fn project_on_device(
        &self,
        geo: &BeamGeometry,
        poses: &[Pose],
    ) -> Result<Option<wgpu::Buffer>> {
        let mut primary = 0;
        for p in poses {
            match self.primary.check(geo, p) {
                Ok(()) => primary += 1,
                Err(crate::Error::OutsideSpace(_)) => self.fallback.check(geo, p)?,
                Err(e) => return Err(e),
            }
        }
        if primary == poses.len() {
            self.primary.project_on_device(geo, poses)
        } else if primary == 0 {
            self.fallback.project_on_device(geo, poses)
        } else {
            Ok(None)
        }
    }
}
