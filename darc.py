"""DARC: a Context-based Echo State Network (stage 1) whose context a PPO agent modulates (stage 2).

Koulaeizadeh and Oztop, "Modulating Reservoir Dynamics via Reinforcement Learning for Efficient
Robot Skill Synthesis". This file holds the CESN, the tasks and the experiments; the arm is in
reacher2d.py and the PPO in ppo_numpy.py.
"""
import numpy as np

import ppo_numpy as ppo
import reacher2d as r2d


# ---------------------------------------------------------------------------------------
# Stage 1: the Context-based Echo State Network (paper Section 3.1)
# ---------------------------------------------------------------------------------------
class CESN:
    """A leaky-tanh reservoir driven by context c, feedback f and input u, with a linear readout.

    Eq. 1:  x_net = W_x x(t-1) + W_c c(t) + W_f f(t) + W_u u(t) + W_b
    Eq. 2:  x(t)  = (1 - alpha) x(t-1) + alpha tanh(x_net)
    Eq. 3:  W_out = Y X^T (X X^T + ridge I)^-1,   X's columns [1, x(t)], Y's columns y(t)
    Eq. 4:  y(t)  = W_out [1, x(t)]

    W_x is a fixed random matrix scaled to the given spectral radius (the echo-state property);
    W_c, W_f, W_u and the bias W_b (a constant input, which Eq. 1 leaves out) are fixed and
    uniform in [-scale, scale]. Context and feedback enter normalised to [-1, 1] over the
    ranges seen in the demonstrations (like the paper's Appendix table), so the scales are
    comparable. Everything is batched: the state is (batch, N) and a step is one matrix
    product for all episodes. `alpha` is the leak rate."""

    def __init__(self, n_context, n_feedback, n_output, n_input=0, n_reservoir=300,
                 spectral_radius=0.5, leak=1.0, context_scale=1.0, feedback_scale=1.0,
                 input_scale=1.0, bias_scale=0.2, ridge=1e-6, seed=0):
        if not 0 < leak <= 1:
            raise ValueError(f"leak must be in (0, 1], got {leak}")
        if n_reservoir < 1 or n_context < 0 or n_feedback < 0 or n_output < 1:
            raise ValueError("need n_reservoir >= 1, n_output >= 1 and non-negative input sizes")
        rng = np.random.default_rng(seed)
        W = rng.uniform(-1, 1, (n_reservoir, n_reservoir))
        self.W_x = W * (spectral_radius / np.max(np.abs(np.linalg.eigvals(W))))
        self.W_c = rng.uniform(-context_scale, context_scale, (n_reservoir, n_context))
        self.W_f = rng.uniform(-feedback_scale, feedback_scale, (n_reservoir, n_feedback))
        self.W_u = rng.uniform(-input_scale, input_scale, (n_reservoir, n_input))
        self.W_b = rng.uniform(-bias_scale, bias_scale, n_reservoir)
        self.n_output, self.W_out = int(n_output), None
        self.alpha, self.ridge = float(leak), float(ridge)
        # Affine maps of context and feedback to [-1, 1], set by fit().
        self.c_center, self.c_half = np.zeros(n_context), np.ones(n_context)
        self.f_center, self.f_half = np.zeros(n_feedback), np.ones(n_feedback)
        self.x = np.zeros((1, n_reservoir))

    n_reservoir = property(lambda self: self.W_x.shape[0])
    n_context = property(lambda self: self.W_c.shape[1])
    n_feedback = property(lambda self: self.W_f.shape[1])
    n_input = property(lambda self: self.W_u.shape[1])

    def reset(self, batch=None):
        """Zero the state for `batch` parallel episodes (None: one episode, state shape (1, N))."""
        self.x = np.zeros((1 if batch is None else batch, self.n_reservoir))

    def _inputs(self, name, v, n, batch):
        if n == 0:
            return None
        if v is None:
            raise ValueError(f"this CESN takes {name} of size {n}; got None")
        v = np.asarray(v, dtype=float)
        if v.shape[-1:] != (n,) or v.ndim > 2 or (v.ndim == 2 and v.shape[0] != batch):
            raise ValueError(f"{name} must have shape ({n},) or ({batch}, {n}), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} contains NaN or inf")
        return v

    def update(self, c, f=None, u=None):
        """Eq. 1-2: advance the reservoir state one step; returns the new state (batch, N)."""
        batch = self.x.shape[0]
        c = self._inputs("context", c, self.n_context, batch)
        f = self._inputs("feedback", f, self.n_feedback, batch)
        u = self._inputs("input", u, self.n_input, batch)
        x_net = self.x @ self.W_x.T + self.W_b
        if c is not None:
            x_net += ((c - self.c_center) / self.c_half) @ self.W_c.T
        if f is not None:
            x_net += ((f - self.f_center) / self.f_half) @ self.W_f.T
        if u is not None:
            x_net += u @ self.W_u.T
        self.x = (1 - self.alpha) * self.x + self.alpha * np.tanh(x_net)
        return self.x

    def readout(self, x):
        """Eq. 4: y = W_out [1, x] for states x of shape (batch, N)."""
        if self.W_out is None:
            raise ValueError("the CESN has no readout yet: call fit() first")
        return self.W_out[:, 0] + x @ self.W_out[:, 1:].T

    def step(self, c, f=None, u=None):
        """One closed-loop step: update the state with (c, f, u) and return y (batch, n_output)."""
        return self.readout(self.update(c, f, u))

    # -- stage-1 learning ----------------------------------------------------------------
    def fit(self, demos, washout=0, augment=None, copies=10, noise=0.05, seed=0):
        """Fit W_out by ridge regression on teacher-forced states of all demonstrations at once.

        demos: dicts with context (T, n_c), feedback (T, n_f), trajectory (T, n_out) as made
        by reacher2d.collect_demonstrations (plus "reference" (T, 2) for augment="relabel").
        augment (paper Appendix A) adds `copies` noisy copies of every episode whose feedback
        carries uniform noise of +-noise times each channel's range:
          "paper":   the outputs stay the clean demonstration;
          "relabel": the torque targets are the PD controller's action at the noisy state
                     (DART-style), so the readout learns to correct a perturbed arm.
        States of the first `washout` steps are left out of the regression."""
        C, F, Y, ref = self._stack(demos, augment)
        lo = lambda a: a.reshape(-1, a.shape[-1]).min(0)
        hi = lambda a: a.reshape(-1, a.shape[-1]).max(0)
        self.c_center, self.c_half = (hi(C) + lo(C)) / 2, np.maximum((hi(C) - lo(C)) / 2, 1e-3)
        if self.n_feedback:
            self.f_center, self.f_half = (hi(F) + lo(F)) / 2, np.maximum((hi(F) - lo(F)) / 2, 1e-3)
        if augment is not None:
            rng = np.random.default_rng(seed)
            f_range = 2 * self.f_half
            noisy = F[None] + rng.uniform(-1, 1, (copies,) + F.shape) * noise * f_range
            Yc = np.repeat(Y[None], copies, axis=0)
            if augment == "relabel":
                Yc[..., 2:4] = r2d.pd_action(noisy[..., :2], noisy[..., 2:4], ref[None])
            C = np.concatenate([C, np.repeat(C[None], copies, 0).reshape(-1, *C.shape[1:])])
            F = np.concatenate([F, noisy.reshape(-1, *F.shape[1:])])
            Y = np.concatenate([Y, Yc.reshape(-1, *Y.shape[1:])])
        # Accumulate X X^T and Y X^T step by step instead of storing every state.
        n = self.n_reservoir + 1
        XXt, YXt = np.zeros((n, n)), np.zeros((Y.shape[-1], n))
        self.reset(len(C))
        for t in range(C.shape[1]):
            x = self.update(C[:, t], F[:, t] if self.n_feedback else None)
            if t >= washout:
                X = np.hstack([np.ones((len(x), 1)), x])
                XXt += X.T @ X
                YXt += Y[:, t].T @ X
        # Eq. 3 without an inverse: solve (X X^T + ridge I) W_out^T = X Y^T.
        self.W_out = np.linalg.solve(XXt + self.ridge * np.eye(n), YXt.T).T
        self.reset()
        return self

    # -- saving --------------------------------------------------------------------------
    _ARRAYS = ("W_x", "W_c", "W_f", "W_u", "W_b", "W_out", "c_center", "c_half",
               "f_center", "f_half")

    def save(self, path):
        if self.W_out is None:
            raise ValueError("fit() the CESN before saving it")
        np.savez(path, format=np.array("darc.CESN/1"), alpha=self.alpha, ridge=self.ridge,
                 **{name: getattr(self, name) for name in self._ARRAYS})

    @classmethod
    def load(cls, path):
        try:
            data = np.load(path, allow_pickle=False)
            if str(data["format"]) != "darc.CESN/1":
                raise KeyError("format")
            arrays = {name: data[name] for name in cls._ARRAYS}
        except (KeyError, ValueError, OSError) as e:
            raise ValueError(f"{path} is not a file written by CESN.save ({e})") from None
        n = arrays["W_x"].shape[0]
        expected = {"W_x": (n, n), "W_c": (n,), "W_f": (n,), "W_u": (n,), "W_b": (n,),
                    "W_out": (arrays["W_out"].shape[0], n + 1)}
        for name, shape in expected.items():
            if arrays[name].shape[:len(shape)] != shape:
                raise ValueError(f"{path}: {name} has shape {arrays[name].shape}, which does "
                                 f"not fit a reservoir of {n} units")
        cesn = cls(arrays["W_c"].shape[1], arrays["W_f"].shape[1], arrays["W_out"].shape[0],
                   arrays["W_u"].shape[1], n_reservoir=n, leak=float(data["alpha"]),
                   ridge=float(data["ridge"]))
        for name, value in arrays.items():
            setattr(cesn, name, value)
        return cesn

    def _stack(self, demos, augment):
        if augment not in (None, "paper", "relabel"):
            raise ValueError(f"augment must be None, 'paper' or 'relabel', got {augment!r}")
        if len(demos) == 0:
            raise ValueError("fit() needs at least one demonstration")
        if augment is not None and self.n_feedback == 0:
            raise ValueError("feedback augmentation needs a CESN with feedback")
        try:
            C = np.stack([d["context"] for d in demos]).astype(float)
            F = np.stack([d["feedback"] for d in demos]).astype(float)
            Y = np.stack([d["trajectory"] for d in demos]).astype(float)
            ref = np.stack([d["reference"] for d in demos]) if augment == "relabel" else None
        except KeyError as e:
            raise ValueError(f"a demonstration lacks the key {e}") from None
        except ValueError as e:
            raise ValueError(f"demonstrations must all have the same length ({e})") from None
        if C.shape[-1] != self.n_context or Y.shape[-1] != self.n_output:
            raise ValueError(f"demonstrations have context size {C.shape[-1]} and output size "
                             f"{Y.shape[-1]}; the CESN expects {self.n_context} and "
                             f"{self.n_output}")
        if self.n_feedback and F.shape[-1] != self.n_feedback:
            raise ValueError(f"demonstration feedback has size {F.shape[-1]}, expected "
                             f"{self.n_feedback}")
        return C, F, Y, ref


