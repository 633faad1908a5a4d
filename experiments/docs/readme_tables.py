"""The README's results tables: per task, the paper's figures beside each protocol's committed
run (results/summary.json and results/paper/summary.json); then, for the record, the tight
search bound of results/sweeps/search_bound*.jsonl (experiments/studies/search_bound.py),
from the searches on each protocol's own CESN and joints.

    python -m experiments.docs.readme_tables"""
import glob
import json
import os

from experiments.runner import reproduce
from experiments.studies import search_bound
from experiments.runner.protocols import PAPER_RESULTS, PROTOCOLS

import darc

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")   # the project


# The README's rows: the PD controller only where the paper names it (the circle's ground
# truth); every test target reaches the paper's 1 cm under PD on the other two tasks.
README_MODELS = {"reach": ("cesn", "darc", "ppo", "search"),
                 "obstacle": ("cesn", "darc", "ppo", "search"),
                 "circle": ("pd", "cesn", "darc", "ppo")}
HEADINGS = {"reach": "**Reaching** (50 steps, k = 25), within 1 cm (held-out)",
            "obstacle": "**Around the obstacle** (100 steps, k = 5), within 1 cm (held-out), "
                        "steps a link spent in the obstacle (test episodes)",
            "circle": "**Circle** (300 steps, k = 5), mean radial error ± SEM (its standard "
                      "error over seeds)"}


def comparison_table(task, summaries, models=None):
    """A markdown table of a task beside the paper's figures: one row per model (default: the
    README's), one column per protocol (summaries maps a protocol's name to its summary.json
    entry for the task). A cell is the test successes, the held-out ones in brackets and, with
    an obstacle, the collision steps; or the circle's tracking error."""
    obstacle = darc.kind(darc.task_spec(task)) == "obstacle"

    def cell(s):
        if s is None:
            return "-"
        if "tracking_error_mean" in s:
            if s["tracking_error_sem"] == 0:      # one number: the PD controller
                return f"{s['tracking_error_mean'] * 1000:.2f} mm"
            mean, sem = s["tracking_error_mean"] * 1000, s["tracking_error_sem"] * 1000
            return f"{mean:.2f} ± {sem:.2f} mm"
        held = f" ({s['heldout_success']})" if "heldout_n" in s else ""
        steps = s["collision_steps"]
        hits = f", {steps} step{'s' * (steps != 1)}" if obstacle else ""
        return f"{s['success']}/{s['n']}{held}{hits}"
    names = list(summaries)
    rows = ["| model | the paper | " + " | ".join(
                "ours" if p == "ours" else f"`--protocol {p}`" for p in names) + " |",
            "|" + " --- |" * (2 + len(names))]
    for model in models or README_MODELS[task]:
        if any(model in summaries[p] for p in names):
            rows.append(f"| {model} | {PAPER_RESULTS[task].get(model, '-')} | "
                        + " | ".join(cell(summaries[p].get(model)) for p in names) + " |")
    return "\n".join(rows)


def readme_tables(root=ROOT):
    """The README's results tables, each under its heading, from the committed runs."""
    summaries = {}
    for protocol, path in (("paper", "results/paper"), ("ours", "results")):
        with open(os.path.join(root, path, "summary.json")) as f:
            summaries[protocol] = json.load(f)
    return "\n\n".join(f"{HEADINGS[task]}:\n\n"
                         + comparison_table(task, {p: s[task] for p, s in summaries.items()})
                         for task in darc.TASKS)


TIGHT = {"reach": (2, 32, 20), "obstacle": (10, 32, 20)}   # phases, population, iterations


def tight_bound(rows, protocol, task):
    """The tight search's entry in summary.json's format (success, n, held-out), summed over
    the seeds it ran for, with the protocol's CESN size (None if it has not run)."""
    cesn = reproduce.run_settings(protocol, task)["cesn"]     # resolved, defaults included
    own = (protocol, task, cesn["n_reservoir"], cesn["ridge"], search_bound.JOINTS)
    mine = [r for r in map(search_bound.with_defaults, rows)
            if (r["protocol"], r["task"], r["n_reservoir"], r["ridge"], r["joints"]) == own
            and (r["cesn"], r["action"]) == ({}, "offset")
            and (r["phases"], r["population"], r["iterations"]) == TIGHT.get(task)]
    part = lambda name, key: sum(r[key] for r in mine if r["set"] == name)
    if not mine:
        return None
    return {"success": part("test", "success"), "n": part("test", "n"), "collision_steps": 0,
            "heldout_success": part("heldout", "success"), "heldout_n": part("heldout", "n")}


if __name__ == "__main__":
    print(readme_tables())
    # For the record, not the README: the tight search (experiments/studies/search_bound.py, more
    # phases and a larger population), summed over the seeds it ran for.
    bounds = [json.loads(line) for log in glob.glob(os.path.join(ROOT, "results", "sweeps",
                                                                  "search_bound*.jsonl"))
              for line in open(log)]
    for protocol in PROTOCOLS:
        for task in TIGHT:
            tight = tight_bound(bounds, protocol, task)
            if tight is not None:
                print(f"\n(the record) tight search, {protocol}, {task}: "
                      f"{tight['success']}/{tight['n']} "
                      f"({tight['heldout_success']}/{tight['heldout_n']} held-out)")
