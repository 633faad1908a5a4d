"""DARC: a Context-based Echo State Network (stage 1) whose context a PPO agent modulates (stage 2).

Koulaeizadeh and Oztop, arXiv 2411.10991; the reproduction (`python darc.py`) is in
experiments/runner/. Beside reacher2d.py and ppo_numpy.py it runs alone:

    import os, platform
    # Before NumPy loads: one BLAS thread and AVX2's code paths give PPO these numbers anywhere.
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
    print(darc.score(model.evaluate(goals), "reach"))        # DARC: 34 of the 64
    model.save("reach_darc.npz")      # one file: darc.load_model("reach_darc.npz").evaluate(goals)
"""
import copy
import hashlib
import json

import numpy as np

import ppo_numpy
import reacher2d as r2d

RESERVOIR, AUGMENTATION, GOALS, SEARCH = 2, 3, 4, 5   # a seed's streams (random_stream; PPO: 0, 1)

def need(ok, message):
    """Refuse bad input where it enters, with a message that names it."""
    if not ok:
        raise ValueError(message)

# -- Stage 1: the Context-based Echo State Network (paper Section 3.1) ---------------------
class CESN:
    """A leaky-tanh reservoir driven by context c and feedback f, with a linear readout:
    Eq. 1:  x_net = W_x x(t-1) + W_c c(t) + W_f f(t) + W_b     W_x: random, at the spectral radius
    Eq. 2:  x(t)  = (1 - alpha) x(t-1) + alpha tanh(x_net)      W_c, W_f, W_b: uniform; alpha: leak
    Eq. 3:  W_out = Y X^T (X X^T + ridge I)^-1,   X's columns [1, x(t)], Y's columns y(t)
    Eq. 4:  y(t)  = W_out [1, x(t)]       (no input u; c and f mapped to [-1, 1] as in App. A)"""
    def __init__(self, n_context, n_feedback, n_output, n_reservoir=600, spectral_radius=0.5,
                 leak=1.0, context_scale=0.3, feedback_scale=0.3, bias_scale=0.2, ridge=1.0,
                 seed=0):
        self.config = {k: v for k, v in locals().items() if k != "self"}   # what save() keeps
        need(0 < leak <= 1 and n_reservoir >= 1 and n_output >= 1 and min(n_context, n_feedback)
             >= 0, "need leak in (0, 1], n_reservoir >= 1, n_output >= 1, input sizes >= 0")
        rng = ppo_numpy.random_stream(seed, RESERVOIR)
        W = rng.uniform(-1, 1, (n_reservoir, n_reservoir))
        # Rounded, the radius (so W_x) is the same whatever BLAS threads the eigensolver had.
        self.W_x = W * (spectral_radius / float(f"{np.max(np.abs(np.linalg.eigvals(W))):.10g}"))
        self.W_c = rng.uniform(-context_scale, context_scale, (n_reservoir, n_context))
        self.W_f = rng.uniform(-feedback_scale, feedback_scale, (n_reservoir, n_feedback))
        self.W_b = rng.uniform(-bias_scale, bias_scale, n_reservoir)
        self.n_context, self.n_feedback, self.n_reservoir = n_context, n_feedback, n_reservoir
        self.n_output, self.W_out = int(n_output), None
        self.leak, self.ridge = float(leak), float(ridge)
        self.c_center, self.c_half = np.zeros(n_context), np.ones(n_context)      # set by fit()
        self.f_center, self.f_half = np.zeros(n_feedback), np.ones(n_feedback)
        self.x = np.zeros((1, n_reservoir))

    def reset(self, batch=None):
        """Zero the state for `batch` parallel episodes (None: one episode, state shape (1, N))."""
        self.x = np.zeros((1 if batch is None else batch, self.n_reservoir), self.W_x.dtype)

    def update(self, c, f=None):
        """Eq. 1-2 for c and f (None: none), each (batch, n) or (n,). Returns x (batch, N)."""
        for name, v, n in (("context", c, self.n_context), ("feedback", f, self.n_feedback)):
            need(n == 0 or (np.shape(v) in ((n,), (len(self.x), n)) and np.all(np.isfinite(v))),
                 f"{name} must be finite with shape ({len(self.x)}, {n}) or ({n},)")
        dtype = self.W_x.dtype     # float64, or float32 for the closed loop (closed_loop())
        drive = self.W_b + ((np.asarray(c, dtype) - self.c_center) / self.c_half) @ self.W_c.T
        if f is not None:
            drive = drive + ((np.asarray(f, dtype) - self.f_center) / self.f_half) @ self.W_f.T
        self.x = (1 - self.leak) * self.x + self.leak * np.tanh(self.x @ self.W_x.T + drive)
        return self.x

    def readout(self, x):
        """Eq. 4: y = W_out [1, x] for states x of shape (..., N)."""
        need(self.W_out is not None, "the CESN has no readout yet: call fit() first")
        return self.W_out[:, 0] + x @ self.W_out[:, 1:].T

    def step(self, c, f=None):
        """One closed-loop step: update with (c, f), then y = readout (batch, n_output)."""
        return self.readout(self.update(c, f))

    def closed_loop(self):
        """A copy that drives the arm, with its own state, in float32: a step 2.5x as fast, its
        outputs within ~1e-7 (the last bits vary with the batch). fit() stays float64."""
        loop = copy.copy(self)
        for name in "W_x W_c W_f W_b W_out c_center c_half f_center f_half x".split():
            setattr(loop, name, getattr(self, name).astype(np.float32))
        return loop

    def fit(self, demos, washout=0, augment=None, copies=10, noise=0.05, seed=0):
        """Eq. 3 on the demos' teacher-forced states after `washout`; augment (App. A) adds `copies`
        with noisy feedback (+-noise x range): "paper" keeps outputs, "relabel" takes the PD's."""
        need(augment in (None, "paper", "relabel") and (augment is None or self.n_feedback),
             f"augment must be None, or 'paper' or 'relabel' with feedback, got {augment!r}")
        def stack(key, n):       # every demonstration's `key` as one (episodes, T, n) array
            ok = len(demos) and all(isinstance(d, dict) and key in d for d in demos)
            a = np.stack([d[key] for d in demos]).astype(float) if ok else np.zeros(0)
            need(a.ndim == 3 and a.shape[-1] == n and np.isfinite(a).all(), "fit() needs at "
                 f"least one demonstration, each with a finite (T, {n}) {key} of the same length")
            return a
        C, Y = stack("context", self.n_context), stack("trajectory", self.n_output)
        F = stack("feedback", self.n_feedback) if self.n_feedback else None
        CF = C if F is None else np.concatenate([C, F], axis=-1)    # each input's range -> [-1, 1]
        lo, hi, nc = CF.min((0, 1)), CF.max((0, 1)), self.n_context
        mid, h = (hi + lo) / 2, np.maximum((hi - lo) / 2, 1e-3)   # (v - mid) / h: h the half range
        self.c_center, self.c_half, self.f_center, self.f_half = mid[:nc], h[:nc], mid[nc:], h[nc:]
        if augment is not None:  # the episodes, then `copies` noisy copies of them
            rng = ppo_numpy.random_stream(seed, AUGMENTATION)
            noisy = F[None] + rng.uniform(-1, 1, (copies,) + F.shape) * noise * (2 * self.f_half)
            Yc = np.repeat(Y[None], copies, axis=0)
            if augment == "relabel":     # the PD's action at the noisy state: it corrects
                ref = stack("reference", 2)[None]
                Yc[..., 2:4] = r2d.pd_action(noisy[..., :2], noisy[..., 2:4], ref)
            extend = lambda a, more: np.concatenate([a, more.reshape(-1, *a.shape[1:])])
            C, F, Y = extend(C, np.repeat(C[None], copies, 0)), extend(F, noisy), extend(Y, Yc)
        n = self.n_reservoir + 1     # X X^T and Y X^T summed step by step, no state stored
        XXt, YXt = np.zeros((n, n)), np.zeros((Y.shape[-1], n))
        self.reset(len(C))
        for t in range(C.shape[1]):
            x = self.update(C[:, t], None if F is None else F[:, t])
            if t >= washout:
                X = np.hstack([np.ones((len(x), 1)), x])
                XXt, YXt = XXt + X.T @ X, YXt + Y[:, t].T @ X
        # Eq. 3 without an inverse: solve (X X^T + ridge I) W_out^T = X Y^T.
        self.W_out = np.linalg.solve(XXt + self.ridge * np.eye(n), YXt.T).T
        self.reset()
        return self

    def save(self, path):        # one .npz file (cesn_arrays), which CESN.load reads back
        np.savez(path, **cesn_arrays(self))

    @staticmethod
    def load(path):
        return cesn_from_arrays(ppo_numpy.read_npz(path, "CESN.save"), path)