# ---------------------------------------------------------------------------------------
# Tasks (paper Sections 4-5, rewards of Eq. 5 and Table 3)
# ---------------------------------------------------------------------------------------
OBSTACLE = r2d.Obstacle((0.15, 0.05), 0.02)
TASKS = {   # steps per episode, decision period k, reward constants of Table 3
    "reach":    dict(steps=50, k=25, alpha=-1.0, beta=2.0, gamma=100.0, c=100.0, eta=None,
                     obstacle=None),
    "obstacle": dict(steps=100, k=5, alpha=-0.5, beta=1.0, gamma=100.0, c=100.0, eta=None,
                     obstacle=OBSTACLE),
    "circle":   dict(steps=300, k=5, alpha=-0.01, beta=0.01, gamma=None, c=10.0, eta=100.0,
                     obstacle=OBSTACLE),
}
STAY_RADIUS, SUCCESS_RADIUS, COLLISION_PENALTY = 0.005, 0.01, -10.0
CONTEXT_RANGE = 0.2   # m: DARC's action a in [-1, 1]^2 sets the context c = target + 0.2 a


def running_reward(task, distance, collision):
    """Eq. 5: R_run = alpha r_d + beta r_s + r_o (r_s = 1 within 5 mm, r_o = -10 in collision)."""
    return (task["alpha"] * distance + task["beta"] * (distance < STAY_RADIUS)
            + COLLISION_PENALTY * collision)


