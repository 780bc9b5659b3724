"""The primal-dual step ratio rebalanced by the certificate's halves, fitted on a training split.

    python bench/step_balance.py [--quick]

The default solver's work to the default tolerance (W/Wᵀ pairs until the certified relative
gap is 1e-4), with the automatic parameters at strength 1, for candidate values of
``(Schedule.balance, Schedule.balance_factor)`` (``balance_decay`` 0.95), and for no rebalancing
(the fixed ratio of Chambolle & Pock's Algorithm 2 from the fitted first step). After each
check, a group share of the certified gap above the band shortens the primal step and
lengthens the dual one by the factor, a share below it does the opposite (solver.rebalanced,
docs/design.md §3b). The splits and the noise families are those of bench/first_step.py:
procedural meshes up to 163k and three shared models with seed 0 for training, the other shared
models with seed 1 for the report. The rebalancing is there to bound the work, so the fitted
candidate is the one with the fewest pairs in its worst training case, then the fewest in all.
Writes bench/results/step_balance.{md,json}.
"""

from __future__ import annotations

import dataclasses

import warpframe as wf
from common import write_json, write_report
from first_step import fit, table
from warpframe.options import SCHEDULES

#: (band, factor); None: no rebalancing
CANDIDATES = (None, ((0.3, 0.7), 1.5), ((0.4, 0.8), 1.5), ((0.5, 0.9), 1.5), ((0.3, 0.7), 2.0), ((0.4, 0.8), 2.0),
              ((0.5, 0.9), 2.0))


def schedule(candidate) -> tuple[str, wf.Schedule]:
    base = SCHEDULES["primal-dual"]
    if candidate is None:
        return "none", dataclasses.replace(base, balance=None)
    (lo, hi), factor = candidate
    return f"{lo:g}–{hi:g} ×{factor:g}", dataclasses.replace(base, balance=(lo, hi), balance_factor=factor)


def most_pairs(recs, label: str) -> int:
    return max(r["pairs"][label] for r in recs)


def main():
    candidates = dict(map(schedule, CANDIDATES))
    quick, train, fitted, shown, report = fit(
        __doc__.splitlines()[0], candidates,
        lambda recs, c: (most_pairs(recs, c), sum(r["pairs"][c] for r in recs)), lambda fitted: ["none", fitted])
    lines = [f"Command: `python bench/step_balance.py{' --quick' if quick else ''}`"
             f"{' (training meshes up to 41k vertices)' if quick else ''}.", "",
             f"Fitted on the training split: **{fitted}** (band of the group share, factor; the fewest pairs in "
             "the worst case, then in all). \"none\" keeps the step ratio fixed.", "",
             "| pairs | " + " | ".join(candidates) + " |", "|---|" + "---|" * len(candidates),
             "| training, in all | " + " | ".join(str(sum(r["pairs"][c] for r in train)) for c in candidates) + " |",
             "",
             "W/Wᵀ pairs to the certified relative gap 1e-4 (bold: the case's best; +: not reached). Backend auto "
             "(OpenCL here), float32, automatic parameters at strength 1, the fitted first step "
             "(bench/results/first_step.md), balance_decay 0.95.", "",
             "## Training split (procedural meshes and three shared models, seed 0)", "",
             table(train, list(candidates)), "", "## Report split (the other shared models, seed 1)", "",
             "The ratios here are to the better of the two candidates shown.", "", table(report, shown)]
    write_report("step_balance.md", "The primal-dual step ratio, rebalanced: fitted on a training split", lines)
    write_json("step_balance.json", {"fitted": fitted, "train": train, "report": report})


if __name__ == "__main__":
    main()