# -- Stage 2's tasks and their rewards (paper Sections 4-5, Eq. 5, Table 1) ----------------
# A task: T steps, decisions every k, Eq. 5's weights, reaching's bonus - gamma_L L or tracking's
# bonus - eta_p p_e on its circle (centre, radius: m), obstacle, sector (deg), demonstrations' T.
COUNT, REAL = "a positive integer", "a finite number"      # what task_spec checks a field is
TASK_FIELDS = dict(steps=COUNT, k=COUNT, alpha_d=REAL, beta_s=REAL, bonus=REAL, gamma_L=REAL,
                   eta_p=REAL, center="two finite numbers", radius="a finite number > 0",
                   obstacle="a reacher2d.Obstacle, (centre, radius[, sensor]) or None",
                   sector="two finite numbers (low < high, degrees)", demo_steps=COUNT)
OBSTACLE = r2d.Obstacle((0.15, 0.05), 0.02)
TASKS = {
    "reach":    dict(steps=50, k=25, alpha_d=-1.0, beta_s=2.0, bonus=100.0, gamma_L=100.0,
                     eta_p=None, center=None, radius=None, obstacle=None,
                     sector=(-45.0, 150.0), demo_steps=50),
    "obstacle": dict(steps=100, k=5, alpha_d=-0.5, beta_s=1.0, bonus=100.0, gamma_L=100.0,
                     eta_p=None, center=None, radius=None, obstacle=OBSTACLE,
                     sector=(-30.0, 75.0), demo_steps=100),
    "circle":   dict(steps=300, k=5, alpha_d=-0.01, beta_s=0.01, bonus=10.0, gamma_L=None,
                     eta_p=100.0, center=(0.0, 0.11), radius=0.07, obstacle=OBSTACLE,
                     sector=None, demo_steps=100),
}
# DARC's action a (TaskEnv's `action`): "context", c = ARM_REACH a (the paper's); "offset", c =
# target + OFFSET_RANGE o, o = a (a = 0: the CESN alone); "increment", o <- clip(o + delta a).
ACTIONS = ("context", "offset", "increment")
ARM_REACH, OFFSET_RANGE = r2d.L1 + r2d.L2, 0.2      # m
STAY_RADIUS, SUCCESS_RADIUS, COLLISION_PENALTY = 0.005, 0.01, -10.0
# Each kind's recipe (docs/research.md): the CESN's ridge, DARC's and PPO's env and PPO settings
# (reaching: gamma = lambda = 1), PPO in float32 without the value clip (studies/value_clip.py).
_PPO = dict(dtype="float32", clip_vloss=False)
_REACH_PPO = dict(_PPO, rollout_steps=256, epochs=30, gamma=1.0, gae_lambda=1.0, lr_actor=1e-3,
                  lr_critic=1e-3)
