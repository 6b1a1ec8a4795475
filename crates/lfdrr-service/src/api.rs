//! The wire types of the HTTP API (`docs/openapi.json` is their contract) and the checks that
//! turn a request body into a render job or a precise refusal. Unknown keys are refused
//! (`deny_unknown_fields`), every number is checked to be finite, and each refusal carries the
//! HTTP status it maps to and a message naming the offending value.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use lfdrr::cancel::Cancel;
use lfdrr::geometry::{self, BeamGeometry, Pose};
use lfdrr::lightfield::field::CommonMeta;
use lfdrr::physics::{DetectorResponse, Spectrum};
use lfdrr::physics::{Quantity, MU_WATER_DEFAULT};
use lfdrr::register::request::{
    CheckedRegistration, FieldRef, Method, NamedImage, RegisterRequest as LibRegisterRequest,
    XrayInput,
};
use lfdrr::request::{self, CheckedRender, Fallback, GeometrySpec, RenderRequest};

/// `format` of a single DRR.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormatName {
    /// Raw little-endian float32, row-major, row 0 at the top.
    F32,
    /// OpenEXR, one float32 channel `Y`.
    Exr,
    /// 16-bit grey PNG, windowed to the image's min/max (a preview, not the values).
    Png,
    /// NumPy `.npy`, float32, shape `[rows, cols]`.
    Npy,
    /// A DICOM RT Image (16-bit with rescale; the field's beam geometry).
    Dcm,
}

/// `format` of a batch: one contiguous float32 array.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BatchFormatName {
    /// NumPy `.npy`, float32, shape `[n, rows, cols]`.
    #[default]
    Npy,
    /// Raw little-endian float32, `n` images back to back.
    F32,
}

/// `detector`: a flat detector perpendicular to the beam axis (DESIGN §2).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorSpec {
    /// `[cols, rows]`.
    pub pixels: [u32; 2],
    /// Field covered at the isocenter plane, `[x, y]` mm.
    pub field_mm: [f64; 2],
    /// Source-to-detector distance, mm (default 1600).
    pub sid_mm: Option<f64>,
}

impl Default for DetectorSpec {
    /// The reference detector: 512x512 pixels covering 200x200 mm at SID 1600 mm (the CLI's).
    fn default() -> Self {
        DetectorSpec {
            pixels: [geometry::PIXELS_DEFAULT; 2],
            field_mm: [geometry::FIELD_DEFAULT_MM; 2],
            sid_mm: None,
        }
    }
}

/// `POST /v1/drr`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DrrRequest {
    /// A loaded field's name (`GET /v1/fields`).
    pub field: String,
    /// `[rx, ry, rz, tx, ty, tz]`: degrees about the beam axes (x, then y, then z) and mm.
    pub pose: [f64; 6],
    pub quantity: Option<Quantity>,
    /// Linear attenuation of water, 1/mm (default 0.02).
    pub mu_water: Option<f64>,
    pub detector: Option<DetectorSpec>,
    pub format: ImageFormatName,
    pub fallback: Option<Fallback>,
    /// A monoenergetic DRR at this energy, keV (a field of two materials).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub energy_kev: Option<f64>,
    /// A polychromatic DRR of this spectrum (a field of two materials).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spectrum: Option<SpectrumArg>,
    /// How the detector weighs the spectrum's energies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector_response: Option<DetectorResponse>,
}

/// A spectrum in a request: the name of a built-in (`70kvp`, `120kvp`) or of one loaded at
/// start (`lfdrr serve --spectrum FILE.csv`: its file stem), or `[[energy_kev, fluence], ...]`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(untagged)]
pub enum SpectrumArg {
    Name(String),
    Bins(Vec<[f64; 2]>),
}

