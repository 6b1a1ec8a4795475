//! The parameterizations as a value, and the one place that plans and bakes any of them.
//!
//! [`Parameterization`] is the list every front end, the store and the reports use (its
//! `FromStr` / `Display` spelling is the store's `parameterization` attribute). [`PlannedLayout`]
//! is a planned layout of any of them: [`PlannedLayout::plan`] runs that parameterization's
//! planner under a budget, [`PlannedLayout::bake`] bakes it. Adding a parameterization adds a
//! variant to both; callers that run generic code on the layout itself (the bench, the
//! view-dependence experiment) match on [`PlannedLayout`] and gain an arm.

use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::bake::{self, BakeCt, BakeOptions, BakeReport, BakeStep, GpuBaker};
use super::layout::{DirGrid, DppConfig, DppLayout, Layout, Slab2ppConfig, Slab2ppLayout};
use super::plan::{
    format_candidates, format_dpp_candidates, plan_2pp, plan_dpp, DppPlanOptions, PlanOptions,
};
use crate::geometry::space::ProjectionSpace;
use crate::geometry::Frame;
use crate::gpu::shaders::Sampling;
use crate::volume::Volume;
use crate::{Error, Result};

/// A light-field parameterization.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Parameterization {
    /// Bounded two-plane light slab (st- and uv-planes perpendicular to the beam axis).
    #[serde(rename = "2pp")]
    TwoPlane,
    /// Direction-and-point: spherical directions (pole perpendicular to the beam axis), one
    /// plane P.
    #[serde(rename = "dpp")]
    Dpp,
    /// Direction-and-point with equal-area directions (s = cos θ uniform).
    #[serde(rename = "dpp-equal-area")]
    DppEqualArea,
}

impl Parameterization {
    /// Every parameterization this code plans, bakes and renders.
    pub const ALL: [Parameterization; 3] = [
        Parameterization::TwoPlane,
        Parameterization::Dpp,
        Parameterization::DppEqualArea,
    ];

    /// The spelling of the CLI, Python, the service and the store: `2pp`, `dpp`,
    /// `dpp-equal-area`.
    pub fn name(self) -> &'static str {
        match self {
            Parameterization::TwoPlane => "2pp",
            Parameterization::Dpp => DirGrid::Spherical.parameterization(),
            Parameterization::DppEqualArea => DirGrid::EqualArea.parameterization(),
        }
    }

    /// The label of reports and tables: `2PP`, `DPP`, `DPP equal-area`.
    pub fn label(self) -> &'static str {
        match self {
            Parameterization::TwoPlane => "2PP",
            Parameterization::Dpp => "DPP",
            Parameterization::DppEqualArea => "DPP equal-area",
        }
    }

    /// The DPP's direction grid (`None` for the 2PP).
    pub fn grid(self) -> Option<DirGrid> {
        match self {
            Parameterization::TwoPlane => None,
            Parameterization::Dpp => Some(DirGrid::Spherical),
            Parameterization::DppEqualArea => Some(DirGrid::EqualArea),
        }
    }
}

crate::display_by_name!(Parameterization);

impl FromStr for Parameterization {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        crate::request::one_of("parameterization", s, &Parameterization::ALL, Self::name)
    }
}

/// A planned layout of any parameterization.
#[derive(Clone, Debug)]
pub enum PlannedLayout {
    TwoPlane(Slab2ppLayout),
    Dpp(DppLayout),
}

/// What [`PlannedLayout::plan`] chose, and the planner's table of what it tried.
#[derive(Clone, Debug)]
pub struct Plan {
    pub layout: PlannedLayout,
    /// The best candidates (at most 8 rows), as `lfdrr plan` prints them.
    pub candidates: String,
    /// How many candidates the planner scored.
    pub count: usize,
}

