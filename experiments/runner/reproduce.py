"""The reproduction of the paper's experiments: every model of a protocol (protocols.py) on the
three tasks, as `python darc.py` runs it, with the summaries, saved models, figures and GIFs.

    python darc.py [all|reach|obstacle|circle] [--protocol paper|ours] [--models pd,cesn,...]
                   [--quick] [--seeds N] [--episodes N] [--out DIR] [--workers N]
                   [--show-settings]

Each task fits a CESN per seed (stage 1), then runs the PD controller, the CESN alone, the
search and the trained models with each seed's CESN, in worker processes, and writes
OUT/summary.json (results, settings and the numeric environment), OUT/models/, the figures
and the GIF. load_trained() reads the models back without training.
"""
import argparse
import ast
import contextlib
import inspect
import io
import json
import multiprocessing
import os
import platform
import re
import subprocess
import sys
import time

# PPO turns last-bit differences into other policies, and OpenBLAS (its GEMM kernels) and
# NumPy (its exp, tanh, sin and cos loops) choose their code by CPU, so a machine with AVX-512
# trains to other numbers than one without; a GEMM's last digits also depend on how many
# threads share it. These settings choose the AVX2 paths on every x86-64 CPU with AVX2, and
# one BLAS thread per process. NumPy and OpenBLAS read them when NumPy loads, so they are set
# here, before this module imports NumPy: every number of a run is computed in the worker
# processes spawned below, which inherit them (the process that imports this module may have
# loaded NumPy already, as `python darc.py` and a notebook have; it only gathers results).
X86 = platform.machine().lower() in ("x86_64", "amd64")
NUMERIC_PINS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                **({"OPENBLAS_CORETYPE": "Haswell",
                    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"} if X86 else {})}
PINNED_AT_LOAD = "numpy" not in sys.modules or all(
    os.environ.get(name) == value for name, value in NUMERIC_PINS.items())
os.environ.update(NUMERIC_PINS)

import numpy as np  # noqa: E402  (after the pins)

import darc  # noqa: E402
import ppo_numpy  # noqa: E402
from experiments.runner import figures  # noqa: E402
from experiments.runner.protocols import (  # noqa: E402
    ON_REQUEST, PAPER_RESULTS, PROTOCOLS, QUICK, TRAINED, scaled_std)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))  # the project, 2 up
MODELS = ("pd", "cesn", "search", "darc", "ppo", "ppo_k1")
CURVE_POINTS = 10     # test-set evaluations during each training run
HISTORY = ("episodes", "std", "approx_kl", "policy_steps", "unbootstrapped_cuts")  # per update


# ---------------------------------------------------------------------------------------
# What a run computes with
# ---------------------------------------------------------------------------------------
def numeric_environment():
    """This process's versions, BLAS, NumPy's SIMD targets (np.show_config, np.show_runtime)
    and pin variables; pinned: NumPy loaded with NUMERIC_PINS on an x86-64 CPU with AVX2."""
    import matplotlib
    import pymunk
    text = io.StringIO()
    with contextlib.redirect_stdout(text), contextlib.redirect_stderr(io.StringIO()):
        np.show_runtime()
    simd = ast.literal_eval(re.search(r"'found': (\[[^\]]*\])", text.getvalue()).group(1))
    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    return {"python": platform.python_version(), "numpy": np.__version__,
            "pymunk": pymunk.version, "matplotlib": matplotlib.__version__,
            "machine": platform.machine(), "blas": f"{blas['name']} {blas['version']}",
            "simd": simd, "pinned": PINNED_AT_LOAD and X86 and "X86_V3" in simd,
            "env": {name: os.environ[name] for name in (*NUMERIC_PINS, "OPENBLAS_L2_SIZE")
                    if name in os.environ}}


def worker_pool(workers):
    """`workers` spawned processes: each loads NumPy afresh, with the pins and one BLAS thread
    (a NumPy starts a BLAS thread per core: two side by side ran 3-4x slower)."""
    return multiprocessing.get_context("spawn").Pool(workers)


