"""DARC: a Context-based Echo State Network (stage 1) whose context a PPO agent modulates (stage 2).

Koulaeizadeh and Oztop, "Modulating Reservoir Dynamics via Reinforcement Learning for Efficient
Robot Skill Synthesis". This file is the method, top to bottom: the CESN (Eq. 1-4, Appendix A),
the three tasks and their rewards (Eq. 5, Table 1), the vector env that stage 2 trains in,
evaluation beside the PD controller, stage 2's training, and a search over held contexts that
measures what a few fixed contexts get from a CESN. The arm is reacher2d.py, the PPO
ppo_numpy.py; with those two beside it this file runs on its own (10-13 s on a 2-core AMD EPYC):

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
    print(darc.successes(alone))                             # the CESN alone: 9 of the 64
    model, history = darc.train("reach", goals, 3_000, cesn=cesn, ppo_kw=dict(  # stage 2
        rollout_steps=256, epochs=30, gamma=1.0, gae_lambda=1.0, lr_actor=1e-3, lr_critic=1e-3,
        init_log_std=-1.5))
    print(darc.successes(model.evaluate(goals)))             # DARC: 21 of the 64
    model.save("reach_darc.npz")      # one file: darc.load_model("reach_darc.npz").evaluate(goals)

(TaskEnv's default action, "offset", with the PPO settings of ours' reaching DARC; each
protocol's own settings are in experiments/protocols.py.)

The paper's experiments, both protocols, figures and the `python darc.py` command are the
reproduction, in experiments/ (protocols.py holds every setting of a run).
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
        rng = ppo_numpy.random_stream(seed, RESERVOIR)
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
            rng = ppo_numpy.random_stream(seed, AUGMENTATION)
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
            except (KeyError, ValueError, TypeError, IndexError) as e:
                raise ValueError(f"every demonstration needs a {key} of the same length "
                                 f"({e!r})") from None
            if a.ndim != 3 or a.shape[-1] != n or not np.isfinite(a).all():
                raise ValueError(f"every demonstration's {key} must be a finite (T, {n}) "
                                 f"array for this CESN, got shape {a.shape[1:]}")
            out.append(a)
        return out

    # The fixed weights follow from the configuration and its seed; what fit() computed is
    # stored (its last digits depend on the BLAS's thread count, so it is not refitted), with a
    # checksum of the regenerated weights: a NumPy whose random stream or eigenvalue solver
    # differs would otherwise load another reservoir without a word.
    _FITTED = ("W_out", "c_center", "c_half", "f_center", "f_half")
    _REGENERATED = ("W_x", "W_c", "W_f", "W_u", "W_b")
    FORMAT = "darc.CESN/3"

    def checksum(self):
        """SHA-256 of the weights that the configuration and its seed regenerate."""
        digest = hashlib.sha256()
        for name in self._REGENERATED:
            digest.update(np.ascontiguousarray(getattr(self, name), np.float64).tobytes())
        return digest.hexdigest()

    def arrays(self):
        """What save() writes: format, configuration, checksum and the fitted arrays."""
        if self.W_out is None:
            raise ValueError("fit() the CESN before saving it")
        return {"format": np.array(self.FORMAT), "config": np.array(json.dumps(self.config)),
                "checksum": np.array(self.checksum()),
                **{name: getattr(self, name) for name in self._FITTED}}

    def save(self, path):
        np.savez(path, **self.arrays())

    @classmethod
    def from_arrays(cls, data, source="the arrays"):
        """The CESN that arrays() described; a ValueError if they are not such, or if the
        weights regenerated from the configuration differ from the ones saved."""
        try:
            if str(data["format"]) != cls.FORMAT:
                raise KeyError(f"format {str(data['format'])!r}, not {cls.FORMAT!r}")
            cesn = cls(**json.loads(str(data["config"])))
            shapes = {"W_out": (cesn.n_output, cesn.n_reservoir + 1)}   # the others: as built
            for name in cls._FITTED:
                if data[name].shape != shapes.get(name, np.shape(getattr(cesn, name))):
                    raise ValueError(f"{name} has shape {data[name].shape}")
                setattr(cesn, name, np.array(data[name], float))
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"{source} is not a CESN written by CESN.save ({e})") from None
        if cesn.checksum() != str(data["checksum"]):
            raise ValueError(f"{source}: this NumPy regenerates other reservoir weights from the "
                             "saved configuration than the ones saved (checksum differs); the "
                             "CESN must be fitted again here")
        return cesn

    @classmethod
    def load(cls, path):
        return cls.from_arrays(ppo_numpy.read_npz(path, "CESN.save"), path)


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


def task_spec(task):
    """A task's dict, checked, from its name (a key of TASKS) or a dict of TASKS' fields.
    A missing or unknown field, or one of the wrong type or shape, is a ValueError naming it.
    The obstacle may also be given as (centre, radius[, sensor])."""
    if isinstance(task, str):
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}: the tasks are {', '.join(TASKS)}, or a "
                             "dict of their fields (darc.TASKS)")
        task = TASKS[task]
    if not isinstance(task, dict):
        raise ValueError(f"a task is a name ({', '.join(TASKS)}) or a dict of TASKS' fields, "
                         f"got {type(task).__name__}")
    fields = TASKS["reach"].keys()
    missing, unknown = [f for f in fields if f not in task], [f for f in task if f not in fields]
    if missing or unknown:
        raise ValueError(f"a task's fields are {', '.join(fields)}: "
                         + "; ".join(f"{what} {', '.join(names)}" for what, names in
                                     (("missing", missing), ("unknown", unknown)) if names))
    spec = dict(task)

    def number(name, positive=False, whole=False, optional=False):
        v = spec[name]
        if v is None and optional:
            return
        ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
        if not (ok and np.isfinite(v) and (v > 0 or not positive) and (v == int(v) or not whole)):
            raise ValueError(f"task field {name!r} must be a finite{' positive' * positive}"
                             f"{' whole' * whole} number{' or None' * optional}, got {v!r}")
        spec[name] = int(v) if whole else float(v)

    def pair(name):
        try:
            v = np.asarray(spec[name], float)
        except (TypeError, ValueError):
            v = None
        if v is None or v.shape != (2,) or not np.all(np.isfinite(v)):
            raise ValueError(f"task field {name!r} must be two finite numbers, got {spec[name]!r}")
        spec[name] = tuple(v.tolist())

    for name in ("steps", "k", "demo_steps"):
        number(name, positive=True, whole=True)
    for name in ("alpha_d", "beta_s", "bonus"):
        number(name)
    if spec["steps"] % spec["k"]:
        raise ValueError(f"task field 'k' ({spec['k']}) must divide 'steps' ({spec['steps']})")
    tracking = spec["eta_p"] is not None
    kind = "tracking" if tracking else "reaching"
    for name in ("eta_p", "center", "radius") if tracking else ("gamma_L", "sector"):
        if spec[name] is None:    # a tracking task sets eta_p, center, radius; reaching the rest
            raise ValueError(f"task field {name!r} is None, but a {kind} task needs it")
    for name in ("gamma_L", "sector") if tracking else ("eta_p", "center", "radius"):
        if spec[name] is not None:
            raise ValueError(f"task field {name!r} must be None in a {kind} task "
                             f"(eta_p {spec['eta_p']!r}), got {spec[name]!r}")
    if tracking:
        number("eta_p")
        number("radius", positive=True)
        pair("center")
    else:
        number("gamma_L")
        pair("sector")
        if not spec["sector"][0] < spec["sector"][1]:
            raise ValueError(f"task field 'sector' must be (low, high) angles with low < high, "
                             f"got {spec['sector']!r}")
    obstacle = spec["obstacle"]
    if obstacle is not None and not isinstance(obstacle, r2d.Obstacle):
        try:
            spec["obstacle"] = r2d.Obstacle(*obstacle)
        except (TypeError, ValueError) as e:
            raise ValueError(f"task field 'obstacle' must be a reacher2d.Obstacle, (centre, "
                             f"radius[, sensor]) or None, got {obstacle!r} ({e})") from None
    return spec


def is_tracking(task):
    """True for a tracking task (scored by its circle), False for a reaching one."""
    return task_spec(task)["eta_p"] is not None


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
    collision). task: a name or a dict (task_spec)."""
    task = task_spec(task)
    return (task["alpha_d"] * distance + task["beta_s"] * (distance < STAY_RADIUS)
            + COLLISION_PENALTY * collision)


