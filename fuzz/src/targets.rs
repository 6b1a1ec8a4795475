//! The fuzz targets: each reader as a user reaches it (`nifti::read`, `metaimage::read`,
//! `dicom::read_series`, `AnyField::open` as `lfdrr render --lf` opens a field, and the service's
//! request parsing and checks), its seeds, and its format-aware mutations.

use std::path::Path;

use anyhow::Result;
use lfdrr::lightfield::field::{AnyField, CommonMeta};
use lfdrr::volume::{dicom, metaimage, nifti, Volume};
use lfdrr_service::api::{parse_body, ApiError, BatchRequest, DrrRequest, Limits, RegisterRequest};
use rand::Rng;

use crate::mutate::{self, pick, Rand};
use crate::seeds::{self, Codec, Seed};

/// Largest input file the mutations make (bytes): the memory bound is stated against it.
pub const MAX_FILE_BYTES: usize = 64 << 10;

/// The readers (and the request parser) under test.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    Nifti,
    MetaImage,
    Dicom,
    Store,
    Api,
}

impl Kind {
    pub const ALL: [Kind; 5] = [
        Kind::Nifti,
        Kind::MetaImage,
        Kind::Dicom,
        Kind::Store,
        Kind::Api,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Nifti => "nifti",
            Kind::MetaImage => "metaimage",
            Kind::Dicom => "dicom",
            Kind::Store => "store",
            Kind::Api => "api",
        }
    }

    /// What the target calls.
    pub fn entry_point(self) -> &'static str {
        match self {
            Kind::Nifti => "volume::nifti::read",
            Kind::MetaImage => "volume::metaimage::read",
            Kind::Dicom => "volume::dicom::read_series",
            Kind::Store => "lightfield::field::AnyField::open (render --lf's open)",
            Kind::Api => "service::api parse_body + check (drr, batch, register)",
        }
    }

    pub fn parse(s: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.name() == s)
    }
}

/// One mutated input: which seed it derives from, and the files it changes (encoded bytes as
/// they go on disk; `None` deletes the file).
#[derive(Clone, Debug, Default)]
pub struct Case {
    pub seed: usize,
    pub files: Vec<(String, Option<Vec<u8>>)>,
}

/// What the reader did with one input.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// A valid volume, field or checked request.
    Ok,
    /// A refusal: its kind (the `lfdrr::Error` variant, or the HTTP status) and message.
    Refused { kind: String, message: String },
    /// The reader returned success with something invalid (a property violation).
    Invalid(String),
}

/// A target: its kind and seeds.
pub struct Target {
    pub kind: Kind,
    pub seeds: Vec<Seed>,
    /// The encoded bytes of every seed file.
    encoded: Vec<Vec<Vec<u8>>>,
    /// The field the requests are checked against (the service's view of the 2PP seed).
    meta: CommonMeta,
    limits: Limits,
}

impl Target {
    /// Builds the seeds (`scratch` is a folder for the writers that need one).
    pub fn new(kind: Kind, scratch: &Path) -> Result<Self> {
        std::fs::create_dir_all(scratch)?;
        let seeds = match kind {
            Kind::Nifti => seeds::nifti_seeds(),
            Kind::MetaImage => seeds::metaimage_seeds(scratch)?,
            Kind::Dicom => seeds::dicom_seeds(scratch)?,
            Kind::Store => seeds::store_seeds(scratch)?,
            Kind::Api => seeds::api_seeds(),
        };
        let encoded = seeds
            .iter()
            .map(|s| s.files.iter().map(|f| f.encoded()).collect())
            .collect();
        Ok(Target {
            kind,
            seeds,
            encoded,
            meta: seeds::seed_meta(),
            limits: Limits::default(),
        })
    }

    /// Total bytes of the largest seed (for the report).
    pub fn largest_seed_bytes(&self) -> usize {
        self.encoded
            .iter()
            .map(|s| s.iter().map(Vec::len).sum::<usize>())
            .max()
            .unwrap_or(0)
    }

    /// Writes every seed under `root/<index>/`.
    pub fn lay_out(&self, root: &Path) -> Result<()> {
        if self.kind == Kind::Api {
            return Ok(());
        }
        for (i, s) in self.seeds.iter().enumerate() {
            let dir = root.join(i.to_string());
            let _ = std::fs::remove_dir_all(&dir);
            for (f, bytes) in s.files.iter().zip(&self.encoded[i]) {
                let p = dir.join(&f.name);
                std::fs::create_dir_all(p.parent().expect("a parent"))?;
                std::fs::write(&p, bytes)?;
            }
        }
        Ok(())
    }

