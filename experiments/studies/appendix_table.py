"""The demonstrations' feedback ranges and their +-5 % noise, beside the paper's Appendix table;
then a start pose and a PD set-point speed chosen by a stated rule, and what they do to stage 1.

    python -m experiments.studies.appendix_table          # the table only: a few seconds
    python -m experiments.studies.appendix_table --rule   # + the rule's search and stage 1: 7 min

The table: for each task's demonstrations (darc.fit_task_cesn's: the PD controller from
reacher2d.HOME_Q to the training targets, the set-point moving at reacher2d.REF_SPEED), each
feedback channel's range over every step of every demonstration, and the noise CESN.fit adds
(Appendix A: uniform, +-5 % of the channel's range, which is how the paper's own table's noise
column follows from its range column: 0.05 x 3.20 = 0.16 rad for q1). Reaching's CESN takes
no feedback in the paper protocol, so the paper's table is read as the obstacle task's (whose
CESN the circle reuses).

The rule (--rule): among start poses on a grid over Reacher-v5's joint ranges (q1 every 30 deg,
q2 in 0, 0.5, ..., 3 rad: Reacher-v5's own reset centre (0, 0) among them) and set-point speeds of 3
to 12 rad/s, the one whose obstacle-task demonstrations come closest to the paper's table (the
sum over its 8 bounds of |here - paper| / the paper's width of that channel), where every
demonstration still ends within 1 cm of its target without touching the obstacle. Poses are
scored at today's speed, then speeds at the 3 best poses. The pick is adopted for the paper
protocol only if it differs from today's and its stage 1 is not worse: the paper protocol's
CESN alone on each task's test targets (reaching and the obstacle task: successes, summed over
the protocol's seeds; the circle: the mean radial error) and on the demonstrated targets, all at
least as good. The CESN alone starts from the pose it was demonstrated from. Stage 1 is also
shown from Reacher-v5's reset centre at today's speed, for comparison.
"""
import argparse
import sys
import time

# First: reproduce sets the numeric pins before NumPy loads, so they apply in this process.
from experiments.runner import reproduce  # noqa: F401
from experiments.runner.protocols import PROTOCOLS

import numpy as np

import darc
import reacher2d as r2d

CHANNELS = ("q1 (rad)", "q2 (rad)", "q̇1 (rad/s)", "q̇2 (rad/s)")
# The paper's Appendix table: each feedback channel's range (low, high).
PAPER = np.array([(-1.47, 1.73), (0.85, 3.0), (-3.95, 9.11), (-1.38, 6.09)])


def demonstrations(task, q0, speed):
    """The task's demonstrations (as fit_task_cesn collects them) from q0 at `speed` rad/s, or
    None where the planner finds no collision-free path from q0 to a target."""
    spec, today = darc.task_spec(task), r2d.REF_SPEED
    r2d.REF_SPEED = speed      # read by collect_demonstrations
    try:
        return r2d.collect_demonstrations(darc.training_targets(spec["obstacle"])[0],
                                          spec["demo_steps"], spec["obstacle"], q0=q0)
    except ValueError:         # plan_path: no collision-free path
        return None
    finally:
        r2d.REF_SPEED = today


def ranges(demos):
    """(4, 2): each feedback channel's (low, high) over every step of every demonstration."""
    F = np.concatenate([d["feedback"] for d in demos])
    return np.stack([F.min(0), F.max(0)], axis=1)


def demonstrated_well(demos):
    """Every demonstration ends within 1 cm of its target and never touches the obstacle."""
    return demos is not None and all(
        np.linalg.norm(d["trajectory"][-1, :2] - d["context"][-1]) < darc.SUCCESS_RADIUS
        and not d["collisions"].any() for d in demos)


def distance(r):
    """The rule's score: sum over the 8 bounds of |here - paper| / the paper's channel width."""
    return float(np.sum(np.abs(r - PAPER) / (PAPER[:, 1:] - PAPER[:, :1])))


def print_table(rows):
    """rows: (label, ranges) pairs, printed as a markdown table beside the paper's."""
    head = " | ".join(f"{label}: range, noise" for label, _ in rows)
    print(f"| feedback | {head} | paper (Appendix table): range, noise |")
    print("| --- |" + " --- |" * (len(rows) + 1))
    for j, name in enumerate(CHANNELS):
        cells = [f"[{r[j, 0]:.2f}, {r[j, 1]:.2f}], ±{0.05 * (r[j, 1] - r[j, 0]):.2f}"
                 for _, r in rows] + [f"[{PAPER[j, 0]:.2f}, {PAPER[j, 1]:.2f}], "
                                      f"±{0.05 * (PAPER[j, 1] - PAPER[j, 0]):.2f}"]
        print(f"| {name} | " + " | ".join(cells) + " |")


