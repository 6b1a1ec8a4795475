#!/usr/bin/env bash
# The Python package's tests: builds the extension into a venv (target/py-venv) with maturin
# (dev profile: the same settings as cargo's test profile, so that it reuses what `cargo test`
# compiled; `--profile test` would build a test harness, not a module), then runs pytest, which
# compares with the `lfdrr` CLI binary `cargo test` built (target/debug/lfdrr). Non-interactive;
# installs python3-venv with apt when the interpreter cannot make a venv (Debian).
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
venv="$root/target/py-venv"
if [ ! -x "$venv/bin/python" ]; then
  if ! python3 -m venv "$venv" >/dev/null 2>&1; then
    echo "== installing python3-venv (apt)"
    rm -rf "$venv"
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
    python3 -m venv "$venv"
  fi
fi
# pydicom: DICOM files lfdrr did not write (tests/test_dicom.py); schemathesis: requests generated
# from docs/openapi.json against a live `lfdrr serve` (tests/test_openapi.py); nibabel, SimpleITK
# and ITK (its core and IO only): the loaders (tests/test_loaders.py); mypy: stubtest
# (tests/test_stubs.py); xraydb: the attenuation tables against an independent tabulation
# (tests/test_physics.py); PyTorch and nanodrr: tensors in and out (tests/test_torch.py) and the
# neighbour's cameras and DRRs (tests/test_cameras.py); Dask (distributed) and zarr-python:
# lfdrr.distributed on a LocalCluster (tests/test_distributed.py); moto's S3 server, s3fs and
# boto3: stores on object storage (tests/test_object_store.py). PyPI's Linux torch wheel brings its CUDA
# libraries (about 6 GB installed); it runs on the CPU here.
"$venv/bin/pip" install -q "maturin>=1.9.4,<2" "numpy>=1.21" "pytest>=7" "pydicom>=3" \
  "schemathesis>=4,<5" "nibabel>=5" "SimpleITK>=2.3" "itk-core>=5.4" "itk-io>=5.4" "mypy>=1.10" \
  "torch>=2.5" "nanodrr==0.1.7" "xraydb>=4.5" "dask>=2024.8" "distributed>=2024.8" "zarr>=3" \
  "moto[server]>=5" "s3fs>=2024.6" "boto3"
cargo build --bin lfdrr -q  # a no-op after `cargo test`
(cd python && VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" maturin develop -q)
LFDRR_BIN="${LFDRR_BIN:-$root/target/debug/lfdrr}" "$venv/bin/python" -m pytest python/tests -q "$@"
