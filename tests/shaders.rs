//! Every WGSL file is composed and validated by naga (no GPU needed), and every host struct's
//! size matches naga's layout of its WGSL twin.

use lfdrr::gpu::kernel::Slot;
use lfdrr::gpu::shaders::{compose_with, validate, Sampling, SOURCES, VARIANTS};

/// Top-level entry files (the ones with a `@compute` entry point).
fn entries() -> Vec<&'static str> {
    SOURCES
        .iter()
        .filter(|(n, _)| !n.starts_with("shared/"))
        .map(|(n, _)| *n)
        .collect()
}

#[test]
fn every_shader_validates_in_every_variant() {
    assert!(!entries().is_empty());
    let (samplers, samples, pages) = (VARIANTS[0].1, VARIANTS[1].1, VARIANTS[2].1);
    assert_eq!(VARIANTS[2].0, "shared/pages.wgsl");
    for entry in entries() {
        for sampler in samplers {
            for sample in samples {
                for page in pages {
                    let subs = [
                        ("SAMPLER", *sampler),
                        ("SAMPLES", *sample),
                        ("shared/pages.wgsl", *page),
                    ];
                    let wgsl = compose_with(entry, &subs).unwrap();
                    validate(entry, &wgsl).unwrap_or_else(|e| panic!("{entry} {subs:?}: {e}"));
                }
            }
        }
    }
}

#[test]
fn every_wgsl_file_on_disk_is_embedded() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut on_disk = Vec::new();
    for sub in ["", "shared"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "wgsl") {
                let rel = p
                    .strip_prefix(&dir)
                    .unwrap()
                    .to_string_lossy()
                    .replace('\\', "/");
                on_disk.push(rel);
            }
        }
    }
    for f in &on_disk {
        assert!(
            SOURCES.iter().any(|(n, _)| n == f),
            "shaders/{f} is not listed in lfdrr::gpu::shaders::SOURCES"
        );
    }
}

/// Size and member offsets (by name) of the WGSL struct `name` in `entry`, from naga's layouter.
fn wgsl_layout(entry: &str, name: &str) -> (u32, Vec<(String, u32)>) {
    let wgsl = compose_with(
        entry,
        &[
            ("SAMPLER", Sampling::Hardware.include()),
            ("SAMPLES", "shared/samples_f32.wgsl"),
        ],
    )
    .unwrap();
    let module = validate(entry, &wgsl).unwrap();
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let (handle, ty) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{name} not in {entry}"));
    let naga::TypeInner::Struct { members, .. } = &ty.inner else {
        panic!("{name} is not a struct");
    };
    let offsets = members
        .iter()
        .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
        .collect();
    (layouter[handle].size, offsets)
}

/// Asserts that a host mirror has the WGSL struct's size and, member by member, its offsets.
macro_rules! check_mirror {
    ($entry:expr, $wgsl:expr, $host:ty, [$($field:ident),* $(,)?]) => {{
        let (size, offsets) = wgsl_layout($entry, $wgsl);
        assert_eq!(size as usize, std::mem::size_of::<$host>(), "size of {} in {}", $wgsl, $entry);
        let host: Vec<(String, u32)> = vec![
            $((stringify!($field).to_string(), std::mem::offset_of!($host, $field) as u32)),*
        ];
        assert_eq!(offsets, host, "member offsets of {} in {}", $wgsl, $entry);
    }};
}

