"""Throughput suite (issues: Warp backend, OpenCL port, throughput and scaling).

    python bench/throughput.py [--quick] [--meshes ../shared/meshes] [--out bench/results]

Same as ``warpframe bench``. Writes throughput_{quick,full}.{json,md,png} to the output folder.
"""

import argparse
from pathlib import Path

from warpframe.benchmark import run

ROOT = Path(__file__).resolve().parents[1]

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small sizes only (< 5 minutes on 2 cores)")
    ap.add_argument("--meshes", default=str(ROOT.parent / "shared" / "meshes"))
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    a = ap.parse_args()
    run(a.out, quick=a.quick, meshes_dir=a.meshes if Path(a.meshes).exists() else None)
