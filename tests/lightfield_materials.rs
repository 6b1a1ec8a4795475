//! Two-material light fields against the two-material ray-march that baked them: 2PP and DPP,
//! f16 and f32, on the GPU and CPU renderers, at one energy and of a spectrum. Also: the first
//! channel of such a field is a one-material field sample for sample, and a field of one
//! material refuses a beam through two.

mod common;

use std::path::Path;

use common::gpu;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Detector, Frame, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::cpu_render::CpuField;
use lfdrr::lightfield::field::AnyField;
use lfdrr::lightfield::layout::FanBeam;
use lfdrr::lightfield::layout::{
    DirGrid, DppConfig, DppLayout, Layout, Slab2ppConfig, Slab2ppLayout,
};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::lightfield::store::SampleType;
use lfdrr::metrics::compare;
use lfdrr::physics::{Beam, Material, Quantity, Spectrum};
use lfdrr::render::materials::{beam_map, PartProjectors};
use lfdrr::render::projector::Raymarch;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::render::DensityPart;
use lfdrr::request::Fallback;
use lfdrr::volume::Volume;

fn space() -> ProjectionSpace {
    common::small_space()
}

fn geometry(vol: &Volume) -> BeamGeometry {
    let sp = space();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(40, 40, sp.field_mm, sp.d_si_mm, 1600.0).unwrap();
    geo
}

fn poses() -> [Pose; 3] {
    [
        Pose::IDENTITY,
        Pose::new([2.0, -1.0, 3.0], [4.0, -2.0, 1.0]),
        Pose::new([-3.0, 2.0, -1.0], [-5.0, 3.0, -4.0]),
    ]
}

/// The water model first (its error is the yardstick of the others), then one energy and a
/// spectrum through two materials.
fn beams() -> [Beam; 3] {
    [
        Beam::new(0.02, None, None, None).unwrap(),
        Beam::new(0.02, Some(60.0), None, None).unwrap(),
        Beam::new(0.02, None, Some(Spectrum::parse("70kvp").unwrap()), None).unwrap(),
    ]
}

/// Bakes `layout` of `vol` at `path`, of two materials when `bone` is given.
fn bake_it<L: Layout>(
    ctx: &lfdrr::gpu::GpuContext,
    vol: &Volume,
    layout: &L,
    sample_type: SampleType,
    two: bool,
    path: &Path,
) {
    let (dev, q) = (&ctx.device, &ctx.queue);
    let gv = GpuVolume::upload(dev, q, vol, TexelFormat::R32Float).unwrap();
    let bone = GpuVolume::upload_part(
        dev,
        q,
        vol,
        DensityPart::Of(Material::Bone),
        TexelFormat::R32Float,
        true,
    )
    .unwrap();
    let frame = Frame::of(&geometry(vol));
    let mut ct = BakeCt::new(vol, &gv, &frame);
    if two {
        ct = ct.with_bone(&bone);
    }
    let baker = GpuBaker::<L>::new(dev, Sampling::Manual).unwrap();
    let opts = BakeOptions {
        sample_type,
        ..BakeOptions::default()
    };
    bake(dev, q, &baker, &ct, layout, path, &opts).unwrap();
}

/// The two-material ray-march's images of `beam` (the baker's kernel and step).
fn raymarch(ctx: &lfdrr::gpu::GpuContext, vol: &Volume, beam: &Beam) -> Vec<f32> {
    let (dev, q) = (&ctx.device, &ctx.queue);
    let march = GpuRaymarcher::new(dev, Sampling::Manual).unwrap();
    let volumes: Vec<GpuVolume> = DensityPart::for_beam(beam)
        .into_iter()
        .map(|p| GpuVolume::upload_part(dev, q, vol, p, TexelFormat::R32Float, true).unwrap())
        .collect();
    let parts = PartProjectors {
        parts: volumes
            .iter()
            .map(|volume| Raymarch::new(dev, q, &march, volume, 0.5))
            .collect(),
    };
    parts
        .render(
            &beam_map(beam, vol),
            Quantity::LineIntegral,
            &geometry(vol),
            &poses(),
        )
        .unwrap()
}

/// The field at `path`, rendered where `choice` says.
fn open(ctx: &lfdrr::gpu::GpuContext, path: &Path, choice: DeviceChoice) -> FieldSession {
    let (dev, q) = (&ctx.device, &ctx.queue);
    FieldSession::open(dev, q, path, None, &Renderers::default(), choice).unwrap()
}

