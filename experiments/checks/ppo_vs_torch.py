"""ppo_numpy.PPO judged by its two references' own code, in float64 and PyTorch.

ppo_numpy has two readings of PPO (its module docstring): CleanRL's and PPO-PyTorch's. This check
runs each reference's code, not a torch copy of ppo_numpy, on the same data as ppo_numpy:

1. CleanRL 1.2.0, cleanrl/ppo_continuous_action.py read out of its wheel (a zip; the package is
   not imported: its metadata asks Python < 3.11). Its `layer_init`, `Agent` and optimizer line,
   and its update block (from "# bootstrap value if not done" to the end of the epoch loop) are
   cut out of the file's text and exec'd as written, in a namespace that holds what they read
   (args, envs, the rollout's tensors, device). The Agent gets ppo_numpy's initial weights, the
   same rollout, and ppo_numpy's own minibatch orders (the namespace's np.random.shuffle writes
   ppo_numpy's permutation of each epoch into b_inds). Every parameter after one update, the
   value clip on and off (args.clip_vloss, PPO(clip_vloss=...)): within 1e-10.
2. PPO-PyTorch (nikhilbarhate99/PPO-PyTorch, not packaged), PPO.py at commit 728cce8, the
   repository's newest (PPO.py last changed in 44813ab): its ActorCritic (continuous branch),
   PPO.__init__, select_action and update transcribed below statement for statement, each with
   the line it comes from. One update of K = 80 full-batch epochs: within 1e-10.
3. learn() as a whole, on a small env of this file's own (PointMass: 5 observations, 2 actions,
   terminations and truncations, deterministic given a seed), against what the references do
   with the same transitions:
   - the observation and reward statistics against Gymnasium's NormalizeObservation,
     NormalizeReward(gamma) and TransformReward(clip +-10), in CleanRL's make_env chain (exec'd
     from the wheel too), fed ppo_numpy's stream: within 1e-10;
   - GAE against CleanRL's bootstrap block on learn's own rollouts (truncations as CleanRL takes
     them): within 1e-10;
   - the std schedule against PPO-PyTorch's training loop (train.py, transcribed with its lines)
     vs std_decay=(step, every, floor): equal where `every` is a multiple of the rollout;
   - the annealed learning rate against CleanRL's annealing lines (exec'd): within 1e-10.
   Where ppo_numpy differs on purpose the difference is measured and printed, not asserted: one
   set of statistics over all envs (CleanRL's wrappers keep one per env), the final observation
   of an episode left out of them, the running return restarted at every episode end, V(final
   obs) bootstrapped at a truncation, and the std lowered between rollouts only.
Each check prints its figures and records its bound; the script ends with a summary table and
fails (AssertionError) if any bound is passed. Why: test_darc.py checks ppo_numpy's hand-written
gradients, not that its update, targets and schedules are the references'.

It runs in a side venv, never in the tests or CI (the project never imports torch or gymnasium).
From the project's folder:

    d=/tmp/torch-venv; python -m venv $d
    $d/bin/pip install torch==2.13.0 gymnasium==0.29.1 -r requirements.txt
    $d/bin/pip download --no-deps --ignore-requires-python cleanrl==1.2.0 -d /tmp/cleanrl-wheel
    nice -n 10 $d/bin/python -m experiments.checks.ppo_vs_torch \\
        --cleanrl-wheel /tmp/cleanrl-wheel/cleanrl-1.2.0-*.whl

(torch==2.13.0: the CPU build, 2.13.0+cpu, where pip finds one; PyPI's Linux wheel is the CUDA
one, gigabytes.) Gymnasium 0.29.1: CleanRL 1.2.0 was written for gymnasium 0.28.1 (its wheel
asks gymnasium >= 0.28.1); 0.29.1, the last 0.x, is the newest under which its make_env runs as
written: from 1.0 on TransformObservation needs an observation_space argument (make_env's call
raises a TypeError) and NormalizeObservation returns float32 observations, which would end the
1e-10 comparison of the normalised observations. 0.29.1 has every wrapper CleanRL's file uses
(FlattenObservation, RecordEpisodeStatistics, ClipAction, NormalizeObservation,
TransformObservation, NormalizeReward, TransformReward) with 0.28.1's behaviour.

--cleanrl-current FILE (optional): a copy of CleanRL's current ppo_continuous_action.py, e.g.
`git -C CLEANRL_CLONE show fe8d8a0:cleanrl/ppo_continuous_action.py > FILE`; the script then
prints how its pieces differ from 1.2.0's and runs check 1 with its pieces too.

CleanRL 1.2.0's file against the current one (vwxyzjn/cleanrl at fe8d8a0, 2026-04-20; the file
last changed in 35896b1, "Refactor to use tyro (#424)", 2023-11-27): 1.2.0's is the blob of
commit 7104666 (2023-05-15). Agent and layer_init are the same; the update block is the same
except that the target_kl test `if args.target_kl is not None: if approx_kl > args.target_kl:
break` became one `if ... and ...:`; the annealing lines read `update` and `num_updates` in 1.2.0,
`iteration` and `args.num_iterations` now (the same arithmetic); make_env's wrapper chain is the
same (RecordVideo, env 0's only, now wraps the env straight after gym.make, and only env 0 is
made with render_mode "rgb_array"); the rest is tyro's Args dataclass in place of argparse (the
same defaults), `global_step += args.num_envs`, the final_info printing, and a new
save/evaluate/upload block after training.

Measured (24 s on one thread of a 2-core AMD EPYC, both CleanRL files; torch 2.13.0+cpu,
gymnasium 0.29.1, numpy 2.4.6), the largest differences:
1. CleanRL 1.2.0, 256 transitions, 10 epochs of 4 minibatches (the ratio clip binding at 8.4 %
   of the samples; parameters moved by up to 1.2e-2), clip_vloss on / off: actor 1.1e-16 /
   5.6e-17, log std 5.6e-17 / 0, critic 1.1e-16 / 5.6e-17, the GAE before it 1.8e-15. By the
   end V had moved past the value clip at 10.5 % of the samples with clip_vloss, 57.8 % without;
   the clip moves ppo_numpy's critic by up to 7.1e-3. The current file's pieces: the same.
2. PPO-PyTorch, 256 steps, K = 80 (30.1 % of the samples outside the ratio clip at the end,
   parameters moved by up to 9.6e-2): actor 2.2e-16, critic 1.6e-15.
3. learn() on PointMass, one env (400 steps, 10 updates, 27 episode ends, 3 of them
   truncations). Fed ppo_numpy's stream, Gymnasium's normalised observations, their mean, var
   and count, the scaled rewards (one clipped at 10) and the return's var: 0 (bit for bit).
   The recorded transitions as CleanRL feeds them: normalised observations 0.28 apart (mean
   0.031; its statistics hold each episode's final observation), scaled rewards 0.081 (mean
   0.017; its running return). Three envs: 2.9 (mean 0.23) and 6.6 (mean 0.06: at the first
   step one env's return alone has a variance near 0; 0.3 after the first rollout), the
   observation mean 0.15 from an env's own at the end.
   GAE, 3 envs x 10 rollouts: CleanRL's block is ppo_numpy's with truncations as terminations
   (0); the 9 truncations that ppo_numpy bootstraps with V(final obs) move advantages by 0.96.
   std schedule, rollouts of 100 steps, 0.6 lowered by 0.05 to 0.1: every 100 and every 200
   steps each step's std the same (5.6e-17: ppo_numpy keeps log std); every 150, 250 of 1,500
   steps drawn with another std (by 0.05), and 5 of PPO-PyTorch's 15 rollouts mix two stds.
   Annealed rate: both of ppo_numpy's rates are CleanRL's lrnow at each of 10 updates (0).
   Against mutated copies of ppo_numpy (experiments/checks/mutation_check.py's: the value loss
   not clipped, PPO-PyTorch's A from each epoch's critic, reward scaling skipped, RunningMeanStd
   frozen, GAE's lambda ignored, Adam's bias correction removed, the entropy's sign flipped),
   each is caught: some bounded figure becomes 1e-5 or more.

Where the references' code still differs from ppo_numpy's reading (besides the measured ones):
CleanRL: one Adam over both networks at one rate (ppo_numpy's two are the same at equal rates);
target_kl stops the whole update after an epoch whose last minibatch's approx KL passes it
(ppo_numpy has none: the check runs target_kl None); float32, orders from np.random.shuffle,
torch's orthogonal init (other draws, same laws); ClipAction clips to the action space,
ppo_numpy to [-1, 1]. PPO-PyTorch: one env; its return restarts at `done`, which train.py's
max_ep_len cap does not set; PyTorch's default Linear init, not orthogonal with zero biases;
float32 states and returns (float64 here, lines 179 and 211 below); log-probabilities by
MultivariateNormal (the same to 1e-16 here)."""
import argparse
import ast
import difflib
import glob
import textwrap
import time
import types
import zipfile

