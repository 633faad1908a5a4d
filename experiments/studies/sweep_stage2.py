"""Stage-2 settings, measured: train one model per config and seed (two at a time; each seed
with its own CESN, as in `python darc.py`), append its test and held-out results to a
JSON-lines log as it ends, then print the log's table for the configs asked for.

    python -m experiments.studies.sweep_stage2 TASK LOG CONFIG [CONFIG ...] [--seeds N]

A config is one model of a protocol with some of its settings changed (CONFIGS); the run is
reproduce.run_model's, so a config without changes is the protocol's own model."""
import argparse
import json
import os
import tempfile

# First: reproduce sets the numeric pins before NumPy loads (in this process and the workers).
from experiments.runner import reproduce
from experiments.runner.protocols import PAPER_PPO, scaled_std

import numpy as np

import darc
import ppo_numpy

JOINTS = "reacher"   # what a logged row's "joints" says: Reacher-v5's (older rows: "light")

# The paper's PPO numbers completed by Spinning Up's PPO (spinup/algos/pytorch/ppo) instead of
# PPO-PyTorch (protocols.PAPER_PPO): 64 x 64 tanh, gamma 0.99, GAE lambda 0.97, a learned log
# std from -0.5, the policy's steps stopped once the approximate KL passes 1.5 x 0.01, the
# critic fitting rewards-to-go with a plain mean squared error (vf_coef 2 turns
# 0.5 vf_coef (V - R)^2 into it), PyTorch's Adam epsilon and float32; no learning-rate
# annealing, gradient clipping, or observation or reward normalisation. A target_kl makes job()
# train SpinningUpPPO (darc.train's learner).
SPINNING_UP = dict(hidden=(64, 64), rollout_steps=2000, epochs=100, minibatch_size=2000,
                   gamma=0.99, gae_lambda=0.97, clip=0.2, vf_coef=2.0, lr_actor=1e-3,
                   lr_critic=1e-4, anneal_lr=False, max_grad_norm=None, adam_eps=1e-8,
                   init_log_std=-0.5, normalize_obs=False, scale_rewards=False,
                   dtype="float32", target_kl=0.01)


class SpinningUpPPO(ppo_numpy.PPO):
    """Spinning Up's PPO where it differs from ppo_numpy.PPO's (CleanRL's) reading, which this
    study alone uses:
      - the critic fits rewards-to-go (the discounted return, bootstrapped from V where a
        rollout cuts an episode), not GAE's A + V; the advantages are GAE's;
      - target_kl: an update's policy steps stop at the first minibatch whose approximate KL,
        mean(log pi_old - log pi) before its step, passes 1.5 target_kl; the critic takes all
        its steps (clipped alone, with max_grad_norm).
    Its model files load as a plain ppo_numpy.PPO (the same actions; trained on, CleanRL's)."""

    def __init__(self, obs_dim, act_dim, target_kl=0.01, **kw):
        super().__init__(obs_dim, act_dim, **kw)
        self.target_kl, self.stopped = target_kl, False

    def targets(self, rew, val, next_val, end):
        adv = ppo_numpy.compute_gae(rew, val, next_val, end, self.gamma, self.gae_lambda)[0]
        return adv, ppo_numpy.compute_gae(rew, val, next_val, end, self.gamma, 1.0)[1]

    def update(self, *rollout):
        self.stopped, steps = False, self.actor_opt.t
        out = super().update(*rollout)
        return {**out, "policy_steps": self.actor_opt.t - steps}

    def loss_and_grad(self, *minibatch):
        loss, stats = super().loss_and_grad(*minibatch)
        self.stopped = self.stopped or stats["sample_kl"] > 1.5 * self.target_kl
        return loss, stats

    def apply_gradients(self):
        if not self.stopped:
            return super().apply_gradients()
        if self.max_grad_norm is not None:
            ppo_numpy.clip_grad_norm([self.critic.grad], self.max_grad_norm)
        self.critic_opt.step([self.critic.grad])

# The paper's numbers completed by CleanRL (the paper protocol's until the two references were
# measured): its std collapsed to about 0.002 with no KL stop.
PAPER_CLEANRL = dict(hidden=(32, 32), rollout_steps=2000, epochs=100, minibatch_size=2000,
                     gamma=0.99, gae_lambda=0.95, lr_actor=1e-3, lr_critic=1e-4,
                     init_log_std=-0.5, dtype="float32")
READINGS = {"spinning_up": SPINNING_UP, "ppo_pytorch": PAPER_PPO,
            "paper_cleanrl": PAPER_CLEANRL}

