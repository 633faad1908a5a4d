"""The reward a stage-2 policy sees while it explores: each seed's CESN of a protocol, three open-
loop plans in the protocol's action space, and Gaussian noise of std sigma on every decision's
action (clipped to [-1, 1], as ppo_numpy clips its samples), over the test targets, several
draws each. Appends one JSON line per protocol, task, seed, plan and sigma to LOG (the training
return, the share within 1 cm, the collision steps) and prints the table of LOG.

    python -m experiments.studies.noise_tube PROTOCOL TASK LOG [--seeds N] [--draws D]
        [--sigmas 0,0.05,...]

The plans: "search" (darc.search_contexts' best held actions per target, at the protocol's
strength), "cesn" (the CESN alone: its
context the target) and "zero" (a = 0, where a fresh policy's mean starts: for the paper's
"context" action the base, for ours' offsets the CESN alone again)."""
import argparse
import json
import time

from experiments.runner import reproduce  # first: its pins apply in the workers
from experiments.runner.protocols import PROTOCOLS

import numpy as np

import darc

SIGMAS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 1.0)


def plans(task, goals, cesn, env_kw, search, seed):
    """The three open-loop plans, each (n, decisions, 2) actions."""
    decisions = darc.TASKS[task]["steps"] // darc.TASKS[task]["k"]
    found = darc.search_contexts(task, goals, cesn, seed=seed, env_kw=env_kw, **search)
    held = np.repeat(found["plan"], decisions // search["phases"], axis=1)
    zero = np.zeros((len(goals), decisions, 2))
    alone = (np.repeat(goals[:, None] / darc.ARM_REACH, decisions, axis=1)
             if env_kw["action"] == "context" else zero)
    return {"search": held, "cesn": alone, "zero": zero}


def under_noise(task, goals, cesn, env_kw, plan, sigma, draws, seed):
    """Each target's plan played `draws` times with noise sigma: the mean training return (the
    rewards PPO sums, terminal included), the share within 1 cm and the collision steps."""
    n = len(goals)
    env = darc.TaskEnv(task, np.repeat(goals, draws, axis=0), num_envs=n * draws, cesn=cesn,
                       autoreset=False, **env_kw)
    env.reset(options={"goal_indices": np.arange(n * draws)})
    rng = np.random.default_rng(seed)
    total, hits = np.zeros(n * draws), 0
    for d in range(plan.shape[1]):
        a = np.repeat(plan[:, d], draws, axis=0) + sigma * rng.standard_normal((n * draws, 2))
        _, reward, _, _, info = env.step(np.clip(a, -1.0, 1.0))
        total, hits = total + reward, hits + info["collision_steps"].sum()
    return float(total.mean()), float(np.mean(info["distance"] < darc.SUCCESS_RADIUS)), int(hits)


def job(protocol, task, seed, draws, sigmas):
    t0, spec = time.perf_counter(), reproduce.run_settings(protocol, task)
    cesn = darc.fit_task_cesn(task, seed, **spec["cesn"])
    env_kw = spec["darc"]["env_kw"]
    env_kw = {k: v for k, v in env_kw.items() if k in ("action", "delta")}   # the action alone
    goals = darc.target_sets(task)["test"]
    rows = []
    for name, plan in plans(task, goals, cesn, env_kw, spec["search"], seed).items():
        for sigma in sigmas:
            ret, reached, hits = under_noise(task, goals, cesn, env_kw, plan, sigma, draws, seed)
            rows.append({"protocol": protocol, "task": task, "seed": seed, "plan": name,
                         "sigma": sigma, "return": ret, "success": reached,
                         "collision_steps": hits, "draws": draws, "action": env_kw["action"]})
    for row in rows:
        row["seconds"] = round(time.perf_counter() - t0, 1)
    return rows


def run_job(args):     # imap_unordered passes one argument
    return job(*args)


def table(rows):
    """Per protocol, task and plan: the mean training return over the seeds at each sigma (the
    share within 1 cm in brackets)."""
    keys = sorted({(r["protocol"], r["task"], r["plan"]) for r in rows})
    sigmas = sorted({r["sigma"] for r in rows})
    out = ["| protocol | task | plan | " + " | ".join(f"σ {s:g}" for s in sigmas) + " |",
           "|" + " --- |" * (3 + len(sigmas))]
    for key in keys:
        cells = []
        for s in sigmas:
            mine = [r for r in rows if (r["protocol"], r["task"], r["plan"]) == key
                    and r["sigma"] == s]
            ret = np.mean([r["return"] for r in mine])
            share = np.mean([r["success"] for r in mine])
            cells.append(f"{ret:.1f} ({100 * share:.0f} %)")
        out.append(f"| {key[0]} | {key[1]} | {key[2]} | " + " | ".join(cells) + " |")
    return "\n".join(out)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("protocol", choices=tuple(PROTOCOLS))
    parser.add_argument("task", choices=("reach", "obstacle"))    # the tasks with a search
    parser.add_argument("log")
    parser.add_argument("--seeds", type=int, help="default: the protocol's")
    parser.add_argument("--draws", type=int, default=8, help="noise draws per target")
    parser.add_argument("--sigmas", default=",".join(map(str, SIGMAS)))
    args = parser.parse_args()
    seeds = args.seeds or PROTOCOLS[args.protocol][args.task]["seeds"]
    sigmas = [float(s) for s in args.sigmas.split(",")]
    jobs = [(args.protocol, args.task, s, args.draws, sigmas) for s in range(seeds)]
    with reproduce.worker_pool(2) as pool:
        for rows in pool.imap_unordered(run_job, jobs):    # logged as each seed ends
            with open(args.log, "a") as f:
                f.writelines(json.dumps(r) + "\n" for r in rows)
    with open(args.log) as f:
        print(table([json.loads(line) for line in f]))
