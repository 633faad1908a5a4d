"""The search bound at several strengths, outside `python darc.py` (a strong search on the
obstacle task takes minutes per seed): for each seed's CESN of a protocol, the targets of the
test and held-out sets that darc.search_contexts brings within 1 cm with no collision step.
Appends one JSON line per seed, set and strength to LOG and prints the table of LOG.

    python -m experiments.studies.search_bound PROTOCOL TASK LOG [--seeds N] [--first-seed S]
        [--strength PHASES,POPULATION,ITERATIONS ...] [--cesn JSON]
        [--action offset|context]

--first-seed S runs seeds S to N - 1 only, to add seeds to a log that has the first S."""
import argparse
import json
import time

# First: reproduce sets the numeric pins before NumPy loads (in this process and the workers).
from experiments.runner import reproduce
from experiments.runner.protocols import PROTOCOLS
from experiments.studies.sweep_stage2 import JOINTS

import numpy as np

import darc


def job(protocol, task, seed, part, phases, population, iterations, cesn_kw, action):
    t0 = time.perf_counter()
    # The seed's CESN as the protocol's runs fit it (its settings for the task), with cesn_kw's
    # changes.
    cesn = darc.fit_task_cesn(task, seed, **{**reproduce.run_settings(protocol, task)["cesn"],
                                             **cesn_kw})
    found = darc.search_contexts(task, darc.target_sets(task)[part], cesn, phases=phases,
                                 population=population, iterations=iterations, seed=seed,
                                 env_kw=dict(action=action))
    ok = (found["final_distance"] < darc.SUCCESS_RADIUS) & (found["collision_steps"] == 0)
    return {"protocol": protocol, "task": task, "seed": seed, "n_reservoir": cesn.n_reservoir,
            "ridge": cesn.config["ridge"], "cesn": cesn_kw, "action": action,
            "set": part, "phases": phases, "joints": JOINTS,
            "population": population, "iterations": iterations, "success": int(ok.sum()),
            "n": len(ok), "seconds": round(time.perf_counter() - t0, 1)}


def run_job(args):     # imap_unordered passes one argument
    return job(*args)


def with_defaults(row):
    """A logged row with the fields rows logged before them lacked (the light joints, ridge 1,
    the protocol's CESN, the offset action)."""
    return {"joints": "light", "ridge": 1.0, "cesn": {}, "action": "offset", **row}


def table(rows):
    """One markdown row per protocol, task, CESN size and strength: test and held-out, summed
    over seeds."""
    fields = ("protocol", "task", "n_reservoir", "phases", "population", "iterations", "joints",
              "ridge", "cesn", "action")
    out = ["| protocol | task | CESN units | search | joints, ridge, CESN changes, action | seeds "
           "| test | held-out | s per set |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    rows = [{**r, "cesn": json.dumps(r["cesn"])} for r in map(with_defaults, rows)]
    for key in sorted({tuple(r[f] for f in fields) for r in rows}):
        mine = [r for r in rows if tuple(r[f] for f in fields) == key]
        score = {part: [r for r in mine if r["set"] == part] for part in ("test", "heldout")}
        cells = [f"{sum(r['success'] for r in v)}/{sum(r['n'] for r in v)}"
                 for v in score.values()]
        out.append(f"| {key[0]} | {key[1]} | {key[2]} | {key[3]} phases, {key[4]} x {key[5]} | "
                   f"{key[6]}, {key[7]:g}, {key[8]}, {key[9]} | {len(score['test'])} | {cells[0]} | {cells[1]} | "
                   f"{np.mean([r['seconds'] for r in mine]):.0f} |")
    return "\n".join(out)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("protocol", choices=tuple(PROTOCOLS))
    parser.add_argument("task", choices=("reach", "obstacle"))
    parser.add_argument("log")
    parser.add_argument("--seeds", type=int, default=None, help="default: the protocol's")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--strength", nargs="+", default=["4,16,10"],
                        help="PHASES,POPULATION,ITERATIONS (default 4,16,10, the run's)")
    parser.add_argument("--cesn", type=json.loads, default={},
                        help='changes to the protocol\'s CESN settings, as JSON: \'{"leak": 0.2}\'')
    parser.add_argument("--action", default="offset", choices=("offset", "context"),
                        help="what a held action sets (darc.TaskEnv's action; default offset)")
    args = parser.parse_args()
    seeds = args.seeds or PROTOCOLS[args.protocol][args.task]["seeds"]
    strengths = [tuple(int(v) for v in s.split(",")) for s in args.strength]
    jobs = [(args.protocol, args.task, seed, part, *st, args.cesn, args.action)
            for st in strengths for seed in range(args.first_seed, seeds)
            for part in ("test", "heldout")]
    with reproduce.worker_pool(2) as pool:
        for out in pool.imap_unordered(run_job, jobs):      # logged as each search ends
            with open(args.log, "a") as f:
                f.write(json.dumps(out) + "\n")
    with open(args.log) as f:
        print(table([json.loads(line) for line in f]))
