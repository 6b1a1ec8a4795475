//! Seed inputs: small valid files of every format, made here by lfdrr's own writers (MetaImage,
//! DICOM, the light-field store) or byte by byte (NIfTI-1, MetaImage `.mhd` + `.raw`, NPY), so
//! that every seed reads back as a valid volume, field or request before it is mutated.
//!
//! The light-field seeds are built on the CPU, without a bake: a layout is computed from a
//! space and a config, its samples are synthetic, and `bake::write_field` stores it, exactly as a
//! bake would (the open path checks structure, attributes and digests, not sample values).

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use glam::{DMat3, DVec3};
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Frame};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::write_field;
use lfdrr::lightfield::field::{BakeMeta, CommonMeta, CtMeta, Field, FieldMeta};
use lfdrr::lightfield::layout::{
    DirGrid, DppConfig, DppLayout, Layout, Slab2ppConfig, Slab2ppLayout,
};
use lfdrr::lightfield::samples::SampleData;
use lfdrr::lightfield::store::SampleType;
use lfdrr::render::raymarch::TexelFormat;
use lfdrr::volume::{dicom, metaimage, Volume};

/// How a seed file is stored: as is, or gzip-compressed (mutations then act on the
/// decompressed bytes before compressing, or on the compressed bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Codec {
    Plain,
    Gzip,
}

/// One file of a seed: its name relative to the seed's folder, its (decoded) bytes, and codec.
#[derive(Clone, Debug)]
pub struct SeedFile {
    pub name: String,
    pub raw: Vec<u8>,
    pub codec: Codec,
}

impl SeedFile {
    pub fn plain(name: impl Into<String>, raw: Vec<u8>) -> Self {
        SeedFile {
            name: name.into(),
            raw,
            codec: Codec::Plain,
        }
    }

    /// The bytes as they lie on disk.
    pub fn encoded(&self) -> Vec<u8> {
        encode(self.codec, &self.raw)
    }
}

/// `raw` under `codec`.
pub fn encode(codec: Codec, raw: &[u8]) -> Vec<u8> {
    match codec {
        Codec::Plain => raw.to_vec(),
        Codec::Gzip => {
            let mut z = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
            z.write_all(raw).expect("in memory");
            z.finish().expect("in memory")
        }
    }
}

/// A seed: a name (for reports), the file the reader is pointed at (`entry`, relative; `""` for
/// the seed's folder itself) and its files.
#[derive(Clone, Debug)]
pub struct Seed {
    pub name: String,
    pub entry: String,
    pub files: Vec<SeedFile>,
}

/// A small oblique-free CT: random HU in [-1000, 2000], anisotropic spacing, an offset origin.
pub fn small_volume(dims: [usize; 3], seed: u64) -> Volume {
    let mut rng = lfdrr::geometry::space::SplitMix(seed);
    let n = dims[0] * dims[1] * dims[2];
    let hu = (0..n)
        .map(|_| rng.range(-1000.0, 2000.0).round() as f32)
        .collect();
    Volume::new(
        dims,
        [0.7, 0.8, 2.5],
        DVec3::new(-10.0, 20.5, -31.25),
        DMat3::IDENTITY,
        hu,
        None,
    )
    .expect("a valid volume")
}

/// NIfTI-1 sample encodings of the seeds.
#[derive(Clone, Copy, Debug)]
pub enum NiiKind {
    /// float32, sform, little-endian.
    F32Sform,
    /// int16 with scl_slope 0.5 / scl_inter -1024, qform, little-endian.
    I16Qform,
    /// uint8 (HU + 1000 clamped, slope 1, inter -1000), pixdim only, big-endian.
    U8PixdimBigEndian,
}

