//! `lfdrr::gpu::profile` and `lfdrr profile`: the floor kernel against its CPU twin, what a
//! profiled dispatch records (timestamps on lavapipe), and the command's table end to end. One
//! test function for the library part: the profiler is process-wide, and tests run in threads.

mod common;

use common::{lfdrr, run_status as run};
use lfdrr::gpu::kernel::storage_init;
use lfdrr::gpu::profile::{self, floor_cpu, Floor, FLOOR_THREADS};

#[test]
fn the_floor_is_its_twin_and_profiled_dispatches_are_recorded() {
    let ctx = common::gpu();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let floor = Floor::new(dev).unwrap();
    // Not a multiple of the invocation count, so that some read one word fewer.
    let words: Vec<u32> = (0..(3 * FLOOR_THREADS + 1234))
        .map(|i| i.wrapping_mul(2_654_435_761) ^ 0x5a5a_1234)
        .collect();
    let buffer = storage_init(dev, "words", bytemuck::cast_slice(&words));
    // Off: nothing is recorded.
    profile::take();
    let (got, secs) = floor.stream(dev, q, &buffer).unwrap();
    assert!(profile::take().is_empty());
    assert_eq!(
        got,
        floor_cpu(&words, FLOOR_THREADS),
        "floor.wgsl vs floor_cpu"
    );
    assert!(secs > 0.0);
    // On: one record per dispatch, with the pass's GPU time where the device has timestamps.
    profile::start();
    floor.stream(dev, q, &buffer).unwrap();
    floor.empty(dev, q, 1 << 20).unwrap();
    let rec = profile::take();
    assert_eq!(rec.len(), 2, "{rec:?}");
    let timestamps = dev.features().contains(wgpu::Features::TIMESTAMP_QUERY);
    eprintln!(
        "adapter {}; timestamps {timestamps}; {rec:?}",
        ctx.adapter_line()
    );
    for r in &rec {
        assert_eq!(r.stage, "floor.wgsl");
        assert!(r.setup_s > 0.0 && r.submit_s > 0.0, "{r:?}");
        let wait = r.wait_s.expect("read back");
        match r.gpu_s {
            // The pass runs after the submission starts and before the readback ends (lavapipe
            // runs it inside `queue.submit`).
            Some(g) => assert!(g > 0.0 && g <= r.submit_s + wait, "{r:?}"),
            None => assert!(!timestamps, "the device has timestamps: {r:?}"),
        }
    }
    // No comparison of the two passes' times: on a loaded CPU adapter an empty pass can take
    // longer than the stream. Which takes longer is a benchmark's question (`lfdrr profile`,
    // docs/results/profile.md), not a test's.
    // Off again.
    floor.empty(dev, q, 4).unwrap();
    assert!(profile::take().is_empty());
}

#[test]
fn lfdrr_profile_writes_its_table() {
    let d = common::scratch("profile", "cli");
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([40, 28, 32], [8.0; 3], 1)
        .unwrap();
    let ct = d.join("ct.mha");
    lfdrr::volume::metaimage::write_mha(&ct, &vol).unwrap();
    let out = d.join("profile.md");
    let (ok, err) = run(lfdrr()
        .args(["profile", "--ct"])
        .arg(&ct)
        .args(["--poses", "2", "--repeat", "1", "--pixels", "32"])
        .args(["--bake-budget", "1MiB", "--bake-out"])
        .arg(d.join("f.zarr"))
        .arg("--out")
        .arg(&out));
    assert!(ok, "{err}");
    let md = std::fs::read_to_string(&out).unwrap();
    for want in [
        "llvmpipe",
        "| floor | empty dispatch + 1 MiB readback | 1 |",
        "| ray-march | r32float, h = 1 vox, 2 DRRs | 1 |",
        "| ray-march | r16float, h = 0.5 vox, 2 DRRs | 1 |",
        "| bake | 2PP ",
        "CPU renderer",
        "GPU renderer",
        "| output | NPY of 2 DRRs",
    ] {
        assert!(md.contains(want), "`{want}` missing:\n{md}");
    }
    // Every row of the table has its ten cells, and the wall times are numbers (> 0 where the GPU
    // ran).
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| stage"))
        .collect();
    assert_eq!(rows.len(), 15, "{md}");
    for r in rows {
        let cells: Vec<&str> = r.trim_matches('|').split('|').map(str::trim).collect();
        assert_eq!(cells.len(), 10, "{r}");
        let wall: f64 = cells[8].parse().unwrap();
        let dispatches: usize = cells[2].parse().unwrap();
        assert!(wall >= 0.0 && (dispatches == 0 || wall > 0.0), "{r}");
    }
    // No temporary output is left beside the table.
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(left.iter().all(|n| !n.contains("tmp")), "{left:?}");
}
