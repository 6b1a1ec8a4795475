//! `lfdrr dataset`: two CTs x 7 poses into one store, each DRR equal to `lfdrr render` of the
//! same pose from the same field (or by the same ray-march); a chunk forgotten is rendered
//! again, and only it; a store of other settings is refused.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};

use common::{lfdrr, run_status as run};

fn ct(dir: &Path, name: &str, voxel_mm: f64) -> PathBuf {
    let n = (320.0 / voxel_mm) as usize;
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([n, n * 3 / 4, n * 4 / 5], [voxel_mm; 3], 1)
        .unwrap();
    let p = dir.join(name);
    lfdrr::volume::metaimage::write_mha(&p, &vol).unwrap();
    p
}

/// The float32 images of an NPY file `lfdrr render` wrote.
fn npy(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap();
    let header = u16::from_le_bytes([bytes[8], bytes[9]]) as usize + 10;
    bytemuck::pod_collect_to_vec(&bytes[header..])
}

fn dataset(cts: &[PathBuf], poses: &Path, out: &Path, extra: &[&str]) -> std::process::Command {
    let mut cmd = lfdrr();
    cmd.arg("dataset");
    for c in cts {
        cmd.arg("--ct").arg(c);
    }
    cmd.arg("--poses").arg(poses);
    cmd.args(["--pixels", "24", "--budget", "2MiB", "--chunk-poses", "3"]);
    cmd.args(extra).arg("--out").arg(out);
    cmd
}

#[test]
fn a_dataset_is_the_renders_one_by_one_and_resumes() {
    let d = common::scratch("dataset", "flow");
    let cts = vec![ct(&d, "a.mha", 10.0), ct(&d, "b.mha", 8.0)];
    let poses = d.join("poses.txt");
    std::fs::write(
        &poses,
        "0,0,0,0,0,0\n1,2,3,4,5,6\n-2,1,0,3,-4,2\n2,2,2,-5,5,5\n0,1,0,0,0,-3\n3,-3,1,8,0,-8\n-1,-1,-1,-9,9,1\n",
    )
    .unwrap();
    let out = d.join("drrs.zarr");
    let (ok, err) = run(&mut dataset(&cts, &poses, &out, &[]));
    assert!(ok, "{err}");
    let data = lfdrr::dataset::read(&out).unwrap();
    assert_eq!(data.shape, [2, 7, 24, 24]);
    assert!(data.done.iter().all(|&f| f == 1), "{:?}", data.done);
    let per_ct = 7 * 24 * 24;
    for (c, ct) in cts.iter().enumerate() {
        let field = data.attributes["cts"][c]["field"]
            .as_str()
            .unwrap()
            .to_string();
        let want = d.join(format!("want{c}.npy"));
        let (ok, err) = run(lfdrr()
            .args(["render", "--lf", &field, "--poses"])
            .arg(&poses)
            .args(["--pixels", "24", "--out"])
            .arg(&want));
        assert!(ok, "{err}");
        let got = &data.drrs[c * per_ct..(c + 1) * per_ct];
        assert_eq!(got, npy(&want).as_slice(), "CT {c}: the field's renders");
        assert!(got.iter().sum::<f32>() > 100.0, "real images");
        let hash = lfdrr::volume::load(ct).unwrap().content_hash();
        assert_eq!(data.attributes["cts"][c]["content_hash"], hash.as_str());
    }

    // A chunk forgotten (its done flag removed) is rendered again, and only it.
    std::fs::remove_file(out.join("done/c/1/2")).unwrap();
    std::fs::remove_file(out.join("drrs/c/1/2/0/0")).unwrap();
    let o = dataset(&cts, &poses, &out, &[]).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && text.contains("1 DRR(s) rendered"),
        "{text}"
    );
    assert_eq!(lfdrr::dataset::read(&out).unwrap().drrs, data.drrs);

    // Other settings into the same store: refused, naming what differs.
    let (ok, err) = run(&mut dataset(&cts, &poses, &out, &["--mu-water", "0.03"]));
    assert!(
        !ok && err.contains("other settings") && err.contains("mu_water"),
        "{err}"
    );

    // By ray-march: the DRRs of `lfdrr render --ct`.
    let rm = d.join("rm.zarr");
    let (ok, err) = run(&mut dataset(
        &cts[..1],
        &poses,
        &rm,
        &["--method", "raymarch"],
    ));
    assert!(ok, "{err}");
    let want = d.join("rm.npy");
    let (ok, err) = run(lfdrr()
        .args(["render", "--ct"])
        .arg(&cts[0])
        .arg("--poses")
        .arg(&poses)
        .args(["--pixels", "24", "--out"])
        .arg(&want));
    assert!(ok, "{err}");
    let got = lfdrr::dataset::read(&rm).unwrap();
    assert_eq!(got.attributes["cts"][0]["method"], "raymarch");
    assert_eq!(got.drrs, npy(&want));
}