# ---------------------------------------------------------------------------------------
# One model with one seed, in a worker
# ---------------------------------------------------------------------------------------
def stage1(name, task, seed, cesn_settings):
    """A seed's CESN (darc.fit_task_cesn with the run's settings), the task's target sets and
    the CESN alone on each of them: (cesn, sets, run, {set: darc.score})."""
    t0 = time.perf_counter()
    cesn = darc.fit_task_cesn(task, seed, **cesn_settings)
    sets = darc.target_sets(task)
    results = {name: darc.evaluate(darc.zero_action, task, goals, cesn=cesn)
               for name, goals in sets.items()}
    run = {"task": name, "model": "cesn", "seed": seed, "test": results["test"],
           "heldout": results.get("heldout"), "curve": [], "history": None,
           "seconds": time.perf_counter() - t0, "episodes": 0,
           "environment": numeric_environment()}
    return cesn, sets, run, {which: darc.score(r, task) for which, r in results.items()}


def run_model(name, task, model, seed, cesn, sets, settings=None, save_dir=None,
              learner=ppo_numpy.PPO):
    """One model with one seed (and that seed's CESN): the PD controller, the search (settings:
    its strength), or a trained model (settings: its entry of PROTOCOLS), trained and then
    evaluated with its mean action, also CURVE_POINTS times during training. Returns the run:
    its test and held-out episodes, learning curve, PPO history, the episodes it trained (PPO
    trains whole updates: at least one, the rest rounded down) and environment. learner:
    darc.train's."""
    t0, curve, held, history, trained = time.perf_counter(), [], None, None, 0
    if model == "pd":
        test = darc.evaluate_pd(task, sets["test"])
    elif model == "search":
        test, held = (darc.search_contexts(task, sets[s], cesn, seed=seed, **settings)
                      for s in ("test", "heldout"))
    else:
        episodes, env_kw = settings["episodes"], settings["env_kw"]
        task = dict(task, k=settings["k"])         # ppo_k1: the task acting at every step
        net = cesn if model == "darc" else None
        every = max(1, episodes // CURVE_POINTS)
        run = lambda agent, goals: darc.evaluate(agent.act, task, goals, cesn=net, env_kw=env_kw)

        # the log's test figure: reaching's successes, or tracking's error in mm as the tables
        tracking = darc.kind(darc.task_spec(task)) == "tracking"
        score = (lambda v: f"{v * 1000:.2f} mm") if tracking else (lambda v: f"{v:.4g}")

        def progress(agent, entry):
            if entry["episodes"] >= every * (len(curve) + 1):
                curve.append((entry["episodes"], darc.score(run(agent, sets["test"]), task)))
                print(f"  {name:8s} {model:6s} seed {seed}  episodes {entry['episodes']:6d}/"
                      f"{episodes}  mean return {entry['mean_return']:8.2f}  test "
                      f"{score(curve[-1][1])}  std {entry['std']:.3g}  "
                      f"{time.perf_counter() - t0:6.1f} s", flush=True)

        agent, updates = darc.train(task, sets["test"], episodes, cesn=net, seed=seed,
                                    num_envs=settings["num_envs"], env_kw=env_kw,
                                    ppo_kw=settings["ppo_kw"], callback=progress, log_every=0,
                                    learner=learner)
        test, trained = run(agent, sets["test"]), updates[-1]["episodes"]   # whole updates
        if not curve or curve[-1][0] != updates[-1]["episodes"]:
            curve.append((updates[-1]["episodes"], darc.score(test, task)))
        # Per update: the policy's std, the approximate KL of its steps, how many it took.
        history = {key: [round(u[key], 6) if key != "episodes" else u[key] for u in updates]
                   for key in HISTORY}
        held = run(agent, sets["heldout"]) if "heldout" in sets else None
        if save_dir is not None:    # one file (darc.Model): the agent, task, options and CESN
            agent.save(os.path.join(save_dir, f"{name}_{model}_seed{seed}.npz"))
    return {"task": name, "model": model, "seed": seed, "test": test, "heldout": held,
            "curve": curve, "history": history, "seconds": time.perf_counter() - t0,
            "episodes": trained, "environment": numeric_environment()}


# ---------------------------------------------------------------------------------------
# Summaries
# ---------------------------------------------------------------------------------------
def mean_sem(x):
    x = np.asarray(x, float).ravel()
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0)


