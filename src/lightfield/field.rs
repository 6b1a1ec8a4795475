//! A baked light field as a whole, for every parameterization: the metadata pinned in its store
//! (the shared [`CommonMeta`]: parameterization, space, frame, sample type, the CT it was baked
//! from, how it was baked; and the layout's own attributes: its config and lattice), loading it
//! back with every check that keeps a wrong field from being rendered silently ([`Field`]), and
//! a field of any parameterization ([`AnyField`], the one place that lists them).

use std::path::Path;

use glam::{DMat4, DVec3};
use serde::{Deserialize, Serialize};

use super::layout::{hull, DppLayout, Layout, Slab2ppLayout, Window};
use super::plan::{sample_lines, summarize_eps1};
use super::samples::SampleData;
use super::store::{self, SampleType};
use crate::error::{Error, Result};
use crate::geometry::space::{Line, ProjectionSpace};
use crate::geometry::{BeamGeometry, Detector, Frame};
use crate::gpu::shaders::Sampling;
use crate::render::raymarch::TexelFormat;
use crate::volume::Volume;

/// What identifies the CT a field was baked from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CtMeta {
    pub content_hash: String,
    /// [`crate::physics::HuCalibration::digest`] of the calibration the field was baked under;
    /// absent (and not written) for the default, `water`, so such stores read as before.
    #[serde(default = "water", skip_serializing_if = "is_water")]
    pub hu_calibration: String,
    pub dims: [usize; 3],
    pub spacing_mm: [f64; 3],
    /// Column-major 4x4.
    pub world_from_voxel: [f64; 16],
}

fn water() -> String {
    "water".into()
}

fn is_water(digest: &str) -> bool {
    digest == "water"
}

impl CtMeta {
    /// The 8 corners (LPS mm) of the CT's voxel box ([`crate::volume::box_corners_mm`]).
    pub fn box_corners_mm(&self) -> [DVec3; 8] {
        crate::volume::box_corners_mm(self.dims, &DMat4::from_cols_array(&self.world_from_voxel))
    }

    /// Of a volume.
    pub fn of(vol: &Volume) -> Self {
        CtMeta {
            content_hash: vol.content_hash(),
            hu_calibration: vol.calibration.digest(),
            dims: vol.dims,
            spacing_mm: vol.spacing_mm,
            world_from_voxel: vol.world_from_voxel.to_cols_array(),
        }
    }
}

/// How the samples were made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BakeMeta {
    pub step_vox: f32,
    pub sampling: String,
    pub texels: String,
}

/// The attributes every light field has, whatever its parameterization.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommonMeta {
    /// `"2pp"`, `"dpp"` or `"dpp-equal-area"`.
    pub parameterization: String,
    pub space: ProjectionSpace,
    pub frame: Frame,
    pub total_samples: u64,
    pub sample_type: String,
    /// mm per u16 step (1 for float types).
    pub scale: f32,
    pub ct: CtMeta,
    pub bake: BakeMeta,
    /// [`Layout::MATH_VERSION`] of the layout that baked it (checked on open).
    pub layout_math_version: u32,
    /// A field of two materials: its store holds a second channel, the bone part's path
    /// lengths, after the whole density's. Absent (and not written) for a field of one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub materials: Option<MaterialsMeta>,
}

/// What the second channel of a two-material field holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaterialsMeta {
    /// The channels in store order: `["total", "bone"]` (the whole density's path length, as a
    /// one-material field holds it, then the bone part's; the water part is their difference).
    pub channels: Vec<String>,
    /// [`crate::physics::BoneFraction::digest`] of the curve the bone part was split by.
    pub bone_fraction: String,
}

impl MaterialsMeta {
    /// The channels of a field of `vol` (under its bone fraction).
    pub fn of(vol: &Volume) -> Self {
        MaterialsMeta {
            channels: vec!["total".into(), "bone".into()],
            bone_fraction: vol.bone_fraction.digest(),
        }
    }

    /// Store channels per lattice sample.
    pub fn channel_count(m: &Option<MaterialsMeta>) -> u64 {
        m.as_ref().map_or(1, |m| m.channels.len() as u64)
    }
}

/// Everything a field depends on, stored as the Zarr group's attributes: the shared part and
/// the layout's own (`S` = [`Layout::Stored`]), flattened into one JSON object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldMeta<S> {
    #[serde(flatten)]
    pub common: CommonMeta,
    #[serde(flatten)]
    pub layout: S,
}

