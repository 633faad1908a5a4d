"""DARC: a Context-based Echo State Network (stage 1) whose context a PPO agent modulates (stage 2).

Koulaeizadeh and Oztop, arXiv 2411.10991. The method, top to bottom: the CESN (Eq. 1-4,
Appendix A), the tasks and rewards (Eq. 5, Table 1), the vector env of stage 2, evaluation,
training, a search over held contexts, and the model file. With reacher2d.py (the arm) and
ppo_numpy.py (the PPO) beside it, it runs alone, the project's recipe per kind of task its default:

    import os, platform
    # Before NumPy loads, since it reads these then. PPO turns last-bit differences into other
    # policies: one BLAS thread (a GEMM's threads change its last bits) and, on x86-64, the
    # AVX2 code paths (AVX-512 rounds otherwise) make the numbers below the same everywhere.
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    if platform.machine().lower() in ("x86_64", "amd64"):
        os.environ.update(OPENBLAS_CORETYPE="Haswell",
                          NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR")
    import darc

    cesn = darc.fit_task_cesn("reach")                                          # stage 1
    goals = darc.target_sets("reach")["test"]
    alone = darc.evaluate(darc.zero_action, "reach", goals, cesn=cesn)
    print(darc.score(alone, "reach"))                        # the CESN alone: 9 of the 64
    model, history = darc.train("reach", goals, 3_000, cesn=cesn)               # stage 2
    print(darc.score(model.evaluate(goals), "reach"))        # DARC: 22 of the 64
    model.save("reach_darc.npz")      # one file: darc.load_model("reach_darc.npz").evaluate(goals)

The reproduction (both protocols, figures, `python darc.py`) is in experiments/runner/.
"""
import copy
import hashlib
import json

import numpy as np

import ppo_numpy
import reacher2d as r2d

# One seed, independent random streams (ppo_numpy.random_stream): PPO draws from streams 0 (its
# initial weights) and 1 (its samples), the CESN's reservoir from 2, its augmentation noise
# from 3 and TaskEnv's goals from 4, so that no two of them read the same numbers.
RESERVOIR, AUGMENTATION, GOALS = 2, 3, 4


def need(ok, message):
    """Refuse bad input where it enters, with a message that names it."""
    if not ok:
        raise ValueError(message)