impl SpectrumArg {
    /// The spectrum it names (the service's own first, then the built-ins) or gives.
    pub fn resolve(&self, loaded: &[Spectrum]) -> lfdrr::Result<Spectrum> {
        match self {
            SpectrumArg::Name(n) => match loaded.iter().find(|s| s.name == *n) {
                Some(s) => Ok(s.clone()),
                None => Spectrum::parse_built_in(n, loaded),
            },
            SpectrumArg::Bins(rows) => {
                let (e, f) = rows.iter().map(|r| (r[0], r[1])).unzip();
                Spectrum::new("inline", e, f)
            }
        }
    }
}

/// `POST /v1/drr/batch`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BatchRequest {
    pub field: String,
    /// Poses, each `[rx, ry, rz, tx, ty, tz]`.
    pub poses: Vec<[f64; 6]>,
    pub quantity: Option<Quantity>,
    pub mu_water: Option<f64>,
    pub detector: Option<DetectorSpec>,
    pub format: Option<BatchFormatName>,
    pub fallback: Option<Fallback>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub energy_kev: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spectrum: Option<SpectrumArg>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector_response: Option<DetectorResponse>,
}

/// The JSON body of every refusal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    pub status: u16,
    pub error: String,
    /// For a 500: the id under which the service's log holds the cause.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub request_id: Option<String>,
    /// What failed, as one of a fixed set of words (no internal text): `gpu-timeout`,
    /// `device-lost`, `gpu-panic`, `worker-stopped`, `request-timeout`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cause: Option<String>,
}

/// Ids of 500 answers, `PID-N`: the log line with the cause carries the same id.
static INTERNAL_ERRORS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// A refusal: an HTTP status and a message for the client.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{status}: {message}")]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
    /// `Retry-After` seconds (503 only).
    pub retry_after_s: Option<u32>,
    /// The failure's kind for the body's `cause` (see [`ErrorBody::cause`]).
    pub cause: Option<&'static str>,
}

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        ApiError {
            status,
            message: message.into(),
            retry_after_s: None,
            cause: None,
        }
    }
    /// The same refusal with `cause` in its body.
    pub fn with_cause(mut self, cause: &'static str) -> Self {
        self.cause = Some(cause);
        self
    }
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
    pub fn unprocessable(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, message)
    }
    pub fn too_large(message: impl Into<String>) -> Self {
        Self::new(StatusCode::PAYLOAD_TOO_LARGE, message)
    }
    pub fn unavailable(message: impl Into<String>, retry_after_s: u32) -> Self {
        ApiError {
            retry_after_s: Some(retry_after_s),
            ..Self::new(StatusCode::SERVICE_UNAVAILABLE, message)
        }
    }
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, message)
    }

    /// The status a library error maps to: a request the field cannot serve is the client's
    /// (422); anything else is ours (500).
    pub fn from_lib(e: &lfdrr::Error) -> Self {
        use lfdrr::Error as E;
        match e {
            E::OutsideSpace(_) | E::InvalidParameter { .. } | E::DeviceLimit(_) => {
                Self::unprocessable(e.to_string())
            }
            E::OverLimit { .. } => Self::too_large(e.to_string()),
            // Stopped past its deadline or with its client gone: nobody is failed by a bug.
            E::Cancelled(_) => Self::unavailable(e.to_string(), 1).with_cause(CANCELLED),
            _ => Self::internal(e.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        // A 500's cause is ours (a file, a device, a bug): it goes to the log, under an id the
        // client gets instead of the internal text.
        let (error, request_id) = if self.status == StatusCode::INTERNAL_SERVER_ERROR {
            let n = INTERNAL_ERRORS.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            let id = format!("{:x}-{n}", std::process::id());
            tracing::error!("request {id}: 500: {}", self.message);
            let error = format!("internal error (request {id}): the service's log has the cause");
            (error, Some(id))
        } else {
            (self.message, None)
        };
        let body = ErrorBody {
            status: self.status.as_u16(),
            error,
            request_id,
            cause: self.cause.map(str::to_string),
        };
        let mut r = (self.status, axum::Json(body)).into_response();
        if let Some(s) = self.retry_after_s {
            r.headers_mut()
                .insert(axum::http::header::RETRY_AFTER, s.into());
        }
        r
    }
}

/// The `cause` of a 503 for work stopped before its end (its deadline passed or its client
/// went away).
pub const CANCELLED: &str = "cancelled";

/// What the service allows one request to ask for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Pixels of one image (`cols * rows`).
    pub max_pixels: u64,
    /// Poses of one batch request.
    pub max_batch: usize,
    /// Pixels of one batch request in all (`poses * cols * rows`): bounds its memory.
    pub max_batch_pixels: u64,
    /// Bytes of a request body.
    pub max_body_bytes: usize,
    /// Bytes of a `POST /v1/register` body (it carries images, base64).
    pub max_register_body_bytes: usize,
    /// Nelder-Mead iterations per level (and restart) a registration may ask for.
    pub max_register_iters: u64,
    /// DRRs one registration may render: the default budget, and the most `max_drrs` asks.
    pub max_register_drrs: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_pixels: 2048 * 2048,
            max_batch: 64,
            max_batch_pixels: 64 * 512 * 512,
            max_body_bytes: 1 << 20,
            max_register_body_bytes: 64 << 20,
            max_register_iters: 5000,
            max_register_drrs: 20_000,
        }
    }
}

