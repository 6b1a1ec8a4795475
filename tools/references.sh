#!/bin/sh
# Regenerates the references under docs/reference/ from their sources: cli.md (the clap
# definitions) and http.md (docs/openapi.json) by `lfdrr reference`, python.md (the package's
# docstring and type stubs) by tools/reference_python.py. CI checks that the committed files
# equal these (crates/lfdrr-cli/tests/reference.rs, python/test.sh).
set -eu
cd "$(dirname "$0")/.."
cargo run -q -p lfdrr-cli -- reference --out docs/reference
python3 tools/reference_python.py
