"""A planar 2-link arm with the geometry of Gymnasium's Reacher, simulated with pymunk.

Single file, imports only numpy and pymunk (matplotlib only inside `draw`), so it can be
copied alone into another project.

Conventions
-----------
* Joint angles q = (q1, q2): q1 is the angle of link 1 from the +x axis, q2 the angle of
  link 2 relative to link 1. Both are counter-clockwise positive, so a positive torque on a
  joint turns it counter-clockwise. The "elbow" solution used by the controller has q2 > 0.
* Links: link 1 is 0.1 m long, the fingertip sits 0.11 m past the elbow. Each link is a
  capsule of radius 1 cm and mass 0.036 kg (Reacher's capsules at density 1000 kg/m^3),
  a uniform rod about its centre. There is no gravity and the links do not collide.
* Action a in [-1, 1]^2 -> joint torques tau = GEAR * a (N m). Joint damping is viscous,
  tau_d = -DAMPING * qdot per joint. Reacher's bare link inertias are tiny (~1e-3 kg m^2),
  so GEAR and DAMPING are chosen so that a PD reach takes 10-35 control steps of 20 ms.
* Observation (12 numbers, the DARC paper's stage-2 state):
  [cos q1, cos q2, sin q1, sin q2, q1, q2, qdot1, qdot2, target_x, target_y, tip_x, tip_y]
* Reward: minus the fingertip-target distance (tasks shape their own rewards).
"""
import math
import time

import numpy as np
import pymunk

L1, L2 = 0.10, 0.11          # link lengths (m); L2 is elbow -> fingertip
LINK_RADIUS = 0.01           # capsule radius (m), used for collisions
LINK_MASS = 0.036            # kg per link
GEAR = 0.06                  # N m of joint torque per unit action
DAMPING = 0.01               # N m s / rad viscous joint damping
DT = 0.02                    # control period (s), 50 Hz
SUBSTEPS = 10                # pymunk steps per control step: < 1 mm from an RK4 reference
HOME_Q = (-np.pi / 2, np.pi / 2)  # default initial joint angles (rad): tip at (0.11, -0.10)
OBS_DIM, ACT_DIM = 12, 2


class Box:
    """A minimal stand-in for gymnasium.spaces.Box: shape, low, high."""

    def __init__(self, low, high):
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.shape = self.low.shape

    def sample(self, rng):
        return rng.uniform(self.low, self.high)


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
        raise ValueError(f"target {p.tolist()} is unreachable: its distance from the base "
                         f"must lie in [{abs(L1 - L2):.3f}, {L1 + L2:.3f}] m")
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


def _check_vector(name, v, n=2):
    v = np.asarray(v, float)
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return v