RECIPES = {
    "reaching": dict(cesn=dict(ridge=1.0), darc=dict(
        env_kw=dict(action="increment", delta=1.0, time_left=True, focus=0.9),
        ppo_kw=dict(_REACH_PPO, init_log_std=-1.5)), ppo=dict(
        env_kw=dict(time_left=True, focus=0.75), ppo_kw=dict(_REACH_PPO, init_log_std=-4.0))),
    "obstacle": dict(cesn=dict(ridge=0.1), darc=dict(
        env_kw=dict(action="increment", delta=0.25, time_left=True, focus=0.75),
        ppo_kw=dict(_PPO, init_log_std=-2.0)), ppo=dict(
        env_kw=dict(time_left=True, focus=0.75), ppo_kw=dict(_PPO, init_log_std=-4.0))),
    "tracking": dict(cesn=dict(ridge=1.0), darc=dict(
        env_kw=dict(action="offset"), ppo_kw=dict(_PPO, init_log_std=-3.0)), ppo=dict(
        env_kw={}, ppo_kw=dict(_PPO, init_log_std=-1.5))),
}

def kind(task):
    """A checked task's kind: "tracking" (it has a circle), "obstacle" or "reaching"."""
    return ("tracking" if task["eta_p"] is not None
            else "reaching" if task["obstacle"] is None else "obstacle")

def task_spec(task):
    """A task's dict, checked, from its name or a dict of TASK_FIELDS (eta_p sets the kind)."""
    if isinstance(task, str):
        need(task in TASKS, f"unknown task {task!r}: the tasks are {', '.join(TASKS)}, or a dict")
        task = TASKS[task]
    need(isinstance(task, dict), f"a task is a name ({', '.join(TASKS)}) or a dict, got {task!r}")
    missing = [f for f in TASK_FIELDS if f not in task]
    unknown = [str(f) for f in task if f not in TASK_FIELDS]
    need(not (missing or unknown), f"a task's fields are {', '.join(TASK_FIELDS)}: missing "
         f"{', '.join(missing) or 'none'}; unknown {', '.join(unknown) or 'none'}")
    spec, tracking = dict(task), task["eta_p"] is not None
    unused = ("gamma_L", "sector") if tracking else ("eta_p", "center", "radius")
    for name, want in TASK_FIELDS.items():
        v, bad = spec[name], f"task field {name!r} must be {want}, got {spec[name]!r}"
        if name in unused:
            need(v is None, f"task field {name!r} must be None in a "
                            f"{'tracking' if tracking else 'reaching'} task, got {v!r}")
        elif want.startswith("a reacher2d.Obstacle"):
            try:
                spec[name] = v if v is None or isinstance(v, r2d.Obstacle) else r2d.Obstacle(*v)
            except (TypeError, ValueError) as e:
                raise ValueError(f"{bad} ({e})") from None
        else:                                # an integer, a number or two
            try:
                a = np.asarray(v, float)
            except (TypeError, ValueError):
                a = np.array(np.nan)
            count, pair = want == COUNT, want.startswith("two")
            need(not isinstance(v, (bool, str)) and a.shape == ((2,) if pair else ())
                 and np.all(np.isfinite(a)) and (not count or isinstance(v, (int, np.integer)))
                 and (not (count or name == "radius") or a > 0)
                 and (name != "sector" or a[0] < a[1]), bad)
            spec[name] = int(v) if count else tuple(a.tolist()) if pair else float(a)
    need(spec["steps"] % spec["k"] == 0,
         f"task field 'k' ({spec['k']}) must divide 'steps' ({spec['steps']})")
    return spec

