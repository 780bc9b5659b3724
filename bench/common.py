"""Helpers shared by the benchmarks: the shared mesh collection, the noise protocol, machine info."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from warpframe.benchmark import machine

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
MESHES = Path(os.environ.get("WARPFRAME_MESHES", ROOT.parent / "shared" / "meshes"))


def load_mesh(rel: str):
    """(vertices float64, faces int64) of a mesh under the shared collection."""
    import trimesh

    p = MESHES / rel
    if not p.exists():
        raise SystemExit(f"shared mesh {p} not found (set WARPFRAME_MESHES)")
    m = trimesh.load(p, process=False, force="mesh")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def model_name(rel: str) -> str:
    """The short name of a shared mesh: a literature pair's folder, else the file's stem."""
    parts = rel.split("/")
    return parts[1] if parts[0] == "pairs" else Path(rel).stem


def torus_of_size(n: int):
    """A torus lattice (``warpframe.meshes.torus``) of about ``n`` vertices, its tube sampled
    1.6 times less densely than its ring."""
    from warpframe.meshes import torus

    a = int(round(np.sqrt(n * 1.6)))
    return torus(a, max(3, int(round(n / a))))


def mesh_of_size(n: int):
    """An icosphere when ``n`` is one (10·4^k + 2), else a torus lattice of about ``n`` vertices."""
    from warpframe.meshes import icosphere

    for k in range(12):
        if 10 * 4**k + 2 == n:
            return icosphere(k)
    return torus_of_size(n)


def run_in_package(script: str, pkgdir: str, arrays: dict, args: list[str]) -> list[dict]:
    """Run ``script --child --mesh-dir DIR *args`` in a fresh interpreter that imports the
    warpframe installed in ``pkgdir`` (an earlier commit: ``pip install --no-deps --target
    PKGDIR <checkout>``), with ``arrays`` ({name: {key: array}}) saved as DIR/<name>.npz, so that
    both packages work on the very same inputs; returns the JSON lines it prints."""
    env = dict(os.environ, PYTHONPATH=pkgdir)
    with tempfile.TemporaryDirectory() as tmp:
        for name, arrs in arrays.items():
            np.savez(Path(tmp) / f"{name}.npz", **arrs)
        p = subprocess.run([sys.executable, script, "--child", "--mesh-dir", tmp, *args], env=env, cwd="/",
                           capture_output=True, text=True, check=True)
    return [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]


def mixed_noise(V, F, impulse_ratio, *, sigma=0.2, amplitude=1.0, seed=0):
    """The quality protocol: Gaussian σ (edge lengths) + impulses uniform in ±amplitude edges."""
    import warpframe as wf

    return wf.add_mixed_noise(V, F, impulse_ratio=impulse_ratio, sigma=sigma, amplitude=amplitude, scale="edge", seed=seed)[0]


def machine_line() -> str:
    m = machine()
    return f"{m.get('cpu', '?')}, {m['cores']} cores, GPU: {m['gpu']}, Python {m['python']}"


def write_report(name: str, title: str, lines, folder: Path = RESULTS) -> Path:
    """<folder>/<name> (bench/results by default): a "# title" heading, the machine line, then
    ``lines``; also printed."""
    md = "\n".join([f"# {title}", "", f"Machine: {machine_line()}", "", *lines])
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(md + "\n")
    print(md)
    return p


def write_json(name: str, data, folder: Path = RESULTS) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(json.dumps(data, indent=2, default=float))
    return p


def md_table(headers, rows) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        out.append("| " + " | ".join(str(x) for x in r) + " |")
    return "\n".join(out)
