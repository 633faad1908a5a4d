"""Break the learner (ppo_numpy.py, and how darc.py and the runner use it) on purpose and see
which fast tests catch it: each mutation below must fail at least one test of
`python test_darc.py` on any x86-64 machine (no golden number needed).

    python -m experiments.checks.mutation_check [WORD ...]    # only the mutations naming a WORD

Each mutation is one text replacement in a copy of the project (in a temporary folder); the
fast tests run there, and the failing ones are printed. A mutation that no test catches is
reported as such, and the script exits 1."""
import os
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")   # the project
PPO = "ppo_numpy.py"
MUTATIONS = {   # name: (the file, the text in it, what it becomes)
    "V(final obs) replaced by 0 at truncation": (
        PPO, "np.where(term[end], 0.0,\n                                                      "
        "self.critic.forward(final)[0][:, 0])",
        "np.where(term[end], 0.0, 0.0)"),
    "GAE's lambda ignored": (
        PPO, "last = delta[t] + gamma * lam * (1.0 - episode_end[t]) * last",
        "last = delta[t] + gamma * (1.0 - episode_end[t]) * last"),
    "Adam's bias correction removed": (
        PPO, "step, root = self.lr / (1 - b1 ** self.t), np.sqrt(1 - b2 ** self.t)",
        "step, root = self.lr, 1.0"),
    "RunningMeanStd frozen": (
        PPO, "        n = x.shape[0]\n", "        return\n"),
    "reward scaling skipped": (
        PPO, "rew = clip(rew / np.sqrt(self.ret_rms.var + 1e-8), -10.0, 10.0)", "rew = rew"),
    "advantage normalisation skipped": (
        PPO, "a = (a - a.mean()) / (a.std(ddof=1) + 1e-8)", "a = a"),
    "the ratio clip removed": (
        PPO, "clipped = np.clip(ratio, 1 - self.clip, 1 + self.clip)", "clipped = ratio"),
    "the entropy term's sign flipped (loss and gradient)": (
        PPO, "loss = pg_loss + self.vf_coef * v_loss - self.ent_coef * entropy",
        "loss = pg_loss + self.vf_coef * v_loss + self.ent_coef * entropy"),
    "the gradient's norm not clipped": (
        PPO, "            clip_grad_norm(stepped, self.max_grad_norm)\n",
        "            pass\n"),
    "gradients() hands out the buffers, not copies": (
        PPO, 'return {"actor": self.actor.grad.copy(),', 'return {"actor": self.actor.grad,'),
    "the value loss not clipped": (
        PPO, "        if self.clip_vloss:\n", "        if False:\n"),
    "PPO-PyTorch's A from each epoch's critic (before its commit 25dedb9)": (
        PPO, "        v, c_cache = self.critic.forward(obs)\n",
        "        v, c_cache = self.critic.forward(obs)\n        if self.returns == "
        "'normalized_mc':\n            adv = ret - v[:, 0]\n"),
    "the search's noise from the targets' stream (default_rng(seed))": (
        "darc.py", "n, rng = len(goals), ppo_numpy.random_stream(seed, SEARCH)",
        "n, rng = len(goals), np.random.default_rng(seed)"),
    "the paper's std schedule frozen at the full budget": (
        "experiments/runner/reproduce.py",
        'ppo_kw = {**ppo_kw, **scaled_std(m.pop("std_from"), decisions)}',
        'ppo_kw = {**ppo_kw, **scaled_std(m.pop("std_from"), 50_000 * 2)}'),
}
# The entropy's gradient flips with its term: a second replacement for that mutation.
ALSO = {"the entropy term's sign flipped (loss and gradient)": [(
    PPO, "self.log_std_grad[:] = dlogp @ (z ** 2 - 1) - self.ent_coef",
    "self.log_std_grad[:] = dlogp @ (z ** 2 - 1) + self.ent_coef")]}


def failing_tests(name, project):
    """The fast tests that fail with mutation `name` (None: none) applied in the copy at
    `project`."""
    files = {}
    for file in {m[0] for m in MUTATIONS.values()}:
        with open(os.path.join(ROOT, file)) as f:
            files[file] = f.read()
    for file, old, new in [] if name is None else [MUTATIONS[name], *ALSO.get(name, ())]:
        if files[file].count(old) != 1:
            raise SystemExit(f"{name}: the text to mutate is not in {file} once: {old!r}")
        files[file] = files[file].replace(old, new)
    for file, text in files.items():
        with open(os.path.join(project, file), "w") as f:
            f.write(text)
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "test_darc.py"], cwd=project, capture_output=True, text=True)
    return sorted(set(re.findall(r"^FAILED test_darc.py::(\w+)", run.stdout, re.M)))


if __name__ == "__main__":
    missed = []
    with tempfile.TemporaryDirectory() as tmp:
        project = os.path.join(tmp, "project")
        shutil.copytree(ROOT, project, ignore=shutil.ignore_patterns(".git", "runs", "results"))
        shutil.copytree(os.path.join(ROOT, "results"), os.path.join(project, "results"))
        broken = failing_tests(None, project)     # fail without a mutation: not a catch
        if broken:
            print(f"failing without a mutation, left out: {', '.join(broken)}")
        for name in [m for m in MUTATIONS if not sys.argv[1:] or any(w in m for w in sys.argv[1:])]:
            caught = [t for t in failing_tests(name, project) if t not in broken]
            print(f"| {name} | {', '.join(f'`{t}`' for t in caught) or 'NOT CAUGHT'} |",
                  flush=True)
            missed += [name] * (not caught)
    sys.exit(1 if missed else 0)
