"""Stage-1 settings, measured: fit a protocol's CESN with some settings changed, one reservoir
per seed (as `python darc.py` fits them), and run the CESN alone on the task's training,
interpolated, test and held-out targets; append each seed's successes within 1 cm (and
collision steps) to a JSON-lines log, then print the log's table for the configs asked for.

    python -m experiments.studies.sweep_stage1 TASK LOG CONFIG [CONFIG ...] [--seeds N]

A config is a protocol's stage-1 base (BASE) with changes (CONFIGS)."""
# First: reproduce sets the numeric pins before NumPy loads (in this process and the workers).
from experiments.runner import reproduce
from experiments.studies.sweep_stage2 import JOINTS, sweep_main

import darc

SETS = ("train", "interp", "test", "heldout")
# The CESN settings a config changes, one set per protocol for both tasks: those the log's rows
# (results/sweeps/stage1_reacher.jsonl) were measured from, not protocols.py's per-task ones,
# which were chosen from these rows (ours' obstacle CESN is "ours_ridge0.1" here, the paper's
# reaching CESN "paper_leak0.2_radius0.95_ridge1e-06_600"), so that a config's name keeps its
# rows' meaning. The CESN's inputs (feedback) and augmentation are the protocol's for the task.
BASE = {"ours": dict(n_reservoir=600, spectral_radius=0.5, leak=1.0, context_scale=0.3,
                     feedback_scale=0.3, ridge=1.0),
        "paper": dict(n_reservoir=300, spectral_radius=0.5, leak=1.0, context_scale=0.3,
                      feedback_scale=0.3, ridge=1.0)}
# name: protocol, and what changes: CESN settings (cesn), its inputs (feedback) or augmentation.
CONFIGS = {
    "ours": dict(protocol="ours"),
    "ours_300": dict(protocol="ours", cesn=dict(n_reservoir=300)),
    "ours_ridge0.1": dict(protocol="ours", cesn=dict(ridge=0.1)),
    "ours_ridge0.01": dict(protocol="ours", cesn=dict(ridge=0.01)),
    "ours_ridge10": dict(protocol="ours", cesn=dict(ridge=10.0)),
    "ours_leak0.5": dict(protocol="ours", cesn=dict(leak=0.5)),
    "ours_radius0.8": dict(protocol="ours", cesn=dict(spectral_radius=0.8)),
    "ours_scales1": dict(protocol="ours", cesn=dict(context_scale=1.0, feedback_scale=1.0)),
    "ours_feedback1": dict(protocol="ours", cesn=dict(feedback_scale=1.0)),
    "ours_paper_augment": dict(protocol="ours", augment="paper"),
    "paper": dict(protocol="paper"),
    "paper_600": dict(protocol="paper", cesn=dict(n_reservoir=600)),
    "paper_ridge1e-2": dict(protocol="paper", cesn=dict(ridge=1e-2)),
    "paper_ridge1e-4": dict(protocol="paper", cesn=dict(ridge=1e-4)),
    "paper_ridge1e-6": dict(protocol="paper", cesn=dict(ridge=1e-6)),
    "paper_leak0.3": dict(protocol="paper", cesn=dict(leak=0.3)),
    "paper_leak0.3_radius0.9": dict(protocol="paper", cesn=dict(leak=0.3, spectral_radius=0.9)),
    "paper_leak0.3_radius0.9_ridge1e-4": dict(protocol="paper", cesn=dict(
        leak=0.3, spectral_radius=0.9, ridge=1e-4)),
    "paper_radius0.9": dict(protocol="paper", cesn=dict(spectral_radius=0.9)),
    # slower reservoirs for the paper's reaching CESN (context only): leak, radius, ridge, size
    **{f"paper_leak{leak}_radius{rho}_ridge{ridge}{f'_{n}' * (n != 300)}": dict(
        protocol="paper", cesn=dict(leak=leak, spectral_radius=rho, ridge=ridge, n_reservoir=n))
       for leak, rho, ridge, n in ((0.3, 0.9, 1e-6, 300), (0.2, 0.95, 1e-4, 300),
                                   (0.2, 0.95, 1e-6, 300), (0.5, 0.9, 1e-4, 300),
                                   (0.3, 0.9, 1e-4, 600), (0.2, 0.95, 1e-6, 600),
                                   (0.1, 0.95, 1e-6, 300), (0.3, 0.99, 1e-6, 300),
                                   (0.2, 0.95, 1e-8, 600), (0.2, 0.95, 1e-6, 1000),
                                   (0.1, 0.95, 1e-6, 600))},
    "paper_context1": dict(protocol="paper", cesn=dict(context_scale=1.0)),
    "paper_context1_ridge1e-4": dict(protocol="paper", cesn=dict(context_scale=1.0,
                                                                  ridge=1e-4)),
}


def cesn_settings(config, task):
    """darc.fit_task_cesn's settings for a config on a task: the protocol's inputs and
    augmentation for the task (unless the config changes them), its BASE and the config's
    CESN changes."""
    spec = reproduce.run_settings(config["protocol"], task)["cesn"]
    return {"feedback": config.get("feedback", spec["feedback"]),
            "augment": config.get("augment", spec["augment"]),
            **BASE[config["protocol"]], **config.get("cesn", {})}


def job(task, name, seed):
    sets = darc.target_sets(task)
    cesn = darc.fit_task_cesn(task, seed, **cesn_settings(CONFIGS[name], task))
    out = {"task": task, "config": name, "seed": seed, "joints": JOINTS}
    for s in SETS:
        result = darc.evaluate(darc.zero_action, task, sets[s], cesn=cesn)   # the CESN alone
        out[s] = darc.successes(result)
        out[s + "_collision_steps"] = int(result["collision_steps"].sum())
    return out


def run_job(args):     # imap_unordered passes one argument
    return job(*args)


def table(task, rows, names):
    """One markdown row per config: each set's successes summed over the seeds (per seed), and
    the test and held-out collision steps."""
    out = []
    for name in names:
        mine = sorted((r for r in rows if r["config"] == name and r["task"] == task
                       and r.get("joints", "light") == JOINTS), key=lambda r: r["seed"])
        if not mine:
            continue
        cells = [f"{sum(r[s] for r in mine)} ({', '.join(str(r[s]) for r in mine)})"
                 for s in SETS]
        hits = sum(r["test_collision_steps"] + r["heldout_collision_steps"] for r in mine)
        out.append(f"| {task} | {name} | {len(mine)} | {' | '.join(cells)} | {hits} |")
    return "\n".join(out)


if __name__ == "__main__":
    sweep_main(__doc__.splitlines()[0], ("reach", "obstacle"), CONFIGS, run_job, table)