def summarize(task, runs):
    """One summary.json entry per model: the test episodes of all seeds pooled. task: a dict."""
    tracking = darc.kind(darc.task_spec(task)) == "tracking"
    out = {}
    for model in MODELS:
        mine = [r for r in runs if r["model"] == model]
        if not mine:
            continue
        cat = lambda key, part="test": np.concatenate([r[part][key] for r in mine])
        d = cat("final_distance")
        entry = {"success": int(np.sum(d < darc.SUCCESS_RADIUS)), "n": len(d), "seeds": len(mine),
                 "collision_steps": int(cat("collision_steps").sum()),
                 "train_episodes": mine[0]["episodes"],
                 "train_seconds": float(np.mean([r["seconds"] for r in mine]))}
        entry["final_distance_mean"], entry["final_distance_sem"] = mean_sem(d)
        entry["path_length_mean"], entry["path_length_sem"] = mean_sem(cat("path_length"))
        if tracking:   # one value per run (the errors within a run are correlated)
            per_run = [darc.tracking_error(r["test"], task) for r in mine]
            entry["tracking_error_mean"], entry["tracking_error_sem"] = mean_sem(per_run)
        if mine[0]["heldout"] is not None:
            held = cat("final_distance", "heldout")
            entry["heldout_success"] = int(np.sum(held < darc.SUCCESS_RADIUS))
            entry["heldout_n"] = len(held)
            entry["heldout_collision_steps"] = int(cat("collision_steps", "heldout").sum())
        if model == "search":
            entry["rollouts_per_target"] = mine[0]["test"]["rollouts"]
        if mine[0]["curve"]:   # the seeds' curves share their episode counts
            curves = np.array([r["curve"] for r in mine], float)   # (seeds, points, 2)
            episodes = curves[0, :, 0].astype(int).tolist()
            if tracking:   # the seeds' mean error; successes add up like "success"
                values, key = curves[:, :, 1].mean(0).tolist(), "tracking_error_curve"
            else:
                values, key = curves[:, :, 1].sum(0).astype(int).tolist(), "success_curve"
            entry[key] = [[e, v] for e, v in zip(episodes, values)]
            entry["history"] = [r["history"] for r in mine]   # one per seed
        out[model] = entry
    return out


def headline(s):
    """A model's figure in the tables: test targets within 1 cm (of how many, and the share),
    or a tracking task's error."""
    if "tracking_error_mean" in s:
        return f"{s['tracking_error_mean'] * 1000:.2f} ± {s['tracking_error_sem'] * 1000:.2f} mm"
    return f"{s['success']}/{s['n']} ({100 * s['success'] / s['n']:.0f} %)"


def markdown_table(name, summary):
    rows = ["| model | this run | paper | final distance (mm) | path length (m) | collision "
            "steps | held-out | episodes trained/run | train s/run |", "|" + " --- |" * 9]
    for model, s in summary.items():
        here = headline(s)
        held = f"{s['heldout_success']}/{s['heldout_n']}" if "heldout_n" in s else "-"
        rows.append(f"| {model} | {here} | {PAPER_RESULTS.get(name, {}).get(model, '-')} | "
                    f"{s['final_distance_mean'] * 1000:.1f} ± {s['final_distance_sem'] * 1000:.1f}"
                    f" | {s['path_length_mean']:.3f} ± {s['path_length_sem']:.3f} | "
                    f"{s['collision_steps']} | {held} | {s['train_episodes']} | "
                    f"{s['train_seconds']:.0f} |")
    if "search" in summary:
        rows.append("\nsearch: the cross-entropy method per target over a few held contexts "
                    f"({summary['search']['rollouts_per_target']} rollouts per target). It sees "
                    "each target's outcome: not a policy, but a yardstick of what a few held "
                    "contexts get from this CESN.")
    return "\n".join(rows)


