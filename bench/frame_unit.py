"""The surface frame's unit: 80 mean edge lengths (the default) against the bounding-box diagonal.

    python bench/frame_unit.py

λ weighs a squared displacement against the two ℓ1 terms, so the frame's unit sets their
balance (docs/design.md §2). The diagonal as unit is emulated exactly in the edge frame: the
minimiser depends on λ/unit only, so λ' = λ · unit/diagonal in the edge frame is the model that
λ had in the diagonal frame. Shared models (the six the defaults were fitted on, then larger
ones), the four noise families of bench/first_step.py, seed 1, defaults otherwise. Writes
bench/results/frame_unit.{md,json}.
"""

from __future__ import annotations

import numpy as np

import warpframe as wf
from common import MESHES, load_mesh, md_table, model_name, write_json, write_report
from first_step import FAMILIES, noisy
from warpframe.model import bbox_normalization, component_normalization
from warpframe.options import SURFACE
from warpframe.topology import build_topology

MODELS = ["pairs/fandisk/original.ply", "pairs/twelve/original.ply", "pairs/sharp_sphere/original.ply",
          "clean/bunny_small_3k.ply", "pairs/nicolo/original.ply", "clean/rockerarm_10k.ply",
          "pairs/block/original.ply", "clean/joint_21k.ply", "pairs/bunny/original.ply", "clean/armadillo_43k.ply"]


def diagonal_lam(Vn, F) -> float:
    """λ in the edge frame that is the default λ in the diagonal frame."""
    _, unit = component_normalization(Vn, build_topology(F, len(Vn)))
    return SURFACE.lam * float(unit[0, 0]) / bbox_normalization(Vn)[1]


def main():
    recs, rows = [], []
    for rel in MODELS:
        if not (MESHES / rel).exists():
            continue
        V, F = load_mesh(rel)
        name = model_name(rel)
        for fam in FAMILIES:
            Vn = noisy(V, F, fam, 1)
            lam_d = diagonal_lam(Vn, F)
            out = {}
            for unit, kw in (("diagonal", {"lam": lam_d}), ("80 edges", {})):
                r = wf.denoise(Vn, F, **kw)
                out[unit] = {"snr": wf.snr(r.vertices, V), "theta": wf.normal_error(r.vertices, F, V),
                             "pairs": r.operator_applications, "converged": bool(r.converged)}
            rec = {"mesh": name, "n": len(V), "family": fam, "input_snr": wf.snr(Vn, V), "lam_diagonal": lam_d, **out}
            print(rec, flush=True)
            recs.append(rec)
            d, e = out["diagonal"], out["80 edges"]
            rows.append([name, len(V), fam, f"{rec['input_snr']:.2f}", f"{lam_d:.0f}", f"{d['snr']:.2f}", f"{e['snr']:.2f}",
                         f"{e['snr'] - d['snr']:+.2f}", f"{d['theta']:.2f}", f"{e['theta']:.2f}", d["pairs"], e["pairs"]])
    gains = np.array([r["80 edges"]["snr"] - r["diagonal"]["snr"] for r in recs])
    write_report("frame_unit.md", "The surface frame's unit: 80 mean edge lengths against the diagonal", [
        "Command: `python bench/frame_unit.py`. Defaults (λ = 100 in the frame), seed 1; \"diagonal\" is the "
        "bounding-box diagonal as unit, emulated exactly by λ' (column λ') in the edge frame. SNR in dB, "
        "θ the mean face-normal error in degrees, pairs the W/Wᵀ pairs to the certified gap 1e-4.", "",
        md_table(["mesh", "n", "noise", "input SNR", "λ'", "SNR diagonal", "SNR 80 edges", "Δ SNR",
                  "θ diagonal", "θ 80 edges", "pairs diagonal", "pairs 80 edges"], rows), "",
        f"Δ SNR over {len(gains)} cases: mean {gains.mean():+.2f} dB, min {gains.min():+.2f}, max {gains.max():+.2f}."])
    write_json("frame_unit.json", recs)


if __name__ == "__main__":
    main()
