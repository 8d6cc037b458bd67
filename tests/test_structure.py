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
    """render/ may use the output layout, the one USD-geometry module (the walker and tessellator
    the simulation collides with), atomic files and the error types: nothing of the simulation."""
    allowed = ("snowpipe.publish.layout", "snowpipe.geometry", "snowpipe.plumbing.fsutil", "snowpipe.exceptions")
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


def test05_one_geometry_walker() -> None:
    """The ingest and the renderer both walk the stage through snowpipe.geometry.walker, and it
    imports nothing of the simulation (render/ may import it). No other module walks a stage's
    namespace (PrimRange, Traverse, GetFilteredChildren...) except two that read the published
    /Snow prims, not the scene's gprims: validate's checks and the renderer's test for animation."""
    for user in ("snowpipe/ingest.py", "render/usdscene.py"):
        assert any(m == "snowpipe.geometry.walker.walk_gprims" for f, _, m in imports(user.rsplit("/", 1)[0])
                   if f == user), f"{user} does not walk the stage with walk_gprims"
    walker_imports = [m for f, _, m in imports("snowpipe/geometry") if m.startswith("snowpipe")]
    assert all(m.startswith(("snowpipe.geometry", "snowpipe.exceptions")) for m in walker_imports), walker_imports
    walking = {"PrimRange", "Traverse", "TraverseAll", "GetFilteredChildren", "GetAllChildren",
               "GetFilteredDescendants", "GetDescendants"}
    allowed = {("snowpipe/geometry/walker.py", "walk_children"), ("snowpipe/validate.py", "_check_meshes"),
               ("snowpipe/validate.py", "_check_volumes"), ("render/usdscene.py", "scene_is_static")}
    offenders, walkers = [], set()
    for folder in ("snowpipe", "render"):
        for path in sorted((REPO / folder).rglob("*.py")):
            name = str(path.relative_to(REPO))
            for function in ast.walk(ast.parse(path.read_text())):
                if not isinstance(function, ast.FunctionDef):
                    continue
                calls = {node.func.attr for node in ast.walk(function)
                         if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)}
                if calls & walking:
                    walkers.add((name, function.name))
                    if (name, function.name) not in allowed:
                        offenders.append((name, function.name, sorted(calls & walking)))
    assert offenders == []
    assert walkers == allowed, "an allowed walk has moved or gone: update the list"