    /// Puts `case`'s files in place under `root` (laid out by [`Target::lay_out`]).
    pub fn apply(&self, root: &Path, case: &Case) -> std::io::Result<()> {
        let dir = root.join(case.seed.to_string());
        for (name, bytes) in &case.files {
            let p = dir.join(name);
            match bytes {
                Some(b) => {
                    if let Some(parent) = p.parent() {
                        std::fs::create_dir_all(parent)?;
                    }
                    std::fs::write(&p, b)?;
                }
                None => {
                    let _ = std::fs::remove_file(&p);
                }
            }
        }
        Ok(())
    }

    /// Undoes [`Target::apply`]: the seed's files as they were, added files removed.
    pub fn restore(&self, root: &Path, case: &Case) -> std::io::Result<()> {
        let dir = root.join(case.seed.to_string());
        let seed = &self.seeds[case.seed];
        for (name, _) in &case.files {
            let p = dir.join(name);
            match seed.files.iter().position(|f| &f.name == name) {
                Some(i) => std::fs::write(&p, &self.encoded[case.seed][i])?,
                None => {
                    let _ = std::fs::remove_file(&p);
                }
            }
        }
        Ok(())
    }

    /// Runs the reader on `case` (already applied under `root`).
    pub fn run(&self, root: &Path, case: &Case) -> Outcome {
        let seed = &self.seeds[case.seed];
        let path = root.join(case.seed.to_string()).join(&seed.entry);
        match self.kind {
            Kind::Nifti => volume_outcome(nifti::read(&path)),
            Kind::MetaImage => volume_outcome(metaimage::read(&path)),
            Kind::Dicom => volume_outcome(dicom::read_series(&path)),
            Kind::Store => match AnyField::open(&path, None) {
                Ok(f) if f.samples().len() as u64 == f.total_samples() => Outcome::Ok,
                Ok(f) => Outcome::Invalid(format!(
                    "a field of {} samples for {} in its layout",
                    f.samples().len(),
                    f.total_samples()
                )),
                Err(e) => refused(&e),
            },
            Kind::Api => {
                let body = case
                    .files
                    .first()
                    .and_then(|(_, b)| b.clone())
                    .unwrap_or_else(|| self.encoded[case.seed][0].clone());
                api_outcome(self.check_request(&seed.name, &body))
            }
        }
    }

    /// The service's path from a body to a checked job, per endpoint (`routes.rs`: `drr`,
    /// `drr_batch`, and `register` up to the worker, which needs a GPU session).
    fn check_request(&self, endpoint: &str, body: &[u8]) -> Result<String, ApiError> {
        let (meta, limits) = (&self.meta, &self.limits);
        match endpoint {
            "drr" => {
                let req: DrrRequest = parse_body(body)?;
                let c = req.as_batch().check(meta, false, &limits.request(1), &[])?;
                checked_ok(&c, limits, 1)
            }
            "batch" => {
                let req: BatchRequest = parse_body(body)?;
                let c = req.check(meta, false, &limits.request(limits.max_batch), &[])?;
                checked_ok(&c, limits, limits.max_batch)
            }
            _ => self.check_register(body),
        }
    }

    /// `routes::register` up to the hand-off to the GPU worker: the body limit, then the one
    /// check the route calls ([`RegisterRequest::check`]), with this target's field for every
    /// name; what it passes must hold images of its detectors' shapes.
    fn check_register(&self, body: &[u8]) -> Result<String, ApiError> {
        let limits = &self.limits;
        if body.len() > limits.max_register_body_bytes {
            return Err(ApiError::too_large("body"));
        }
        let req: RegisterRequest = parse_body(body)?;
        let field = lfdrr::register::request::FieldRef {
            meta: &self.meta,
            has_ct: false,
        };
        let (_, checked) = req.check(|_| Ok((0, field)), limits, &[], Default::default())?;
        for v in &checked.views {
            let d = v.geometry.detector;
            if v.xray.pixels.len() != d.len() || v.mask.as_ref().is_some_and(|m| m.len() != d.len())
            {
                return Ok(format!(
                    "INVALID: {}: image or mask not {}x{}",
                    v.name, d.cols, d.rows
                ));
            }
        }
        Ok(String::new())
    }

    /// A mutated input drawn with `rng`.
    pub fn mutate(&self, rng: &mut Rand) -> Case {
        let seed = rng.random_range(0..self.seeds.len());
        let mut case = Case {
            seed,
            files: Vec::new(),
        };
        let rounds = rng.random_range(1..=3);
        match self.kind {
            Kind::Nifti => self.mutate_nifti(rng, &mut case, rounds),
            Kind::MetaImage => self.mutate_metaimage(rng, &mut case, rounds),
            Kind::Dicom => self.mutate_dicom(rng, &mut case, rounds),
            Kind::Store => self.mutate_store(rng, &mut case, rounds),
            Kind::Api => self.mutate_api(rng, &mut case, rounds),
        }
        case
    }