def task_json(task):
    """A task as JSON-ready data (the obstacle as [centre, radius, sensor]) for task_spec."""
    spec, o = task_spec(task), task_spec(task)["obstacle"]
    return {**spec, "obstacle": None if o is None else [o.center.tolist(), o.radius, o.sensor]}

def running_reward(task, distance, collision):
    """Eq. 5: alpha_d r_d + beta_s r_s + r_o (r_s = 1 within 5 mm, r_o = -10 in collision)."""
    return (task["alpha_d"] * distance + task["beta_s"] * (distance < STAY_RADIUS)
            + COLLISION_PENALTY * collision)

def terminal_reward(task, final_distance, path_length, mean_error):
    """Reaching: bonus - gamma_L L if it ends within 1 cm, else 0; tracking: bonus - eta_p p_e."""
    if task["eta_p"] is not None:
        return task["bonus"] - task["eta_p"] * mean_error
    reached = final_distance < SUCCESS_RADIUS
    return np.where(reached, task["bonus"] - task["gamma_L"] * path_length, 0.0)

DEMO_REGION = ((0.08, 0.18), (-20.0, 110.0))   # radii (m), angles (deg) demonstrated + margin

def in_region(p, region=DEMO_REGION):
    """True where target p lies in the annular sector `region` (radii in m, angles in deg)."""
    (r0, r1), (a0, a1) = region
    r, a = np.linalg.norm(p, axis=-1), np.degrees(np.arctan2(p[..., 1], p[..., 0]))
    return (r0 <= r) & (r <= r1) & (a0 <= a) & (a <= a1)

def clears(p, obstacle, margin):
    """True where the arm resting at target p keeps `margin` from the obstacle."""
    return obstacle is None or r2d.obstacle_clearance(r2d.inverse_kinematics(p), obstacle) > margin

def circle_goals(task="circle"):
    """A tracking task's target after each step, once round counter-clockwise from the bottom."""
    spec = task_spec(task)
    need(kind(spec) == "tracking", "circle_goals needs a tracking task (eta_p, center, radius)")
    theta = -np.pi / 2 + 2 * np.pi * np.arange(1, spec["steps"] + 1) / spec["steps"]
    return (spec["center"] + spec["radius"] * np.stack([np.cos(theta), np.sin(theta)], -1))[None]

def training_targets(obstacle=None):
    """Grids in DEMO_REGION: the demonstrated targets (train), those between them (interp)."""
    def grid(radii, degrees):    # a target at every (radius, angle) pair
        r, a = np.meshgrid(radii, np.deg2rad(degrees), indexing="ij")
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1).reshape(-1, 2)
    train = grid(np.linspace(0.10, 0.16, 5), np.linspace(0, 90, 10))
    interp = grid(np.linspace(0.1075, 0.1525, 4), np.linspace(5, 85, 9))
    if obstacle is not None:     # none at the obstacle, and more on its far side
        train = train[clears(train, obstacle, 0.01)]
        far = grid(np.linspace(0.12, 0.17, 4), np.linspace(25, 70, 16))
        far = far[clears(far, obstacle, 0.01)]
        need(len(train) and len(far), f"the obstacle {obstacle!r} leaves too few demonstration "
                                      "targets clear of it: move it out of the sector's core")
        train = np.vstack([train, far[np.linspace(0, len(far) - 1, 80 - len(train)).astype(int)]])
        interp = interp[clears(interp, obstacle, 0.01)]
    return train, interp

def target_sets(task):
    """train, interp, and 64 test (stage 2's) and 64 heldout targets outside DEMO_REGION."""
    spec = task_spec(task)
    if kind(spec) == "tracking":
        return {"test": circle_goals(spec)}
    def outside(seed, n=64, radii=(0.04, 0.20)):   # area-uniform; the resting arm 5 mm clear
        rng, out = np.random.default_rng(seed), np.zeros((0, 2))
        while len(out) < n:
            r = np.sqrt(rng.uniform(radii[0] ** 2, radii[1] ** 2, 4 * n))
            a = np.deg2rad(rng.uniform(*spec["sector"], 4 * n))
            p = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
            out = np.vstack([out, p[~in_region(p) & clears(p, spec["obstacle"], 0.005)]])
        return out[:n]
    train, interp = training_targets(spec["obstacle"])
    return {"train": train, "interp": interp, "test": outside(0), "heldout": outside(1)}

def check_goals(task, goals):
    """Goals (n, 2) or (n, steps, 2), each refused (index, (x, y)) if unreachable or in the way."""
    try:
        given = np.asarray(goals, float)
    except (TypeError, ValueError):
        given = None
    need(given is not None and given.ndim in (2, 3) and len(given) and given.shape[1:] in
         ((2,), (task["steps"], 2)), f"goals must be numbers of shape (n, 2) or (n, {task['steps']}"
         f", 2), n >= 1 (one: [[x, y]]), got {repr(goals) if given is None else given.shape}")
    need(np.all(np.isfinite(given)), "goals must be finite: they hold NaN or inf")
    points, o = given.reshape(len(given), -1, 2), task["obstacle"]
    r, inner = np.linalg.norm(points, axis=-1), abs(r2d.L1 - r2d.L2)
    reach = (inner <= r) & (r <= ARM_REACH)
    inside = reach & (o is not None and np.linalg.norm(points - o.center, axis=-1) < o.radius)
    if not np.all(reach & ~inside):
        i, j = np.argwhere(~reach | inside)[0]
        where = ("inside the obstacle" if inside[i, j] else
                 f"out of the arm's reach ({inner} to {ARM_REACH} m from the base)")
        raise ValueError(f"goal {i} at ({points[i, j, 0]:.4g}, {points[i, j, 1]:.4g}) m is {where}")
    return given

