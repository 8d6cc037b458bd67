"""The package's layout rules (issue 13), read from the source: each check fails on the first
import that breaks a rule, naming the file and line."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def imports(folder: str) -> list[tuple[str, int, str]]:
    """(file, line, imported module) for every import under ``folder``."""
    found = []
    for path in sorted((REPO / folder).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            found += [(str(path.relative_to(REPO)), node.lineno, name) for name in names]
    return found


def test01_only_the_gateway_imports_the_native_module() -> None:
    offenders = [(f, n, m) for f, n, m in imports("snowpipe") + imports("render") + imports("bench")
                 if m.endswith("_native") and f != "snowpipe/core.py"]
    assert offenders == []


def test02_the_library_never_imports_the_cli() -> None:
    offenders = [(f, n, m) for f, n, m in imports("snowpipe") + imports("render")
                 if m.startswith("snowpipe.cli") and not f.startswith("snowpipe/cli/") and f != "snowpipe/__main__.py"]
    assert offenders == []


def test03_render_reads_only_published_output() -> None:
    """render/ may use the output layout, the one USD-geometry module (the tessellator the
    simulation collides with), atomic files and the error types: nothing of the simulation."""
    allowed = ("snowpipe.publish.layout", "snowpipe.tessellate", "snowpipe.plumbing.fsutil", "snowpipe.exceptions")
    offenders = [(f, n, m) for f, n, m in imports("render")
                 if m.startswith("snowpipe") and not m.startswith(allowed)]
    assert offenders == []


def test04_published_names_are_spelled_once() -> None:
    """The output folder's names live in snowpipe/publish/layout.py; writers and readers import them."""
    names = ('"shot_snow.usda"', '"snow.usda"', '"stats.json"')
    offenders = [(str(p.relative_to(REPO)), name) for folder in ("snowpipe", "render")
                 for p in sorted((REPO / folder).rglob("*.py")) if p.name != "layout.py"
                 for name in names if name in p.read_text()]
    assert offenders == []