    /// Another seed file's bytes, to splice with.
    fn other_bytes(&self, rng: &mut Rand) -> &[u8] {
        let s = rng.random_range(0..self.encoded.len());
        let f = rng.random_range(0..self.encoded[s].len());
        &self.encoded[s][f]
    }

    fn mutate_nifti(&self, rng: &mut Rand, case: &mut Case, rounds: usize) {
        let f = &self.seeds[case.seed].files[0];
        let be = f.raw.first() == Some(&0);
        let mut raw = f.raw.clone();
        let after_encoding = f.codec == Codec::Gzip && rng.random_ratio(1, 4);
        if !after_encoding {
            for _ in 0..rounds {
                if rng.random_bool(0.65) {
                    nifti_field(rng, &mut raw, be);
                } else {
                    let other = self.other_bytes(rng).to_vec();
                    mutate::byte_mutation(rng, &mut raw, &other, MAX_FILE_BYTES);
                }
            }
        }
        let mut bytes = seeds::encode(f.codec, &raw);
        if after_encoding {
            for _ in 0..rounds {
                mutate::byte_mutation(rng, &mut bytes, &[], MAX_FILE_BYTES);
            }
        }
        case.files.push((f.name.clone(), Some(bytes)));
    }

    fn mutate_metaimage(&self, rng: &mut Rand, case: &mut Case, rounds: usize) {
        let seed = &self.seeds[case.seed];
        let fi = rng.random_range(0..seed.files.len());
        let f = &seed.files[fi];
        let mut bytes = f.raw.clone();
        for _ in 0..rounds {
            if f.name.ends_with(".raw") || rng.random_ratio(1, 4) {
                let other = self.other_bytes(rng).to_vec();
                mutate::byte_mutation(rng, &mut bytes, &other, MAX_FILE_BYTES);
            } else {
                bytes = metaimage_header(rng, &bytes);
            }
        }
        case.files.push((f.name.clone(), Some(bytes)));
        if rng.random_ratio(1, 20) {
            // The data file of an .mhd removed, or one planted beside an .mha.
            case.files.push(("ct.raw".into(), None));
        }
    }

    fn mutate_dicom(&self, rng: &mut Rand, case: &mut Case, rounds: usize) {
        let seed = &self.seeds[case.seed];
        let n = seed.files.len();
        let mut files: Vec<(String, Option<Vec<u8>>)> = Vec::new();
        let current = |name: &str, files: &Vec<(String, Option<Vec<u8>>)>| -> Vec<u8> {
            files
                .iter()
                .rev()
                .find(|(f, _)| f == name)
                .and_then(|(_, b)| b.clone())
                .or_else(|| {
                    seed.files
                        .iter()
                        .find(|f| f.name == name)
                        .map(|f| f.raw.clone())
                })
                .unwrap_or_default()
        };
        for _ in 0..rounds {
            let i = rng.random_range(0..n);
            let name = seed.files[i].name.clone();
            match rng.random_range(0..10) {
                0 => files.push((name, None)),
                1 => {
                    // a duplicate slice, or a slice copied over another
                    let b = current(&name, &files);
                    let to = if rng.random_bool(0.5) {
                        format!("extra_{}.dcm", rng.random_range(0..4))
                    } else {
                        seed.files[rng.random_range(0..n)].name.clone()
                    };
                    files.push((to, Some(b)));
                }
                2 | 3 => {
                    let mut b = current(&name, &files);
                    let other = self.other_bytes(rng).to_vec();
                    mutate::byte_mutation(rng, &mut b, &other, MAX_FILE_BYTES);
                    files.push((name, Some(b)));
                }
                _ => {
                    let b = current(&name, &files);
                    files.push((name, Some(dicom_element(rng, &b))));
                }
            }
        }
        case.files = files;
    }