# First: reproduce sets the numeric pins before NumPy (and PyTorch) load.
from experiments.runner import reproduce  # noqa: F401

import gymnasium as gym
import numpy as np
import torch
from torch import nn, optim
from torch.distributions import MultivariateNormal, Normal

import ppo_numpy

TOLERANCE = 1e-10
RESULTS = []      # (check, figure, bound or None): the summary table's rows


def record(check, figure, bound=TOLERANCE, note=""):
    """Print one figure and keep it for the summary; bound None: measured, not asserted."""
    verdict = "measured" if bound is None else ("ok" if figure <= bound else "ABOVE BOUND")
    print(f"  {check}: {figure:.3g}{' ' + note if note else ''}  [{verdict}]", flush=True)
    RESULTS.append((check, figure, bound))


# ---------------------------------------------------------------------------------------
# Reading CleanRL's file: its pieces found by ast, run by exec
# ---------------------------------------------------------------------------------------
CLEANRL_FILE = "cleanrl/ppo_continuous_action.py"


def read_wheel(pattern):
    """The text of ppo_continuous_action.py inside CleanRL's wheel (a wheel is a zip file)."""
    paths = glob.glob(pattern)
    if len(paths) != 1:
        raise SystemExit(f"--cleanrl-wheel {pattern!r} matches {len(paths)} files, not one")
    with zipfile.ZipFile(paths[0]) as wheel:
        return wheel.read(CLEANRL_FILE).decode()


def cleanrl_pieces(source):
    """The pieces of CleanRL's file this check runs, as {name: (first line, last line, text)}:
    layer_init, Agent, make_env, the optimizer line, the annealing `if`, the update block (from
    its comment "# bootstrap value if not done" to the end of the epoch loop) and, alone, its
    first statement, the GAE. Found by the syntax tree, so a reformatted file still parses."""
    tree, lines = ast.parse(source), source.splitlines()
    text = lambda first, last: (first, last, textwrap.dedent("\n".join(lines[first - 1:last])))
    node = lambda n: text(n.lineno, n.end_lineno)
    defs = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    main = tree.body[-1]                                 # if __name__ == "__main__":
    loop = [n for n in main.body if isinstance(n, ast.For)][-1]    # over the iterations
    optimizer = next(n for n in main.body if isinstance(n, ast.Assign)
                     and getattr(n.targets[0], "id", "") == "optimizer")
    anneal = next(n for n in loop.body if isinstance(n, ast.If))    # if args.anneal_lr:
    start = next(i for i, line in enumerate(lines, 1) if "# bootstrap value if not done" in line)
    gae = next(n for n in loop.body if isinstance(n, ast.With) and n.lineno > start)
    epochs = next(n for n in loop.body if isinstance(n, ast.For)
                  and getattr(n.target, "id", "") == "epoch")
    return {"layer_init": node(defs["layer_init"]), "Agent": node(defs["Agent"]),
            "make_env": node(defs["make_env"]), "optimizer": node(optimizer),
            "annealing": node(anneal), "update": text(start, epochs.end_lineno),
            "gae": node(gae), "iteration_name": loop.target.id}


def cleanrl_agent(pieces, obs_dim, act_dim):
    """CleanRL's Agent class as its file defines it, and the environments' shapes it reads."""
    ns = {"np": np, "torch": torch, "nn": nn, "Normal": Normal}
    exec(pieces["layer_init"][2] + "\n\n" + pieces["Agent"][2], ns)
    envs = types.SimpleNamespace(single_observation_space=types.SimpleNamespace(shape=(obs_dim,)),
                                 single_action_space=types.SimpleNamespace(shape=(act_dim,)))
    return ns["Agent"](envs), envs


class NumpyShuffledAs:
    """numpy, except that np.random.shuffle(x) writes the next of the given orders into x:
    CleanRL's update block shuffles b_inds with it once per epoch, and so takes ppo_numpy's."""

    def __init__(self, orders):
        self.orders = iter(orders)
        self.random = types.SimpleNamespace(shuffle=self.shuffle)

    def shuffle(self, x):
        x[:] = next(self.orders)

    def __getattr__(self, name):
        return getattr(np, name)


