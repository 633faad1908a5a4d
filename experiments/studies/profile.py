"""One training's time per part, beside the floor each part could reach on this machine.

    python -m experiments.studies.profile [--updates N | --episodes N] [--tasks reach,...]
        [--json PATH]

Per task, ours' DARC (reproduce.run_settings: darc.RECIPES) trains for a few PPO updates (3 by
default), the methods of its env's and agent's instances wrapped with perf_counter clocks. A
part's time is its own: the wrapped calls inside it are taken off (the CESN's from TaskEnv's).
A floor is one NumPy call per operation at the rate measured here for its shape (the best of
several runs), or pymunk's space.step alone. Stage 1 (the CESN's fit) is not in the table.
"""
import argparse
import functools
import json
import os
import platform
import time
from collections import Counter, defaultdict

from experiments.runner import reproduce  # first: its pins (one BLAS thread) before NumPy loads

import numpy as np

import darc
import ppo_numpy
import reacher2d as r2d

PARTS = {"cesn": "CESN (CESN.step)", "arm": "arm (Reacher2DVec.step)",
         "policy": "policy forward (rollout)", "update": "PPO.update",
         "taskenv": "TaskEnv's own work", "arm reset": "arm reset (TaskEnv._start)",
         "learn loop": "learn's own loop", "setup": "setup (darc.train)"}
NO_FLOOR = {"arm reset": "no floor: rebuilds joints", "learn loop": "no floor: bookkeeping",
            "setup": "no floor: construction"}


def best(fn, repeat=5):
    """Seconds per call of fn(), the best of `repeat` runs of ~20 ms (as timeit advises: the
    minimum is the machine's rate, the rest other processes' noise)."""
    t, _ = time.perf_counter(), fn()
    number, runs = max(1, int(0.02 / max(time.perf_counter() - t, 1e-7))), []
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t) / number)
    return min(runs)


@functools.cache
def gemm(m, k, n):
    """Seconds of one float64 (m x k) @ (k x n) into a preallocated out."""
    rng = np.random.default_rng(0)
    a, b, out = rng.standard_normal((m, k)), rng.standard_normal((k, n)), np.empty((m, n))
    return best(lambda: np.matmul(a, b, out=out))


@functools.cache
def ew(op, shape):
    """Seconds of one elementwise call (np.tanh, np.add, np.multiply) on an array of shape."""
    a, out, f = np.random.default_rng(0).uniform(-1, 1, shape), np.empty(shape), getattr(np, op)
    return best(lambda: f(a, out=out) if op == "tanh" else f(a, a, out=out))


def mlp(sizes, rows, backward=False):
    """Floor and matmul FLOPs of a tanh MLP's forward pass on `rows` samples (a matmul and a
    bias add per layer, a tanh per hidden one); with backward, ppo_numpy.MLP.backward's too:
    dW per layer, dx per layer above the first and tanh' times dx (3 passes) under it."""
    t = flops = 0
    for i, (m, n) in enumerate(zip(sizes[:-1], sizes[1:])):
        t += gemm(rows, m, n) + ew("add", (rows, n)) + (i < len(sizes) - 2) * ew("tanh", (rows, n))
        flops += 2 * rows * m * n
        if backward:
            t += gemm(m, rows, n) + (gemm(rows, n, m) + 3 * ew("multiply", (rows, m)) if i else 0)
            flops += 2 * rows * m * n * (1 + (i > 0))
    return t, flops