    fn mutate_store(&self, rng: &mut Rand, case: &mut Case, rounds: usize) {
        let seed = &self.seeds[case.seed];
        for _ in 0..rounds {
            let fi = rng.random_range(0..seed.files.len());
            let name = seed.files[fi].name.clone();
            let cur = case
                .files
                .iter()
                .rev()
                .find(|(f, _)| *f == name)
                .and_then(|(_, b)| b.clone())
                .unwrap_or_else(|| seed.files[fi].raw.clone());
            let op = rng.random_range(0..10);
            let new = if name.ends_with("zarr.json") && op < 6 {
                store_json(rng, &cur, name == "lf.zarr/zarr.json")
            } else if is_table_chunk(&name) && op < 8 {
                table_chunk(rng, &cur)
            } else if op == 8 {
                None
            } else if op == 9 && name.contains("/samples/c/") {
                // another block's chunk copied over this one
                let others: Vec<&seeds::SeedFile> = seed
                    .files
                    .iter()
                    .filter(|f| f.name.contains("/samples/c/"))
                    .collect();
                Some(pick(rng, &others).raw.clone())
            } else {
                let mut b = cur;
                mutate::byte_mutation(rng, &mut b, &[], MAX_FILE_BYTES);
                Some(b)
            };
            case.files.push((name, new));
        }
    }

    fn mutate_api(&self, rng: &mut Rand, case: &mut Case, rounds: usize) {
        let f = &self.seeds[case.seed].files[0];
        let mut bytes = f.raw.clone();
        if rng.random_bool(0.75) {
            let mut doc: serde_json::Value = serde_json::from_slice(&bytes).expect("seed json");
            for _ in 0..rounds {
                if rng.random_ratio(1, 3) {
                    mutate_embedded_image(rng, &mut doc);
                } else {
                    mutate::json_mutation(rng, &mut doc);
                }
            }
            bytes = serde_json::to_vec(&doc).expect("json");
        } else {
            for _ in 0..rounds {
                if rng.random_bool(0.5) {
                    let text = String::from_utf8_lossy(&bytes).into_owned();
                    bytes = mutate::replace_number(rng, &text).into_bytes();
                } else {
                    mutate::byte_mutation(rng, &mut bytes, &[], MAX_FILE_BYTES);
                }
            }
        }
        case.files.push((f.name.clone(), Some(bytes)));
    }
}

fn volume_outcome(r: lfdrr::Result<Volume>) -> Outcome {
    match r {
        Ok(v) => {
            let n = v.dims.iter().product::<usize>();
            if v.hu.len() != n {
                return Outcome::Invalid(format!("{} voxels for dims {:?}", v.hu.len(), v.dims));
            }
            match v.validate() {
                Ok(()) => Outcome::Ok,
                Err(e) => Outcome::Invalid(format!("returned a volume that fails validate: {e}")),
            }
        }
        Err(e) => refused(&e),
    }
}

/// The `lfdrr::Error` variant's name (from its `Debug` form, so that a new variant needs no
/// change here).
pub fn error_kind(e: &lfdrr::Error) -> String {
    let d = format!("{e:?}");
    d.split(|c: char| !c.is_alphanumeric())
        .next()
        .unwrap_or("?")
        .to_string()
}

fn refused(e: &lfdrr::Error) -> Outcome {
    Outcome::Refused {
        kind: error_kind(e),
        message: e.to_string(),
    }
}

fn api_outcome(r: Result<String, ApiError>) -> Outcome {
    match r {
        Ok(s) if s.is_empty() => Outcome::Ok,
        Ok(s) => Outcome::Invalid(s),
        Err(e) => Outcome::Refused {
            kind: e.status.as_u16().to_string(),
            message: e.message,
        },
    }
}

/// A checked request must hold only what the GPU can take.
fn checked_ok(
    c: &lfdrr::request::CheckedRender,
    limits: &Limits,
    max_poses: usize,
) -> Result<String, ApiError> {
    let d = &c.geo.detector;
    let finite = c.poses.iter().all(|p| {
        p.to_array()
            .iter()
            .all(|v| v.is_finite() && v.abs() <= 1e15)
    }) && c.mu_water.is_finite()
        && c.mu_water > 0.0
        && c.geo.sid_mm.is_finite();
    if !finite || c.poses.is_empty() || c.poses.len() > max_poses {
        return Ok(format!("INVALID: checked request {c:?}"));
    }
    if d.cols as u64 * d.rows as u64 > limits.max_pixels || c.geo.validate().is_err() {
        return Ok(format!("INVALID: detector {d:?}"));
    }
    Ok(String::new())
}

/// NIfTI-1 header fields: (offset, width, is_float, count).
const NIFTI_FIELDS: [(usize, usize, bool, usize); 15] = [
    (0, 4, false, 1),   // sizeof_hdr
    (40, 2, false, 8),  // dim[8]
    (70, 2, false, 1),  // datatype
    (72, 2, false, 1),  // bitpix
    (76, 4, true, 8),   // pixdim[8]
    (108, 4, true, 1),  // vox_offset
    (112, 4, true, 1),  // scl_slope
    (116, 4, true, 1),  // scl_inter
    (123, 1, false, 1), // xyzt_units
    (252, 2, false, 1), // qform_code
    (254, 2, false, 1), // sform_code
    (256, 4, true, 6),  // quatern_b..d, qoffset_x..z
    (280, 4, true, 12), // srow_x, srow_y, srow_z
    (344, 1, false, 4), // magic
    (348, 1, false, 4), // extension flag
];