# ---------------------------------------------------------------------------------------
# Stage 1: the Context-based Echo State Network (paper Section 3.1)
# ---------------------------------------------------------------------------------------
class CESN:
    """A leaky-tanh reservoir driven by context c and feedback f, with a linear readout.

    Eq. 1:  x_net = W_x x(t-1) + W_c c(t) + W_f f(t) + W_b
    Eq. 2:  x(t)  = (1 - alpha) x(t-1) + alpha tanh(x_net)
    Eq. 3:  W_out = Y X^T (X X^T + ridge I)^-1,   X's columns [1, x(t)], Y's columns y(t)
    Eq. 4:  y(t)  = W_out [1, x(t)]

    Eq. 1's input term W_u u(t) is left out: the arm gives the CESN nothing but its context and
    feedback. W_x is random, scaled to the given spectral radius (the echo-state property); W_c,
    W_f and the bias W_b (a constant input, which Eq. 1 leaves out) are uniform in
    [-scale, scale]. Context and feedback enter normalised to [-1, 1] over the demonstrations'
    ranges (like the paper's Appendix table), so the scales are comparable. The state is
    (batch, N): a step is one matrix product for all episodes. Eq. 2's alpha, the leak rate, is
    `leak` here (alpha names a reward weight in Eq. 5). The defaults are ours' reaching CESN."""

    def __init__(self, n_context, n_feedback, n_output, n_reservoir=600, spectral_radius=0.5,
                 leak=1.0, context_scale=0.3, feedback_scale=0.3, bias_scale=0.2, ridge=1.0,
                 seed=0):
        self.config = {k: v for k, v in locals().items() if k != "self"}   # what save() keeps
        need(0 < leak <= 1, f"leak must be in (0, 1], got {leak}")
        need(n_reservoir >= 1 and n_output >= 1 and min(n_context, n_feedback) >= 0,
             "need n_reservoir >= 1, n_output >= 1 and non-negative input sizes")
        rng = ppo_numpy.random_stream(seed, RESERVOIR)
        W = rng.uniform(-1, 1, (n_reservoir, n_reservoir))
        # The eigenvalue solver's last digits depend on the BLAS's thread count: rounded, the
        # radius (and so W_x) is the same for a seed whatever the machine runs with.
        radius = float(f"{np.max(np.abs(np.linalg.eigvals(W))):.10g}")
        self.W_x = W * (spectral_radius / radius)
        self.W_c = rng.uniform(-context_scale, context_scale, (n_reservoir, n_context))
        self.W_f = rng.uniform(-feedback_scale, feedback_scale, (n_reservoir, n_feedback))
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

    def reset(self, batch=None):
        """Zero the state for `batch` parallel episodes (None: one episode, state shape (1, N))."""
        self.x = np.zeros((1 if batch is None else batch, self.n_reservoir))

    def _drive(self, c, f):
        """The inputs' part of Eq. 1, W_b + W_c c + W_f f (f None: none), any leading shape."""
        drive = self.W_b + ((c - self.c_center) / self.c_half) @ self.W_c.T
        if f is not None:
            drive = drive + ((f - self.f_center) / self.f_half) @ self.W_f.T
        return drive

    def _advance(self, drive):
        """Eq. 1-2 given the inputs' drive:
        x(t) = (1 - leak) x(t-1) + leak tanh(W_x x(t-1) + drive)."""
        self.x = (1 - self.leak) * self.x + self.leak * np.tanh(self.x @ self.W_x.T + drive)
        return self.x

    def readout(self, x):
        """Eq. 4: y = W_out [1, x] for states x of shape (..., N)."""
        need(self.W_out is not None, "the CESN has no readout yet: call fit() first")
        return self.W_out[:, 0] + x @ self.W_out[:, 1:].T

    def update(self, c, f=None):
        """Eq. 1-2: advance the state one step with context c and feedback f, each of shape
        (batch, n) or (n,); returns the new state (batch, N)."""
        for name, v, n in (("context", c, self.n_context), ("feedback", f, self.n_feedback)):
            need(n == 0 or (np.shape(v) in ((n,), (len(self.x), n)) and np.all(np.isfinite(v))),
                 f"{name} must be finite with shape ({len(self.x)}, {n}) or ({n},)")
        return self._advance(self._drive(np.asarray(c, float), f if f is None else
                                         np.asarray(f, float)))

    def step(self, c, f=None):
        """One closed-loop step: update with (c, f), then y = readout (batch, n_output)."""
        return self.readout(self.update(c, f))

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
        need(augment in (None, "paper", "relabel"),
             f"augment must be None, 'paper' or 'relabel', got {augment!r}")
        need(augment is None or self.n_feedback, "feedback augmentation needs feedback")
        C, Y = self._stack(demos, "context", self.n_context), self._stack(
            demos, "trajectory", self.n_output)
        F = self._stack(demos, "feedback", self.n_feedback) if self.n_feedback else None

        def center_half(a):    # the affine map of a's range onto [-1, 1]
            lo, hi = a.reshape(-1, a.shape[-1]).min(0), a.reshape(-1, a.shape[-1]).max(0)
            return (hi + lo) / 2, np.maximum((hi - lo) / 2, 1e-3)
        self.c_center, self.c_half = center_half(C)
        if F is not None:
            self.f_center, self.f_half = center_half(F)
        if augment is not None:
            rng = ppo_numpy.random_stream(seed, AUGMENTATION)
            noisy = F[None] + rng.uniform(-1, 1, (copies,) + F.shape) * noise * (2 * self.f_half)
            Yc = np.repeat(Y[None], copies, axis=0)
            if augment == "relabel":
                ref = self._stack(demos, "reference", 2)
                Yc[..., 2:4] = r2d.pd_action(noisy[..., :2], noisy[..., 2:4], ref[None])
            # The episodes, then their copies: (1 + copies) x as many rows.
            extend = lambda a, more: np.concatenate([a, more.reshape(-1, *a.shape[1:])])
            C = extend(C, np.repeat(C[None], copies, 0))
            F, Y = extend(F, noisy), extend(Y, Yc)
        # Accumulate X X^T and Y X^T step by step instead of storing every state.
        n = self.n_reservoir + 1
        XXt, YXt = np.zeros((n, n)), np.zeros((Y.shape[-1], n))
        self.reset(len(C))
        for t in range(C.shape[1]):
            x = self._advance(self._drive(C[:, t], None if F is None else F[:, t]))
            if t >= washout:
                X = np.hstack([np.ones((len(x), 1)), x])
                XXt += X.T @ X
                YXt += Y[:, t].T @ X
        # Eq. 3 without an inverse: solve (X X^T + ridge I) W_out^T = X Y^T.
        self.W_out = np.linalg.solve(XXt + self.ridge * np.eye(n), YXt.T).T
        self.reset()
        return self

    def save(self, path):
        """One .npz file (cesn_arrays); CESN.load reads it back."""
        np.savez(path, **cesn_arrays(self))

    @staticmethod
    def load(path):
        return cesn_from_arrays(ppo_numpy.read_npz(path, "CESN.save"), path)

    @staticmethod
    def _stack(demos, key, n):
        """Every demonstration's `key` as one (episodes, T, n) array."""
        try:
            a = np.stack([d[key] for d in demos]).astype(float)
        except (KeyError, ValueError, TypeError, IndexError):
            a = np.zeros(0)
        need(a.ndim == 3 and a.shape[-1] == n and np.isfinite(a).all(), "fit() needs at least "
             f"one demonstration, each with a finite (T, {n}) {key} of the same length")
        return a


# ---------------------------------------------------------------------------------------
# Stage 2's tasks (paper Sections 4-5, rewards of Eq. 5 and Table 1)
# ---------------------------------------------------------------------------------------
OBSTACLE = r2d.Obstacle((0.15, 0.05), 0.02)
# A task is a dict of these fields (task_spec checks one):
#   steps, k          control steps per episode T, and the decision period k
#   alpha_d, beta_s   the running reward's weights (Eq. 5, Table 1)
#   bonus, gamma_L    reaching's terminal reward, bonus - gamma_L L on success (the paper names
#                     the bonus c, the letter the context has here)
#   eta_p, center, radius
#                     tracking's terminal reward, bonus - eta_p p_e, and the circle tracked:
#                     its centre (x, y) and radius in m (reaching: all three None)
#   obstacle          a reacher2d.Obstacle, or None
#   sector            reaching: the angles (deg) of the test and held-out targets (tracking: None)
#   demo_steps        the length of the PD demonstrations that fit_task_cesn learns from
# A changed copy is a new task, obeyed everywhere: dict(TASKS["circle"], radius=0.05).
TASKS = {
    "reach":    dict(steps=50, k=25, alpha_d=-1.0, beta_s=2.0, bonus=100.0, gamma_L=100.0,
                     eta_p=None, center=None, radius=None, obstacle=None,
                     sector=(-45.0, 150.0), demo_steps=50),
    "obstacle": dict(steps=100, k=5, alpha_d=-0.5, beta_s=1.0, bonus=100.0, gamma_L=100.0,
                     eta_p=None, center=None, radius=None, obstacle=OBSTACLE,
                     sector=(-30.0, 75.0), demo_steps=100),
    # Circle tracking reuses the obstacle task's demonstrations (100 steps, same obstacle), as
    # the paper reuses its CESN.
    "circle":   dict(steps=300, k=5, alpha_d=-0.01, beta_s=0.01, bonus=10.0, gamma_L=None,
                     eta_p=100.0, center=(0.0, 0.11), radius=0.07, obstacle=OBSTACLE,
                     sector=None, demo_steps=100),
}