class RecordingRng:
    """ppo_numpy's sampler, keeping a copy of every permutation drawn from it (update's
    minibatch orders), so that CleanRL's update can be handed the same ones."""

    def __init__(self, rng):
        self.rng, self.drawn = rng, []

    def permutation(self, n):
        order = self.rng.permutation(n)
        self.drawn.append(order.copy())
        return order

    def __getattr__(self, name):
        return getattr(self.rng, name)


# ppo_numpy's MLP computes x @ W + b with W of shape (fan_in, fan_out), all layers in one flat
# vector `params` (each W row-major, then its b); a torch Linear's weight is W's transpose.
def linears(seq):
    return [m for m in seq if isinstance(m, nn.Linear)]


def load_mlp(seq, mlp):
    with torch.no_grad():
        for lin, W, b in zip(linears(seq), mlp.W, mlp.b):
            lin.weight.copy_(torch.from_numpy(W.T))
            lin.bias.copy_(torch.from_numpy(b))


def flat_params(seq):
    return np.concatenate([np.concatenate([lin.weight.detach().numpy().T.ravel(),
                                           lin.bias.detach().numpy()]) for lin in linears(seq)])


def numpy_logp(agent, x, act):
    """log pi(act | x) under ppo_numpy's policy: the diagonal Gaussian's density (learn()
    computes the same from its draws, z being the draw's standard normal)."""
    z = (act - agent.mean(x)[0]) / np.exp(agent.log_std)
    return (-0.5 * np.sum(z ** 2, axis=1) - np.sum(agent.log_std)
            - 0.5 * agent.act_dim * ppo_numpy.LOG_2PI)


# ---------------------------------------------------------------------------------------
# 1. CleanRL's update, as its file writes it
# ---------------------------------------------------------------------------------------
T, N, OBS, ACT = 32, 8, 5, 3      # a rollout of 256 transitions: 32 steps of 8 envs


def cleanrl_args(clip_vloss):
    """CleanRL's args for the check (its defaults but for the rollout's size, an entropy bonus
    so that its gradient is checked, and clip_vloss as given)."""
    return types.SimpleNamespace(
        num_envs=N, num_steps=T, batch_size=T * N, num_minibatches=4, minibatch_size=T * N // 4,
        update_epochs=10, learning_rate=3e-4, anneal_lr=True, gamma=0.99, gae_lambda=0.95,
        norm_adv=True, clip_coef=0.2, clip_vloss=clip_vloss, ent_coef=0.01, vf_coef=0.5,
        max_grad_norm=0.5, target_kl=None)


def ppo_numpy_for(args, **more):
    """ppo_numpy's reading of CleanRL's args (adam_eps 1e-5: CleanRL's optimizer line)."""
    return dict(rollout_steps=args.num_envs * args.num_steps, epochs=args.update_epochs,
                minibatch_size=args.minibatch_size, gamma=args.gamma,
                gae_lambda=args.gae_lambda, clip=args.clip_coef, clip_vloss=args.clip_vloss,
                ent_coef=args.ent_coef, vf_coef=args.vf_coef, lr_actor=args.learning_rate,
                lr_critic=args.learning_rate, anneal_lr=args.anneal_lr,
                max_grad_norm=args.max_grad_norm, adam_eps=1e-5, returns="gae", **more)


def cleanrl_update(pieces, clip_vloss, seed=0):
    """One update of ppo_numpy and one of CleanRL's update block, from the same weights and
    rollout; returns the largest differences and the parameters after ppo_numpy's update."""
    args = cleanrl_args(clip_vloss)
    agent = ppo_numpy.PPO(OBS, ACT, seed=seed, init_log_std=-0.5, dtype="float64",
                          **ppo_numpy_for(args))
    net, envs = cleanrl_agent(pieces, OBS, ACT)
    load_mlp(net.critic, agent.critic)
    load_mlp(net.actor_mean, agent.actor)
    with torch.no_grad():
        net.actor_logstd[0] = torch.from_numpy(agent.log_std)
    before = [agent.actor.params.copy(), agent.critic.params.copy()]

    # The rollout: what the envs return (normalised observations, one more step whose value
    # bootstraps the last; rewards; episode ends, terminations only, where both readings agree),
    # the actions drawn by CleanRL's Agent as its rollout loop draws them.
    rng = np.random.default_rng(seed)
    all_obs = rng.standard_normal((T + 1, N, OBS))
    rew = 2.0 * rng.standard_normal((T, N))
    end = (rng.random((T, N)) < 0.1).astype(float)
    torch.manual_seed(seed)
    actions, logprobs, values = torch.zeros((T, N, ACT)), torch.zeros((T, N)), torch.zeros((T, N))
    with torch.no_grad():
        for t in range(T):
            action, logprob, _, value = net.get_action_and_value(torch.from_numpy(all_obs[t]))
            actions[t], logprobs[t], values[t] = action, logprob, value.flatten()

    # ppo_numpy: its own log-probabilities, values and GAE of that rollout, then its update,
    # with its sampler recording the permutations the update draws.
    x, act = all_obs[:T].reshape(-1, OBS), actions.numpy().reshape(-1, ACT)
    v = agent.critic.forward(all_obs.reshape(-1, OBS))[0][:, 0].reshape(T + 1, N)
    next_val = np.where(end > 0, 0.0, v[1:])         # a termination's next value is 0
    adv, ret = agent.targets(rew, v[:T], next_val, end)
    agent.rng = recorder = RecordingRng(agent.rng)
    agent.update(x, act, numpy_logp(agent, x, act), adv.ravel(), ret.ravel(), v[:T].ravel())
    agent.rng = recorder.rng
    assert len(recorder.drawn) == args.update_epochs, "ppo_numpy drew no order per epoch"

    # CleanRL: its update block exec'd in a namespace holding what it reads. Its dones[t] says
    # that obs[t] starts an episode (the previous step ended one): end shifted by one step.
    dones = torch.zeros((T, N))
    dones[1:] = torch.from_numpy(end[:-1])
    ns = {"torch": torch, "nn": nn, "np": NumpyShuffledAs(recorder.drawn), "optim": optim,
          "args": args, "envs": envs, "agent": net, "device": torch.device("cpu"),
          "obs": torch.from_numpy(all_obs[:T]), "actions": actions, "logprobs": logprobs,
          "rewards": torch.from_numpy(rew), "dones": dones, "values": values,
          "next_obs": torch.from_numpy(all_obs[T]), "next_done": torch.from_numpy(end[-1])}
    exec(pieces["optimizer"][2], ns)     # optim.Adam(agent.parameters(), lr=..., eps=1e-5)
    exec(pieces["update"][2], ns)
    assert next(ns["np"].orders, None) is None, "CleanRL's update shuffled fewer times"

    with torch.no_grad():
        moved_v = (net.critic(torch.from_numpy(x)).view(-1) - values.view(-1)).abs().numpy()
    diffs = {"actor": np.abs(agent.actor.params - flat_params(net.actor_mean)).max(),
             "log std": np.abs(agent.log_std - net.actor_logstd.detach().numpy()[0]).max(),
             "critic": np.abs(agent.critic.params - flat_params(net.critic)).max(),
             "GAE": np.abs(adv.ravel() - ns["advantages"].numpy().ravel()).max()}
    moved = max(np.abs(agent.actor.params - before[0]).max(),
                np.abs(agent.critic.params - before[1]).max())
    print(f"  clip_vloss {clip_vloss}: the ratio clip bound {np.mean(ns['clipfracs']):.1%} of "
          f"the samples, V moved past the value clip at {np.mean(moved_v > args.clip_coef):.1%}"
          f" by the end; parameters moved by up to {moved:.2e}")
    return diffs, agent.critic.params.copy()