impl CommonMeta {
    /// What `lfdrr info --lf` prints of a field: one line per aspect.
    pub fn summary_lines(&self) -> Vec<String> {
        let sp = &self.space;
        let materials = match &self.materials {
            None => "water-equivalent path length (one material: the water model only)".into(),
            Some(m) => format!(
                "{} (two materials: water and bone; bone fraction {}): the water model, --energy and --spectrum",
                m.channels.join(", "),
                m.bone_fraction
            ),
        };
        vec![
            format!("parameterization: {}", self.parameterization),
            format!(
                "space: field {:?} mm, d_si {} mm, pd_max {:?} mm, tau {} deg",
                sp.field_mm, sp.d_si_mm, sp.pd_max_mm, sp.tau_deg
            ),
            format!(
                "frame: gantry {} deg, isocenter {:?} mm (LPS)",
                self.frame.gantry_deg, self.frame.isocenter_mm
            ),
            format!(
                "samples: {} per channel, {} (scale {})",
                self.total_samples, self.sample_type, self.scale
            ),
            format!("channels: {materials}"),
            format!(
                "CT: content hash {}, {:?} voxels of {:?} mm, HU calibration {}",
                self.ct.content_hash, self.ct.dims, self.ct.spacing_mm, self.ct.hu_calibration
            ),
            format!(
                "bake: step {} voxels, {} sampling, {} texels; layout math version {}",
                self.bake.step_vox, self.bake.sampling, self.bake.texels, self.layout_math_version
            ),
        ]
    }

    /// The beam geometry of a render of this field: the field's frame (gantry, isocenter) and
    /// source distance, `detector` at `sid_mm` from the source. The CLI's `render --lf` and the
    /// service both build their geometry here, so that both render the same rays.
    pub fn render_geometry(&self, detector: Detector, sid_mm: f64) -> Result<BeamGeometry> {
        let geo = BeamGeometry {
            sad_mm: self.space.d_si_mm,
            sid_mm,
            gantry_deg: self.frame.gantry_deg,
            isocenter_mm: DVec3::from_array(self.frame.isocenter_mm),
            detector,
        };
        geo.validate()?;
        Ok(geo)
    }
}

impl BakeMeta {
    /// How a bake samples the CT.
    pub fn new(step_vox: f32, sampling: Sampling, texels: TexelFormat) -> Self {
        BakeMeta {
            step_vox,
            sampling: format!("{sampling:?}").to_lowercase(),
            texels: texels.name().into(),
        }
    }
}

impl<S> FieldMeta<S> {
    /// The metadata of a bake of `layout`.
    pub fn of<L: Layout<Stored = S>>(
        layout: &L,
        frame: &Frame,
        ct: CtMeta,
        bake: BakeMeta,
        sample_type: SampleType,
        scale: f32,
    ) -> Self {
        FieldMeta {
            common: CommonMeta {
                parameterization: L::parameterization_of(layout.config()).into(),
                space: *layout.space(),
                frame: *frame,
                total_samples: layout.total_samples(),
                sample_type: sample_type.name().into(),
                scale,
                ct,
                bake,
                layout_math_version: L::MATH_VERSION,
                materials: None,
            },
            layout: layout.stored(),
        }
    }
}

/// Reads the shared attributes of a field of any kind (fast); refuses an unknown
/// parameterization.
pub fn read_common_meta(path: &Path) -> Result<CommonMeta> {
    common_of(path, store::read_attributes(path)?)
}

fn common_of(path: &Path, attrs: serde_json::Value) -> Result<CommonMeta> {
    let meta: CommonMeta = serde_json::from_value(attrs)
        .map_err(|e| Error::format(path, format!("light-field attributes: {e}")))?;
    if let Err(e) = meta
        .parameterization
        .parse::<crate::lightfield::parameterization::Parameterization>()
    {
        return Err(Error::format(path, e.to_string()));
    }
    Ok(meta)
}

fn meta_of<L: Layout>(path: &Path, attrs: serde_json::Value) -> Result<FieldMeta<L::Stored>> {
    let p = attrs
        .get("parameterization")
        .and_then(|v| v.as_str())
        .unwrap_or("(none)");
    if !L::accepts(p) {
        return Err(Error::format(
            path,
            format!("parameterization `{p}` is not a {} light field", L::KIND),
        ));
    }
    serde_json::from_value(attrs)
        .map_err(|e| Error::format(path, format!("{} light-field attributes: {e}", L::KIND)))
}