impl Limits {
    /// What the library's request checks bound ([`request::Limits`]).
    pub fn request(&self, max_poses: usize) -> request::Limits {
        request::Limits {
            max_pixels: self.max_pixels,
            max_poses,
            max_request_pixels: self.max_batch_pixels,
            max_register_iters: self.max_register_iters,
            max_register_drrs: Some(self.max_register_drrs),
        }
    }
}

/// Parses a JSON body into `T`; malformed JSON, wrong types and unknown keys are 400.
pub fn parse_body<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    serde_json::from_slice(body)
        .map_err(|e| ApiError::bad_request(format!("invalid request body: {e}")))
}

impl DetectorSpec {
    /// The library's geometry request of this detector (the field's frame and source).
    pub fn spec(&self) -> GeometrySpec {
        GeometrySpec {
            pixels: Some(self.pixels.map(f64::from)),
            field_mm: Some(self.field_mm),
            sid_mm: self.sid_mm,
            ..GeometrySpec::default()
        }
    }
}

/// The request's beam geometry in `meta`'s frame, built by the one constructor of every front
/// end ([`GeometrySpec::for_field`]), so that all render the same rays.
pub fn geometry_for(
    meta: &CommonMeta,
    det: &DetectorSpec,
    limits: &Limits,
) -> Result<BeamGeometry, ApiError> {
    let spec = det.spec();
    spec.check(&limits.request(1))
        .and_then(|()| spec.for_field(meta))
        .map_err(|e| ApiError::from_lib(&e))
}

/// A pose from its JSON array, every component finite.
pub fn pose_of(p: &[f64; 6]) -> Result<Pose, ApiError> {
    request::poses(std::slice::from_ref(p), &request::Limits::default())
        .map(|v| v[0])
        .map_err(|e| ApiError::from_lib(&e))
}

impl DrrRequest {
    /// This request as a batch of its one pose (checked as [`BatchRequest::check`] within
    /// [`Limits::request`]`(1)`).
    pub fn as_batch(&self) -> BatchRequest {
        BatchRequest {
            field: self.field.clone(),
            poses: vec![self.pose],
            quantity: self.quantity,
            mu_water: self.mu_water,
            detector: self.detector,
            format: None,
            fallback: self.fallback,
            energy_kev: self.energy_kev,
            spectrum: self.spectrum.clone(),
            detector_response: self.detector_response,
        }
    }
}

