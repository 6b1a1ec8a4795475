//! The order a bake dispatch walks a block's windows in (`bake::WindowOrder`: runs of
//! neighbouring windows taken with a Weyl stride, so llvmpipe's per-thread shares of a dispatch
//! carry equal work): every window is baked once, and a block of many windows (several runs, the
//! last one partial) bakes on the GPU what the CPU twin computes for every one of its samples.

mod common;

use common::{gpu, small_space, small_thorax};
use lfdrr::lightfield::bake::{plan_blocks, weyl_stride, WindowOrder};
use lfdrr::lightfield::layout::{
    DirGrid, DppConfig, DppLayout, Layout, Slab2ppConfig, Slab2ppLayout,
};
use lfdrr::volume::Volume;

#[test]
fn the_walk_visits_every_window_once() {
    for n in (0..=300).chain([383, 384, 385, 1000, 4099, 4123, 65536, 9_000_000]) {
        let order = WindowOrder::new(n);
        let mut seen = vec![0u32; n as usize];
        for z in 0..order.n_runs {
            for x in 0..order.run_windows {
                if let Some(w) = order.window(x, z, n) {
                    seen[w as usize] += 1;
                }
            }
        }
        assert!(
            seen.iter().all(|&c| c == 1),
            "{n} windows ({order:?}): visited {:?}",
            seen.iter()
                .enumerate()
                .filter(|(_, &c)| c != 1)
                .take(5)
                .collect::<Vec<_>>()
        );
        assert!(
            order.n_runs * order.run_windows < n.max(1) + order.run_windows,
            "{n}: {order:?}"
        );
        assert!(
            order.n_runs <= 65535 && order.run_windows <= 65535,
            "{n}: {order:?}"
        );
    }
    // The stride is coprime with the count and near count / golden ratio.
    for n in [3u32, 10, 32, 33, 100, 1024] {
        let s = weyl_stride(n);
        let g = (1..=s).rev().find(|d| s % d == 0 && n % d == 0).unwrap();
        assert_eq!(g, 1, "stride {s} for {n}");
        assert!(
            (f64::from(s) / f64::from(n) - 0.618).abs() < 0.1,
            "stride {s} for {n}"
        );
    }
}

/// Every sample of a block of many windows (several runs, the last one partial) against the
/// CPU twin, for both walks (2PP across windows, DPP window by window): a window the walk
/// skipped would stay 0.
fn bakes_every_sample<L: Layout>(ctx: &lfdrr::gpu::GpuContext, layout: &L, vol: &Volume) {
    let blocks = plan_blocks(layout, u64::MAX);
    assert_eq!(blocks.len(), 1);
    let n_windows = (blocks[0].st_end - blocks[0].st_begin) as u32;
    let order = WindowOrder::new(n_windows);
    assert!(
        order.n_runs >= 3 && n_windows % order.run_windows != 0,
        "{}: the test needs several runs and a partial last one: {n_windows} windows, {order:?}",
        L::KIND
    );
    let c = common::bake_against_twin(ctx, layout, vol, &blocks, 1);
    let total = (blocks[0].sample_end - blocks[0].sample_begin) as usize;
    assert!(
        c.samples == total && c.nonzero > total / 4,
        "{}: {} of {total} samples compared, {} lines cross the phantom",
        L::KIND,
        c.samples,
        c.nonzero
    );
    eprintln!(
        "{}: {n_windows} windows in {} runs of {} ({:?}): {} samples ({} > 1 mm) equal to the \
         CPU twin, worst |d| / (|v| + 1 mm) {:.2e}",
        L::KIND,
        order.n_runs,
        order.run_windows,
        c.sampling,
        c.samples,
        c.nonzero,
        c.worst
    );
}

#[test]
fn a_block_of_many_windows_bakes_every_sample() {
    let ctx = gpu();
    let (vol, space) = (small_thorax(), small_space());
    let two_plane = Slab2ppLayout::new(
        &space,
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 4.0,
            uv_step_mm: 24.0,
        },
    )
    .unwrap();
    bakes_every_sample(&ctx, &two_plane, &vol);
    let dpp = DppLayout::new(
        &space,
        DppConfig {
            grid: DirGrid::EqualArea,
            dir_step_deg: 1.0,
            pos_step_mm: 12.0,
        },
    )
    .unwrap();
    bakes_every_sample(&ctx, &dpp, &vol);
}