def kind(task):
    """A checked task's kind: "tracking" (it has a circle), "obstacle" (reaching around an
    obstacle) or "reaching"; RECIPES holds the project's settings for each."""
    return ("tracking" if task["eta_p"] is not None
            else "reaching" if task["obstacle"] is None else "obstacle")


def task_spec(task):
    """A task's dict, checked, from its name (a key of TASKS) or a dict of TASKS' fields.
    A missing or unknown field, or one of the wrong type or shape, is a ValueError naming it.
    The obstacle may also be given as (centre, radius[, sensor])."""
    if isinstance(task, str):
        need(task in TASKS, f"unknown task {task!r}: the tasks are {', '.join(TASKS)}, or a "
                            "dict of their fields (darc.TASKS)")
        task = TASKS[task]
    need(isinstance(task, dict), f"a task is a name ({', '.join(TASKS)}) or a dict of TASKS' "
                                 f"fields, got {type(task).__name__}")
    fields = list(TASKS["reach"])
    missing, unknown = [f for f in fields if f not in task], [f for f in task if f not in fields]
    need(not (missing or unknown), f"a task's fields are {', '.join(fields)}: missing "
         f"{', '.join(missing) or 'none'}; unknown {', '.join(map(str, unknown)) or 'none'}")
    spec, tracking = dict(task), task["eta_p"] is not None    # eta_p decides the kind
    unused = ("gamma_L", "sector") if tracking else ("eta_p", "center", "radius")
    for name in fields:
        v = spec[name]
        if name in ("steps", "k", "demo_steps"):
            need(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0,
                 f"task field {name!r} must be a positive integer, got {v!r}")
            spec[name] = int(v)
        elif name == "obstacle":
            try:
                spec[name] = v if v is None or isinstance(v, r2d.Obstacle) else r2d.Obstacle(*v)
            except (TypeError, ValueError) as e:
                raise ValueError(f"task field 'obstacle' must be a reacher2d.Obstacle, (centre, "
                                 f"radius[, sensor]) or None, got {v!r} ({e})") from None
        elif name in unused:
            need(v is None, f"task field {name!r} must be None in a "
                            f"{'tracking' if tracking else 'reaching'} task, got {v!r}")
        else:
            pair = name in ("center", "sector")
            try:
                a = np.asarray(v, float)
            except (TypeError, ValueError):
                a = np.array(np.nan)
            need(not isinstance(v, (bool, str)) and a.shape == ((2,) if pair else ())
                 and np.all(np.isfinite(a)) and (name != "radius" or a > 0)
                 and (name != "sector" or a[0] < a[1]),
                 f"task field {name!r} must be "
                 f"{'two finite numbers' if pair else 'a finite number'}"
                 f"{' (low < high, degrees)' * (name == 'sector')}"
                 f"{' > 0' * (name == 'radius')}, got {v!r}")
            spec[name] = tuple(a.tolist()) if pair else float(a)
    need(spec["steps"] % spec["k"] == 0,
         f"task field 'k' ({spec['k']}) must divide 'steps' ({spec['steps']})")
    return spec


def task_json(task):
    """A task as JSON-ready data (the obstacle as [centre, radius, sensor]), which task_spec
    reads back."""
    spec = task_spec(task)
    o = spec["obstacle"]
    return {**spec, "obstacle": None if o is None else [o.center.tolist(), o.radius, o.sensor]}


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
    collision), for a checked task (task_spec)."""
    return (task["alpha_d"] * distance + task["beta_s"] * (distance < STAY_RADIUS)
            + COLLISION_PENALTY * collision)


def terminal_reward(task, final_distance, path_length, mean_error):
    """Reaching: bonus - gamma_L L if the final distance is under 1 cm (else 0); tracking:
    bonus - eta_p p_e; for a checked task (task_spec)."""
    if task["eta_p"] is not None:
        return task["bonus"] - task["eta_p"] * mean_error
    reached = final_distance < SUCCESS_RADIUS
    return np.where(reached, task["bonus"] - task["gamma_L"] * path_length, 0.0)


# The project's recipe for each kind of task (ours' protocol, measured in docs/research.md):
# the CESN's ridge (CESN's other defaults), and for DARC and for PPO on torques the TaskEnv
# options and the PPO settings (every other PPO setting ppo_numpy's default, CleanRL's).
# Reaching has two decisions per episode: Monte Carlo returns (gamma = lambda = 1), frequent
# updates and a small initial std around the CESN alone. The obstacle task and tracking
# (20-60 decisions) keep CleanRL's discounting and GAE; tracking explores least, since the
# CESN alone already follows the circle.
_REACH_PPO = dict(rollout_steps=256, epochs=30, gamma=1.0, gae_lambda=1.0, lr_actor=1e-3,
                  lr_critic=1e-3)
RECIPES = {
    "reaching": dict(cesn=dict(ridge=1.0), darc=dict(
        env_kw=dict(action="increment", delta=1.0, time_left=True, focus=0.9),
        ppo_kw=dict(_REACH_PPO, init_log_std=-1.5)), ppo=dict(
        env_kw=dict(time_left=True, focus=0.75), ppo_kw=dict(_REACH_PPO, init_log_std=-4.0))),
    # A weaker ridge extrapolates further around the obstacle.
    "obstacle": dict(cesn=dict(ridge=0.1), darc=dict(
        env_kw=dict(action="increment", delta=0.25, time_left=True, focus=0.75),
        ppo_kw=dict(init_log_std=-2.0)), ppo=dict(
        env_kw=dict(time_left=True, focus=0.75), ppo_kw=dict(init_log_std=-4.0))),
    "tracking": dict(cesn=dict(ridge=1.0), darc=dict(
        env_kw=dict(action="offset"), ppo_kw=dict(init_log_std=-3.0)), ppo=dict(
        env_kw={}, ppo_kw=dict(init_log_std=-1.5))),
}


# ---------------------------------------------------------------------------------------
# Goals: target sets (paper Fig. 2a), the circle, and the check of goals where they enter
# ---------------------------------------------------------------------------------------
DEMO_REGION = ((0.08, 0.18), (-20.0, 110.0))   # radius (m), angle (deg): demonstrated + margin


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


def circle_goals(task="circle"):
    """A tracking task's moving target: once round its circle, counter-clockwise from the
    lowest point, one position per control step (the tip should be there after step t);
    shape (1, steps, 2)."""
    spec = task_spec(task)
    need(kind(spec) == "tracking", "circle_goals needs a tracking task (eta_p, center, radius)")
    theta = -np.pi / 2 + 2 * np.pi * np.arange(1, spec["steps"] + 1) / spec["steps"]
    circle = np.stack([np.cos(theta), np.sin(theta)], -1)
    return (np.asarray(spec["center"]) + spec["radius"] * circle)[None]


def training_targets(obstacle=None):
    """The demonstrated targets (train) and the targets between them (interp): polar grids
    over DEMO_REGION's core; with an obstacle, none at it, and extra ones on its far side."""
    train = polar_grid(np.linspace(0.10, 0.16, 5), np.linspace(0, 90, 10))
    interp = polar_grid(np.linspace(0.1075, 0.1525, 4), np.linspace(5, 85, 9))
    if obstacle is not None:
        train = train[clears(train, obstacle, 0.01)]
        far = polar_grid(np.linspace(0.12, 0.17, 4), np.linspace(25, 70, 16))
        far = far[clears(far, obstacle, 0.01)]
        need(len(train) and len(far), f"the obstacle {obstacle!r} leaves too few demonstration "
                                      "targets clear of it: move it out of the sector's core")
        train = np.vstack([train, far[np.linspace(0, len(far) - 1, 80 - len(train)).astype(int)]])
        interp = interp[clears(interp, obstacle, 0.01)]
    return train, interp


