//! lfdrr: digitally reconstructed radiographs (DRRs) for 2D/3D registration, rendered on the GPU
//! through wgpu: exactly (CPU Siddon), by ray-marching a CT texture, or from a baked light field
//! (two-plane 2PP or direction-and-point DPP, stored as Zarr).
//!
//! Layout (arrows point one way): `geometry`, `physics` <- `volume` <- `render` <- `lightfield`
//! <- `request`. This crate is the core: no HTTP, async runtime, command line or terminal. The
//! HTTP service (`crates/lfdrr-service`), the `lfdrr` binary (`crates/lfdrr-cli`) and the Python
//! package (`python/`) are front ends over it.
//! - `geometry`: beam frame, poses, detectors, projection spaces (pure f64 math);
//!   `physics`: HU to attenuation, output quantities.
//! - `volume`: the CT volume and its readers (NIfTI, MetaImage, DICOM) and phantoms.
//! - `render`: the exact CPU reference and the GPU ray-march.
//! - `lightfield`: layouts, planners, bakers, the Zarr store and the light-field renderers.
//! - `register`: 2D/3D registration of X-rays on DRRs of any projector (similarity measures on
//!   the GPU and their CPU twins, Nelder-Mead coarse to fine).
//! - `request`: the one request model of the CLI, Python and the service (geometry, renders,
//!   fallbacks, limits): every check a request needs, with one message per refusal.
//! - `clinical`: radiotherapy DICOM: beams from an RT Plan, DRRs as RT Images (on `geometry`,
//!   `volume::dicom` and `output`).
//! - `dataset`: the store of a DRR dataset (many CTs x many poses, Zarr v3, resumable).
//! - `cancel`: stopping long work from another thread or at a deadline.
//! - `gpu` is a leaf used by `render` and `lightfield` (library code borrows the device, never
//!   creates one); `output` (EXR / NPY / PNG writers) and `metrics` (image agreement measures) are
//!   leaves used by the front ends; `error` is shared by all.
//!
//! See `docs/DESIGN.md` for the frames and units.

pub mod cancel;
pub mod clinical;
pub mod dataset;
pub mod error;
pub mod experiment;
pub mod geometry;
pub mod gpu;
pub mod lightfield;
pub mod metrics;
pub mod output;
pub mod physics;
pub mod register;
pub mod render;
pub mod request;
pub mod volume;

pub use error::{Error, Result};

/// Names each variant of a field-less enum by the word every front end uses: `ALL`, `name()`
/// and `Display`; with a parameter name also `FromStr`, refusing any other word as that
/// parameter ([`request::one_of`]).
#[macro_export]
macro_rules! words {
    ($t:ident { $($v:ident => $w:literal),+ $(,)? }) => {
        impl $t {
            /// Every variant, in the order of their words.
            pub const ALL: [$t; [$($w),+].len()] = [$($t::$v),+];

            /// The word every front end uses.
            pub fn name(self) -> &'static str {
                match self {
                    $($t::$v => $w),+
                }
            }
        }

        $crate::display_by_name!($t);
    };
    ($t:ident as $param:literal { $($v:ident => $w:literal),+ $(,)? }) => {
        $crate::words!($t { $($v => $w),+ });

        impl std::str::FromStr for $t {
            type Err = $crate::Error;
            fn from_str(s: &str) -> $crate::Result<Self> {
                $crate::request::one_of($param, s, &$t::ALL, $t::name)
            }
        }
    };
}

/// `Display` for a type that spells itself by its `name()` (the word every front end uses).
#[macro_export]
macro_rules! display_by_name {
    ($t:ty) => {
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}
