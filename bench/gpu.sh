#!/usr/bin/env bash
# CUDA checks, the throughput suite and the layout comparison on cuda:0, in one command.
#
#   bash bench/gpu.sh RESULTS_DIR [WHEELS_DIR]
#
# Assumes only Python 3 with pip and NumPy on the GPU machine (no network). warp-lang and the
# other wheels this needs are shipped alongside in WHEELS_DIR (default: bench/wheels, filled on a
# networked machine with `pip download -d bench/wheels warp-lang scipy trimesh tqdm matplotlib
# pytest hypothesis pyopencl pocl-binary-distribution --python-version 3.12 --only-binary=:all:`)
# and installed with --no-index. Everything runs under a time limit so that the whole script
# stays under 8 minutes; results land in RESULTS_DIR.
set -uo pipefail
out=${1:?usage: bench/gpu.sh RESULTS_DIR [WHEELS_DIR]}
here=$(cd "$(dirname "$0")/.." && pwd)
wheels=${2:-$here/bench/wheels}
mkdir -p "$out"
log="$out/gpu_run.log"
exec > >(tee -a "$log") 2>&1
echo "== $(date -u) on $(hostname)"
nvidia-smi || true
python3 -m venv /tmp/wf-gpu-venv --system-site-packages
. /tmp/wf-gpu-venv/bin/activate
if [ -d "$wheels" ]; then
  pip install --no-index --find-links "$wheels" -q warp-lang scipy trimesh tqdm matplotlib pytest hypothesis || exit 3
fi
pip install --no-index --no-deps --no-build-isolation -q -e "$here" || exit 3
python - <<'PY'
import warp as wp
wp.init()
print("CUDA available:", wp.is_cuda_available(), [str(d) for d in wp.get_devices()])
PY
# 1. the kernel-level tests, which add cuda:0 to their device list when Warp sees a GPU
timeout 150 python -m pytest -q -p no:cacheprovider "$here/tests/test_backends.py" "$here/tests/test_frame.py" "$here/tests/test_options.py" -x \
  | tee "$out/gpu_tests.txt"
# 2. the throughput suite (it benchmarks warp on cuda:0 next to the CPU backends)
timeout 180 python "$here/bench/throughput.py" --quick --out "$out"
# 3. the neighbour-table layouts on cuda:0 (CSR against the padded "hyb" table), 100k to 1M vertices
timeout 90 python "$here/bench/layout.py" --only cuda --out "$out"
# 4. large meshes on the GPU: 10M vertices, to the default tolerance
timeout 120 python - "$out" <<'PY'
import json, sys, time
import numpy as np
import warpframe as wf
from warpframe.meshes import torus
V, F = torus(4000, 2500)
noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=0)
t = time.perf_counter(); r = wf.denoise(noisy, F, backend="warp", device="cuda:0"); total = time.perf_counter() - t
rec = {"n": len(V), "seconds_total": total, "solver_seconds": r.seconds, "outer": r.outer_iterations,
       "inner": r.inner_iterations, "converged": r.converged, "device": r.device}
print(rec)
json.dump(rec, open(sys.argv[1] + "/gpu_10M.json", "w"), indent=2)
PY
echo "== done $(date -u)"
