"""Stage-2 levers, measured: train DARC (or PPO) per config and seed, two at a time, and append
test / held-out successes to a JSON-lines log.

    python sweep_stage2.py TASK LOG CONFIG [CONFIG ...]"""
import json
import sys
import time

import numpy as np

import darc

CONFIGS = {   # name: (model, episodes, TaskEnv options, train options: PPO overrides, warm,
              # extra: that many more training targets)
    "base": ("darc", 5000, {}, {}),
    "delta": ("darc", 5000, dict(delta=0.25, time=True), {}),
    "time": ("darc", 5000, dict(time=True), {}),
    "rollout512": ("darc", 5000, {}, dict(rollout_steps=512)),
    "delta_rollout512": ("darc", 5000, dict(delta=0.25, time=True), dict(rollout_steps=512)),
    "std-1": ("darc", 5000, {}, dict(init_log_std=-1.0)),
    "delta_std-1": ("darc", 5000, dict(delta=0.25, time=True), dict(init_log_std=-1.0)),
    "delta_15k": ("darc", 15000, dict(delta=0.25, time=True), {}),
    "base_15k": ("darc", 15000, {}, {}),
    "delta0.1": ("darc", 5000, dict(delta=0.1, time=True), {}),
    "delta0.5": ("darc", 5000, dict(delta=0.5, time=True), {}),
    "ppo_base": ("ppo", 5000, {}, {}),
    "ppo_time": ("ppo", 5000, dict(time=True), {}),
    "circle_base": ("darc", 2000, {}, {}),
    "circle_delta": ("darc", 2000, dict(delta=0.25, time=True), {}),
    "circle_delta_std-2": ("darc", 2000, dict(delta=0.25, time=True), dict(init_log_std=-2.0)),
    "circle_delta0.1_std-2": ("darc", 2000, dict(delta=0.1, time=True), dict(init_log_std=-2.0)),
    "reach_delta0.5": ("darc", 20000, dict(delta=0.5, time=True), {}),
    "reach_delta1": ("darc", 20000, dict(delta=1.0, time=True), {}),
    "reach_base": ("darc", 20000, {}, {}),
    "circle_6k": ("darc", 6000, {}, {}),
    "circle_std-2.5": ("darc", 2000, {}, dict(init_log_std=-2.5)),
    "circle_epochs30": ("darc", 2000, {}, dict(epochs=30)),
    "delta_15k_epochs20": ("darc", 15000, dict(delta=0.25, time=True), dict(epochs=20)),
    "delta_15k_rollout4096": ("darc", 15000, dict(delta=0.25, time=True), dict(rollout_steps=4096)),
    "ppo_15k": ("ppo", 15000, {}, {}),
    "reach_delta1_40k": ("darc", 40000, dict(delta=1.0, time=True), {}),
    "delta_30k": ("darc", 30000, dict(delta=0.25, time=True), {}),
    "circle_15k": ("darc", 15000, {}, {}),
    "delta_15k_focus0.75": ("darc", 15000, dict(delta=0.25, time=True, focus=0.75), {}),
    "delta_15k_focus0.9": ("darc", 15000, dict(delta=0.25, time=True, focus=0.9), {}),
    "ppo_15k_focus0.75": ("ppo", 15000, dict(focus=0.75), {}),
    "ppo_15k_focus0.9": ("ppo", 15000, dict(focus=0.9), {}),
    "reach_ppo": ("ppo", 20000, {}, {}),
    "reach_ppo_focus0.75": ("ppo", 20000, dict(focus=0.75), {}),
    "delta_15k_focus0.75_lambda1": ("darc", 15000, dict(delta=0.25, time=True, focus=0.75),
                                    dict(gae_lambda=1.0)),
    "delta_15k_focus0.75_h128": ("darc", 15000, dict(delta=0.25, time=True, focus=0.75),
                                 dict(hidden=(128, 128))),
    "delta_30k_focus0.75": ("darc", 30000, dict(delta=0.25, time=True, focus=0.75), {}),
    "delta_15k_focus0.75_extra192": ("darc", 15000, dict(delta=0.25, time=True, focus=0.75),
                                     dict(extra=192)),
    "delta_15k_warm": ("darc", 15000, dict(delta=0.25, time=True), dict(warm=dict(phases=4))),
    "circle_time": ("darc", 2000, dict(time=True), {}),
    "circle_lambda1": ("darc", 2000, {}, dict(gae_lambda=1.0)),
    "circle_time_mc": ("darc", 2000, dict(time=True), dict(gamma=1.0, gae_lambda=1.0)),
    "reach_delta1_focus0.75": ("darc", 20000, dict(delta=1.0, time=True, focus=0.75), {}),
    "reach_delta1_focus0.9": ("darc", 20000, dict(delta=1.0, time=True, focus=0.9), {}),
}


def job(task, name, seed, cesn, sets):
    model, episodes, env_kw, ppo_kw = CONFIGS[name]
    net = cesn if model == "darc" else None
    ppo_kw = dict(ppo_kw)
    goals, extra = sets["test"], ppo_kw.pop("extra", 0)
    if extra:   # more training targets, drawn like the test and held-out ones (seed 2) but
        # none within 1 cm (the success radius) of a held-out target, so that those stay unseen
        more = darc.extrapolated_targets(4 * extra, 2, darc.TASKS[task]["obstacle"],
                                         degrees=darc.EXTRAPOLATED_DEGREES[task])
        gap = np.linalg.norm(more[:, None] - sets["heldout"][None], axis=-1).min(axis=1)
        goals = np.vstack([goals, more[gap > 0.01][:extra]])
    t0 = time.perf_counter()
    agent, _ = darc.train(task, goals, episodes, cesn=net, seed=seed, log_every=0,
                          env_kw=env_kw, **ppo_kw)
    out = {"task": task, "config": name, "seed": seed, "episodes": episodes,
           "seconds": round(time.perf_counter() - t0, 1)}
    for part in sets.keys() & {"test", "heldout"}:
        r = darc.evaluate(agent.act, task, sets[part], cesn=net, env_kw=env_kw)
        out[part] = darc.test_score(task, r)      # successes, or the circle's tracking error
        out[part + "_collision_steps"] = int(r["collision_steps"].sum())
    return out


def run_job(args):
    return job(*args)


if __name__ == "__main__":
    task, log, names, seeds = sys.argv[1], sys.argv[2], sys.argv[3:], range(4)
    cesn, sets = darc.fit_task_cesn(task), darc.target_sets(task)
    with darc.worker_pool(2) as pool:
        jobs = [(task, name, s, cesn, sets) for name in names for s in seeds]
        for out in pool.imap_unordered(run_job, jobs):      # logged as each run ends
            with open(log, "a") as f:
                f.write(json.dumps(out) + "\n")
    rows = [json.loads(line) for line in open(log)]
    for name in names:
        mine = [r for r in rows if r["config"] == name and r["task"] == task]
        if task == "circle":
            score = f"{np.mean([r['test'] for r in mine]) * 1000:.2f} mm | -"
        else:
            score = (f"{sum(r['test'] for r in mine)}/{64 * len(mine)} | "
                     f"{sum(r['heldout'] for r in mine)}/{64 * len(mine)}")
        print(f"| {task} | {name} | {len(mine)} | {mine[0]['episodes']} | {score} | "
              f"{sum(r['test_collision_steps'] for r in mine)} | "
              f"{np.mean([r['seconds'] for r in mine]):.0f} |", flush=True)
