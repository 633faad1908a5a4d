"""The PD controller's demonstrations for a few gains: every task's training and test targets
(darc.target_sets), reached from the home pose in the task's steps.

    python -m experiments.studies.pd_gains [KP,KD ...] [--speed RAD_S]
    (default: reacher2d's KP, KD; --speed: the set-point's speed, default reacher2d.REF_SPEED)

Per gains and target set: targets within 1 cm at the end, the steps to get there for good
(median, max), collision steps, the largest |action|, the share of actions at the bound, and
chatter: the share of steps whose action change reverses the last one's by more than 0.01."""
import sys

# First: reproduce sets the numeric pins before NumPy loads, so they apply in this process.
from experiments.runner import reproduce  # noqa: F401

import numpy as np

import darc
import reacher2d as r2d


def report(demos, targets):
    tips = np.stack([d["trajectory"][:, :2] for d in demos])             # (n, T, 2)
    u = np.stack([d["trajectory"][:, 2:] for d in demos])
    miss = np.linalg.norm(tips - targets[:, None], axis=2) >= darc.SUCCESS_RADIUS
    # the first step from which the tip stays within 1 cm (T + 1: never)
    settle = np.where(miss[:, ::-1].any(1), miss.shape[1] - np.argmax(miss[:, ::-1], 1), 0) + 1
    du = np.diff(u, axis=1)
    chatter = np.mean((du[:, 1:] * du[:, :-1] < 0) & (np.abs(du[:, 1:]) > 0.01))
    return (f"{np.sum(~miss[:, -1])}/{len(targets)} within 1 cm, settled by step "
            f"{np.median(settle):.0f} (max {settle.max()}), "
            f"{sum(int(d['collisions'].sum()) for d in demos)} collision steps, max |a| "
            f"{np.abs(u).max():.2f}, at the bound {np.mean(np.abs(u) >= 1):.1%}, "
            f"chatter {chatter:.1%}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--speed" in args:
        i = args.index("--speed")
        r2d.REF_SPEED = float(args[i + 1])     # read by collect_demonstrations
        del args[i:i + 2]
    gains = [tuple(map(float, g.split(","))) for g in args] or [(r2d.KP, r2d.KD)]
    for kp, kd in gains:
        r2d.KP, r2d.KD = kp, kd                # read by pd_action
        print(f"## KP {kp}, KD {kd}, set-point {r2d.REF_SPEED} rad/s")
        for task in ("reach", "obstacle"):
            sets, spec = darc.target_sets(task), darc.TASKS[task]
            for name in ("train", "test", "heldout"):
                demos = r2d.collect_demonstrations(sets[name], spec["steps"], spec["obstacle"])
                print(f"  {task:8s} {name:7s} {report(demos, sets[name])}")
