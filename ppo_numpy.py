"""PPO with a Gaussian policy in one file of NumPy alone (copy it anywhere): small, exact, fast.

    agent = PPO(obs_dim, act_dim, seed=0)
    history = agent.learn(env, total_steps=100_000)   # Gymnasium-style env, list or vector env
    action = agent.act(obs)                           # mean action, clipped to [-1, 1]
    # or one gradient step by hand, on a minibatch of a rollout (obs normalised):
    loss, stats = agent.loss_and_grad(obs, act, old_logp, adv, ret, old_val)
    grads = agent.gradients()                         # {"actor", "log_std", "critic"}
    agent.apply_gradients()                           # clip the norm, then Adam

The algorithm is Schulman et al. (2017), in two readings chosen by flags of PPO:
  CleanRL's (the defaults): orthogonal initialisation, a learned state-independent log std,
      GAE, per-minibatch advantage normalisation, the value loss clipped, the gradient's norm
      clipped over both networks, running observation normalisation, rewards scaled by the
      std of a running discounted return and clipped at +-10, linear learning-rate annealing
      and torch.optim.Adam. Where it differs: two Adams, so that the actor and the critic can
      have their own rates (the same as CleanRL's one at equal rates), V(final obs)
      bootstraps a truncation (CleanRL takes it for a termination), one set of running
      statistics over all envs (CleanRL's wrappers: one per env, each episode's final observation
      in it, the running return restarted only at a termination), and float64 by default.
  PPO-PyTorch's (nikhilbarhate99): returns="normalized_mc" (standardised Monte Carlo returns,
      A = return - V of the rollout), clip_vloss=False, a fixed_std with its schedule
      std_decay, and tanh_mean. Where it differs: orthogonal initial weights, the std lowered
      only between rollouts, an env's observations and returns kept in float64.
experiments/checks/ppo_vs_torch.py runs each reading against its reference's own code.
Spinning Up's reading is a subclass beside the one study that uses it (sweep_stage2.py).
"""
import json
import time
import zipfile

import numpy as np

LOG_2PI = np.log(2 * np.pi)