def check_cleanrl(pieces, label):
    print(f"\n1. CleanRL {label}: one update (256 transitions, 10 epochs of 4 minibatches)")
    critics = {}
    for clip_vloss in (True, False):
        diffs, critics[clip_vloss] = cleanrl_update(pieces, clip_vloss)
        for part, d in diffs.items():
            record(f"CleanRL {label} clip_vloss={clip_vloss}: max |ppo_numpy - CleanRL| {part}",
                   d)
    print(f"  (the value clip moves ppo_numpy's critic by up to "
          f"{np.abs(critics[True] - critics[False]).max():.2e}: the check sees it)")


def compare_cleanrl_files(old, new):
    """Where the pieces this check runs differ between CleanRL 1.2.0's file and the current."""
    print("\nCleanRL 1.2.0's pieces against the current file's:")
    for name in ("layer_init", "Agent", "make_env", "optimizer", "annealing", "update"):
        (a0, a1, a), (b0, b1, b) = old[name], new[name]
        diff = [d for d in difflib.unified_diff(a.splitlines(), b.splitlines(), lineterm="",
                                                n=0) if not d.startswith(("---", "+++", "@@"))]
        print(f"  {name} (lines {a0}-{a1} / {b0}-{b1}): " + ("the same" if not diff else
              "differs:\n" + "\n".join("      " + d for d in diff)))
    print(f"  the iteration loop's variable: {old['iteration_name']} / {new['iteration_name']}")


# ---------------------------------------------------------------------------------------
# 2. PPO-PyTorch's PPO.py at commit 728cce8, statement for statement (the continuous-action
#    branch; the discrete branch and the prints left out). "L204" is PPO.py's line 204 there.
# ---------------------------------------------------------------------------------------
device = torch.device('cpu')                                                        # L9


class RolloutBuffer:
    def __init__(self):
        self.actions = []                                                           # L22
        self.states = []                                                            # L23
        self.logprobs = []                                                          # L24
        self.rewards = []                                                           # L25
        self.state_values = []                                                      # L26
        self.is_terminals = []                                                      # L27

    def clear(self):
        del self.actions[:]                                                         # L30
        del self.states[:]                                                          # L31
        del self.logprobs[:]                                                        # L32
        del self.rewards[:]                                                         # L33
        del self.state_values[:]                                                    # L34
        del self.is_terminals[:]                                                    # L35


class ActorCritic(nn.Module):
    def __init__(self, state_dim, action_dim, action_std_init):                     # L39
        super(ActorCritic, self).__init__()                                         # L40
        self.action_dim = action_dim                                                # L45
        self.action_var = torch.full((action_dim,),
                                     action_std_init * action_std_init).to(device)  # L46
        self.actor = nn.Sequential(                                                 # L49
            nn.Linear(state_dim, 64),                                               # L50
            nn.Tanh(),                                                              # L51
            nn.Linear(64, 64),                                                      # L52
            nn.Tanh(),                                                              # L53
            nn.Linear(64, action_dim),                                              # L54
            nn.Tanh()                                                               # L55
        )
        self.critic = nn.Sequential(                                                # L67
            nn.Linear(state_dim, 64),                                               # L68
            nn.Tanh(),                                                              # L69
            nn.Linear(64, 64),                                                      # L70
            nn.Tanh(),                                                              # L71
            nn.Linear(64, 1)                                                        # L72
        )

    def set_action_std(self, new_action_std):
        self.action_var = torch.full((self.action_dim,),
                                     new_action_std * new_action_std).to(device)    # L77

    def act(self, state):
        action_mean = self.actor(state)                                             # L89
        cov_mat = torch.diag(self.action_var).unsqueeze(dim=0)                      # L90
        dist = MultivariateNormal(action_mean, cov_mat)                             # L91
        action = dist.sample()                                                      # L96
        action_logprob = dist.log_prob(action)                                      # L97
        state_val = self.critic(state)                                              # L98
        return action.detach(), action_logprob.detach(), state_val.detach()         # L100

    def evaluate(self, state, action):
        action_mean = self.actor(state)                                             # L105
        action_var = self.action_var.expand_as(action_mean)                         # L107
        cov_mat = torch.diag_embed(action_var).to(device)                           # L108
        dist = MultivariateNormal(action_mean, cov_mat)                             # L109
        if self.action_dim == 1:                                                    # L112
            action = action.reshape(-1, self.action_dim)                            # L113
        action_logprobs = dist.log_prob(action)                                     # L117
        dist_entropy = dist.entropy()                                               # L118
        state_values = self.critic(state)                                           # L119
        return action_logprobs, state_values, dist_entropy                          # L121


