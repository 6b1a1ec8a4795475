//! Layout construction refuses configurations whose lattices cannot be indexed: a step so fine
//! that a count or an index overflows is an error naming the step, found in f64 before anything
//! is cast or allocated: building one record per st sample of each axis before checking the st
//! count would allocate e.g. 2.8e8 records per axis for `--st-step 1e-6`, and counts and lattice
//! origins cast to u32 / i32 unchecked would wrap.

use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::lightfield::layout::{
    DirGrid, DppConfig, DppLayout, Layout, Slab2ppConfig, Slab2ppLayout, SpaceBounds,
};

#[test]
fn far_too_fine_steps_are_refused_by_name() {
    let sp = ProjectionSpace::REFERENCE;
    let bounds = SpaceBounds::of(&sp).unwrap();
    for (st, uv, name) in [
        (1e-6, 4.0, "st_step_mm"),
        (1e-12, 1e-12, "st_step_mm"),
        (4.0, 1e-9, "uv_step_mm"),
        (4.0, 1e-4, "uv_step_mm"),
    ] {
        let c = Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 250.0,
            st_step_mm: st,
            uv_step_mm: uv,
        };
        let e = Slab2ppLayout::new(&sp, c).expect_err("a far too fine 2PP step");
        assert!(e.to_string().contains(name), "{c:?}: {e}");
        let e = Slab2ppLayout::count_samples(&bounds, &c).expect_err("counted too");
        assert!(e.to_string().contains(name), "{c:?}: {e}");
        eprintln!("{c:?}: {e}");
    }
    for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
        for (dir, pos, name) in [
            (1e-9, 4.0, "dir_step_deg"),
            (1e-4, 4.0, "dir_step_deg"),
            (2.0, 1e-9, "pos_step_mm"),
            (2.0, 1e-3, "pos_step_mm"),
        ] {
            let c = DppConfig {
                grid,
                dir_step_deg: dir,
                pos_step_mm: pos,
            };
            let e = DppLayout::new(&sp, c).expect_err("a far too fine DPP step");
            assert!(e.to_string().contains(name), "{c:?}: {e}");
            let e = <DppLayout as Layout>::count_samples(&bounds, &c).expect_err("counted too");
            assert!(e.to_string().contains(name), "{c:?}: {e}");
            eprintln!("{c:?}: {e}");
        }
    }
    // A fine but indexable layout still builds.
    let ok = Slab2ppLayout::new(
        &sp,
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 250.0,
            st_step_mm: 8.0,
            uv_step_mm: 0.5,
        },
    );
    assert!(ok.is_ok(), "{:?}", ok.err());
}