def fit_task_cesn(task, seed=0, feedback=True, augment="relabel", **settings):
    """Stage 1: a CESN (c the target, f (q, qdot)) fitted to the PD's demonstrations (RECIPES')."""
    spec = task_spec(task)
    demos = r2d.collect_demonstrations(training_targets(spec["obstacle"])[0], spec["demo_steps"],
                                       spec["obstacle"])
    settings = {**RECIPES[kind(spec)]["cesn"], **settings}
    return CESN(2, 4 if feedback else 0, 4, seed=seed, **settings).fit(demos, augment=augment,
                                                                        seed=seed)

# -- The vector env of stage 2 ---------------------------------------------------------------
def env_options(cesn, action=None, delta=None, time_left=False, focus=0.0):
    """TaskEnv's options for a CESN (None: PPO on torques), checked, and the observation's size."""
    action = "offset" if cesn is not None and action is None else action
    need(action in ((None,) if cesn is None else ACTIONS), f"action must be one of {ACTIONS} "
         f"with a CESN, None without one (the action is the torque), got {action!r}")
    need((action == "increment") == (delta is not None) and (delta is None or 0 < delta <= 2),
         f"action='increment' takes a delta in (0, 2], and only it: got {action!r}, {delta!r}")
    need(0 <= focus < 1, f"focus must be in [0, 1), got {focus!r}")
    need(cesn is None or (isinstance(cesn, CESN) and cesn.W_out is not None and cesn.n_output == 4
                          and cesn.n_context == 2 and cesn.n_feedback in (0, 4)),
         "cesn must be a fitted darc.CESN with context (2), feedback (4 or 0) and outputs (4)")
    options = dict(action=action, delta=delta, time_left=bool(time_left), focus=float(focus))
    return options, r2d.OBS_DIM + 2 * (action == "increment") + options["time_left"]