def target_sets(task):
    """Dict of goal sets of a task (a name or a dict): train (the CESN's demonstrations), interp,
    test (the RL module trains and is tested on it, as in the paper) and heldout (never trained
    on), the last two in the task's sector; a tracking task's test is its circle (circle_goals)."""
    spec = task_spec(task)
    if kind(spec) == "tracking":
        return {"test": circle_goals(spec)}
    train, interp = training_targets(spec["obstacle"])
    return {"train": train, "interp": interp,
            "test": extrapolated_targets(64, 0, spec["obstacle"], spec["sector"]),
            "heldout": extrapolated_targets(64, 1, spec["obstacle"], spec["sector"])}


def check_goals(task, goals):
    """Goals checked, as an array: n static targets (n, 2), or n moving ones (n, steps, 2). A
    goal out of the arm's reach or inside the obstacle is refused, with its index and (x, y)."""
    try:
        given = np.asarray(goals, float)
    except (TypeError, ValueError):
        given = None
    need(given is not None and given.ndim in (2, 3) and len(given)
         and given.shape[1:] in ((2,), (task["steps"], 2)), f"goals must be numbers of shape "
         f"(n, 2) or (n, {task['steps']}, 2) with n >= 1 (one target: [[x, y]]), got "
         f"{repr(goals) if given is None else given.shape}")
    need(np.all(np.isfinite(given)), "goals must be finite: they hold NaN or inf")
    points = given.reshape(len(given), -1, 2)
    r, o, inner = np.linalg.norm(points, axis=-1), task["obstacle"], abs(r2d.L1 - r2d.L2)
    reach = (inner <= r) & (r <= ARM_REACH)
    inside = (np.zeros_like(reach) if o is None
              else np.linalg.norm(points - o.center, axis=-1) < o.radius)
    if not np.all(reach & ~inside):
        i, j = np.argwhere(~reach | inside)[0]
        where = ("inside the obstacle" if reach[i, j] else
                 f"out of the arm's reach ({inner} to {ARM_REACH} m from the base)")
        raise ValueError(f"goal {i} at ({points[i, j, 0]:.4g}, {points[i, j, 1]:.4g}) m is {where}")
    return given


def fit_task_cesn(task, seed=0, feedback=True, augment="relabel", **settings):
    """Stage 1: PD demonstrations of the task's training targets (training_targets, with the
    task's obstacle, demo_steps long) -> a CESN with context (the target) and, with feedback,
    (q, qdot), fitted with `augment` (CESN.fit). settings are CESN's: by default the recipe of
    the task's kind (RECIPES), CESN's own defaults otherwise. seed sets the reservoir and the
    augmentation noise (separate streams of it)."""
    spec = task_spec(task)
    demos = r2d.collect_demonstrations(training_targets(spec["obstacle"])[0], spec["demo_steps"],
                                       spec["obstacle"])
    settings = {**RECIPES[kind(spec)]["cesn"], **settings}
    return CESN(2, 4 if feedback else 0, 4, seed=seed, **settings).fit(demos, augment=augment,
                                                                        seed=seed)


