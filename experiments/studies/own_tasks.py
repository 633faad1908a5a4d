"""darc.py's defaults on tasks of one's own: do they make a DARC that beats the CESN alone?

Two tasks that are not in darc.TASKS, trained with nothing but the defaults (the recipe of the
task's kind, darc.RECIPES), as a student with the three files would:

    cesn = darc.fit_task_cesn(task, seed)
    model, _ = darc.train(task, goals, episodes, cesn=cesn, seed=seed)

  moved obstacle  the obstacle at (0.10, 0.10) m with a radius of 2.5 cm; 48 test and 48
                  held-out targets, area-uniform at 50-100 degrees and 12-19 cm out, with the
                  resting arm 5 mm clear of the obstacle and a path the PD controller can plan
  circle          a circle of radius 4 cm centred at (-0.05, 0.12) m, tracked once round

For each of 3 seeds: the CESN alone and DARC on the test targets (and the held-out ones), the
successes within 1 cm, or the circle's mean radial error. One process per seed (--workers).

    python -m experiments.studies.own_tasks [--episodes-obstacle N] [--episodes-circle N]
        [--seeds 3] [--out DIR]
"""
import argparse
import json
import multiprocessing
import os
import time

from experiments.runner import reproduce   # first: it pins NumPy before NumPy loads
import numpy as np  # noqa: E402

import darc  # noqa: E402
import reacher2d as r2d  # noqa: E402

MINE = {"moved obstacle": dict(darc.TASKS["obstacle"], obstacle=((0.10, 0.10), 0.025)),
        "circle": dict(darc.TASKS["circle"], center=(-0.05, 0.12), radius=0.04)}


def own_targets(n, stream, obstacle):
    """n targets, area-uniform at 50-100 degrees and 12-19 cm out, clear of the obstacle and
    with a path the PD controller can plan (the first n of a stream's candidates that are)."""
    rng, out = np.random.default_rng(np.random.SeedSequence(2026, spawn_key=(stream,))), []
    obstacle = r2d.Obstacle(*obstacle)
    while len(out) < n:
        r, a = np.sqrt(rng.uniform(0.12 ** 2, 0.19 ** 2)), np.deg2rad(rng.uniform(50, 100))
        p = np.array([r * np.cos(a), r * np.sin(a)])
        if not darc.clears(p[None], obstacle, 0.005)[0]:
            continue
        try:
            r2d.plan_path(r2d.HOME_Q, r2d.inverse_kinematics(p), obstacle)
        except ValueError:      # no collision-free path: the PD cannot demonstrate it
            continue
        out.append(p)
    return np.array(out)


def one_seed(name, seed, episodes):
    """The CESN alone and DARC, both with darc.py's defaults, on one task and seed."""
    t0 = time.perf_counter()
    task = MINE[name]
    if darc.kind(darc.task_spec(task)) == "tracking":
        sets = {"test": darc.circle_goals(task)}
    else:
        sets = {"test": own_targets(48, 0, task["obstacle"]),
                "heldout": own_targets(48, 1, task["obstacle"])}
    cesn = darc.fit_task_cesn(task, seed)
    model, _ = darc.train(task, sets["test"], episodes, cesn=cesn, seed=seed, log_every=0)
    row = {"task": name, "seed": seed, "episodes": episodes}
    for which, goals in sets.items():
        row[f"cesn {which}"] = darc.score(darc.evaluate(darc.zero_action, task, goals, cesn), task)
        row[f"darc {which}"] = darc.score(model.evaluate(goals), task)
    row["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(row), flush=True)
    return row


def table(rows):
    """The markdown table: per task and seed, the CESN alone against DARC."""
    out = ["| task | seed | episodes | CESN alone (test) | DARC (test) | CESN alone (held-out) "
           "| DARC (held-out) | s |", "|" + " --- |" * 8]
    fmt = lambda v: "-" if v is None else f"{v * 1000:.2f} mm" if isinstance(v, float) else v
    for r in rows:
        out.append(f"| {r['task']} | {r['seed']} | {r['episodes']} | {fmt(r['cesn test'])} | "
                   f"{fmt(r['darc test'])} | {fmt(r.get('cesn heldout'))} | "
                   f"{fmt(r.get('darc heldout'))} | {r['seconds']} |")
    return "\n".join(out)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes-obstacle", type=int, default=4000)
    parser.add_argument("--episodes-circle", type=int, default=1536)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", help="folder for own_tasks.md (default: a new one in runs/)")
    args = parser.parse_args()
    out = args.out or os.path.join(reproduce.ROOT, "runs",
                                   f"own_tasks-{time.strftime('%Y%m%d-%H%M%S')}")
    os.makedirs(out, exist_ok=True)
    episodes = {"moved obstacle": args.episodes_obstacle, "circle": args.episodes_circle}
    jobs = [(name, s, episodes[name]) for name in MINE for s in range(args.seeds)]
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        rows = pool.starmap(one_seed, jobs, chunksize=1)
    text = table(rows)
    with open(os.path.join(out, "own_tasks.md"), "w") as f:
        f.write(text + "\n")
    print(text, f"\nwrote {os.path.relpath(os.path.join(out, 'own_tasks.md'), reproduce.ROOT)}",
          sep="\n")


if __name__ == "__main__":
    main()