class TaskEnv:
    """num_envs arms doing one task, the vector env PPO.learn trains in (Gymnasium's conventions).
    The action a in [-1, 1]^2 sets the CESN's context (ACTIONS) or the torque; the observation is
    the paper's [cos q, sin q, q, qdot, p_target, p_tip] (+ offset, + time left); autoreset draws
    goal g with odds 1 - focus s_g (s_g its success rate); arms(num_envs, obstacle): the arm."""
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
        n = self.num_envs = int(num_envs)
        self.steps, self.k, self.autoreset = self.task["steps"], self.task["k"], bool(autoreset)
        self.cesn = None if cesn is None else cesn.closed_loop()     # float32, its own state
        self.rng = ppo_numpy.random_stream(seed, GOALS)
        self.arms = (arms or r2d.Reacher2DVec)(n, obstacle=self.task["obstacle"])
        box = lambda shape, bound: r2d.Box(np.full(shape, -bound), np.full(shape, bound))
        self.single_observation_space = box(self.obs_dim, np.inf)
        self.observation_space = box((n, self.obs_dim), np.inf)
        self.single_action_space, self.action_space = box(2, 1.0), box((n, 2), 1.0)
        self.goal_index, self.t = np.zeros(n, int), np.zeros(n, int)
        self.path_length, self.error_sum = np.zeros(n), np.zeros(n)
        self.summed_offset, self.success_rate = np.zeros((n, 2)), np.zeros(len(self.goals))

    def step(self, action):
        """A decision: action (num_envs, 2) in [-1, 1], held k steps -> obs, reward, ends, info."""
        a, log, reward = self._decision(action), [], np.zeros(self.num_envs)   # the policy acts,
        for _ in range(self.k):                  # then for k control steps:
            goal = self.goals[self.goal_index, self.t]
            if self.cesn is None:                # PPO on torques: the action is the torque
                c, torque = None, a
            else:                                # DARC: the action sets the CESN's context,
                c = ARM_REACH * a if self.action == "context" else goal + OFFSET_RANGE * a
                f = np.hstack([self.arms.q, self.arms.qdot]) if self.cesn.n_feedback else None
                torque = np.clip(self.cesn.step(c, f)[:, 2:4], -1.0, 1.0)   # its u1, u2 drive
            hit = self.arms.step(torque)[4]["collision"]                    # the arm
            distance = np.linalg.norm(self.arms.fingertip - goal, axis=1)
            reward += running_reward(self.task, distance, hit)              # Eq. 5
            self.t += 1
            log.append((self.arms.fingertip, self.arms.q, hit, c, distance))
        return self._end_decision(reward, distance, log)

    # -- bookkeeping: the decision's input, its steps' log, the episodes' end and autoreset --
    def _decision(self, action):
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        need(a.shape == (self.num_envs, 2) and np.all(np.isfinite(a)),
             f"action must be finite with shape ({self.num_envs}, 2)")
        need(np.all(self.t < self.steps), "an episode has ended (autoreset off): call reset()")
        if self.action == "increment":
            self.summed_offset = a = np.clip(self.summed_offset + self.delta * a, -1.0, 1.0)
        return a

    def _end_decision(self, reward, distance, log):
        tips, qs, hits, contexts, distances = zip(*log)
        for tip, d in zip(tips, distances):
            self.path_length += np.linalg.norm(tip - self._last_tip, axis=1)
            self.error_sum += d
            self._last_tip = tip
        done, obs = self.t >= self.steps, self._obs()
        reward[done] += terminal_reward(self.task, distance, self.path_length,
                                        self.error_sum / self.steps)[done]
        info = {"distance": distance, "collision_steps": np.sum(hits, axis=0, dtype=int),
                "tips": np.array(tips), "q": np.array(qs), "path_length": self.path_length.copy(),
                "contexts": np.array(contexts if self.cesn is not None else [])}
        if done.any() and self.autoreset:
            # Per goal, m episodes ended, s solved: success rate <- 0.8^m rate + (1 - 0.8^m) s / m
            n = len(self.goals)
            ended = np.bincount(self.goal_index[done], minlength=n)
            solved = np.bincount(self.goal_index[done], distance[done] < SUCCESS_RADIUS, n)
            keep = 0.8 ** ended
            self.success_rate = keep * self.success_rate + (1 - keep) * solved / ended.clip(1)
            info["final_obs"] = np.where(done[:, None], obs, np.nan)
            self._start(done, self._draw(int(done.sum())))
            obs = self._obs()
        return obs, reward, done, np.zeros(self.num_envs, bool), info

    def _start(self, mask, goal_indices):
        self.goal_index[mask], self.t[mask], self.summed_offset[mask] = goal_indices, 0, 0.0
        self.arms.reset(options={"target": self.goals[self.goal_index, 0], "reset_mask": mask})
        self.path_length[mask], self.error_sum[mask] = 0.0, 0.0
        self._last_tip = self.arms.fingertip
        if self.cesn is not None:
            self.cesn.x[mask] = 0.0

    def _draw(self, n):
        if not self.focus:
            return self.rng.integers(len(self.goals), size=n)
        weight = 1.0 - self.focus * self.success_rate
        return self.rng.choice(len(self.goals), size=n, p=weight / weight.sum())

    def _obs(self):
        goal, q = self.goals[self.goal_index, np.minimum(self.t, self.steps - 1)], self.arms.q
        parts = [np.cos(q), np.sin(q), q, self.arms.qdot, goal, self.arms.fingertip]
        parts += [self.summed_offset] * (self.action == "increment")
        parts += [(1.0 - self.t / self.steps)[:, None]] * self.time_left
        return np.hstack(parts)

    def close(self):    # Gymnasium's close(): nothing to release
        pass

    def reset(self, seed=None, options=None):
        """Start every env at options["goal_indices"] (default: drawn). Returns (obs, {})."""
        options = options or {}
        need(set(options) <= {"goal_indices"}, f"reset takes only options['goal_indices'], got "
                                               f"{sorted(options)}")
        if seed is not None:
            self.rng = ppo_numpy.random_stream(seed, GOALS)
        g = options.get("goal_indices")
        g = np.asarray(self._draw(self.num_envs) if g is None else g)
        need(g.shape == (self.num_envs,) and g.dtype.kind in "iu" and np.all(0 <= g)
             and np.all(g < len(self.goals)), f"goal_indices must be {self.num_envs} integers "
             f"in [0, {len(self.goals)})")
        if self.cesn is not None:
            self.cesn.reset(self.num_envs)
        self._start(np.ones(self.num_envs, bool), g)
        return self._obs(), {}

# -- Evaluation, beside the PD controller, and stage 2's training ----------------------------
def zero_action(obs):    # action 0 in every env: the CESN alone ("offset", "increment"), no torque
    return np.zeros((len(obs), r2d.ACT_DIM))

