"""A planar 2-link arm with the geometry of Gymnasium's Reacher, simulated with pymunk.

Reacher2DVec steps any number of arms in one pymunk space (a vector env; one arm is
Reacher2DVec(1)). Single file, imports only numpy and pymunk (matplotlib only inside `draw`),
so it can be copied alone into another project.

Conventions
-----------
* Joint angles q = (q1, q2): q1 is the angle of link 1 from the +x axis, q2 the angle of
  link 2 relative to link 1. Both are counter-clockwise positive, so a positive torque on a
  joint turns it counter-clockwise. The "elbow" solution used by the controller has q2 > 0.
* Links: link 1 is 0.1 m long, the fingertip sits 0.11 m past the elbow. Each link is a
  capsule of radius 1 cm and mass 0.036 kg (Reacher's capsules at density 1000 kg/m^3),
  a uniform rod about its centre. There is no gravity and the links do not collide.
* Joints: Gymnasium Reacher-v5's (its reacher.xml): action a in [-1, 1]^2 -> motor torques
  GEAR * a (N m), viscous damping DAMPING * qdot and a rotor inertia ARMATURE on each hinge,
  joint 2 limited to +-JOINT2_RANGE. The armature dwarfs the links' own inertia, so each
  joint is nearly a damped rotor with a time constant of 1 s: a torque accelerates the arm,
  it does not set its speed.
* Observation (12 numbers, the DARC paper's stage-2 state):
  [cos q1, cos q2, sin q1, sin q2, q1, q2, qdot1, qdot2, target_x, target_y, tip_x, tip_y]
* Reward: minus the fingertip-target distance (tasks shape their own rewards).
"""
import math

import numpy as np
import pymunk
import pymunk.batch

L1, L2 = 0.10, 0.11          # link lengths (m); L2 is elbow -> fingertip
LINK_RADIUS = 0.01           # capsule radius (m), used for collisions
LINK_MASS = 0.036            # kg per link
# The joints of Gymnasium's Reacher-v5 (its reacher.xml's names), each nearly a damped rotor:
# qdd_i = GEAR a_i - DAMPING qdot_i per unit armature. MuJoCo steps 10 ms twice per action (DT).
ARMATURE = 1.0               # kg m^2 of rotor inertia on each hinge ("armature")
DAMPING = 1.0                # N m s / rad of viscous damping on each hinge ("damping")
GEAR = 200.0                 # N m of motor torque per unit action ("gear")
JOINT2_RANGE = 3.0           # rad: joint 2 ("joint1") stays within +-3, joint 1 ("joint0") is free
DT = 0.02                    # control period (s), 50 Hz
SUBSTEPS = 10                # pymunk steps per control step: < 1 mm from an RK4 reference
HOME_Q = (-np.pi / 2, np.pi / 2)  # default initial joint angles (rad): tip at (0.11, -0.10)
OBS_DIM, ACT_DIM = 12, 2


class Box:
    """gymnasium.spaces.Box's shape, low, high, dtype, seed(), sample() and contains(), so the
    spaces read as Gymnasium's without importing it (sample()'s unbounded tails as Gymnasium's)."""

    def __init__(self, low, high, dtype=np.float64, seed=None):
        self.dtype = np.dtype(dtype)
        self.low, self.high = np.asarray(low, self.dtype), np.asarray(high, self.dtype)
        if self.low.shape != self.high.shape or np.any(self.low > self.high):
            raise ValueError("Box needs low <= high, of the same shape")
        self.shape = self.low.shape
        self.seed(seed)

    def seed(self, seed=None):
        self.np_random = np.random.default_rng(seed)

    def sample(self):
        lo, hi, rng = self.low, self.high, self.np_random
        x = rng.uniform(np.where(np.isfinite(lo), lo, 0.0), np.where(np.isfinite(hi), hi, 1.0))
        x = np.where(np.isinf(lo) & np.isinf(hi), rng.standard_normal(self.shape), x)
        x = np.where(np.isfinite(lo) & np.isinf(hi), lo + rng.exponential(size=self.shape), x)
        x = np.where(np.isinf(lo) & np.isfinite(hi), hi - rng.exponential(size=self.shape), x)
        return x.astype(self.dtype)

    def contains(self, x):
        x = np.asarray(x)
        return bool(x.shape == self.shape and np.all(x >= self.low) and np.all(x <= self.high))

    def __repr__(self):
        return f"Box({self.low.min()}, {self.high.max()}, {self.shape}, {self.dtype})"


