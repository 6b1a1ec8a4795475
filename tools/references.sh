#!/bin/sh
# Regenerates the references under docs/reference/ from their sources: cli.md (the clap
# definitions) and http.md (docs/openapi.json) by `lfdrr reference`, python.md (the package's
# docstring and type stubs) by tools/reference_python.py; and the extension's Rust doc comments
# (its Python docstrings) from the stubs by tools/stub_docs.py. CI checks that the committed
# files equal these (crates/lfdrr-cli/tests/reference.rs, python/tests/test_reference.py,
# python/tests/test_stubs.py).
set -eu
cd "$(dirname "$0")/.."
cargo run -q -p lfdrr-cli -- reference --out docs/reference
python3 tools/stub_docs.py
python3 tools/reference_python.py