# ---------------------------------------------------------------------------------------
# Trained models, read back
# ---------------------------------------------------------------------------------------
def load_trained(task, directory="results", seeds=None):
    """The models a run of `python darc.py` trained for a task, read back without training:
    {"cesn": [CESN per seed], "darc": [darc.Model per seed], "ppo": [...], ..., "protocol"} for
    the given seeds (default: all, as summary.json records them). A Model holds its task,
    options and CESN: model.evaluate(goals). Seed s of a model ran with CESN s. A relative
    directory that is not one from here is read from the project's folder ("results",
    "results/paper": the committed runs)."""
    if not isinstance(task, str):
        raise ValueError(f"load_trained takes a task's name (a key of summary.json), got {task!r}")
    if not os.path.isabs(directory) and not os.path.isdir(directory):
        directory = os.path.join(ROOT, directory)
    try:
        with open(os.path.join(directory, "summary.json")) as f:
            settings = json.load(f)[task]["settings"]
        path = lambda model, s: os.path.join(directory, "models", f"{task}_{model}_seed{s}.npz")
        seeds = range(settings["seeds"]) if seeds is None else seeds
        out = {"cesn": [darc.CESN.load(path("cesn", s)) for s in seeds],
               "protocol": settings["protocol"]}
        for m in (m for m in settings["models"] if m in TRAINED):
            out[m] = [darc.load_model(path(m, s)) for s in seeds]
    except (OSError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"no trained models for {task!r} in {directory} ({e!r}); "
                         f"`python darc.py {task} --out DIRECTORY` writes them") from None
    return out


def summary_json(summary):
    """summary.json's text: indented, with every list of numbers on one line (the training
    histories hold one number per PPO update)."""
    one_line = lambda m: "[" + " ".join(m.group(1).split()) + "]"
    return re.sub(r"\[\s+([-+0-9.eE,\s]+?)\s+\]", one_line, json.dumps(summary, indent=1))


# ---------------------------------------------------------------------------------------
# A task's run, and the command line
# ---------------------------------------------------------------------------------------
def defaults(function, skip=()):
    """A function's (or class's) keyword defaults, but those in skip."""
    return {k: p.default for k, p in inspect.signature(function).parameters.items()
            if p.default is not inspect.Parameter.empty and k not in skip}


def like_of(task, protocol="ours"):
    """The protocol's task of the same kind as `task` (darc.kind), whose settings it runs with."""
    return next(t for t in PROTOCOLS[protocol]
                if darc.kind(darc.task_spec(t)) == darc.kind(darc.task_spec(task)))


def run_settings(protocol, like, task=None, quick=False, episodes=None):
    """Every setting a run of a task has, resolved: the protocol's entry for the task it is
    like (PROTOCOLS[protocol][like]), with --quick's or --episodes' budget, on darc.py's recipe
    for the task's kind (darc.RECIPES) and the defaults of darc.fit_task_cesn, darc.CESN,
    darc.train, darc.TaskEnv and ppo_numpy.PPO. Each trained model's k is its task's (ppo_k1: 1),
    and a schedule the protocol gives as a rule (std_from) is resolved after the budget."""
    task = darc.task_spec(like if task is None else task)
    recipe = darc.RECIPES[darc.kind(task)]
    spec = json.loads(json.dumps(PROTOCOLS[protocol][like]))     # a copy (tuples as lists)
    if quick:
        spec["seeds"] = QUICK["seeds"]
        spec["search"] = spec["search"] and {**spec["search"], **QUICK["search"]}
    spec["cesn"] = {**defaults(darc.fit_task_cesn, ("seed",)),
                    **defaults(darc.CESN, ("n_context", "n_feedback", "n_output", "seed")),
                    **recipe["cesn"], **spec["cesn"]}
    for model in (m for m in TRAINED if m in spec):
        m, base = spec[model], json.loads(json.dumps(recipe["darc" if model == "darc" else "ppo"]))
        if quick or episodes:
            m["episodes"] = episodes or QUICK["episodes"][like]
        m["k"] = m.get("k", task["k"])
        m["num_envs"] = m.get("num_envs", defaults(darc.train)["num_envs"])
        env_kw = m.get("env_kw", base["env_kw"])
        if model == "darc":   # TaskEnv's action with a CESN, unless given
            env_kw = {"action": "offset", **env_kw}
        m["env_kw"] = {**defaults(darc.TaskEnv, ("num_envs", "cesn", "seed", "autoreset",
                                                 "arms")), **env_kw}
        ppo_kw = m.get("ppo_kw", base["ppo_kw"])
        if "std_from" in m:   # the paper's schedule, scaled to this run's decisions
            decisions = m["episodes"] * task["steps"] // m["k"]
            ppo_kw = {**ppo_kw, **scaled_std(m.pop("std_from"), decisions)}
        m["ppo_kw"] = {**defaults(ppo_numpy.PPO, ("obs_dim", "act_dim", "seed")), **ppo_kw}
        spec[model] = {key: m[key] for key in ("episodes", "k", "num_envs", "env_kw", "ppo_kw")}
    return spec