/// A single-file NIfTI-1 (`n+1`, vox_offset 352) of `vol` (axis-aligned LPS axes: the RAS sform
/// is diag(-sx, -sy, sz)).
pub fn nifti_bytes(vol: &Volume, kind: NiiKind) -> Vec<u8> {
    let be = matches!(kind, NiiKind::U8PixdimBigEndian);
    let mut h = vec![0u8; 352];
    let i16b = |v: i16| if be { v.to_be_bytes() } else { v.to_le_bytes() };
    let i32b = |v: i32| if be { v.to_be_bytes() } else { v.to_le_bytes() };
    let f32b = |v: f32| if be { v.to_be_bytes() } else { v.to_le_bytes() };
    let put = |h: &mut Vec<u8>, at: usize, b: &[u8]| h[at..at + b.len()].copy_from_slice(b);
    put(&mut h, 0, &i32b(348));
    let dim = [3, vol.dims[0], vol.dims[1], vol.dims[2], 1, 1, 1, 1];
    for (n, d) in dim.iter().enumerate() {
        put(&mut h, 40 + 2 * n, &i16b(*d as i16));
    }
    let (datatype, bitpix, slope, inter) = match kind {
        NiiKind::F32Sform => (16i16, 32i16, 1.0f32, 0.0f32),
        NiiKind::I16Qform => (4, 16, 0.5, -1024.0),
        NiiKind::U8PixdimBigEndian => (2, 8, 1.0, -1000.0),
    };
    put(&mut h, 70, &i16b(datatype));
    put(&mut h, 72, &i16b(bitpix));
    let s = vol.spacing_mm;
    for (n, p) in [1.0, s[0], s[1], s[2], 0.0, 0.0, 0.0, 0.0]
        .iter()
        .enumerate()
    {
        put(&mut h, 76 + 4 * n, &f32b(*p as f32));
    }
    put(&mut h, 108, &f32b(352.0));
    put(&mut h, 112, &f32b(slope));
    put(&mut h, 116, &f32b(inter));
    h[123] = 2; // xyzt_units: mm
    let o = vol.world_from_voxel.w_axis.truncate();
    let ras_o = [-o.x, -o.y, o.z];
    match kind {
        NiiKind::F32Sform => {
            put(&mut h, 254, &i16b(1));
            let rows = [
                [-s[0], 0.0, 0.0, ras_o[0]],
                [0.0, -s[1], 0.0, ras_o[1]],
                [0.0, 0.0, s[2], ras_o[2]],
            ];
            for (r, row) in rows.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    put(&mut h, 280 + 16 * r + 4 * c, &f32b(*v as f32));
                }
            }
        }
        NiiKind::I16Qform => {
            // RAS rotation diag(-1, -1, 1) = 180 degrees about z: quaternion (0, 0, 0, 1).
            put(&mut h, 252, &i16b(1));
            for (n, v) in [0.0, 0.0, 1.0, ras_o[0], ras_o[1], ras_o[2]]
                .iter()
                .enumerate()
            {
                put(&mut h, 256 + 4 * n, &f32b(*v as f32));
            }
        }
        NiiKind::U8PixdimBigEndian => {}
    }
    put(&mut h, 344, b"n+1\0");
    for v in &vol.hu {
        match kind {
            NiiKind::F32Sform => h.extend_from_slice(&f32b(*v)),
            NiiKind::I16Qform => h.extend_from_slice(&i16b(((v - inter) / slope).round() as i16)),
            NiiKind::U8PixdimBigEndian => h.push((v + 1000.0).clamp(0.0, 255.0) as u8),
        }
    }
    h
}

/// The NIfTI seeds: three encodings and a gzip-compressed one.
pub fn nifti_seeds() -> Vec<Seed> {
    let vol = small_volume([6, 5, 4], 1);
    let one = |name: &str, file: &str, kind: NiiKind, codec: Codec| Seed {
        name: name.into(),
        entry: file.into(),
        files: vec![SeedFile {
            name: file.into(),
            raw: nifti_bytes(&vol, kind),
            codec,
        }],
    };
    vec![
        one("f32-sform", "ct.nii", NiiKind::F32Sform, Codec::Plain),
        one("i16-qform", "ct.nii", NiiKind::I16Qform, Codec::Plain),
        one("u8-be", "ct.nii", NiiKind::U8PixdimBigEndian, Codec::Plain),
        one("f32-sform-gz", "ct.nii.gz", NiiKind::F32Sform, Codec::Gzip),
    ]
}