class PPO:
    def __init__(self, state_dim, action_dim, lr_actor, lr_critic, gamma, K_epochs, eps_clip,
                 action_std_init=0.6):                                              # L125
        self.action_std = action_std_init                                           # L130
        self.gamma = gamma                                                          # L132
        self.eps_clip = eps_clip                                                    # L133
        self.K_epochs = K_epochs                                                    # L134
        self.buffer = RolloutBuffer()                                               # L136
        self.policy = ActorCritic(state_dim, action_dim, action_std_init).to(device)  # L138
        self.optimizer = torch.optim.Adam([                                         # L139
            {'params': self.policy.actor.parameters(), 'lr': lr_actor},             # L140
            {'params': self.policy.critic.parameters(), 'lr': lr_critic}            # L141
        ])
        self.policy_old = ActorCritic(state_dim, action_dim, action_std_init).to(device)  # L144
        self.policy_old.load_state_dict(self.policy.state_dict())                   # L145
        self.MseLoss = nn.MSELoss()                                                 # L147

    def set_action_std(self, new_action_std):
        self.action_std = new_action_std                                            # L151
        self.policy.set_action_std(new_action_std)                                  # L152
        self.policy_old.set_action_std(new_action_std)                              # L153

    def decay_action_std(self, action_std_decay_rate, min_action_std):
        self.action_std = self.action_std - action_std_decay_rate                   # L162
        self.action_std = round(self.action_std, 4)                                 # L163
        if (self.action_std <= min_action_std):                                     # L164
            self.action_std = min_action_std                                        # L165
        self.set_action_std(self.action_std)                                        # L169

    def select_action(self, state):
        with torch.no_grad():                                                       # L178
            # L179 reads torch.FloatTensor(state): float32; this check keeps float64
            state = torch.as_tensor(state, dtype=torch.float64).to(device)          # L179
            action, action_logprob, state_val = self.policy_old.act(state)          # L180
        self.buffer.states.append(state)                                            # L182
        self.buffer.actions.append(action)                                          # L183
        self.buffer.logprobs.append(action_logprob)                                 # L184
        self.buffer.state_values.append(state_val)                                  # L185
        return action.detach().cpu().numpy().flatten()                              # L187

    def update(self):
        # Monte Carlo estimate of returns
        rewards = []                                                                # L202
        discounted_reward = 0                                                       # L203
        for reward, is_terminal in zip(reversed(self.buffer.rewards),
                                       reversed(self.buffer.is_terminals)):         # L204
            if is_terminal:                                                         # L205
                discounted_reward = 0                                               # L206
            discounted_reward = reward + (self.gamma * discounted_reward)           # L207
            rewards.insert(0, discounted_reward)                                    # L208
        # Normalizing the rewards (L211 reads dtype=torch.float32; float64 here)
        rewards = torch.tensor(rewards, dtype=torch.float64).to(device)             # L211
        rewards = (rewards - rewards.mean()) / (rewards.std() + 1e-7)               # L212
        # convert list to tensor
        old_states = torch.squeeze(torch.stack(self.buffer.states, dim=0)).detach().to(
            device)                                                                 # L215
        old_actions = torch.squeeze(torch.stack(self.buffer.actions, dim=0)).detach().to(
            device)                                                                 # L216
        old_logprobs = torch.squeeze(torch.stack(self.buffer.logprobs, dim=0)).detach().to(
            device)                                                                 # L217
        old_state_values = torch.squeeze(
            torch.stack(self.buffer.state_values, dim=0)).detach().to(device)       # L218
        # calculate advantages
        advantages = rewards.detach() - old_state_values.detach()                   # L221
        # Optimize policy for K epochs
        for _ in range(self.K_epochs):                                              # L224
            # Evaluating old actions and values
            logprobs, state_values, dist_entropy = self.policy.evaluate(
                old_states, old_actions)                                            # L227
            # match state_values tensor dimensions with rewards tensor
            state_values = torch.squeeze(state_values)                              # L230
            # Finding the ratio (pi_theta / pi_theta__old)
            ratios = torch.exp(logprobs - old_logprobs.detach())                    # L233
            # Finding Surrogate Loss
            surr1 = ratios * advantages                                             # L236
            surr2 = torch.clamp(ratios, 1-self.eps_clip, 1+self.eps_clip) * advantages  # L237
            # final loss of clipped objective PPO
            loss = (-torch.min(surr1, surr2) + 0.5 * self.MseLoss(state_values, rewards)
                    - 0.01 * dist_entropy)                                          # L240
            # take gradient step
            self.optimizer.zero_grad()                                              # L243
            loss.mean().backward()                                                  # L244
            self.optimizer.step()                                                   # L245
        # Copy new weights into old policy
        self.policy_old.load_state_dict(self.policy.state_dict())                   # L248
        # clear buffer
        self.buffer.clear()                                                         # L251

# (end of the transcription of PPO.py)


# PPO-PyTorch in ppo_numpy's words (ppo_numpy's docstring; protocols.PAPER_PPO less the paper's
# own numbers): train.py's settings (lines 30-46: K_epochs, eps_clip, gamma, the two rates,
# action_std), PPO.py's loss constants (line 240: 0.5 MSE is vf_coef 1 of ppo_numpy's 0.5-scaled
# value loss; 0.01 entropy) and torch's Adam; rollout_steps = minibatch_size = update_timestep.
PPO_PYTORCH = dict(hidden=(64, 64), epochs=80, gamma=0.99, clip=0.2, lr_actor=3e-4,
                   lr_critic=1e-3, ent_coef=0.01, vf_coef=1.0, clip_vloss=False,
                   anneal_lr=False, max_grad_norm=None, adam_eps=1e-8, normalize_obs=False,
                   scale_rewards=False, returns="normalized_mc", fixed_std=0.6, tanh_mean=True,
                   dtype="float64")


def ppo_pytorch_agent(agent):
    """PPO-PyTorch's PPO with ppo_numpy's agent's weights (policy and policy_old) and std."""
    ref = PPO(agent.obs_dim, agent.act_dim, agent.lr_actor, agent.lr_critic, agent.gamma,
              agent.epochs, agent.clip, action_std_init=agent.fixed_std)
    load_mlp(ref.policy.actor, agent.actor)
    load_mlp(ref.policy.critic, agent.critic)
    ref.policy_old.load_state_dict(ref.policy.state_dict())
    return ref


def check_ppo_pytorch(steps=256, seed=0):
    print(f"\n2. PPO-PyTorch (PPO.py at 728cce8): one update ({steps} steps of one env, "
          f"K = 80 full-batch epochs)")
    agent = ppo_numpy.PPO(OBS, ACT, seed=seed, rollout_steps=steps, minibatch_size=steps,
                          **PPO_PYTORCH)
    ref = ppo_pytorch_agent(agent)
    before = [agent.actor.params.copy(), agent.critic.params.copy()]
    # The rollout, as train.py's loop fills the buffer (lines 176-181): PPO-PyTorch's own
    # select_action draws each action; the states, rewards and dones are made up (normalised).
    rng = np.random.default_rng(seed)
    states, rew = rng.standard_normal((steps, OBS)), rng.standard_normal(steps)
    done = rng.random(steps) < 0.05
    torch.manual_seed(seed)
    act = np.array([ref.select_action(s) for s in states])
    ref.buffer.rewards.extend(float(r) for r in rew)
    ref.buffer.is_terminals.extend(bool(d) for d in done)
    old_logprobs = torch.cat(ref.buffer.logprobs).numpy()
    ref.update()

    # ppo_numpy: one env's rollout (steps, 1); its own log-probabilities and values, its
    # Monte Carlo targets (no bootstrap: next values are not read), then its update.
    val = agent.critic.forward(states)[0][:, 0]
    end = done.astype(float)[:, None]
    adv, ret = agent.targets(rew[:, None], val[:, None], np.zeros_like(end), end)
    agent.update(states, act, numpy_logp(agent, states, act), adv.ravel(), ret.ravel(), val)

    with torch.no_grad():
        ratio = np.exp(ref.policy.evaluate(torch.from_numpy(states),
                                           torch.from_numpy(act))[0].numpy() - old_logprobs)
    moved = max(np.abs(agent.actor.params - before[0]).max(),
                np.abs(agent.critic.params - before[1]).max())
    print(f"  after the update the ratio is outside the clip at {np.mean(abs(ratio - 1) > 0.2):.1%}"
          f" of the samples; parameters moved by up to {moved:.2e}")
    record("PPO-PyTorch: max |ppo_numpy - PPO-PyTorch| actor",
           np.abs(agent.actor.params - flat_params(ref.policy.actor)).max())
    record("PPO-PyTorch: max |ppo_numpy - PPO-PyTorch| critic",
           np.abs(agent.critic.params - flat_params(ref.policy.critic)).max())