/// Sets one NIfTI header field to an interesting value (in the file's byte order).
fn nifti_field(rng: &mut Rand, raw: &mut [u8], be: bool) {
    let (off, width, is_float, count) = *pick(rng, &NIFTI_FIELDS);
    let at = off + width * rng.random_range(0..count);
    let bytes = if is_float {
        let v = if off == 108 && rng.random_bool(0.5) {
            *pick(rng, &[348.0, 351.0, 352.5, 356.0, 1e9, 2e9, 4.3e9, -352.0])
        } else {
            mutate::float(rng)
        };
        mutate::float_bytes(v, 4, be)
    } else {
        let v = match off {
            70 => *pick(
                rng,
                &[
                    0, 1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 768, 1024, 1280, 1536, 2304,
                ],
            ),
            72 => *pick(rng, &[0, 1, 8, 16, 24, 32, 64, 128, -8]),
            40 if rng.random_bool(0.5) => *pick(rng, &[0, 1, 2, 3, 4, 7, 8, -1, 32767, -32768]),
            _ => mutate::int(rng),
        };
        mutate::int_bytes(v, width, be)
    };
    mutate::put(raw, at, &bytes);
}

/// One mutation of a MetaImage header (the text up to and including `ElementDataFile`; a LOCAL
/// file's voxels after it are kept).
fn metaimage_header(rng: &mut Rand, file: &[u8]) -> Vec<u8> {
    let split = find_after_data_line(file).unwrap_or(file.len());
    let text = String::from_utf8_lossy(&file[..split]).into_owned();
    let rest = &file[split..];
    const KEYS: [&str; 16] = [
        "ObjectType",
        "NDims",
        "DimSize",
        "ElementType",
        "ElementSpacing",
        "Offset",
        "TransformMatrix",
        "ElementDataFile",
        "HeaderSize",
        "CompressedData",
        "CompressedDataSize",
        "BinaryDataByteOrderMSB",
        "ElementNumberOfChannels",
        "BinaryData",
        "ElementSize",
        "Position",
    ];
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let n = lines.len().max(1);
    let i = rng.random_range(0..n);
    let value = |rng: &mut Rand, key: &str| -> String {
        match key {
            "ElementType" => pick(
                rng,
                &[
                    "MET_UCHAR",
                    "MET_CHAR",
                    "MET_SHORT",
                    "MET_USHORT",
                    "MET_INT",
                    "MET_UINT",
                    "MET_LONG",
                    "MET_ULONG_LONG",
                    "MET_FLOAT",
                    "MET_DOUBLE",
                    "MET_FLOAT_ARRAY",
                    "",
                ],
            )
            .to_string(),
            "ElementDataFile" => pick(
                rng,
                &[
                    "LOCAL",
                    "ct.raw",
                    "missing.raw",
                    "ct.mhd",
                    "ct.mha",
                    "../0/ct.raw",
                    "/dev/zero",
                    "LIST",
                    "ct%03d.raw 1 3 1",
                    ".",
                    "",
                ],
            )
            .to_string(),
            "CompressedData" | "BinaryData" | "BinaryDataByteOrderMSB" => {
                pick(rng, &["True", "False", "1", "0", "maybe"]).to_string()
            }
            "DimSize" | "ElementSpacing" | "Offset" | "ElementSize" | "Position" => {
                let mut v: Vec<String> = (0..3)
                    .map(|_| {
                        if rng.random_bool(0.5) {
                            pick(rng, &["6", "5", "4", "1", "0.7"]).to_string()
                        } else {
                            pick(rng, &mutate::NUMBER_TEXTS).to_string()
                        }
                    })
                    .collect();
                if rng.random_ratio(1, 6) {
                    v.pop();
                }
                v.join(" ")
            }
            _ => pick(rng, &mutate::NUMBER_TEXTS).to_string(),
        }
    };
    match rng.random_range(0..6) {
        0 | 1 => {
            // a known key's value replaced
            let key = lines
                .get(i)
                .and_then(|l| l.split_once('='))
                .map(|(k, _)| k.trim().to_string())
                .unwrap_or_else(|| pick(rng, &KEYS).to_string());
            let v = value(rng, &key);
            if i < lines.len() {
                lines[i] = format!("{key} = {v}");
            }
        }
        2 => {
            // a key added before the data line, or renamed
            let key = pick(rng, &KEYS).to_string();
            let v = value(rng, &key);
            if rng.random_bool(0.5) {
                lines.insert(i, format!("{key} = {v}"));
            } else if i < lines.len() {
                if let Some((_, old)) = lines[i].split_once('=') {
                    lines[i] = format!("{key} ={old}");
                }
            }
        }
        _ => {
            let t = mutate::line_mutation(rng, &lines.join("\n"));
            lines = t.lines().map(str::to_string).collect();
        }
    }
    let mut out = lines.join("\n").into_bytes();
    out.push(b'\n');
    out.extend_from_slice(rest);
    out
}

