"""Layers import one way (docs/design.md §7): each module of warpframe imports only from its own
layer or the layers below it, at module level and inside functions alike, and kernels/ imports
nothing from warpframe."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Lower numbers are lower layers.
LAYER = {
    "kernels": 0,
    "options": 1, "topology": 1, "meshes": 1,
    "model": 2,
    "metrics": 3, "backends": 3, "normal_filter": 3,
    "refine": 4, "noise": 4, "frame": 4, "estimate": 4,
    "solver": 5,
    "api": 6, "io": 6, "render": 6,
    "batch": 7, "benchmark": 7, "demo": 7,
    "cli": 8,
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT / "warpframe")
    return rel.parts[0].removesuffix(".py")


def _imported(path: Path, package_depth: int) -> set[str]:
    """The warpframe top-level modules that ``path`` imports (relative or absolute)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:  # relative: climb to the warpframe package
                if node.level - 1 < package_depth:
                    continue  # stays inside its own subpackage
                target = node.module.split(".")[0] if node.module else None
                names = [target] if target else [a.name for a in node.names]
            elif node.module and node.module.split(".")[0] == "warpframe":
                parts = node.module.split(".")
                names = [parts[1]] if len(parts) > 1 else [a.name for a in node.names]
            else:
                continue
            out.update(n for n in names if n in LAYER)
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "warpframe" and len(parts) > 1 and parts[1] in LAYER:
                    out.add(parts[1])
    return out


SOURCES = sorted((ROOT / "warpframe").rglob("*.py"))


@pytest.mark.parametrize("path", SOURCES, ids=[str(p.relative_to(ROOT)) for p in SOURCES])
def test_imports_run_downwards(path):
    mod = _module_name(path)
    if mod == "__init__":
        return  # the package's public surface re-exports every layer
    assert mod in LAYER, f"{mod} has no layer: add it to LAYER (and to docs/design.md §7)"
    depth = len(path.relative_to(ROOT / "warpframe").parts) - 1
    for other in _imported(path, depth):
        assert LAYER[other] <= LAYER[mod], f"{path.name} ({mod}, layer {LAYER[mod]}) imports {other} (layer {LAYER[other]})"


def test_kernels_import_nothing_from_warpframe():
    for path in (ROOT / "kernels").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                assert node.level <= 1 and not (node.module or "").startswith("warpframe"), path.name