def floors(calls, agent, cesn, obstacle, k):
    """Each part's floor (s) and matmul GFLOP, from the calls the clock counted."""
    floor, gflop = defaultdict(float), defaultdict(float)
    N, n_in, n_out = cesn.n_reservoir, cesn.n_context + cesn.n_feedback, cesn.n_output
    nets = {"actor": (agent.obs_dim, *agent.hidden, agent.act_dim),
            "critic": (agent.obs_dim, *agent.hidden, 1)}
    for (tag, r), count in calls.items():
        t, flops = 0.0, 0
        if tag == "cesn":   # x W_x^T, the inputs' drive, the readout, + drive, tanh (Eq. 1-4)
            t = gemm(r, N, N) + gemm(r, n_in, N) + gemm(r, N, n_out) + ew("add", (r, N))
            t += ew("tanh", (r, N)) + 2 * (cesn.leak < 1) * ew("add", (r, N))   # leak's blend
            flops = 2 * r * N * (N + n_in + n_out)
        elif tag == "arm":  # pymunk alone: `substeps` space.step per control step, arms moving
            arms, rng = r2d.Reacher2DVec(r, obstacle=obstacle), np.random.default_rng(0)
            for _ in range(20):
                arms.step(rng.uniform(-1, 1, (r, 2)))
            t = arms.substeps * best(lambda: arms.space.step(arms.dt / arms.substeps))
        elif tag in nets:
            t, flops = mlp(nets[tag], r)
        elif tag == "sample":
            rng = np.random.default_rng(0)
            t = best(lambda: rng.standard_normal((r, agent.act_dim)))
        elif tag == "update":   # per minibatch both nets forward + backward, Adam, the loss
            mb = agent.minibatch_size
            for b in ([r] if mb >= r else [min(mb, r - i) for i in range(0, r, mb)]):
                for name, net in (("actor", agent.actor), ("critic", agent.critic)):
                    ti, fi = mlp(nets[name], b, backward=True)
                    t, flops = t + ti + 10 * ew("multiply", net.params.shape), flops + fi  # Adam
                t += 15 * ew("multiply", (b, agent.act_dim))      # the loss and its gradient
            t, flops = agent.epochs * t, agent.epochs * flops
        elif tag == "taskenv" and r:    # TaskEnv.step (reset's r = 0), an estimate: per
            # control step ~12 calls on (n, 2) arrays (goal, context, feedback, clip, distance,
            # reward, record), per decision ~10 (the observation)
            t = (12 * k + 10) * ew("add", (r, 2))
        part = "policy" if tag in ("actor", "critic", "sample") else tag
        floor[part] += count * t
        gflop[part] += count * flops / 1e9
    return floor, gflop


class Clock:
    """Each part's own seconds (a wrapped call's time less that of the wrapped calls inside
    it), and how often each tag was called with how many rows (for the floors)."""

    def __init__(self):
        self.seconds, self.calls, self.stack = defaultdict(float), Counter(), []

    def wrap(self, part, fn, tag=None, inside=None,
             rows=lambda a: (np.shape(a[0]) or [0])[0] if a else 0):
        def timed(*args, **kw):
            if inside and self.stack and self.stack[-1][0] == inside:
                return fn(*args, **kw)      # a forward pass in PPO.update is the update's
            self.calls[tag or part, rows(args)] += 1
            self.stack.append([part, 0.0])  # [part, seconds of the wrapped calls inside]
            t0 = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                dt = time.perf_counter() - t0
                self.seconds[part] += dt - self.stack.pop()[1]
                if self.stack:
                    self.stack[-1][1] += dt
        return timed


class Sampler:
    """PPO's generator with standard_normal (the rollout's samples) timed; the rest as is."""
    def __init__(self, rng, standard_normal):
        self.rng, self.standard_normal = rng, standard_normal
    __getattr__ = lambda self, name: getattr(self.rng, name)


class Profiled(ppo_numpy.PPO):
    """PPO whose learn() first wraps its own methods and those of the env it is given."""
    clock = None

    def learn(self, env, total_steps, **kw):
        w = self.clock.wrap
        env.step, env.reset = w("taskenv", env.step), w("taskenv", env.reset)
        env.cesn.step = w("cesn", env.cesn.step)      # the env's own copy of the CESN
        env.arms.step, env.arms.reset = w("arm", env.arms.step), w("arm reset", env.arms.reset)
        self.mean = w("policy", self.mean, "actor", inside="update")
        self.critic.forward = w("policy", self.critic.forward, "critic", inside="update")
        self.rng = Sampler(self.rng, w("policy", self.rng.standard_normal, "sample",
                                       rows=lambda a: a[0][0]))
        self.update = w("update", self.update)
        return w("learn loop", super().learn)(env, total_steps, **kw)