# ---------------------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------------------
def elbow_position(q):
    """Elbow (x, y) for joint angles q of shape (..., 2)."""
    q = np.asarray(q, float)
    return L1 * np.stack([np.cos(q[..., 0]), np.sin(q[..., 0])], axis=-1)


def forward_kinematics(q):
    """Fingertip (x, y) for joint angles q of shape (..., 2)."""
    q = np.asarray(q, float)
    a = q[..., 0] + q[..., 1]
    return elbow_position(q) + L2 * np.stack([np.cos(a), np.sin(a)], axis=-1)


def inverse_kinematics(p, elbow=1):
    """Joint angles that put the fingertip at p = (x, y); elbow=+1 gives q2 > 0, -1 q2 < 0.

    Raises ValueError if p lies outside the annulus |L1 - L2| <= |p| <= L1 + L2."""
    if elbow not in (1, -1):
        raise ValueError(f"elbow must be +1 or -1, got {elbow!r}")
    p = np.asarray(p, float)
    if p.shape[-1:] != (2,) or not np.all(np.isfinite(p)):
        raise ValueError(f"target must be finite with last axis 2, got shape {p.shape}")
    d2 = np.sum(p ** 2, axis=-1)
    c2 = (d2 - L1 ** 2 - L2 ** 2) / (2 * L1 * L2)
    if np.any(np.abs(c2) > 1 + 1e-12):
        bad = p.reshape(-1, 2)[np.abs(c2.reshape(-1)) > 1 + 1e-12]
        raise ValueError(f"{len(bad)} target(s) unreachable, the first {bad[0].tolist()}: its "
                         f"distance from the base must be in [{abs(L1 - L2):.3f}, {L1 + L2:.3f}] m")
    q2 = elbow * np.arccos(np.clip(c2, -1.0, 1.0))
    q1 = np.arctan2(p[..., 1], p[..., 0]) - np.arctan2(L2 * np.sin(q2), L1 + L2 * np.cos(q2))
    q1 = (q1 + np.pi) % (2 * np.pi) - np.pi
    return np.stack([q1, q2], axis=-1)


def segment_circle_clearance(a, b, center, radius):
    """Distance from segments a-b (arrays (..., 2)) to the edge of a circle; < 0 = overlap."""
    ab, ac = b - a, np.asarray(center, float) - a
    s = np.clip(np.sum(ac * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-18), 0.0, 1.0)
    closest = a + s[..., None] * ab
    return np.linalg.norm(closest - center, axis=-1) - radius


def obstacle_clearance(q, obstacle):
    """Smallest distance between either link capsule and the obstacle, for q of shape (..., 2)."""
    q = np.asarray(q, float)
    base, elbow, tip = np.zeros_like(q), elbow_position(q), forward_kinematics(q)
    r = obstacle.radius + LINK_RADIUS
    return np.minimum(segment_circle_clearance(base, elbow, obstacle.center, r),
                      segment_circle_clearance(elbow, tip, obstacle.center, r))


# ---------------------------------------------------------------------------------------
# Rendering (NumPy only)
# ---------------------------------------------------------------------------------------
RENDER_SIZE, RENDER_EXTENT = 240, 0.23    # pixels a side; metres from the base to the edge
TRAIL = 40                                # fingertip positions kept for the trail