/// Checks that a render request fits a field: the same frame and source distance, a detector
/// whose pixel rays stay inside the field `fd`, a pose inside the space. Errors name the bound.
pub fn check_request(
    meta: &CommonMeta,
    geo: &BeamGeometry,
    pose: &crate::geometry::Pose,
) -> Result<()> {
    check_request_in(&meta.space, &meta.frame, geo, pose)
}

/// [`check_request`] for a field of any parameterization: only its space and frame matter.
pub fn check_request_in(
    sp: &ProjectionSpace,
    frame: &Frame,
    geo: &BeamGeometry,
    pose: &crate::geometry::Pose,
) -> Result<()> {
    if (geo.sad_mm - sp.d_si_mm).abs() > 1e-6 {
        return Err(Error::OutsideSpace(format!(
            "SAD {} mm differs from the field's d_si {} mm",
            geo.sad_mm, sp.d_si_mm
        )));
    }
    if !frame.matches(geo) {
        return Err(Error::OutsideSpace(format!(
            "gantry {} deg / isocenter {:?} mm differ from the field's frame (gantry {} deg, isocenter {:?} mm)",
            geo.gantry_deg,
            geo.isocenter_mm.to_array(),
            frame.gantry_deg,
            frame.isocenter_mm
        )));
    }
    // Pixel centres projected to the isocenter plane must lie in the field rectangle.
    let (p00, cs, rs) = geo.detector_grid_in_beam();
    let mag = geo.sad_mm / geo.sid_mm;
    let d = &geo.detector;
    for (r, c) in [
        (0.0, 0.0),
        (0.0, d.cols as f64 - 1.0),
        (d.rows as f64 - 1.0, 0.0),
        (d.rows as f64 - 1.0, d.cols as f64 - 1.0),
    ] {
        let p = (p00 + cs * c + rs * r) * mag;
        for a in 0..2 {
            let half = sp.field_mm[a] * 0.5;
            if p[a].abs() > half + 1e-9 {
                return Err(Error::OutsideSpace(format!(
                    "detector pixel ({r}, {c}) looks through {:.3} mm at the isocenter along {}, beyond the field's +-{half} mm",
                    p[a],
                    ["x", "y"][a]
                )));
            }
        }
    }
    sp.check_pose(pose).map_err(|v| Error::OutsideSpace(v.0))
}

/// Refuses a field baked from another CT than `ct` (when given), or under another HU
/// calibration.
pub fn check_ct(path: &Path, baked: &CtMeta, ct: Option<&Volume>) -> Result<()> {
    ct_mismatch(baked, ct).map_or(Ok(()), |why| Err(Error::format(path, why)))
}

/// Refuses a CT (when given) whose bone-fraction curve is not the one a two-material field was
/// split by: its ray-march fallback would split the density otherwise.
fn check_bone_fraction(
    path: &Path,
    materials: &Option<MaterialsMeta>,
    ct: Option<&Volume>,
) -> Result<()> {
    let (Some(m), Some(vol)) = (materials, ct) else {
        return Ok(());
    };
    let digest = vol.bone_fraction.digest();
    if digest == m.bone_fraction {
        return Ok(());
    }
    Err(Error::format(
        path,
        format!(
            "baked with bone fraction {}, but the CT given is split by {digest} ({}): give the \
             CT with the bone-fraction curve of the bake",
            m.bone_fraction, vol.bone_fraction.table.name
        ),
    ))
}

/// Why `ct` (when given) is not the CT, or not under the HU calibration, that the field of
/// `baked` was baked from.
pub fn ct_mismatch(baked: &CtMeta, ct: Option<&Volume>) -> Option<String> {
    let ct = ct?;
    let hash = ct.content_hash();
    if hash != baked.content_hash {
        return Some(format!(
            "baked from a CT with content hash {}, but the CT given hashes to {hash}: \
             re-bake the field for this CT",
            baked.content_hash
        ));
    }
    let digest = ct.calibration.digest();
    (digest != baked.hu_calibration).then(|| {
        format!(
            "baked under HU calibration {}, but the CT given is calibrated {digest} ({}): give \
             the table the field was baked with (--hu-table), or re-bake",
            baked.hu_calibration,
            ct.calibration.name()
        )
    })
}