/// The offset just after the `ElementDataFile` line.
fn find_after_data_line(b: &[u8]) -> Option<usize> {
    let key = b"ElementDataFile";
    let at = b.windows(key.len()).position(|w| w == key)?;
    let nl = b[at..].iter().position(|&c| c == b'\n')?;
    Some(at + nl + 1)
}

/// One element of an explicit-VR little-endian DICOM file.
#[derive(Clone, Copy, Debug)]
struct Element {
    start: usize,
    /// Offset of the length field and its width (2 or 4).
    len_at: usize,
    len_width: usize,
    value_at: usize,
    len: usize,
}

/// The elements after the preamble (meta group and dataset), until one cannot be walked.
fn dicom_elements(b: &[u8]) -> Vec<Element> {
    let mut out = Vec::new();
    if b.len() < 132 || &b[128..132] != b"DICM" {
        return out;
    }
    let mut i = 132;
    while i + 8 <= b.len() {
        let vr = &b[i + 4..i + 6];
        let long = matches!(
            vr,
            b"OB" | b"OW" | b"OF" | b"SQ" | b"UT" | b"UN" | b"OD" | b"OL" | b"UC" | b"UR" | b"OV"
        );
        let (len_at, len_width, value_at) = if long {
            (i + 8, 4, i + 12)
        } else {
            (i + 6, 2, i + 8)
        };
        if value_at > b.len() {
            break;
        }
        let len = if long {
            u32::from_le_bytes(b[len_at..len_at + 4].try_into().expect("4")) as usize
        } else {
            u16::from_le_bytes(b[len_at..len_at + 2].try_into().expect("2")) as usize
        };
        if value_at + len > b.len() {
            break;
        }
        out.push(Element {
            start: i,
            len_at,
            len_width,
            value_at,
            len,
        });
        i = value_at + len;
    }
    out
}

/// One element-level mutation of a DICOM file: a length set to 0 / -1 / huge, a VR changed,
/// two tags swapped, a value replaced by an interesting number (text or binary, the length kept
/// consistent), an element removed or duplicated.
fn dicom_element(rng: &mut Rand, b: &[u8]) -> Vec<u8> {
    let els = dicom_elements(b);
    let mut out = b.to_vec();
    if els.is_empty() {
        mutate::byte_mutation(rng, &mut out, &[], MAX_FILE_BYTES);
        return out;
    }
    let e = *pick(rng, &els);
    match rng.random_range(0..7) {
        0 => {
            let v = *pick(
                rng,
                &[
                    0i64,
                    1,
                    -1,
                    0xffff,
                    0x7fff_ffff,
                    0xffff_fff0,
                    e.len as i64 + 2,
                    e.len as i64 - 2,
                ],
            );
            mutate::put(
                &mut out,
                e.len_at,
                &mutate::int_bytes(v, e.len_width, false),
            );
        }
        1 => {
            let vr = *pick(
                rng,
                &[
                    b"US", b"UL", b"SS", b"DS", b"IS", b"OB", b"OW", b"SQ", b"UN", b"FD", b"AT",
                    b"XX",
                ],
            );
            mutate::put(&mut out, e.start + 4, vr);
        }
        2 => {
            // swapped tags
            let f = *pick(rng, &els);
            let (a, c) = (
                b[e.start..e.start + 4].to_vec(),
                b[f.start..f.start + 4].to_vec(),
            );
            mutate::put(&mut out, e.start, &c);
            mutate::put(&mut out, f.start, &a);
        }
        3 | 4 => {
            // a new value, the length field updated
            let vr = &b[e.start + 4..e.start + 6];
            let value: Vec<u8> = match vr {
                b"US" | b"SS" => mutate::int_bytes(mutate::int(rng), 2, false),
                b"UL" | b"SL" => mutate::int_bytes(mutate::int(rng), 4, false),
                b"FD" => mutate::float_bytes(mutate::float(rng), 8, false),
                b"FL" => mutate::float_bytes(mutate::float(rng), 4, false),
                b"OB" | b"OW" => {
                    let mut v = b[e.value_at..e.value_at + e.len].to_vec();
                    mutate::byte_mutation(rng, &mut v, &[], MAX_FILE_BYTES);
                    v
                }
                _ => {
                    let text = String::from_utf8_lossy(&b[e.value_at..e.value_at + e.len]);
                    let mut t = if rng.random_bool(0.7) {
                        mutate::replace_number(rng, &text)
                    } else {
                        let parts = rng.random_range(1..=7);
                        (0..parts)
                            .map(|_| *pick(rng, &mutate::NUMBER_TEXTS))
                            .collect::<Vec<_>>()
                            .join("\\")
                    };
                    if t.len() % 2 == 1 {
                        t.push(' ');
                    }
                    t.into_bytes()
                }
            };
            let max = if e.len_width == 2 { 0xffff } else { usize::MAX };
            let value = &value[..value.len().min(max)];
            let mut rebuilt = b[..e.len_at].to_vec();
            rebuilt.extend_from_slice(&mutate::int_bytes(value.len() as i64, e.len_width, false));
            rebuilt.extend_from_slice(value);
            rebuilt.extend_from_slice(&b[e.value_at + e.len..]);
            out = rebuilt;
        }
        5 => {
            out.drain(e.start..e.value_at + e.len);
        }
        _ => {
            let copy = b[e.start..e.value_at + e.len].to_vec();
            let f = *pick(rng, &els);
            out.splice(f.start..f.start, copy);
        }
    }
    out.truncate(MAX_FILE_BYTES);
    out
}