def render_frame(q, target, trail=(), obstacle=None, size=RENDER_SIZE):
    """One arm as a (size, size, 3) uint8 image: the reachable annulus, the obstacle, the
    fingertip's recent trail (points (m, 2), oldest first), both links, the joints and the
    target."""
    metre = size / (2 * RENDER_EXTENT)                                # pixels per metre
    centres = (np.arange(size) + 0.5) / metre - RENDER_EXTENT
    x, y = np.meshgrid(centres, centres[::-1])                        # row 0 at the top
    p = np.stack([x, y], -1)
    img = np.full((size, size, 3), 255, np.uint8)
    for radius in (L1 + L2, abs(L1 - L2)):
        img[np.abs(np.hypot(x, y) - radius) < 0.6 / metre] = 215
    if obstacle is not None:
        inside = np.hypot(x - obstacle.center[0], y - obstacle.center[1]) < obstacle.radius
        img[inside] = (240, 160, 60)
    trail = np.asarray(trail, float).reshape(-1, 2)
    trail = trail[np.all(np.isfinite(trail), axis=1)]
    if len(trail) > 1:   # sample each trail segment densely and set those pixels
        s = np.linspace(0, 1, 8)[:, None, None]
        pts = (trail[:-1] + s * (trail[1:] - trail[:-1])).reshape(-1, 2)
        col = np.round((pts[:, 0] + RENDER_EXTENT) * metre - 0.5).astype(int)
        row = np.round((RENDER_EXTENT - pts[:, 1]) * metre - 0.5).astype(int)
        ok = (0 <= row) & (row < size) & (0 <= col) & (col < size)
        img[row[ok], col[ok]] = (90, 140, 230)
    joints = [np.zeros(2), elbow_position(q), forward_kinematics(q)]
    for a, b in zip(joints[:-1], joints[1:]):
        img[segment_circle_clearance(a, b, p, 0.0) < LINK_RADIUS * 0.8] = (70, 70, 70)
    for j in joints:
        img[np.hypot(x - j[0], y - j[1]) < 3 / metre] = (20, 20, 20)
    img[np.hypot(x - target[0], y - target[1]) < 4 / metre] = (220, 40, 40)
    return img


# ---------------------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------------------
class Obstacle:
    """A static circle. As a pymunk sensor it detects overlap with the links but exerts no force."""

    def __init__(self, center, radius, sensor=True):
        center = np.asarray(center, float)
        if center.shape != (2,) or not np.all(np.isfinite(center)):
            raise ValueError(f"obstacle center must be two finite numbers, got {center!r}")
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"obstacle radius must be a positive number, got {radius!r}")
        self.center, self.radius, self.sensor = center, float(radius), bool(sensor)

    def __repr__(self):
        return f"Obstacle(center={self.center.tolist()}, radius={self.radius})"

    def __eq__(self, other):
        """Equal obstacles have the same centre, radius and kind (a value, as in a task)."""
        return (isinstance(other, Obstacle) and self.center.tolist() == other.center.tolist()
                and (self.radius, self.sensor) == (other.radius, other.sensor))