impl BatchRequest {
    /// The library's render request of this body, checked within `limits` (the service's
    /// [`Limits::request`]): everything but the poses against the space (the session's planner
    /// does that).
    pub fn check(
        &self,
        meta: &CommonMeta,
        has_ct: bool,
        limits: &request::Limits,
        spectra: &[Spectrum],
    ) -> Result<CheckedRender, ApiError> {
        let lib = |e: lfdrr::Error| ApiError::from_lib(&e);
        let req = RenderRequest {
            geometry: self.detector.unwrap_or_default().spec(),
            poses: self.poses.clone(),
            quantity: self.quantity.unwrap_or_default(),
            mu_water: self.mu_water.unwrap_or(MU_WATER_DEFAULT),
            fallback: self.fallback.unwrap_or_default(),
            energy_kev: self.energy_kev,
            spectrum: (self.spectrum.as_ref())
                .map(|s| s.resolve(spectra))
                .transpose()
                .map_err(lib)?,
            detector: self.detector_response,
        };
        req.for_field(meta, has_ct, limits).map_err(lib)
    }
}

/// What `GET /v1/fields` says about one field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldInfo {
    pub name: String,
    /// The store's path on the server: shown by `GET /v1/fields` only with `--expose-paths`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    pub parameterization: String,
    pub space: lfdrr::geometry::space::ProjectionSpace,
    pub frame: lfdrr::geometry::Frame,
    /// The layout's own attributes as its store holds them (2PP: `config` with the planes and
    /// steps, `st_first`, `st_count`; DPP: `config` with the grid and steps, `plane_z_mm`,
    /// `dir_first`, `dir_count`).
    pub layout: serde_json::Value,
    pub samples: u64,
    pub sample_type: String,
    pub bytes_on_disk: u64,
    pub bytes_on_device: u64,
    /// Where its DRRs are rendered: `gpu` (the WGSL renderer) or `cpu` (the native CPU renderer,
    /// from host memory; `lfdrr serve --device`).
    pub renderer: String,
    pub ct_hash: String,
    pub has_ct: bool,
    /// What `X-Error-Estimate` says for light-field renders of this field.
    pub error_estimate: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_500_body_carries_an_id_not_the_internal_text() {
        let r = ApiError::internal("/srv/fields/chest.zarr/samples/c/3/0: checksum mismatch")
            .into_response();
        assert_eq!(r.status(), StatusCode::INTERNAL_SERVER_ERROR);
        let body = pollster::block_on(axum::body::to_bytes(r.into_body(), 1 << 16)).unwrap();
        let j: serde_json::Value = serde_json::from_slice(&body).unwrap();
        let text = j.to_string();
        assert!(
            !text.contains("chest.zarr") && !text.contains("checksum"),
            "{text}"
        );
        let id = j["request_id"].as_str().expect("an id");
        assert!(j["error"].as_str().unwrap().contains(id), "{text}");
        // Other statuses keep their message.
        let r = ApiError::unprocessable("pose 1: |tx| = 30 mm exceeds pd_max").into_response();
        let body = pollster::block_on(axum::body::to_bytes(r.into_body(), 1 << 16)).unwrap();
        let j: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert!(j["error"].as_str().unwrap().contains("exceeds pd_max"));
        assert!(j.get("request_id").is_none());
    }

    #[test]
    fn unknown_keys_and_bad_enums_are_400() {
        let e = parse_body::<DrrRequest>(
            br#"{"field":"a","pose":[0,0,0,0,0,0],"format":"f32","colour":1}"#,
        )
        .unwrap_err();
        assert_eq!(e.status, StatusCode::BAD_REQUEST);
        assert!(
            e.message.contains("unknown field `colour`"),
            "{}",
            e.message
        );
        let e = parse_body::<DrrRequest>(br#"{"field":"a","pose":[0,0,0,0,0,0],"format":"jpeg"}"#)
            .unwrap_err();
        assert!(e.message.contains("jpeg"), "{}", e.message);
        let e = parse_body::<DrrRequest>(br#"{"field":"a","pose":[0,0,0,0,0],"format":"f32"}"#)
            .unwrap_err();
        assert_eq!(e.status, StatusCode::BAD_REQUEST);
        let ok: DrrRequest =
            parse_body(br#"{"field":"a","pose":[0,0,0,0,0,0],"format":"npy","quantity":"wepl"}"#)
                .unwrap();
        assert_eq!(ok.quantity, Some(Quantity::Wepl));
    }

    #[test]
    fn non_finite_components_are_named() {
        let e = pose_of(&[0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0]).unwrap_err();
        assert_eq!(e.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert!(e.message.contains("poses[0].tx"), "{}", e.message);
    }
}

/// One view of `POST /v1/register`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RegisterView {
    /// A loaded field's name; the view's geometry is its frame (as `lfdrr register --lf`).
    pub field: String,
    /// The X-ray, base64 of an NPY file (2-D, float or integer) or of raw little-endian
    /// float32 pixels (`"xray_encoding": "f32"`, row-major, row 0 at the top).
    pub xray: String,
    pub xray_encoding: Option<XrayEncoding>,
    /// The X-ray's detector (default: the reference detector, 512x512 over 200x200 mm).
    pub detector: Option<DetectorSpec>,
    /// Region of interest, encoded as `xray` (nonzero = used).
    pub mask: Option<String>,
}

/// How a view's image is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum XrayEncoding {
    #[default]
    Npy,
    F32,
}

/// `POST /v1/register`: the options of `lfdrr register`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RegisterRequest {
    /// One or two views (e.g. an orthogonal pair); the pose is in the first view's beam frame.
    pub views: Vec<RegisterView>,
    /// Start `[rx, ry, rz, tx, ty, tz]` (default 0).
    pub init: Option<[f64; 6]>,
    /// `ncc` (default) or `gc`.
    pub similarity: Option<String>,
    /// `line-integral` (default) or `intensity` (converted by -ln(I / I0)).
    pub xray_quantity: Option<String>,
    pub i0: Option<f64>,
    pub levels: Option<Vec<u32>>,
    pub max_iters: Option<u64>,
    pub tolerance: Option<f64>,
    /// `[deg, mm]` of the initial simplex at the coarsest level.
    pub initial_step: Option<[f64; 2]>,
    /// `clamp` (default: clamp candidate poses onto the space) or `raymarch` (needs the CT).
    pub fallback: Option<Fallback>,
    /// DRRs the solver may render (default and most: the service's `--max-register-drrs`);
    /// the result says `"budget_spent": true` when it stopped on it.
    pub max_drrs: Option<u64>,
    /// DRRs of a monoenergetic beam at this energy, keV (fields of two materials).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub energy_kev: Option<f64>,
    /// DRRs of a polychromatic beam of this spectrum (fields of two materials).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spectrum: Option<SpectrumArg>,
    /// How the detector weighs the spectrum's energies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector_response: Option<DetectorResponse>,
}

