//! The order a bake dispatch walks a block's windows in (`bake::WindowOrder`: runs of
//! neighbouring windows taken with a Weyl stride, so llvmpipe's per-thread shares of a dispatch
//! carry equal work): every window is baked once, and a block of many windows (several runs, the
//! last one partial) bakes on the GPU what the CPU twin computes for every one of its samples.

mod common;

use common::gpu;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Frame};
use lfdrr::lightfield::bake::{plan_blocks, weyl_stride, BakeJob, GpuBaker, WindowOrder};
use lfdrr::lightfield::layout::{
    bake_sample_cpu, CpuBakeCt, DirGrid, DppConfig, DppLayout, Layout, Slab2ppConfig,
    Slab2ppLayout, WindowGpu,
};
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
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
    let (dev, q) = (&ctx.device, &ctx.queue);
    let blocks = plan_blocks(layout, u64::MAX);
    assert_eq!(blocks.len(), 1);
    let block = &blocks[0];
    let n_windows = (block.st_end - block.st_begin) as u32;
    let order = WindowOrder::new(n_windows);
    assert!(
        order.n_runs >= 3 && n_windows % order.run_windows != 0,
        "{}: the test needs several runs and a partial last one: {n_windows} windows, {order:?}",
        L::KIND
    );
    let sampling = GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float);
    let gv = GpuVolume::upload(dev, q, vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<L>::new(dev, sampling).unwrap();
    let geo = BeamGeometry::reference(vol.center_mm());
    let job = BakeJob::new(layout, vol, &Frame::of(&geo), 0.5);
    let got = baker.bake_block(dev, q, &gv, &job, block).unwrap();
    let density = lfdrr::render::density_of(vol);
    let ct = CpuBakeCt {
        density: &density,
        dims: vol.dims,
        voxel_from_beam: job.voxel_from_beam,
        step_vox: 0.5,
    };
    let params = layout.params();
    let (mut n, mut nonzero, mut worst) = (0usize, 0usize, 0.0f32);
    for win in block.st_begin..block.st_end {
        let w = layout.windows()[win];
        for local in 0..w.len() as u32 {
            let cpu = bake_sample_cpu::<L>(&ct, &params, &WindowGpu::from(&w), win as u32, local);
            let gpu = got[(w.offset - block.sample_begin) as usize + local as usize];
            let d = (cpu - gpu).abs();
            assert!(
                d <= 0.01 * cpu.abs() + 0.1,
                "{} {sampling:?}: window {win} sample {local}: CPU twin {cpu} mm, GPU {gpu} mm",
                L::KIND
            );
            worst = worst.max(d / (cpu.abs() + 1.0));
            n += 1;
            nonzero += usize::from(cpu > 1.0);
        }
    }
    assert!(
        nonzero > n / 4,
        "{}: only {nonzero} of {n} lines cross the phantom",
        L::KIND
    );
    eprintln!(
        "{}: {n_windows} windows in {} runs of {} ({sampling:?}): {n} samples ({nonzero} > 1 mm) \
         equal to the CPU twin, worst |d| / (|v| + 1 mm) {worst:.2e}",
        L::KIND,
        order.n_runs,
        order.run_windows
    );
}

#[test]
fn a_block_of_many_windows_bakes_every_sample() {
    let ctx = gpu();
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([48, 40, 48], [6.0, 5.0, 5.0], 1)
        .unwrap();
    let space = ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    };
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
