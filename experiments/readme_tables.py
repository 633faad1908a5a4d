"""The README's results tables: per task, the paper's figures beside each protocol's committed
run (results/summary.json and results/paper/summary.json), and the tight search bound of
results/sweeps/search_bound*.jsonl (experiments/search_bound.py) as a row "tight", from the
searches on each protocol's own CESN and joints.

    python experiments/readme_tables.py"""
import glob
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from experiments import reproduce, search_bound  # noqa: E402  (the project's root, one up)
from experiments.protocols import PAPER_RESULTS, PROTOCOLS  # noqa: E402

import darc  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def comparison_table(task, summaries):
    """A markdown table of a task beside the paper's figures: one row per model, one column per
    protocol (summaries maps a protocol's name to its summary.json entry for the task). A cell
    is the test success (held-out in brackets) or the circle's tracking error."""
    def cell(s):
        if s is None:
            return "-"
        if task == "circle":
            return f"{s['tracking_error_mean'] * 1000:.2f} ± {s['tracking_error_sem'] * 1000:.2f} mm"
        held = f" ({s['heldout_success']}/{s['heldout_n']})" if "heldout_n" in s else ""
        steps = s["collision_steps"]
        hits = f", {steps} collision step{'s' * (steps != 1)}" if steps else ""
        return f"{s['success']}/{s['n']}{held}{hits}"
    names = list(summaries)
    rows = ["| model | the paper | " + " | ".join(f"`--protocol {p}`" for p in names) + " |",
            "|" + " --- |" * (2 + len(names))]
    for model in reproduce.MODELS + ("tight",):
        if any(model in summaries[p] for p in names):
            rows.append(f"| {model} | {PAPER_RESULTS[task].get(model, '-')} | "
                        + " | ".join(cell(summaries[p].get(model)) for p in names) + " |")
    return "\n".join(rows)


TIGHT = {"reach": (2, 32, 20), "obstacle": (10, 32, 20)}   # phases, population, iterations


def tight_bound(rows, protocol, task):
    """The tight search's entry in summary.json's format (success, n, held-out), summed over
    the seeds it ran for, with the protocol's CESN size (None if it has not run)."""
    cesn = PROTOCOLS[protocol][task]["cesn"]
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
    summaries = {}
    for protocol, path in (("paper", "results/paper"), ("ours", "results")):
        with open(os.path.join(ROOT, path, "summary.json")) as f:
            summaries[protocol] = json.load(f)
    bounds = [json.loads(line) for log in glob.glob(os.path.join(ROOT, "results", "sweeps",
                                                                  "search_bound*.jsonl"))
              for line in open(log)]
    for protocol, summary in summaries.items():
        for task in TIGHT:
            tight = tight_bound(bounds, protocol, task)
            if tight is not None and task in summary:
                summary[task]["tight"] = tight
    for task in darc.TASKS:
        print(f"\n### {task}\n")
        print(comparison_table(task, {p: s[task] for p, s in summaries.items() if task in s}))
