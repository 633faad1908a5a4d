"""Stage 2 of ours' reaching DARC trained with stable-baselines3's PPO instead of ppo_numpy, at
the same settings and budget, against ppo_numpy.PPO itself (darc.train): is DARC's result the
method's, or ppo_numpy's? Seed s of both uses CESN s, as `python darc.py reach` does. Each run
is scored as the reproduction scores it: successes within 1 cm of the 64 test targets (those
it trained on) and of the 64 held-out ones, with the mean action, and its training seconds
(wall and CPU; the runs go one at a time, each on one thread). The ppo_numpy rows are then
compared with the committed run of results/: per seed, its saved models' successes and the
policy std after the last update (summary.json's per-seed history), and the pooled totals.
Under the numeric pins (experiments/runner/reproduce.py) they are the same numbers.

Needs PyTorch and stable-baselines3, which the project itself never imports; in a side venv,
from the project's folder:

    d=/tmp/sb3-venv; python -m venv $d
    $d/bin/pip install torch==2.13.0 stable-baselines3 -r requirements.txt
    nohup nice -n 10 $d/bin/python -m experiments.checks.sb3_stage2 > /tmp/sb3_stage2.log 2>&1 &

(torch: a CPU build, 2.13.0+cpu, where pip can find one; PyPI's Linux wheel is the CUDA one,
gigabytes.) An optional argument EPISODES replaces the protocol's 20,000 (a quick check). It
trains 2 learners x 2 seeds one run at a time, prints the rows, a markdown table and the
comparison, and writes the rows to OUT/sb3_stage2.jsonl (--out OUT, by default a new folder in
runs/; `--out results/sweeps --overwrite` refreshes the committed log). Measured at commit 29be339,
before ppo_numpy took torch's Adam and CleanRL's clips (19,968 episodes, one shared 2-core
machine): SB3 116/128 test and 104/128 held-out, 122 s per run; ppo_numpy 115/128 and 110/128
(the run committed then, seed by seed), 68 s per run; about 7 minutes in all.

ppo_numpy's settings (run_settings("ours", "reach")["darc"], resolved) in SB3's:
  rollout_steps 256 over 64 envs    n_steps 4 (per env: 2 whole episodes of 2 decisions)
  epochs 30, minibatch_size 64      n_epochs 30, batch_size 64 (4 shuffled minibatches a pass)
  gamma 1, gae_lambda 1, clip 0.2   the same; no value clipping in either (clip_range_vf None)
  ent_coef 0, vf_coef 0.5           ent_coef 0, vf_coef 0.25: ppo_numpy's value loss is
                                    vf_coef 0.5 mean((V - R)^2), SB3's vf_coef mean((V - R)^2)
  lr_actor = lr_critic 1e-3         learning_rate (SB3 has one Adam over both networks; Adam
                                    is per parameter, so one or two is the same)
  anneal_lr (1 - u/U at update u)   a schedule of SB3's progress_remaining p, which SB3 sets
                                    after update u's rollout, p = 1 - (u + 1)/U: 1e-3 (p + 1/U)
  total steps, whole updates        total_timesteps = U x 256 (SB3 would add a 157th update)
  adam_eps 1e-5                     SB3's PPO policies set Adam's eps to 1e-5 (PyTorch's 1e-8)
  max_grad_norm 0.5                 max_grad_norm 0.5 (but see below)
  init_log_std -1.5                 log_std_init -1.5 (a learned, state-independent log std)
  hidden (64, 64), tanh, separate   net_arch dict(pi=[64, 64], vf=[64, 64]), nn.Tanh
  orthogonal init: sqrt 2, out 0.01 (actor), 1 (critic), zero biases: ortho_init, the same gains
  normalize_obs (clip +-10, 1e-8)   VecNormalize's obs: clip_obs 10, epsilon 1e-8, running
                                    statistics of the observations returned by reset and step
  scale_rewards (gamma's return)    VecNormalize's reward: gamma 1 (its default is 0.99), and
                                    clip_reward inf, as ppo_numpy does not clip (default 10)
  advantage normalised per minibatch   normalize_advantage (SB3's default)
  the mean action, obs stats frozen    model.predict(VecNormalize.normalize_obs(obs),
                                       deterministic=True)
What is not matched: SB3 clips the joint gradient norm of both networks, ppo_numpy each
network's (the actor with its log std, the critic) to 0.5; SB3 divides the advantages by their
unbiased std (n - 1 = 63 in a minibatch of 64, ppo_numpy by n = 64: its normalised advantages
are 0.8 % larger); PyTorch's Adam adds eps to sqrt(v / (1 - 0.999^t)), ppo_numpy to sqrt(v), an
eps larger by 1 / sqrt(1 - 0.999^t) (32x at the first step, under 1 % more after 5,000 of the
18,720); VecNormalize also counts the 64 observations after the last step, which ppo_numpy
never acts on (of 40,000); float32 against float64; and the random streams (torch's and NumPy's
global generator against ppo_numpy's one generator, torch's QR against ppo_numpy's SVD for the
orthogonal weights), so no run is the other's bit for bit."""
import argparse
import inspect
import json
import os
import time
import warnings

