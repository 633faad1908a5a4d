"""DARC: a Context-based Echo State Network (stage 1) whose context a PPO agent modulates (stage 2).

Koulaeizadeh and Oztop, "Modulating Reservoir Dynamics via Reinforcement Learning for Efficient
Robot Skill Synthesis". This file holds the CESN, the tasks and the experiments; the arm is in
reacher2d.py and the PPO in ppo_numpy.py.
"""
import argparse
import copy
import json
import multiprocessing
import os
import sys
import time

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

    def _inputs(self, name, v, n, lead):
        """v as a float array of shape lead + (n,), or (n,) for every row; None if the CESN
        takes no such input."""
        if n == 0:
            return None
        if v is None:
            raise ValueError(f"this CESN takes {name} of size {n}; got None")
        v = np.asarray(v, dtype=float)
        if v.shape not in ((n,), (*lead, n)):
            raise ValueError(f"{name} must have shape {(*lead, n)} or ({n},), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} contains NaN or inf")
        return v

    def _drive(self, c, f, u):
        """The inputs' part of Eq. 1, W_b + W_c c + W_f f + W_u u, for arrays of any leading
        shape (one step of a batch, or whole sequences at once)."""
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
        x(t) = (1 - alpha) x(t-1) + alpha tanh(W_x x(t-1) + drive)."""
        self.x = (1 - self.alpha) * self.x + self.alpha * np.tanh(self.x @ self.W_x.T + drive)
        return self.x

    def update(self, c, f=None, u=None):
        """Eq. 1-2: advance the reservoir state one step; returns the new state (batch, N)."""
        lead = self.x.shape[:1]
        c = self._inputs("context", c, self.n_context, lead)
        f = self._inputs("feedback", f, self.n_feedback, lead)
        u = self._inputs("input", u, self.n_input, lead)
        return self._advance(self._drive(c, f, u))

    def run(self, context, feedback=None, input=None):
        """Drive the reservoir from a zero state over whole sequences, open loop, and return the
        readout at every step, (batch, T, n_output). context (batch, T, n_context), feedback
        and input likewise (None where the CESN has none). The inputs' drive of all steps is
        one matrix product each; only W_x x(t-1) is left to the loop over time."""
        if np.ndim(context) != 3 or self.W_out is None:
            raise ValueError("run() needs context of shape (batch, T, n_context) and a fitted CESN")
        lead = np.shape(context)[:2]
        drive = self._drive(self._inputs("context", context, self.n_context, lead),
                            self._inputs("feedback", feedback, self.n_feedback, lead),
                            self._inputs("input", input, self.n_input, lead))
        self.reset(lead[0])
        states = np.empty(drive.shape)
        for t in range(lead[1]):
            states[:, t] = self._advance(drive[:, t])
        return self.readout(states)

    def readout(self, x):
        """Eq. 4: y = W_out [1, x] for states x of shape (..., N)."""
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
        by reacher2d.collect_demonstrations (plus "reference" (T, 2) for augment="relabel",
        and "input" (T, n_input), Eq. 1's u(t), for a CESN with n_input > 0).
        augment (paper Appendix A) adds `copies` noisy copies of every episode whose feedback
        carries uniform noise of +-noise times each channel's range:
          "paper":   the outputs stay the clean demonstration;
          "relabel": the torque targets are the PD controller's action at the noisy state
                     (DART-style), so the readout learns to correct a perturbed arm.
        States of the first `washout` steps are left out of the regression."""
        C, F, U, Y, ref = self._stack(demos, augment)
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
        sizes = {"context": self.n_context, "feedback": self.n_feedback, "input": self.n_input,
                 "trajectory": self.n_output, "reference": 2 * (augment == "relabel")}
        out = []
        for key, n in sizes.items():
            if n == 0 and key in ("feedback", "input", "reference"):
                out.append(None)    # the CESN takes no such input (or no relabelling)
                continue
            try:
                a = np.stack([d[key] for d in demos]).astype(float)
            except KeyError as e:
                raise ValueError(f"a demonstration lacks the key {e}") from None
            except ValueError as e:
                raise ValueError(f"demonstrations must all have the same length ({e})") from None
            if a.ndim != 3 or a.shape[-1] != n or not np.all(np.isfinite(a)):
                raise ValueError(f"every demonstration's {key} must be a finite (T, {n}) "
                                 f"array for this CESN, got shape {a.shape[1:]}")
            out.append(a)
        return out   # context, feedback, input, trajectory, reference