def evaluate(policy, task, goals, cesn=None, env_kw=None, arms=None):
    """An episode per goal of policy(obs) -> actions (n, 2) in TaskEnv(**env_kw): final_distance,
    path_length, collision_steps (n,), paths and q (n, steps + 1, 2), contexts (n, steps, 2)."""
    env = TaskEnv(task, goals, len(goals), cesn, autoreset=False, arms=arms, **(env_kw or {}))
    obs, _ = env.reset(options={"goal_indices": np.arange(len(goals))})
    start, infos = {"tips": [env.arms.fingertip[None]], "q": [env.arms.q[None]]}, []
    for _ in range(env.steps // env.k):
        obs, _, _, _, info = env.step(policy(obs))
        infos.append(info)
    path = lambda key: np.concatenate(start.get(key, []) + [i[key] for i in infos]).swapaxes(0, 1)
    out = dict(final_distance=info["distance"], path_length=info["path_length"], paths=path("tips"),
               q=path("q"), collision_steps=sum(i["collision_steps"] for i in infos))
    return out if cesn is None else {**out, "contexts": path("contexts")}

def evaluate_pd(task, goals, arms=None):
    """The PD controller (the ground truth) on every goal, in evaluate()'s format."""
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
    """A reaching task's score: how many episodes ended within 1 cm of their target."""
    return int(np.sum(result["final_distance"] < SUCCESS_RADIUS))

def radial_errors(paths, task):
    """A tracking task's error | |p - centre| - radius | at each step of paths (n, steps + 1, 2)."""
    spec, paths = task_spec(task), np.asarray(paths, float)
    need(kind(spec) == "tracking", "radial_errors needs a tracking task (eta_p, center, radius)")
    need(paths.ndim == 3 and paths.shape[1:] == (spec["steps"] + 1, 2),
         f"paths must have shape (n, {spec['steps'] + 1}, 2), got {paths.shape}")
    return np.abs(np.linalg.norm(paths[:, 1:] - spec["center"], axis=-1) - spec["radius"])

def tracking_error(result, task):
    """A tracking task's score: the mean radial error over every step of every episode (m)."""
    return float(radial_errors(result["paths"], task).mean())

def score(result, task):
    """A result's score by its task's kind: successes (reaching) or tracking_error (m)."""
    spec = task_spec(task)
    return tracking_error(result, spec) if kind(spec) == "tracking" else successes(result)

def train(task, goals, episodes, cesn=None, seed=0, num_envs=64, env_kw=None, ppo_kw=None,
          callback=None, log_every=5, learner=ppo_numpy.PPO):
    """Stage 2: PPO on the task, DARC with a CESN, in whole updates; returns (Model, history)."""
    need(isinstance(episodes, (int, np.integer)) and episodes >= 1,
         f"episodes must be a positive integer, got {episodes!r}")
    spec = task_spec(task)
    recipe = RECIPES[kind(spec)]["ppo" if cesn is None else "darc"]
    env_kw = recipe["env_kw"] if env_kw is None else env_kw
    env = TaskEnv(spec, goals, num_envs=num_envs, cesn=cesn, seed=seed, **env_kw)
    agent = learner(env.obs_dim, r2d.ACT_DIM, seed=seed,
                    **(recipe["ppo_kw"] if ppo_kw is None else ppo_kw))
    decisions = env.steps // env.k
    trained = trained_episodes(agent, episodes, decisions, num_envs)
    if trained != episodes:
        print(f"train: {trained} episodes, not {episodes}: PPO trains whole updates of "
              f"{agent.rollout_steps} decisions", flush=True)
    history = agent.learn(env, episodes * decisions, callback=callback, log_every=log_every,
                          seed=seed)
    return Model(agent, spec, cesn, env_kw), history

def trained_episodes(agent, episodes, decisions, num_envs):
    """How many episodes learn() trains when asked for `episodes` (it runs whole updates)."""
    per_env, updates = agent.rollout_plan(episodes * decisions, num_envs)
    return num_envs * (updates * per_env // decisions)

# -- The search: what held contexts get from a CESN, per goal (no policy) --------------------
def search_contexts(task, goals, cesn, phases=4, population=16, iterations=10, seed=0,
                    init_std=0.5, env_kw=None, hold=None):
    """The cross-entropy method per goal over `phases` held actions: a yardstick, not a bound."""
    spec = task_spec(task)
    decisions = spec["steps"] // spec["k"]
    need(isinstance(phases, int) and phases >= 1 and (hold is not None or decisions % phases == 0),
         f"phases must be a positive integer dividing the {decisions} decisions (or give hold)")
    hold = decisions // phases if hold is None else hold
    need(isinstance(hold, int) and 1 <= hold <= decisions // phases and population >= 2
         and iterations >= 1 and init_std > 0, "need 1 <= hold <= decisions / phases, population "
         ">= 2, iterations >= 1, init_std > 0")
    env_kw, goals = {"action": "offset", **(env_kw or {})}, np.asarray(goals, float)
    n, rng = len(goals), ppo_numpy.random_stream(seed, SEARCH)
    mean, std = np.zeros((n, phases, 2)), np.full((n, phases, 2), float(init_std))
    if env_kw["action"] == "context":            # the CESN alone is a = target / ARM_REACH
        need(goals.ndim == 2, "the search with action='context' needs static goals (n, 2)")
        mean[:] = goals[:, None] / ARM_REACH
    best_plan, best_score, m = mean.copy(), np.full(n, np.inf), population
    def play(plans):                             # a policy playing each episode's plan
        held = np.repeat(plans, hold, axis=1)
        steps = iter(np.concatenate([held, np.zeros((len(plans), decisions - phases * hold, 2))],
                                    axis=1).transpose(1, 0, 2))
        return lambda obs: next(steps)
    for _ in range(iterations):
        noise = rng.standard_normal((n, population, phases, 2))
        noise[:, 0] = 0.0     # the mean itself (at first, the CESN alone) stays a candidate
        plans = np.clip(mean[:, None] + std[:, None] * noise, -1.0, 1.0)     # (n, m, phases, 2)
        out = evaluate(play(plans.reshape(n * m, phases, 2)), spec, np.repeat(goals, m, axis=0),
                       cesn=cesn, env_kw=env_kw)
        miss = (radial_errors(out["paths"], spec).mean(1) if kind(spec) == "tracking"
                else out["final_distance"])
        total = (miss + 1.0 * out["collision_steps"]).reshape(n, m)
        order = np.argsort(total, axis=1)
        i = order[:, 0]
        better = total[np.arange(n), i] < best_score
        best_plan[better], best_score[better] = plans[better, i[better]], total[better, i[better]]
        elite = np.take_along_axis(plans, order[:, :max(2, m // 4), None, None], axis=1)
        mean, std = elite.mean(axis=1), elite.std(axis=1) + 0.02    # a floor keeps it searching
    result = evaluate(play(best_plan), spec, goals, cesn=cesn, env_kw=env_kw)
    return {**result, "plan": best_plan, "rollouts": population * iterations}

# -- The model file: a trained model with its task, options and CESN, in one .npz ------------
class Model:
    """A trained stage-2 model with its PPO agent (act: the mean action), task, options and CESN."""
    FORMAT = "darc.Model/2"

    def __init__(self, agent, task, cesn=None, options=None):
        self.task, (self.options, obs_dim) = task_spec(task), env_options(cesn, **(options or {}))
        need((agent.obs_dim, agent.act_dim) == (obs_dim, r2d.ACT_DIM), f"the agent observes "
             f"{agent.obs_dim} numbers and acts on {agent.act_dim}; TaskEnv gives {obs_dim}, 2")
        self.agent, self.cesn, self.act = agent, cesn, agent.act

    def evaluate(self, goals, arms=None):
        """evaluate()'s dict for this model on goals (arms: TaskEnv's)."""
        return evaluate(self.act, self.task, goals, self.cesn, self.options, arms)

    def save(self, path):
        """One .npz file: the task, TaskEnv's options, the agent's arrays and the CESN's."""
        arrays = {"agent." + k: v for k, v in self.agent.arrays().items()}
        if self.cesn is not None:
            arrays.update({"cesn." + k: v for k, v in cesn_arrays(self.cesn).items()})
        np.savez(path, format=np.array(self.FORMAT), task=np.array(json.dumps(task_json(
            self.task))), options=np.array(json.dumps(self.options)), **arrays)

def load_model(path):
    """A Model from its file (Model.save), with its task, options, agent and CESN."""
    data = ppo_numpy.read_npz(path, "Model.save")
    part = lambda prefix: {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}
    try:
        need(str(data["format"]) == Model.FORMAT, f"format {str(data['format'])!r}")
        task, options = json.loads(str(data["task"])), json.loads(str(data["options"]))
    except (KeyError, ValueError) as e:
        raise ValueError(f"{path} is not a file written by Model.save ({e})") from None
    cesn = cesn_from_arrays(part("cesn."), path) if "cesn.config" in data else None
    return Model(ppo_numpy.PPO.from_arrays(part("agent."), path), task, cesn, options)

# A CESN's file: what fit() computed (BLAS-dependent: not refitted), the config, the checksum.
CESN_FORMAT, CESN_FITTED = "darc.CESN/4", ("W_out", "c_center", "c_half", "f_center", "f_half")

def cesn_checksum(cesn):
    """SHA-256 of the weights that a CESN's configuration and its seed regenerate."""
    return hashlib.sha256(b"".join(np.ascontiguousarray(w, np.float64).tobytes()
                                   for w in (cesn.W_x, cesn.W_c, cesn.W_f, cesn.W_b))).hexdigest()

def cesn_arrays(cesn):
    """A fitted CESN as arrays: format, configuration, checksum and what fit() computed."""
    need(cesn.W_out is not None, "fit() the CESN before saving it")
    return {"format": np.array(CESN_FORMAT), "config": np.array(json.dumps(cesn.config)),
            "checksum": np.array(cesn_checksum(cesn)), **{k: getattr(cesn, k) for k in CESN_FITTED}}

def cesn_from_arrays(data, source):
    """The CESN of cesn_arrays(); refused if they are none, or if this NumPy regenerates others."""
    try:
        need(str(data["format"]) == CESN_FORMAT, f"format {str(data['format'])!r}")
        cesn = CESN(**json.loads(str(data["config"])))
        for k in CESN_FITTED:
            shape = (cesn.n_output, len(cesn.W_x) + 1) if k == "W_out" else getattr(cesn, k).shape
            need(data[k].shape == shape, f"{k} has shape {data[k].shape}")
            setattr(cesn, k, np.array(data[k], float))
    except (KeyError, ValueError, TypeError) as e:
        raise ValueError(f"{source} holds no CESN written by CESN.save ({e})") from None
    need(cesn_checksum(cesn) == str(data["checksum"]), f"{source}: this NumPy regenerates other "
         "weights from the CESN's configuration (checksum differs); fit the CESN again here")
    return cesn

if __name__ == "__main__":     # python darc.py: the reproduction (experiments/runner/reproduce.py)
    from experiments.runner import reproduce   # copied alone, darc.py is a module: import darc
    reproduce.main()
