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

#[test]
fn the_version_is_the_changelog_s_and_names_its_commit() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let version = env!("CARGO_PKG_VERSION");
    let changelog = std::fs::read_to_string(root.join("CHANGELOG.md")).unwrap();
    let first = changelog
        .lines()
        .find(|l| l.starts_with("## "))
        .expect("a version section");
    assert!(
        first.starts_with(&format!("## {version}")),
        "CHANGELOG.md's newest section `{first}` is not version {version}"
    );
    let openapi: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("docs/openapi.json")).unwrap())
            .unwrap();
    assert_eq!(openapi["info"]["version"], version, "docs/openapi.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lfdrr"))
        .arg("--version")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}");
    assert!(
        text.starts_with(&format!("lfdrr {version} (commit ")),
        "{text}"
    );
    let commit = text
        .trim()
        .rsplit(' ')
        .next()
        .unwrap()
        .trim_end_matches(')');
    assert!(
        commit == "unknown"
            || (commit.len() == 12 && commit.chars().all(|c| c.is_ascii_hexdigit())),
        "{text}"
    );
}