/// The field's line-integral images of `beam` at the test poses.
fn render_beam(
    ctx: &lfdrr::gpu::GpuContext,
    session: &FieldSession,
    vol: &Volume,
    beam: &Beam,
) -> lfdrr::Result<Vec<f32>> {
    let (dev, q, geo) = (&ctx.device, &ctx.queue, geometry(vol));
    let map = session.beam_map(beam);
    let refuse = Fallback::Refuse;
    let line = Quantity::LineIntegral;
    Ok(session
        .render_beam(dev, q, &geo, &poses(), refuse, &map, line)?
        .0)
}

fn check_layout<L: Layout>(what: &str, layout: &L) {
    let ctx = gpu();
    let vol = common::small_thorax();
    let d = common::scratch("lightfield_materials", what);
    let references: Vec<Vec<f32>> = beams().iter().map(|b| raymarch(&ctx, &vol, b)).collect();
    for sample_type in [SampleType::F32, SampleType::F16] {
        let path = d.join(format!("{what}-{sample_type}.zarr"));
        bake_it(&ctx, &vol, layout, sample_type, true, &path);
        // Per beam, the GPU renderer's image (its channels mapped on the device), for the CPU
        // renderer's to equal.
        let mut on_gpu: Vec<Vec<f32>> = Vec::new();
        for choice in [DeviceChoice::Gpu, DeviceChoice::Cpu] {
            let session = open(&ctx, &path, choice);
            assert!(session.has_materials());
            let mut water_rel_l2 = 0.0;
            for (k, (beam, reference)) in beams().iter().zip(&references).enumerate() {
                let img = render_beam(&ctx, &session, &vol, beam).unwrap();
                if choice == DeviceChoice::Gpu {
                    on_gpu.push(img.clone());
                } else {
                    // The same taps, the same table: equal but for f32 rounding.
                    let a = compare(&img, &on_gpu[k]);
                    assert!(
                        a.max_abs < 1e-5,
                        "{what} {sample_type}, {}: GPU and CPU renderers differ by {}",
                        beam.describe(),
                        a.max_abs
                    );
                }
                let a = compare(&img, reference);
                let sum = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>();
                let ratio = sum(&img) / sum(reference);
                let peak = reference.iter().cloned().fold(0.0, f32::max);
                eprintln!(
                    "{what} {sample_type} {choice}, {}: sum ratio {ratio:.5}, rel L2 {:.2e}, \
                     max |d| {:.3} (of values up to {peak:.2})",
                    beam.describe(),
                    a.rel_l2,
                    a.max_abs
                );
                // Through two materials the field errs as it does for the water model: the
                // same taps of two channels.
                if !beam.two_materials() {
                    water_rel_l2 = a.rel_l2;
                }
                assert!(
                    (ratio - 1.0).abs() < 5e-3
                        && a.rel_l2 < 1.5 * water_rel_l2 + 1e-3
                        && a.max_abs < 0.1 * peak as f64,
                    "{what} {sample_type} {choice}, {}: ratio {ratio}, rel L2 {} (water model \
                     {water_rel_l2}), max |d| {}",
                    beam.describe(),
                    a.rel_l2,
                    a.max_abs
                );
            }
        }
    }
}

#[test]
fn a_2pp_field_of_two_materials_renders_their_beams() {
    let layout = Slab2ppLayout::new(
        &space(),
        Slab2ppConfig {
            z_st_mm: -60.0,
            z_uv_mm: 60.0,
            st_step_mm: 4.0,
            uv_step_mm: 4.0,
        },
    )
    .unwrap();
    check_layout("2pp", &layout);
}

#[test]
fn a_dpp_field_of_two_materials_renders_their_beams() {
    let config = DppConfig {
        grid: DirGrid::EqualArea,
        dir_step_deg: 2.0,
        pos_step_mm: 5.0,
    };
    check_layout("dpp", &DppLayout::new(&space(), config).unwrap());
}

