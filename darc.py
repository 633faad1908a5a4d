"""DARC: a Context-based Echo State Network (stage 1) whose context a PPO agent modulates (stage 2).

Koulaeizadeh and Oztop, "Modulating Reservoir Dynamics via Reinforcement Learning for Efficient
Robot Skill Synthesis". This file is the method, top to bottom: the CESN (Eq. 1-4, Appendix A),
the three tasks and their rewards (Eq. 5, Table 3), the vector env that stage 2 trains in,
evaluation beside the PD controller, stage 2's training, and a search over held contexts that
bounds what stage 2 can get from a CESN. The arm is reacher2d.py, the PPO ppo_numpy.py; with
those two beside it this file runs on its own:

    cesn = fit_task_cesn("reach")                                      # stage 1
    goals = target_sets("reach")["test"]
    print(successes(evaluate(zero_action, "reach", goals, cesn=cesn)))  # the CESN alone: 12
    agent, history = train("reach", goals, 3_000, cesn=cesn, ppo_kw=dict(  # stage 2, a minute
        rollout_steps=256, epochs=30, gamma=1.0, gae_lambda=1.0, lr_actor=1e-3, lr_critic=1e-3,
        init_log_std=-1.5))
    print(successes(evaluate(agent.act, "reach", goals, cesn=cesn)))    # DARC: 41 of the 64

(TaskEnv's default action, "offset", with the PPO settings of ours' reaching DARC; each
protocol's own settings are in experiments/protocols.py.)

The paper's experiments, both protocols, figures and the `python darc.py` command are the
reproduction, in experiments/ (protocols.py holds every setting of a run).
"""
import copy
import json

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
    names a reward weight in Eq. 5). The defaults are the reaching CESN of the project's
    protocol ("ours"): chosen on the reaching task's closed loop, and a strong ridge, whose
    smooth readout the RL module can steer."""

    def __init__(self, n_context, n_feedback, n_output, n_input=0, n_reservoir=600,
                 spectral_radius=0.5, leak=1.0, context_scale=0.3, feedback_scale=0.3,
                 input_scale=1.0, bias_scale=0.2, ridge=1.0, seed=0):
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


# ---------------------------------------------------------------------------------------
# Target sets (paper Fig. 6a) and stage 1 for each task
# ---------------------------------------------------------------------------------------
DEMO_REGION = ((0.08, 0.18), (-20.0, 110.0))   # radius (m), angle (deg): demonstrated + margin
CIRCLE_CENTER, CIRCLE_RADIUS = np.array([0.0, 0.11]), 0.07
# The angles of the extrapolated targets; with the obstacle, the sector the obstacle shadows.
EXTRAPOLATED_DEGREES = {"reach": (-45.0, 150.0), "obstacle": (-30.0, 75.0)}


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


def fit_task_cesn(task, seed=0, feedback=True, augment="relabel", **settings):
    """Stage 1: PD demonstrations of the task's training targets -> a CESN with context (the
    target) and, with feedback, (q, qdot), fitted with `augment` (CESN.fit); settings are
    CESN's (its defaults otherwise). seed sets the reservoir and the augmentation noise. Circle
    tracking reuses the obstacle task's demonstrations, as the paper reuses its CESN."""
    source = "obstacle" if task == "circle" else task
    demos = r2d.collect_demonstrations(target_sets(source)["train"], TASKS[source]["steps"],
                                       TASKS[source]["obstacle"])
    cesn = CESN(2, 4 if feedback else 0, 4, seed=seed, **settings)
    return cesn.fit(demos, augment=augment, seed=seed)


