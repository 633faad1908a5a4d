"""DARC: a Context-based Echo State Network (stage 1) whose context a PPO agent modulates (stage 2).

Koulaeizadeh and Oztop, "Modulating Reservoir Dynamics via Reinforcement Learning for Efficient
Robot Skill Synthesis". This file holds the paper's method (the CESN, the tasks, stage 2's
training), then the project's additions, the experiments, figures and command line; the arm is
in reacher2d.py and the PPO in ppo_numpy.py.
"""
import argparse
import copy
import json
import multiprocessing
import os
import re
import sys
import time

import numpy as np

import ppo_numpy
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

    W_x is random, scaled to the given spectral radius (the echo-state property); W_c, W_f, W_u
    and the bias W_b (a constant input, which Eq. 1 leaves out) are uniform in [-scale, scale].
    Context and feedback enter normalised to [-1, 1] over the demonstrations' ranges (like the
    paper's Appendix table), so the scales are comparable. The state is (batch, N): a step is one
    matrix product for all episodes. Eq. 2's alpha, the leak rate, is `leak` here (alpha
    names a reward weight in Eq. 5)."""

    def __init__(self, n_context, n_feedback, n_output, n_input=0, n_reservoir=300,
                 spectral_radius=0.5, leak=1.0, context_scale=1.0, feedback_scale=1.0,
                 input_scale=1.0, bias_scale=0.2, ridge=1e-6, seed=0):
        self.config = {k: v for k, v in locals().items() if k != "self"}   # what save() keeps
        if not 0 < leak <= 1:
            raise ValueError(f"leak must be in (0, 1], got {leak}")
        if n_reservoir < 1 or n_context < 0 or n_feedback < 0 or n_output < 1:
            raise ValueError("need n_reservoir >= 1, n_output >= 1 and non-negative input sizes")
        rng = np.random.default_rng(seed)
        W = rng.uniform(-1, 1, (n_reservoir, n_reservoir))
        # The eigenvalue solver's last digits depend on the BLAS's thread count: rounded, the
        # radius (and so W_x) is the same for a seed whatever the machine runs with.
        radius = float(f"{np.max(np.abs(np.linalg.eigvals(W))):.10g}")
        self.W_x = W * (spectral_radius / radius)
        self.W_c = rng.uniform(-context_scale, context_scale, (n_reservoir, n_context))
        self.W_f = rng.uniform(-feedback_scale, feedback_scale, (n_reservoir, n_feedback))
        self.W_u = rng.uniform(-input_scale, input_scale, (n_reservoir, n_input))
        self.W_b = rng.uniform(-bias_scale, bias_scale, n_reservoir)
        self.n_output, self.W_out = int(n_output), None
        self.leak, self.ridge = float(leak), float(ridge)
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

    def _inputs(self, name, v, n, lead):
        """v as a finite float array of shape lead + (n,), or (n,) for every row; None if the
        CESN takes no such input."""
        if n == 0:
            return None
        v = np.asarray(np.nan if v is None else v, dtype=float)
        if v.shape not in ((n,), (*lead, n)) or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite with shape {(*lead, n)} or ({n},), got "
                             f"{v.tolist() if v.ndim == 0 else v.shape}")
        return v

    def _drive(self, c, f, u):
        """The inputs' part of Eq. 1, W_b + W_c c + W_f f + W_u u, for any leading shape."""
        drive = self.W_b
        if c is not None:
            drive = drive + ((c - self.c_center) / self.c_half) @ self.W_c.T
        if f is not None:
            drive = drive + ((f - self.f_center) / self.f_half) @ self.W_f.T
        if u is not None:
            drive = drive + u @ self.W_u.T
        return drive

    def _advance(self, drive):
        """Eq. 1-2 given the inputs' drive:
        x(t) = (1 - leak) x(t-1) + leak tanh(W_x x(t-1) + drive)."""
        self.x = (1 - self.leak) * self.x + self.leak * np.tanh(self.x @ self.W_x.T + drive)
        return self.x

    def update(self, c, f=None, u=None):
        """Eq. 1-2: advance the reservoir state one step; returns the new state (batch, N)."""
        lead = self.x.shape[:1]
        c = self._inputs("context", c, self.n_context, lead)
        f = self._inputs("feedback", f, self.n_feedback, lead)
        u = self._inputs("input", u, self.n_input, lead)
        return self._advance(self._drive(c, f, u))

    def readout(self, x):
        """Eq. 4: y = W_out [1, x] for states x of shape (..., N)."""
        if self.W_out is None:
            raise ValueError("the CESN has no readout yet: call fit() first")
        return self.W_out[:, 0] + x @ self.W_out[:, 1:].T

    def step(self, c, f=None, u=None):
        """One closed-loop step: update the state with (c, f, u) and return y (batch, n_output)."""
        return self.readout(self.update(c, f, u))

    def fit(self, demos, washout=0, augment=None, copies=10, noise=0.05, seed=0):
        """Fit W_out by ridge regression on teacher-forced states of all demonstrations at once.

        demos: dicts with context (T, n_c), feedback (T, n_f), trajectory (T, n_out) as made
        by reacher2d.collect_demonstrations (plus "reference" (T, 2) for augment="relabel",
        and "input" (T, n_input), Eq. 1's u(t), for a CESN with n_input > 0).
        augment (paper Appendix A) adds `copies` noisy copies of every episode whose feedback
        carries uniform noise of +-noise times each channel's range:
          "paper":   the outputs stay the clean demonstration;
          "relabel": the torque targets are the PD controller's action at the noisy state
                     (DART-style), so the readout learns to correct a perturbed arm.
        States of the first `washout` steps are left out of the regression."""
        C, F, U, Y, ref = self._stack(demos, augment)

        def center_half(a):    # the affine map of a's range onto [-1, 1]
            lo, hi = a.reshape(-1, a.shape[-1]).min(0), a.reshape(-1, a.shape[-1]).max(0)
            return (hi + lo) / 2, np.maximum((hi - lo) / 2, 1e-3)
        self.c_center, self.c_half = center_half(C)
        if self.n_feedback:
            self.f_center, self.f_half = center_half(F)
        if augment is not None:
            rng = np.random.default_rng(seed)
            noisy = F[None] + rng.uniform(-1, 1, (copies,) + F.shape) * noise * (2 * self.f_half)
            Yc = np.repeat(Y[None], copies, axis=0)
            if augment == "relabel":
                Yc[..., 2:4] = r2d.pd_action(noisy[..., :2], noisy[..., 2:4], ref[None])
            # The episodes, then their copies: (1 + copies) x as many rows.
            extend = lambda a, more: np.concatenate([a, more.reshape(-1, *a.shape[1:])])
            C = extend(C, np.repeat(C[None], copies, 0))
            U = None if U is None else extend(U, np.repeat(U[None], copies, 0))
            F, Y = extend(F, noisy), extend(Y, Yc)
        # Accumulate X X^T and Y X^T step by step instead of storing every state.
        n = self.n_reservoir + 1
        XXt, YXt = np.zeros((n, n)), np.zeros((Y.shape[-1], n))
        self.reset(len(C))
        at = lambda a, t: None if a is None else a[:, t]
        for t in range(C.shape[1]):
            x = self._advance(self._drive(C[:, t], at(F, t), at(U, t)))
            if t >= washout:
                X = np.hstack([np.ones((len(x), 1)), x])
                XXt += X.T @ X
                YXt += Y[:, t].T @ X
        # Eq. 3 without an inverse: solve (X X^T + ridge I) W_out^T = X Y^T.
        self.W_out = np.linalg.solve(XXt + self.ridge * np.eye(n), YXt.T).T
        self.reset()
        return self

    def _stack(self, demos, augment):
        """The demonstrations' context, feedback, input, trajectory and reference, each
        (episodes, T, n); None for what this CESN and augment do not take."""
        if augment not in (None, "paper", "relabel"):
            raise ValueError(f"augment must be None, 'paper' or 'relabel', got {augment!r}")
        if len(demos) == 0:
            raise ValueError("fit() needs at least one demonstration")
        if augment is not None and self.n_feedback == 0:
            raise ValueError("feedback augmentation needs a CESN with feedback")
        sizes = {"context": self.n_context, "feedback": self.n_feedback, "input": self.n_input,
                 "trajectory": self.n_output, "reference": 2 * (augment == "relabel")}
        out = []
        for key, n in sizes.items():
            if n == 0 and key not in ("context", "trajectory"):
                out.append(None)
                continue
            try:
                a = np.stack([d[key] for d in demos]).astype(float)
            except (KeyError, ValueError) as e:
                raise ValueError(f"every demonstration needs a {key} of the same length "
                                 f"({e!r})") from None
            if a.ndim != 3 or a.shape[-1] != n or not np.isfinite(a).all():
                raise ValueError(f"every demonstration's {key} must be a finite (T, {n}) "
                                 f"array for this CESN, got shape {a.shape[1:]}")
            out.append(a)
        return out

    # The fixed weights follow from the configuration and its seed; what fit() computed is
    # stored (its last digits depend on the BLAS's thread count, so it is not refitted).
    _FITTED = ("W_out", "c_center", "c_half", "f_center", "f_half")

    def save(self, path):
        if self.W_out is None:
            raise ValueError("fit() the CESN before saving it")
        np.savez(path, format=np.array("darc.CESN/2"), config=np.array(json.dumps(self.config)),
                 **{name: getattr(self, name) for name in self._FITTED})

    @classmethod
    def load(cls, path):
        try:
            data = np.load(path, allow_pickle=False)
            if str(data["format"]) != "darc.CESN/2":
                raise KeyError("format")
            cesn = cls(**json.loads(str(data["config"])))
            shapes = {"W_out": (cesn.n_output, cesn.n_reservoir + 1)}   # the others: as built
            for name in cls._FITTED:
                if data[name].shape != shapes.get(name, np.shape(getattr(cesn, name))):
                    raise ValueError(f"{name} has shape {data[name].shape}")
                setattr(cesn, name, data[name])
        except (KeyError, ValueError, TypeError, OSError) as e:
            raise ValueError(f"{path} is not a file written by CESN.save ({e})") from None
        return cesn


