"""One update of ppo_numpy.PPO against the same update written in PyTorch, in two readings:
CleanRL's (cleanrl/ppo_continuous_action.py) and PPO-PyTorch's (nikhilbarhate99/PPO-PyTorch's
PPO.py: a fixed std, a tanh on the mean, standardised Monte Carlo returns). Both start from
the same weights (ppo_numpy's, copied into torch layers) and the same rollout (observations,
actions drawn from the policy, rewards, terminations; each side computes its own log-
probabilities, values and targets from it), and take every epoch's minibatches in the same
order (ppo_numpy's own permutations), all in float64. It prints the largest difference of the
actor's, the critic's and the log std's parameters after the update and asserts it is 1e-10 or
less. Why: test_darc.py checks ppo_numpy's hand-written gradients, not that its update is the
references' (the loss's constants, advantage normalisation, clipping, Adam); autograd and
torch's own optimiser and clip land on the same numbers to float64 rounding or they differ.

Needs PyTorch, which the project itself never imports; in a side venv, from the project's folder
(torch: the CPU build, 2.13.0+cpu, as experiments/checks/sb3_stage2.py says):

    d=/tmp/torch-venv; python -m venv $d; $d/bin/pip install torch==2.13.0 -r requirements.txt
    nice -n 10 $d/bin/python -m experiments.checks.ppo_vs_torch

Measured (a few seconds, one thread): CleanRL's reading (256 transitions, 10 epochs of 4
minibatches; the 0.5 norm clip binds at all 40 steps, the ratio clip at 6 % of the samples):
actor 8.3e-17, critic 1.1e-16, log std 0, the update moving parameters by up to 1.0e-2.
PPO-PyTorch's (80 full-batch epochs, the ratio clip at 21 %): actor 3.3e-16, critic 2.6e-16,
log std 0, moving them by up to 9.7e-2. (Before ppo_numpy took PPO-PyTorch's A = R - V from the
critic of each epoch, not the rollout's, its actor was 3.9e-2 off.)

Where the references' code differs from ppo_numpy's reading (which this script writes):
CleanRL, ppo_continuous_action.py:
  - the value loss is clipped by default (clip_vloss), never in ppo_numpy;
  - GAE treats a truncation as a termination (next_done = terminated or truncated, no
    V(final obs)); ppo_numpy bootstraps it;
  - one Adam over both networks at one rate (ppo_numpy's two are the same at equal rates);
    target_kl stops the whole update after an epoch whose last minibatch's approx KL passes it
    (ppo_numpy has none; Spinning Up's, in experiments/studies/sweep_stage2.py, stops only the
    policy's steps);
  - observations and rewards are normalised by Gymnasium wrappers inside each env (statistics per
    env, ppo_numpy's one set over all), and NormalizeReward (Gymnasium 1.4) multiplies its running
    return by gamma (1 - terminated) before adding the reward (a terminal step's entry is its
    reward alone, carried into the next episode) and never restarts it at a truncation;
    ppo_numpy adds the reward, then restarts at every end; ClipAction clips to the action space,
    ppo_numpy to [-1, 1];
  - float32, orders from np.random.shuffle, torch's orthogonal init (other draws, same laws).
PPO-PyTorch, PPO.py and train.py:
  - the advantages are recomputed every epoch from the current critic (above);
  - one env's steps, the return restarted at `done`, which train.py's max_ep_len cap does not
    set: an episode cut there runs its return into the next; ppo_numpy restarts at every end;
  - the std decays every 250,000 steps, mid-rollout when that is no multiple of the update period
    (4,000), so a rollout's first log-probabilities use the old std and its update the new;
    ppo_numpy changes the std between rollouts only;
  - PyTorch's default Linear init (uniform, +-1/sqrt(fan_in), biases too), not orthogonal with
    zero biases; float32 states and returns; log-probabilities by MultivariateNormal (here the
    same to 1e-16)."""
import copy

# First: reproduce sets the numeric pins before NumPy (and PyTorch) load.
from experiments.runner import reproduce  # noqa: F401

import numpy as np
import torch
from torch import nn
from torch.distributions import MultivariateNormal, Normal

import ppo_numpy