def task_models(protocol, like, models=None):
    """The models to run of those a protocol has on a task (PD, the CESN alone, the search if
    it has one, the trained models it sets): `models`, or by default all of them but
    ON_REQUEST. A ValueError names any of `models` the protocol does not have."""
    spec = PROTOCOLS[protocol][like]
    offered = [m for m in MODELS if m in ("pd", "cesn") or (m in TRAINED and m in spec)
               or (m == "search" and spec["search"])]
    missing = [m for m in models or () if m not in offered]
    if missing:
        raise ValueError(f"the {protocol!r} protocol has no {', '.join(missing)} on {like!r} "
                         f"(it has {', '.join(offered)})")
    return [m for m in offered if (m not in ON_REQUEST if models is None else m in models)]


# The committed reference runs: only a protocol's full run, asked to --overwrite, writes there.
COMMITTED = {"ours": os.path.join("results"), "paper": os.path.join("results", "paper")}


def check_out(out, protocol, full, overwrite):
    """Refuse (ValueError), before anything runs, a run that would write into results/ (the
    committed runs) unless it is its protocol's full run into its own folder, results/ for ours,
    results/paper/ for the paper's, and asks to overwrite it."""
    real, results = os.path.realpath(out), os.path.realpath(os.path.join(ROOT, "results"))
    if real != results and not real.startswith(results + os.sep):
        return
    own = os.path.realpath(os.path.join(ROOT, COMMITTED[protocol]))
    if real == own and full and overwrite:
        return
    if real not in [os.path.realpath(os.path.join(ROOT, d)) for d in COMMITTED.values()]:
        why = "only results/ and results/paper/ take a run, each its protocol's"
    elif real != own:
        why = f"it holds the other protocol's run, not the run of {protocol!r}"
    elif not full:
        why = "only the protocol's full run (no --quick, --seeds, --episodes or --models) goes there"
    else:
        why = "the command must say --overwrite"
    raise ValueError(f"{os.path.relpath(out)} is the committed reference, and this run may not "
                     f"write into it: {why}. Use another --out (by default a new folder in "
                     f"runs/), or `python darc.py --protocol {protocol} --out "
                     f"{COMMITTED[protocol]} --overwrite` to replace it with a full run.")


def fresh_out(protocol, quick=False):
    """A new folder for a run in the project's runs/ (git ignores it): results/ stays the
    committed reference."""
    return os.path.join(ROOT, "runs", f"{protocol}{'-quick' * quick}-"
                        f"{time.strftime('%Y%m%d-%H%M%S')}")