/// The windows of a stored field, checked: in increasing offset order, inside
/// `total_samples`, with lattice origins that fit the GPU's i32 (their number is checked
/// against the lattice by [`Layout::from_stored`]).
pub fn decode_windows(
    path: &Path,
    stored: &store::StoredField,
    total_samples: u64,
) -> Result<Vec<Window>> {
    let mut windows = Vec::with_capacity(stored.windows.len());
    let mut prev_end = 0u64;
    for (n, w) in stored.windows.iter().enumerate() {
        let [offset, u0, v0, nu, nv] = *w;
        // Checked: a crafted table's `nu * nv` can overflow i64.
        let end = nu.checked_mul(nv).and_then(|n| offset.checked_add(n));
        let ok = offset >= 0
            && (offset as u64) >= prev_end
            && end.is_some_and(|e| e as u64 <= total_samples)
            && u32::try_from(nu).is_ok()
            && u32::try_from(nv).is_ok()
            && i32::try_from(u0).is_ok()
            && i32::try_from(v0).is_ok();
        if !ok {
            return Err(Error::format(
                path,
                format!("window {n} is malformed: {w:?}"),
            ));
        }
        let win = Window {
            offset: offset as u64,
            u0: u0 as i32,
            v0: v0 as i32,
            nu: nu as u32,
            nv: nv as u32,
        };
        prev_end = win.offset + win.len();
        windows.push(win);
    }
    Ok(windows)
}

/// The samples of a stored field, checked against the attributes' sample type and count: the
/// whole density's channel, and a two-material field's bone channel.
pub fn decode_samples(
    path: &Path,
    stored: &store::StoredField,
    common: &CommonMeta,
) -> Result<(SampleData, Option<SampleData>)> {
    let lattice = common.total_samples;
    if let Some(m) = &common.materials {
        if m.channels != ["total", "bone"] {
            return Err(Error::format(
                path,
                format!(
                    "material channels {:?}: this lfdrr reads [\"total\", \"bone\"]",
                    m.channels
                ),
            ));
        }
    }
    let channels = MaterialsMeta::channel_count(&common.materials);
    let total_samples = lattice * channels;
    if stored.sample_type.name() != common.sample_type {
        return Err(Error::format(
            path,
            "sample type differs between attributes and array",
        ));
    }
    let samples = SampleData::from_le_bytes(stored.sample_type, &stored.samples, common.scale);
    if samples.len() as u64 != total_samples {
        return Err(Error::format(
            path,
            format!("{} samples stored, {total_samples} expected", samples.len()),
        ));
    }
    if channels == 1 {
        return Ok((samples, None));
    }
    let (total, bone) = samples.split_at(lattice as usize);
    Ok((total, Some(bone)))
}

/// A loaded field of layout `L`: metadata, layout and samples, ready to upload or render on
/// the CPU.
#[derive(Clone, Debug)]
pub struct Field<L: Layout> {
    pub meta: FieldMeta<L::Stored>,
    pub layout: L,
    /// The whole density's path lengths (mm), one per lattice sample.
    pub samples: SampleData,
    /// A two-material field's bone-part path lengths (mm·g/cm³), on the same lattice.
    pub bone: Option<SampleData>,
    pub bytes_on_disk: u64,
}

/// A loaded 2PP field.
pub type Field2pp = Field<Slab2ppLayout>;
/// A loaded DPP field (either direction grid).
pub type FieldDpp = Field<DppLayout>;

impl<L: Layout> Field<L> {
    /// Opens a field; with `ct`, refuses it unless it was baked from that exact CT. The layout's
    /// lattice is recomputed from the stored space and config and must match the stored one.
    pub fn open(path: &Path, ct: Option<&Volume>) -> Result<Self> {
        Self::open_with(path, store::read_attributes(path)?, ct)
    }

