"""Ours' protocol with CleanRL's value clip (clip_vloss) on and off: DARC and PPO on torques,
each task at its protocol's seeds (4 on the obstacle task, 3 on the circle, 2 on reaching),
trained and scored as the runner does (reproduce.stage1, reproduce.run_model), ours' settings
otherwise. One process per job (--workers); rows to --out (runs/value_clip.jsonl by default),
then the table.

    python -m experiments.studies.value_clip [--tasks reach,obstacle,circle] [--workers 2]
"""
import argparse
import json
import os

from experiments.runner import reproduce   # first: it pins NumPy before NumPy loads

import darc  # noqa: E402


def one(task, model, seed, clip):
    """One trained model of ours' protocol with clip_vloss=clip: its test (and held-out) score."""
    settings = reproduce.run_settings("ours", task)
    run = dict(settings[model], ppo_kw={**settings[model]["ppo_kw"], "clip_vloss": clip})
    cesn, sets, _, _ = reproduce.stage1(task, task, seed, settings["cesn"])
    out = reproduce.run_model(task, darc.task_spec(task), model, seed, cesn, sets, run)
    row = {"task": task, "model": model, "seed": seed, "clip_vloss": clip,
           "test": darc.score(out["test"], task), "seconds": round(out["seconds"], 1)}
    if out["heldout"] is not None:
        row["heldout"] = darc.score(out["heldout"], task)
    print(json.dumps(row), flush=True)
    return row


def table(rows):
    """Per task and model: the test score per seed and pooled, clip on against off."""
    out = ["| task | model | clip_vloss | test, per seed | test, pooled (mean for the circle) "
           "| held-out, pooled |", "|" + " --- |" * 6]
    for task in dict.fromkeys(r["task"] for r in rows):
        tracking = darc.kind(darc.task_spec(task)) == "tracking"
        fmt = (lambda v: f"{v * 1000:.2f} mm") if tracking else str
        for model in ("darc", "ppo"):
            for clip in (True, False):
                rs = sorted((r for r in rows if (r["task"], r["model"], r["clip_vloss"])
                             == (task, model, clip)), key=lambda r: r["seed"])
                if not rs:
                    continue
                tests = [r["test"] for r in rs]
                pooled = sum(tests) / len(tests) if tracking else sum(tests)
                held = sum(r["heldout"] for r in rs) if "heldout" in rs[0] else "-"
                out.append(f"| {task} | {model} | {clip} | {', '.join(map(fmt, tests))} | "
                           f"{fmt(pooled)} | {held} |")
    return "\n".join(out)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default="reach,obstacle,circle")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=os.path.join("runs", "value_clip.jsonl"))
    args = parser.parse_args()
    jobs = [(t, m, s, clip) for t in args.tasks.split(",") for m in ("darc", "ppo")
            for s in range(reproduce.PROTOCOLS["ours"][t]["seeds"]) for clip in (True, False)]
    jobs.sort(key=lambda j: -reproduce.run_settings("ours", j[0])[j[1]]["episodes"]
              * darc.TASKS[j[0]]["steps"])      # the longest first
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with reproduce.worker_pool(args.workers) as pool:
        rows = pool.starmap(one, jobs, chunksize=1)
    with open(args.out, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)
    print(table(rows))