# name: protocol and model, and what changes (episodes, or scale times the protocol's; TaskEnv
# options env, PPO settings replaced whole by ppo_settings and entries changed by ppo, CESN
# settings cesn; config_settings applies them). Each is relative to the protocol as it stands
# when run: the log's rows say when (its "joints"; the research record, the commit).
CONFIGS = {
    "darc": dict(protocol="ours", model="darc"),
    # The CESN: its ridge and size.
    "darc_ridge0.1": dict(protocol="ours", model="darc", cesn=dict(ridge=0.1)),
    "darc_ridge0.01": dict(protocol="ours", model="darc", cesn=dict(ridge=0.01)),
    # (600 units: measured against 300, then made `ours`' own; now the same as "darc".)
    "darc_600": dict(protocol="ours", model="darc", cesn=dict(n_reservoir=600)),
    "darc_radius0.8": dict(protocol="ours", model="darc", cesn=dict(spectral_radius=0.8)),
    "darc_leak0.5": dict(protocol="ours", model="darc", cesn=dict(leak=0.5)),
    "darc_context0.6": dict(protocol="ours", model="darc", cesn=dict(context_scale=0.6)),
    # DARC's initial exploration and budget.
    "darc_std-2": dict(protocol="ours", model="darc", ppo=dict(init_log_std=-2.0)),
    "darc_std-1.5": dict(protocol="ours", model="darc", ppo=dict(init_log_std=-1.5)),
    "darc_x3": dict(protocol="ours", model="darc", scale=3),
    # On Reacher's joints: DARC's step and focus, more episodes; the torque baseline's std.
    "darc_delta0.5": dict(protocol="ours", model="darc", env=dict(delta=0.5)),
    "darc_delta0.25": dict(protocol="ours", model="darc", env=dict(delta=0.25)),
    "darc_focus0.9": dict(protocol="ours", model="darc", env=dict(focus=0.9)),
    "darc_x1.5": dict(protocol="ours", model="darc", scale=1.5),
    "ppo_std-2": dict(protocol="ours", model="ppo", ppo=dict(init_log_std=-2.0)),
    "ppo_std-3": dict(protocol="ours", model="ppo", ppo=dict(init_log_std=-3.0)),
    "ppo_std-4": dict(protocol="ours", model="ppo", ppo=dict(init_log_std=-4.0)),
    "ppo_std-5": dict(protocol="ours", model="ppo", ppo=dict(init_log_std=-5.0)),
    # The learner: an entropy bonus, wider networks, a smaller learning rate; on the obstacle
    # task at 15,000 episodes, also a larger initial std.
    "darc_ent0.003": dict(protocol="ours", model="darc", ppo=dict(ent_coef=0.003)),
    "darc_h128": dict(protocol="ours", model="darc", ppo=dict(hidden=(128, 128))),
    "darc_lr3e-4": dict(protocol="ours", model="darc", ppo=dict(lr_actor=3e-4, lr_critic=3e-4)),
    "darc_15k_ent0.003": dict(protocol="ours", model="darc", episodes=15_000,
                              ppo=dict(ent_coef=0.003)),
    "darc_15k_ent0.01": dict(protocol="ours", model="darc", episodes=15_000,
                             ppo=dict(ent_coef=0.01)),
    "darc_15k_h128": dict(protocol="ours", model="darc", episodes=15_000,
                          ppo=dict(hidden=(128, 128))),
    "darc_15k_std-1.5": dict(protocol="ours", model="darc", episodes=15_000,
                             ppo=dict(init_log_std=-1.5)),
    # The torque baseline's initial exploration in `ours` (DARC's: -1.5, -2, -3 by task).
    "ppo": dict(protocol="ours", model="ppo"),
    # The torque baseline without the time left that DARC observes (ours' before 2026-12-18).
    "ppo_no_time_left": dict(protocol="ours", model="ppo", env=dict(time_left=False)),
    "ppo_std-0.5": dict(protocol="ours", model="ppo", ppo=dict(init_log_std=-0.5)),
    "ppo_std-1": dict(protocol="ours", model="ppo", ppo=dict(init_log_std=-1.0)),
    "ppo_std-1.5": dict(protocol="ours", model="ppo", ppo=dict(init_log_std=-1.5)),
    # DARC's action as the context itself (the paper's, on the reach box) or as an offset from
    # the target, both with ours' PPO settings and uniform goals, no delta, no time left.
    "darc_context_uniform": dict(protocol="ours", model="darc", env=dict(
        action="context", delta=None, time_left=False, focus=0.0)),
    "darc_offset_uniform": dict(protocol="ours", model="darc", env=dict(
        action="offset", delta=None, time_left=False, focus=0.0)),
    # The paper's PPO read two ways ("a batch of 2000 transitions ... used to update ... over
    # 100 epochs"), completed by CleanRL (the committed mix until the references below were
    # measured): 100 full-batch steps (the protocol's then) or 100 passes of minibatches of 64.
    # At 15,000 episodes.
    "paper_darc_15k": dict(protocol="paper", model="darc", episodes=15_000,
                           ppo_settings=PAPER_CLEANRL),
    "paper_darc_15k_mb64": dict(protocol="paper", model="darc", episodes=15_000,
                                ppo_settings=PAPER_CLEANRL, ppo=dict(minibatch_size=64)),
    "paper_ppo_15k": dict(protocol="paper", model="ppo", episodes=15_000,
                          ppo_settings=PAPER_CLEANRL),
    # On Reacher's joints: the paper's reaching DARC with the slow CESNs stage 1 chose there.
    **{f"paper_darc_slow{n}": dict(protocol="paper", model="darc", cesn=dict(
        n_reservoir=n, leak=0.2, spectral_radius=0.95, ridge=1e-6)) for n in (600, 1000)},
    # The paper's PPO completed by each of its two likely references (READINGS), at
    # 64 x 64 (the references') and 32 x 32, DARC and the torque baseline, at 15,000 episodes.
    **{f"paper_{model}_15k_{ref}{tag}": dict(protocol="paper", model=model, episodes=15_000,
                                              ppo_settings=READINGS[ref], ppo=width)
       for model in ("darc", "ppo") for ref in ("spinning_up", "ppo_pytorch")
       for tag, width in (("_h64", dict(hidden=(64, 64))), ("_h32", dict(hidden=(32, 32))))},
    # The paper protocol's exploration, at the paper's episodes (the noise tube in the record):
    # PPO-PyTorch's reading from a fixed std s0 on a scaled schedule (protocols.scaled_std), with
    # its tanh on the mean or without; Spinning Up's reading at the paper's 32 x 32, its log
    # std learned from log s0, without a tanh or with.
    **{f"paper_darc_ppt_std{s0}{tag}": dict(protocol="paper", model="darc", scaled_std=s0,
                                             ppo=dict(tanh_mean=tanh))
       for s0 in (0.6, 0.3, 0.1, 0.05) for tag, tanh in (("", True), ("_notanh", False))},
    **{f"paper_darc_spu_std{s0}{tag}": dict(
        protocol="paper", model="darc", ppo_settings=SPINNING_UP,
        ppo=dict(hidden=(32, 32), init_log_std=round(float(np.log(s0)), 4), tanh_mean=tanh))
       for s0 in (0.6, 0.3, 0.1, 0.05) for tag, tanh in (("", False), ("_tanh", True))},
}