/// The MetaImage seeds: lfdrr's own `.mha` (float32, LOCAL), an `.mhd` with int16 `.raw`
/// beside it (HeaderSize 0, an oblique TransformMatrix), and a zlib-compressed `.mha`.
pub fn metaimage_seeds(scratch: &Path) -> Result<Vec<Seed>> {
    let vol = small_volume([6, 5, 4], 2);
    let mha = scratch.join("seed.mha");
    metaimage::write_mha(&mha, &vol)?;
    let mha_bytes = std::fs::read(&mha)?;
    std::fs::remove_file(&mha)?;

    let [nx, ny, nz] = vol.dims;
    let header = |extra: &str, data: &str| {
        format!(
            "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n\
             {extra}TransformMatrix = 0.6 0.8 0 -0.8 0.6 0 0 0 1\nOffset = 1.5 -2 3\n\
             ElementSpacing = 0.7 0.8 2.5\nDimSize = {nx} {ny} {nz}\nElementType = MET_SHORT\n\
             ElementDataFile = {data}\n"
        )
    };
    let shorts: Vec<u8> = vol
        .hu
        .iter()
        .flat_map(|v| (*v as i16).to_le_bytes())
        .collect();
    let mhd = header("HeaderSize = 0\n", "ct.raw");

    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::fast());
    z.write_all(&shorts)?;
    let zdata = z.finish()?;
    let mut zmha = header(
        &format!(
            "CompressedData = True\nCompressedDataSize = {}\n",
            zdata.len()
        ),
        "LOCAL",
    )
    .into_bytes();
    zmha.extend_from_slice(&zdata);

    Ok(vec![
        Seed {
            name: "mha-f32".into(),
            entry: "ct.mha".into(),
            files: vec![SeedFile::plain("ct.mha", mha_bytes)],
        },
        Seed {
            name: "mhd-raw-i16".into(),
            entry: "ct.mhd".into(),
            files: vec![
                SeedFile::plain("ct.mhd", mhd.into_bytes()),
                SeedFile::plain("ct.raw", shorts),
            ],
        },
        Seed {
            name: "mha-zlib".into(),
            entry: "ct.mha".into(),
            files: vec![SeedFile::plain("ct.mha", zmha)],
        },
    ])
}

/// Every file under `dir`, relative names (with `/`), sorted.
pub fn read_tree(dir: &Path) -> Result<Vec<SeedFile>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).with_context(|| d.display().to_string())? {
            let p = e?.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir)?.to_string_lossy().replace('\\', "/");
                out.push(SeedFile::plain(rel, std::fs::read(&p)?));
            }
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// The DICOM seeds: a three-slice series and a single slice, written by `dicom::write_series`.
pub fn dicom_seeds(scratch: &Path) -> Result<Vec<Seed>> {
    let mut seeds = Vec::new();
    for (name, dims) in [("series-3", [4, 3, 3]), ("single-slice", [5, 4, 1])] {
        let dir = scratch.join(format!("dicom-seed-{name}"));
        let _ = std::fs::remove_dir_all(&dir);
        dicom::write_series(&dir, &small_volume(dims, 3))?;
        seeds.push(Seed {
            name: name.into(),
            entry: String::new(),
            files: read_tree(&dir)?,
        });
        std::fs::remove_dir_all(&dir)?;
    }
    Ok(seeds)
}

/// The projection space of the light-field seeds: coarse, so that their layouts are small.
pub fn seed_space() -> ProjectionSpace {
    ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    }
}

/// The CT the light-field seeds claim to be baked from.
pub fn seed_ct() -> Volume {
    let dims = [8, 8, 8];
    let hu = vec![0.0; 512];
    Volume::new(
        dims,
        [20.0; 3],
        DVec3::splat(-70.0),
        DMat3::IDENTITY,
        hu,
        None,
    )
    .expect("a valid volume")
}

/// The synthetic samples of a seed field: a smooth ramp in mm, stored as `t`.
fn seed_samples(n: u64, t: SampleType, scale: f32) -> SampleData {
    let values: Vec<f32> = (0..n).map(|i| (i % 997) as f32 * 0.25).collect();
    SampleData::quantize(&values, t, scale).0
}

fn field_of<L: Layout>(layout: L, t: SampleType, scale: f32) -> (Field<L>, SampleData) {
    let vol = seed_ct();
    let frame = Frame::of(&BeamGeometry::reference(vol.center_mm()));
    let meta = FieldMeta::of(
        &layout,
        &frame,
        CtMeta::of(&vol),
        BakeMeta::new(0.5, Sampling::Manual, TexelFormat::R32Float),
        t,
        scale,
    );
    let samples = seed_samples(layout.total_samples(), t, scale);
    let field = Field {
        meta,
        layout,
        samples: samples.clone(),
        bone: None,
        bytes_on_disk: 0,
    };
    (field, samples)
}

/// The 2PP seed field's layout.
pub fn seed_2pp() -> Slab2ppLayout {
    Slab2ppLayout::new(
        &seed_space(),
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 16.0,
            uv_step_mm: 16.0,
        },
    )
    .expect("the seed layout")
}