def terminal_reward(task, final_distance, path_length, mean_error):
    """Reaching: c - gamma L if the final distance is under 1 cm (else 0); tracking: c - eta p_e."""
    if task["eta"] is not None:
        return task["c"] - task["eta"] * mean_error
    return np.where(final_distance < SUCCESS_RADIUS, task["c"] - task["gamma"] * path_length, 0.0)


class TaskEnv:
    """num_envs arms doing one task, as a vector env that ppo_numpy.PPO.learn accepts.

    With a CESN (DARC) the action a in [-1, 1]^2 sets the context c = target(t) + CONTEXT_RANGE a,
    held for k control steps while the CESN drives the arm with its torque outputs; a = 0 is
    the CESN alone. Without one (the PPO baseline) the action is the torque, held for k steps.
    The observation is the paper's state [cos q, sin q, q, qdot, p_target, p_tip] (reacher2d's
    order) and the reward of one decision is the task's reward summed over its k steps.
    Episodes end at the task's horizon (terminated: the task is finite-horizon and pays its
    terminal reward there) and restart at once with a new target (same-step autoreset, the last
    observation in info["final_obs"]).

    goals: (n, 2) static targets, or (n, steps, 2) moving ones. Training draws one at random for
    each episode; evaluate() runs each goal once."""

    def __init__(self, task, goals, num_envs=16, cesn=None, k=None, seed=0):
        self.task = TASKS[task] if isinstance(task, str) else task
        self.steps, self.k = self.task["steps"], k or self.task["k"]
        if self.steps % self.k:
            raise ValueError(f"k={self.k} must divide the episode length {self.steps}")
        goals = np.asarray(goals, float)
        if goals.ndim == 2:
            goals = np.repeat(goals[:, None], self.steps, axis=1)
        if goals.ndim != 3 or goals.shape[1:] != (self.steps, 2):
            raise ValueError(f"goals must have shape (n, 2) or (n, {self.steps}, 2)")
        self.goals, self.cesn, self.num_envs = goals, cesn, num_envs
        self.rng = np.random.default_rng(seed)
        self.arms = [r2d.Reacher2D(obstacle=self.task["obstacle"]) for _ in range(num_envs)]
        self.goal_index = np.zeros(num_envs, int)
        self.t = np.zeros(num_envs, int)
        self.tip = np.zeros((num_envs, 2))
        self.path_length, self.error_sum = np.zeros(num_envs), np.zeros(num_envs)

    def _start(self, i, goal_index):
        self.goal_index[i], self.t[i] = goal_index, 0
        self.arms[i].reset(options={"target": self.goals[goal_index, 0]})
        self.tip[i], self.path_length[i], self.error_sum[i] = self.arms[i].fingertip, 0.0, 0.0
        if self.cesn is not None:
            self.cesn.x[i] = 0.0

    def _obs(self):
        q = np.array([arm.q for arm in self.arms])
        qdot = np.array([arm.qdot for arm in self.arms])
        goal = self.goals[self.goal_index, np.minimum(self.t, self.steps - 1)]
        return np.hstack([np.cos(q), np.sin(q), q, qdot, goal, self.tip])

    def reset(self, seed=None, goal_indices=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if self.cesn is not None:
            self.cesn.reset(self.num_envs)
        if goal_indices is None:
            goal_indices = self.rng.integers(len(self.goals), size=self.num_envs)
        for i, g in enumerate(goal_indices):
            self._start(i, g)
        return self._obs(), {}

    def step(self, action, autoreset=True):
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        if a.shape != (self.num_envs, 2) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite with shape ({self.num_envs}, 2)")
        reward, hits, tips = np.zeros(self.num_envs), np.zeros(self.num_envs, int), []
        rows = np.arange(self.num_envs)
        for _ in range(self.k):
            goal = self.goals[self.goal_index, self.t]
            if self.cesn is None:
                u = a
            else:
                f = np.array([np.concatenate([arm.q, arm.qdot]) for arm in self.arms])
                y = self.cesn.step(goal + CONTEXT_RANGE * a, f if self.cesn.n_feedback else None)
                u = np.clip(y[:, 2:4], -1.0, 1.0)
            hit = np.zeros(self.num_envs, bool)
            for i, arm in enumerate(self.arms):
                arm.step(u[i])
                hit[i] = arm.in_collision()
            tip = np.array([arm.fingertip for arm in self.arms])
            distance = np.linalg.norm(tip - goal, axis=1)
            self.path_length += np.linalg.norm(tip - self.tip, axis=1)
            self.error_sum += distance
            self.tip, self.t = tip, self.t + 1
            reward += running_reward(self.task, distance, hit)
            hits += hit
            tips.append(tip)
        done = self.t >= self.steps
        reward[done] += terminal_reward(self.task, distance, self.path_length,
                                        self.error_sum / self.steps)[done]
        info = {"distance": distance, "collision_steps": hits, "tips": np.array(tips),
                "path_length": self.path_length.copy()}
        obs = self._obs()
        if done.any() and autoreset:
            info["final_obs"] = np.where(done[:, None], obs, np.nan)
            for i in rows[done]:
                self._start(i, self.rng.integers(len(self.goals)))
            obs = self._obs()
        return obs, reward, done, np.zeros(self.num_envs, bool), info


def evaluate(policy, task, goals, cesn=None, k=None):
    """Run one episode per goal with policy(obs) -> actions (n, 2) (None: zero actions, i.e. the
    CESN alone). Returns a dict of per-episode arrays: final_distance, path_length,
    collision_steps, return, and the fingertip paths (n, steps + 1, 2)."""
    env = TaskEnv(task, goals, num_envs=len(goals), cesn=cesn, k=k)
    obs, _ = env.reset(goal_indices=np.arange(len(goals)))
    paths, total = [env.tip[None].copy()], np.zeros(len(goals))
    collisions = np.zeros(len(goals), int)
    for _ in range(env.steps // env.k):
        action = np.zeros((len(goals), 2)) if policy is None else policy(obs)
        obs, reward, done, _, info = env.step(action, autoreset=False)
        total += reward
        collisions += info["collision_steps"]
        paths.append(info["tips"])
    return {"final_distance": info["distance"], "path_length": info["path_length"],
            "collision_steps": collisions, "return": total,
            "paths": np.concatenate(paths).transpose(1, 0, 2)}


# ---------------------------------------------------------------------------------------
# Stage 2: PPO learns the context (DARC) or the torques (the PPO baseline)
# ---------------------------------------------------------------------------------------
PPO_CONFIG = dict(hidden=(64, 64), epochs=10, minibatch_size=64, gamma=0.99, gae_lambda=0.95,
                  lr_actor=3e-4, lr_critic=3e-4, init_log_std=-0.5)


def train(task, goals, episodes, cesn=None, k=None, seed=0, num_envs=32, log_every=5,
          **ppo_kw):
    """Train PPO on the task for `episodes` episodes: DARC if cesn is given, else the torque
    baseline. Returns the agent and its history (one entry per PPO update)."""
    env = TaskEnv(task, goals, num_envs=num_envs, cesn=cesn, k=k, seed=seed)
    decisions = env.steps // env.k
    config = {**PPO_CONFIG, "rollout_steps": max(num_envs, min(2048, 8 * num_envs * decisions)),
              **ppo_kw}
    agent = ppo.PPO(r2d.OBS_DIM, r2d.ACT_DIM, seed=seed, **config)
    history = agent.learn(env, episodes * decisions, log_every=log_every, seed=seed)
    return agent, history