#[test]
fn every_host_mirror_matches_naga_layout() {
    use lfdrr::gpu::profile::FloorParams;
    use lfdrr::lightfield::layout::dpp::DppParams;
    use lfdrr::lightfield::layout::two_plane::SlabParams;
    use lfdrr::lightfield::layout::{BakeHeader, FanBeam, RenderHeader, WindowGpu};
    use lfdrr::register::similarity::SimParams;
    use lfdrr::render::raymarch::{FanParams, MarchParams};
    check_mirror!(
        "floor.wgsl",
        "FloorParams",
        FloorParams,
        [n_words, n_threads, _pad0, _pad1]
    );
    check_mirror!(
        "beam_map.wgsl",
        "BeamParams",
        lfdrr::render::beam_map::BeamParams,
        [n_px, map, quantity, side, stride, _pad0, _pad1, _pad2, range, mu]
    );
    check_mirror!(
        "similarity.wgsl",
        "SimParams",
        SimParams,
        [
            cols,
            rows,
            n_images,
            measure,
            groups_per_image,
            _pad0,
            _pad1,
            _pad2
        ]
    );
    check_mirror!(
        "raymarch.wgsl",
        "MarchParams",
        MarchParams,
        [dims, cols, rows, n_fans, _pad0, step_vox, _pad1, _pad2, _pad3]
    );
    check_mirror!(
        "raymarch.wgsl",
        "FanParams",
        FanParams,
        [
            source_vox,
            pixel00_vox,
            col_step_vox,
            row_step_vox,
            pixel00_rel_mm,
            col_step_mm,
            row_step_mm
        ]
    );
    for entry in ["bake_2pp.wgsl", "render_2pp.wgsl"] {
        check_mirror!(
            entry,
            "SlabParams",
            SlabParams,
            [st_first, st_count, st_step_mm, uv_step_mm, z_st_mm, z_uv_mm]
        );
    }
    for entry in ["bake_dpp.wgsl", "render_dpp.wgsl"] {
        check_mirror!(
            entry,
            "DppParams",
            DppParams,
            [
                dir_first,
                dir_count,
                dir_step,
                pos_step_mm,
                equal_area,
                _pad
            ]
        );
    }
    for entry in ["bake_2pp.wgsl", "render_dpp.wgsl"] {
        check_mirror!(entry, "WindowGpu", WindowGpu, [offset, u0, v0, nu, nv]);
    }
    for entry in ["render_2pp.wgsl", "render_dpp.wgsl"] {
        check_mirror!(
            entry,
            "FanBeam",
            FanBeam,
            [source, pixel00, col_step, row_step]
        );
    }
    // The stage uniforms are the layout's lattice followed by the stage's header.
    let lattices = [
        ("2pp", std::mem::size_of::<SlabParams>()),
        ("dpp", std::mem::size_of::<DppParams>()),
    ];
    let render_header = [
        ("cols", std::mem::offset_of!(RenderHeader, cols)),
        ("rows", std::mem::offset_of!(RenderHeader, rows)),
        ("n_fans", std::mem::offset_of!(RenderHeader, n_fans)),
        ("scale", std::mem::offset_of!(RenderHeader, scale)),
    ];
    let bake_header = [
        (
            "voxel_from_beam",
            std::mem::offset_of!(BakeHeader, voxel_from_beam),
        ),
        ("dims", std::mem::offset_of!(BakeHeader, dims)),
        (
            "first_window",
            std::mem::offset_of!(BakeHeader, first_window),
        ),
        ("n_windows", std::mem::offset_of!(BakeHeader, n_windows)),
        ("block_start", std::mem::offset_of!(BakeHeader, block_start)),
        ("step_vox", std::mem::offset_of!(BakeHeader, step_vox)),
        ("run_windows", std::mem::offset_of!(BakeHeader, run_windows)),
        ("n_runs", std::mem::offset_of!(BakeHeader, n_runs)),
        ("run_stride", std::mem::offset_of!(BakeHeader, run_stride)),
        (
            "across_windows",
            std::mem::offset_of!(BakeHeader, across_windows),
        ),
    ];
    for (stage, name, header, header_size) in [
        (
            "render",
            "RenderParams",
            &render_header[..],
            std::mem::size_of::<RenderHeader>(),
        ),
        (
            "bake",
            "BakeParams",
            &bake_header[..],
            std::mem::size_of::<BakeHeader>(),
        ),
    ] {
        for (kind, lattice) in lattices {
            let entry = format!("{stage}_{kind}.wgsl");
            let (size, m) = wgsl_layout(&entry, name);
            assert_eq!(size as usize, lattice + header_size, "{name} in {entry}");
            let expect: Vec<(String, u32)> = std::iter::once(("lattice".to_string(), 0))
                .chain(
                    header
                        .iter()
                        .map(|(n, o)| (n.to_string(), (lattice + o) as u32)),
                )
                .collect();
            assert_eq!(m, expect, "{name} in {entry}");
        }
    }
}