def config_settings(config, spec):
    """A config's model settings, as reproduce.run_model takes them: the protocol's entry for
    the model (spec: reproduce.run_settings' copy), its PPO settings replaced whole by the
    config's ppo_settings if it has them, then the entries of ppo and env changed, and the
    config's episodes (or scale times the protocol's)."""
    settings = spec[config["model"]]
    ppo_kw = config["ppo_settings"] if "ppo_settings" in config else settings.get("ppo_kw", {})
    settings["ppo_kw"] = {**ppo_kw, **config.get("ppo", {})}
    settings["env_kw"] = {**settings.get("env_kw", {}), **config.get("env", {})}
    settings["episodes"] = (config.get("episodes")
                            or int(config.get("scale", 1) * settings["episodes"]))
    return settings


def job(task, name, seed):
    c = CONFIGS[name]
    spec = reproduce.run_settings(c["protocol"], task)
    # DARC's CESN: the protocol's for the task, with the config's changes (the torque
    # baseline has none).
    cesn = (darc.fit_task_cesn(task, seed, **{**spec["cesn"], **c.get("cesn", {})})
            if c["model"] == "darc" else None)
    settings = config_settings(c, spec)
    if "scaled_std" in c:
        decisions = settings["episodes"] * darc.TASKS[task]["steps"] // darc.TASKS[task]["k"]
        settings["ppo_kw"].update(scaled_std(c["scaled_std"], decisions))
    sets = darc.target_sets(task)
    learner = SpinningUpPPO if "target_kl" in settings["ppo_kw"] else ppo_numpy.PPO
    with tempfile.TemporaryDirectory() as keep:    # the trained agent, for its saturation
        run = reproduce.run_model(task, darc.task_spec(task), c["model"], seed, cesn, sets,
                                  settings, save_dir=keep, learner=learner)
        model = darc.load_model(os.path.join(keep, f"{task}_{c['model']}_seed{seed}.npz"))
    s = reproduce.summarize(darc.task_spec(task), [run])[c["model"]]
    # "episodes": the budget asked for, as the log's rows have it (PPO trains whole updates).
    out = {"task": task, "config": name, "seed": seed, "joints": JOINTS,
           "episodes": settings["episodes"],
           "seconds": round(run["seconds"], 1), "test_collision_steps": s["collision_steps"],
           "final_std": run["history"]["std"][-1],
           "max_approx_kl": max(run["history"]["approx_kl"]), "curve": run["curve"],
           "std_curve": run["history"]["std"][::max(1, len(run["history"]["std"]) // 10)],
           "saturation": saturation(model, sets["test"])}
    if darc.kind(darc.task_spec(task)) == "tracking":   # the mean error, before and after 30 steps
        e = darc.radial_errors(run["test"]["paths"], task)[0]
        return {**out, "test": s["tracking_error_mean"], "heldout": None,
                "first30": float(e[:30].mean()), "after30": float(e[30:].mean())}
    return {**out, "test": s["success"], "heldout": s["heldout_success"],
            "heldout_collision_steps": s["heldout_collision_steps"]}


def saturation(model, goals):
    """The share of the mean action's components beyond 0.95 over the test episodes: at the
    box's edge the clipping absorbs the exploration noise."""
    seen = []

    def policy(obs):
        seen.append(model.act(obs))
        return seen[-1]
    darc.evaluate(policy, model.task, goals, cesn=model.cesn, env_kw=model.options)
    return round(float(np.mean(np.abs(np.concatenate(seen)) > 0.95)), 4)


def run_job(args):     # imap_unordered passes one argument
    return job(*args)


def run_logged(run_job, jobs, log):
    """Run the jobs two at a time, appending each one's result to the JSON-lines log as it
    ends; return every row of the log."""
    with reproduce.worker_pool(2) as pool:
        for out in pool.imap_unordered(run_job, jobs):
            with open(log, "a") as f:
                f.write(json.dumps(out) + "\n")
    with open(log) as f:
        return [json.loads(line) for line in f]


def final_std(rows):
    """' 0.55, 0.55 |': the runs' final policy std, or '' for runs that did not log it."""
    if "final_std" not in rows[0]:
        return ""
    return " " + ", ".join(f"{r['final_std']:.3g}" for r in rows) + " |"


def table(task, rows, names):
    """One markdown row per config: seeds, episodes, test and held-out, collision steps, s/run,
    and, where logged, the policies' final std (each seed's)."""
    out = []
    for name in names:
        mine = [r for r in rows if r["config"] == name and r["task"] == task
                and r.get("joints", "light") == JOINTS]
        if not mine:
            continue
        if darc.kind(darc.task_spec(task)) == "tracking":
            mm = lambda key: np.mean([r[key] for r in mine]) * 1000
            score = (f"{mm('test'):.2f} mm | first 30 steps {mm('first30'):.1f} mm, after "
                     f"{mm('after30'):.2f} mm" if "first30" in mine[0] else f"{mm('test'):.2f} mm | -")
        else:
            score = (f"{sum(r['test'] for r in mine)}/{64 * len(mine)} | "
                     f"{sum(r['heldout'] for r in mine)}/{64 * len(mine)}")
        out.append(f"| {task} | {name} | {len(mine)} | {mine[0]['episodes']} | {score} | "
                   f"{sum(r['test_collision_steps'] for r in mine)} | "
                   f"{np.mean([r['seconds'] for r in mine]):.0f} |" + final_std(mine))
    return "\n".join(out)


def sweep_main(description, tasks, configs, run_job, table):
    """The sweeps' command line, TASK LOG CONFIG [CONFIG ...] [--seeds N] (this script's and
    sweep_stage1.py's): every config with seeds 0 to N - 1, run by run_logged, then the log's
    table of those configs."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("task", choices=tasks)
    parser.add_argument("log")
    parser.add_argument("configs", nargs="+", choices=tuple(configs))
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args()
    jobs = [(args.task, name, s) for name in args.configs for s in range(args.seeds)]
    print(table(args.task, run_logged(run_job, jobs, args.log), args.configs))


if __name__ == "__main__":
    sweep_main(__doc__.splitlines()[0], tuple(darc.TASKS), CONFIGS, run_job, table)