def search(log):
    """The rule's pick: (q0, speed, score), printing the best poses' and the speeds' scores."""
    today = r2d.REF_SPEED
    poses = [(round(np.deg2rad(a), 4), q2) for a in range(-180, 180, 30)
             for q2 in np.arange(0.0, 3.01, 0.5)]

    def score(q0, speed):    # inf where a demonstration fails
        demos = demonstrations("obstacle", q0, speed)
        s = distance(ranges(demos)) if demonstrated_well(demos) else np.inf
        log(f"q0 = ({q0[0]:+.3f}, {q0[1]:.1f}) at {speed} rad/s: "
            + (f"score {s:.2f}" if np.isfinite(s) else "a demonstration fails"))
        return s
    scored = sorted((score(q0, today), q0) for q0 in poses)
    fails = sum(not np.isfinite(s) for s, _ in scored)
    print(f"\n{len(poses)} poses at {today} rad/s, {fails} with a failed demonstration; the "
          "best five:\n")
    print("| start pose (deg) | score |\n| --- | --- |")
    for s, q0 in scored[:5]:
        print(f"| ({np.degrees(q0[0]):.0f}, {np.degrees(q0[1]):.0f}) | {s:.2f} |")
    speeds = (3.0, 4.5, 6.0, 8.0, 10.0, 12.0)
    picks = [(score(q0, v), q0, v) for _, q0 in scored[:3] for v in speeds]
    print("\nThe three best poses at other set-point speeds (-: a demonstration fails):\n")
    print("| start pose (deg) | " + " | ".join(f"{v} rad/s" for v in speeds) + " |")
    print("| --- |" + " --- |" * len(speeds))
    for i in range(3):
        row = picks[i * len(speeds):(i + 1) * len(speeds)]
        q0 = row[0][1]
        print(f"| ({np.degrees(q0[0]):.0f}, {np.degrees(q0[1]):.0f}) | "
              + " | ".join(f"{s:.2f}" if np.isfinite(s) else "-" for s, _, _ in row) + " |")
    best, q0, speed = min(picks)
    return q0, speed, best


def stage1(q0, speed):
    """The paper protocol's CESN alone, demonstrated from q0 at `speed` and started from q0:
    {task: (demonstrated targets reproduced or None, test measure)} summed over the seeds
    (the circle: the mean radial error over the seeds, in mm)."""
    home, today = r2d.HOME_Q, r2d.REF_SPEED
    r2d.REF_SPEED, r2d.HOME_Q = speed, q0     # read by collect_demonstrations and arm resets
    out = {}
    try:
        for task in ("reach", "obstacle", "circle"):
            p = PROTOCOLS["paper"][task]
            sets, train, test = darc.target_sets(task), 0, []
            for seed in range(p["seeds"]):
                cesn = darc.fit_task_cesn(task, seed, **p["cesn"])
                run = lambda goals: darc.evaluate(darc.zero_action, task, goals, cesn=cesn)
                if "train" in sets:
                    train += darc.successes(run(sets["train"]))
                    test.append(darc.successes(run(sets["test"])))
                else:
                    test.append(1000 * darc.tracking_error(run(sets["test"]), task))
            out[task] = ((train, sum(test)) if "train" in sets
                         else (None, float(np.mean(test))))
    finally:
        r2d.REF_SPEED, r2d.HOME_Q = today, home
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rule", action="store_true",
                        help="search the rule's start pose and speed and measure stage 1")
    args = parser.parse_args()
    t0 = time.time()
    log = lambda msg: print(f"[{time.time() - t0:5.0f} s] {msg}", file=sys.stderr, flush=True)
    q0, speed = r2d.HOME_Q, r2d.REF_SPEED
    print(f"Start pose {np.round(q0, 3).tolist()} rad, set-point {speed} rad/s:\n")
    demos = {task: demonstrations(task, q0, speed) for task in ("reach", "obstacle")}
    print_table([(task, ranges(d)) for task, d in demos.items()])
    # CESN.fit maps each input channel's range over the demonstrations onto [-1, 1]: so the
    # paper protocol's action box, a context of +-ARM_REACH on either axis, in the CESN's units.
    for task, d in demos.items():
        C = np.concatenate([e["context"] for e in d])
        centre, half = (C.max(0) + C.min(0)) / 2, (C.max(0) - C.min(0)) / 2
        box = lambda s: np.round((s * darc.ARM_REACH - centre) / half, 2).tolist()
        span = lambda j: np.round([C[:, j].min(), C[:, j].max()], 3).tolist()
        print(f"\n{task}: the demonstrated targets span x {span(0)}, y {span(1)} m; the paper "
              f"protocol's context box (+-{darc.ARM_REACH:.2f} m) is x {box(-1)[0]} to "
              f"{box(1)[0]}, y {box(-1)[1]} to {box(1)[1]} in the CESN's [-1, 1] units")
    print(f"\nscore of the obstacle task's ranges (the rule's): "
          f"{distance(ranges(demos['obstacle'])):.2f}")
    if args.rule:
        new_q0, new_speed, score = search(log)
        print(f"\nThe rule's pick: start pose ({new_q0[0]:+.3f}, {new_q0[1]:.2f}) rad "
              f"= ({np.degrees(new_q0[0]):.0f}, {np.degrees(new_q0[1]):.0f}) deg, set-point "
              f"{new_speed} rad/s, score {score:.2f}:\n")
        print_table([("obstacle", ranges(demonstrations("obstacle", new_q0, new_speed)))])
        print("\nThe paper protocol's stage 1 (CESN alone; reaching and obstacle: demonstrated "
              "targets reproduced and test successes, summed over its seeds; circle: mean radial "
              "error, mm):\n")
        print("| task | today | the pick | Reacher-v5's reset centre (0, 0) |")
        print("| --- | --- | --- | --- |")
        before, after = stage1(q0, speed), stage1(new_q0, new_speed)
        centre = stage1((0.0, 0.0), speed)    # for comparison only: the rule does not pick it
        for task in before:
            cell = lambda v: f"{v[1]:.2f} mm" if v[0] is None else f"{v[0]}, {v[1]}"
            print(f"| {task} | {cell(before[task])} | {cell(after[task])} | "
                  f"{cell(centre[task])} |")
        worse = any((a[1] > b[1]) if a[0] is None else (a[0] < b[0] or a[1] < b[1])
                    for b, a in zip(before.values(), after.values()))
        same = (tuple(new_q0) == tuple(q0) and new_speed == speed)
        print("\nAdopted for the paper protocol: "
              + ("no, the pick is today's" if same else "no, stage 1 is worse" if worse
                 else "yes"))
        log("done")