T, N, OBS, ACT = 32, 8, 5, 3      # a rollout of 256 transitions: 32 steps of 8 envs
TOLERANCE = 1e-10
READINGS = {   # each over PPO's defaults (CleanRL's); the update's settings, not the rollout's
    "CleanRL": dict(rollout_steps=T * N, epochs=10, minibatch_size=64, gamma=0.99,
                    gae_lambda=0.95, ent_coef=0.01, max_grad_norm=0.5, init_log_std=-0.5),
    "PPO-PyTorch": dict(rollout_steps=T * N, epochs=80, minibatch_size=T * N, gamma=0.99,
                        ent_coef=0.01, vf_coef=1.0, lr_actor=3e-4, lr_critic=1e-3,
                        anneal_lr=False, max_grad_norm=None, adam_eps=1e-8,
                        returns="normalized_mc", fixed_std=0.6, tanh_mean=True)}


def make_rollout(agent, seed=0):
    """What the environments give a rollout (T, N): normalised observations (one more step, whose
    values bootstrap the last), actions drawn from the agent's policy, rewards, episode ends
    (terminations only, where every reading agrees)."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((T + 1, N, OBS))
    mean = agent.mean(obs[:T].reshape(T * N, OBS))[0]
    act = mean + np.exp(agent.log_std) * rng.standard_normal(mean.shape)
    return obs, act, rng.standard_normal((T, N)), (rng.random((T, N)) < 0.1).astype(float)


def numpy_update(agent, obs, act, rew, end):
    """ppo_numpy's update of the rollout, its log-probabilities and values computed as learn's."""
    x = obs.reshape(-1, OBS)
    z = (act - agent.mean(x[:T * N])[0]) / np.exp(agent.log_std)
    logp = (-0.5 * np.sum(z ** 2, axis=1) - np.sum(agent.log_std)
            - 0.5 * ACT * ppo_numpy.LOG_2PI)
    values = agent.critic.forward(x)[0].reshape(T + 1, N)
    next_val = np.where(end > 0, 0.0, values[1:])      # a termination's next value is 0
    adv, ret = agent.targets(rew, values[:T], next_val, end)
    agent.update(x[:T * N], act, logp, adv.ravel(), ret.ravel())


def torch_mlp(mlp, tanh_out=False):
    """ppo_numpy's MLP as torch layers with its weights (it computes x @ W + b, W of shape
    (fan_in, fan_out): a Linear's weight is W's transpose)."""
    layers = []
    for k, (W, b) in enumerate(zip(mlp.W, mlp.b)):
        lin = nn.Linear(*W.shape)
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(W.T))
            lin.bias.copy_(torch.from_numpy(b))
        layers += [nn.Tanh()] * (k > 0) + [lin]
    return nn.Sequential(*layers, *[nn.Tanh()] * tanh_out)    # PPO-PyTorch's actor: a tanh mean


def cleanrl_update(agent, actor, critic, log_std, obs, act, rew, end):
    """CleanRL's update as ppo_numpy's docstring reads it: GAE, shuffled minibatches (ppo_numpy's
    own permutations), advantages standardised per minibatch, clipped surrogate, unclipped value
    loss, entropy bonus, one gradient-norm clip over every parameter, Adam."""
    c = agent.config
    order_rng = copy.deepcopy(agent.rng)    # the permutations agent.update will draw
    with torch.no_grad():
        values = critic(obs).squeeze(-1)
        obs = obs[:T].reshape(-1, OBS)
        old_logp = Normal(actor(obs), log_std.exp()).log_prob(act).sum(-1)
    adv, last = torch.zeros_like(rew), torch.zeros(N)
    for t in reversed(range(T)):       # CleanRL's loop; its dones[t + 1] is end[t] here
        nonterminal = 1.0 - end[t]
        delta = rew[t] + c["gamma"] * values[t + 1] * nonterminal - values[t]
        adv[t] = last = delta + c["gamma"] * c["gae_lambda"] * nonterminal * last
    ret = adv + values[:T]
    adv, ret = adv.ravel(), ret.ravel()
    params = [*actor.parameters(), log_std, *critic.parameters()]
    actor_opt = torch.optim.Adam([*actor.parameters(), log_std], c["lr_actor"], eps=c["adam_eps"])
    critic_opt = torch.optim.Adam(critic.parameters(), c["lr_critic"], eps=c["adam_eps"])
    for _ in range(c["epochs"]):
        for idx in torch.from_numpy(order_rng.permutation(T * N)).split(c["minibatch_size"]):
            dist = Normal(actor(obs[idx]), log_std.exp())
            ratio = (dist.log_prob(act[idx]).sum(-1) - old_logp[idx]).exp()
            a = adv[idx]
            a = (a - a.mean()) / (a.std() + 1e-8)    # CleanRL's: torch's unbiased std
            pg_loss = torch.max(-a * ratio, -a * ratio.clamp(1 - c["clip"], 1 + c["clip"])).mean()
            v_loss = 0.5 * ((critic(obs[idx]).squeeze(-1) - ret[idx]) ** 2).mean()
            loss = pg_loss - c["ent_coef"] * dist.entropy().sum(-1).mean() + c["vf_coef"] * v_loss
            actor_opt.zero_grad()
            critic_opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(params, c["max_grad_norm"])    # before either step
            actor_opt.step()
            critic_opt.step()


def ppo_pytorch_update(agent, actor, critic, log_std, obs, act, rew, end):
    """PPO-PyTorch's update (PPO.update): Monte Carlo returns standardised over the rollout,
    epochs full-batch steps of one Adam with the actor's and the critic's rates, a fixed
    diagonal Gaussian (log_std stays as it is), advantages = returns - V(current critic)."""
    c = agent.config
    var = torch.full((ACT,), c["fixed_std"] ** 2)
    policy = lambda x: MultivariateNormal(actor(x), torch.diag_embed(var.expand(len(x), ACT)))
    obs = obs[:T].reshape(-1, OBS)
    with torch.no_grad():
        old_logp = policy(obs).log_prob(act)
    returns, discounted = torch.zeros_like(rew), torch.zeros(N)
    for t in reversed(range(T)):       # PPO-PyTorch zeroes the sum at a terminal step
        discounted = rew[t] + c["gamma"] * discounted * (1.0 - end[t])
        returns[t] = discounted
    returns = returns.ravel()
    returns = (returns - returns.mean()) / (returns.std() + 1e-7)
    opt = torch.optim.Adam([{"params": actor.parameters(), "lr": c["lr_actor"]},
                            {"params": critic.parameters(), "lr": c["lr_critic"]}],
                           eps=c["adam_eps"])
    for _ in range(c["epochs"]):
        dist, values = policy(obs), critic(obs).squeeze(-1)
        ratio = (dist.log_prob(act) - old_logp).exp()
        adv = returns - values.detach()
        surrogate = torch.min(ratio * adv, ratio.clamp(1 - c["clip"], 1 + c["clip"]) * adv)
        # PPO-PyTorch's constants: ppo_numpy's vf_coef 1 (its value loss has the 0.5) and
        # ent_coef 0.01 (no gradient: the std is fixed)
        loss = -surrogate + 0.5 * nn.functional.mse_loss(values, returns) - 0.01 * dist.entropy()
        opt.zero_grad()
        loss.mean().backward()
        opt.step()


def compare(name, torch_update):
    """Both updates from the same weights and rollout; the largest |difference| per part."""
    agent = ppo_numpy.PPO(OBS, ACT, seed=0, dtype="float64", **READINGS[name])
    actor, critic = torch_mlp(agent.actor, agent.tanh_mean), torch_mlp(agent.critic)
    log_std = nn.Parameter(torch.from_numpy(agent.log_std.copy()))
    before = [agent.actor.params.copy(), agent.critic.params.copy(), agent.log_std.copy()]
    obs, act, rew, end = make_rollout(agent)
    torch_update(agent, actor, critic, log_std,
                 *(torch.from_numpy(a) for a in (obs, act, rew, end)))
    numpy_update(agent, obs, act, rew, end)
    flat = lambda net: np.concatenate([np.concatenate([m.weight.detach().numpy().T.ravel(),
                                                       m.bias.detach().numpy()])
                                       for m in net if isinstance(m, nn.Linear)])
    parts = {"actor": (agent.actor.params, flat(actor)),
             "critic": (agent.critic.params, flat(critic)),
             "log std": (agent.log_std, log_std.detach().numpy())}
    diffs = {k: float(np.abs(a - b).max()) for k, (a, b) in parts.items()}
    moved = max(float(np.abs(a - b).max()) for (a, _), b in zip(parts.values(), before))
    print(f"{name}: max |ppo_numpy - torch| " + ", ".join(f"{k} {d:.1e}" for k, d in diffs.items())
          + f" (the update moved a parameter by up to {moved:.2e})", flush=True)
    return max(diffs.values())


if __name__ == "__main__":
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)
    worst = {name: compare(name, update) for name, update in
             (("CleanRL", cleanrl_update), ("PPO-PyTorch", ppo_pytorch_update))}
    assert max(worst.values()) <= TOLERANCE, f"above {TOLERANCE}: {worst}"