impl RegisterRequest {
    /// Every check of a registration body: its images decoded to their detectors' shapes, then
    /// the library's checks ([`lfdrr::register::request::RegisterRequest::check`]) within
    /// `limits`, a spectrum named from `spectra` or the built-ins. `field_of` resolves a view's field name (404 when unknown) to its index, its
    /// attributes and whether its CT is loaded. Returns each view's field index and the
    /// registration to run; the route and the fuzz target call this alone.
    pub fn check<'m>(
        &self,
        field_of: impl Fn(&str) -> Result<(usize, FieldRef<'m>), ApiError>,
        limits: &Limits,
        spectra: &[Spectrum],
        cancel: Cancel,
    ) -> Result<(Vec<usize>, CheckedRegistration), ApiError> {
        let lib = |e: lfdrr::Error| ApiError::from_lib(&e);
        request::check_view_count(self.views.len()).map_err(lib)?;
        let (mut indices, mut fields, mut xrays, mut masks, mut specs) =
            (vec![], vec![], vec![], vec![], vec![]);
        let any_mask = self.views.iter().any(|v| v.mask.is_some());
        for (i, v) in self.views.iter().enumerate() {
            let (index, field) = field_of(&v.field)?;
            let spec = v.detector.unwrap_or_default().spec();
            let [cols, rows] = spec.pixel_counts().map_err(lib)?;
            let enc = v.xray_encoding.unwrap_or_default();
            let name = format!("views[{i}].xray");
            let image = decode_view_image(&name, &v.xray, enc, cols, rows)?;
            xrays.push(XrayInput::of_image(format!("views[{i}]"), image));
            let mask = v
                .mask
                .as_ref()
                .map(|m| {
                    let name = format!("views[{i}].mask");
                    let image = decode_view_image(&name, m, enc, cols, rows)?;
                    Ok::<_, ApiError>(NamedImage { name, image })
                })
                .transpose()?;
            if any_mask {
                masks.push(mask);
            }
            indices.push(index);
            fields.push(field);
            specs.push(spec);
        }
        let quantity =
            request::xray_quantity(self.xray_quantity.as_deref(), self.i0).map_err(lib)?;
        let init = pose_of(&self.init.unwrap_or([0.0; 6])).map_err(|mut e| {
            e.message = format!("init: {}", e.message);
            e
        })?;
        let defaults = LibRegisterRequest::default();
        let req = LibRegisterRequest {
            xrays,
            masks,
            fields,
            method: Some(Method::Lightfield),
            geometry: specs,
            quantity,
            init,
            measure: self
                .similarity
                .as_deref()
                .unwrap_or("ncc")
                .parse()
                .map_err(lib)?,
            levels: self.levels.clone(),
            max_iters: self.max_iters.unwrap_or(defaults.max_iters),
            tolerance: self.tolerance.unwrap_or(defaults.tolerance),
            initial_step: self.initial_step.unwrap_or(defaults.initial_step),
            max_drrs: self.max_drrs,
            fallback: self.fallback.unwrap_or(Fallback::Clamp),
            energy_kev: self.energy_kev,
            spectrum: (self.spectrum.as_ref())
                .map(|s| s.resolve(spectra))
                .transpose()
                .map_err(lib)?,
            detector: self.detector_response,
            cancel,
            ..defaults
        };
        let checked = req.check(&limits.request(1)).map_err(lib)?;
        Ok((indices, checked))
    }
}

