"""The circle's approach against the speed of the obstacle task's demonstrations (the circle
reuses that task's CESN): for each PD set-point speed, the PD controller on the obstacle task's
training and test targets, the CESN alone (seed 0) on the obstacle task and on the circle, and a
cross-entropy search over three offsets held for the circle's first 6 decisions (the CESN alone
after them). Errors are the mean radial error of the first 30 steps and of the 270 after.

    python -m experiments.studies.circle_approach [SPEED ...]
    (rad/s; default 3 4.5 6, 6 the project's)"""
import sys

# First: reproduce sets the numeric pins before NumPy loads, so they apply in this process.
from experiments.runner import reproduce  # noqa: F401

import numpy as np

import darc
import reacher2d as r2d

# The CESN the record's table was measured with: 300 units (the circle's own, protocols.py's,
# has 600), spectral radius 0.5, leak 1, scales 0.3, ridge 1; feedback and the relabelled
# augmentation (darc.fit_task_cesn's defaults).
CESN = dict(n_reservoir=300, spectral_radius=0.5, leak=1.0, context_scale=0.3,
            feedback_scale=0.3, ridge=1.0)


def approach_search(cesn, goal, seed=0):
    """The search over 3 offsets, each held 2 decisions, the CESN alone after them; returns the
    best plan's (mean, first 30, after) radial errors."""
    found = darc.search_contexts("circle", goal, cesn, phases=3, hold=2, population=32,
                                 iterations=12, seed=seed, init_std=0.7)
    e = darc.radial_errors(found["paths"], "circle")[0]
    return e.mean(), e[:30].mean(), e[30:].mean()


if __name__ == "__main__":
    sets, goal = darc.target_sets("obstacle"), darc.target_sets("circle")["test"]
    print("| speed (rad/s) | PD train, collision steps | PD test, collision steps | CESN alone test "
          "| CESN alone circle: mean, first 30, after (mm) | search over the approach (mm) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for speed in map(float, sys.argv[1:] or (3, 4.5, 6)):
        r2d.REF_SPEED = speed   # read by collect_demonstrations
        pd = {n: darc.evaluate_pd("obstacle", sets[n]) for n in ("train", "test")}
        pd_cells = [f"{np.sum(p['final_distance'] < 0.01)}/{len(p['final_distance'])}, "
                    f"{p['collision_steps'].sum()}" for p in pd.values()]
        cesn = darc.fit_task_cesn("circle", 0, **CESN)
        alone = darc.evaluate(darc.zero_action, "obstacle", sets["test"], cesn=cesn)
        e = darc.radial_errors(darc.evaluate(darc.zero_action, "circle", goal,
                                             cesn=cesn)["paths"], "circle")[0]
        mm = lambda v: f"{v * 1000:.1f}"
        print(f"| {speed} | {pd_cells[0]} | {pd_cells[1]} | "
              f"{np.sum(alone['final_distance'] < 0.01)}/64 | {mm(e.mean())}, {mm(e[:30].mean())},"
              f" {mm(e[30:].mean())} | {', '.join(map(mm, approach_search(cesn, goal)))} |",
              flush=True)