/// A table chunk (`windows`, `blocks`, `digests`: int64, bytes + zstd + crc32c).
fn is_table_chunk(name: &str) -> bool {
    ["/windows/c/", "/blocks/c/", "/digests/c/"]
        .iter()
        .any(|t| name.contains(t))
}

/// Decodes a table chunk (checksum, zstd) to its int64 values.
pub fn decode_table_chunk(chunk: &[u8]) -> Option<Vec<i64>> {
    let body = chunk.get(..chunk.len().checked_sub(4)?)?;
    let raw = zstd::decode_all(body).ok()?;
    Some(
        raw.chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().expect("8")))
            .collect(),
    )
}

/// Encodes int64 values as a table chunk, as zarrs does (bytes little, zstd, crc32c).
pub fn encode_table_chunk(values: &[i64]) -> Vec<u8> {
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let mut z = zstd::encode_all(&raw[..], 3).expect("in memory");
    let crc = crc32c::crc32c(&z);
    z.extend_from_slice(&crc.to_le_bytes());
    z
}

/// A crafted table: values set to interesting integers, or rows swapped, re-encoded with a valid
/// checksum so that it reaches the reader's own checks.
fn table_chunk(rng: &mut Rand, chunk: &[u8]) -> Option<Vec<u8>> {
    let Some(mut v) = decode_table_chunk(chunk) else {
        let mut b = chunk.to_vec();
        mutate::byte_mutation(rng, &mut b, &[], MAX_FILE_BYTES);
        return Some(b);
    };
    if v.is_empty() {
        return Some(encode_table_chunk(&v));
    }
    let n = v.len();
    match rng.random_range(0..4) {
        0 | 1 => {
            let i = rng.random_range(0..n);
            v[i] = if rng.random_bool(0.5) {
                mutate::int(rng)
            } else {
                v[i] + *pick(rng, &[-1, 1, -2, 2, 1000, -1000])
            };
        }
        2 => {
            let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
            v.swap(i, j);
        }
        _ => {
            // a chunk shorter or longer than its shape says
            if rng.random_bool(0.5) {
                v.truncate(rng.random_range(0..n));
            } else {
                v.extend(std::iter::repeat_n(
                    mutate::int(rng),
                    rng.random_range(1..=10),
                ));
            }
        }
    }
    Some(encode_table_chunk(&v))
}

/// A JSON-level mutation of a store's `zarr.json`; for the group's, the attributes digest is
/// recomputed (as a forgery or a writer bug would leave it) most of the time, so that the checks
/// behind it get their turn.
fn store_json(rng: &mut Rand, bytes: &[u8], group: bool) -> Option<Vec<u8>> {
    let Ok(mut doc) = serde_json::from_slice::<serde_json::Value>(bytes) else {
        let mut b = bytes.to_vec();
        mutate::byte_mutation(rng, &mut b, &[], MAX_FILE_BYTES);
        return Some(b);
    };
    if rng.random_ratio(1, 5) {
        let text = mutate::replace_number(rng, &doc.to_string());
        return Some(text.into_bytes());
    }
    mutate::json_mutation(rng, &mut doc);
    if group && rng.random_bool(0.8) {
        if let Some(attrs) = doc.get("attributes").and_then(|a| a.as_object()) {
            let d = lfdrr::lightfield::store::attributes_digest(attrs);
            doc["attributes"]["attributes_digest"] = serde_json::json!(d);
        }
    }
    Some(serde_json::to_vec(&doc).expect("json"))
}