#[test]
fn the_first_channel_is_the_one_material_field_and_one_material_refuses_a_beam() {
    let ctx = gpu();
    let vol = common::small_thorax();
    let d = common::scratch("lightfield_materials", "channels");
    let layout = Slab2ppLayout::new(
        &space(),
        Slab2ppConfig {
            z_st_mm: -60.0,
            z_uv_mm: 60.0,
            st_step_mm: 8.0,
            uv_step_mm: 8.0,
        },
    )
    .unwrap();
    let (one, two) = (d.join("one.zarr"), d.join("two.zarr"));
    bake_it(&ctx, &vol, &layout, SampleType::F16, false, &one);
    bake_it(&ctx, &vol, &layout, SampleType::F16, true, &two);
    let (a, mut b) = (
        AnyField::open(&one, Some(&vol)).unwrap(),
        AnyField::open(&two, Some(&vol)).unwrap(),
    );
    // A CT split by another bone-fraction curve is refused by the two-material field only.
    let other = lfdrr::physics::BoneFraction::new("other", vec![(0.0, 0.0), (500.0, 1.0)]).unwrap();
    let split_otherwise = vol.clone().with_bone_fraction(other);
    let e = AnyField::open(&two, Some(&split_otherwise))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bone fraction default") && e.contains("(other)"),
        "{e}"
    );
    AnyField::open(&one, Some(&split_otherwise)).unwrap();
    assert_eq!(a.samples().to_le_bytes(), b.samples().to_le_bytes());
    assert!(a.common().materials.is_none());
    let m = b
        .common()
        .materials
        .clone()
        .expect("two materials recorded");
    assert_eq!(m.channels, ["total", "bone"]);
    // The CPU renderer's one pass over both channels gives each channel's own render, bit for
    // bit.
    let fans: Vec<FanBeam> = (poses().iter())
        .map(|p| FanBeam::from(&geometry(&vol).ray_fan_beam(p)))
        .collect();
    let both = CpuField::of_field(b.clone())
        .unwrap()
        .render_two(&fans, 40, 40)
        .expect("two channels");
    let bone_alone = CpuField::of_field(b.clone().take_bone_channel().unwrap())
        .unwrap()
        .render(&fans, 40, 40);
    let total_alone = CpuField::of_field(a.clone()).unwrap().render(&fans, 40, 40);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let (t2, b2): (Vec<f32>, Vec<f32>) = both.chunks_exact(2).map(|p| (p[0], p[1])).unzip();
    assert_eq!(bits(&t2), bits(&total_alone));
    assert_eq!(bits(&b2), bits(&bone_alone));
    let bone = b.take_bone_channel().expect("a bone channel");
    let (total_max, bone_max) = (b.samples().max_mm(), bone.samples().max_mm());
    assert!(
        bone_max > 10.0 && bone_max < total_max,
        "the phantom's bone: {bone_max} of {total_max}"
    );
    // Every bone path is at most the whole path along the same line.
    let (t, bn) = (b.samples(), bone.samples());
    assert!((0..t.len()).all(|i| bn.fetch(i) <= t.fetch(i) + 0.01));
    let session = open(&ctx, &one, DeviceChoice::Cpu);
    let e = render_beam(&ctx, &session, &vol, &beams()[1])
        .unwrap_err()
        .to_string();
    assert!(e.contains("water-equivalent path lengths only"), "{e}");
}