# ---------------------------------------------------------------------------------------
# 3. learn() as a whole, on an env of our own
# ---------------------------------------------------------------------------------------
class PointMass(gym.Env):
    """A point pushed about the plane toward a goal at (0.5, 0.5). Observation: position, 3 x
    velocity and the time left (uneven scales and means, for the normalisation to show); action:
    a force in [-1, 1]^2; reward: minus the distance to the goal, +5 on reaching it. Terminates
    on reaching the goal (within 0.2) or leaving the square |x|, |y| <= 1.5; truncated after 30
    steps. Deterministic given reset's seed (the start is drawn from the env's np_random)."""

    metadata = {"render_modes": []}
    LIMIT = 30

    def __init__(self):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (5,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)

    def _obs(self):
        return np.concatenate([self.p, 3.0 * self.v, [1.0 - self.t / self.LIMIT]])

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.p, self.v, self.t = self.np_random.uniform(-1, 1, 2), np.zeros(2), 0
        return self._obs(), {}

    def step(self, action):
        self.v = 0.8 * self.v + 0.3 * np.clip(action, -1.0, 1.0)
        self.p, self.t = self.p + 0.3 * self.v, self.t + 1
        dist = float(np.linalg.norm(self.p - 0.5))
        terminated = bool(dist < 0.2 or np.abs(self.p).max() > 1.5)
        reward = -dist + 5.0 * (dist < 0.2)
        return self._obs(), reward, terminated, self.t >= self.LIMIT, {}


class Recorder(gym.Wrapper):
    """Keeps every reset's and step's output, to play the same transitions to the references."""

    def __init__(self, env):
        super().__init__(env)
        self.log = []

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.log.append(("reset", obs.copy()))
        return obs, info

    def step(self, action):
        obs, rew, term, trunc, info = self.env.step(action)
        self.log.append(("step", obs.copy(), rew, term, trunc))
        return obs, rew, term, trunc, info


class Replay(gym.Env):
    """Plays a log back: reset() returns its next ("reset", obs), step() its next ("step", obs,
    reward, terminated, truncated), whatever the action."""

    metadata = {"render_modes": []}

    def __init__(self, log):
        like = PointMass()
        self.observation_space, self.action_space = like.observation_space, like.action_space
        self.log = iter(log)

    def reset(self, seed=None, options=None):
        kind, obs = next(self.log)
        assert kind == "reset"
        return obs, {}

    def step(self, action):
        kind, obs, rew, term, trunc = next(self.log)
        assert kind == "step"
        return obs, rew, term, trunc, {}


def cleanrl_chain(pieces, log, gamma):
    """The log played through CleanRL's make_env (exec'd from its file) as a same-step-autoreset
    vector env drives one env: each reset's and step's normalised observation (and reward)."""
    env_id = f"ppo_vs_torch/Replay{len(gym.registry)}-v0"
    gym.register(id=env_id, entry_point=Replay, kwargs={"log": log})
    ns = {"gym": gym, "np": np}
    exec(pieces["make_env"][2], ns)
    env = ns["make_env"](env_id, 0, False, "ppo_vs_torch", gamma)()
    out = []
    for entry in log:
        if entry[0] == "reset":
            out.append((env.reset()[0], None))
        else:
            obs, rew, *_ = env.step(np.zeros(2))
            out.append((obs, rew))
    return out, env


class Spy:
    """What learn() hands agent.targets (scaled rewards, values, ends) and agent.update (the
    normalised observations, the rates and std in force), kept per update by wrapping the two
    methods of one agent (instance attributes shadow the class's methods)."""

    def __init__(self, agent):
        self.targets, self.updates = [], []
        targets, update = agent.targets, agent.update

        def spy_targets(rew, val, next_val, end):
            adv, ret = targets(rew, val, next_val, end)
            self.targets.append({k: np.array(a) for k, a in (
                ("rew", rew), ("val", val), ("next_val", next_val), ("end", end), ("adv", adv))})
            return adv, ret

        def spy_update(obs, act, logp, adv, ret, val):
            self.updates.append({"obs": np.array(obs), "std": float(np.exp(agent.log_std[0])),
                                 "lr": (agent.actor_opt.lr, agent.critic_opt.lr)})
            return update(obs, act, logp, adv, ret, val)

        agent.targets, agent.update = spy_targets, spy_update

    def per_env(self, name, n_env):
        """A spied array of each update, (T, n_env, ...), joined over updates, env by env."""
        if name == "obs":
            parts = [u["obs"].reshape(-1, n_env, u["obs"].shape[-1]) for u in self.updates]
        else:
            parts = [t[name] for t in self.targets]
        return [np.concatenate([p[:, i] for p in parts]) for i in range(n_env)]