/// What a WGSL `@group(0) @binding(i)` declares, as a host [`Slot`] (a 3-D texture's
/// filterability is the host's to choose: checked as `filterable: false`).
fn slot_of(module: &naga::Module, var: &naga::GlobalVariable) -> Slot {
    use naga::{AddressSpace, ImageDimension, StorageAccess, TypeInner};
    match (var.space, &module.types[var.ty].inner) {
        (AddressSpace::Uniform, _) => Slot::Uniform,
        (AddressSpace::Storage { access }, _) if access.contains(StorageAccess::STORE) => {
            Slot::StorageRw
        }
        (AddressSpace::Storage { .. }, _) => Slot::Storage,
        (_, TypeInner::Image { dim, .. }) if *dim == ImageDimension::D3 => {
            Slot::Texture3d { filterable: false }
        }
        (_, TypeInner::Sampler { comparison: false }) => Slot::Sampler,
        (space, ty) => panic!("a binding lfdrr has no slot for: {space:?} {ty:?}"),
    }
}

/// The bindings `entry` composed with `subs` declares, in binding order (all in group 0, none
/// missing).
fn wgsl_slots(entry: &str, subs: &[(&str, &str)]) -> Vec<Slot> {
    let module = validate(entry, &compose_with(entry, subs).unwrap()).unwrap();
    let mut bound: Vec<(u32, Slot)> = module
        .global_variables
        .iter()
        .filter_map(|(_, v)| v.binding.as_ref().map(|b| (b, v)))
        .map(|(b, v)| {
            assert_eq!(
                b.group, 0,
                "{entry}: binding {} in group {}",
                b.binding, b.group
            );
            (b.binding, slot_of(&module, v))
        })
        .collect();
    bound.sort_by_key(|(b, _)| *b);
    for (i, (b, _)) in bound.iter().enumerate() {
        assert_eq!(*b as usize, i, "{entry} {subs:?}: no binding {i}");
    }
    bound.into_iter().map(|(_, s)| s).collect()
}

/// Every stage's host binding list is the one its WGSL declares: in the same order, of the same
/// kinds, and as many (a variant may declare a prefix: the single-page render,
/// `shared/pages_one.wgsl`, binds one page of the layout's eight). Every entry file is some
/// stage's.
#[test]
fn every_stage_binds_what_its_wgsl_declares() {
    use lfdrr::gpu::kernel::Slot as S;
    let unfilterable = |slots: Vec<S>| -> Vec<S> {
        slots
            .into_iter()
            .map(|s| match s {
                S::Texture3d { .. } => S::Texture3d { filterable: false },
                s => s,
            })
            .collect()
    };
    let (samples, pages) = (VARIANTS[1].1, VARIANTS[2].1);
    let mut checked = Vec::new();
    let mut check = |entry: &'static str, subs: &[(&str, &str)], host: Vec<S>| {
        let (wgsl, host) = (wgsl_slots(entry, subs), unfilterable(host));
        let prefix = subs.contains(&("shared/pages.wgsl", "shared/pages_one.wgsl"));
        let host = if prefix {
            &host[..wgsl.len().min(host.len())]
        } else {
            &host[..]
        };
        assert_eq!(host, wgsl, "{entry} {subs:?}: host slots vs WGSL bindings");
        checked.push(entry);
    };
    for entry in ["raymarch.wgsl", "bake_2pp.wgsl", "bake_dpp.wgsl"] {
        for sampling in [Sampling::Hardware, Sampling::Manual] {
            let subs = [("SAMPLER", sampling.include())];
            check(entry, &subs, lfdrr::render::raymarch::march_slots(sampling));
        }
    }
    for entry in ["render_2pp.wgsl", "render_dpp.wgsl"] {
        for (sample, page) in samples
            .iter()
            .flat_map(|s| pages.iter().map(move |p| (s, p)))
        {
            let subs = [("SAMPLES", *sample), ("shared/pages.wgsl", *page)];
            check(entry, &subs, lfdrr::lightfield::render::render_slots());
        }
    }
    let similarity = lfdrr::register::similarity::SIMILARITY_SLOTS.to_vec();
    check("similarity.wgsl", &[], similarity);
    let beam_map = lfdrr::render::beam_map::BEAM_MAP_SLOTS.to_vec();
    check("beam_map.wgsl", &[], beam_map);
    check("floor.wgsl", &[], lfdrr::gpu::profile::FLOOR_SLOTS.to_vec());
    // The comparison tells kinds apart: a read-only output or a missing binding is caught.
    let floor = wgsl_slots("floor.wgsl", &[]);
    assert_ne!(floor, [S::Uniform, S::Storage, S::Storage, S::Storage]);
    assert_ne!(floor, [S::Uniform, S::Storage, S::StorageRw]);
    for entry in entries() {
        assert!(
            checked.contains(&entry),
            "{entry}: no host binding list checked against it"
        );
    }
}