def random_stream(seed, k):
    """Stream k of a seed (SeedSequence(seed).spawn(k + 1)[k]), independent of its other streams
    and of default_rng(seed): PPO's initial weights are stream 0, its samples (actions,
    minibatch orders) stream 1, so that one changes without moving the other; darc.py's 2-5."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k,)))


def clip(a, low, high):
    """np.clip(a, low, high), bit for bit, at a third of its call overhead (it runs every step)."""
    return np.minimum(np.maximum(a, low), high)


# ---------------------------------------------------------------------------------------
# The pieces: a tanh MLP with a hand-written backward pass, Adam, running statistics, GAE
# ---------------------------------------------------------------------------------------
def orthogonal(shape, gain, rng):
    """A (fan_in, fan_out) matrix with orthonormal rows or columns, times gain (Saxe et al.)."""
    a = rng.standard_normal(shape)
    u, _, vt = np.linalg.svd(a, full_matrices=False)
    return gain * (u if u.shape == shape else vt)


class MLP:
    """y = W_L tanh(... tanh(x W_1 + b_1) ...) + b_L. All weights and biases live in one flat
    vector `params` (and their gradients in `grad`), so the optimiser updates a single array."""

    def __init__(self, sizes, out_gain, rng, dtype=np.float64):
        shapes = [(m, n) for m, n in zip(sizes[:-1], sizes[1:])]
        self.dtype = np.dtype(dtype)
        self.params = np.zeros(sum(m * n + n for m, n in shapes), self.dtype)
        self.grad = np.zeros_like(self.params)
        # Views into the flat vectors: each layer's (W, b) and their gradients (dW, db).
        ends = np.cumsum([0] + [m * n + n for m, n in shapes])
        self.W, self.dW = ([a[i:i + m * n].reshape(m, n) for i, (m, n) in zip(ends, shapes)]
                           for a in (self.params, self.grad))
        self.b, self.db = ([a[i + m * n:j] for i, j, (m, n) in zip(ends, ends[1:], shapes)]
                           for a in (self.params, self.grad))
        for k, W in enumerate(self.W):      # biases stay zero
            W[:] = orthogonal(W.shape, out_gain if k == len(self.W) - 1 else np.sqrt(2), rng)

    def forward(self, x):
        """Return the output and the list of layer inputs that backward() needs."""
        acts = [np.asarray(x, self.dtype)]
        for W, b in zip(self.W[:-1], self.b[:-1]):
            # In place (h ends as tanh(h), the next layer's input): on a full batch each fresh
            # array costs more (its memory is new to the process) than the add or the tanh.
            h = acts[-1] @ W
            h += b
            acts.append(np.tanh(h, out=h))
        return acts[-1] @ self.W[-1] + self.b[-1], acts

    def backward(self, acts, dy):
        """Write dLoss/dparams into self.grad, given dy = dLoss/dy."""
        dy = np.asarray(dy, self.dtype)
        for k in range(len(self.W) - 1, -1, -1):
            np.matmul(acts[k].T, dy, out=self.dW[k])
            np.add.reduce(dy, axis=0, out=self.db[k])
            if k > 0:     # acts[k] = tanh(h): tanh' = 1 - acts[k]^2
                tanh_grad = acts[k] * acts[k]
                np.subtract(1.0, tanh_grad, out=tanh_grad)
                dy = dy @ self.W[k].T
                dy *= tanh_grad


def clip_grad_norm(grads, max_norm):
    """Scale the arrays in grads in place so that their joint L2 norm is at most max_norm, as
    torch.nn.utils.clip_grad_norm_ does (its 1e-6 included)."""
    norm = np.sqrt(sum(float(np.dot(g.ravel(), g.ravel())) for g in grads))
    scale = max_norm / (norm + 1e-6)
    if scale < 1.0:
        for g in grads:
            g *= scale
    return norm


class Adam:
    """Adam (Kingma and Ba, 2015) over a list of parameter arrays, updated in place, as
    torch.optim.Adam computes it (eps on the bias-corrected sqrt(v_hat), not on sqrt(v)):
        m <- b1 m + (1 - b1) g,   v <- b2 v + (1 - b2) g^2,
        p <- p - lr m_hat / (sqrt(v_hat) + eps),  m_hat = m / (1 - b1^t), v_hat = v / (1 - b2^t)"""

    def __init__(self, params, lr, betas=(0.9, 0.999), eps=1e-5):
        self.params, self.lr, self.betas, self.eps = params, lr, betas, eps
        self.m = [np.zeros_like(p) for p in params]
        self.v = [np.zeros_like(p) for p in params]
        self.t = 0

    def step(self, grads):
        self.t += 1
        b1, b2 = self.betas
        step, root = self.lr / (1 - b1 ** self.t), np.sqrt(1 - b2 ** self.t)
        for p, g, m, v in zip(self.params, grads, self.m, self.v):
            m *= b1
            m += (1 - b1) * g
            v *= b2
            v += (1 - b2) * g * g
            p -= step * m / (np.sqrt(v) / root + self.eps)


class RunningMeanStd:
    """Mean and variance of a stream of batches (Chan et al.'s parallel update)."""

    def __init__(self, shape=()):
        self.mean, self.var, self.count = np.zeros(shape), np.ones(shape), 1e-4

    def update(self, x):
        n = x.shape[0]
        # np.mean/np.var compute the same, with more overhead per call (this runs every step)
        m = np.add.reduce(x, 0) / n
        v = np.add.reduce((x - m) ** 2, 0) / n
        delta, total = m - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + v * n + delta ** 2 * self.count * n / total) / total
        self.count = total


def compute_gae(rewards, values, next_values, episode_end, gamma, lam):
    """Generalised advantage estimation over arrays of shape (T, num_envs).

    next_values[t] is the value of the state after step t *within the same episode*: zero if the
    episode terminated there, V(final observation) if it was truncated, else values[t + 1].
    episode_end[t] (terminated or truncated) stops the sum from running into the next episode:
        delta_t = r_t + gamma next_values_t - values_t
        A_t = delta_t + gamma lam (1 - episode_end_t) A_{t+1}
    Returns the advantages and the value targets A + V."""
    delta = rewards + gamma * next_values - values
    adv = np.zeros_like(rewards)
    last = np.zeros(rewards.shape[1])
    for t in range(len(rewards) - 1, -1, -1):
        last = delta[t] + gamma * lam * (1.0 - episode_end[t]) * last
        adv[t] = last
    return adv, adv + values


