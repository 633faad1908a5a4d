"""One arm stepped alone: reacher2d.Reacher2D against the one-arm class of commit c69aee9 (the
last before the vector env), both imported in this process and timed in turn.

    python experiments/one_arm_speed.py [ROUNDS]"""
import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)
import reacher2d  # noqa: E402  (the project's root, one folder up)


def old_module(commit="c69aee9"):
    """reacher2d.py of `commit`, imported under another name."""
    source = subprocess.run(["git", "show", f"{commit}:reacher2d.py"], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout
    path = os.path.join(tempfile.mkdtemp(), f"reacher2d_{commit}.py")
    with open(path, "w") as f:
        f.write(source)
    spec = importlib.util.spec_from_file_location(f"reacher2d_{commit}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def per_step(env, actions):
    """Seconds per env.step over the given actions."""
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return (time.perf_counter() - t0) / len(actions)


if __name__ == "__main__":
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    old = old_module()
    actions = np.random.default_rng(0).uniform(-1, 1, (2000, 2))
    for label, with_obstacle in (("with the obstacle", True), ("without", False)):
        times = {"c69aee9": [], "now": []}
        for _ in range(rounds):
            for name, module in (("c69aee9", old), ("now", reacher2d)):
                obstacle = module.Obstacle((0.15, 0.05), 0.02) if with_obstacle else None
                env = module.Reacher2D(obstacle=obstacle)
                env.reset(seed=0)
                times[name].append(per_step(env, actions))
        before, now = (np.median(times[k]) * 1e6 for k in ("c69aee9", "now"))
        print(f"Reacher2D.step {label}: c69aee9 {before:.1f} us, now {now:.1f} us "
              f"(medians of {rounds} rounds of 2,000 steps): {before / now:.2f}x")