# ---------------------------------------------------------------------------------------
# Tasks (paper Sections 4-5, rewards of Eq. 5 and Table 3)
# ---------------------------------------------------------------------------------------
OBSTACLE = r2d.Obstacle((0.15, 0.05), 0.02)
# Per task: steps per episode, decision period k, reward constants of Table 3 and the PPO
# setting (PPO_CONFIGS).
TASKS = {
    "reach":    dict(steps=50, k=25, alpha=-1.0, beta=2.0, gamma=100.0, c=100.0, eta=None,
                     obstacle=None, ppo="short"),
    "obstacle": dict(steps=100, k=5, alpha=-0.5, beta=1.0, gamma=100.0, c=100.0, eta=None,
                     obstacle=OBSTACLE, ppo="long"),
    "circle":   dict(steps=300, k=5, alpha=-0.01, beta=0.01, gamma=None, c=10.0, eta=100.0,
                     obstacle=OBSTACLE, ppo="track"),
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
    each episode; evaluate() runs each goal once.
    delta (DARC only): the action changes the context instead of setting it, offset o <- clip(o +
    delta a, -1, 1) from o = 0, and o joins the observation; time=True adds the fraction of the
    episode left to it. focus in [0, 1): training draws goal g with probability proportional to
    1 - focus s_g, s_g its running success rate (0: uniformly, as in the paper)."""

    def __init__(self, task, goals, num_envs=16, cesn=None, k=None, seed=0, delta=None,
                 time=False, focus=0.0):
        if delta is not None and (cesn is None or not 0 < delta <= 2):
            raise ValueError(f"delta must be None or in (0, 2] and needs a CESN, got {delta!r}")
        if not 0 <= focus < 1:
            raise ValueError(f"focus must be in [0, 1), got {focus!r}")
        self.delta, self.time, self.focus = delta, bool(time), float(focus)
        self.obs_dim = r2d.OBS_DIM + 2 * (delta is not None) + self.time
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
        self.goal_index = np.zeros(num_envs, int)
        self.t = np.zeros(num_envs, int)
        self.path_length, self.error_sum = np.zeros(num_envs), np.zeros(num_envs)
        self.offset = np.zeros((num_envs, 2))    # the context set so far, in CONTEXT_RANGE units
        self.success_rate = np.zeros(len(goals))

    def _start(self, mask, goal_indices):
        """Start new episodes in the envs of mask, at the given goals."""
        self.goal_index[mask], self.t[mask], self.offset[mask] = goal_indices, 0, 0.0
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
        q = self.arms.q
        goal = self.goals[self.goal_index, np.minimum(self.t, self.steps - 1)]
        parts = [np.cos(q), np.sin(q), q, self.arms.qdot, goal, self.arms.fingertip]
        parts += [self.offset] * (self.delta is not None)
        parts += [(1.0 - self.t / self.steps)[:, None]] * self.time
        return np.hstack(parts)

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
        if self.delta is not None:
            self.offset = a = np.clip(self.offset + self.delta * a, -1.0, 1.0)
        reward, hits, tips, qs = np.zeros(self.num_envs), np.zeros(self.num_envs, int), [], []
        for _ in range(self.k):
            goal = self.goals[self.goal_index, self.t]
            if self.cesn is None:
                u = a
            else:
                f = np.hstack([self.arms.q, self.arms.qdot]) if self.cesn.n_feedback else None
                u = np.clip(self.cesn.step(goal + CONTEXT_RANGE * a, f)[:, 2:4], -1.0, 1.0)
            before = self.arms.fingertip
            _, _, _, _, info = self.arms.step(u)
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
                "q": np.array(qs), "action": a, "path_length": self.path_length.copy()}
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
    """Run one episode per goal with policy(obs) -> actions (n, 2) (None: zero actions, i.e. the
    CESN alone). Returns a dict of per-episode arrays: final_distance, path_length,
    collision_steps, return, the fingertip paths (n, steps + 1, 2) and joint paths, and per
    decision the observations, actions and rewards (n, decisions, ...)."""
    env = TaskEnv(task, goals, num_envs=len(goals), cesn=cesn, k=k, **(env_kw or {}))
    obs, _ = env.reset(goal_indices=np.arange(len(goals)))
    paths, qs, actions = [env.arms.fingertip[None]], [env.arms.q[None]], []
    observations, rewards, chosen = [], [], []
    collisions = np.zeros(len(goals), int)
    for _ in range(env.steps // env.k):
        action = np.zeros((len(goals), 2)) if policy is None else policy(obs)
        observations.append(obs)
        chosen.append(np.clip(action, -1.0, 1.0))
        obs, reward, done, _, info = env.step(action, autoreset=False)
        rewards.append(reward)
        collisions += info["collision_steps"]
        paths.append(info["tips"])
        qs.append(info["q"])
        actions.append(np.repeat(info["action"][:, None], env.k, axis=1))
    per_decision = lambda x: np.stack(x, axis=1)    # (n, decisions, ...)
    out = {"final_distance": info["distance"], "path_length": info["path_length"],
           "collision_steps": collisions, "return": np.sum(rewards, axis=0),
           "paths": np.concatenate(paths).transpose(1, 0, 2),
           "q": np.concatenate(qs).transpose(1, 0, 2),
           "obs": per_decision(observations), "actions": per_decision(chosen),
           "rewards": per_decision(rewards)}
    if cesn is not None:   # the context the CESN got at every step (n, steps, 2)
        out["contexts"] = env.goals + CONTEXT_RANGE * np.concatenate(actions, axis=1)
    return out


def open_loop(plan):
    """A policy that plays plan[:, d] at its d-th call: one fixed action sequence per episode."""
    steps = iter(np.moveaxis(np.asarray(plan, float), 1, 0))
    return lambda obs: next(steps)


def search_contexts(task, goals, cesn, phases=4, population=16, iterations=10, seed=0,
                    candidates=None, init_std=0.5, env_kw=None):
    """The cross-entropy method per goal over `phases` piecewise-constant DARC actions (context
    offsets in [-1, 1]^2, each held for an equal share of the episode's decisions), scored by
    the final distance (circle: the mean tracking error) plus 1 m per collision step.

    Not a policy: it sees every goal's outcome, so it bounds what a stage-2 policy can get from
    this CESN. All goals x candidates run as one batch. candidates (m, phases, 2), if given, is
    the first population (for every goal); init_std is the first population's spread around
    the CESN alone. env_kw: DARC's TaskEnv options (delta: the plans are changes of the
    context). Returns evaluate()'s dict for each goal's best plan, with "plan" (n, phases, 2)
    and "rollouts" per goal."""
    spec = TASKS[task]
    decisions = spec["steps"] // spec["k"]
    if not (isinstance(phases, int) and phases >= 1 and decisions % phases == 0):
        raise ValueError(f"phases must be a positive divisor of the {decisions} decisions")
    if population < 2 or iterations < 1 or not init_std > 0:
        raise ValueError("need population >= 2, iterations >= 1 and init_std > 0")
    if candidates is not None:
        candidates = np.clip(np.asarray(candidates, float), -1.0, 1.0)
        if candidates.ndim != 3 or candidates.shape[1:] != (phases, 2):
            raise ValueError(f"candidates must have shape (m, {phases}, 2)")
    goals = np.asarray(goals, float)
    n, rng = len(goals), np.random.default_rng(seed)
    mean, std = np.zeros((n, phases, 2)), np.full((n, phases, 2), float(init_std))
    best_plan, best_score, rollouts = np.zeros((n, phases, 2)), np.full(n, np.inf), 0
    for it in range(iterations):
        if it == 0 and candidates is not None:
            plans = np.repeat(candidates[None], n, axis=0)            # (n, m, phases, 2)
        else:
            noise = rng.standard_normal((n, population, phases, 2))
            noise[:, 0] = 0.0     # the mean itself (at first, the CESN alone) stays a candidate
            plans = np.clip(mean[:, None] + std[:, None] * noise, -1.0, 1.0)
        m = plans.shape[1]
        out = evaluate(open_loop(np.repeat(plans.reshape(n * m, phases, 2), decisions // phases,
                                           axis=1)),
                       task, np.repeat(goals, m, axis=0), cesn=cesn, env_kw=env_kw)
        miss = (tracking_errors(out["paths"]).mean(1) if task == "circle"
                else out["final_distance"])
        score = (miss + 1.0 * out["collision_steps"]).reshape(n, m)
        rollouts += m
        order = np.argsort(score, axis=1)
        i = order[:, 0]
        better = score[np.arange(n), i] < best_score
        best_plan[better] = plans[better, i[better]]
        best_score[better] = score[better, i[better]]
        elite = np.take_along_axis(plans, order[:, :max(2, m // 4), None, None], axis=1)
        mean, std = elite.mean(axis=1), elite.std(axis=1) + 0.02    # a floor keeps it searching
    result = evaluate(open_loop(np.repeat(best_plan, decisions // phases, axis=1)), task, goals,
                      cesn=cesn, env_kw=env_kw)
    return {**result, "plan": best_plan, "rollouts": rollouts}


# ---------------------------------------------------------------------------------------
# Stage 2: PPO learns the context (DARC) or the torques (the PPO baseline)
# ---------------------------------------------------------------------------------------
# PPO settings, shared by DARC and the PPO baseline of a task (same period k, same reward,
# same episodes). "short": a reaching episode has two decisions, so returns are Monte Carlo
# (gamma = lambda = 1), updates come often (4 decisions per env, 30 epochs) and a small initial
# std explores around the CESN alone. "long" (20-60 decisions): discounting, GAE and CleanRL's
# slower, steadier updates; the faster ones drove the obstacle policy to a no-collision,
# no-reach optimum within 500 episodes. "track": "long" exploring less, since the CESN alone
# already tracks the circle to about 1 cm (initial std 0.05 instead of 0.14: 8.4 mm against
# 15.4 mm after 2000 and 1000 episodes, one seed). "k1": PPO acting every step, CleanRL's defaults.
_CLEANRL = dict(hidden=(64, 64), rollout_steps=2048, epochs=10, minibatch_size=64,
                gamma=0.99, gae_lambda=0.95, lr_actor=3e-4, lr_critic=3e-4)
PPO_CONFIGS = {
    "short": {**_CLEANRL, "rollout_steps": 256, "epochs": 30, "gamma": 1.0, "gae_lambda": 1.0,
              "lr_actor": 1e-3, "lr_critic": 1e-3, "init_log_std": -1.5},
    "long": {**_CLEANRL, "init_log_std": -2.0},
    "track": {**_CLEANRL, "init_log_std": -3.0},
    "k1": {**_CLEANRL, "init_log_std": -0.5},
}


def warm_start(agent, task, goals, cesn, env_kw=None, seed=0, **search_kw):
    """Behaviour cloning of the search (search_contexts in DARC's own env, on the training
    goals) into the agent: its policy mean learns the best plans of the goals they solve
    (within 1 cm, no collision), its value their returns. Returns the episodes spent."""
    found = search_contexts(task, goals, cesn, seed=seed, env_kw=env_kw, **search_kw)
    solved = (found["final_distance"] < SUCCESS_RADIUS) & (found["collision_steps"] == 0)
    if solved.any():
        agent.imitate(found["obs"][solved], found["actions"][solved], found["rewards"][solved])
    return len(goals) * (found["rollouts"] + 1)      # + 1: the replay of the best plans


def train(task, goals, episodes, cesn=None, k=None, seed=0, num_envs=64, log_every=5,
          callback=None, env_kw=None, warm=None, **ppo_kw):
    """Train PPO on the task for `episodes` episodes: DARC if cesn is given, else the torque
    baseline. env_kw goes to TaskEnv (delta, time, focus). warm (DARC only): search_contexts'
    settings for a warm start (warm_start), whose rollouts count in the episodes. Returns the
    agent and its history (one entry per PPO update, episodes counted from the start)."""
    env = TaskEnv(task, goals, num_envs=num_envs, cesn=cesn, k=k, seed=seed, **(env_kw or {}))
    config = {**PPO_CONFIGS[env.task["ppo"] if env.k > 1 else "k1"], **ppo_kw}
    agent = ppo.PPO(env.obs_dim, r2d.ACT_DIM, seed=seed, **config)
    spent = 0
    if warm is not None:
        if cesn is None:
            raise ValueError("a warm start needs a CESN (it searches DARC's contexts)")
        spent = warm_start(agent, task, goals, cesn, env_kw, seed, **warm)
        if spent >= episodes:
            raise ValueError(f"the warm start spent {spent} of the {episodes} episodes")

    def counted(agent, entry):
        entry["episodes"] += spent
        return None if callback is None else callback(agent, entry)

    history = agent.learn(env, (episodes - spent) * (env.steps // env.k), callback=counted,
                          log_every=log_every, seed=seed)
    return agent, history


# ---------------------------------------------------------------------------------------
# Target sets (paper Fig. 6a) and the CESN of each task
# ---------------------------------------------------------------------------------------
DEMO_REGION = ((0.08, 0.18), (-20.0, 110.0))   # radius (m), angle (deg): demonstrated + margin
CIRCLE_CENTER, CIRCLE_RADIUS = np.array([0.0, 0.11]), 0.07
# Size, radius, leak and scales chosen on the reaching task's closed loop (README: a small
# sweep); the ridge on stage 2: a strong ridge gives a smoother readout, whose closed loop the
# RL module can steer. With ridge 1e-2 -> 1, DARC reached 7 -> 28 of the obstacle task's 64
# test targets and 57 -> 55 of reaching's (one seed each, 5000 and 20000 episodes).
CESN_CONFIG = dict(n_reservoir=300, spectral_radius=0.5, leak=1.0, context_scale=0.3,
                   feedback_scale=0.3, ridge=1.0)
AUGMENT = "relabel"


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


def extrapolated_targets(n, seed, obstacle=None, radii=(0.04, 0.20), degrees=(-45.0, 150.0)):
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


# The angles of the extrapolated targets; with the obstacle, the sector the obstacle shadows.
EXTRAPOLATED_DEGREES = {"reach": (-45.0, 150.0), "obstacle": (-30.0, 75.0)}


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
            "test": extrapolated_targets(64, 0, obstacle, degrees=degrees),
            "heldout": extrapolated_targets(64, 1, obstacle, degrees=degrees)}


def fit_task_cesn(task, augment=AUGMENT, seed=0, **config):
    """Stage 1: PD demonstrations of the task's training targets -> a fitted CESN with context
    (the target) and feedback (q, qdot). Circle tracking reuses the obstacle task's CESN."""
    source = "obstacle" if task == "circle" else task
    demos = r2d.collect_demonstrations(target_sets(source)["train"], TASKS[source]["steps"],
                                       TASKS[source]["obstacle"])
    cesn = CESN(2, 4, 4, seed=seed, **{**CESN_CONFIG, **config})
    return cesn.fit(demos, augment=augment, seed=seed)


# ---------------------------------------------------------------------------------------
# Experiments: every model on a task's test goals (paper Section 5)
# ---------------------------------------------------------------------------------------
PAPER = {   # the paper's results, to print beside ours
    "reach": {"pd": "-", "cesn": "2/128", "search": "-", "darc": "77/128", "ppo": "15/128",
              "ppo_k1": "-"},
    "obstacle": {"pd": "-", "cesn": "0/256", "search": "-", "darc": "256/256", "ppo": "171/256",
                 "ppo_k1": "-"},
    "circle": {"pd": "ground truth", "cesn": "worst", "darc": "close to PD", "ppo": "worse",
               "ppo_k1": "-"},
}
# Training seeds and episodes per training run, (full, --quick), the same for DARC and both PPO
# baselines; the TaskEnv options of DARC and of the PPO baselines (README: the levers, 4 seeds
# each). DARC: the action as a change of the context, with the context so far and the time left
# in the observation, reached 155/256 obstacle targets against 126/256 at 5,000 episodes,
# 181/256 at 15,000; on reaching (20,000) 223/256 against 217/256, held-out 210/256 against
# 188/256. Drawing the goals not yet solved more often (focus 0.75) then gave 203/256 (held-out
# 171/256) and 233/256 (228/256). On the circle (one goal) neither helped: 6,000 episodes did.
PROTOCOL = {
    "reach": dict(seeds=(2, 1), episodes=(20000, 300),
                  darc_env=dict(delta=1.0, time=True, focus=0.75), ppo_env=dict(focus=0.75)),
    "obstacle": dict(seeds=(4, 1), episodes=(15000, 150),
                     darc_env=dict(delta=0.25, time=True, focus=0.75), ppo_env=dict(focus=0.75)),
    "circle": dict(seeds=(3, 1), episodes=(6000, 40)),
}
MODELS = ("pd", "cesn", "search", "darc", "ppo", "ppo_k1")
# The search bound (search_contexts) per task: one plan per decision for reaching's two,
# four phases of five decisions for the obstacle task (16 candidates x 10 iterations).
SEARCH = {"reach": dict(phases=2), "obstacle": dict(phases=4)}
SEARCH_QUICK = dict(population=4, iterations=2)
CURVE_POINTS = 10     # test-set evaluations during each training run
ANIMATION = {"reach": dict(episodes=(0, 1, 2), stride=2),
             "obstacle": dict(episodes=(0, 1, 2), stride=4),
             "circle": dict(episodes=(0,), stride=6)}   # test goals shown, steps per frame


def env_options(task, model):
    """The TaskEnv options PROTOCOL gives a model: DARC's, or the PPO baselines'."""
    return PROTOCOL[task].get("darc_env" if model == "darc" else "ppo_env", {})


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
    """One number for a run on its test goals: successes within 1 cm, or for the circle the
    mean tracking error (m)."""
    if task == "circle":
        return float(tracking_errors(result["paths"]).mean())
    return int(np.sum(result["final_distance"] < SUCCESS_RADIUS))


def run_model(task, model, seed, episodes, cesn, sets, quick=False, save_dir=None):
    """Train one model (DARC, PPO or PPO at k = 1) with one seed and evaluate it with its mean
    action, also CURVE_POINTS times during training; PD, the CESN alone and the search need no
    training. Returns per-episode results."""
    t0, curve, held = time.perf_counter(), [], None
    if model == "pd":
        test = evaluate_pd(task, sets["test"])
    elif model == "cesn":
        test = evaluate(None, task, sets["test"], cesn=cesn)
    elif model == "search":
        config = {**SEARCH[task], **(SEARCH_QUICK if quick else {})}
        test = search_contexts(task, sets["test"], cesn, seed=seed, **config)
        held = search_contexts(task, sets["heldout"], cesn, seed=seed, **config)
    else:
        net, k = (cesn if model == "darc" else None), (1 if model == "ppo_k1" else None)
        env_kw = env_options(task, model)
        every = max(1, episodes // CURVE_POINTS)

        def progress(agent, entry):
            if entry["episodes"] < every * (len(curve) + 1):
                return
            curve.append((entry["episodes"], test_score(
                task, evaluate(agent.act, task, sets["test"], cesn=net, k=k, env_kw=env_kw))))
            print(f"  {task:8s} {model:6s} seed {seed}  episodes {entry['episodes']:6d}/{episodes}"
                  f"  mean return {entry['mean_return']:8.2f}  test {curve[-1][1]:.4g}  "
                  f"{time.perf_counter() - t0:6.1f} s", flush=True)

        agent, history = train(task, sets["test"], episodes, cesn=net, k=k, seed=seed,
                               log_every=0, callback=progress, env_kw=env_kw)
        test = evaluate(agent.act, task, sets["test"], cesn=net, k=k, env_kw=env_kw)
        if not curve or curve[-1][0] != history[-1]["episodes"]:
            curve.append((history[-1]["episodes"], test_score(task, test)))
        if "heldout" in sets:
            held = evaluate(agent.act, task, sets["heldout"], cesn=net, k=k, env_kw=env_kw)
        if save_dir is not None:
            agent.save(os.path.join(save_dir, model_file(task, model, seed)))
    return {"task": task, "model": model, "seed": seed, "test": test, "heldout": held,
            "curve": curve, "seconds": time.perf_counter() - t0,
            "episodes": 0 if model in ("pd", "cesn", "search") else episodes}


TRAINED_FORMAT = "darc.trained/1"
TRAINED = ("darc", "ppo", "ppo_k1")


def model_file(task, model, seed):
    return f"{task}_{model}_seed{seed}.npz"


def save_trained(task, cesn, seeds, episodes, directory):
    """The manifest of a task's trained models in directory/models: what load_trained needs."""
    cesn.save(os.path.join(directory, f"{task}_cesn.npz"))
    manifest = {"format": TRAINED_FORMAT, "task": task, "episodes": episodes,
                "cesn": f"{task}_cesn.npz", "darc_env": env_options(task, "darc"),
                "ppo_env": env_options(task, "ppo"),
                "files": {m: [model_file(task, m, s) for s in range(seeds)] for m in TRAINED}}
    with open(os.path.join(directory, f"{task}.json"), "w") as f:
        json.dump(manifest, f, indent=1)


def load_trained(task, directory="results"):
    """The models that `python darc.py` trained for a task, without training: {"cesn": CESN,
    "darc": [PPO per seed], "ppo": [...], "ppo_k1": [...], "darc_env": DARC's TaskEnv options}."""
    models = os.path.join(directory, "models")
    try:
        with open(os.path.join(models, f"{task}.json")) as f:
            manifest = json.load(f)
    except (OSError, ValueError) as e:
        raise ValueError(f"no trained models for {task!r} in {models} ({e}); "
                         f"`python darc.py {task}` writes them") from None
    if manifest.get("format") != TRAINED_FORMAT or manifest.get("task") != task:
        raise ValueError(f"{models}/{task}.json was written by another version of darc.py "
                         f"(format {manifest.get('format')!r}, expected {TRAINED_FORMAT!r})")
    out = {"cesn": CESN.load(os.path.join(models, manifest["cesn"])),
           "darc_env": manifest["darc_env"]}
    for model in TRAINED:
        out[model] = [ppo.PPO.load(os.path.join(models, name))
                      for name in manifest["files"][model]]
    return out


def mean_sem(x):
    x = np.asarray(x, float).ravel()
    sem = x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0
    return float(x.mean()), float(sem)


def summarize(task, runs):
    """One summary.json entry per model: the test episodes of all seeds pooled."""
    out = {}
    for model in MODELS:
        mine = [r for r in runs if r["model"] == model]
        if not mine:
            continue
        cat = lambda key, part="test": np.concatenate([r[part][key] for r in mine])
        d, length = cat("final_distance"), cat("path_length")
        entry = {"success": int(np.sum(d < SUCCESS_RADIUS)), "n": len(d),
                 "collision_steps": int(cat("collision_steps").sum()),
                 "train_episodes": mine[0]["episodes"],
                 "train_seconds": float(np.mean([r["seconds"] for r in mine]))}
        entry["final_distance_mean"], entry["final_distance_sem"] = mean_sem(d)
        entry["path_length_mean"], entry["path_length_sem"] = mean_sem(length)
        if task == "circle":   # one value per run (the errors within a run are correlated)
            per_run = [tracking_errors(r["test"]["paths"]).mean() for r in mine]
            entry["tracking_error_mean"], entry["tracking_error_sem"] = mean_sem(per_run)
        if mine[0]["heldout"] is not None:
            held = cat("final_distance", "heldout")
            entry["heldout_success"] = int(np.sum(held < SUCCESS_RADIUS))
            entry["heldout_n"] = len(held)
        if model == "search":
            entry["rollouts_per_target"] = mine[0]["test"]["rollouts"]
        if mine[0]["curve"]:   # the seeds' curves share their episode counts
            curves = np.array([r["curve"] for r in mine], float)   # (seeds, points, 2)
            episodes = curves[0, :, 0].astype(int).tolist()
            if task == "circle":   # the seeds' mean error; successes add up like "success"
                mean = curves[:, :, 1].mean(0).tolist()
                entry["tracking_error_curve"] = [[e, v] for e, v in zip(episodes, mean)]
            else:
                total = curves[:, :, 1].sum(0).astype(int).tolist()
                entry["success_curve"] = [[e, v] for e, v in zip(episodes, total)]
        out[model] = entry
    return out


def markdown_table(task, summary):
    rows = ["| model | ours | paper | final distance (mm) | path length (m) | collision steps "
            "| held-out | episodes/run | train s/run |", "|" + " --- |" * 9]
    for model, s in summary.items():
        ours = (f"{s['tracking_error_mean'] * 1000:.2f} ± {s['tracking_error_sem'] * 1000:.2f} mm"
                if task == "circle" else f"{s['success']}/{s['n']}")
        held = f"{s['heldout_success']}/{s['heldout_n']}" if "heldout_n" in s else "-"
        rows.append(f"| {model} | {ours} | {PAPER[task][model]} | "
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
    goals = sets["test"]
    for ax, model in zip(axes, models):
        run = next(r for r in runs if r["model"] == model)
        draw_workspace(ax, TASKS[task]["obstacle"])
        for i, path in enumerate(run["test"]["paths"][:n]):
            ax.plot(path[:, 0], path[:, 1], color=f"C{i % 10}", lw=1)
            g = goals[i].reshape(-1, 2)
            ax.plot(g[:, 0], g[:, 1], "k--" if task == "circle" else "kx", lw=0.8, ms=5)
        ax.set_title(model)
    return fig


def plot_bars(task, summary):
    """Means with SEM bars (paper Fig. 5 / 7b)."""
    keys = ([("tracking_error", "tracking error (mm)", 1000)] if task == "circle" else
            [("final_distance", "final distance (mm)", 1000),
             ("path_length", "path length (m)", 1)])
    fig, axes = _figure(len(keys), (4.0, 3.2))
    models = list(summary)
    for ax, (key, label, scale) in zip(axes, keys):
        mean = [summary[m][key + "_mean"] * scale for m in models]
        sem = [summary[m][key + "_sem"] * scale for m in models]
        ax.bar(models, mean, yerr=sem, capsize=4, color=[COLORS[m] for m in models])
        ax.set_ylabel(label)
        ax.set_title(task)
    return fig


def plot_learning(task, summary):
    """Test-set success (or the circle's tracking error) of the mean action during training,
    seeds pooled, beside the search bound and the models that need no training."""
    fig, (ax,) = _figure(1, (5.0, 3.2))
    key = "tracking_error" if task == "circle" else "success"
    for model, s in summary.items():
        if key + "_curve" in s:
            e, v = np.array(s[key + "_curve"]).T
            ax.plot(e, v * 1000 if task == "circle" else v / s["n"], "o-", ms=3,
                    color=COLORS[model], label=model)
        elif model in ("pd", "cesn", "search"):
            level = s["tracking_error_mean"] * 1000 if task == "circle" else s["success"] / s["n"]
            ax.axhline(level, color=COLORS[model], ls="--", lw=1, label=model)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("tracking error (mm)" if task == "circle"
                  else "share of test targets within 1 cm")
    ax.set_title(f"{task}: learning curves (mean action)")
    ax.legend(fontsize=8)
    return fig


def plot_contexts(task, result, goals, n=4):
    """DARC's context beside the target over the episode, for the first n goals: the context it
    set (circles, joined in time order), the target (x, or the moving target's path) and the
    fingertip path it produced (thin)."""
    fig, (ax,) = _figure()
    draw_workspace(ax, TASKS[task]["obstacle"])
    goals = np.asarray(goals, float).reshape(len(goals), -1, 2)
    for i in range(min(n, len(goals))):
        color = f"C{i}"
        ax.plot(*result["paths"][i].T, color=color, lw=0.8, alpha=0.6)
        ax.plot(*goals[i].T, "--" if goals.shape[1] > 1 else "x", color=color, ms=8, mew=2)
        ax.plot(*result["contexts"][i, ::TASKS[task]["k"]].T, "o-", color=color, mfc="none",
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
        drawn.append([ax.plot([], [], style, **kw)[0] for style, kw in (
            ("-", dict(color=COLORS.get(name, "C3"), lw=1)),                       # trail
            ("-o", dict(color="0.3", lw=3, ms=3)),                                  # arm
            ("x", dict(color="k", ms=8, mew=2)),                                    # target
            ("o", dict(color=COLORS.get(name, "C3"), mfc="none", ms=9, mew=1.5)))])  # context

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


# ---------------------------------------------------------------------------------------
# One command: python darc.py [reach|obstacle|circle|all] [--quick] ...
# ---------------------------------------------------------------------------------------
BLAS_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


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


def run_task(task, quick=False, seeds=None, episodes=None, out="results", workers=2):
    """Stage 1 and every model of a task; writes the figures, returns (summary, runs)."""
    budget = 1 if quick else 0       # index into PROTOCOL's (full, quick) pairs
    seeds = seeds or PROTOCOL[task]["seeds"][budget]
    episodes = episodes or PROTOCOL[task]["episodes"][budget]
    t0 = time.perf_counter()
    sets = target_sets(task)
    cesn = fit_task_cesn(task)
    stage1 = {}   # the CESN alone on each target set (circle tracking has only its one goal)
    for name, goals in sets.items() if task != "circle" else ():
        hits = np.sum(evaluate(None, task, goals, cesn=cesn)["final_distance"] < SUCCESS_RADIUS)
        stage1[f"cesn_{name}"] = f"{hits}/{len(goals)}"
    print(f"[{task}] CESN fitted in {time.perf_counter() - t0:.1f} s" + (
        "; success within 1 cm: " + ", ".join(f"{k} {v}" for k, v in stage1.items())
        if stage1 else ""), flush=True)
    models = os.path.join(out, "models")
    os.makedirs(models, exist_ok=True)
    # Longest jobs first, so the two workers finish together.
    jobs = [(task, m, s, episodes, cesn, sets, quick, models) for m in ("ppo_k1", "darc", "ppo")
            for s in range(seeds)]
    jobs += [(task, m, 0, 0, cesn, sets, quick)
             for m in ("search", "pd", "cesn") if m != "search" or task in SEARCH]
    if workers > 1:
        with worker_pool(workers) as pool:
            runs = pool.starmap(run_model, jobs, chunksize=1)
    else:
        runs = [run_model(*job) for job in jobs]
    save_trained(task, cesn, seeds, episodes, models)
    summary = summarize(task, runs)
    seed0 = {r["model"]: r["test"] for r in runs if r["seed"] == 0}
    animate(task, {m: seed0[m] for m in ("pd", "cesn", "darc", "ppo")}, sets["test"],
            os.path.join(out, f"{task}.gif"), **ANIMATION[task])
    for name, fig in (("contexts", plot_contexts(task, seed0["darc"], sets["test"])),
                      ("targets", plot_targets(task, sets)),
                      ("trajectories", plot_trajectories(task, runs, sets)),
                      ("bars", plot_bars(task, summary)),
                      ("learning", plot_learning(task, summary))):
        fig.savefig(os.path.join(out, f"{task}_{name}.png"), dpi=110)
    print(f"\n## {task} ({seeds} seeds x {episodes} episodes; {time.perf_counter() - t0:.0f} s)"
          f"\n\n{markdown_table(task, summary)}\n", flush=True)
    return {**summary, "stage1": stage1, "darc_env": env_options(task, "darc"),
            "ppo_env": env_options(task, "ppo"), "seconds": time.perf_counter() - t0}, runs


def main(argv=None):
    parser = argparse.ArgumentParser(description="Reproduce the DARC paper's experiments.")
    parser.add_argument("task", nargs="?", default="all", choices=("all", *TASKS))
    parser.add_argument("--quick", action="store_true", help="small budget, for smoke tests")
    parser.add_argument("--seeds", type=int, help="training seeds per model")
    parser.add_argument("--episodes", type=int, help="training episodes per run")
    parser.add_argument("--out", help="directory for summary.json and the figures "
                        "(default results/, or results/quick/ with --quick)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="parallel training processes")
    args = parser.parse_args(argv)
    if (args.seeds is not None and args.seeds < 1) or (args.episodes is not None
                                                       and args.episodes < 1):
        parser.error("--seeds and --episodes must be positive")
    args.out = args.out or ("results/quick" if args.quick else "results")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "summary.json")
    summary = {}
    if os.path.exists(path):   # running one task keeps the others' results
        with open(path) as f:
            summary = json.load(f)
    t0 = time.perf_counter()
    for task in (TASKS if args.task == "all" else [args.task]):
        summary[task], _ = run_task(task, args.quick, args.seeds, args.episodes, args.out,
                                    args.workers)
        with open(path, "w") as f:
            json.dump(summary, f, indent=1)
    print(f"total {time.perf_counter() - t0:.0f} s; wrote {path} and the figures")
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