class ListVecEnv:
    """A list of Gymnasium-style envs stepped together, so that learn() takes a student's own
    env (or a list) as it takes a vector env such as darc.TaskEnv. Gymnasium's same-step
    autoreset: a finished episode is reset at once, the returned observation is the new
    episode's first, and info["final_obs"][i] holds the one it ended with (other rows NaN)."""

    def __init__(self, envs):
        self.envs, self.num_envs = list(envs), len(envs)

    def reset(self, seed=None):       # env i seeded with seed + i
        return np.array([env.reset(seed=None if seed is None else seed + i)[0]
                         for i, env in enumerate(self.envs)], dtype=float), {}

    def step(self, actions):
        obs, rew, term, trunc, final = [], [], [], [], None
        for i, (env, a) in enumerate(zip(self.envs, actions)):
            o, r, te, tr, _ = env.step(a)
            if te or tr:
                if final is None:
                    final = np.full((self.num_envs, len(o)), np.nan)
                final[i] = o
                o = env.reset()[0]
            obs.append(o), rew.append(r), term.append(te), trunc.append(tr)
        info = {} if final is None else {"final_obs": final}
        return (np.array(obs, dtype=float), np.array(rew, dtype=float),
                np.array(term, bool), np.array(trunc, bool), info)


# ---------------------------------------------------------------------------------------
# PPO
# ---------------------------------------------------------------------------------------
class PPO:
    """Proximal Policy Optimisation with a diagonal Gaussian policy.

    Hyper-parameters (CleanRL's continuous-control defaults; typical ranges in brackets):
      hidden          hidden layer sizes of both networks                   (64, 64)
      rollout_steps   transitions collected per update, over all envs       [256, 8192]
      epochs          passes over each rollout                              [3, 100]
      minibatch_size  transitions per gradient step                         [32, 4096]
      gamma           discount factor (1: episodes of a few decisions)      [0.9, 1]
      gae_lambda      GAE lambda                                            [0.9, 1.0]
      clip            PPO ratio clip epsilon                                [0.1, 0.3]
      ent_coef        entropy bonus coefficient                             [0, 0.01]
      vf_coef         value loss coefficient                                [0.5, 1]
      clip_vloss      CleanRL's value clip: the loss the larger of (V - R)^2 and
                      (V_old + clip(V - V_old, -clip, clip) - R)^2
      lr_actor        Adam learning rate of the actor (and log std)         [1e-5, 1e-3]
      lr_critic       Adam learning rate of the critic                      [1e-5, 1e-3]
      anneal_lr       decay both learning rates linearly to zero
      max_grad_norm   clip of the gradient's norm over both networks together [0.5, 5]
                      (and the log std; None: no clip)
      adam_eps        Adam's epsilon (CleanRL 1e-5, PyTorch's default 1e-8)
      init_log_std    initial log standard deviation of the policy          [-3, 0]
                      (below -1 when the action corrects a good default, as DARC's does)
      normalize_obs   standardise observations with running statistics (clipped at +-10)
      scale_rewards   divide rewards by the std of a running discounted return, then clip
                      them at +-10 (CleanRL's NormalizeReward and TransformReward)
      dtype           the networks' float type: "float32" (PyTorch's default) runs faster on
                      a CPU, "float64" checks gradients exactly
      returns         the critic's target and the advantage:
                      "gae": A by GAE, target A + V (CleanRL);
                      "normalized_mc": target the discounted return within the rollout (no
                      bootstrap), standardised over it, and A = target - V of the rollout,
                      once per update, not normalised (PPO-PyTorch since its commit 25dedb9)
    PPO-PyTorch's reading (with returns="normalized_mc"):
      fixed_std       a fixed policy std instead of a learned log std (None: learned)
      std_decay       (step, every, floor): the fixed std falls by step every `every`
                      environment steps, down to floor
      tanh_mean       squash the policy's mean with tanh
    Each setting is also an attribute; log_std holds the policy's log std (learned, or the log
    of the fixed std), total_steps the environment steps trained so far."""

    RETURNS = ("gae", "normalized_mc")

    def __init__(self, obs_dim, act_dim, hidden=(64, 64), seed=0, rollout_steps=2048, epochs=10,
                 minibatch_size=64, gamma=0.99, gae_lambda=0.95, clip=0.2, ent_coef=0.0,
                 vf_coef=0.5, clip_vloss=True, lr_actor=3e-4, lr_critic=3e-4, anneal_lr=True,
                 max_grad_norm=0.5, adam_eps=1e-5, init_log_std=0.0, normalize_obs=True,
                 scale_rewards=True, dtype="float64", returns="gae", fixed_std=None,
                 std_decay=None, tanh_mean=False):
        self.config = {k: v for k, v in locals().items() if k != "self"}   # what save() keeps
        self.config.update(hidden=tuple(hidden), dtype=str(np.dtype(dtype)),   # JSON's kinds
                           std_decay=None if std_decay is None else tuple(std_decay))
        for name, value in self.config.items():
            setattr(self, name, value)
        if min(obs_dim, act_dim, rollout_steps, epochs, minibatch_size) < 1:
            raise ValueError("obs_dim, act_dim, rollout_steps, epochs and minibatch_size "
                             "must be positive")
        if returns not in self.RETURNS:
            raise ValueError(f"returns must be one of {self.RETURNS}, got {returns!r}")
        if not (fixed_std is None or fixed_std > 0):
            raise ValueError("fixed_std must be positive (or None)")
        if std_decay is not None and (fixed_std is None or len(std_decay) != 3
                                      or not std_decay[1] > 0):
            raise ValueError("std_decay is (step, every, floor) for a fixed_std")
        init, self.rng = random_stream(seed, 0), random_stream(seed, 1)   # weights, samples
        sizes = (obs_dim, *hidden)
        self.actor = MLP((*sizes, act_dim), 0.01, init, dtype)
        self.critic = MLP((*sizes, 1), 1.0, init, dtype)
        self.log_std = np.full(act_dim, float(init_log_std if fixed_std is None
                                              else np.log(fixed_std)))
        self.log_std_grad = np.zeros(act_dim)
        # A fixed std is no parameter: the actor's optimiser leaves it alone.
        learned = [self.actor.params] + [self.log_std] * (fixed_std is None)
        self.actor_opt = Adam(learned, lr_actor, eps=adam_eps)
        self.critic_opt = Adam([self.critic.params], lr_critic, eps=adam_eps)
        self.obs_rms = RunningMeanStd((obs_dim,))
        self.ret_rms = RunningMeanStd()
        self.total_steps = 0

    # -- using the policy ----------------------------------------------------------------
    def _check_obs(self, obs):
        obs = np.asarray(obs, dtype=float)
        if obs.shape[-1:] != (self.obs_dim,) or obs.ndim > 2 or not np.all(np.isfinite(obs)):
            raise ValueError(f"observation must be finite (no NaN or inf) with shape "
                             f"({self.obs_dim},) or (batch, {self.obs_dim}), got {obs.shape}")
        return obs

    def normalize(self, obs):
        """Observations as the networks see them: standardised by the running statistics
        (clipped at +-10) with normalize_obs, else unchanged."""
        if not self.normalize_obs:
            return obs
        return clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8), -10.0, 10.0)

    def act(self, obs, deterministic=True):
        """The policy's action for one observation (obs_dim,) or a batch (n, obs_dim):
        the mean if deterministic, else a sample; clipped to [-1, 1]."""
        obs = self._check_obs(obs)
        mean = self.mean(self.normalize(np.atleast_2d(obs)))[0]
        if not deterministic:
            mean = mean + np.exp(self.log_std) * self.rng.standard_normal(mean.shape)
        a = np.clip(mean, -1.0, 1.0)
        return a[0] if obs.ndim == 1 else a

    def mean(self, x):       # the policy's mean for normalised x, and the actor's cache
        out, cache = self.actor.forward(x)
        return (np.tanh(out) if self.tanh_mean else out), cache

    def current_std(self):
        """The fixed std after std_decay's steps so far (PPO-PyTorch rounds it to 4 digits)."""
        if self.std_decay is None:
            return self.fixed_std
        step, every, floor = self.std_decay
        return max(floor, round(self.fixed_std - step * (self.total_steps // every), 4))

    def value(self, obs):    # the critic's V(s) for raw observations (obs_dim,) or (n, obs_dim)
        return self.critic.forward(self.normalize(self._check_obs(np.atleast_2d(obs))))[0][:, 0]

    # -- the loss and its gradient -------------------------------------------------------
    def loss_and_grad(self, obs, act, old_logp, adv, ret, old_val):
        """PPO loss on one minibatch (obs already normalised); writes gradients into the
        networks' grad buffers and self.log_std_grad. Returns the loss and diagnostics.

        L = -mean(min(rho A, clip(rho, 1-eps, 1+eps) A)) + vf_coef L_V - ent_coef H,
        rho = exp(log pi(a|s) - log pi_old(a|s)), L_V = mean((V - R)^2) / 2, or with clip_vloss
        mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)) / 2, V_old the
        rollout's values (old_val)."""
        n = len(obs)
        mean, a_cache = self.mean(obs)
        v, c_cache = self.critic.forward(obs)
        std = np.exp(self.log_std)
        z = (act - mean) / std
        logp = -0.5 * np.sum(z ** 2, axis=1) - np.sum(self.log_std) - 0.5 * self.act_dim * LOG_2PI
        diff = logp - old_logp
        ratio, log_ratio = np.exp(diff), diff.astype(np.float64)
        clipped = np.clip(ratio, 1 - self.clip, 1 + self.clip)
        pg_loss = -np.mean(np.minimum(ratio * adv, clipped * adv))
        v_err = v[:, 0] - ret
        if self.clip_vloss:
            # CleanRL's: the larger loss of V and of V clipped to within clip of the rollout's;
            # the gradient flows through the larger (the clipped one has none where it binds).
            moved = np.clip(v[:, 0] - old_val, -self.clip, self.clip)
            clipped_err = old_val + moved - ret
            larger = v_err ** 2 >= clipped_err ** 2
            v_loss = 0.5 * np.mean(np.maximum(v_err ** 2, clipped_err ** 2))
            inside = np.abs(v[:, 0] - old_val) <= self.clip
            v_err = np.where(larger, v_err, clipped_err * inside)
        else:
            v_loss = 0.5 * np.mean(v_err ** 2)
        entropy = np.sum(self.log_std) + 0.5 * self.act_dim * (1 + LOG_2PI)
        loss = pg_loss + self.vf_coef * v_loss - self.ent_coef * entropy
        # The min() passes the gradient of the unclipped term when it is the smaller one.
        dlogp = -(adv * ratio * (ratio * adv <= clipped * adv)) / n
        dmean = dlogp[:, None] * z / std                              # dlogp/dmean = z / std
        if self.tanh_mean:
            dmean = dmean * (1.0 - mean ** 2)                         # tanh' = 1 - tanh^2
        self.actor.backward(a_cache, dmean)
        self.log_std_grad[:] = dlogp @ (z ** 2 - 1) - self.ent_coef   # dlogp/dlog_std = z^2 - 1
        self.critic.backward(c_cache, (self.vf_coef * v_err / n)[:, None])
        # KL(old || new) from the log-probabilities in float64 (the ratio underflows in float32):
        # CleanRL's mean((rho - 1) - log rho), and Spinning Up's mean(log pi_old - log pi).
        stats = {"pg_loss": pg_loss, "v_loss": v_loss, "entropy": entropy,
                 "approx_kl": float(np.mean(np.expm1(log_ratio) - log_ratio)),
                 "sample_kl": -float(np.mean(log_ratio)),
                 "clip_frac": float(np.mean(np.abs(ratio - 1) > self.clip))}
        return loss, stats

    def gradients(self):
        """Copies of the gradients the last loss_and_grad left: {"actor", "log_std", "critic"}."""
        return {"actor": self.actor.grad.copy(), "log_std": self.log_std_grad.copy(),
                "critic": self.critic.grad.copy()}

    def apply_gradients(self):
        """One optimiser step on the gradients the last loss_and_grad left, as update takes it:
        their joint norm clipped to max_grad_norm first (in place), then Adam on each network."""
        actor_grads = [self.actor.grad] + [self.log_std_grad] * (self.fixed_std is None)
        stepped = [self.critic.grad] + actor_grads
        if self.max_grad_norm is not None:
            clip_grad_norm(stepped, self.max_grad_norm)
        self.actor_opt.step(actor_grads)
        self.critic_opt.step([self.critic.grad])

    def update(self, obs, act, logp, adv, ret, val):
        """epochs passes of minibatch gradient steps over one rollout (flattened arrays: the
        observations as the networks saw them, actions, their log-probabilities, advantages,
        the critic's targets and its values at the rollout), each pass in a new random order;
        a full batch (minibatch_size >= the rollout) keeps the rollout's order, as PPO-PyTorch
        does. Returns the steps' mean diagnostics."""
        n, stats = len(obs), []
        obs = np.asarray(obs, self.actor.dtype)     # once, not at every forward pass
        for _ in range(self.epochs):
            if self.minibatch_size >= n:    # a shuffle would change only the rounding
                batches = [slice(None)]
            else:
                order, size = self.rng.permutation(n), self.minibatch_size
                batches = [order[i:i + size] for i in range(0, n, size)]
            for idx in batches:
                a = adv[idx]
                if self.returns != "normalized_mc":    # CleanRL's (PPO-PyTorch's: the returns)
                    a = (a - a.mean()) / (a.std(ddof=1) + 1e-8)   # torch's std: unbiased
                loss, s = self.loss_and_grad(obs[idx], act[idx], logp[idx], a, ret[idx],
                                             val[idx])
                if not np.isfinite(loss):
                    raise FloatingPointError(f"PPO loss became {loss} after {self.total_steps} "
                                             "steps; training stopped")
                self.apply_gradients()
                stats.append(s)
        if not all(np.isfinite(p).all() for p in (self.actor.params, self.critic.params,
                                                  self.log_std)):
            raise FloatingPointError(f"a PPO parameter became NaN or inf after "
                                     f"{self.total_steps} steps; training stopped")
        out = {k: float(np.mean([s[k] for s in stats])) for k in stats[0]}
        return {**out, "policy_steps": len(stats), "std": float(np.exp(self.log_std).mean())}

    # -- training ------------------------------------------------------------------------
    def rollout_plan(self, total_steps, num_envs):
        """What learn() runs for total_steps over num_envs envs: (steps per env in a rollout,
        updates), whole updates of rollout_steps // num_envs each (at least one)."""
        per_env = max(1, self.rollout_steps // num_envs)
        return per_env, max(1, total_steps // (per_env * num_envs))

    def learn(self, env, total_steps, callback=None, log_every=1, seed=None):
        """Train for total_steps environment steps. env: a Gymnasium-style env, a list of them,
        or a vector env (num_envs, batched reset/step, same-step autoreset with
        info["final_obs"]). Prints progress every log_every updates (0: never); callback(agent,
        entry) after every update, False stops training. Returns one dict per update. A second
        call (or one after PPO.load) goes on from where training stopped, the env reset; with
        anneal_lr its rates' schedule starts again, as SB3's reset_num_timesteps=True does."""
        if not hasattr(env, "num_envs"):     # not a vector env: a list of envs, or one
            env = ListVecEnv(env if isinstance(env, (list, tuple)) else [env])
        n_env = env.num_envs
        T, n_updates = self.rollout_plan(total_steps, n_env)
        obs = self._check_obs(env.reset(seed=self.seed if seed is None else seed)[0])
        if obs.shape != (n_env, self.obs_dim):
            raise ValueError(f"env.reset returned observations of shape {obs.shape}, "
                             f"expected ({n_env}, {self.obs_dim})")
        ep_return, ep_disc_return = np.zeros(n_env), np.zeros(n_env)
        history, episodes, t_start = [], 0, time.perf_counter()
        buf = {k: np.zeros((T, n_env) + s) for k, s in
               (("obs", (self.obs_dim,)), ("act", (self.act_dim,)), ("eps", (self.act_dim,)),
                ("rew", ()), ("val", ()), ("end_val", ()), ("end", ()))}
        for update in range(n_updates):
            if self.anneal_lr:
                frac = 1.0 - update / n_updates
                self.actor_opt.lr, self.critic_opt.lr = frac * self.lr_actor, frac * self.lr_critic
            if self.fixed_std is not None:
                self.log_std[:] = np.log(self.current_std())
            finished, t0 = [], time.perf_counter()
            std = np.exp(self.log_std)     # fixed during a rollout
            for t in range(T):
                if self.normalize_obs:
                    self.obs_rms.update(obs)
                x = self.normalize(obs)
                mean = self.mean(x)[0]
                eps = self.rng.standard_normal(mean.shape)
                act = mean + std * eps
                buf["obs"][t], buf["act"][t], buf["eps"][t] = x, act, eps
                buf["val"][t] = self.critic.forward(x)[0][:, 0]
                obs, rew, term, trunc, info = env.step(clip(act, -1.0, 1.0))
                obs, rew = np.asarray(obs, dtype=float), np.asarray(rew, dtype=float)
                if obs.shape != (n_env, self.obs_dim):
                    raise ValueError(f"env.step returned observations of shape {obs.shape}, "
                                     f"expected ({n_env}, {self.obs_dim})")
                ep_return += rew
                if self.scale_rewards:
                    ep_disc_return = ep_disc_return * self.gamma + rew
                    self.ret_rms.update(ep_disc_return)
                    rew = clip(rew / np.sqrt(self.ret_rms.var + 1e-8), -10.0, 10.0)
                end = term | trunc
                if end.any():   # the value after an episode's last step: 0, or V(final obs)
                    final = self.normalize(info["final_obs"][end])
                    buf["end_val"][t, end] = np.where(term[end], 0.0,
                                                      self.critic.forward(final)[0][:, 0])
                    finished.extend(ep_return[end])
                    ep_return[end], ep_disc_return[end] = 0.0, 0.0
                buf["rew"][t], buf["end"][t] = rew, end
            if not (np.all(np.isfinite(buf["obs"])) and np.all(np.isfinite(obs))):
                raise ValueError("the environment returned an observation with NaN or inf")
            # The std is fixed during a rollout: all its actions' log-probabilities at once.
            logp = (-0.5 * np.sum(buf["eps"] ** 2, axis=2)
                    + (-np.sum(self.log_std) - 0.5 * self.act_dim * LOG_2PI))
            # Within an episode the next state's value is the next step's; at its end, end_val.
            val = buf["val"]
            next_val = np.vstack([val[1:], self.value(obs)[None]])
            next_val = np.where(buf["end"] > 0, buf["end_val"], next_val)
            self.total_steps += T * n_env
            episodes += len(finished)
            # An env whose share of the rollout ends inside an episode: GAE's targets bootstrap
            # it from V(obs), PPO-PyTorch's Monte Carlo returns do not (a cut without bootstrap).
            cut = int(np.sum(buf["end"][-1] == 0)) * (self.returns == "normalized_mc")
            adv, ret = self.targets(buf["rew"], val, next_val, buf["end"])
            flat = lambda a: a.reshape(T * n_env, *a.shape[2:])
            stats = self.update(flat(buf["obs"]), flat(buf["act"]), flat(logp),
                                flat(adv), flat(ret), flat(val))
            v, r = val.ravel(), ret.ravel()
            entry = {"steps": self.total_steps, "episodes": episodes, "unbootstrapped_cuts": cut,
                     "mean_return": float(np.mean(finished)) if finished else float("nan"),
                     "explained_var": float(1 - np.var(r - v) / (np.var(r) + 1e-12)),
                     "sps": T * n_env / (time.perf_counter() - t0),
                     "time": time.perf_counter() - t_start, **stats}
            history.append(entry)
            if log_every and (update % log_every == 0 or update == n_updates - 1):
                ended = f"return {entry['mean_return']:9.3f}" if finished else "no episode ended"
                print(f"steps {entry['steps']:>8d}  episodes {episodes:>6d}  {ended}  std "
                      f"{entry['std']:.3g}  kl {entry['approx_kl']:.4f}  clip "
                      f"{entry['clip_frac']:.3f}  expl.var {entry['explained_var']:6.3f}  "
                      f"{entry['sps']:7.0f} steps/s", flush=True)
            if callback is not None and callback(self, entry) is False:
                break
        return history

    def targets(self, rew, val, next_val, end):
        """The advantages and the critic's targets of a rollout (T, num_envs), as `returns`
        says. Monte Carlo returns are GAE's targets with lambda = 1 and every value zero (no
        bootstrap at a rollout's end), standardised with PyTorch's (unbiased) std as PPO-PyTorch
        does."""
        if self.returns == "gae":
            return compute_gae(rew, val, next_val, end, self.gamma, self.gae_lambda)
        zero = np.zeros_like(val)
        ret = compute_gae(rew, zero, zero, end, self.gamma, 1.0)[1]
        ret = (ret - ret.mean()) / (ret.std(ddof=1) + 1e-7)
        return ret - val, ret

    # -- saving --------------------------------------------------------------------------
    FORMAT = "ppo_numpy/2"

    def trained_arrays(self):
        """The arrays training changes, by name (the arrays themselves, not copies)."""
        out = {"actor": self.actor.params, "critic": self.critic.params, "log_std": self.log_std,
               "obs_mean": self.obs_rms.mean, "obs_var": self.obs_rms.var}
        for name, opt in (("actor_opt", self.actor_opt), ("critic_opt", self.critic_opt)):
            out.update({f"{name}_{mv}{i}": a for i in range(len(opt.m))
                        for mv, a in (("m", opt.m[i]), ("v", opt.v[i]))})
        return out

    def arrays(self):
        """What save() writes: the format, the configuration, trained_arrays() and, as JSON,
        the numbers training needs to go on where it stopped (the statistics' counts, the
        return's statistics, Adam's step counts, the sampler's state, the steps trained)."""
        numbers = dict(obs_count=self.obs_rms.count, ret_mean=float(self.ret_rms.mean),
                       ret_var=float(self.ret_rms.var), ret_count=self.ret_rms.count,
                       actor_t=self.actor_opt.t, critic_t=self.critic_opt.t,
                       total_steps=self.total_steps, rng=self.rng.bit_generator.state)
        return {"format": np.array(self.FORMAT), "config": np.array(json.dumps(self.config)),
                "numbers": np.array(json.dumps(numbers)), **self.trained_arrays()}

    def save(self, path):    # one .npz file (NumPy adds .npz to a path without it)
        np.savez(path, **self.arrays())

    @classmethod
    def from_arrays(cls, data, source="the arrays"):
        """The agent that arrays() described, ready to act or to learn on (a ValueError if
        not). A ppo_numpy/1 file (before the training state and the value clip) acts only."""
        try:
            old = str(data["format"]) == "ppo_numpy/1"
            if not old and str(data["format"]) != cls.FORMAT:
                raise KeyError(f"format {str(data['format'])!r}, not {cls.FORMAT!r}")
            agent = cls(**({"clip_vloss": False} if old else {}),
                        **json.loads(str(data["config"])))
            for name, dst in agent.trained_arrays().items():
                if "opt_" in name and old:
                    continue
                if np.shape(data[name]) != dst.shape:
                    raise ValueError(f"{name} has shape {np.shape(data[name])}, expected "
                                     f"{dst.shape}")
                dst[...] = data[name]
            if old:
                agent.obs_rms.count = float(data["obs_count"])
                agent.ret_rms.var = float(data["ret_var"])
                return agent
            n = json.loads(str(data["numbers"]))
            agent.obs_rms.count, agent.ret_rms.count = n["obs_count"], n["ret_count"]
            agent.ret_rms.mean, agent.ret_rms.var = map(np.float64, (n["ret_mean"], n["ret_var"]))
            agent.actor_opt.t, agent.critic_opt.t = n["actor_t"], n["critic_t"]
            agent.rng.bit_generator.state, agent.total_steps = n["rng"], n["total_steps"]
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"{source} is not an agent written by PPO.save ({e})") from None
        return agent

    @classmethod
    def load(cls, path):    # the agent save() wrote
        return cls.from_arrays(read_npz(path, "PPO.save"), path)


def read_npz(path, writer):
    """Every array of an .npz file, as a dict; a ValueError naming `writer` if it is none."""
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError("an .npy array, not an .npz archive")
        with data:
            return dict(data)
    except (ValueError, EOFError, zipfile.BadZipFile) as e:
        # NumPy takes a file that is no archive for a pickle, and says how to load that
        why = "not an .npz archive" if "pickle" in str(e) else str(e)
        raise ValueError(f"{path} is not a file written by {writer} ({why})") from None
    except OSError as e:
        raise ValueError(f"{path} is not a file written by {writer} ({e})") from None
