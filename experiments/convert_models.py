"""Convert a run's saved models to one file per model (darc.Model, darc.CESN/3), without
retraining, and check that each converted model evaluates to the figures its summary.json
records, bit for bit.

    python experiments/convert_models.py results results/paper

Before the conversion a run kept each trained agent as a bare ppo_numpy.PPO file (which
forgets its task, k and TaskEnv's options) and each CESN as "darc.CESN/2" (no checksum of the
weights it regenerates). The options come from the run's summary.json, as load_trained read
them then. A folder already converted is left as it is."""
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from experiments import reproduce  # noqa: E402  (its pins before NumPy loads)

import numpy as np  # noqa: E402

import darc  # noqa: E402
import ppo_numpy  # noqa: E402


def old_cesn(path):
    """A "darc.CESN/2" file: its configuration regenerates the weights, the rest is stored."""
    data = ppo_numpy.read_npz(path, "CESN.save")
    if str(data["format"]) != "darc.CESN/2":
        return None
    cesn = darc.CESN(**json.loads(str(data["config"])))
    for name in darc.CESN._FITTED:
        setattr(cesn, name, np.array(data[name], float))
    return cesn


def convert(directory):
    with open(os.path.join(directory, "summary.json")) as f:
        summary = json.load(f)
    for task, entry in summary.items():
        settings = entry["settings"]
        path = lambda m, s: os.path.join(directory, "models", f"{task}_{m}_seed{s}.npz")
        for s in range(settings["seeds"]):
            cesn = old_cesn(path("cesn", s))
            if cesn is None:
                print(f"{path('cesn', s)} and its models: already converted")
                continue
            for m in (m for m in settings["models"] if m in reproduce.TRAINED):
                agent = ppo_numpy.PPO.load(path(m, s))
                darc.Model(agent, task, cesn if m == "darc" else None, settings[m].get("k"),
                           settings[m].get("env_kw", {})).save(path(m, s))
            cesn.save(path("cesn", s))    # last: it marks the seed as converted
        check(directory, task, entry)


def check(directory, task, entry):
    """Each converted model, read back by load_trained, against summary.json's figures."""
    trained, sets = reproduce.load_trained(task, directory), darc.target_sets(task)
    for m in (m for m in entry["settings"]["models"] if m in reproduce.TRAINED):
        runs = [model.evaluate(sets["test"]) for model in trained[m]]
        d = np.concatenate([r["final_distance"] for r in runs])
        got = (int(np.sum(d < darc.SUCCESS_RADIUS)), float(d.mean()))
        want = (entry[m]["success"], entry[m]["final_distance_mean"])
        print(f"{directory} {task} {m}: success, mean final distance {got} "
              f"{'as' if got == want else 'NOT as'} committed")
        if got != want:
            raise SystemExit(f"{want} committed")


if __name__ == "__main__":
    for directory in sys.argv[1:] or ["results", os.path.join("results", "paper")]:
        convert(directory)