def learn_cleanrl_reading(n_env, steps_per_env=40, updates=10, seed=0):
    """learn() in CleanRL's reading on n_env PointMass envs, each recorded."""
    agent = ppo_numpy.PPO(5, 2, seed=seed, rollout_steps=n_env * steps_per_env, epochs=4,
                          minibatch_size=n_env * steps_per_env // 4, ent_coef=0.01)
    spy, envs = Spy(agent), [Recorder(PointMass()) for _ in range(n_env)]
    agent.learn(envs, total_steps=updates * n_env * steps_per_env, log_every=0)
    return agent, spy, envs


def acted_positions(log):
    """The positions in a log whose observation an action was taken on (the one before each
    step: a reset, or a step that did not end an episode)."""
    return [i - 1 for i, entry in enumerate(log) if entry[0] == "step"]


def check_statistics(pieces):
    print("\n3a. learn()'s observation and reward statistics against Gymnasium's wrappers "
          "(CleanRL's make_env)")
    gamma = 0.99
    agent, spy, (env,) = learn_cleanrl_reading(1)
    obs, rew, end = (spy.per_env(k, 1)[0] for k in ("obs", "rew", "end"))
    K = len(rew)
    ends = sum(1 for e in env.log if e[0] == "step" and (e[3] or e[4]))
    print(f"  one env, {K} steps in {len(spy.updates)} updates, {ends} episode ends "
          f"({sum(1 for e in env.log if e[0] == 'step' and e[4])} truncations)")
    raw = [env.log[i][1] for i in acted_positions(env.log)]    # the observations acted on

    # Fed what ppo_numpy's statistics are fed: the observations acted on (an episode's final
    # one is not: the next action is taken on the next episode's first) ...
    log = [("reset", raw[0])] + [("step", o, 0.0, False, False) for o in raw[1:]]
    out, chain = cleanrl_chain(pieces, log, gamma)
    gym_obs, rms = np.array([o for o, _ in out]), chain.get_wrapper_attr("obs_rms")
    record("same stream: max |normalised observation - NormalizeObservation's|",
           np.abs(obs - gym_obs).max())
    record("same stream: max |obs mean, var - NormalizeObservation's|",
           max(np.abs(agent.obs_rms.mean - rms.mean).max(),
               np.abs(agent.obs_rms.var - rms.var).max(),
               abs(agent.obs_rms.count - rms.count)))
    # ... and its rewards, each marked terminated where the step before ended an episode: so
    # NormalizeReward restarts its return (G = gamma (1 - terminated) G + r) where ppo_numpy
    # does (after every episode end, G = gamma G + r, then G = 0 at an end).
    raw_rew = [e[2] for e in env.log if e[0] == "step"]
    restarts = np.concatenate([[0.0], end[:-1]])
    log = [("reset", raw[0])] + [("step", raw[0], r, bool(s), False)
                                 for r, s in zip(raw_rew, restarts)]
    out, chain = cleanrl_chain(pieces, log, gamma)
    gym_rew, rms = np.array([r for _, r in out[1:]]), chain.get_wrapper_attr("return_rms")
    record("same stream: max |scaled reward - NormalizeReward + TransformReward's|",
           np.abs(rew - gym_rew).max(), note=f"({np.sum(np.abs(rew) >= 10)} clipped at 10)")
    record("same stream: max |return var - NormalizeReward's|",
           max(abs(agent.ret_rms.var - rms.var), abs(agent.ret_rms.count - rms.count)))

    # As CleanRL runs it: the recorded transitions themselves through make_env.
    out, chain = cleanrl_chain(pieces, env.log, gamma)
    gym_obs = np.array([out[i][0] for i in acted_positions(env.log)])
    gym_rew = np.array([r for _, r in out if r is not None])
    d_obs, d_rew = np.abs(obs - gym_obs), np.abs(rew - gym_rew)
    record("as CleanRL: max |normalised observation diff| (final observations in its stats)",
           d_obs.max(), None, f"(mean {d_obs.mean():.2g})")
    record("as CleanRL: max |scaled reward diff| (its running return)", d_rew.max(), None,
           f"(mean {d_rew.mean():.2g}; at an episode's end its return is the last reward alone, "
           "carried into the next episode, and a truncation does not restart it)")

    # Several envs: ppo_numpy's one set of statistics against each env's own.
    n_env = 3
    agent, spy, envs = learn_cleanrl_reading(n_env)
    d_obs, d_rew, d_stats = [], [], 0.0
    for env, obs, rew in zip(envs, spy.per_env("obs", n_env), spy.per_env("rew", n_env)):
        out, chain = cleanrl_chain(pieces, env.log, gamma)
        d_obs.append(np.abs(obs - np.array([out[i][0] for i in acted_positions(env.log)])))
        d_rew.append(np.abs(rew - np.array([r for _, r in out if r is not None])))
        rms = chain.get_wrapper_attr("obs_rms")
        d_stats = max(d_stats, np.abs(agent.obs_rms.mean - rms.mean).max())
    # The first steps differ most: one env's first return alone has a variance near 0 (its
    # reward scaled to the clip), three envs' together do not.
    later = lambda ds: max(d[len(d) // len(spy.updates):].max() for d in ds)
    note = lambda ds: (f"(mean {np.concatenate(ds).mean():.2g}; after the first rollout "
                       f"{later(ds):.2g})")
    record(f"{n_env} envs as CleanRL: max |normalised observation diff| (one set of statistics, "
           "not one per env)", np.concatenate(d_obs).max(), None, note(d_obs))
    record(f"{n_env} envs as CleanRL: max |scaled reward diff|", np.concatenate(d_rew).max(),
           None, note(d_rew))
    record(f"{n_env} envs as CleanRL: max |obs mean - an env's own| at the end", d_stats, None)


def check_gae(pieces):
    print("\n3b. learn()'s GAE against CleanRL's bootstrap block, on learn()'s own rollouts")
    n_env = 3
    agent, spy, envs = learn_cleanrl_reading(n_env)
    d_same = d_trunc = 0.0
    truncs = sum(1 for env in envs for e in env.log if e[0] == "step" and e[4] and not e[3])
    for t in spy.targets:
        rew, val, next_val, end = t["rew"], t["val"], t["next_val"], t["end"]
        # CleanRL's storage: dones[s] marks obs[s] as an episode's first; next_obs's value
        # bootstraps the last step (ppo_numpy's next_val there, where no episode ended).
        dones = np.vstack([np.zeros((1, n_env)), end[:-1]])
        last = torch.from_numpy(next_val[-1][None])
        ns = {"torch": torch, "device": torch.device("cpu"),
              "args": types.SimpleNamespace(num_steps=len(rew), gamma=agent.gamma,
                                            gae_lambda=agent.gae_lambda),
              "agent": types.SimpleNamespace(get_value=lambda _: last), "next_obs": None,
              "next_done": torch.from_numpy(end[-1]), "rewards": torch.from_numpy(rew),
              "dones": torch.from_numpy(dones), "values": torch.from_numpy(val)}
        exec(pieces["gae"][2], ns)
        cleanrl_adv = ns["advantages"].numpy()
        # CleanRL takes a truncation for a termination: ppo_numpy's GAE with next values 0 at
        # every end is CleanRL's; with V(final obs) at a truncation, it is ppo_numpy's own.
        # (PPO.targets itself: the agent's own attribute is the spy's wrapper)
        as_termination = ppo_numpy.PPO.targets(agent, rew, val, np.where(end > 0, 0.0, next_val),
                                               end)[0]
        d_same = max(d_same, np.abs(as_termination - cleanrl_adv).max())
        d_trunc = max(d_trunc, np.abs(t["adv"] - cleanrl_adv).max())
    record("GAE, truncations as terminations: max |ppo_numpy - CleanRL's block|", d_same)
    record(f"GAE as learn() computes it: max |adv diff| ({truncs} truncations bootstrapped by "
           "V(final obs))", d_trunc, None)


def ppo_pytorch_training(total, update_timestep, action_std, decay_rate, min_std, decay_freq,
                         seed=0):
    """PPO-PyTorch's training loop, train.py at 728cce8 (lines 164-230), on PointMass, with
    PPO.py above; returns the std each step's action was drawn with. Gymnasium's step returns
    terminated and truncated where old gym's (line 177) returned done: done is their `or`."""
    env = PointMass()
    env.reset(seed=seed)
    agent = ppo_numpy.PPO(5, 2, seed=seed, rollout_steps=update_timestep,
                          minibatch_size=update_timestep, **PPO_PYTORCH)
    ppo_agent = ppo_pytorch_agent(agent)
    stds = []                                 # (the check's: each step's std)
    max_ep_len = 1000                                                               # L23
    time_step = 0                                                                   # L164
    while time_step <= total:                                                       # L168
        state, _ = env.reset()                                                      # L170
        for t in range(1, max_ep_len + 1):                                          # L173
            stds.append(ppo_agent.action_std)     # (the check's: the std drawn with)
            action = ppo_agent.select_action(state)                                 # L176
            state, reward, terminated, truncated, _ = env.step(action)              # L177
            done = terminated or truncated                                          # L177
            ppo_agent.buffer.rewards.append(reward)                                 # L180
            ppo_agent.buffer.is_terminals.append(done)                              # L181
            time_step += 1                                                          # L183
            if time_step % update_timestep == 0:                                    # L187
                ppo_agent.update()                                                  # L188
            if time_step % decay_freq == 0:                                         # L191
                ppo_agent.decay_action_std(decay_rate, min_std)                     # L192
            if done:                                                                # L229
                break                                                               # L230
    return np.array(stds[:total])


def check_std_schedule():
    print("\n3c. learn()'s std schedule against PPO-PyTorch's training loop (train.py)")
    R, updates = 100, 15
    for every in (100, 200, 150):
        std_decay = (0.05, every, 0.1)
        agent = ppo_numpy.PPO(5, 2, seed=0, rollout_steps=R, minibatch_size=R,
                              std_decay=std_decay, **PPO_PYTORCH)
        spy = Spy(agent)
        agent.learn(PointMass(), total_steps=R * updates, log_every=0)
        ours = np.repeat([u["std"] for u in spy.updates], R)
        ref = ppo_pytorch_training(R * updates, R, 0.6, 0.05, 0.1, every)
        # ppo_numpy keeps the log of its std: exp(log(0.55)) is 0.55 to the last bit or two
        differ = np.abs(ours - ref) > 1e-12
        mixed = sum(len(set(chunk)) > 1 for chunk in ref.reshape(updates, R))
        print(f"  every {every} steps (rollouts of {R}): ppo_numpy's stds "
              f"{', '.join(f'{s:.4g}' for s in sorted(set(ours.round(6)), reverse=True))}; "
              f"{int(np.sum(differ))} of {len(ref)} steps drawn with another std than "
              f"PPO-PyTorch's; {mixed} of PPO-PyTorch's {updates} rollouts mix two stds")
        diff = float(np.abs(ours - ref).max())
        if every % R == 0:
            record(f"std schedule, every {every} (a multiple of the rollout): max |diff|", diff)
        else:
            record(f"std schedule, every {every} (inside a rollout): max |diff|", diff, None)


def check_learning_rate(pieces):
    print("\n3d. learn()'s annealed learning rate against CleanRL's annealing lines")
    agent, spy, _ = learn_cleanrl_reading(1, updates=10)
    num_updates = len(spy.updates)
    args = types.SimpleNamespace(anneal_lr=True, learning_rate=agent.lr_actor,
                                 num_iterations=num_updates)
    optimizer = types.SimpleNamespace(param_groups=[{}])
    worst = 0.0
    for k, u in enumerate(spy.updates, 1):
        ns = {"args": args, "num_updates": num_updates, "optimizer": optimizer,
              pieces["iteration_name"]: k}
        exec(pieces["annealing"][2], ns)
        worst = max(worst, *(abs(lr - optimizer.param_groups[0]["lr"]) for lr in u["lr"]))
    print(f"  {num_updates} updates: rates {spy.updates[0]['lr'][0]:.2e} ... "
          f"{spy.updates[-1]['lr'][0]:.2e}")
    record("annealed rate: max |ppo_numpy's (actor and critic) - CleanRL's lrnow|", worst)


def summary():
    print("\nSummary")
    print(f"  {'check':<96} {'figure':>9}  bound")
    for check, figure, bound in RESULTS:
        mark = "measured" if bound is None else ("ok" if figure <= bound else "ABOVE")
        print(f"  {check[:96]:<96} {figure:9.2e}  "
              f"{'-' if bound is None else f'{bound:.0e}'} {mark}")
    above = [(c, f) for c, f, b in RESULTS if b is not None and f > b]
    assert not above, f"above the bound: {above}"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cleanrl-wheel", required=True,
                        help="cleanrl-1.2.0-py3-none-any.whl (a glob pattern is fine)")
    parser.add_argument("--cleanrl-current", help="a copy of CleanRL's current "
                        "cleanrl/ppo_continuous_action.py, to compare and check too")
    cli = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)
    start = time.perf_counter()
    pieces = cleanrl_pieces(read_wheel(cli.cleanrl_wheel))
    print("CleanRL 1.2.0's ppo_continuous_action.py, run from the wheel: "
          + ", ".join(f"{k} lines {v[0]}-{v[1]}" for k, v in pieces.items()
                      if k not in ("gae", "iteration_name")))
    check_cleanrl(pieces, "1.2.0")
    if cli.cleanrl_current:
        with open(cli.cleanrl_current) as f:
            current = cleanrl_pieces(f.read())
        compare_cleanrl_files(pieces, current)
        check_cleanrl(current, "current")
    else:      # what this docstring records of the comparison
        print("\n" + next(paragraph for paragraph in __doc__.split("\n\n")
                          if paragraph.startswith("CleanRL 1.2.0's file against")))
    check_ppo_pytorch()
    check_statistics(pieces)
    check_gae(pieces)
    check_std_schedule()
    check_learning_rate(pieces)
    print(f"\n{time.perf_counter() - start:.1f} s")
    summary()