def terminal_reward(task, final_distance, path_length, mean_error):
    """Reaching: bonus - gamma_L L if the final distance is under 1 cm (else 0); tracking:
    bonus - eta_p p_e. task: a name or a dict (task_spec)."""
    task = task_spec(task)
    if task["eta_p"] is not None:
        return task["bonus"] - task["eta_p"] * mean_error
    reached = final_distance < SUCCESS_RADIUS
    return np.where(reached, task["bonus"] - task["gamma_L"] * path_length, 0.0)


# ---------------------------------------------------------------------------------------
# Target sets (paper Fig. 2a) and stage 1 for each task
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
    if spec["eta_p"] is None:
        raise ValueError("circle_goals needs a tracking task (one with eta_p, center, radius)")
    steps = spec["steps"]
    theta = -np.pi / 2 + 2 * np.pi * np.arange(1, steps + 1) / steps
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
        if len(train) == 0 or len(far) == 0:
            raise ValueError(f"the obstacle {obstacle!r} leaves too few demonstration targets "
                             "clear of it: move it out of the demonstrated sector's core")
        train = np.vstack([train, far[np.linspace(0, len(far) - 1, 80 - len(train)).astype(int)]])
        interp = interp[clears(interp, obstacle, 0.01)]
    return train, interp


def target_sets(task):
    """Dict of goal sets of a task (a name or a dict): train (the CESN's demonstrations), interp,
    test (the RL module trains and is tested on it, as in the paper) and heldout (never trained
    on), the last two in the task's sector; a tracking task's test is its circle (circle_goals)."""
    spec = task_spec(task)
    if spec["eta_p"] is not None:
        return {"test": circle_goals(spec)}
    train, interp = training_targets(spec["obstacle"])
    return {"train": train, "interp": interp,
            "test": extrapolated_targets(64, 0, spec["obstacle"], spec["sector"]),
            "heldout": extrapolated_targets(64, 1, spec["obstacle"], spec["sector"])}