    fn open_with(path: &Path, attrs: serde_json::Value, ct: Option<&Volume>) -> Result<Self> {
        let meta = meta_of::<L>(path, attrs)?;
        if meta.common.layout_math_version != L::MATH_VERSION {
            return Err(Error::format(
                path.join("zarr.json"),
                format!(
                    "layout_math_version {}: this lfdrr's {} math is version {}; re-bake the \
                     field with this lfdrr",
                    meta.common.layout_math_version,
                    L::KIND,
                    L::MATH_VERSION
                ),
            ));
        }
        check_ct(path, &meta.common.ct, ct)?;
        check_bone_fraction(path, &meta.common.materials, ct)?;
        let stored = store::open(path)?;
        let total = meta.common.total_samples;
        let windows = decode_windows(path, &stored, total)?;
        let (samples, bone) = decode_samples(path, &stored, &meta.common)?;
        let layout =
            L::from_stored(&meta.common.space, &meta.layout, windows, total).map_err(|e| {
                Error::format(path, format!("{} layout of the attributes: {e}", L::KIND))
            })?;
        let p = L::parameterization_of(layout.config());
        if meta.common.parameterization != p {
            return Err(Error::format(
                path,
                format!(
                    "parameterization `{}` disagrees with its config (`{p}`)",
                    meta.common.parameterization
                ),
            ));
        }
        check_windows_recomputed(path, &layout)?;
        Ok(Field {
            meta,
            layout,
            samples,
            bone,
            bytes_on_disk: stored.bytes_on_disk,
        })
    }

    /// Its bone channel as a field of its own (the same lattice and metadata, one material),
    /// taken out of this one; `None` for a one-material field.
    pub fn take_bone_channel(&mut self) -> Option<Self> {
        let bone = self.bone.take()?;
        let mut meta = self.meta.clone();
        meta.common.materials = None;
        Some(Field {
            meta,
            layout: self.layout.clone(),
            samples: bone,
            bone: None,
            bytes_on_disk: 0,
        })
    }

    /// The same field with other samples (e.g. a f32 bake quantized to f16), of one material
    /// (a bone channel is dropped).
    pub fn with_samples(&self, samples: SampleData) -> Result<Self> {
        if samples.len() as u64 != self.layout.total_samples() {
            return Err(Error::param(
                "samples",
                format!(
                    "{} samples for a layout of {}",
                    samples.len(),
                    self.layout.total_samples()
                ),
            ));
        }
        let mut meta = self.meta.clone();
        meta.common.sample_type = samples.sample_type().name().into();
        meta.common.scale = samples.scale();
        meta.common.materials = None;
        Ok(Field {
            meta,
            layout: self.layout.clone(),
            samples,
            bone: None,
            bytes_on_disk: self.bytes_on_disk,
        })
    }
}

/// Refuses a stored layout whose windows are not the ones its own space and config give: an
/// attribute edited after the bake (a step, a plane, the space) would otherwise render wrong
/// samples silently, or fail later as a coverage error.
fn check_windows_recomputed<L: Layout>(path: &Path, stored: &L) -> Result<()> {
    let mismatch = |what: String| {
        Error::format(
            path,
            format!(
                "{what}: the stored windows are not the layout of the stored `space` and \
                 `config` attributes ({} {:?}); were they edited? re-bake the field",
                L::KIND,
                stored.config()
            ),
        )
    };
    let computed = L::new(stored.space(), *stored.config())
        .map_err(|e| mismatch(format!("its config does not give a layout ({e})")))?;
    if computed.total_samples() != stored.total_samples() {
        return Err(mismatch(format!(
            "{} samples stored, {} computed",
            stored.total_samples(),
            computed.total_samples()
        )));
    }
    if let Some((n, (a, b))) = stored
        .windows()
        .iter()
        .zip(computed.windows())
        .enumerate()
        .find(|(_, (a, b))| a != b)
    {
        return Err(mismatch(format!(
            "window {n} stored as {a:?}, computed as {b:?}"
        )));
    }
    Ok(())
}

/// A loaded field of any parameterization: the one place that lists them.
#[derive(Clone, Debug)]
pub enum AnyField {
    TwoPlane(Field2pp),
    Dpp(FieldDpp),
}

/// Runs `$body` with `$f` bound to the typed field inside an [`AnyField`].
#[macro_export]
macro_rules! with_field {
    ($any:expr, $f:ident => $body:expr) => {
        match $any {
            $crate::lightfield::field::AnyField::TwoPlane($f) => $body,
            $crate::lightfield::field::AnyField::Dpp($f) => $body,
        }
    };
}

impl AnyField {
    /// Opens the field at `path` as the kind its `parameterization` attribute names; with `ct`,
    /// refuses it unless it was baked from that exact CT.
    pub fn open(path: &Path, ct: Option<&Volume>) -> Result<Self> {
        let attrs = store::read_attributes(path)?;
        let common = common_of(path, attrs.clone())?;
        if DppLayout::accepts(&common.parameterization) {
            Ok(AnyField::Dpp(Field::open_with(path, attrs, ct)?))
        } else {
            Ok(AnyField::TwoPlane(Field::open_with(path, attrs, ct)?))
        }
    }