def _check_rows(name, v, num_envs, n=2):
    """v as a fresh (num_envs, n) array: one row per arm, or a single row (n,) for every arm."""
    v = np.asarray(v, float)
    if v.shape not in ((n,), (num_envs, n)):
        raise ValueError(f"{name} must have shape ({n},) or ({num_envs}, {n}), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return np.array(np.broadcast_to(v, (num_envs, n)))


LINK, SENSOR = 1, 2          # pymunk collision types of the links and the obstacle sensors
ARM_SPACING = 0.5            # m between neighbouring bases: more than an arm's reach, twice
_FIELDS = pymunk.batch.BodyFields
_STATE = _FIELDS.ANGLE | _FIELDS.POSITION | _FIELDS.ANGULAR_VELOCITY   # read after each step
_JOINT_TO_ANGLE = np.array([[1.0, 1.0], [0.0, 1.0]])   # (q1, q2) -> (q1, q1 + q2), link angles


class Reacher2DVec:
    """num_envs arms in one pymunk space, stepped together: a vector env in Gymnasium 1.x's
    conventions (without importing Gymnasium).

    reset(seed=None, options=None) -> (obs (n, 12), info with "distance"); options may hold
    "target", "q" and "qdot" as (n, 2) arrays (or (2,) for every arm), and "reset_mask" (n,)
    bool: only those arms are reset, the others keep their state and target (Gymnasium's
    partial reset). in_collision() gives the collision flags of a state that was set, not stepped.
    step(actions (n, 2)) -> (obs, reward, terminated, truncated, info), all arrays; info holds
    "distance" (n,) and "collision" (n,) bool. Episodes never end by themselves: there is no
    autoreset, the caller resets arms with reset_mask.

    Every arm has its own base, on a grid ARM_SPACING apart so that pymunk's broadphase never
    pairs the links of two arms, and its own obstacle sensor; all positions it reports are
    relative to its base. Per substep one pymunk.batch call reads the link velocities of every
    arm and one writes their torques, so the Python cost of a step does not grow with the
    number of arms. Collisions come from a collision handler: pymunk calls it only when a link
    starts or stops touching its arm's sensor."""

    def __init__(self, num_envs, obstacle=None, damping=DAMPING, dt=DT, substeps=SUBSTEPS,
                 seed=None, render_mode=None, render_envs=(0,)):
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode, self.render_envs = render_mode, [int(i) for i in render_envs]
        if not all(0 <= i < num_envs for i in self.render_envs) or not self.render_envs:
            raise ValueError(f"render_envs must be indices of the {num_envs} arms")
        if damping < 0 or dt <= 0 or substeps < 1:
            raise ValueError("need damping >= 0, dt > 0 and substeps >= 1")
        n = self.num_envs = int(num_envs)
        self.obstacle, self.damping = obstacle, float(damping)
        self.dt, self.substeps = float(dt), int(substeps)
        self.rng = np.random.default_rng(seed)
        self.single_observation_space = Box(np.full(OBS_DIM, -np.inf), np.full(OBS_DIM, np.inf))
        self.single_action_space = Box(-np.ones(ACT_DIM), np.ones(ACT_DIM))
        self.observation_space = Box(np.full((n, OBS_DIM), -np.inf), np.full((n, OBS_DIM), np.inf))
        self.action_space = Box(-np.ones((n, ACT_DIM)), np.ones((n, ACT_DIM)))

        cols = math.ceil(math.sqrt(n))
        self.bases = ARM_SPACING * np.stack([np.arange(n) % cols, np.arange(n) // cols], 1)
        self.space = pymunk.Space()   # zero gravity by default
        self.links = [self._add_arm(base) for base in self.bases]     # (upper, fore) per arm
        self.joints = [()] * n                                      # set by _join
        self._arm_of = {s: i for i, arm in enumerate(self.links) for b in arm for s in b.shapes}
        self.sensors = []
        if obstacle is not None:
            for i, base in enumerate(self.bases):
                sensor = pymunk.Circle(self.space.static_body, obstacle.radius,
                                       tuple(base + obstacle.center))
                sensor.sensor, sensor.collision_type = obstacle.sensor, SENSOR
                self.space.add(sensor)
                self.sensors.append(sensor)
                self._arm_of[sensor] = i
        self._touching = np.zeros(n, int)    # links touching the arm's own sensor
        self.space.on_collision(LINK, SENSOR, begin=lambda arb, space, data: self._contact(arb, 1),
                                separate=lambda arb, space, data: self._contact(arb, -1))

        # pymunk.batch lists the bodies in the space's own order (with the static body among
        # them once it holds a shape): find each link's record by its id.
        ids = pymunk.batch.Buffer()
        pymunk.batch.get_space_bodies(self.space, _FIELDS.BODY_ID, ids)
        record = {int(i): r for r, i in enumerate(np.frombuffer(ids.int_buf(), np.uintp))}
        self._rows = np.array([[record[b.id] for b in arm] for arm in self.links])   # (n, 2)
        self._torque = np.zeros(len(record))
        self._torque_buf = pymunk.batch.Buffer()
        self._torque_buf.set_float_buf(self._torque)    # a view: write _torque, then set
        self._omega_buf, self._state_buf = pymunk.batch.Buffer(), pymunk.batch.Buffer()
        layout = pymunk.batch.get_body_layout(_STATE)
        self._cols = [layout[f][0] for f in (_FIELDS.ANGLE, _FIELDS.ANGULAR_VELOCITY,
                                              _FIELDS.POSITION)]
        self._stride = layout.float_stride
        self._target = np.zeros((n, 2))
        self._trig = np.zeros((n, 2, 3))    # cos, sin of (q1, q2, forearm angle)
        self._trail = np.full((n, TRAIL, 2), np.nan)     # kept only with a render_mode
        self.set_state(HOME_Q, (0.0, 0.0))

    def _add_arm(self, base):
        no_self_collision = pymunk.ShapeFilter(group=1)
        links = []
        for length in (L1, L2):
            moment = pymunk.moment_for_segment(LINK_MASS, (-length / 2, 0), (length / 2, 0),
                                               LINK_RADIUS)
            body = pymunk.Body(LINK_MASS, moment + ARMATURE)   # see "torques" below
            body.center_of_gravity = (length / 2, 0)     # body origin = the proximal joint
            shape = pymunk.Segment(body, (0, 0), (length, 0), LINK_RADIUS)
            shape.filter, shape.collision_type = no_self_collision, LINK
            self.space.add(body, shape)
            links.append(body)
        return tuple(links)

    def _join(self, mask):
        """Give the arms of mask new pivot joints. pymunk warm-starts each joint with the
        impulse it accumulated in the last step, so a reset arm needs new ones to match a fresh
        env bit for bit; and since removing a joint reorders pymunk's list of them (which sets
        the solver's order within an arm), every joint is removed and added back in arm order."""
        for i in np.flatnonzero(mask):
            upper, fore = self.links[i]
            joints = (pymunk.PivotJoint(self.space.static_body, upper, tuple(self.bases[i]),
                                        (0, 0)),
                      pymunk.PivotJoint(upper, fore, (L1, 0), (0, 0)))
            joints += (pymunk.RotaryLimitJoint(upper, fore, -JOINT2_RANGE, JOINT2_RANGE),)
            for joint in joints:
                # Correct all of a joint's positional error within each substep. pymunk's
                # default lets ~0.6 % through per substep, and the links drift apart by cm.
                joint.error_bias = 0.0
            self.joints[i] = joints
        if self.space.constraints:
            self.space.remove(*self.space.constraints)
        self.space.add(*(joint for pair in self.joints for joint in pair))

    def _contact(self, arbiter, change):
        """Count a link starting (+1) or stopping (-1) to touch its own arm's sensor."""
        link, sensor = arbiter.shapes
        if self._arm_of[link] == self._arm_of[sensor]:
            self._touching[self._arm_of[link]] += change

    # -- torques -------------------------------------------------------------------------
    # MuJoCo's armature is a rotor inertia on each joint angle q, but pymunk holds inertia per
    # body, on the links' absolute angles theta = (q1, q1 + q2). So each link's moment carries
    # the armature, and each link gets, against the static base, the torque that drives its
    # absolute angle as the motors drive the joints:
    #     tau_link = GEAR (a1, a1 + a2) - DAMPING theta_dot,
    # then theta_dd = GEAR (a1, a1 + a2) - DAMPING theta_dot (per unit armature), and
    # q2_dd = theta2_dd - theta1_dd = GEAR a2 - DAMPING q2_dot: each joint a damped rotor, as in
    # Reacher, up to the links' own inertia (joint torques between the links would couple them).
    # The damping is applied here and not by pymunk: its DampedRotarySpring damps with the links'
    # own inertias only, ignoring the joints, and under-damps by ~15 % at these step sizes.
    def _substeps(self, a, h):
        tau = GEAR * np.minimum(np.maximum(a, -1.0), 1.0)   # np.clip's numbers, faster
        drive = tau @ _JOINT_TO_ANGLE                       # GEAR (a1, a1 + a2), held
        for _ in range(self.substeps):   # pymunk clears body torques after every step
            self._omega_buf.clear()
            pymunk.batch.get_space_bodies(self.space, _FIELDS.ANGULAR_VELOCITY, self._omega_buf)
            omega = np.frombuffer(self._omega_buf.float_buf(), float)[self._rows]
            self._torque[self._rows] = drive - self.damping * omega
            pymunk.batch.set_space_bodies(self.space, _FIELDS.TORQUE, self._torque_buf)
            self.space.step(h)

    # -- state ---------------------------------------------------------------------------
    def _read_state(self):
        """Joint angles and velocities and the fingertip of every arm, in one batch call, as
        rows of (q1, q2, forearm angle, qdot1, qdot2, elbow x, elbow y): joint values are link
        2's minus link 1's. The cosines and sines of the three angles are taken once, for the
        tip and the observation."""
        self._state_buf.clear()
        pymunk.batch.get_space_bodies(self.space, _STATE, self._state_buf)
        bodies = np.frombuffer(self._state_buf.float_buf(), float).reshape(-1, self._stride)
        angle, omega, pos = self._cols
        (a1, a2), (w1, w2) = bodies[self._rows, angle].T, bodies[self._rows, omega].T
        elbow = bodies[self._rows[:, 1], pos:pos + 2]
        rec = np.column_stack([a1, a2 - a1, a2, w1, w2 - w1, elbow])
        self._q, self._qdot = rec[:, 0:2], rec[:, 3:5]
        np.cos(rec[:, 0:3], out=self._trig[:, 0])
        np.sin(rec[:, 0:3], out=self._trig[:, 1])
        self._tip = (rec[:, 5:7] - self.bases) + L2 * self._trig[:, :, 2]   # along the forearm

    q = property(lambda self: self._q.copy())
    qdot = property(lambda self: self._qdot.copy())
    fingertip = property(lambda self: self._tip.copy())

    @property
    def target(self):
        return self._target.copy()

    @target.setter
    def target(self, p):    # a moving target (circle tracking) is moved between steps
        self._target = _check_rows("target", p, self.num_envs)

    def _mask(self, mask):
        if mask is None:
            return np.ones(self.num_envs, bool)
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != bool:
            raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},), "
                             f"got {mask.dtype} {mask.shape}")
        return mask

    def set_state(self, q, qdot, mask=None):
        """Place the arms in mask (default: all) at joint angles q with joint velocities qdot
        ((n, 2) or (2,)), body by body: this runs once per episode, not per step."""
        n, mask = self.num_envs, self._mask(mask)
        q, qdot = _check_rows("q", q, n), _check_rows("qdot", qdot, n)
        angle = np.stack([q[:, 0], q[:, 0] + q[:, 1]], 1)           # link angles (n, 2)
        omega = np.stack([qdot[:, 0], qdot[:, 0] + qdot[:, 1]], 1)
        heading = np.stack([np.cos(angle), np.sin(angle)], -1)      # (n, 2 links, 2)
        normal = np.stack([-heading[..., 1], heading[..., 0]], -1)   # heading turned by 90 deg
        elbow, elbow_v = L1 * heading[:, 0], L1 * omega[:, :1] * normal[:, 0]
        origin = np.stack([np.zeros((n, 2)), elbow], 1) + self.bases[:, None]
        half = np.array([L1, L2])[:, None] / 2                       # origin -> COG
        v = np.stack([np.zeros((n, 2)), elbow_v], 1) + omega[..., None] * (half * normal)
        self._join(mask)
        for i in np.flatnonzero(mask):
            for body, a, p, w, vel in zip(self.links[i], angle[i], origin[i], omega[i], v[i]):
                body.angle, body.position = float(a), tuple(p)    # the angle first: position
                body.angular_velocity, body.velocity = float(w), tuple(vel)  # sets the COG
                self.space.reindex_shapes_for_body(body)
        self._read_state()
        self._trail[mask] = np.nan
        self._trail[mask, -1] = self._tip[mask]

    def in_collision(self):
        """(n,) bool: does a link overlap its arm's obstacle now? By pymunk's own shape query,
        one per arm (step() reports the same from its collision handler, at no extra cost)."""
        return np.array([any(self._arm_of.get(hit.shape) == i for hit in
                             self.space.shape_query(sensor))
                         for i, sensor in enumerate(self.sensors)] or [False] * self.num_envs)

    def _obs(self):
        cos, sin = self._trig[:, 0, :2], self._trig[:, 1, :2]
        return np.concatenate([cos, sin, self._q, self._qdot, self._target, self._tip], 1)

    def _distance(self):    # np.linalg.norm(tip - target, axis=1), without its overhead
        d = self._tip - self._target
        return np.sqrt(np.add.reduce(d * d, axis=1))

    # -- Gymnasium vector-env API --------------------------------------------------------
    def reset(self, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        options = options or {}
        mask = self._mask(options.get("reset_mask"))
        if "target" in options:
            self._target[mask] = _check_rows("target", options["target"], self.num_envs)[mask]
        else:   # uniform over the area of the annulus 5-20 cm around the base
            self._target[mask] = random_targets(int(mask.sum()), self.rng)
        self.set_state(options.get("q", HOME_Q), options.get("qdot", (0.0, 0.0)), mask)
        return self._obs(), {"distance": self._distance()}

    def step(self, actions):
        a = np.asarray(actions, float)
        if a.shape != (self.num_envs, ACT_DIM):
            raise ValueError(f"actions must have shape ({self.num_envs}, {ACT_DIM}), "
                             f"got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"actions must be finite, got {a.tolist()}")
        self._substeps(a, self.dt / self.substeps)
        self._read_state()
        if self.render_mode is not None:
            self._trail = np.concatenate([self._trail[:, 1:], self._tip[:, None]], axis=1)
        distance = self._distance()
        no = np.zeros(self.num_envs, bool)
        return self._obs(), -distance, no, no.copy(), {"distance": distance,
                                                       "collision": self._touching > 0}

    def render(self):
        """Gymnasium's render(): None without a render_mode; with "rgb_array", the arms of
        render_envs side by side, a (RENDER_SIZE, RENDER_SIZE * len(render_envs), 3) uint8 image."""
        if self.render_mode is None:
            return None
        return np.hstack([render_frame(self._q[i], self._target[i], self._trail[i], self.obstacle)
                          for i in self.render_envs])


# ---------------------------------------------------------------------------------------
# PD controller and demonstrations
# ---------------------------------------------------------------------------------------
# PD gains, in action units per rad and per rad/s (chosen with experiments/studies/pd_gains.py:
# no action at the bound, reaches in 12-34 steps, every obstacle demonstration collision-free).
KP, KD = 3.0, 0.25
REF_SPEED = 6.0             # rad/s at which the PD set-point moves along its joint-space path
CLEARANCE = 0.015           # m kept between the links and the obstacle when planning


def pd_action(q, qdot, q_ref):
    """Joint-space PD toward q_ref, clipped to the action range: a = KP (q_ref - q) - KD qdot."""
    return np.clip(KP * (np.asarray(q_ref) - q) - KD * np.asarray(qdot), -1.0, 1.0)


def _segment_is_free(qa, qb, obstacle, n=40):
    """True if the straight joint-space segment qa-qb keeps CLEARANCE from the obstacle (or half
    the clearance the end point itself has, for goals that lie closer than CLEARANCE)."""
    need = min(CLEARANCE, 0.5 * float(obstacle_clearance(qb, obstacle)))
    s = np.linspace(0.0, 1.0, n)[:, None]
    return bool(np.all(obstacle_clearance(qa + s * (qb - qa), obstacle) > need))


def plan_path(q0, q_goal, obstacle=None):
    """Joint-space waypoints from q0 to q_goal that keep clear of the obstacle.

    q_goal's q1 is first shifted by a multiple of 2 pi to lie within pi of q0's (the short way
    round). The straight joint-space segment is used when it is free; otherwise the shortest
    path through one via-point on a grid, then through two (fold the elbow, swing, unfold)."""
    q0, goal = np.asarray(q0, float), np.array(q_goal, float)
    goal[0] = q0[0] + (goal[0] - q0[0] + np.pi) % (2 * np.pi) - np.pi
    if obstacle is None:
        return [goal]
    if obstacle_clearance(goal, obstacle) <= 0:
        raise ValueError(f"no collision-free path for the PD controller: the arm resting at "
                         f"q={goal.tolist()} crosses the obstacle")
    if _segment_is_free(q0, goal, obstacle):
        return [goal]
    # One via-point: check the two segments of every grid candidate at once.
    g1, g2 = np.meshgrid(q0[0] + np.linspace(-np.pi, np.pi, 73), np.linspace(0.05, 3.05, 31))
    via = np.stack([g1.ravel(), g2.ravel()], axis=1)
    via = via[obstacle_clearance(via, obstacle) > CLEARANCE]
    s = np.linspace(0.0, 1.0, 40)[:, None, None]
    free = (np.all(obstacle_clearance(q0 + s * (via - q0), obstacle) > CLEARANCE, axis=0)
            & np.all(obstacle_clearance(via + s * (goal - via), obstacle)
                     > min(CLEARANCE, 0.5 * float(obstacle_clearance(goal, obstacle))), axis=0))
    if free.any():
        cost = np.linalg.norm(via - q0, axis=1) + np.linalg.norm(via - goal, axis=1)
        return [via[free][np.argmin(cost[free])], goal]
    for q2 in np.linspace(3.0, 0.3, 10):     # fold to q2, swing q1 across, unfold
        a, b = np.array([q0[0], q2]), np.array([goal[0], q2])
        if all(_segment_is_free(u, v, obstacle) for u, v in ((q0, a), (a, b), (b, goal))):
            return [a, b, goal]
    raise ValueError(f"no collision-free path for the PD controller around the obstacle to "
                     f"q={goal.tolist()}")


def reference_trajectory(q0, waypoints, steps, speed=REF_SPEED, dt=DT):
    """The PD set-point at each control step: it moves along the waypoints at `speed` rad/s."""
    points = np.vstack([q0, *waypoints])
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.minimum(speed * dt * np.arange(1, steps + 1), arc[-1])
    return np.stack([np.interp(s, arc, points[:, j]) for j in range(2)], axis=1)


def collect_demonstrations(targets, steps, obstacle=None, q0=None, arms=None):
    """Run the PD controller to each target; return the paper's data set D (Section 4.3).

    targets: (n, 2) fixed targets, reached along a planned via-point path, or (n, steps, 2)
    moving ones, tracked through their inverse kinematics at every step. One dict per episode:
    context (T, 2) = target, trajectory (T, 4) = [tip_x, tip_y, u1, u2] (u the action),
    feedback (T, 4) = [q1, q2, qdot1, qdot2], collisions (T,) bool, reference (T, 2) the PD
    set-point, q (T + 1, 2) the joint angles from start to end. Row t holds the feedback the
    controller saw, the action it took at step t and the fingertip that action produced.
    q0: the start pose (default HOME_Q, read at the call, as the arms' reset reads it).
    arms: a callable (n, obstacle) -> the vector arm (default Reacher2DVec; any class with its
    q, qdot, fingertip, target, reset and step, such as a MuJoCo arm)."""
    targets = np.atleast_2d(np.asarray(targets, float))     # one target: (2,) -> (1, 2)
    moving = targets.ndim == 3
    if (targets.shape[-1] != 2 or len(targets) == 0 or targets.ndim > 3
            or (moving and targets.shape[1] != steps)):
        raise ValueError(f"targets must have shape (n, 2) or (n, {steps}, 2) with n >= 1, "
                         f"got {targets.shape}")
    n = len(targets)
    env = (arms or Reacher2DVec)(n, obstacle)
    context = targets if moving else np.repeat(targets[:, None], steps, axis=1)   # (n, T, 2)
    env.reset(options={"target": context[:, 0], "q": HOME_Q if q0 is None else q0})
    if moving:
        q_ref = inverse_kinematics(context)
    else:   # a planned path per target, then every arm steps together
        q_ref = []
        for i, (q, g) in enumerate(zip(env.q, targets)):
            try:
                path = plan_path(q, inverse_kinematics(g), obstacle)
            except ValueError as e:     # the target named as the caller gave it, not by its q
                raise ValueError(f"goal {i} at ({g[0]:.4g}, {g[1]:.4g}) m: {e}") from None
            q_ref.append(reference_trajectory(q, path, steps, REF_SPEED))
        q_ref = np.stack(q_ref)
    fb, traj, hit = np.zeros((n, steps, 4)), np.zeros((n, steps, 4)), np.zeros((n, steps), bool)
    for t in range(steps):
        env.target = context[:, t]
        fb[:, t] = np.hstack([env.q, env.qdot])
        u = pd_action(env.q, env.qdot, q_ref[:, t])
        _, _, _, _, info = env.step(u)
        traj[:, t] = np.hstack([env.fingertip, u])
        hit[:, t] = info["collision"]
    q = np.concatenate([fb[:, :, :2], env.q[:, None]], axis=1)    # the joint path, T + 1 rows
    return [{"context": context[i].copy(), "trajectory": traj[i], "feedback": fb[i],
             "collisions": hit[i], "reference": q_ref[i], "q": q[i]} for i in range(n)]


# ---------------------------------------------------------------------------------------
# Drawing
# ---------------------------------------------------------------------------------------
def draw(ax, q=None, target=None, obstacle=None, path=None, color="C0", label=None):
    """Draw the arm at q, the target (x), the obstacle and a fingertip path on a matplotlib axis."""
    import matplotlib.patches as patches
    if obstacle is not None:
        ax.add_patch(patches.Circle(obstacle.center, obstacle.radius, color="orange", alpha=0.6))
    if path is not None:
        path = np.asarray(path)
        ax.plot(path[:, 0], path[:, 1], "-", color=color, lw=1.2, label=label)
    if q is not None:
        pts = np.vstack([[0, 0], elbow_position(q), forward_kinematics(q)])
        ax.plot(pts[:, 0], pts[:, 1], "-o", color="0.3", lw=4, ms=4, solid_capstyle="round")
    if target is not None:
        ax.plot(*target, "x", color=color, ms=8, mew=2)
    ax.plot(0, 0, "ks", ms=6)
    ax.set(aspect="equal", xlim=(-0.23, 0.23), ylim=(-0.23, 0.23))
    return ax


def random_targets(n, rng, r_min=0.05, r_max=0.20):
    """n targets uniform over the area of an annulus around the base (reset()'s default)."""
    r = np.sqrt(rng.uniform(r_min ** 2, r_max ** 2, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