def fit_task_cesn(task, seed=0, feedback=True, augment="relabel", **settings):
    """Stage 1: PD demonstrations of the task's training targets (training_targets, with the
    task's obstacle, demo_steps long) -> a CESN with context (the target) and, with feedback,
    (q, qdot), fitted with `augment` (CESN.fit); settings are CESN's (its defaults otherwise).
    seed sets the reservoir and the augmentation noise (separate streams of it). task: a name
    or a dict (task_spec); circle tracking's fields make it reuse the obstacle task's
    demonstrations."""
    spec = task_spec(task)
    demos = r2d.collect_demonstrations(training_targets(spec["obstacle"])[0], spec["demo_steps"],
                                       spec["obstacle"])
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
    k steps. Episodes end at the task's horizon (terminated: it pays the terminal reward
    there) and, with autoreset, restart at once with a new target (same-step autoreset, the
    last observation in info["final_obs"], NaN in the rows of envs that go on); without it
    (evaluate's), the envs wait for reset().

    task: a name or a dict (task_spec). goals: (n, 2) static targets, or (n, steps, 2) moving
    ones. Training draws one for each episode, uniformly (focus 0, the paper's) or, with focus f
    in (0, 1), goal g with probability proportional to 1 - f s_g, s_g its running success rate;
    reset(options={"goal_indices": ...}) sets them (evaluate() runs each goal once). arms: a
    callable (num_envs, obstacle) -> the vector arm (default reacher2d.Reacher2DVec; any class
    with its q, qdot, fingertip, reset and step, such as a MuJoCo arm).

    Gymnasium's vector-env conventions without importing Gymnasium: single_observation_space,
    single_action_space (reacher2d.Box), their batched forms, reset(seed, options),
    step(actions) -> (obs, reward, terminated, truncated, info), close()."""

    def __init__(self, task, goals, num_envs=16, cesn=None, k=None, seed=0, action=None,
                 delta=None, time_left=False, focus=0.0, autoreset=True, arms=None):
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
        if cesn is not None and not isinstance(cesn, CESN):
            raise ValueError(f"cesn must be a darc.CESN (or None), got {type(cesn).__name__}")
        if cesn is not None and (cesn.W_out is None or cesn.n_output != 4 or cesn.n_context != 2
                                 or cesn.n_feedback not in (0, 4) or cesn.n_input):
            raise ValueError("cesn must be a fitted CESN with context (2), feedback (q, qdot) or "
                             "none, no input u, and outputs (tip x, tip y, u1, u2)")
        self.action, self.delta = action, delta
        self.time_left, self.focus = bool(time_left), float(focus)
        self.autoreset = bool(autoreset)
        self.obs_dim = r2d.OBS_DIM + 2 * (action == "increment") + self.time_left
        self.task = task_spec(task)
        self.steps, self.k = self.task["steps"], k or self.task["k"]
        if not isinstance(self.k, (int, np.integer)) or self.k < 1 or self.steps % self.k:
            raise ValueError(f"k={self.k!r} must be a positive divisor of the episode length "
                             f"{self.steps}")
        try:
            given = np.asarray(goals, float)
        except (TypeError, ValueError):
            raise ValueError("goals must be an array of numbers of shape (n, 2) or "
                             f"(n, {self.steps}, 2)") from None
        if not (given.shape[1:] in ((2,), (self.steps, 2)) and len(given) >= 1):
            raise ValueError(f"goals must have shape (n, 2) or (n, {self.steps}, 2) with n >= 1, "
                             f"got {given.shape}")
        if not np.all(np.isfinite(given)):
            raise ValueError("goals must be finite: they hold NaN or inf")
        goals = given if given.ndim == 3 else np.repeat(given[:, None], self.steps, axis=1)
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        # The env holds its own reservoir state (a shallow copy shares the CESN's weights), so
        # that evaluating during training does not disturb the training episodes.
        self.goals, self.cesn, self.num_envs = goals, copy.copy(cesn), int(num_envs)
        self.rng = ppo_numpy.random_stream(seed, GOALS)
        self.arms = (arms or r2d.Reacher2DVec)(self.num_envs, obstacle=self.task["obstacle"])
        n, inf = self.num_envs, np.inf
        self.single_observation_space = r2d.Box(np.full(self.obs_dim, -inf),
                                                np.full(self.obs_dim, inf))
        self.single_action_space = r2d.Box(-np.ones(r2d.ACT_DIM), np.ones(r2d.ACT_DIM))
        self.observation_space = r2d.Box(np.full((n, self.obs_dim), -inf),
                                         np.full((n, self.obs_dim), inf))
        self.action_space = r2d.Box(-np.ones((n, r2d.ACT_DIM)), np.ones((n, r2d.ACT_DIM)))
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

    def reset(self, seed=None, options=None):
        """Start every env: options={"goal_indices": (num_envs,) ints} sets their goals (by
        default drawn as in training). Returns (obs, {})."""
        options = dict(options or {})
        goal_indices = options.pop("goal_indices", None)
        if options:
            raise ValueError(f"reset takes only options['goal_indices'], got {sorted(options)}")
        if seed is not None:
            self.rng = ppo_numpy.random_stream(seed, GOALS)
        if self.cesn is not None:
            self.cesn.reset(self.num_envs)
        if goal_indices is None:
            goal_indices = self._draw(self.num_envs)
        goal_indices = np.asarray(goal_indices)
        if (goal_indices.shape != (self.num_envs,) or goal_indices.dtype.kind not in "iu"
                or not np.all((0 <= goal_indices) & (goal_indices < len(self.goals)))):
            raise ValueError(f"goal_indices must be {self.num_envs} integers in "
                             f"[0, {len(self.goals)}), got {goal_indices.tolist()}")
        self._start(np.ones(self.num_envs, bool), goal_indices)
        return self._obs(), {}

    def close(self):
        """Gymnasium's close(): nothing to release."""

    def step(self, action):
        """One decision in every env: action (num_envs, 2), clipped to [-1, 1], held for k
        control steps. Returns (obs, reward, terminated, truncated, info)."""
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        if a.shape != (self.num_envs, 2) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite with shape ({self.num_envs}, 2)")
        if np.any(self.t >= self.steps):
            raise ValueError("an episode has ended (autoreset off): call reset() first")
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
    env = TaskEnv(task, goals, num_envs=len(goals), cesn=cesn, k=k, **(env_kw or {}),
                  autoreset=False)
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
    """The PD controller (ground truth) on every goal, in evaluate()'s format. task: a name or
    a dict (task_spec); arms: TaskEnv's (the simulator)."""
    spec = task_spec(task)
    demos = r2d.collect_demonstrations(goals, spec["steps"], spec["obstacle"], arms=arms)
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


def radial_errors(paths, task):
    """A tracking task's error at every step, | |p - centre| - radius | with its circle's
    centre and radius, for paths (n, steps + 1, 2) from the start: (n, steps)."""
    spec = task_spec(task)
    if spec["eta_p"] is None:
        raise ValueError("radial_errors needs a tracking task (one with eta_p, center, radius)")
    paths = np.asarray(paths, float)
    if paths.ndim != 3 or paths.shape[1:] != (spec["steps"] + 1, 2):
        raise ValueError(f"paths must have shape (n, {spec['steps'] + 1}, 2), got {paths.shape}")
    centre = np.asarray(spec["center"])
    return np.abs(np.linalg.norm(paths[:, 1:] - centre, axis=-1) - spec["radius"])


def tracking_error(result, task):
    """A tracking task's score: the mean radial error over every step of every episode (m)."""
    return float(radial_errors(result["paths"], task).mean())


def train(task, goals, episodes, cesn=None, k=None, seed=0, num_envs=64, env_kw=None,
          ppo_kw=None, callback=None, log_every=5):
    """Stage 2: PPO on the task for `episodes` episodes (rounded down to whole PPO updates, at
    least one), DARC if cesn is given, else PPO on torques. env_kw goes to TaskEnv, ppo_kw to
    ppo_numpy.PPO (whose defaults are CleanRL's); callback(agent, entry) to PPO.learn. Returns
    the trained Model (its PPO agent is model.agent) and the history (one entry per PPO
    update)."""
    if not (isinstance(episodes, (int, np.integer)) and episodes >= 1):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    env = TaskEnv(task, goals, num_envs=num_envs, cesn=cesn, k=k, seed=seed, **(env_kw or {}))
    agent = ppo_numpy.PPO(env.obs_dim, r2d.ACT_DIM, seed=seed, **(ppo_kw or {}))
    history = agent.learn(env, episodes * (env.steps // env.k), callback=callback,
                          log_every=log_every, seed=seed)
    return Model(agent, task, cesn, k, env_kw), history


class Model:
    """A trained stage-2 model with everything it runs with: the PPO agent, the task (its
    dict), the decision period k, TaskEnv's options and the CESN (None: PPO on torques).
    save() writes all of it to one file, load_model() reads it back; evaluate(goals) needs no
    other argument."""

    FORMAT = "darc.Model/1"

    def __init__(self, agent, task, cesn=None, k=None, env_kw=None):
        # A one-arm env checks the options against the task and the CESN, and resolves them.
        env = TaskEnv(task, np.zeros((1, 2)), num_envs=1, cesn=cesn, k=k, **(env_kw or {}))
        if (agent.obs_dim, agent.act_dim) != (env.obs_dim, r2d.ACT_DIM):
            raise ValueError(f"the agent observes {agent.obs_dim} and acts on {agent.act_dim} "
                             f"numbers; with these options TaskEnv gives {env.obs_dim} and 2")
        self.agent, self.task, self.cesn, self.k = agent, env.task, cesn, env.k
        self.options = {"action": env.action, "delta": env.delta, "time_left": env.time_left,
                        "focus": env.focus}

    def act(self, obs):
        """The policy's mean action (PPO.act)."""
        return self.agent.act(obs)

    def evaluate(self, goals, arms=None, **options):
        """evaluate()'s dict for this model on goals. options (k and TaskEnv's) may repeat the
        file's; one that contradicts it is a ValueError. arms: TaskEnv's (the simulator)."""
        saved = {"k": self.k, **self.options}
        unknown = sorted(set(options) - set(saved))
        if unknown:
            raise ValueError(f"unknown option {', '.join(unknown)}: a model's options are "
                             f"{', '.join(saved)}")
        clash = {key: value for key, value in options.items() if saved[key] != value}
        if clash:
            raise ValueError(f"this model runs with {saved}; {clash} contradicts it")
        return evaluate(self.act, self.task, goals, cesn=self.cesn, k=self.k,
                        env_kw={**self.options, "arms": arms})

    def save(self, path):
        """One .npz file: the task, k, the options, the agent's and the CESN's arrays (NumPy
        adds .npz to a path without it)."""
        parts = [("agent.", self.agent.arrays())]
        if self.cesn is not None:
            parts.append(("cesn.", self.cesn.arrays()))
        task = json.dumps(task_json(self.task))
        np.savez(path, format=np.array(self.FORMAT), task=np.array(task),
                 options=np.array(json.dumps({"k": self.k, **self.options})),
                 **{prefix + name: a for prefix, arrays in parts for name, a in arrays.items()})


def load_model(path):
    """A Model from its file (Model.save), with its task, options, agent and CESN."""
    data = ppo_numpy.read_npz(path, "Model.save")
    part = lambda prefix: {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}
    try:
        if str(data["format"]) != Model.FORMAT:
            raise KeyError(f"format {str(data['format'])!r}, not {Model.FORMAT!r}")
        task, options = json.loads(str(data["task"])), json.loads(str(data["options"]))
    except (KeyError, ValueError) as e:
        raise ValueError(f"{path} is not a file written by Model.save ({e})") from None
    agent = ppo_numpy.PPO.from_arrays(part("agent."), path)
    cesn = CESN.from_arrays(part("cesn."), path) if "cesn.format" in data else None
    return Model(agent, task, cesn, options.pop("k"), options)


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
    scored by the final distance (circle: the mean tracking error) plus 1 m per collision step.

    Not a policy: it sees every goal's outcome, so it measures what a few held actions get from
    this CESN (a yardstick for stage 2, not a bound: a policy that acts at every decision and
    sees the arm can do better). All goals x candidates run as one batch. The first population
    spreads init_std around the CESN alone (a = target / ARM_REACH for "context", else a = 0), or
    is candidates (m, phases, 2) for every goal. env_kw: TaskEnv's action options (default
    "offset"). Returns evaluate()'s dict for each goal's best plan, with "plan" (n, phases, 2) and
    "rollouts" per goal."""
    spec = task_spec(task)
    decisions = spec["steps"] // spec["k"]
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
        miss = (radial_errors(out["paths"], spec).mean(1) if spec["eta_p"] is not None
                else out["final_distance"])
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