/// The DPP seed field's layout.
pub fn seed_dpp() -> DppLayout {
    DppLayout::new(
        &seed_space(),
        DppConfig {
            grid: DirGrid::EqualArea,
            dir_step_deg: 4.0,
            pos_step_mm: 16.0,
        },
    )
    .expect("the seed layout")
}

/// The shared attributes of the 2PP seed: what the service checks requests against.
pub fn seed_meta() -> CommonMeta {
    field_of(seed_2pp(), SampleType::F16, 1.0).0.meta.common
}

/// The store seeds: a 2PP field of f16 samples and a DPP (equal-area) field of u16 samples,
/// each as `lfdrr render --lf` opens it.
pub fn store_seeds(scratch: &Path) -> Result<Vec<Seed>> {
    let mut seeds = Vec::new();
    let make = |name: &str, write: &dyn Fn(&Path) -> lfdrr::Result<()>| -> Result<Seed> {
        let dir = scratch.join(format!("store-seed-{name}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        write(&dir.join("lf.zarr"))?;
        let seed = Seed {
            name: name.into(),
            entry: "lf.zarr".into(),
            files: read_tree(&dir)?,
        };
        std::fs::remove_dir_all(&dir)?;
        Ok(seed)
    };
    seeds.push(make("2pp-f16", &|p| {
        let (f, s) = field_of(seed_2pp(), SampleType::F16, 1.0);
        write_field(p, &f, &s)
    })?);
    seeds.push(make("dpp-equal-area-u16", &|p| {
        let (f, s) = field_of(seed_dpp(), SampleType::U16, 0.01);
        write_field(p, &f, &s)
    })?);
    Ok(seeds)
}

/// An NPY (version 1) of a `rows x cols` float32 image.
pub fn npy_f32(rows: usize, cols: usize, value: impl Fn(usize) -> f32) -> Vec<u8> {
    let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    let mut header = dict.into_bytes();
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(b' ');
    }
    header.push(b'\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(&header);
    for i in 0..rows * cols {
        out.extend_from_slice(&value(i).to_le_bytes());
    }
    out
}

/// The request seeds: `POST /v1/drr`, `/v1/drr/batch` and `/v1/register` bodies that the checks
/// accept against [`seed_meta`] (the file name names the endpoint).
pub fn api_seeds() -> Vec<Seed> {
    use base64::Engine;
    let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let drr = serde_json::json!({
        "field": "chest", "pose": [1.0, -0.5, 0.25, 2.0, -3.0, 1.5], "format": "f32",
        "quantity": "wepl", "mu_water": 0.02,
        "detector": {"pixels": [16, 12], "field_mm": [120.0, 90.0], "sid_mm": 1500.0},
        "fallback": "none"
    });
    let batch = serde_json::json!({
        "field": "chest", "poses": [[0, 0, 0, 0, 0, 0], [1, 2, 3, 4, 5, 6], [-1, 0, 1, 0, -2, 0]],
        "quantity": "intensity", "detector": {"pixels": [8, 8], "field_mm": [100.0, 100.0]},
        "format": "npy"
    });
    let (cols, rows) = (8, 6);
    let xray = npy_f32(rows, cols, |i| 10.0 + i as f32 * 0.5);
    let mask = npy_f32(rows, cols, |i| (i % 3 != 0) as u8 as f32);
    let raw: Vec<u8> = (0..cols * rows)
        .flat_map(|i| (i as f32 + 1.0).to_le_bytes())
        .collect();
    let register = serde_json::json!({
        "views": [
            {"field": "chest", "xray": b64(&xray), "mask": b64(&mask),
             "detector": {"pixels": [cols, rows], "field_mm": [80.0, 60.0]}},
            {"field": "chest", "xray": b64(&raw), "xray_encoding": "f32",
             "detector": {"pixels": [cols, rows], "field_mm": [80.0, 60.0], "sid_mm": 1600.0}}
        ],
        "init": [0, 0, 0, 1, 1, 1], "similarity": "gc", "xray_quantity": "intensity", "i0": 100.0,
        "levels": [2, 1], "max_iters": 50, "tolerance": 1e-6, "initial_step": [1.0, 2.0],
        "fallback": "clamp"
    });
    [("drr", drr), ("batch", batch), ("register", register)]
        .into_iter()
        .map(|(name, body)| Seed {
            name: name.into(),
            entry: format!("{name}.json"),
            files: vec![SeedFile::plain(
                format!("{name}.json"),
                serde_json::to_vec_pretty(&body).expect("json"),
            )],
        })
        .collect()
}