# First: reproduce sets the numeric pins before NumPy (and PyTorch) load, so that ppo_numpy's
# runs are the committed ones bit for bit.
from experiments.runner import reproduce

import gymnasium
import numpy as np
import stable_baselines3 as sb3
import torch
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

import darc
import ppo_numpy

SETTINGS = reproduce.run_settings("ours", "reach")
# Every setting of ppo_numpy's run, resolved over PPO's defaults (CleanRL's).
PPO_KW = {**{name: p.default for name, p in inspect.signature(ppo_numpy.PPO).parameters.items()},
          **SETTINGS["darc"]["ppo_kw"]}
# TaskEnv does not render: SB3's VecEnv warns that it takes its render_mode as None.
warnings.filterwarnings("ignore", "The `render_mode` attribute is not defined")
COMMITTED = os.path.join(reproduce.ROOT, "results")    # the reference run, `python darc.py`


class SB3VecEnv(VecEnv):
    """A darc.TaskEnv (Gymnasium's vector-env conventions) as SB3's VecEnv: gymnasium Boxes,
    step_async/step_wait, one `dones` and a list of infos, with "terminal_observation"."""

    def __init__(self, env):
        self.env = env     # first: VecEnv's __init__ asks get_attr for the render_mode
        box = lambda b: gymnasium.spaces.Box(b.low, b.high, b.shape, b.dtype)
        super().__init__(env.num_envs, box(env.single_observation_space),
                         box(env.single_action_space))

    def reset(self):   # PPO(seed=s) asks for seeds s, s + 1, ...: TaskEnv's one generator, s
        obs, _ = self.env.reset(seed=self._seeds[0])
        self._reset_seeds()
        return obs

    def step_async(self, actions):
        self.actions = actions

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.env.step(self.actions)
        dones = terminated | truncated
        # SB3 bootstraps from the value of the last observation only where a time limit cut it.
        infos = [{"TimeLimit.truncated": bool(cut)} for cut in truncated & ~terminated]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = info["final_obs"][i]
        return obs, reward, dones, infos

    def close(self):
        self.env.close()

    def get_attr(self, attr_name, indices=None):   # the one batched TaskEnv is every env
        return [getattr(self.env, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, *args, **kwargs):
        raise NotImplementedError("a TaskEnv is one batched env: set its attributes directly")

    env_method = set_attr

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs


def check_translation(ppo):
    """The settings the docstring's translation covers; another protocol's need another one."""
    if not (ppo["lr_actor"] == ppo["lr_critic"] and ppo["anneal_lr"] and ppo["normalize_obs"]
            and ppo["scale_rewards"] and ppo["returns"] == "gae" and ppo["adam_eps"] == 1e-5
            and ppo["hidden"] == (64, 64) and ppo["fixed_std"] is None
            and not ppo["tanh_mean"]):
        raise ValueError(f"the docstring's translation does not cover these settings: {ppo}")


def train_sb3(goals, episodes, cesn, seed):
    """SB3's PPO at PPO_KW as the docstring translates it, for ppo_numpy's whole updates of
    `episodes`. Returns the deterministic policy obs -> actions (VecNormalize's observation
    statistics frozen), the episodes trained and the policy's std at the end."""
    ppo, spec = PPO_KW, SETTINGS["darc"]
    check_translation(ppo)
    env = darc.TaskEnv("reach", goals, num_envs=spec["num_envs"], cesn=cesn, seed=seed,
                       **spec["env_kw"])
    n_steps, decisions = ppo["rollout_steps"] // env.num_envs, env.steps // env.k
    updates = max(1, episodes * decisions // (n_steps * env.num_envs))   # as ppo_numpy rounds
    venv = VecNormalize(SB3VecEnv(env), gamma=ppo["gamma"], clip_obs=10.0, clip_reward=np.inf,
                        epsilon=1e-8)
    model = sb3.PPO(
        "MlpPolicy", venv, n_steps=n_steps, batch_size=ppo["minibatch_size"],
        n_epochs=ppo["epochs"], gamma=ppo["gamma"], gae_lambda=ppo["gae_lambda"],
        clip_range=ppo["clip"], ent_coef=ppo["ent_coef"], vf_coef=ppo["vf_coef"] / 2,
        max_grad_norm=ppo["max_grad_norm"],
        learning_rate=lambda p: ppo["lr_actor"] * (p + 1 / updates), seed=seed, device="cpu",
        policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh,
                           ortho_init=True, log_std_init=ppo["init_log_std"]))
    model.learn(total_timesteps=updates * n_steps * env.num_envs)
    policy = lambda obs: model.predict(venv.normalize_obs(obs), deterministic=True)[0]
    std = torch.exp(model.policy.log_std).mean().item()
    return policy, updates * n_steps * env.num_envs // decisions, std


def train_ppo_numpy(goals, episodes, cesn, seed):
    """ppo_numpy's run, darc.train as `python darc.py reach` calls it; returns what train_sb3
    does."""
    spec = SETTINGS["darc"]
    model, history = darc.train("reach", goals, episodes, cesn=cesn, seed=seed,
                                num_envs=spec["num_envs"], env_kw=spec["env_kw"],
                                ppo_kw=spec["ppo_kw"], log_every=0)
    return model.act, history[-1]["episodes"], history[-1]["std"]


def run(learner, train, seed, cesn, sets, episodes):
    """One training run and its scores: the jsonl row."""
    wall, cpu = time.perf_counter(), time.process_time()
    policy, trained, std = train(sets["test"], episodes, cesn, seed)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    score = {name: darc.successes(darc.evaluate(policy, "reach", sets[name], cesn=cesn,
                                                env_kw=SETTINGS["darc"]["env_kw"]))
             for name in ("test", "heldout")}
    return {"task": "reach", "learner": learner, "seed": seed, "episodes": trained, **score,
            "n": len(sets["test"]), "seconds": round(wall, 1), "cpu_seconds": round(cpu, 1),
            "final_std": round(std, 6), "pinned": reproduce.numeric_environment()["pinned"],
            "versions": {"sb3": sb3.__version__, "torch": torch.__version__,
                         "numpy": np.__version__}}


def committed_runs(sets):
    """results/'s reach DARC: summary.json's entry and, per seed, its saved model's successes
    and the policy std after its last update (the entry's per-seed history)."""
    with open(os.path.join(COMMITTED, "summary.json")) as f:
        entry = json.load(f)["reach"]["darc"]
    per_seed = []
    for seed, history in enumerate(entry["history"]):
        model = darc.load_model(os.path.join(COMMITTED, "models", f"reach_darc_seed{seed}.npz"))
        per_seed.append({"seed": seed, "episodes": history["episodes"][-1],
                         "final_std": history["std"][-1],
                         **{name: darc.successes(model.evaluate(sets[name]))
                            for name in ("test", "heldout")}})
    return entry, per_seed


def table(rows, entry):
    """The markdown table: each run, each learner's seeds pooled, and the committed run."""
    lines = ["| learner | seed | episodes | test successes /64 | held-out /64 | seconds | CPU s "
             "| final std |", "|" + " --- |" * 8]
    for learner in ("sb3", "ppo_numpy"):
        mine = [r for r in rows if r["learner"] == learner]
        for r in mine:
            lines.append(f"| {learner} | {r['seed']} | {r['episodes']} | {r['test']} | "
                         f"{r['heldout']} | {r['seconds']:.0f} | {r['cpu_seconds']:.0f} | "
                         f"{r['final_std']:.4g} |")
        n = sum(r["n"] for r in mine)
        lines.append(f"| {learner} | all | {mine[0]['episodes']} | {sum(r['test'] for r in mine)}"
                     f"/{n} | {sum(r['heldout'] for r in mine)}/{n} | "
                     f"{np.mean([r['seconds'] for r in mine]):.0f} per run | "
                     f"{np.mean([r['cpu_seconds'] for r in mine]):.0f} per run | |")
    lines.append(f"| ppo_numpy, committed (results/summary.json) | all | "
                 f"{entry['train_episodes']} | {entry['success']}/{entry['n']} | "
                 f"{entry['heldout_success']}/{entry['heldout_n']} | "
                 f"{entry['train_seconds']:.0f} per run | | |")
    return "\n".join(lines)


def comparison(rows, entry, per_seed):
    """ppo_numpy's rows against the committed run's, per seed and pooled."""
    mine = [r for r in rows if r["learner"] == "ppo_numpy"]
    keys = ("episodes", "test", "heldout", "final_std")
    lines = ["ppo_numpy here against the committed run (results/):"]
    for r, c in zip(mine, per_seed):
        same = all(r[k] == c[k] for k in keys)
        lines.append(f"  seed {r['seed']}: " + ", ".join(f"{k} {r[k]} / {c[k]}" for k in keys)
                     + ("  the same" if same else "  DIFFERENT"))
    test, held = (sum(r[name] for r in mine) for name in ("test", "heldout"))
    seconds = np.mean([r["seconds"] for r in mine])
    lines.append(f"  pooled: test {test} / {entry['success']}, held-out {held} / "
                 f"{entry['heldout_success']}; seconds per run {seconds:.0f} / "
                 f"{entry['train_seconds']:.0f} (committed: 2 runs side by side, with 10 test "
                 "evaluations each during training)")
    if not all(r["pinned"] for r in mine):
        lines.append("  (not pinned: NumPy loaded without reproduce's pins, or this CPU has no "
                     "AVX2, so the numbers may differ)")
    return "\n".join(lines)


def main(episodes, log):
    torch.set_num_threads(1)    # one core for the run: the machine has two, and is shared
    sets = darc.target_sets("reach")
    cesns = [darc.fit_task_cesn("reach", seed, **SETTINGS["cesn"])
             for seed in range(SETTINGS["seeds"])]
    rows = []
    for learner, train in (("sb3", train_sb3), ("ppo_numpy", train_ppo_numpy)):
        for seed, cesn in enumerate(cesns):
            rows.append(run(learner, train, seed, cesn, sets, episodes))
            print(json.dumps(rows[-1]), flush=True)
    with open(log, "w") as f:
        f.writelines(json.dumps(row) + "\n" for row in rows)
    entry, per_seed = committed_runs(sets)
    print(f"\n{table(rows, entry)}\n\n{comparison(rows, entry, per_seed)}\n\nrows in "
          f"{os.path.relpath(log, reproduce.ROOT)}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("episodes", nargs="?", type=int, default=SETTINGS["darc"]["episodes"],
                        help="training episodes per run (default: the protocol's)")
    parser.add_argument("--out", help="folder for sb3_stage2.jsonl (default: a new one in "
                        "runs/); results/sweeps holds the committed log")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the log in --out if there is one")
    args = parser.parse_args()
    main(args.episodes, reproduce.fresh_log("sb3_stage2", args.out, args.overwrite))
