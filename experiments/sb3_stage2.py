"""Stage 2 of ours' reaching DARC trained with stable-baselines3's PPO instead of ppo_numpy, at
the same settings and budget, against ppo_numpy.PPO itself (darc.train): is DARC's result the
method's, or ppo_numpy's? Seed s of both uses CESN s, as `python darc.py reach` does.

Needs PyTorch and stable-baselines3, which the project itself never imports; in a side venv:

    d=/tmp/sb3-venv; python -m venv $d
    $d/bin/pip install torch==2.13.0 stable-baselines3 -r requirements.txt
    nice -n 10 $d/bin/python experiments/sb3_stage2.py [EPISODES]

(torch: a CPU build; PyPI's Linux torch is the CUDA one, gigabytes.) It trains one run at a time
(2 learners x 2 seeds, EPISODES each, default the protocol's 20,000), each on one thread
(reproduce's pins, set before NumPy and PyTorch load, and torch.set_num_threads), prints a
markdown table and writes its rows to results/sweeps/sb3_stage2.jsonl.

ppo_numpy's settings (PROTOCOLS["ours"]["reach"]["darc"] over its CleanRL defaults) in SB3's:
  rollout_steps 256 over 64 envs    n_steps 4 (per env: 2 whole episodes of 2 decisions)
  epochs 30, minibatch_size 64      n_epochs 30, batch_size 64 (4 shuffled minibatches a pass)
  gamma 1, gae_lambda 1, clip 0.2   the same (no value clipping in either: clip_range_vf None)
  ent_coef 0, vf_coef 0.5           ent_coef 0, vf_coef 0.25: ppo_numpy's value loss is
                                    0.5 vf_coef mean((V - R)^2), SB3's vf_coef mean((V - R)^2)
  lr_actor = lr_critic 1e-3         learning_rate, one for SB3's one Adam over both networks
  anneal_lr (1 - u/U at update u)   a linear schedule of progress p: SB3 sets the rate after
                                    the rollout (p = 1 - (u + 1)/U), so 1e-3 (p + 1/U)
  total steps, whole updates        total_timesteps = U x 256 (SB3 would add a 157th update)
  adam_eps 1e-5                     SB3's PPO policies set Adam's eps to 1e-5 (PyTorch's 1e-8)
  max_grad_norm 0.5                 max_grad_norm 0.5
  init_log_std -1.5                 log_std_init -1.5 (a learned, state-independent log std)
  hidden (64, 64), tanh, separate   net_arch dict(pi=[64, 64], vf=[64, 64]), nn.Tanh
  orthogonal init: sqrt 2, out 0.01 (actor), 1 (critic), zero biases: ortho_init, the same gains
  normalize_obs (clip +-10, 1e-8)   VecNormalize's obs: clip_obs 10, epsilon 1e-8, the same
                                    running statistics over every observation acted on
  scale_rewards (gamma's return)    VecNormalize's reward: gamma 1 (its default is 0.99), and
                                    clip_reward inf, as ppo_numpy does not clip (default 10)
  advantage normalised per minibatch   normalize_advantage (SB3's default)
  the mean action, obs stats frozen    model.predict(VecNormalize.normalize_obs(obs),
                                       deterministic=True)
What is not matched: SB3 clips the joint gradient norm of both networks (ppo_numpy each
network's, actor with log std, critic) and steps one Adam over both; its advantage std is
PyTorch's unbiased one (n - 1: 64 against 63); PyTorch's Adam adds eps to the bias-corrected
sqrt(v) (ppo_numpy to the raw one: early on a larger eps); float32 against float64; and the
random streams (torch's, not NumPy's), so no run is the other's bit for bit."""
import inspect
import json
import os
import sys
import time
import warnings

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
# First: reproduce sets the numeric pins before NumPy loads, so that ppo_numpy's runs are the
# committed ones bit for bit.
from experiments import reproduce  # noqa: E402  (the project's root, one folder up)
from experiments.protocols import PROTOCOLS  # noqa: E402

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import stable_baselines3 as sb3  # noqa: E402
import torch  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecNormalize  # noqa: E402

import darc  # noqa: E402
import ppo_numpy  # noqa: E402

SETTINGS = PROTOCOLS["ours"]["reach"]
# Every setting of ppo_numpy's run: the protocol's over PPO's defaults (CleanRL's).
PPO_KW = {**{name: p.default for name, p in inspect.signature(ppo_numpy.PPO).parameters.items()},
          **SETTINGS["darc"]["ppo_kw"]}