class TaskEnv:
    """num_envs arms doing one task, as a vector env that ppo_numpy.PPO.learn accepts.

    With a CESN (DARC) the action a in [-1, 1]^2 sets the CESN's context as `action` says
    (ACTIONS; default "offset", where a = 0 is the CESN alone), held for k control steps while
    the CESN drives the arm with its torque outputs. Without one (the PPO baseline) the action
    is the torque, held for k steps. The observation is the paper's state [cos q, sin q, q,
    qdot, p_target, p_tip] (reacher2d's order), plus the offset for "increment" and the share
    of the episode left (time_left). A decision's reward is the task's reward summed over its
    k steps. Episodes end at the task's horizon (terminated:
    it pays the terminal reward there) and restart at once with a new target (same-step
    autoreset, the last observation in info["final_obs"]).

    goals: (n, 2) static targets, or (n, steps, 2) moving ones. Training draws one for each
    episode, uniformly (focus 0, the paper's) or, with focus f in (0, 1), goal g with
    probability proportional to 1 - f s_g, s_g its running success rate; evaluate() runs each
    goal once."""

    def __init__(self, task, goals, num_envs=16, cesn=None, k=None, seed=0, action=None,
                 delta=None, time_left=False, focus=0.0):
        action = "offset" if cesn is not None and action is None else action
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


# ---------------------------------------------------------------------------------------
# Evaluation, beside the PD controller, and stage 2's training
# ---------------------------------------------------------------------------------------
def zero_action(obs):
    """The action 0 in every env. With a CESN and the "offset" action (TaskEnv's default) it is
    the CESN alone, its context the target at every step; without a CESN, zero torque."""
    return np.zeros((len(obs), r2d.ACT_DIM))


def evaluate(policy, task, goals, cesn=None, k=None, env_kw=None):
    """Run one episode per goal with policy(obs) -> actions (n, 2): a trained agent's mean
    action (agent.act), or zero_action for the CESN alone. env_kw: TaskEnv's options. Returns
    per-episode arrays: final_distance, path_length, collision_steps, the fingertip and joint
    paths (n, steps + 1, 2), and with a CESN the contexts (n, steps, 2)."""
    env = TaskEnv(task, goals, num_envs=len(goals), cesn=cesn, k=k, **(env_kw or {}))
    obs, _ = env.reset(goal_indices=np.arange(len(goals)))
    paths, qs, contexts = [env.arms.fingertip[None]], [env.arms.q[None]], []
    collisions = np.zeros(len(goals), int)
    for _ in range(env.steps // env.k):
        obs, _, _, _, info = env.step(policy(obs), autoreset=False)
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


def successes(result):
    """The reaching tasks' score: how many episodes ended within 1 cm of their target."""
    return int(np.sum(result["final_distance"] < SUCCESS_RADIUS))


def radial_errors(paths):
    """Circle tracking's error at every step: | |p - centre| - radius | (n, steps)."""
    return np.abs(np.linalg.norm(paths[:, 1:] - CIRCLE_CENTER, axis=-1) - CIRCLE_RADIUS)


def tracking_error(result):
    """Circle tracking's score: the mean radial error over every step of every episode (m)."""
    return float(radial_errors(result["paths"]).mean())


def train(task, goals, episodes, cesn=None, k=None, seed=0, num_envs=64, env_kw=None,
          ppo_kw=None, callback=None, log_every=5):
    """Stage 2: PPO on the task for `episodes` episodes (rounded down to whole PPO updates, at
    least one), DARC if cesn is given, else PPO on torques. env_kw goes to TaskEnv, ppo_kw to
    ppo_numpy.PPO (whose defaults are CleanRL's). Returns the agent and its history (one entry
    per PPO update)."""
    env = TaskEnv(task, goals, num_envs=num_envs, cesn=cesn, k=k, seed=seed, **(env_kw or {}))
    agent = ppo_numpy.PPO(env.obs_dim, r2d.ACT_DIM, seed=seed, **(ppo_kw or {}))
    history = agent.learn(env, episodes * (env.steps // env.k), callback=callback,
                          log_every=log_every, seed=seed)
    return agent, history


# ---------------------------------------------------------------------------------------
# The search: a bound from held contexts per goal (no policy)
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
        miss = radial_errors(out["paths"]).mean(1) if task == "circle" else out["final_distance"]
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


if __name__ == "__main__":     # the reproduction's command line (experiments/reproduce.py)
    try:
        from experiments import reproduce
    except ModuleNotFoundError:
        raise SystemExit("python darc.py runs the reproduction in the project's experiments/ "
                         "folder; copied alone, darc.py is a module: import darc") from None
    reproduce.main()