/// A registration scores the beam's line integral: an X-ray of a spectrum (the two-material
/// ray-march at a known pose) is registered from the two-material field and by the ray-march
/// of the CT's parts with that spectrum, and matches better than the water model can.
#[test]
fn a_polychromatic_xray_registers_with_its_beam() {
    use lfdrr::register::request::{FieldRef, Method, RegisterRequest, Resources, XrayInput};
    use lfdrr::register::xray::Image;
    use lfdrr::request::{GeometrySpec, Limits};

    let ctx = gpu();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let vol = common::small_thorax();
    let d = common::scratch("lightfield_materials", "register");
    let layout = Slab2ppLayout::new(
        &space(),
        Slab2ppConfig {
            z_st_mm: -60.0,
            z_uv_mm: 60.0,
            st_step_mm: 4.0,
            uv_step_mm: 4.0,
        },
    )
    .unwrap();
    let path = d.join("two.zarr");
    bake_it(&ctx, &vol, &layout, SampleType::F32, true, &path);
    let session = open(&ctx, &path, DeviceChoice::Auto);
    // The GPU renderer's session too: its DRRs mapped and scored on the device.
    let on_gpu = open(&ctx, &path, DeviceChoice::Gpu);
    let spectrum = Spectrum::parse("70kvp").unwrap();
    let beam = Beam::new(0.02, None, Some(spectrum.clone()), None).unwrap();
    let truth = Pose::new([1.0, -0.5, 0.5], [2.0, -1.5, 1.0]);
    let geo = geometry(&vol);
    let xray = {
        let march = GpuRaymarcher::new(dev, Sampling::Manual).unwrap();
        let volumes: Vec<GpuVolume> = DensityPart::for_beam(&beam)
            .into_iter()
            .map(|p| GpuVolume::upload_part(dev, q, &vol, p, TexelFormat::R32Float, true).unwrap())
            .collect();
        let parts = volumes
            .iter()
            .map(|volume| Raymarch::new(dev, q, &march, volume, 0.5))
            .collect();
        let map = beam_map(&beam, &vol);
        let px = PartProjectors { parts }
            .render(&map, Quantity::LineIntegral, &geo, &[truth])
            .unwrap();
        Image {
            cols: geo.detector.cols,
            rows: geo.detector.rows,
            pixels: px,
        }
    };
    let points = lfdrr::register::mtre_points(100.0);
    let spec = GeometrySpec {
        field_mm: Some(space().field_mm),
        ..GeometrySpec::default()
    };
    let init = Pose::new([0.0, 0.5, 0.0], [0.0, 0.0, 0.0]);
    let run = |method: Method, spectrum: Option<Spectrum>, session: &FieldSession| {
        let with_field = method == Method::Lightfield;
        let meta = [FieldRef {
            meta: &session.meta,
            has_ct: false,
        }];
        let req = RegisterRequest {
            xrays: vec![XrayInput::of_image("xray", xray.clone())],
            fields: if with_field { meta.to_vec() } else { vec![] },
            ct: (!with_field).then_some(&vol),
            method: Some(method),
            geometry: vec![spec.clone()],
            init,
            spectrum,
            ..RegisterRequest::default()
        };
        let checked = req.check(&Limits::default()).unwrap();
        let sessions = [session];
        let on = Resources {
            gpu: Some((dev, q)),
            sessions: if with_field { &sessions } else { &[] },
            ct: Some(&vol),
            ..Resources::default()
        };
        let r = checked.run(on, &mut |_| {}).unwrap();
        let got = Pose::from_array(r.outcome.pose);
        let mtre = got.mtre_mm(&truth, &points);
        // One view leaves the depth (tz) loose: the bar is on the other five.
        let (p, t) = (r.outcome.pose, truth.to_array());
        let in_plane = (0..5).map(|i| (p[i] - t[i]).abs()).fold(0.0, f64::max);
        println!(
            "{method} {}: {got}, ncc {:.6}, mTRE {mtre:.3} mm, worst of rx..ty {in_plane:.3}, \
             {} DRRs",
            r.beam, r.outcome.similarity, r.outcome.drrs
        );
        (r, in_plane)
    };
    let (gpu_poly, gpu_in_plane) = run(Method::Lightfield, Some(spectrum.clone()), &on_gpu);
    assert!(gpu_poly.outcome.converged && gpu_in_plane < 0.1);
    for method in [Method::Lightfield, Method::Raymarch] {
        let (poly, in_plane) = run(method, Some(spectrum.clone()), &session);
        let (water, _) = run(method, None, &session);
        assert!(poly.beam.contains("70kvp"), "{}", poly.beam);
        assert!(water.beam.contains("water-equivalent"), "{}", water.beam);
        assert!(poly.outcome.converged, "{method}");
        // Its own beam explains the X-ray: the similarity at the optimum is higher than the
        // water model's (whose bone is too faint) and the pose is found (in the plane: one
        // view leaves the depth loose).
        let (s_poly, s_water) = (poly.outcome.similarity, water.outcome.similarity);
        assert!(
            s_poly > 0.9995 && s_poly > s_water,
            "{method}: {s_poly} vs {s_water}"
        );
        assert!(in_plane < 0.1, "{method}: {in_plane:.3} deg or mm off");
    }
    // A field of one material refuses the beam by name, before anything runs.
    let one = d.join("one.zarr");
    bake_it(&ctx, &vol, &layout, SampleType::F16, false, &one);
    let one = open(&ctx, &one, DeviceChoice::Auto);
    let req = RegisterRequest {
        xrays: vec![XrayInput::of_image("xray", xray.clone())],
        fields: vec![FieldRef {
            meta: &one.meta,
            has_ct: false,
        }],
        geometry: vec![spec.clone()],
        energy_kev: Some(60.0),
        ..RegisterRequest::default()
    };
    let e = req.check(&Limits::default()).unwrap_err().to_string();
    assert!(e.contains("water-equivalent path lengths only"), "{e}");
}