# TaskEnv does not render: SB3's VecEnv warns that it takes its render_mode as None.
warnings.filterwarnings("ignore", "The `render_mode` attribute is not defined")
LOG = os.path.join(reproduce.ROOT, "results", "sweeps", "sb3_stage2.jsonl")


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


def train_sb3(goals, episodes, cesn, seed):
    """SB3's PPO at PPO_KW as the docstring translates it, for ppo_numpy's whole updates of
    `episodes`; returns the deterministic policy obs -> actions (VecNormalize's obs
    statistics frozen) and the episodes trained."""
    ppo, spec = PPO_KW, SETTINGS["darc"]
    # What the translation covers; another protocol's settings would need another one.
    if not (ppo["lr_actor"] == ppo["lr_critic"] and ppo["anneal_lr"] and ppo["normalize_obs"]
            and ppo["scale_rewards"] and ppo["returns"] == "gae" and ppo["adam_eps"] == 1e-5
            and ppo["hidden"] == (64, 64) and ppo["fixed_std"] is None
            and ppo["target_kl"] is None and not ppo["tanh_mean"]):
        raise ValueError(f"the docstring's translation does not cover these settings: {ppo}")
    env = darc.TaskEnv("reach", goals, num_envs=spec["num_envs"], cesn=cesn, seed=seed,
                       **spec["env_kw"])
    n_steps, decisions = ppo["rollout_steps"] // env.num_envs, env.steps // env.k
    updates = episodes * decisions // (n_steps * env.num_envs)     # whole updates, as ppo_numpy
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
    return policy, updates * n_steps * env.num_envs // decisions


def train_ppo_numpy(goals, episodes, cesn, seed):
    """ppo_numpy's run, darc.train as `python darc.py reach` calls it."""
    spec = SETTINGS["darc"]
    agent, history = darc.train("reach", goals, episodes, cesn=cesn, seed=seed,
                                num_envs=spec["num_envs"], env_kw=spec["env_kw"],
                                ppo_kw=spec["ppo_kw"], log_every=0)
    return agent.act, history[-1]["episodes"]


def main(episodes):
    torch.set_num_threads(1)    # one core for the run: the machine has two, and is shared
    sets, rows = darc.target_sets("reach"), []
    for learner, train in (("sb3", train_sb3), ("ppo_numpy", train_ppo_numpy)):
        for seed in range(SETTINGS["seeds"]):
            cesn = darc.fit_task_cesn("reach", seed, **SETTINGS["cesn"])
            t0 = time.perf_counter()
            policy, trained = train(sets["test"], episodes, cesn, seed)
            seconds = time.perf_counter() - t0
            score = {name: darc.successes(darc.evaluate(policy, "reach", sets[name], cesn=cesn,
                                                        env_kw=SETTINGS["darc"]["env_kw"]))
                     for name in ("test", "heldout")}
            rows.append({"task": "reach", "learner": learner, "seed": seed, "episodes": trained,
                         "seconds": round(seconds, 1), **score, "n": len(sets["test"]),
                         "pinned": reproduce.numeric_environment()["pinned"],
                         "versions": {"sb3": sb3.__version__, "torch": torch.__version__,
                                      "numpy": np.__version__}})
            print(json.dumps(rows[-1]), flush=True)
    with open(LOG, "w") as f:
        f.writelines(json.dumps(row) + "\n" for row in rows)
    committed = json.load(open(os.path.join(reproduce.ROOT, "results", "summary.json")))
    committed = committed["reach"]["darc"]
    print("\n| learner | seed | test | held-out | seconds |\n| --- | --- | --- | --- | --- |")
    for learner in ("sb3", "ppo_numpy"):
        mine = [r for r in rows if r["learner"] == learner]
        for r in mine:
            print(f"| {learner} | {r['seed']} | {r['test']}/{r['n']} | {r['heldout']}/{r['n']} "
                  f"| {r['seconds']:.0f} |")
        n = sum(r["n"] for r in mine)
        print(f"| {learner} | all | {sum(r['test'] for r in mine)}/{n} | "
              f"{sum(r['heldout'] for r in mine)}/{n} | "
              f"{np.mean([r['seconds'] for r in mine]):.0f} per run |")
    print(f"| committed ppo_numpy (results/summary.json) | all | {committed['success']}/"
          f"{committed['n']} | {committed['heldout_success']}/{committed['heldout_n']} | "
          f"{committed['train_seconds']:.0f} per run |")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else SETTINGS["darc"]["episodes"])