# ---------------------------------------------------------------------------------------
# Stage 2's tasks (paper Sections 4-5, rewards of Eq. 5 and Table 3)
# ---------------------------------------------------------------------------------------
OBSTACLE = r2d.Obstacle((0.15, 0.05), 0.02)
# Per task: steps per episode T, decision period k and the reward weights of Table 3, named by
# what they weigh: alpha_d r_d + beta_s r_s (running), bonus - gamma_L L or bonus - eta_p p_e
# (terminal; the paper names the bonus c, the letter the context has here).
TASKS = {
    "reach":    dict(steps=50, k=25, alpha_d=-1.0, beta_s=2.0, gamma_L=100.0, bonus=100.0,
                     eta_p=None, obstacle=None),
    "obstacle": dict(steps=100, k=5, alpha_d=-0.5, beta_s=1.0, gamma_L=100.0, bonus=100.0,
                     eta_p=None, obstacle=OBSTACLE),
    "circle":   dict(steps=300, k=5, alpha_d=-0.01, beta_s=0.01, gamma_L=None, bonus=10.0,
                     eta_p=100.0, obstacle=OBSTACLE),
}
STAY_RADIUS, SUCCESS_RADIUS, COLLISION_PENALTY = 0.005, 0.01, -10.0
# What DARC's action a in [-1, 1]^2 means (TaskEnv's `action`):
#   "context":   the context itself, c = ARM_REACH a: the paper's, on a box that holds every
#                target the arm can reach (0.21 m either side of the base);
#   "offset":    c = target + OFFSET_RANGE o with the offset o = a, so a = 0 is the CESN alone;
#   "increment": a changes the offset by a step of delta, o <- clip(o + delta a, -1, 1) from
#                o = 0, c = target + OFFSET_RANGE o, with o in the observation.
ACTIONS = ("context", "offset", "increment")
ARM_REACH, OFFSET_RANGE = r2d.L1 + r2d.L2, 0.2      # m


def running_reward(task, distance, collision):
    """Eq. 5: R_run = alpha_d r_d + beta_s r_s + r_o (r_s = 1 within 5 mm, r_o = -10 in
    collision)."""
    return (task["alpha_d"] * distance + task["beta_s"] * (distance < STAY_RADIUS)
            + COLLISION_PENALTY * collision)


def terminal_reward(task, final_distance, path_length, mean_error):
    """Reaching: bonus - gamma_L L if the final distance is under 1 cm (else 0); tracking:
    bonus - eta_p p_e."""
    if task["eta_p"] is not None:
        return task["bonus"] - task["eta_p"] * mean_error
    reached = final_distance < SUCCESS_RADIUS
    return np.where(reached, task["bonus"] - task["gamma_L"] * path_length, 0.0)


