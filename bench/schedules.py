"""σ schedules only: APG iterations to a relative energy gap of 1e-3, per model and schedule.

    python bench/schedules.py

Fandisk and the shared bunny pair under 20 % impulses; the paper's model (λ = 11, ν = 2, ω = 1)
and the surface defaults (λ = 100, ν = 6, ω = 0); the package's "fast" and "paper" schedules and
the earlier default (σ ×1.3, σ ≤ 1000) that "fast" replaced. Writes bench/results/schedules.{md,json}.
"""

from __future__ import annotations

from common import MESHES, write_json, write_report
from warpframe.benchmark import schedule_efficiency, schedule_table
from warpframe.solver import SCHEDULES, Schedule

SCHEDULES_MEASURED = {
    "fast (σ ×1.5, σ ≤ 1e4, p = 5)": SCHEDULES["fast"],
    "earlier fast (σ ×1.3, σ ≤ 1000, p = 5)": Schedule("earlier fast", 1.0, 1.3, 0.0, 5, 1000.0),
    "paper (σ += 1, p = 25)": SCHEDULES["paper"],
}


def main():
    recs = schedule_efficiency(MESHES if MESHES.exists() else None, quick=False, schedules=SCHEDULES_MEASURED)
    write_json("schedules.json", recs)
    md = ["APG iterations until the energy stays within a relative gap of 1e-3 of a long reference run "
          "(Warp CPU, float64, 20 % impulses, seed 0).", "", schedule_table(recs), ""]
    write_report("schedules.md", "σ schedules", md)


if __name__ == "__main__":
    main()