impl PlannedLayout {
    /// The layout `param`'s planner finds best (least eps1) for `space` under `budget` bytes of
    /// samples of `sample_bytes` each, for a CT spanning `z_range` mm along the beam axis.
    pub fn plan(
        param: Parameterization,
        space: &ProjectionSpace,
        z_range: [f64; 2],
        budget: u64,
        sample_bytes: u64,
    ) -> Result<Plan> {
        Ok(match param.grid() {
            None => {
                let c = plan_2pp(
                    space,
                    z_range,
                    budget,
                    sample_bytes,
                    &PlanOptions::default(),
                )?;
                Plan {
                    layout: PlannedLayout::TwoPlane(Slab2ppLayout::new(space, c[0].config)?),
                    candidates: format_candidates(&c, z_range, 8),
                    count: c.len(),
                }
            }
            Some(grid) => {
                let opts = DppPlanOptions::default();
                let c = plan_dpp(space, grid, z_range, budget, sample_bytes, &opts)?;
                Plan {
                    layout: PlannedLayout::Dpp(DppLayout::new(space, c[0].config)?),
                    candidates: format_dpp_candidates(&c, 8),
                    count: c.len(),
                }
            }
        })
    }

    /// Its configuration as the reports write it: the 2PP's plane positions and steps, the
    /// DPP's directional and positional steps.
    pub fn summary(&self) -> String {
        match self {
            PlannedLayout::TwoPlane(l) => summary_2pp(l.config()),
            PlannedLayout::Dpp(l) => summary_dpp(l.config()),
        }
    }

    /// Its projection space.
    pub fn space(&self) -> &ProjectionSpace {
        match self {
            PlannedLayout::TwoPlane(l) => l.space(),
            PlannedLayout::Dpp(l) => l.space(),
        }
    }

    /// Its finest lattice step, mm (what the bake's automatic step follows).
    pub fn finest_step_mm(&self) -> f64 {
        match self {
            PlannedLayout::TwoPlane(l) => Slab2ppLayout::finest_step_mm(l.config()),
            PlannedLayout::Dpp(l) => DppLayout::finest_step_mm(l.config()),
        }
    }

    /// The bake's ray-march step (voxels) that `step` asks for on `vol` in `frame`.
    pub fn step_vox(&self, step: BakeStep, vol: &Volume, frame: &Frame) -> f32 {
        match self {
            PlannedLayout::TwoPlane(l) => step.voxels(l, vol, frame),
            PlannedLayout::Dpp(l) => step.voxels(l, vol, frame),
        }
    }

    /// Bakes it from `ct` into the store at `out` (the CT texture sampled as `sampling` asks).
    pub fn bake(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        sampling: Sampling,
        ct: &BakeCt,
        out: &Path,
        opts: &BakeOptions,
    ) -> Result<BakeReport> {
        let (d, q) = (device, queue);
        match self {
            PlannedLayout::TwoPlane(l) => {
                bake::bake(d, q, &GpuBaker::new(d, sampling)?, ct, l, out, opts)
            }
            PlannedLayout::Dpp(l) => {
                bake::bake(d, q, &GpuBaker::new(d, sampling)?, ct, l, out, opts)
            }
        }
    }
}

/// A 2PP configuration as the reports write it: plane positions and steps.
pub fn summary_2pp(c: &Slab2ppConfig) -> String {
    format!(
        "z_st {:+.0} / z_uv {:+.0} mm, st {:.2} / uv {:.2} mm",
        c.z_st_mm, c.z_uv_mm, c.st_step_mm, c.uv_step_mm
    )
}

/// A DPP configuration as the reports write it: directional and positional steps.
pub fn summary_dpp(c: &DppConfig) -> String {
    format!(
        "directions {:.3} deg, positions {:.3} mm",
        c.dir_step_deg, c.pos_step_mm
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_parameterization_round_trips_its_name() {
        for p in Parameterization::ALL {
            assert_eq!(p.name().parse::<Parameterization>().unwrap(), p);
            assert_eq!(p.to_string(), p.name());
            let json = serde_json::to_string(&p).unwrap();
            assert_eq!(json, format!("\"{}\"", p.name()));
            assert_eq!(p.grid().map_or("2pp", DirGrid::parameterization), p.name());
        }
        let e = "3pp".parse::<Parameterization>().unwrap_err().to_string();
        assert_eq!(
            e,
            "invalid parameter `parameterization`: `3pp` is not 2pp, dpp or dpp-equal-area"
        );
    }
}
