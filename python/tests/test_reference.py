"""docs/reference/python.md equals what tools/reference_python.py writes from the package's
docstring and type stubs (regenerate with tools/references.sh)."""

import importlib.util
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_the_committed_python_reference_is_current():
    spec = importlib.util.spec_from_file_location("reference_python", ROOT / "tools" / "reference_python.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    generated = mod.generate()
    committed = (ROOT / "docs" / "reference" / "python.md").read_text()
    assert generated == committed, "docs/reference/python.md is stale: run tools/references.sh"
    # Every exported name has its section.
    for name in ["render", "bake", "register", "LightField", "Volume", "Geometry"]:
        assert f"`{name}`" in generated, name
