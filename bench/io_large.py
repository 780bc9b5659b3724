"""Binary PLY read and write at 4M vertices, against raw NumPy file I/O of the same arrays.

    python bench/io_large.py [--n 4000000]

A torus lattice of about ``n`` vertices in float32 and in float64. ``save_mesh`` (atomic,
binary little-endian PLY through structured arrays) and ``load_mesh`` (trimesh's reader plus
warpframe's checks: finite coordinates, valid and non-degenerate faces, the weld test for
repeated positions) are timed next to ``ndarray.tofile`` / ``np.fromfile`` of the same vertex and
face arrays, the floor that any writer of these bytes pays. Each read is checked to return the
written coordinates exactly, in the file's precision. Writes bench/results/io_large.{md,json}.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import md_table, torus_of_size, write_json, write_report  # noqa: E402

from warpframe.io import load_mesh, save_mesh  # noqa: E402


def best_of(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def stored_type(path: Path) -> str:
    """The type of the ``x`` property in a PLY header."""
    with open(path, "rb") as fh:
        head = fh.read(4096).split(b"end_header")[0].decode("ascii", "replace")
    return next(line.split()[1] for line in head.splitlines() if line.startswith("property") and line.endswith(" x"))


def one_precision(V: np.ndarray, F: np.ndarray, dtype, folder: Path) -> dict:
    """An input PLY in ``dtype`` (written untimed) is read with ``load_mesh`` and
    written back with ``save_mesh``, as the CLI does; the output must hold the same coordinates
    in the same property type."""
    Vd = V.astype(dtype)
    src, out = folder / f"in_{np.dtype(dtype).name}.ply", folder / f"out_{np.dtype(dtype).name}.ply"
    source = trimesh.Trimesh(Vd, F, process=False)
    if dtype == np.float32:
        source.export(src)  # trimesh writes float32 coordinates
    else:
        save_mesh(source, src)  # an in-memory mesh is written in float64
    got = {}

    def read():
        got["mesh"] = load_mesh(src)

    def write():
        save_mesh(got["mesh"], out, force=True)

    t_read = best_of(read)
    t_write = best_of(write)
    back = load_mesh(out)
    exact = bool(np.array_equal(np.asarray(back.vertices), Vd.astype(np.float64)) and np.array_equal(back.faces, F))
    raw_v, raw_f = folder / "v.bin", folder / "f.bin"
    F32 = F.astype(np.int32)

    def raw_write():
        Vd.tofile(raw_v)
        F32.tofile(raw_f)

    def raw_read():
        np.fromfile(raw_v, dtype=dtype)
        np.fromfile(raw_f, dtype=np.int32)

    t_raw_w, t_raw_r = best_of(raw_write), best_of(raw_read)
    return {"dtype": np.dtype(dtype).name, "n": len(V), "m": len(F), "bytes": out.stat().st_size,
            "read_s": t_read, "write_s": t_write, "raw_write_s": t_raw_w, "raw_read_s": t_raw_r,
            "exact": exact, "x_in": stored_type(src), "x_out": stored_type(out)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4_000_000)
    a = ap.parse_args()
    V, F = torus_of_size(a.n)
    recs = []
    with tempfile.TemporaryDirectory() as tmp:
        for dt in (np.float32, np.float64):
            r = one_precision(V, F, dt, Path(tmp))
            print(r, flush=True)
            recs.append(r)
    rows = [[r["dtype"], r["n"], r["m"], f"{r['bytes'] / 1e6:.0f}", f"{r['write_s']:.2f}", f"{r['raw_write_s']:.2f}",
             f"{r['write_s'] / r['raw_write_s']:.1f}×", f"{r['read_s']:.2f}", f"{r['raw_read_s']:.2f}",
             f"{r['read_s'] / r['raw_read_s']:.1f}×", f"{r['x_in']} → {r['x_out']}", "yes" if r["exact"] else "NO"] for r in recs]
    table = md_table(["precision", "vertices", "faces", "file (MB)", "save_mesh (s)", "raw write (s)", "ratio",
                      "load_mesh (s)", "raw read (s)", "ratio", "x: input → output", "read back exactly"], rows)
    lines = ["Best of three. An input PLY in each precision is read with `load_mesh` and written back "
             "with `save_mesh` (atomic), as the CLI does; the raw columns write and read the same vertex and "
             "face arrays with `tofile`/`fromfile`, the floor for these bytes.", "", table, "",
             "Before PLY files were parsed without `trimesh.load`'s scene round trip (it wraps the mesh in "
             "a Scene and deep-copies it back out), `load_mesh` took 2.05 s (float32) and 3.10 s (float64) "
             "here, on the same machine the same day (commit 1a8a081)."]
    write_report("io_large.md", "Binary PLY I/O at 4M vertices", lines)
    write_json("io_large.json", recs)


if __name__ == "__main__":
    main()
