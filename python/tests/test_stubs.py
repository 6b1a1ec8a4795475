"""The stubs are the module as it runs: mypy's stubtest finds no difference between
``_lfdrr.pyi`` and the extension (names, signatures, defaults, read-only properties), and every
docstring ``help()`` shows is the stub's (the Rust doc comments are copied from the stub by
tools/stub_docs.py)."""

import ast
import inspect
import pathlib
import subprocess
import sys

import lfdrr
from lfdrr import _lfdrr

STUB = pathlib.Path(lfdrr.__file__).with_name("_lfdrr.pyi")


def test_stubtest_finds_no_difference():
    out = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "lfdrr._lfdrr", "--concise",
         "--allowlist", str(pathlib.Path(__file__).with_name("stubtest-allowlist.txt"))],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def stub_items():
    for node in ast.parse(STUB.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            yield node.name, node
            if isinstance(node, ast.ClassDef):
                for item in node.body:
                    if isinstance(item, ast.FunctionDef) and item.name != "__new__":
                        yield f"{node.name}.{item.name}", item


def test_every_docstring_is_the_stubs():
    differ = []
    for name, node in stub_items():
        obj = _lfdrr
        for part in name.split("."):
            obj = inspect.getattr_static(obj, part)
        if isinstance(obj, staticmethod):
            obj = obj.__func__
        want = ast.get_docstring(node)
        assert want, f"{name}: no docstring in the stub"
        if inspect.getdoc(obj) != want:
            differ.append(f"{name}:\n  runtime: {inspect.getdoc(obj)!r}\n  stub:    {want!r}")
    assert not differ, "run tools/stub_docs.py:\n" + "\n".join(differ)


def test_help_shows_the_real_defaults():
    sig = inspect.signature(lfdrr.render)
    assert sig.parameters["step_vox"].default == 0.5
    assert sig.parameters["mu_water"].default == 0.02
    assert inspect.signature(lfdrr.Geometry).parameters["sid_mm"].default == 1600.0
    assert inspect.signature(lfdrr.bake).parameters["mode"].default == "create"