/// Mutates one embedded base64 image of a register body: its NPY header or pixels, or its
/// base64 text.
fn mutate_embedded_image(rng: &mut Rand, doc: &mut serde_json::Value) {
    use base64::Engine;
    let eng = &base64::engine::general_purpose::STANDARD;
    let Some(views) = doc.get_mut("views").and_then(|v| v.as_array_mut()) else {
        return mutate::json_mutation(rng, doc);
    };
    if views.is_empty() {
        return;
    }
    let i = rng.random_range(0..views.len());
    let key = if rng.random_bool(0.7) { "xray" } else { "mask" };
    let Some(s) = views[i].get(key).and_then(|v| v.as_str()) else {
        return;
    };
    let Ok(mut bytes) = eng.decode(s) else {
        return;
    };
    if bytes.starts_with(b"\x93NUMPY") && rng.random_bool(0.7) {
        // the header's dict: shape, descr, fortran_order
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        let end = (10 + hlen).min(bytes.len());
        let header = String::from_utf8_lossy(&bytes[10..end]).into_owned();
        let new = match rng.random_range(0..4) {
            0 => mutate::replace_number(rng, &header),
            1 => {
                let to = *pick(
                    rng,
                    &["'<f8'", "'|u1'", "'<i2'", "'<u4'", "'>f4'", "'<c8'", "''"],
                );
                header.replace("'<f4'", to)
            }
            2 => {
                let to = *pick(
                    rng,
                    &[
                        "(8, 6)",
                        "(1, 6, 8)",
                        "(48,)",
                        "()",
                        "(6, 8, 1)",
                        "(-1, 8)",
                        "(4611686018427387904, 1)",
                        "(9007199254740992, 2048)",
                        "(4294967296, 4294967296)",
                        "(2305843009213693952, 8)",
                    ],
                );
                header.replace("(6, 8)", to)
            }
            _ => header.replace("False", "True"),
        };
        let mut out = bytes[..8].to_vec();
        if rng.random_ratio(1, 5) {
            out[6] = *pick(rng, &[2u8, 3, 4, 0]);
        }
        out.extend_from_slice(&(new.len() as u16).to_le_bytes());
        if out[6] >= 2 {
            out.truncate(8);
            out.extend_from_slice(&(new.len() as u32).to_le_bytes());
        }
        out.extend_from_slice(new.as_bytes());
        out.extend_from_slice(&bytes[end..]);
        bytes = out;
    } else {
        mutate::byte_mutation(rng, &mut bytes, &[], MAX_FILE_BYTES);
    }
    views[i][key] = serde_json::json!(eng.encode(&bytes));
}

/// One raw input for a coverage-guided fuzzer (the cargo-fuzz targets in `fuzz/cargo-fuzz/`):
/// the first byte picks a seed and one of its files, the rest replaces that file's bytes; the
/// reader runs on it with the memory bound armed. Panics are left to propagate (the fuzzer
/// records them); an over-bound allocation is refused, which aborts the process. The seeds are
/// laid out once per process and kind, under the runner's scratch folder.
pub fn run_bytes(kind: Kind, data: &[u8]) -> Outcome {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static LAID_OUT: OnceLock<Mutex<HashMap<Kind, (Target, std::path::PathBuf)>>> = OnceLock::new();
    let mut all = LAID_OUT
        .get_or_init(|| Mutex::new(HashMap::new()))
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let (target, root) = all.entry(kind).or_insert_with(|| {
        let scratch = crate::runner::default_scratch().join(format!("bytes-{}", kind.name()));
        let target = Target::new(kind, &scratch.join("seeds")).expect("the seeds");
        let root = scratch.join("root");
        target.lay_out(&root).expect("the seeds on disk");
        (target, root)
    });
    let Some((&pick_byte, rest)) = data.split_first() else {
        return Outcome::Invalid("empty input".into());
    };
    let seed = pick_byte as usize % target.seeds.len();
    let files = &target.seeds[seed].files;
    let file = (pick_byte as usize / target.seeds.len()) % files.len();
    let case = Case {
        seed,
        files: vec![(files[file].name.clone(), Some(rest.to_vec()))],
    };
    target.apply(root, &case).expect("the input on disk");
    let base = crate::alloc::begin_input(crate::runner::DEFAULT_BOUND_BYTES);
    let outcome = target.run(root, &case);
    crate::alloc::end_input(base);
    target.restore(root, &case).expect("the seed restored");
    outcome
}