/// Decodes a base64 image of `encoding` into an image of `cols x rows` (422 when it does not
/// fit its detector; 400 when it does not decode).
pub fn decode_view_image(
    what: &str,
    b64: &str,
    encoding: XrayEncoding,
    cols: u32,
    rows: u32,
) -> Result<lfdrr::register::xray::Image, ApiError> {
    use base64::Engine;
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(b64.trim())
        .map_err(|e| ApiError::bad_request(format!("{what}: not base64: {e}")))?;
    let img = match encoding {
        XrayEncoding::Npy => lfdrr::register::xray::read_npy(std::path::Path::new(what), &bytes)
            .map_err(|e| ApiError::bad_request(e.to_string()))?,
        XrayEncoding::F32 => {
            let expected = cols as usize * rows as usize * 4;
            if bytes.len() != expected {
                return Err(ApiError::unprocessable(format!(
                    "{what}: {} bytes of float32 for a {cols}x{rows} detector ({expected} expected)",
                    bytes.len(),
                )));
            }
            lfdrr::register::xray::Image {
                cols,
                rows,
                pixels: bytes
                    .chunks(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            }
        }
    };
    if (img.cols, img.rows) != (cols, rows) {
        return Err(ApiError::unprocessable(format!(
            "{what}: the image is {}x{} pixels, its detector {cols}x{rows} (give `detector`)",
            img.cols, img.rows
        )));
    }
    Ok(img)
}