def fresh_log(name, out=None, overwrite=False):
    """The JSON-lines log of a script that measures, OUT/NAME.jsonl, its folder made: OUT by
    default a new folder in runs/, like fresh_out's, so that a check leaves the checkout as it
    was. An existing log (such as the committed one in results/sweeps/) is replaced only with
    overwrite: otherwise SystemExit, before anything runs."""
    out = out or os.path.join(ROOT, "runs", f"{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    path = os.path.join(out, f"{name}.jsonl")
    if os.path.exists(path) and not overwrite:
        raise SystemExit(f"{os.path.relpath(path, ROOT)} exists: --overwrite replaces it "
                         "(a committed log only when refreshing it), or choose another --out")
    os.makedirs(out, exist_ok=True)
    return path


def run_task(name, protocol="ours", quick=False, seeds=None, episodes=None, models=None,
             out=None, pool=None, overwrite=False, task=None, like=None):
    """Stage 1 (a CESN per seed) and the protocol's models (or those of `models` it has) on a
    task, in the worker pool (one of 2 workers if None); writes the models, figures, GIF and
    the task's entry of out/summary.json (its results and settings; out None: fresh_out()),
    returns (that entry, runs). Into results/ only as check_out allows. name: a TASKS name, or
    the name of `task` (a dict), which runs with the settings of the protocol's task `like`
    (default: the one of its kind)."""
    out, task = out or fresh_out(protocol, quick), darc.task_spec(name if task is None else task)
    full = (not quick and seeds is None and episodes is None and models is None
            and name in darc.TASKS and task == darc.task_spec(name))
    check_out(out, protocol, full, overwrite)
    if pool is None:
        with worker_pool(2) as pool:
            return run_task(name, protocol, quick, seeds, episodes, models, out, pool, overwrite,
                            task, like)
    like = like or (name if name in PROTOCOLS[protocol] else like_of(task, protocol))
    spec, t0 = run_settings(protocol, like, task, quick, episodes), time.perf_counter()
    seeds, models = seeds or spec["seeds"], task_models(protocol, like, models)
    cesn_settings = spec["cesn"]
    first = pool.starmap(stage1, [(name, task, s, cesn_settings) for s in range(seeds)])
    cesns, sets = [c for c, _, _, _ in first], first[0][1]
    reaching = darc.kind(task) != "tracking"
    stage1_scores = {which: [scores[which] for _, _, _, scores in first]
                     for which in sets if reaching}   # the CESN alone, per seed
    print(f"[{name}, {protocol}] {seeds} CESN{'s' * (seeds > 1)} fitted in "
          f"{time.perf_counter() - t0:.1f} s" + (
        "; the CESN alone within 1 cm, per seed: " + ", ".join(
            f"{which} {'/'.join(map(str, hits))} of {len(sets[which])}"
            for which, hits in stage1_scores.items()) if stage1_scores else ""), flush=True)
    directory = os.path.join(out, "models")
    os.makedirs(directory, exist_ok=True)
    trained = [m for m in models if m in TRAINED]
    # The longest jobs first (by control steps), so that the workers finish together.
    cost = lambda m: spec[m]["episodes"] * (1 if m == "ppo_k1" else 0.5)
    jobs = [(name, task, m, s, cesns[s], sets, spec[m], directory)
            for m in sorted(trained, key=cost, reverse=True) for s in range(seeds)]
    jobs += [(name, task, "search", s, cesns[s], sets, spec["search"])
             for s in range(seeds) if "search" in models]
    jobs += [(name, task, "pd", 0, None, sets)] * ("pd" in models)
    runs = pool.starmap(run_model, jobs, chunksize=1)
    runs += [run for _, _, run, _ in first] * ("cesn" in models)
    for seed, cesn in enumerate(cesns):    # beside the agents run_model saved
        cesn.save(os.path.join(directory, f"{name}_cesn_seed{seed}.npz"))
    summary = summarize(task, runs)
    figures.save_figures(task, runs, summary, sets, out, name=name)
    print(f"\n## {name}, protocol {protocol} ({seeds} seed{'s' * (seeds > 1)}; "
          f"{time.perf_counter() - t0:.0f} s)"
          f"\n\n{markdown_table(name, summary)}\n", flush=True)
    # What the runs computed with: each distinct environment of the workers.
    workers = []
    for run in runs:
        if run["environment"] not in workers:
            workers.append(run["environment"])
    environment = {"pinned": all(w["pinned"] for w in workers), "workers": workers}
    summary.update(stage1=stage1_scores, seconds=time.perf_counter() - t0,
                   environment=environment, settings=dict(
        protocol=protocol, task=darc.task_json(task), like=like, seeds=seeds,
        cesn=cesns[0].config, feedback=cesn_settings["feedback"],
        augment=cesn_settings["augment"], search=spec["search"], models=models,
        **{m: spec[m] for m in trained}))
    path, everything = os.path.join(out, "summary.json"), {}
    if os.path.exists(path):   # one entry per task: running one task keeps the others'
        with open(path) as f:
            everything = json.load(f)
    with open(path, "w") as f:
        f.write(summary_json({**everything, name: summary}))
    return summary, runs


def committed_summary(protocol):
    """The committed run of a protocol, the reference every new run is compared with: its
    summary.json as git holds it (HEAD), else the file as it is before the run writes anything;
    (label, summary or None)."""
    rel = "/".join([COMMITTED[protocol].replace(os.sep, "/"), "summary.json"])
    try:
        text = subprocess.run(["git", "-C", ROOT, "show", f"HEAD:{rel}"], capture_output=True,
                              text=True, check=True, timeout=30).stdout
        return f"{rel} at git HEAD", json.loads(text)
    except (OSError, subprocess.SubprocessError, ValueError):
        try:
            with open(os.path.join(ROOT, rel)) as f:
                return rel, json.load(f)
        except (OSError, ValueError):
            return rel, None


def against_committed(summary, label, committed):
    """A table of this run's figures beside the committed run's ("same" where they agree), with
    each task's seeds and training episodes."""
    if committed is None:
        return f"(no committed run at {label} to compare with)"
    held = lambda s: f"{s['heldout_success']}/{s['heldout_n']}" if "heldout_n" in s else "-"
    budget = lambda entry: ", ".join(f"{m} {entry[m]['seeds']} x {entry[m]['train_episodes']}"
                                     for m in TRAINED if m in entry)
    rows = [f"Against the committed run ({label}); trained models as seeds x episodes:"]
    for task, entry in summary.items():
        if task in committed:
            rows.append(f"- {task}: this run {budget(entry)}; committed "
                        f"{budget(committed[task])}")
    rows += ["", "| task | model | this run | held-out | committed | held-out |",
             "| --- | --- | --- | --- | --- | --- |"]
    for task, entry in summary.items():
        theirs = committed.get(task, {})
        for model in (m for m in MODELS if m in entry and m in theirs):
            mine, ref = entry[model], theirs[model]
            same = (headline(mine), held(mine)) == (headline(ref), held(ref))
            rows.append(f"| {task} | {model} | {headline(mine)} | {held(mine)} | "
                        + ("same | same |" if same else f"{headline(ref)} | {held(ref)} |"))
    return "\n".join(rows)


def task_file(path):
    """(name, task) from a JSON file holding a task dict in darc.task_json's format; its name is
    the file's stem."""
    try:
        with open(path) as f:
            task = darc.task_spec(json.load(f))
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a task file ({e})") from None
    return os.path.splitext(os.path.basename(path))[0], task


def main(argv=None):
    parser = argparse.ArgumentParser(description="Reproduce the DARC paper's experiments.")
    parser.add_argument("task", nargs="?", default="all", choices=("all", *darc.TASKS),
                        help="reach (targets outside the demonstrations, 50 steps), obstacle "
                        "(reaching around an obstacle, 100 steps), circle (tracking a circle, "
                        "300 steps), or all three (default)")
    parser.add_argument("--task", metavar="FILE.json", dest="task_file", help="a task of "
                        "one's own: a JSON file of a task dict (darc.task_json's format), run "
                        "under its file's stem with the settings of the protocol's task it is "
                        "like")
    parser.add_argument("--like", choices=tuple(darc.TASKS), help="with --task: the protocol's "
                        "task whose settings it runs with (default: the one of its kind)")
    parser.add_argument("--protocol", default="ours", choices=tuple(PROTOCOLS),
                        help="paper: the paper's method as written; ours: with the project's "
                        "changes (default)")
    parser.add_argument("--models", help=f"comma-separated, from {','.join(MODELS)} (default: "
                        f"the protocol's, without {','.join(ON_REQUEST)})")
    parser.add_argument("--quick", action="store_true", help="one seed at a small budget: "
                        "the quick start (about 80 s on a 2-core AMD EPYC)")
    parser.add_argument("--seeds", type=int, help="training seeds per model")
    parser.add_argument("--episodes", type=int, help="training episodes per run")
    parser.add_argument("--out", help="directory for summary.json, the models and the "
                        "figures (default: a new one in runs/). The committed reference, "
                        "results/ (results/paper/ for the paper protocol), takes only the "
                        "protocol's full run, with --overwrite")
    parser.add_argument("--overwrite", action="store_true", help="let a full run replace the "
                        "committed reference given as --out")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="parallel worker processes")
    parser.add_argument("--show-settings", action="store_true", help="print every setting "
                        "the command would run with (protocols.py) and exit")
    args = parser.parse_args(argv)
    if any(v is not None and v < 1 for v in (args.seeds, args.episodes, args.workers)):
        parser.error("--seeds, --episodes and --workers must be positive")
    models = None if args.models is None else args.models.split(",")
    if models is not None and (not models or not set(models) <= set(MODELS)):
        bad = ", ".join(repr(m) for m in models if m not in MODELS) or repr(args.models)
        parser.error(f"--models takes names from {', '.join(MODELS)}, got {bad}")
    if args.task_file is not None:    # (name, task, the protocol's task it is like)
        if args.task != "all":
            parser.error("give a task's name or --task FILE.json, not both")
        try:
            name, task = task_file(args.task_file)
        except ValueError as e:
            parser.error(str(e))
        tasks = [(name, task, args.like or like_of(task, args.protocol))]
    elif args.like:
        parser.error("--like goes with --task FILE.json")
    else:
        tasks = [(t, darc.task_spec(t), t) for t in (darc.TASKS if args.task == "all"
                                                     else [args.task])]
    if args.show_settings:
        table = {name: {"task": darc.task_json(task), "like": like, **run_settings(
            args.protocol, like, task, args.quick, args.episodes)} for name, task, like in tasks}
        print(summary_json(table))
        return table
    for _, _, like in tasks:   # before anything runs
        try:
            task_models(args.protocol, like, models)
        except ValueError as e:
            parser.error(f"--models: {e}")
    out = args.out or fresh_out(args.protocol, args.quick)
    full = (not args.quick and args.seeds is None and args.episodes is None and models is None
            and args.task_file is None)
    try:
        check_out(out, args.protocol, full, args.overwrite)
    except ValueError as e:
        parser.error(str(e))
    for name, task, like in tasks:    # PPO trains whole updates: say so before anything runs
        spec = run_settings(args.protocol, like, task, args.quick, args.episodes)
        for m in (m for m in task_models(args.protocol, like, models) if m in TRAINED):
            s = spec[m]
            n = darc.trained_episodes(ppo_numpy.PPO(1, 1, **s["ppo_kw"]), s["episodes"],
                                      task["steps"] // s["k"], s["num_envs"])
            if n != s["episodes"]:
                print(f"note: {name} {m} trains {n} episodes, not {s['episodes']}: PPO trains "
                      "whole updates", flush=True)
    label, committed = committed_summary(args.protocol)    # before this run writes anything
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    with worker_pool(args.workers) as pool:
        print("numeric environment of the workers: "
              + json.dumps(pool.apply(numeric_environment)), flush=True)
        summary = {name: run_task(name, args.protocol, args.quick, args.seeds, args.episodes,
                                  models, out, pool, args.overwrite, task, like)[0]
                   for name, task, like in tasks}
    print(f"{against_committed(summary, label, committed)}\n\ntotal "
          f"{time.perf_counter() - t0:.0f} s; wrote "
          f"{os.path.relpath(os.path.join(out, 'summary.json'))}, the models and figures")
    return summary


if __name__ == "__main__":
    main()
