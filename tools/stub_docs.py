#!/usr/bin/env python3
"""Copies the docstrings of the Python stubs (python/python/lfdrr/_lfdrr.pyi) into the doc
comments of the extension's Rust items (python/src/*.rs), which PyO3 makes their ``__doc__``:
the stub is where the Python documentation is written, and ``help()`` shows the same text.

    python3 tools/stub_docs.py            # rewrite the Rust doc comments
    python3 tools/stub_docs.py --check    # fail, naming each item, if any differs

``python/tests/test_stubs.py`` checks the built module's docstrings equal the stub's.
"""

import argparse
import ast
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
STUB = ROOT / "python" / "python" / "lfdrr" / "_lfdrr.pyi"
SOURCES = sorted((ROOT / "python" / "src").glob("*.rs"))


def stub_docs() -> list:
    """``(class or None, name, docstring)`` of every documented class, method and function."""
    out = []
    for node in ast.parse(STUB.read_text()).body:
        if isinstance(node, ast.FunctionDef) and ast.get_docstring(node):
            out.append((None, node.name, ast.get_docstring(node)))
        elif isinstance(node, ast.ClassDef) and not node.bases:
            out.append((node.name, None, ast.get_docstring(node)))
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and ast.get_docstring(item):
                    out.append((node.name, item.name, ast.get_docstring(item)))
    return out


def anchor(lines: list, owner, name) -> int:
    """The line of the Rust item that documents ``owner.name``."""
    if name is None:
        pattern, start, end = re.compile(rf"^(pub )?struct {owner}\b"), 0, len(lines)
    elif owner is None:
        pattern, start, end = re.compile(rf"^(pub )?fn {name}\b"), 0, len(lines)
    else:
        start = next(
            (i for i, l in enumerate(lines) if l == f"impl {owner} {{" and lines[i - 1] == "#[pymethods]"),
            None,
        )
        if start is None:
            return -1
        end = next(i for i in range(start, len(lines)) if lines[i] == "}")
        pattern = re.compile(rf"^    fn {name}\b")
    return next((i for i in range(start, end) if pattern.match(lines[i])), -1)


def doc_block(lines: list, at: int):
    """``(first, end)`` of the doc comment above the item at line ``at`` (past its attributes),
    an empty range where the comment goes if there is none."""
    j = at - 1
    while j >= 0:
        s = lines[j].strip()
        if s.startswith("///") or s in ("", "}") or s.endswith("{"):
            break
        j -= 1
    end = j + 1
    while j >= 0 and lines[j].strip().startswith("///"):
        j -= 1
    return (j + 1, end) if lines[end - 1].strip().startswith("///") else (end, end)


def as_comment(doc: str, indent: str) -> list:
    return [f"{indent}///{' ' + l if l else ''}" for l in doc.splitlines()]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    check = ap.parse_args().check
    texts = {p: p.read_text().splitlines() for p in SOURCES}
    stale, missing = [], []
    for owner, name, doc in stub_docs():
        label = ".".join(x for x in (owner, name) if x)
        found = [(p, anchor(lines, owner, name)) for p, lines in texts.items()]
        found = [(p, i) for p, i in found if i >= 0]
        if not found:
            missing.append(label)
            continue
        path, at = found[0]
        lines = texts[path]
        first, end = doc_block(lines, at)
        indent = re.match(r"\s*", lines[at]).group(0)
        want = as_comment(doc, indent)
        if lines[first:end] != want:
            stale.append(label)
            lines[first:end] = want
    for label in missing:
        print(f"stub_docs: no Rust item for {label}", file=sys.stderr)
    if check:
        for label in stale:
            print(f"stub_docs: the doc comment of {label} differs from the stub", file=sys.stderr)
        return 1 if stale or missing else 0
    for path, lines in texts.items():
        path.write_text("\n".join(lines) + "\n")
    print(f"stub_docs: {len(stale)} doc comments rewritten")
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