def profile(task, updates, episodes, seed=0):
    """One training of ours' DARC on the task: its budget and {part: seconds, floor, gflop}."""
    settings = reproduce.run_settings("ours", task)
    run, spec, t0 = settings["darc"], darc.task_spec(task), time.perf_counter()
    cesn = darc.fit_task_cesn(task, seed, **settings["cesn"])
    stage1, decisions = time.perf_counter() - t0, spec["steps"] // run["k"]
    per_update = run["ppo_kw"]["rollout_steps"] // run["num_envs"] * run["num_envs"]
    episodes = episodes or -(-updates * per_update // decisions)     # whole updates
    Profiled.clock = clock = Clock()
    model, history = clock.wrap("setup", darc.train)(
        task, darc.target_sets(task)["test"], episodes, cesn=cesn, seed=seed, log_every=0,
        num_envs=run["num_envs"], env_kw=run["env_kw"], ppo_kw=run["ppo_kw"], learner=Profiled)
    floor, gflop = floors(clock.calls, model.agent, cesn, spec["obstacle"], run["k"])
    parts = {p: {"seconds": clock.seconds[p], "floor": None if p in NO_FLOOR else floor[p],
                 "gflop": gflop[p]} for p in PARTS}
    return {"updates": len(history), "episodes": history[-1]["episodes"], "stage1_seconds":
            stage1, "num_envs": run["num_envs"], "parts": parts,
            "control_steps": sum(c for (tag, _), c in clock.calls.items() if tag == "cesn")}


def machine():
    """The CPU, its cores, NumPy and its BLAS, and the numeric pins this process runs with."""
    cpu = f"{platform.processor() or platform.machine()} ({platform.system()})"
    env = reproduce.numeric_environment()
    return {"cpu": cpu, "cores": os.cpu_count(), "pins": env["env"],   # blas: np.show_config
            **{k: env[k] for k in ("numpy", "blas", "pymunk", "simd")}}


def table(name, r):
    """The task's table: each part's seconds, share, matmul GFLOP, floor and ratio to it."""
    rows = {PARTS[p]: d for p, d in r["parts"].items()}
    rows["total"] = {k: sum(d[k] or 0 for d in rows.values()) for k in ("seconds", "floor",
                                                                        "gflop")}
    total = rows["total"]["seconds"]
    print(f"\n{name}: {r['updates']} PPO updates, {r['episodes']} episodes, "
          f"{r['control_steps']} control steps x {r['num_envs']} arms (stage 1's fit, not "
          f"below: {r['stage1_seconds']:.1f} s)\n  part{'seconds':>31s}  share %   GFLOP  floor s"
          "  x floor")
    for (label, d), why in zip(rows.items(), [*(NO_FLOOR.get(p) for p in PARTS), None]):
        floor = f"  {why}" if why else f"{d['floor']:9.3f}{d['seconds'] / d['floor']:9.1f}"
        print(f"  {label:27s}{d['seconds']:8.3f}{100 * d['seconds'] / total:9.1f}"
              f"{d['gflop']:8.2f}{floor}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    budget = ap.add_mutually_exclusive_group()
    budget.add_argument("--updates", type=int, default=3, help="PPO updates per task")
    budget.add_argument("--episodes", type=int, help="episodes per task, instead")
    ap.add_argument("--tasks", default="reach,obstacle,circle")
    ap.add_argument("--json", metavar="PATH", help="write the numbers there")
    args, info = ap.parse_args(), machine()
    n, N, big = 64, reproduce.run_settings("ours", "reach")["cesn"]["n_reservoir"], 1024
    info["rates"] = {f"gemm ({n}x{N})@({N}x{N}) GFLOP/s": 2 * n * N * N / gemm(n, N, N) / 1e9,
                     f"gemm {big}^2 GFLOP/s": 2 * big ** 3 / gemm(big, big, big) / 1e9,
                     f"tanh ({n}x{N}) Gelem/s": n * N / ew("tanh", (n, N)) / 1e9,
                     f"add ({n}x2) us/call": 1e6 * ew("add", (n, 2))}
    print(f"{info['cpu']}, {info['cores']} cores; NumPy {info['numpy']}, {info['blas']}, "
          f"pymunk {info['pymunk']}; pins {info['pins']}")
    print("; ".join(f"{k} {v:.3g}" for k, v in info["rates"].items()))
    results = {}
    for task in args.tasks.split(","):
        results[task] = profile(task, args.updates, args.episodes)
        table(task, results[task])
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "tasks": results}, f, indent=1)


if __name__ == "__main__":
    main()