class Reacher2D:
    """The arm as a Gymnasium-style environment (without importing Gymnasium).

    reset(seed=None, options=None) -> (obs, info); options may hold "target", "q", "qdot".
    step(action) -> (obs, reward, terminated, truncated, info); info has "distance" and
    "collision". Episodes never terminate; they are truncated after max_episode_steps.
    """

    def __init__(self, obstacle=None, damping=DAMPING, dt=DT, substeps=SUBSTEPS,
                 max_episode_steps=None, seed=None):
        if damping < 0 or dt <= 0 or substeps < 1:
            raise ValueError("need damping >= 0, dt > 0 and substeps >= 1")
        self.obstacle, self.dt, self.substeps = obstacle, float(dt), int(substeps)
        self.damping = float(damping)
        self.max_episode_steps = max_episode_steps
        self.rng = np.random.default_rng(seed)
        self.observation_space = Box(np.full(OBS_DIM, -np.inf), np.full(OBS_DIM, np.inf))
        self.action_space = Box(-np.ones(ACT_DIM), np.ones(ACT_DIM))

        self.space = pymunk.Space()   # zero gravity by default
        no_self_collision = pymunk.ShapeFilter(group=1)
        self.links, self.link_shapes = [], []
        for length in (L1, L2):
            moment = pymunk.moment_for_segment(LINK_MASS, (-length / 2, 0), (length / 2, 0),
                                               LINK_RADIUS)
            body = pymunk.Body(LINK_MASS, moment)
            body.center_of_gravity = (length / 2, 0)     # body origin = the proximal joint
            shape = pymunk.Segment(body, (0, 0), (length, 0), LINK_RADIUS)
            shape.filter = no_self_collision
            self.space.add(body, shape)
            self.links.append(body)
            self.link_shapes.append(shape)
        upper, fore = self.links
        fixed = self.space.static_body
        for joint in (pymunk.PivotJoint(fixed, upper, (0, 0), (0, 0)),
                      pymunk.PivotJoint(upper, fore, (L1, 0), (0, 0))):
            # Correct all of a joint's positional error within each substep. pymunk's default
            # lets ~0.6 % through per substep, and the links drift apart by centimetres.
            joint.error_bias = 0.0
            self.space.add(joint)
        self.obstacle_shape = None
        if obstacle is not None:
            self.obstacle_shape = pymunk.Circle(fixed, obstacle.radius, tuple(obstacle.center))
            self.obstacle_shape.sensor = obstacle.sensor
            self.space.add(self.obstacle_shape)
        self._target = np.zeros(2)
        self.steps = 0
        self.set_state(HOME_Q, (0.0, 0.0))

    # -- state ---------------------------------------------------------------------------
    @property
    def q(self):
        a1, a2 = self.links[0].angle, self.links[1].angle
        return np.array([a1, a2 - a1])

    @property
    def qdot(self):
        w1, w2 = self.links[0].angular_velocity, self.links[1].angular_velocity
        return np.array([w1, w2 - w1])

    @property
    def fingertip(self):
        return np.array(self.links[1].local_to_world((L2, 0)))

    @property
    def target(self):
        return self._target.copy()

    @target.setter
    def target(self, p):    # a moving target (circle tracking) is moved between steps
        self._target = _check_vector("target", p)

    def set_state(self, q, qdot):
        """Place the bodies at joint angles q with joint velocities qdot (velocities at the COGs)."""
        q, qdot = _check_vector("q", q), _check_vector("qdot", qdot)
        th = np.array([q[0], q[0] + q[1]])
        w = np.array([qdot[0], qdot[0] + qdot[1]])
        elbow = L1 * np.array([np.cos(th[0]), np.sin(th[0])])
        elbow_v = L1 * w[0] * np.array([-np.sin(th[0]), np.cos(th[0])])
        for body, origin, v0, angle, omega, length in zip(
                self.links, (np.zeros(2), elbow), (np.zeros(2), elbow_v), th, w, (L1, L2)):
            body.angle, body.position = float(angle), tuple(origin)
            r = length / 2 * np.array([np.cos(angle), np.sin(angle)])     # origin -> COG
            body.angular_velocity = float(omega)
            body.velocity = tuple(v0 + omega * np.array([-r[1], r[0]]))
        self.space.reindex_shapes_for_body(self.links[0])
        self.space.reindex_shapes_for_body(self.links[1])

    def in_collision(self):
        """True if a link overlaps the obstacle, by pymunk's own shape query."""
        if self.obstacle_shape is None:
            return False
        return len(self.space.shape_query(self.obstacle_shape)) > 0

    def _obs(self):
        q, qd = self.q, self.qdot
        return np.concatenate([np.cos(q), np.sin(q), q, qd, self._target, self.fingertip])

    def _info(self):
        return {"distance": float(np.linalg.norm(self.fingertip - self._target)),
                "collision": self.in_collision()}

    # -- Gymnasium API -------------------------------------------------------------------
    def reset(self, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        options = options or {}
        if "target" in options:
            target = _check_vector("target", options["target"])
        else:   # uniform over the area of the annulus 5-20 cm around the base
            r = np.sqrt(self.rng.uniform(0.05 ** 2, 0.20 ** 2))
            phi = self.rng.uniform(-np.pi, np.pi)
            target = r * np.array([np.cos(phi), np.sin(phi)])
        self._target = target
        self.set_state(options.get("q", HOME_Q), options.get("qdot", (0.0, 0.0)))
        self.steps = 0
        return self._obs(), self._info()

    def step(self, action):
        a = np.asarray(action, float)
        if a.shape != (ACT_DIM,):
            raise ValueError(f"action must have shape ({ACT_DIM},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        tau1, tau2 = GEAR * np.clip(a, -1.0, 1.0)
        tau1, tau2 = float(tau1), float(tau2)
        upper, fore = self.links
        h = self.dt / self.substeps
        c = self.damping
        for _ in range(self.substeps):
            # pymunk clears body torques after every step, so apply them every substep. A joint
            # torque acts equally and oppositely on the two bodies it joins (the base is static).
            # Damping is applied here too: pymunk's DampedRotarySpring damps with the links' own
            # inertias only, ignoring the joints, and under-damps by ~15 % at these step sizes.
            w1, w2 = upper.angular_velocity, fore.angular_velocity
            j1, j2 = tau1 - c * w1, tau2 - c * (w2 - w1)
            upper.torque = j1 - j2
            fore.torque = j2
            self.space.step(h)
        self.steps += 1
        obs, info = self._obs(), self._info()
        truncated = self.max_episode_steps is not None and self.steps >= self.max_episode_steps
        return obs, -info["distance"], False, truncated, info


# ---------------------------------------------------------------------------------------
# PD controller and demonstrations
# ---------------------------------------------------------------------------------------
KP, KD = 4.0, 0.1           # PD gains in action units per rad and per rad/s
# Speed (rad/s) at which the PD set-point moves along its joint-space path; with an obstacle it
# moves slower so that the arm stays close to the planned, collision-free path.
REF_SPEED, REF_SPEED_OBSTACLE = 6.0, 3.0
CLEARANCE = 0.015           # m kept between the links and the obstacle when planning


def pd_action(q, qdot, q_ref, kp=KP, kd=KD):
    """Joint-space PD toward q_ref, clipped to the action range: a = kp (q_ref - q) - kd qdot."""
    return np.clip(kp * (np.asarray(q_ref) - q) - kd * np.asarray(qdot), -1.0, 1.0)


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
        raise ValueError(f"the goal q={goal.tolist()} puts the arm inside the obstacle")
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
    raise ValueError(f"no collision-free path found to q={goal.tolist()}")


def reference_trajectory(q0, waypoints, steps, speed=REF_SPEED, dt=DT):
    """The PD set-point at each control step: it moves along the waypoints at `speed` rad/s."""
    points = np.vstack([q0, *waypoints])
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.minimum(speed * dt * np.arange(1, steps + 1), arc[-1])
    return np.stack([np.interp(s, arc, points[:, j]) for j in range(2)], axis=1)


def collect_demonstrations(targets, steps, obstacle=None, seed=0, q0=HOME_Q):
    """Run the PD controller to each target; return the paper's data set D (Section 4.3).

    targets: (n, 2) fixed targets, reached along a planned via-point path, or (n, steps, 2)
    moving ones, tracked through their inverse kinematics at every step.
    One dict per episode with arrays context (T, 2) = target, trajectory (T, 4) =
    [tip_x, tip_y, u1, u2] (u the action in [-1, 1]), feedback (T, 4) = [q1, q2, qdot1, qdot2],
    plus collisions (T,) bool and reference (T, 2), the PD set-point. Row t holds the feedback
    the controller saw and the action it took at step t, and the fingertip that action produced."""
    targets = np.asarray(targets, float)
    if targets.ndim == 1:
        targets = targets[None]
    moving = targets.ndim == 3
    if (targets.shape[-1] != 2 or len(targets) == 0 or targets.ndim > 3
            or (moving and targets.shape[1] != steps)):
        raise ValueError(f"targets must have shape (n, 2) or (n, {steps}, 2) with n >= 1, "
                         f"got {targets.shape}")
    env = Reacher2D(obstacle=obstacle, seed=seed)
    demos = []
    for target in targets:
        context = target if moving else np.tile(target, (steps, 1))
        env.reset(options={"target": context[0], "q": q0})
        if moving:
            q_ref = inverse_kinematics(context)
        else:
            path = plan_path(env.q, inverse_kinematics(target), obstacle)
            q_ref = reference_trajectory(env.q, path, steps,
                                         REF_SPEED if obstacle is None else REF_SPEED_OBSTACLE)
        fb, traj, hit = np.zeros((steps, 4)), np.zeros((steps, 4)), np.zeros(steps, bool)
        for t in range(steps):
            env.target = context[t]
            fb[t] = np.concatenate([env.q, env.qdot])
            u = pd_action(env.q, env.qdot, q_ref[t])
            _, _, _, _, info = env.step(u)
            traj[t] = np.concatenate([env.fingertip, u])
            hit[t] = info["collision"]
        demos.append({"context": context.copy(), "trajectory": traj,
                      "feedback": fb, "collisions": hit, "reference": q_ref})
    return demos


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
    ax.set_aspect("equal")
    ax.set_xlim(-0.23, 0.23)
    ax.set_ylim(-0.23, 0.23)
    return ax


def random_targets(n, rng, r_min=0.05, r_max=0.20):
    """n targets uniform over the area of an annulus around the base."""
    r = np.sqrt(rng.uniform(r_min ** 2, r_max ** 2, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


if __name__ == "__main__":
    env, rng = Reacher2D(seed=0), np.random.default_rng(0)
    env.reset(seed=0)
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(2000):
            env.step(rng.uniform(-1, 1, 2))
        runs.append((time.perf_counter() - t0) / 2000)
    print(f"Reacher2D.step: {1 / np.median(runs):,.0f} control steps/s "
          f"({np.median(runs) * 1e6:.0f} us per step, {SUBSTEPS} pymunk substeps)")
    targets = random_targets(200, rng, 0.02, 0.20)
    demos = collect_demonstrations(targets, 50)
    err = np.array([np.linalg.norm(d["trajectory"][-1, :2] - t) for d, t in zip(demos, targets)])
    print(f"PD controller: {np.sum(err < 0.01)}/200 random targets (2-20 cm) within 1 cm "
          f"after 50 steps; median final error {np.median(err) * 1000:.2f} mm")