    /// The attributes every parameterization shares.
    pub fn common(&self) -> &CommonMeta {
        with_field!(self, f => &f.meta.common)
    }

    /// The layout's own attributes, as stored (JSON).
    pub fn layout_attributes(&self) -> serde_json::Value {
        with_field!(self, f => serde_json::to_value(f.meta.layout).expect("serializes"))
    }

    /// The flat sample array.
    pub fn samples(&self) -> &SampleData {
        with_field!(self, f => &f.samples)
    }

    /// Length of the flat sample array (page padding included).
    pub fn total_samples(&self) -> u64 {
        with_field!(self, f => f.layout.total_samples())
    }

    /// Its bone channel as a field of its own, taken out of this one
    /// ([`Field::take_bone_channel`]).
    pub fn take_bone_channel(&mut self) -> Option<AnyField> {
        match self {
            AnyField::TwoPlane(f) => f.take_bone_channel().map(AnyField::TwoPlane),
            AnyField::Dpp(f) => f.take_bone_channel().map(AnyField::Dpp),
        }
    }

    /// Size of the store's files.
    pub fn bytes_on_disk(&self) -> u64 {
        with_field!(self, f => f.bytes_on_disk)
    }

    /// The layout's eps1 (mm²) of a beam-frame line inside `z_range`.
    pub fn eps1(&self, line: &Line, z_range: [f64; 2]) -> f64 {
        match self {
            AnyField::TwoPlane(f) => Slab2ppLayout::eps1(f.layout.config(), line, z_range),
            AnyField::Dpp(f) => DppLayout::eps1(f.layout.config(), line, z_range),
        }
    }
}

impl From<Field2pp> for AnyField {
    fn from(f: Field2pp) -> Self {
        AnyField::TwoPlane(f)
    }
}

impl From<FieldDpp> for AnyField {
    fn from(f: FieldDpp) -> Self {
        AnyField::Dpp(f)
    }
}

/// Rays of the eps1 estimate of a field (tens of milliseconds).
pub const EPS1_RAYS: usize = 20_000;

/// The z_b extent (beam frame, mm) of the CT's voxel box, from the metadata the field pins, so
/// that the estimate needs no CT.
fn ct_z_range(ct: &CtMeta, ct_from_beam: &DMat4) -> [f64; 2] {
    let beam_from_ct = ct_from_beam.inverse();
    hull(
        ct.box_corners_mm()
            .into_iter()
            .map(|p| beam_from_ct.transform_point3(p).z),
    )
}

/// A field's own estimate of its ray-approximation error (the service's `X-Error-Estimate`
/// header, the Python `LightField.info["error_estimate"]`): eps1 (DESIGN §5) over
/// [`EPS1_RAYS`] random valid rays (fixed seed), as the mean and p99 lateral deviation in mm.
/// It measures how far the stored rays lie from the asked ones, not the image error.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Eps1Estimate {
    pub eps1_mean_dev_mm: f64,
    pub eps1_p99_dev_mm: f64,
    pub rays: usize,
}

/// The header's form: `eps1-mean-dev-mm=0.1230; eps1-p99-dev-mm=0.3100; rays=20000`.
impl std::fmt::Display for Eps1Estimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "eps1-mean-dev-mm={:.4}; eps1-p99-dev-mm={:.4}; rays={}",
            self.eps1_mean_dev_mm, self.eps1_p99_dev_mm, self.rays
        )
    }
}

/// [`Eps1Estimate`] of `field`; every parameterization answers it through its layout's eps1.
pub fn eps1_estimate(field: &AnyField) -> Eps1Estimate {
    let meta = field.common();
    let z = ct_z_range(&meta.ct, &meta.frame.ct_from_beam());
    let lines = sample_lines(&meta.space, EPS1_RAYS, 0x5e21_1ce5);
    let s = summarize_eps1(lines.iter().map(|l| field.eps1(l, z)).collect(), z);
    Eps1Estimate {
        eps1_mean_dev_mm: s.mean_dev_mm,
        eps1_p99_dev_mm: s.p99_dev_mm,
        rays: s.n,
    }
}