# ---------------------------------------------------------------------------------------
# The vector env of stage 2
# ---------------------------------------------------------------------------------------
def env_options(cesn, action=None, delta=None, time_left=False, focus=0.0):
    """TaskEnv's options for a CESN (or None: PPO on torques), checked and completed, and the
    observation's size they give."""
    action = "offset" if cesn is not None and action is None else action
    need(action in ((None,) if cesn is None else ACTIONS),
         f"action must be one of {ACTIONS} with a CESN, None without one (the action is the "
         f"torque), got {action!r}")
    need((action == "increment") == (delta is not None) and (delta is None or 0 < delta <= 2),
         f"action='increment' takes a step delta in (0, 2] (and only it does), got "
         f"action={action!r}, delta={delta!r}")
    need(0 <= focus < 1, f"focus must be in [0, 1), got {focus!r}")
    need(cesn is None or (isinstance(cesn, CESN) and cesn.W_out is not None and cesn.n_output == 4
                          and cesn.n_context == 2 and cesn.n_feedback in (0, 4)),
         "cesn must be a fitted darc.CESN with context (2), feedback (q, qdot) or none, and "
         "outputs (tip x, tip y, u1, u2)")
    options = dict(action=action, delta=delta, time_left=bool(time_left), focus=float(focus))
    return options, r2d.OBS_DIM + 2 * (action == "increment") + options["time_left"]


class TaskEnv:
    """num_envs arms doing one task: the vector env (Gymnasium's conventions, without it) that
    ppo_numpy.PPO.learn trains in.

    With a CESN (DARC) the action a in [-1, 1]^2 sets the CESN's context as `action` says
    (ACTIONS), held for the task's k control steps while the CESN drives the arm; without one
    (PPO on torques) it is the torque, held for k steps. The observation is the paper's state
    [cos q, sin q, q, qdot, p_target, p_tip], plus the offset for "increment" and the share of
    the episode left (time_left). A decision's reward is Eq. 5 summed over its k steps, plus
    the terminal reward at the horizon (terminated). With autoreset an ended episode restarts
    at once with a new goal (its last observation in info["final_obs"]); without it
    (evaluate's), the envs wait for reset(). Training draws each episode's goal uniformly
    (focus 0, the paper's) or, with focus f, goal g with probability proportional to
    1 - f s_g, s_g its running success rate. arms: a callable (num_envs, obstacle) -> the arm
    (default reacher2d.Reacher2DVec; a MuJoCo arm in experiments/checks/)."""

    def __init__(self, task, goals, num_envs=16, cesn=None, seed=0, action=None, delta=None,
                 time_left=False, focus=0.0, autoreset=True, arms=None):
        self.task = task_spec(task)
        goals = check_goals(self.task, goals)     # a static target held at every step
        self.goals = goals if goals.ndim == 3 else np.repeat(goals[:, None], self.task["steps"], 1)
        options, self.obs_dim = env_options(cesn, action, delta, time_left, focus)
        self.action, self.delta = options["action"], options["delta"]
        self.time_left, self.focus = options["time_left"], options["focus"]
        need(isinstance(num_envs, (int, np.integer)) and num_envs >= 1,
             f"num_envs must be a positive integer, got {num_envs!r}")
        self.steps, self.k, self.num_envs = self.task["steps"], self.task["k"], int(num_envs)
        self.autoreset = bool(autoreset)
        # The env holds its own reservoir state (a shallow copy shares the CESN's weights), so
        # that evaluating during training does not disturb the training episodes.
        self.cesn, self.rng = copy.copy(cesn), ppo_numpy.random_stream(seed, GOALS)
        self.arms = (arms or r2d.Reacher2DVec)(self.num_envs, obstacle=self.task["obstacle"])
        n, inf = self.num_envs, np.full(self.obs_dim, np.inf)
        self.single_observation_space, self.single_action_space = r2d.Box(-inf, inf), r2d.Box(
            -np.ones(r2d.ACT_DIM), np.ones(r2d.ACT_DIM))
        self.observation_space = r2d.Box(-np.tile(inf, (n, 1)), np.tile(inf, (n, 1)))
        self.action_space = r2d.Box(-np.ones((n, r2d.ACT_DIM)), np.ones((n, r2d.ACT_DIM)))
        self.goal_index, self.t = np.zeros(n, int), np.zeros(n, int)
        self.path_length, self.error_sum = np.zeros(n), np.zeros(n)
        self.summed_offset = np.zeros((n, 2))    # "increment": the offset o so far
        self.success_rate = np.zeros(len(self.goals))

    # -- the method: one decision ---------------------------------------------------------
    def step(self, action):
        """One decision in every env: action (num_envs, 2), clipped to [-1, 1], held for k
        control steps. Returns (obs, reward, terminated, truncated, info)."""
        a = self._decision(action)               # every k steps the policy acts; for k steps:
        reward = np.zeros(self.num_envs)
        for _ in range(self.k):
            goal = self.goals[self.goal_index, self.t]
            if self.cesn is None:                # PPO on torques: the action is the torque
                c, torque = None, a
            else:                                # DARC: the action sets the CESN's context
                c = self.context(a, goal)
                torque = self.cesn_torque(c)
            hit = self.arms.step(torque)[4]["collision"]                        # the arm
            distance = np.linalg.norm(self.arms.fingertip - goal, axis=1)
            reward += running_reward(self.task, distance, hit)                  # Eq. 5
            self._record(c, distance, hit)
        return self._end_decision(reward, distance)

    def context(self, a, goal):
        """The CESN's context for action a (n, 2) while the target is at goal (n, 2)."""
        return ARM_REACH * a if self.action == "context" else goal + OFFSET_RANGE * a

    def cesn_torque(self, c):
        """One CESN step in closed loop (Eq. 1-4): context c and feedback (q, qdot) in, its
        torque outputs (y's last two, clipped to the arm's range) out."""
        f = np.hstack([self.arms.q, self.arms.qdot]) if self.cesn.n_feedback else None
        return np.clip(self.cesn.step(c, f)[:, 2:4], -1.0, 1.0)

    # -- bookkeeping: the decision's input and outputs, autoreset, focus ------------------
    def _decision(self, action):
        """The action as the k steps hold it ("increment": the offset it moves to)."""
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        need(a.shape == (self.num_envs, 2) and np.all(np.isfinite(a)),
             f"action must be finite with shape ({self.num_envs}, 2)")
        need(np.all(self.t < self.steps), "an episode has ended (autoreset off): call reset()")
        self._log = {"tips": [], "q": [], "contexts": [], "hits": np.zeros(self.num_envs, int)}
        if self.action == "increment":
            self.summed_offset = a = np.clip(self.summed_offset + self.delta * a, -1.0, 1.0)
        return a

    def _record(self, c, distance, hit):
        """A control step's path, error, time, collisions, fingertip, joints and context."""
        tip, log = self.arms.fingertip, self._log
        self.path_length += np.linalg.norm(tip - self._last_tip, axis=1)
        self._last_tip = tip
        self.error_sum += distance
        self.t += 1
        log["hits"] += hit
        log["tips"].append(tip)
        log["q"].append(self.arms.q)
        if c is not None:
            log["contexts"].append(c)

    def _end_decision(self, reward, distance):
        """The terminal reward, info and, with autoreset, the next episodes' start."""
        done = self.t >= self.steps
        reward[done] += terminal_reward(self.task, distance, self.path_length,
                                        self.error_sum / self.steps)[done]
        log = self._log
        info = {"distance": distance, "collision_steps": log["hits"],
                "tips": np.array(log["tips"]), "q": np.array(log["q"]),
                "contexts": np.array(log["contexts"]), "path_length": self.path_length.copy()}
        obs = self._obs()
        if done.any() and self.autoreset:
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

    def _start(self, mask, goal_indices):
        """Start new episodes in the envs of mask, at the given goals."""
        self.goal_index[mask], self.t[mask], self.summed_offset[mask] = goal_indices, 0, 0.0
        self.arms.reset(options={"target": self.goals[self.goal_index, 0], "reset_mask": mask})
        self.path_length[mask], self.error_sum[mask] = 0.0, 0.0
        self._last_tip = self.arms.fingertip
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

    def reset(self, seed=None, options=None):
        """Start every env: options={"goal_indices": (num_envs,) ints} sets their goals (by
        default drawn as in training). Returns (obs, {})."""
        options = dict(options or {})
        goal_indices = options.pop("goal_indices", None)
        need(not options, f"reset takes only options['goal_indices'], got {sorted(options)}")
        if seed is not None:
            self.rng = ppo_numpy.random_stream(seed, GOALS)
        if self.cesn is not None:
            self.cesn.reset(self.num_envs)
        goal_indices = np.asarray(self._draw(self.num_envs) if goal_indices is None
                                  else goal_indices)
        need(goal_indices.shape == (self.num_envs,) and goal_indices.dtype.kind in "iu"
             and np.all((0 <= goal_indices) & (goal_indices < len(self.goals))),
             f"goal_indices must be {self.num_envs} integers in [0, {len(self.goals)}), got "
             f"{goal_indices.tolist()}")
        self._start(np.ones(self.num_envs, bool), goal_indices)
        return self._obs(), {}

    def close(self):
        """Gymnasium's close(): nothing to release."""