class TaskEnv:
    """num_envs arms doing one task, as a vector env that ppo_numpy.PPO.learn accepts.

    With a CESN (DARC) the action a in [-1, 1]^2 sets the CESN's context as `action` says
    (ACTIONS), held for k control steps while the CESN drives the arm with its torque outputs.
    Without one (the PPO baseline) the action is the torque, held for k steps. The observation
    is the paper's state [cos q, sin q, q, qdot, p_target, p_tip] (reacher2d's order), plus the
    offset for "increment" and the share of the episode left (time_left). A decision's reward
    is the task's reward summed over its k steps. Episodes end at the task's horizon (terminated:
    it pays the terminal reward there) and restart at once with a new target (same-step
    autoreset, the last observation in info["final_obs"]).

    goals: (n, 2) static targets, or (n, steps, 2) moving ones. Training draws one for each
    episode, uniformly (focus 0, the paper's) or, with focus f in (0, 1), goal g with
    probability proportional to 1 - f s_g, s_g its running success rate; evaluate() runs each
    goal once."""

    def __init__(self, task, goals, num_envs=16, cesn=None, k=None, seed=0, action=None,
                 delta=None, time_left=False, focus=0.0):
        action = "context" if cesn is not None and action is None else action
        if action not in ((None,) if cesn is None else ACTIONS):
            raise ValueError(f"action must be one of {ACTIONS} with a CESN, None without one "
                             f"(the action is the torque), got {action!r}")
        stepped = action == "increment"
        if stepped != (delta is not None) or not (delta is None or 0 < delta <= 2):
            raise ValueError(f"action='increment' takes a step delta in (0, 2] (and only it "
                             f"does), got action={action!r}, delta={delta!r}")
        if not 0 <= focus < 1:
            raise ValueError(f"focus must be in [0, 1), got {focus!r}")
        self.action, self.delta = action, delta
        self.time_left, self.focus = bool(time_left), float(focus)
        self.obs_dim = r2d.OBS_DIM + 2 * (action == "increment") + self.time_left
        self.task = TASKS[task] if isinstance(task, str) else task
        self.steps, self.k = self.task["steps"], k or self.task["k"]
        if self.steps % self.k:
            raise ValueError(f"k={self.k} must divide the episode length {self.steps}")
        goals = np.asarray(goals, float)
        if goals.ndim == 2:
            goals = np.repeat(goals[:, None], self.steps, axis=1)
        if goals.ndim != 3 or goals.shape[1:] != (self.steps, 2):
            raise ValueError(f"goals must have shape (n, 2) or (n, {self.steps}, 2)")
        # The env holds its own reservoir state (a shallow copy shares the CESN's weights), so
        # that evaluating during training does not disturb the training episodes.
        self.goals, self.cesn, self.num_envs = goals, copy.copy(cesn), num_envs
        self.rng = np.random.default_rng(seed)
        self.arms = r2d.Reacher2DVec(num_envs, obstacle=self.task["obstacle"])
        self.goal_index, self.t = np.zeros(num_envs, int), np.zeros(num_envs, int)
        self.path_length, self.error_sum = np.zeros(num_envs), np.zeros(num_envs)
        self.summed_offset = np.zeros((num_envs, 2))    # "increment": the offset o so far
        self.success_rate = np.zeros(len(goals))

    def _start(self, mask, goal_indices):
        """Start new episodes in the envs of mask, at the given goals."""
        self.goal_index[mask], self.t[mask], self.summed_offset[mask] = goal_indices, 0, 0.0
        self.arms.reset(options={"target": self.goals[self.goal_index, 0], "reset_mask": mask})
        self.path_length[mask], self.error_sum[mask] = 0.0, 0.0
        if self.cesn is not None:
            self.cesn.x[mask] = 0.0

    def _draw(self, n):
        """n goal indices for new training episodes."""
        if not self.focus:
            return self.rng.integers(len(self.goals), size=n)
        weight = 1.0 - self.focus * self.success_rate
        return self.rng.choice(len(self.goals), size=n, p=weight / weight.sum())

    def _obs(self):
        goal = self.goals[self.goal_index, np.minimum(self.t, self.steps - 1)]
        q = self.arms.q
        parts = [np.cos(q), np.sin(q), q, self.arms.qdot, goal, self.arms.fingertip]
        parts += [self.summed_offset] * (self.action == "increment")
        parts += [(1.0 - self.t / self.steps)[:, None]] * self.time_left
        return np.hstack(parts)

    def context(self, a, goal):
        """The CESN's context for action a (n, 2) while the target is at goal (n, 2)."""
        return ARM_REACH * a if self.action == "context" else goal + OFFSET_RANGE * a

    def reset(self, seed=None, goal_indices=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if self.cesn is not None:
            self.cesn.reset(self.num_envs)
        if goal_indices is None:
            goal_indices = self._draw(self.num_envs)
        self._start(np.ones(self.num_envs, bool), goal_indices)
        return self._obs(), {}

    def step(self, action, autoreset=True):
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        if a.shape != (self.num_envs, 2) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite with shape ({self.num_envs}, 2)")
        if self.action == "increment":
            self.summed_offset = a = np.clip(self.summed_offset + self.delta * a, -1.0, 1.0)
        reward, hits = np.zeros(self.num_envs), np.zeros(self.num_envs, int)
        tips, qs, contexts = [], [], []
        for _ in range(self.k):
            goal = self.goals[self.goal_index, self.t]
            if self.cesn is None:
                torque = a
            else:   # the CESN's outputs are (fingertip, torque); it takes no input u here
                contexts.append(self.context(a, goal))
                f = np.hstack([self.arms.q, self.arms.qdot]) if self.cesn.n_feedback else None
                torque = np.clip(self.cesn.step(contexts[-1], f)[:, 2:4], -1.0, 1.0)
            before = self.arms.fingertip
            _, _, _, _, info = self.arms.step(torque)
            tip, hit = self.arms.fingertip, info["collision"]
            distance = np.linalg.norm(tip - goal, axis=1)
            self.path_length += np.linalg.norm(tip - before, axis=1)
            self.error_sum += distance
            self.t += 1
            reward += running_reward(self.task, distance, hit)
            hits += hit
            tips.append(tip)
            qs.append(self.arms.q)
        done = self.t >= self.steps
        reward[done] += terminal_reward(self.task, distance, self.path_length,
                                        self.error_sum / self.steps)[done]
        info = {"distance": distance, "collision_steps": hits, "tips": np.array(tips),
                "q": np.array(qs), "contexts": np.array(contexts),
                "path_length": self.path_length.copy()}
        obs = self._obs()
        if done.any() and autoreset:
            # An exponential average over each goal's episodes, rate 0.2 per episode; a goal
            # can end several at once (m of them, s successful): rate <- 0.8^m rate + ... s / m.
            n = len(self.goals)
            ended = np.bincount(self.goal_index[done], minlength=n)
            solved = np.bincount(self.goal_index[done], distance[done] < SUCCESS_RADIUS, n)
            keep = 0.8 ** ended
            self.success_rate = (keep * self.success_rate
                                 + (1 - keep) * solved / np.maximum(ended, 1))
            info["final_obs"] = np.where(done[:, None], obs, np.nan)
            self._start(done, self._draw(int(done.sum())))
            obs = self._obs()
        return obs, reward, done, np.zeros(self.num_envs, bool), info


def evaluate(policy, task, goals, cesn=None, k=None, env_kw=None):
    """Run one episode per goal with policy(obs) -> actions (n, 2). policy None: with a CESN
    the CESN alone (its context is the target at every step, whatever env_kw's action), without
    one zero torque. Returns per-episode arrays: final_distance, path_length, collision_steps,
    the fingertip and joint paths (n, steps + 1, 2), and with a CESN the contexts (n, steps, 2)."""
    env_kw = dict(env_kw or {})
    if policy is None and cesn is not None:
        env_kw.update(action="offset", delta=None)
    env = TaskEnv(task, goals, num_envs=len(goals), cesn=cesn, k=k, **env_kw)
    obs, _ = env.reset(goal_indices=np.arange(len(goals)))
    paths, qs, contexts = [env.arms.fingertip[None]], [env.arms.q[None]], []
    collisions = np.zeros(len(goals), int)
    for _ in range(env.steps // env.k):
        action = np.zeros((len(goals), 2)) if policy is None else policy(obs)
        obs, _, _, _, info = env.step(action, autoreset=False)
        collisions += info["collision_steps"]
        paths.append(info["tips"])
        qs.append(info["q"])
        contexts.append(info["contexts"])
    out = {"final_distance": info["distance"], "path_length": info["path_length"],
           "collision_steps": collisions, "paths": np.concatenate(paths).transpose(1, 0, 2),
           "q": np.concatenate(qs).transpose(1, 0, 2)}
    if cesn is not None:
        out["contexts"] = np.concatenate(contexts).transpose(1, 0, 2)
    return out


def train(task, goals, episodes, cesn=None, k=None, seed=0, num_envs=64, log_every=5,
          callback=None, env_kw=None, **ppo_kw):
    """Stage 2: PPO on the task for `episodes` episodes, DARC if cesn is given, else the torque
    baseline. env_kw goes to TaskEnv, ppo_kw to ppo_numpy.PPO (PPO_CONFIGS holds the protocols'
    settings). Returns the agent and its history (one entry per PPO update)."""
    env = TaskEnv(task, goals, num_envs=num_envs, cesn=cesn, k=k, seed=seed, **(env_kw or {}))
    agent = ppo_numpy.PPO(env.obs_dim, r2d.ACT_DIM, seed=seed, **ppo_kw)
    history = agent.learn(env, episodes * (env.steps // env.k), callback=callback,
                          log_every=log_every, seed=seed)
    return agent, history


# ---------------------------------------------------------------------------------------
# Target sets (paper Fig. 6a) and each task's CESN
# ---------------------------------------------------------------------------------------
DEMO_REGION = ((0.08, 0.18), (-20.0, 110.0))   # radius (m), angle (deg): demonstrated + margin
CIRCLE_CENTER, CIRCLE_RADIUS = np.array([0.0, 0.11]), 0.07
# The angles of the extrapolated targets; with the obstacle, the sector the obstacle shadows.
EXTRAPOLATED_DEGREES = {"reach": (-45.0, 150.0), "obstacle": (-30.0, 75.0)}
# Size, radius, leak and scales chosen on the reaching task's closed loop, the ridge on stage 2
# (a strong ridge gives a smoother readout, whose closed loop the RL module can steer).
CESN_CONFIG = dict(n_reservoir=300, spectral_radius=0.5, leak=1.0, context_scale=0.3,
                   feedback_scale=0.3, ridge=1.0)


def polar_grid(radii, degrees):
    """A target at every (radius, angle) pair; angles in degrees from the x axis."""
    r, a = np.meshgrid(radii, np.deg2rad(degrees), indexing="ij")
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1).reshape(-1, 2)


def in_region(p, region=DEMO_REGION):
    """True where target p lies in the annular sector `region` (radii in m, angles in deg)."""
    (r0, r1), (a0, a1) = region
    r, a = np.linalg.norm(p, axis=-1), np.degrees(np.arctan2(p[..., 1], p[..., 0]))
    return (r0 <= r) & (r <= r1) & (a0 <= a) & (a <= a1)


def clears(p, obstacle, margin):
    """True where the arm resting at target p keeps `margin` from the obstacle."""
    return obstacle is None or r2d.obstacle_clearance(r2d.inverse_kinematics(p), obstacle) > margin


def extrapolated_targets(n, seed, obstacle=None, degrees=(-45.0, 150.0), radii=(0.04, 0.20)):
    """n targets, area-uniform over an annular sector, outside the demonstrated region (and,
    with an obstacle, with the resting arm 5 mm clear of it)."""
    rng, out = np.random.default_rng(seed), np.zeros((0, 2))
    while len(out) < n:
        r = np.sqrt(rng.uniform(radii[0] ** 2, radii[1] ** 2, 4 * n))
        a = np.deg2rad(rng.uniform(*degrees, 4 * n))
        p = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
        out = np.vstack([out, p[~in_region(p) & clears(p, obstacle, 0.005)]])
    return out[:n]


def circle_goals(steps=300):
    """The moving target of circle tracking: once round the circle, counter-clockwise from its
    lowest point, one position per control step (the tip should be there after step t)."""
    theta = -np.pi / 2 + 2 * np.pi * np.arange(1, steps + 1) / steps
    return (CIRCLE_CENTER + CIRCLE_RADIUS * np.stack([np.cos(theta), np.sin(theta)], -1))[None]


def target_sets(task):
    """Dict of goal sets: train (the CESN's demonstrations), interp, test (the RL module trains
    and is tested on it, as in the paper) and heldout (never trained on)."""
    obstacle = TASKS[task]["obstacle"]
    if task == "circle":
        return {"test": circle_goals(TASKS[task]["steps"])}
    train = polar_grid(np.linspace(0.10, 0.16, 5), np.linspace(0, 90, 10))
    interp = polar_grid(np.linspace(0.1075, 0.1525, 4), np.linspace(5, 85, 9))
    if obstacle is not None:   # no target at the obstacle; extra ones on its far side
        train = train[clears(train, obstacle, 0.01)]
        far = polar_grid(np.linspace(0.12, 0.17, 4), np.linspace(25, 70, 16))
        far = far[clears(far, obstacle, 0.01)]
        train = np.vstack([train, far[np.linspace(0, len(far) - 1, 80 - len(train)).astype(int)]])
        interp = interp[clears(interp, obstacle, 0.01)]
    degrees = EXTRAPOLATED_DEGREES[task]
    return {"train": train, "interp": interp,
            "test": extrapolated_targets(64, 0, obstacle, degrees),
            "heldout": extrapolated_targets(64, 1, obstacle, degrees)}


def fit_task_cesn(task, seed=0, feedback=True, augment="relabel", **config):
    """Stage 1: PD demonstrations of the task's training targets -> a CESN with context (the
    target) and, with feedback, (q, qdot), fitted with `augment` (CESN.fit). seed sets the
    reservoir and the augmentation noise. Circle tracking reuses the obstacle task's
    demonstrations, as the paper reuses its CESN."""
    source = "obstacle" if task == "circle" else task
    demos = r2d.collect_demonstrations(target_sets(source)["train"], TASKS[source]["steps"],
                                       TASKS[source]["obstacle"])
    cesn = CESN(2, 4 if feedback else 0, 4, seed=seed, **{**CESN_CONFIG, **config})
    return cesn.fit(demos, augment=augment, seed=seed)


# ---------------------------------------------------------------------------------------
# The protocols: the paper's as written, and ours (the project's measured changes)
# ---------------------------------------------------------------------------------------
# Each config changes ppo_numpy.PPO's defaults, which are CleanRL's continuous-action PPO's.
PPO_CONFIGS = {
    # The paper's PPO: its numbers (actor and critic of four layers, two hidden, 2,000
    # transitions per update used over 100 epochs, read as 100 full-batch steps, Adam 1e-3 actor
    # / 1e-4 critic), completed by PPO-PyTorch (nikhilbarhate99/PPO-PyTorch), whose structure
    # and words the paper's text matches (experiments/sweep_stage2.py holds the other reading,
    # Spinning Up's; the research record measures both): tanh layers (of 32 units, not its 64,
    # which would take the protocol past 3 hours), a tanh on the mean, a fixed std of 0.6
    # lowered by 0.05 every 250,000 steps down to 0.1, gamma 0.99, Monte Carlo returns
    # standardised over the rollout with advantage = return - V, loss -min(...) + 0.5 MSE - 0.01
    # entropy (vf_coef 1), PyTorch's Adam epsilon and float32; no annealing, gradient clipping,
    # or observation or reward normalisation.
    "ppo_pytorch": dict(hidden=(32, 32), rollout_steps=2000, epochs=100, minibatch_size=2000,
                        gamma=0.99, clip=0.2, ent_coef=0.01, vf_coef=1.0, lr_actor=1e-3,
                        lr_critic=1e-4, anneal_lr=False, max_grad_norm=None, adam_eps=1e-8,
                        normalize_obs=False, scale_rewards=False, dtype="float32",
                        returns="normalized_mc", fixed_std=0.6, std_decay=(0.05, 250_000, 0.1),
                        tanh_mean=True),
    # Ours. "short": a reaching episode has two decisions, so returns are Monte Carlo
    # (gamma = lambda = 1), updates come often (4 decisions per env, 30 epochs) and a small
    # initial std explores around the CESN alone. "long" (20-60 decisions): CleanRL's
    # discounting, GAE and slower, steadier updates. "track": "long" exploring less, since the
    # CESN alone already tracks the circle to about 11 mm. "k1": PPO acting every step.
    "short": dict(rollout_steps=256, epochs=30, gamma=1.0, gae_lambda=1.0, lr_actor=1e-3,
                  lr_critic=1e-3, init_log_std=-1.5),
    "long": dict(init_log_std=-2.0),
    "track": dict(init_log_std=-3.0),
    "k1": dict(init_log_std=-0.5),
}
# Per protocol: the parallel envs and the CESN settings that differ from CESN_CONFIG (cesn);
# per task: training seeds (each with its own CESN), the CESN's inputs and augmentation, the
# search bound's phases (None: no search), and per trained model its episodes, TaskEnv
# options (env), PPO settings (config, a PPO_CONFIGS name, changed by ppo_kw) and decision
# period (k: the task's unless given). `python darc.py --show-settings` prints them whole.
PAPER_PPO = "ppo_pytorch"    # the paper's PPO as its reference runs it (the record)
PROTOCOLS = {
    "paper": {
        "num_envs": 50,    # 50 envs x 40 decisions: the paper's 2,000 transitions per update
        # On Reacher's joints a CESN driven by the context alone must get an open-loop torque
        # sequence into a double integrator right to its last step: a slow reservoir and a
        # weak ridge reproduce most demonstrations (161/200, against 8/200 with CESN_CONFIG).
        "reach": dict(seeds=2, feedback=False, augment=None, search=dict(phases=2),
                      cesn=dict(n_reservoir=600, leak=0.2, spectral_radius=0.95, ridge=1e-6),
                      darc=dict(episodes=50_000, env=dict(action="context"), config=PAPER_PPO),
                      ppo=dict(episodes=200_000, env={}, config=PAPER_PPO)),
        # With feedback a leak of 0.3 reproduces more (314/320 against 285/320 demonstrations;
        # the circle's CESN alone 17.7 against 34.8 mm).
        "obstacle": dict(seeds=4, feedback=True, augment="paper", search=dict(phases=4),
                         cesn=dict(leak=0.3),
                         darc=dict(episodes=50_000, env=dict(action="context"), config=PAPER_PPO),
                         ppo=dict(episodes=200_000, env={}, config=PAPER_PPO)),
        "circle": dict(seeds=3, feedback=True, augment="paper", search=None,
                       cesn=dict(leak=0.3),
                       darc=dict(episodes=30_000, env=dict(action="context"), config=PAPER_PPO),
                       ppo=dict(episodes=30_000, env={}, config=PAPER_PPO)),
    },
    # Each change was measured over 4 seeds, 3 on the circle (docs/research.md).
    "ours": {
        "num_envs": 64,
        "cesn": dict(n_reservoir=600),
        "reach": dict(seeds=2, feedback=True, augment="relabel", search=dict(phases=2),
                      darc=dict(episodes=20_000, config="short", env=dict(
                          action="increment", delta=1.0, time_left=True, focus=0.9)),
                      ppo=dict(episodes=20_000, env=dict(focus=0.75), config="short",
                               ppo_kw=dict(init_log_std=-4.0)),   # the torque baseline's own
                      ppo_k1=dict(episodes=20_000, env={}, config="k1", k=1)),
        # A weaker ridge extrapolates further around the obstacle (the circle, which reuses
        # these demonstrations, keeps ridge 1: its CESN is fitted with its own settings).
        "obstacle": dict(seeds=4, feedback=True, augment="relabel", search=dict(phases=4),
                         cesn=dict(ridge=0.1),
                         darc=dict(episodes=15_000, config="long", env=dict(
                             action="increment", delta=0.25, time_left=True, focus=0.75)),
                         ppo=dict(episodes=15_000, env=dict(focus=0.75), config="long",
                                  ppo_kw=dict(init_log_std=-4.0)),
                         ppo_k1=dict(episodes=15_000, env={}, config="k1", k=1)),
        "circle": dict(seeds=3, feedback=True, augment="relabel", search=None,
                       darc=dict(episodes=6_000, env=dict(action="offset"), config="track"),
                       ppo=dict(episodes=6_000, env={}, config="track",
                                ppo_kw=dict(init_log_std=-1.5)),   # the torque baseline's own
                       ppo_k1=dict(episodes=6_000, env={}, config="k1", k=1)),
    },
}
# --quick: one seed, a few episodes, a small search.
QUICK = dict(seeds=1, episodes={"reach": 300, "obstacle": 150, "circle": 40},
             search=dict(population=4, iterations=2))
MODELS = ("pd", "cesn", "search", "darc", "ppo", "ppo_k1")
TRAINED, ON_REQUEST = ("darc", "ppo", "ppo_k1"), ("ppo_k1",)   # on request: only if named
PAPER = {   # the paper's results, to print beside ours
    "reach": {"cesn": "2/128", "darc": "77/128", "ppo": "15/128"},
    "obstacle": {"cesn": "0/256", "darc": "256/256", "ppo": "171/256"},
    "circle": {"pd": "ground truth", "cesn": "worst", "darc": "close to PD", "ppo": "worse"},
}


def model_settings(protocol, task, model, quick=False, ppo_settings=None):
    """What a protocol trains for one model: episodes, TaskEnv options, PPO settings (from
    ppo_settings instead, if given; either way with every default filled in), k and the number
    of parallel envs."""
    if model not in TRAINED or model not in PROTOCOLS[protocol][task]:
        raise ValueError(f"the {protocol!r} protocol trains no {model!r} on {task!r}")
    m = PROTOCOLS[protocol][task][model]
    ppo_kw = ppo_settings or {**PPO_CONFIGS[m["config"]], **m.get("ppo_kw", {})}
    # Whole: with every ppo_numpy.PPO default the settings leave as it is.
    whole = ppo_numpy.PPO(1, r2d.ACT_DIM, **ppo_kw).config
    ppo_kw = {key: v for key, v in whole.items() if key not in ("obs_dim", "act_dim", "seed")}
    return dict(episodes=QUICK["episodes"][task] if quick else m["episodes"], env_kw=m["env"],
                ppo_kw=ppo_kw, k=m.get("k"),
                num_envs=PROTOCOLS[protocol]["num_envs"])


def cesn_config(protocol, task=None, **config):
    """A protocol's CESN settings: CESN_CONFIG, overridden by the protocol's, then by its task's
    (if a task is given), then by config."""
    task_config = PROTOCOLS[protocol][task].get("cesn", {}) if task else {}
    return {**CESN_CONFIG, **PROTOCOLS[protocol].get("cesn", {}), **task_config, **config}


def settings_table(protocol, task, quick=False):
    """Everything a protocol runs on a task, whole: the CESN's settings and training data, the
    search and each trained model's model_settings (`python darc.py --show-settings`)."""
    spec = PROTOCOLS[protocol][task]
    return {"seeds": QUICK["seeds"] if quick else spec["seeds"],
            "cesn": {**cesn_config(protocol, task), "feedback": spec["feedback"],
                     "augment": spec["augment"]},
            "search": spec["search"] and {**spec["search"], **(QUICK["search"] if quick else {})},
            **{m: model_settings(protocol, task, m, quick) for m in TRAINED if m in spec}}


def protocol_cesn(protocol, task, seed, **config):
    """Stage 1 of a protocol for one training seed: the CESN of cesn_config, fitted with seed."""
    spec = PROTOCOLS[protocol][task]
    return fit_task_cesn(task, seed, feedback=spec["feedback"], augment=spec["augment"],
                         **cesn_config(protocol, task, **config))


# ---------------------------------------------------------------------------------------
# The project's bound: a search over held contexts per goal (no policy)
# ---------------------------------------------------------------------------------------
def open_loop(plan):
    """A policy that plays plan[:, d] at its d-th call: one fixed action sequence per episode."""
    steps = iter(np.moveaxis(np.asarray(plan, float), 1, 0))
    return lambda obs: next(steps)


def search_contexts(task, goals, cesn, phases=4, population=16, iterations=10, seed=0,
                    candidates=None, init_std=0.5, env_kw=None, hold=None):
    """The cross-entropy method per goal over `phases` piecewise-constant DARC actions (each held
    for an equal share of the episode's decisions, or for `hold` decisions, a = 0 after them),
    scored by the final distance (circle: the mean tracking error) plus 1 m per collision step.

    Not a policy: it sees every goal's outcome, so it bounds what a stage-2 policy can get from
    this CESN. All goals x candidates run as one batch. The first population spreads init_std
    around the CESN alone (a = target / ARM_REACH for "context", else a = 0), or is candidates
    (m, phases, 2) for every goal. env_kw: TaskEnv's action options (default "offset").
    Returns evaluate()'s dict for each goal's best plan, with "plan" (n, phases, 2) and
    "rollouts" per goal."""
    decisions = TASKS[task]["steps"] // TASKS[task]["k"]
    if hold is None:
        if not (isinstance(phases, int) and phases >= 1 and decisions % phases == 0):
            raise ValueError(f"phases must be a positive divisor of the {decisions} decisions")
        hold = decisions // phases
    if not (isinstance(phases, int) and phases >= 1 and isinstance(hold, int)
            and 1 <= hold <= decisions // phases):
        raise ValueError(f"need phases >= 1 held for hold >= 1 decisions, at most the "
                         f"{decisions} decisions in all")
    if population < 2 or iterations < 1 or not init_std > 0:
        raise ValueError("need population >= 2, iterations >= 1 and init_std > 0")
    if candidates is not None:
        candidates = np.clip(np.asarray(candidates, float), -1.0, 1.0)
        if candidates.ndim != 3 or candidates.shape[1:] != (phases, 2):
            raise ValueError(f"candidates must have shape (m, {phases}, 2)")
    env_kw, goals = {"action": "offset", **(env_kw or {})}, np.asarray(goals, float)
    n, rng = len(goals), np.random.default_rng(seed)
    mean = np.zeros((n, phases, 2))
    if env_kw["action"] == "context":
        if goals.ndim != 2:
            raise ValueError("the search with action='context' needs static goals (n, 2)")
        mean[:] = goals[:, None] / ARM_REACH
    std = np.full((n, phases, 2), float(init_std))
    best_plan, best_score, rollouts = mean.copy(), np.full(n, np.inf), 0
    rest = decisions - phases * hold

    def play(plans):
        held = np.repeat(plans, hold, axis=1)
        return open_loop(np.concatenate([held, np.zeros((len(plans), rest, 2))], axis=1))
    for it in range(iterations):
        if it == 0 and candidates is not None:
            plans = np.repeat(candidates[None], n, axis=0)            # (n, m, phases, 2)
        else:
            noise = rng.standard_normal((n, population, phases, 2))
            noise[:, 0] = 0.0     # the mean itself (at first, the CESN alone) stays a candidate
            plans = np.clip(mean[:, None] + std[:, None] * noise, -1.0, 1.0)
        m = plans.shape[1]
        out = evaluate(play(plans.reshape(n * m, phases, 2)), task, np.repeat(goals, m, axis=0),
                       cesn=cesn, env_kw=env_kw)
        miss = tracking_errors(out["paths"]).mean(1) if task == "circle" else out["final_distance"]
        score = (miss + 1.0 * out["collision_steps"]).reshape(n, m)
        rollouts += m
        order = np.argsort(score, axis=1)
        i = order[:, 0]
        better = score[np.arange(n), i] < best_score
        best_plan[better], best_score[better] = plans[better, i[better]], score[better, i[better]]
        elite = np.take_along_axis(plans, order[:, :max(2, m // 4), None, None], axis=1)
        mean, std = elite.mean(axis=1), elite.std(axis=1) + 0.02    # a floor keeps it searching
    result = evaluate(play(best_plan), task, goals, cesn=cesn, env_kw=env_kw)
    return {**result, "plan": best_plan, "rollouts": rollouts}


# ---------------------------------------------------------------------------------------
# Experiments: every model on a task's test goals (paper Section 5)
# ---------------------------------------------------------------------------------------
CURVE_POINTS = 10     # test-set evaluations during each training run
HISTORY = ("episodes", "std", "approx_kl", "policy_steps")   # kept of every PPO update


def evaluate_pd(task, goals):
    """The PD controller (ground truth) on every goal, in evaluate()'s format."""
    spec = TASKS[task]
    demos = r2d.collect_demonstrations(goals, spec["steps"], spec["obstacle"])
    home = r2d.forward_kinematics(np.array(r2d.HOME_Q))
    paths = np.stack([np.vstack([home, d["trajectory"][:, :2]]) for d in demos])
    goal = np.asarray(goals, float).reshape(len(goals), -1, 2)
    return {"final_distance": np.linalg.norm(paths[:, -1] - goal[:, -1], axis=1),
            "path_length": np.linalg.norm(np.diff(paths, axis=1), axis=2).sum(1),
            "collision_steps": np.array([d["collisions"].sum() for d in demos]),
            "paths": paths, "q": np.stack([d["q"] for d in demos])}


def tracking_errors(paths):
    """Radial error of circle tracking at every step: | |p - centre| - radius | (n, steps)."""
    return np.abs(np.linalg.norm(paths[:, 1:] - CIRCLE_CENTER, axis=-1) - CIRCLE_RADIUS)


def test_score(task, result):
    """Successes within 1 cm, or for the circle the mean tracking error (m)."""
    if task == "circle":
        return float(tracking_errors(result["paths"]).mean())
    return int(np.sum(result["final_distance"] < SUCCESS_RADIUS))


def run_model(task, model, seed, protocol, cesn, sets, quick=False, save_dir=None,
              episodes=None, env_kw=None, ppo_kw=None, ppo_settings=None):
    """One model with one seed (and that seed's CESN): PD and the search need no training
    (cesn_alone runs the CESN alone); DARC, PPO and PPO at k = 1 train as the protocol says
    (episodes, and entries of env_kw and ppo_kw, override its settings; ppo_settings replaces
    its PPO settings whole) and are evaluated with their mean action, also CURVE_POINTS times
    during training. Returns per-episode results."""
    t0, curve, held, history = time.perf_counter(), [], None, None
    if model == "pd":
        test = evaluate_pd(task, sets["test"])
    elif model == "search":
        config = {**PROTOCOLS[protocol][task]["search"], **(QUICK["search"] if quick else {})}
        test, held = (search_contexts(task, sets[s], cesn, seed=seed, **config)
                      for s in ("test", "heldout"))
    else:
        m = model_settings(protocol, task, model, quick, ppo_settings)
        episodes, env_kw = episodes or m["episodes"], {**m["env_kw"], **(env_kw or {})}
        net, k = (cesn if model == "darc" else None), m["k"]
        every = max(1, episodes // CURVE_POINTS)
        run = lambda agent, goals: evaluate(agent.act, task, goals, cesn=net, k=k, env_kw=env_kw)

        def progress(agent, entry):
            if entry["episodes"] >= every * (len(curve) + 1):
                curve.append((entry["episodes"], test_score(task, run(agent, sets["test"]))))
                print(f"  {task:8s} {model:6s} seed {seed}  episodes {entry['episodes']:6d}/"
                      f"{episodes}  mean return {entry['mean_return']:8.2f}  test "
                      f"{curve[-1][1]:.4g}  std {entry['std']:.3g}  "
                      f"{time.perf_counter() - t0:6.1f} s", flush=True)

        agent, updates = train(task, sets["test"], episodes, cesn=net, k=k, seed=seed,
                               num_envs=m["num_envs"], log_every=0, callback=progress,
                               env_kw=env_kw, **{**m["ppo_kw"], **(ppo_kw or {})})
        test = run(agent, sets["test"])
        if not curve or curve[-1][0] != updates[-1]["episodes"]:
            curve.append((updates[-1]["episodes"], test_score(task, test)))
        # Per update: the policy's std, the approximate KL of its steps, how many it took.
        history = {key: [round(u[key], 6) if key != "episodes" else u[key] for u in updates]
                   for key in HISTORY}
        held = run(agent, sets["heldout"]) if "heldout" in sets else None
        if save_dir is not None:
            agent.save(os.path.join(save_dir, f"{task}_{model}_seed{seed}.npz"))
    return {"task": task, "model": model, "seed": seed, "test": test, "heldout": held,
            "curve": curve, "history": history, "seconds": time.perf_counter() - t0,
            "episodes": episodes if model in TRAINED else 0,
            "environment": numeric_environment()}


def cesn_alone(task, seed, cesn, sets):
    """The CESN alone (its context the target) on every target set: a run as run_model returns
    it (test and held-out episodes), and its test_score on each set."""
    t0 = time.perf_counter()
    results = {name: evaluate(None, task, goals, cesn=cesn) for name, goals in sets.items()}
    run = {"task": task, "model": "cesn", "seed": seed, "test": results["test"],
           "heldout": results.get("heldout"), "curve": [], "history": None,
           "seconds": time.perf_counter() - t0, "episodes": 0,
           "environment": numeric_environment()}
    return run, {name: test_score(task, result) for name, result in results.items()}


def load_trained(task, directory="results"):
    """The models a run of `python darc.py` trained for a task, without training, as its
    summary.json records them: {"cesn": [CESN per seed], "darc": [PPO per seed], "ppo": [...],
    ..., "env": each model's TaskEnv options, "k": each model's decision period (None: the
    task's), "protocol"}. Seed s of a model ran with CESN s."""
    try:
        with open(os.path.join(directory, "summary.json")) as f:
            settings = json.load(f)[task]["settings"]
        path = lambda model, s: os.path.join(directory, "models", f"{task}_{model}_seed{s}.npz")
        seeds = range(settings["seeds"])
        out = {"cesn": [CESN.load(path("cesn", s)) for s in seeds], "env": {}, "k": {},
               "protocol": settings["protocol"]}
        for m in (m for m in settings["models"] if m in TRAINED):
            out[m] = [ppo_numpy.PPO.load(path(m, s)) for s in seeds]
            out["env"][m], out["k"][m] = settings[m]["env_kw"], settings[m]["k"]
    except (OSError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"no trained models for {task!r} in {directory} ({e!r}); "
                         f"`python darc.py {task}` writes them") from None
    return out


def mean_sem(x):
    x = np.asarray(x, float).ravel()
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0)


def summarize(task, runs):
    """One summary.json entry per model: the test episodes of all seeds pooled."""
    out = {}
    for model in MODELS:
        mine = [r for r in runs if r["model"] == model]
        if not mine:
            continue
        cat = lambda key, part="test": np.concatenate([r[part][key] for r in mine])
        d = cat("final_distance")
        entry = {"success": int(np.sum(d < SUCCESS_RADIUS)), "n": len(d), "seeds": len(mine),
                 "collision_steps": int(cat("collision_steps").sum()),
                 "train_episodes": mine[0]["episodes"],
                 "train_seconds": float(np.mean([r["seconds"] for r in mine]))}
        entry["final_distance_mean"], entry["final_distance_sem"] = mean_sem(d)
        entry["path_length_mean"], entry["path_length_sem"] = mean_sem(cat("path_length"))
        if task == "circle":   # one value per run (the errors within a run are correlated)
            per_run = [tracking_errors(r["test"]["paths"]).mean() for r in mine]
            entry["tracking_error_mean"], entry["tracking_error_sem"] = mean_sem(per_run)
        if mine[0]["heldout"] is not None:
            held = cat("final_distance", "heldout")
            entry["heldout_success"] = int(np.sum(held < SUCCESS_RADIUS))
            entry["heldout_n"] = len(held)
            entry["heldout_collision_steps"] = int(cat("collision_steps", "heldout").sum())
        if model == "search":
            entry["rollouts_per_target"] = mine[0]["test"]["rollouts"]
        if mine[0]["curve"]:   # the seeds' curves share their episode counts
            curves = np.array([r["curve"] for r in mine], float)   # (seeds, points, 2)
            episodes = curves[0, :, 0].astype(int).tolist()
            if task == "circle":   # the seeds' mean error; successes add up like "success"
                values, key = curves[:, :, 1].mean(0).tolist(), "tracking_error_curve"
            else:
                values, key = curves[:, :, 1].sum(0).astype(int).tolist(), "success_curve"
            entry[key] = [[e, v] for e, v in zip(episodes, values)]
            entry["history"] = [r["history"] for r in mine]   # one per seed
        out[model] = entry
    return out


def markdown_table(task, summary):
    rows = ["| model | here | paper | final distance (mm) | path length (m) | collision steps "
            "| held-out | episodes/run | train s/run |", "|" + " --- |" * 9]
    for model, s in summary.items():
        here = (f"{s['tracking_error_mean'] * 1000:.2f} ± {s['tracking_error_sem'] * 1000:.2f} mm"
                if task == "circle" else f"{s['success']}/{s['n']}")
        held = f"{s['heldout_success']}/{s['heldout_n']}" if "heldout_n" in s else "-"
        rows.append(f"| {model} | {here} | {PAPER[task].get(model, '-')} | "
                    f"{s['final_distance_mean'] * 1000:.1f} ± {s['final_distance_sem'] * 1000:.1f}"
                    f" | {s['path_length_mean']:.3f} ± {s['path_length_sem']:.3f} | "
                    f"{s['collision_steps']} | {held} | {s['train_episodes']} | "
                    f"{s['train_seconds']:.0f} |")
    if "search" in summary:
        rows.append("\nsearch: the cross-entropy method per target over a few held contexts "
                    f"({summary['search']['rollouts_per_target']} rollouts per target). It sees "
                    "each target's outcome: not a policy, but a bound on what stage 2 can get "
                    "from this CESN.")
    return "\n".join(rows)


# ---------------------------------------------------------------------------------------
# Figures (matplotlib's object API: no display needed)
# ---------------------------------------------------------------------------------------
COLORS = {"pd": "k", "cesn": "C0", "search": "C7", "darc": "C3", "ppo": "C2", "ppo_k1": "C1"}
ANIMATION = {"reach": dict(episodes=(0, 1, 2), stride=2),
             "obstacle": dict(episodes=(0, 1, 2), stride=4),
             "circle": dict(episodes=(0,), stride=6)}   # test goals shown, steps per frame


def _figure(ncols=1, size=(4.2, 4.0)):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(size[0] * ncols, size[1]), layout="constrained")
    return fig, fig.subplots(1, ncols, squeeze=False)[0]


def draw_workspace(ax, obstacle):
    """The reachable annulus (grey rings) and the obstacle, on equal axes."""
    theta = np.linspace(0, 2 * np.pi, 200)
    for r in (r2d.L1 + r2d.L2, abs(r2d.L1 - r2d.L2)):
        ax.plot(r * np.cos(theta), r * np.sin(theta), color="0.8", lw=0.8)
    if obstacle is not None:
        from matplotlib.patches import Circle
        ax.add_patch(Circle(obstacle.center, obstacle.radius, color="0.4", alpha=0.6))
    ax.set_aspect("equal")
    ax.set_xlim(-0.23, 0.23)
    ax.set_ylim(-0.23, 0.23)


def plot_targets(task, sets):
    """The target sets of a task (paper Fig. 6a)."""
    fig, (ax,) = _figure()
    draw_workspace(ax, TASKS[task]["obstacle"])
    style = {"train": ("o", "C0"), "interp": ("+", "C9"), "test": ("x", "C3"),
             "heldout": ("^", "C1")}
    for name, goals in sets.items():
        g = goals.reshape(-1, 2)
        if task == "circle":
            ax.plot(g[:, 0], g[:, 1], "C3-", label="moving target")
        else:
            ax.scatter(g[:, 0], g[:, 1], s=14, marker=style[name][0], color=style[name][1],
                       label=f"{name} ({len(g)})")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(f"{task}: target sets")
    return fig


def plot_trajectories(task, runs, sets, n=10):
    """Fingertip paths of the first n test goals, one panel per model (seed 0)."""
    models = [m for m in MODELS if any(r["model"] == m for r in runs)]
    fig, axes = _figure(len(models), (3.2, 3.2))
    for ax, model in zip(axes, models):
        run = next(r for r in runs if r["model"] == model)
        draw_workspace(ax, TASKS[task]["obstacle"])
        for i, path in enumerate(run["test"]["paths"][:n]):
            ax.plot(path[:, 0], path[:, 1], color=f"C{i % 10}", lw=1)
            g = sets["test"][i].reshape(-1, 2)
            ax.plot(g[:, 0], g[:, 1], "k--" if task == "circle" else "kx", lw=0.8, ms=5)
        ax.set_title(model)
    return fig


def plot_learning(task, summary):
    """Above: test-set success (or the circle's tracking error) of the mean action during
    training, seeds pooled, beside the search bound and the models that need no training.
    Below: the policy's std at every PPO update, one line per seed (a std that collapses
    stops exploring)."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(5.0, 4.6), layout="constrained")
    ax, ax_std = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    circle = task == "circle"
    for model, s in summary.items():
        curve = s.get("tracking_error_curve" if circle else "success_curve")
        if curve:
            e, v = np.array(curve).T
            ax.plot(e, v * 1000 if circle else v / s["n"], "o-", ms=3, color=COLORS[model],
                    label=model)
            for seed, h in enumerate(s["history"]):
                ax_std.plot(h["episodes"], h["std"], color=COLORS[model], lw=0.8,
                            label=model if seed == 0 else None)
        elif model in ("pd", "cesn", "search"):
            level = s["tracking_error_mean"] * 1000 if circle else s["success"] / s["n"]
            ax.axhline(level, color=COLORS[model], ls="--", lw=1, label=model)
    ax.set_ylabel("tracking error (mm)" if circle else "share of test targets within 1 cm")
    ax.set_title(f"{task}: learning curves (mean action)")
    ax.legend(fontsize=8)
    ax_std.set_yscale("log")
    ax_std.set_ylabel("policy std")
    ax_std.set_xlabel("training episodes")
    return fig


def plot_contexts(task, result, goals, n=4):
    """DARC's context beside the target over the episode, for the first n goals: the context it
    set (circles, joined in time order), the target (x, or the moving target's path) and the
    fingertip path it produced (thin)."""
    fig, (ax,) = _figure()
    draw_workspace(ax, TASKS[task]["obstacle"])
    goals = np.asarray(goals, float).reshape(len(goals), -1, 2)
    for i in range(min(n, len(goals))):
        ax.plot(*result["paths"][i].T, color=f"C{i}", lw=0.8, alpha=0.6)
        ax.plot(*goals[i].T, "--" if goals.shape[1] > 1 else "x", color=f"C{i}", ms=8, mew=2)
        ax.plot(*result["contexts"][i, ::TASKS[task]["k"]].T, "o-", color=f"C{i}", mfc="none",
                ms=4, lw=0.8)
    ax.set_title(f"{task}: DARC's contexts (o) and targets")
    return fig


def animate(task, results, goals, path, episodes=(0,), stride=2, fps=15, dpi=60):
    """Write an animated GIF of several models on the same goals, side by side: results maps a
    model name to its evaluate() (or evaluate_pd()) dict; the episodes play one after another,
    every stride-th step a frame. A model with "contexts" (DARC) also shows the context it set,
    a circle that moves while the target stays put. Returns the number of frames."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    names = list(results)
    fig, axes = _figure(len(names), (2.6, 2.7))
    goals = np.asarray(goals, float).reshape(len(goals), -1, 2)
    steps = TASKS[task]["steps"]
    frames = [(e, t) for e in episodes for t in range(0, steps + 1, stride)]
    drawn = []
    for ax, name in zip(axes, names):
        draw_workspace(ax, TASKS[task]["obstacle"])
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(name, fontsize=10)
        color = COLORS.get(name, "C3")
        drawn.append([ax.plot([], [], style, **kw)[0] for style, kw in (
            ("-", dict(color=color, lw=1)),                                  # trail
            ("-o", dict(color="0.3", lw=3, ms=3)),                           # arm
            ("x", dict(color="k", ms=8, mew=2)),                             # target
            ("o", dict(color=color, mfc="none", ms=9, mew=1.5)))])           # context

    def draw(frame):
        e, t = frame
        for name, (trail, arm, target, context) in zip(names, drawn):
            r, q = results[name], results[name]["q"][e, t]
            trail.set_data(*r["paths"][e, :t + 1].T)
            arm.set_data(*np.vstack([[0, 0], r2d.elbow_position(q), r2d.forward_kinematics(q)]).T)
            target.set_data(*goals[e, min(t, goals.shape[1] - 1), :, None])
            if "contexts" in r:
                context.set_data(*r["contexts"][e, min(t, steps - 1), :, None])
        return [a for artists in drawn for a in artists]

    FuncAnimation(fig, draw, frames=frames).save(path, writer=PillowWriter(fps=fps), dpi=dpi)
    return len(frames)


def save_figures(task, runs, summary, sets, out):
    """out/TASK.gif (seed 0's PD, CESN, DARC and PPO on the first test goals, those that ran; else
    the search) and the figures
    out/TASK_targets.png, _trajectories.png, _learning.png and, with DARC, _contexts.png."""
    seed0 = {r["model"]: r["test"] for r in runs if r["seed"] == 0}
    shown = {m: seed0[m] for m in ("pd", "cesn", "darc", "ppo") if m in seed0} or seed0
    animate(task, shown, sets["test"], os.path.join(out, f"{task}.gif"), **ANIMATION[task])
    figures = {"targets": plot_targets(task, sets),
               "trajectories": plot_trajectories(task, runs, sets),
               "learning": plot_learning(task, summary)}
    if "darc" in seed0:
        figures["contexts"] = plot_contexts(task, seed0["darc"], sets["test"])
    for name, fig in figures.items():
        fig.savefig(os.path.join(out, f"{task}_{name}.png"), dpi=110)


# ---------------------------------------------------------------------------------------
# One command: python darc.py [reach|obstacle|circle|all] [--quick] ...
# ---------------------------------------------------------------------------------------
BLAS_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# PPO turns last-bit differences into other policies, and both OpenBLAS (its GEMM kernels) and
# NumPy (its exp and tanh loops) choose their code by CPU: a machine with AVX-512 trained to
# other numbers than one without. A GEMM's last digits also depend on how many threads share it.
# These settings choose the AVX2 paths and one BLAS thread per process on every x86-64 CPU with
# AVX2 (the processes run side by side instead). OpenBLAS and NumPy read them when they load, so
# the command re-executes itself with them (pin_numeric_paths); spawned workers inherit them.
NUMERIC_PINS = {"OPENBLAS_CORETYPE": "Haswell",
                "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
                **{name: "1" for name in BLAS_THREADS}}


def _cpu_features():
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return __cpu_features__, __cpu_dispatch__


def pins_apply():
    """True on an x86-64 CPU with AVX2, where NUMERIC_PINS select the same code everywhere."""
    import platform
    return platform.machine().lower() in ("x86_64", "amd64") and _cpu_features()[0]["AVX2"]


def pinned():
    """True if this process runs with NUMERIC_PINS (they act only when NumPy loads)."""
    return all(os.environ.get(k) == v for k, v in NUMERIC_PINS.items())


def pin_numeric_paths():
    """Re-execute this process's command with NUMERIC_PINS set, where they apply and are unset."""
    if pins_apply() and not pinned():
        sys.stdout.flush()
        os.execve(sys.executable, sys.orig_argv, {**os.environ, **NUMERIC_PINS})


def _openblas_core():
    """The kernel set OpenBLAS runs with (e.g. "Haswell"), None if NumPy's BLAS is another."""
    import ctypes
    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if "openblas" in line.lower()}
    except OSError:
        libs = set()
    for lib in libs:
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename",
                     "openblas_get_corename64_", "openblas_get_corename"):
            try:
                get = getattr(ctypes.CDLL(lib), name)
            except (OSError, AttributeError):
                continue
            get.restype = ctypes.c_char_p
            return get().decode()
    return None


def numeric_environment():
    """What this process computes with: versions, the BLAS and its kernels, NumPy's SIMD
    targets, the pins and the thread settings (summary.json keeps it, run.log prints it)."""
    import platform
    import matplotlib
    import pymunk
    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    features, dispatch = _cpu_features()
    return {"python": platform.python_version(), "numpy": np.__version__,
            "pymunk": pymunk.version, "matplotlib": matplotlib.__version__,
            "machine": platform.machine(), "blas": f"{blas['name']} {blas['version']}",
            "blas_core": _openblas_core(),
            "simd": [name for name in dispatch if features.get(name)],
            "pinned": pinned(),
            "env": {name: os.environ[name] for name in (*NUMERIC_PINS, "OPENBLAS_L2_SIZE")
                    if name in os.environ}}


def worker_pool(workers):
    """A pool of `workers` processes whose BLAS each start with their share of the cores (a
    NumPy starts a thread per core: two such processes side by side ran 3-4x slower). NumPy
    reads the counts when it loads, so the workers are spawned, not forked from this process."""
    added = [name for name in BLAS_THREADS if name not in os.environ]
    os.environ.update({name: str(max(1, (os.cpu_count() or 1) // workers)) for name in added})
    try:   # the workers start here, with this environment
        return multiprocessing.get_context("spawn").Pool(workers)
    finally:
        for name in added:
            del os.environ[name]


def summary_json(summary):
    """summary.json's text: indented, with every list of numbers on one line (the training
    histories hold one number per PPO update)."""
    one_line = lambda m: "[" + " ".join(m.group(1).split()) + "]"
    return re.sub(r"\[\s+([-+0-9.eE,\s]+?)\s+\]", one_line, json.dumps(summary, indent=1))


def task_models(protocol, task, models=None):
    """The models to run of those a protocol has on a task (PD, the CESN alone, the search if
    it has phases, the trained models it configures): `models`, or by default all of them but
    ON_REQUEST. A ValueError names any of `models` the protocol does not have."""
    spec = PROTOCOLS[protocol][task]
    offered = [m for m in MODELS if m in ("pd", "cesn") or (m in TRAINED and m in spec)
               or (m == "search" and spec["search"])]
    missing = [m for m in models or () if m not in offered]
    if missing:
        raise ValueError(f"the {protocol!r} protocol has no {', '.join(missing)} on {task!r} "
                         f"(it has {', '.join(offered)})")
    return [m for m in offered if (m not in ON_REQUEST if models is None else m in models)]


def run_task(task, protocol="ours", quick=False, seeds=None, episodes=None, models=None,
             out="results", workers=2):
    """Stage 1 (a CESN per seed) and the protocol's models (or those of `models` it has) on a
    task; writes the models, figures, GIF and the task's entry of out/summary.json (its results
    and settings), returns (that entry, runs)."""
    spec, t0 = PROTOCOLS[protocol][task], time.perf_counter()
    seeds = seeds or (QUICK["seeds"] if quick else spec["seeds"])
    models = task_models(protocol, task, models)
    sets = target_sets(task)
    cesns = [protocol_cesn(protocol, task, s) for s in range(seeds)]
    alone = [cesn_alone(task, s, c, sets) for s, c in enumerate(cesns)]
    stage1 = {name: [scores[name] for _, scores in alone]
              for name in sets if task != "circle"}   # the CESN alone, per seed
    print(f"[{task}, {protocol}] {seeds} CESNs fitted in {time.perf_counter() - t0:.1f} s" + (
        "; the CESN alone within 1 cm, per seed: " + ", ".join(
            f"{name} {'/'.join(map(str, hits))} of {len(sets[name])}"
            for name, hits in stage1.items()) if stage1 else ""), flush=True)
    directory = os.path.join(out, "models")
    os.makedirs(directory, exist_ok=True)
    trained = [m for m in models if m in TRAINED]
    settings = {m: {**model_settings(protocol, task, m, quick),
                    **({"episodes": episodes} if episodes else {})} for m in trained}
    # The longest jobs first (by control steps), so that the workers finish together.
    cost = lambda m: settings[m]["episodes"] * (1 if m == "ppo_k1" else 0.5)
    jobs = [(task, m, s, protocol, cesns[s], sets, quick, directory, settings[m]["episodes"])
            for m in sorted(trained, key=cost, reverse=True) for s in range(seeds)]
    jobs += [(task, "search", s, protocol, cesns[s], sets, quick)
             for s in range(seeds) if "search" in models]
    jobs += [(task, "pd", 0, protocol, None, sets)] * ("pd" in models)
    if workers > 1:
        with worker_pool(workers) as pool:
            runs = pool.starmap(run_model, jobs, chunksize=1)
    else:
        runs = [run_model(*job) for job in jobs]
    runs += [run for run, _ in alone] * ("cesn" in models)
    for seed, cesn in enumerate(cesns):    # beside the agents run_model saved
        cesn.save(os.path.join(directory, f"{task}_cesn_seed{seed}.npz"))
    summary = summarize(task, runs)
    save_figures(task, runs, summary, sets, out)
    print(f"\n## {task}, protocol {protocol} ({seeds} seeds; {time.perf_counter() - t0:.0f} s)"
          f"\n\n{markdown_table(task, summary)}\n", flush=True)
    # What the runs computed with: this process's environment, and the workers' (each distinct).
    environment = {**numeric_environment(), "workers": []}
    for run in runs:
        if run["environment"] not in environment["workers"]:
            environment["workers"].append(run["environment"])
    summary.update(stage1=stage1, seconds=time.perf_counter() - t0, environment=environment,
                   settings=dict(
        protocol=protocol, seeds=seeds, cesn=cesns[0].config, feedback=spec["feedback"],
        augment=spec["augment"], search=spec["search"], models=models, **settings))
    path, everything = os.path.join(out, "summary.json"), {}
    if os.path.exists(path):   # one entry per task: running one task keeps the others'
        with open(path) as f:
            everything = json.load(f)
    with open(path, "w") as f:
        f.write(summary_json({**everything, task: summary}))
    return summary, runs


def main(argv=None, pin=False):
    """The command line. pin: re-execute the command with NUMERIC_PINS first (as
    `python darc.py` does), unless --unpinned."""
    parser = argparse.ArgumentParser(description="Reproduce the DARC paper's experiments.")
    parser.add_argument("task", nargs="?", default="all", choices=("all", *TASKS))
    parser.add_argument("--protocol", default="ours", choices=tuple(PROTOCOLS),
                        help="paper: the paper's method as written; ours: with the project's "
                        "changes (default)")
    parser.add_argument("--models", help=f"comma-separated, from {','.join(MODELS)} (default: "
                        f"the protocol's, without {','.join(ON_REQUEST)})")
    parser.add_argument("--quick", action="store_true", help="small budget, for smoke tests")
    parser.add_argument("--seeds", type=int, help="training seeds per model")
    parser.add_argument("--episodes", type=int, help="training episodes per run")
    parser.add_argument("--out", help="directory for summary.json and the figures (default "
                        "results/, results/paper/ for the paper protocol; quick/ inside with "
                        "--quick)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="parallel training processes")
    parser.add_argument("--show-settings", action="store_true", help="print every setting "
                        "the command would run with (CESN, search, each model's episodes, env "
                        "and PPO) and exit")
    parser.add_argument("--unpinned", action="store_true", help="run with this CPU's fastest "
                        "BLAS kernels and SIMD loops instead of NUMERIC_PINS (training then "
                        "differs from the committed runs within the seeds' spread)")
    args = parser.parse_args(argv)
    if pin and not args.unpinned:
        pin_numeric_paths()
    print("numeric environment: " + json.dumps(numeric_environment()), flush=True)
    if any(v is not None and v < 1 for v in (args.seeds, args.episodes)):
        parser.error("--seeds and --episodes must be positive")
    models = None if args.models is None else args.models.split(",")
    if models is not None and (not models or not set(models) <= set(MODELS)):
        parser.error(f"--models takes names from {', '.join(MODELS)}, got {args.models!r}")
    tasks = list(TASKS) if args.task == "all" else [args.task]
    if args.show_settings:
        table = {task: settings_table(args.protocol, task, args.quick) for task in tasks}
        print(summary_json(table))
        return table
    for task in tasks:   # before anything runs
        try:
            task_models(args.protocol, task, models)
        except ValueError as e:
            parser.error(f"--models: {e}")
    out = args.out or os.path.join("results", *["paper"] * (args.protocol == "paper"),
                                   *["quick"] * args.quick)
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    summary = {task: run_task(task, args.protocol, args.quick, args.seeds, args.episodes, models,
                              out, args.workers)[0]
               for task in tasks}
    print(f"total {time.perf_counter() - t0:.0f} s; wrote "
          f"{os.path.relpath(os.path.join(out, 'summary.json'))} and the figures")
    return summary


if __name__ == "__main__":
    main(sys.argv[1:], pin=True)
