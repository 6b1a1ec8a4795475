//! The generated references are current: `docs/reference/cli.md` and `http.md` equal what
//! `lfdrr reference` writes from the command's definitions and the service's OpenAPI document
//! (`tools/references.sh` regenerates them and the Python one).

use std::path::Path;

#[test]
fn the_committed_references_equal_the_generated_ones() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = std::env::temp_dir().join(format!("lfdrr-reference-{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lfdrr"))
        .args(["reference", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for name in ["cli.md", "http.md"] {
        let generated = std::fs::read_to_string(dir.join(name)).unwrap();
        let committed =
            std::fs::read_to_string(root.join("docs/reference").join(name)).unwrap_or_default();
        assert!(
            generated == committed,
            "docs/reference/{name} is stale: run tools/references.sh"
        );
        // Every command of the CLI has its section.
        if name == "cli.md" {
            for cmd in ["render", "bake", "register", "serve", "plan", "space"] {
                assert!(generated.contains(&format!("## lfdrr {cmd}\n")), "{cmd}");
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