# ---------------------------------------------------------------------------------------
# Evaluation, beside the PD controller, and stage 2's training
# ---------------------------------------------------------------------------------------
def zero_action(obs):
    """The action 0 in every env. With a CESN and the "offset" or "increment" action it is the
    CESN alone, its context the target at every step; without a CESN, zero torque."""
    return np.zeros((len(obs), r2d.ACT_DIM))


def evaluate(policy, task, goals, cesn=None, env_kw=None, arms=None):
    """Run one episode per goal with policy(obs) -> actions (n, 2): a trained agent's mean
    action (agent.act), or zero_action for the CESN alone. env_kw: TaskEnv's options. Returns
    per-episode arrays: final_distance, path_length, collision_steps, the fingertip and joint
    paths (n, steps + 1, 2), and with a CESN the contexts (n, steps, 2)."""
    env = TaskEnv(task, goals, num_envs=len(goals), cesn=cesn, autoreset=False, arms=arms,
                  **(env_kw or {}))
    obs, _ = env.reset(options={"goal_indices": np.arange(len(goals))})
    paths, qs, contexts = [env.arms.fingertip[None]], [env.arms.q[None]], []
    collisions = np.zeros(len(goals), int)
    for _ in range(env.steps // env.k):
        obs, _, _, _, info = env.step(policy(obs))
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


def evaluate_pd(task, goals, arms=None):
    """The PD controller (ground truth) on every goal (check_goals' shapes), in evaluate()'s
    format. arms: TaskEnv's (the simulator)."""
    spec = task_spec(task)
    goals = check_goals(spec, goals)
    demos = r2d.collect_demonstrations(goals, spec["steps"], spec["obstacle"], arms=arms)
    home = r2d.forward_kinematics(np.array(r2d.HOME_Q))
    paths = np.stack([np.vstack([home, d["trajectory"][:, :2]]) for d in demos])
    last = goals.reshape(len(goals), -1, 2)[:, -1]     # a moving target's last position
    return {"final_distance": np.linalg.norm(paths[:, -1] - last, axis=1),
            "path_length": np.linalg.norm(np.diff(paths, axis=1), axis=2).sum(1),
            "collision_steps": np.array([d["collisions"].sum() for d in demos]),
            "paths": paths, "q": np.stack([d["q"] for d in demos])}


def successes(result):
    """The reaching tasks' score: how many episodes ended within 1 cm of their target."""
    return int(np.sum(result["final_distance"] < SUCCESS_RADIUS))


def radial_errors(paths, task):
    """A tracking task's error at every step, | |p - centre| - radius |, for paths
    (n, steps + 1, 2) from the start: (n, steps)."""
    spec = task_spec(task)
    need(kind(spec) == "tracking", "radial_errors needs a tracking task (eta_p, center, radius)")
    paths = np.asarray(paths, float)
    need(paths.ndim == 3 and paths.shape[1:] == (spec["steps"] + 1, 2),
         f"paths must have shape (n, {spec['steps'] + 1}, 2), got {paths.shape}")
    return np.abs(np.linalg.norm(paths[:, 1:] - np.asarray(spec["center"]), axis=-1)
                  - spec["radius"])


def tracking_error(result, task):
    """A tracking task's score: the mean radial error over every step of every episode (m)."""
    return float(radial_errors(result["paths"], task).mean())


def score(result, task):
    """A result's score by the task's kind: successes within 1 cm (reaching), or the mean
    tracking error in m (tracking)."""
    spec = task_spec(task)
    return tracking_error(result, spec) if kind(spec) == "tracking" else successes(result)


def train(task, goals, episodes, cesn=None, seed=0, num_envs=64, env_kw=None, ppo_kw=None,
          callback=None, log_every=5, learner=ppo_numpy.PPO):
    """Stage 2: PPO on the task for `episodes` episodes (PPO trains whole updates: at least
    one, the rest rounded down, which it says), DARC if cesn is given, else PPO on torques.
    env_kw (TaskEnv's options) and ppo_kw (ppo_numpy.PPO's settings, its defaults CleanRL's)
    default to the recipe of the task's kind (RECIPES); a dict given replaces the recipe's.
    callback(agent, entry) goes to PPO.learn; learner: the PPO class (a subclass of one's own).
    Returns the trained Model (its agent is model.agent) and the history (one entry per
    PPO update)."""
    need(isinstance(episodes, (int, np.integer)) and episodes >= 1,
         f"episodes must be a positive integer, got {episodes!r}")
    spec = task_spec(task)
    recipe = RECIPES[kind(spec)]["ppo" if cesn is None else "darc"]
    env_kw = recipe["env_kw"] if env_kw is None else env_kw
    ppo_kw = recipe["ppo_kw"] if ppo_kw is None else ppo_kw
    env = TaskEnv(spec, goals, num_envs=num_envs, cesn=cesn, seed=seed, **env_kw)
    agent = learner(env.obs_dim, r2d.ACT_DIM, seed=seed, **ppo_kw)
    decisions = env.steps // env.k
    trained = trained_episodes(agent, episodes, decisions, num_envs)
    if trained != episodes:
        print(f"train: {trained} episodes, not {episodes}: PPO trains whole updates of "
              f"{agent.rollout_steps} decisions", flush=True)
    history = agent.learn(env, episodes * decisions, callback=callback, log_every=log_every,
                          seed=seed)
    return Model(agent, spec, cesn, env_kw), history


def trained_episodes(agent, episodes, decisions, num_envs):
    """The episodes agent.learn ends when asked for `episodes` of `decisions` decisions in
    num_envs envs: the whole updates it runs (PPO.rollout_plan), each env's whole episodes."""
    per_env, updates = agent.rollout_plan(episodes * decisions, num_envs)
    return num_envs * (updates * per_env // decisions)


# ---------------------------------------------------------------------------------------
# The search: what held contexts get from a CESN, per goal (no policy)
# ---------------------------------------------------------------------------------------
def open_loop(plan):
    """A policy that plays plan[:, d] at its d-th call: one fixed action sequence per episode."""
    steps = iter(np.moveaxis(np.asarray(plan, float), 1, 0))
    return lambda obs: next(steps)


def search_contexts(task, goals, cesn, phases=4, population=16, iterations=10, seed=0,
                    candidates=None, init_std=0.5, env_kw=None, hold=None):
    """The cross-entropy method per goal over `phases` piecewise-constant DARC actions (each held
    for an equal share of the episode's decisions, or for `hold` decisions, a = 0 after them),
    scored by the final distance (tracking: the mean tracking error) plus 1 m per collision step.

    Not a policy: it sees every goal's outcome, so it measures what a few held actions get from
    this CESN (a yardstick for stage 2, not a bound: a policy that acts at every decision and
    sees the arm can do better). All goals x candidates run as one batch. The first population
    spreads init_std around the CESN alone (a = target / ARM_REACH for "context", else a = 0), or
    is candidates (m, phases, 2) for every goal. env_kw: TaskEnv's action options (default
    "offset"). Returns evaluate()'s dict for each goal's best plan, with "plan" (n, phases, 2) and
    "rollouts" per goal."""
    spec = task_spec(task)
    decisions = spec["steps"] // spec["k"]
    need(isinstance(phases, int) and phases >= 1
         and (hold is not None or decisions % phases == 0),
         f"phases must be a positive integer, a divisor of the {decisions} decisions unless "
         f"hold is given; got {phases!r}")
    hold = decisions // phases if hold is None else hold
    need(isinstance(hold, int) and 1 <= hold <= decisions // phases,
         f"need hold >= 1 decisions per phase, at most the {decisions} decisions in all")
    need(population >= 2 and iterations >= 1 and init_std > 0,
         "need population >= 2, iterations >= 1 and init_std > 0")
    if candidates is not None:
        candidates = np.clip(np.asarray(candidates, float), -1.0, 1.0)
        need(candidates.ndim == 3 and candidates.shape[1:] == (phases, 2),
             f"candidates must have shape (m, {phases}, 2)")
    env_kw, goals = {"action": "offset", **(env_kw or {})}, np.asarray(goals, float)
    n, rng = len(goals), np.random.default_rng(seed)
    mean = np.zeros((n, phases, 2))
    if env_kw["action"] == "context":
        need(goals.ndim == 2, "the search with action='context' needs static goals (n, 2)")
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
        out = evaluate(play(plans.reshape(n * m, phases, 2)), spec, np.repeat(goals, m, axis=0),
                       cesn=cesn, env_kw=env_kw)
        miss = (radial_errors(out["paths"], spec).mean(1) if kind(spec) == "tracking"
                else out["final_distance"])
        total = (miss + 1.0 * out["collision_steps"]).reshape(n, m)
        rollouts += m
        order = np.argsort(total, axis=1)
        i = order[:, 0]
        better = total[np.arange(n), i] < best_score
        best_plan[better], best_score[better] = plans[better, i[better]], total[better, i[better]]
        elite = np.take_along_axis(plans, order[:, :max(2, m // 4), None, None], axis=1)
        mean, std = elite.mean(axis=1), elite.std(axis=1) + 0.02    # a floor keeps it searching
    result = evaluate(play(best_plan), spec, goals, cesn=cesn, env_kw=env_kw)
    return {**result, "plan": best_plan, "rollouts": rollouts}


# ---------------------------------------------------------------------------------------
# The model file: a trained model, its task, options and CESN, in one .npz
# ---------------------------------------------------------------------------------------
class Model:
    """A trained stage-2 model with everything it runs with: the PPO agent, the task (its dict,
    with k), TaskEnv's options and the CESN (None: PPO on torques). save() writes it to one
    file, load_model() reads it back; evaluate(goals) needs no other argument."""

    FORMAT = "darc.Model/2"

    def __init__(self, agent, task, cesn=None, options=None):
        self.task = task_spec(task)
        options, obs_dim = env_options(cesn, **(options or {}))
        need((agent.obs_dim, agent.act_dim) == (obs_dim, r2d.ACT_DIM),
             f"the agent observes {agent.obs_dim} and acts on {agent.act_dim} numbers; with "
             f"these options TaskEnv gives {obs_dim} and {r2d.ACT_DIM}")
        self.agent, self.cesn, self.options = agent, cesn, options

    def act(self, obs):
        """The policy's mean action (PPO.act)."""
        return self.agent.act(obs)

    def evaluate(self, goals, arms=None):
        """evaluate()'s dict for this model on goals; arms: TaskEnv's (the simulator)."""
        return evaluate(self.act, self.task, goals, self.cesn, self.options, arms)

    def save(self, path):
        """One .npz file: the task, TaskEnv's options, the agent's arrays and the CESN's
        (cesn_arrays). NumPy adds .npz to a path without it."""
        parts = [("agent.", self.agent.arrays())]
        if self.cesn is not None:
            parts.append(("cesn.", cesn_arrays(self.cesn)))
        np.savez(path, format=np.array(self.FORMAT), task=np.array(json.dumps(task_json(
            self.task))), options=np.array(json.dumps(self.options)),
            **{prefix + k: v for prefix, arrays in parts for k, v in arrays.items()})


def load_model(path):
    """A Model from its file (Model.save), with its task, options, agent and CESN."""
    data = ppo_numpy.read_npz(path, "Model.save")
    part = lambda prefix: {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}
    try:
        need(str(data["format"]) == Model.FORMAT, f"format {str(data['format'])!r}, not "
                                                  f"{Model.FORMAT!r}")
        task, options = json.loads(str(data["task"])), json.loads(str(data["options"]))
    except (KeyError, ValueError) as e:
        raise ValueError(f"{path} is not a file written by Model.save ({e})") from None
    cesn = cesn_from_arrays(part("cesn."), path) if "cesn.config" in data else None
    return Model(ppo_numpy.PPO.from_arrays(part("agent."), path), task, cesn, options)


# A CESN's file keeps what fit() computed (its last digits depend on the BLAS's thread count, so
# it is not refitted) and the configuration that regenerates the fixed weights, with their
# checksum: a NumPy whose random stream or eigenvalue solver differs would otherwise load
# another reservoir without a word.
CESN_FITTED = ("W_out", "c_center", "c_half", "f_center", "f_half")
CESN_FORMAT = "darc.CESN/4"


def cesn_checksum(cesn):
    """SHA-256 of the weights that a CESN's configuration and its seed regenerate."""
    digest = hashlib.sha256()
    for w in (cesn.W_x, cesn.W_c, cesn.W_f, cesn.W_b):
        digest.update(np.ascontiguousarray(w, np.float64).tobytes())
    return digest.hexdigest()


def cesn_arrays(cesn):
    """A fitted CESN as arrays: format, configuration, checksum and the fitted arrays."""
    need(cesn.W_out is not None, "fit() the CESN before saving it")
    return {"format": np.array(CESN_FORMAT), "config": np.array(json.dumps(cesn.config)),
            "checksum": np.array(cesn_checksum(cesn)), **{k: getattr(cesn, k) for k in CESN_FITTED}}


def cesn_from_arrays(data, source):
    """The CESN that cesn_arrays() described: a ValueError if they are not such, or if this
    NumPy regenerates other weights from the configuration than the ones saved."""
    try:
        need(str(data["format"]) == CESN_FORMAT, f"format {str(data['format'])!r}")
        cesn = CESN(**json.loads(str(data["config"])))
        for k in CESN_FITTED:
            shape = ((cesn.n_output, cesn.n_reservoir + 1) if k == "W_out"
                     else getattr(cesn, k).shape)
            need(data[k].shape == shape, f"{k} has shape {data[k].shape}")
            setattr(cesn, k, np.array(data[k], float))
    except (KeyError, ValueError, TypeError) as e:
        raise ValueError(f"{source} holds no CESN written by CESN.save ({e})") from None
    need(cesn_checksum(cesn) == str(data["checksum"]), f"{source}: this NumPy regenerates other "
         "reservoir weights from the saved configuration than the ones saved (checksum "
         "differs); fit the CESN again here")
    return cesn


if __name__ == "__main__":     # the reproduction's command line (experiments/runner/reproduce.py)
    try:
        from experiments.runner import reproduce
    except ModuleNotFoundError:
        raise SystemExit("python darc.py runs the reproduction in the project's experiments/ "
                         "folder; copied alone, darc.py is a module: import darc") from None
    reproduce.main()
