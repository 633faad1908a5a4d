"""Tests for darc-numpy: `python test_darc.py` (about 45 s on a 2-core AMD EPYC); `python
test_darc.py --slow` adds the end-to-end runs (the command line, both protocols, the notebook,
the committed reaching run repeated bit for bit; 8-11 min in all). `pytest test_darc.py` works
too (DARC_SLOW_TESTS=1 for the slow ones). The tests follow the code's layers, a section each:
the arm, the learner, the CESN and the tasks, TaskEnv and training, the runner, the documents."""
import os

# One BLAS thread: the tests' matrices are small, and a thread per core in every process
# (pytest's, the workers', the notebook's kernel) fights over the cores.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import inspect
import json  # noqa: E402  (after the BLAS threads)
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import darc  # noqa: E402
import ppo_numpy as ppo  # noqa: E402
import reacher2d as r2d  # noqa: E402
from experiments.runner import figures, reproduce  # noqa: E402
from experiments.runner.protocols import PROTOCOLS, QUICK  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
slow = pytest.mark.skipif(os.environ.get("DARC_SLOW_TESTS") != "1",
                          reason="end-to-end: `python test_darc.py --slow`")
# Where the pins select the same code on every machine (x86-64 with AVX2), runs repeat the
# committed numbers bit for bit.
PINS_APPLY = reproduce.X86 and "X86_V3" in reproduce.numeric_environment()["simd"]
# The obstacle layout of the obstacle task: it lies across the direct path from the home pose
# to many targets in the upper half of the workspace.
OBSTACLE = r2d.Obstacle((0.15, 0.05), 0.02)


# ---------------------------------------------------------------------------------------
# The arm: reacher2d.py (physics, kinematics, the PD controller, the vector env)
# ---------------------------------------------------------------------------------------
def rk4_reference(env, q0, qdot0, actions, fine=200):
    """Integrate the analytic 2-link equations of motion M(q) qdd + C(q, qd) = Q with a fine
    RK4, using the masses, inertias (armature included) and damping of env's (one) arm and
    reacher2d's GEAR. Each link gets the torque (gear a1 - c w1, gear (a1 + a2) - c w2) against
    the base, w = J qd the links' absolute angular velocities, J = [[1, 0], [1, 1]], so the
    generalised force is Q = J^T (link torques)."""
    b1, b2 = env.links[0]
    m1, m2, i1, i2 = b1.mass, b2.mass, b1.moment, b2.moment
    lc1, lc2, l1 = b1.center_of_gravity.x, b2.center_of_gravity.x, r2d.L1
    damping, jac = env.damping, np.array([[1.0, 0.0], [1.0, 1.0]])
    force = lambda a, qd: jac.T @ (r2d.GEAR * (jac @ a) - damping * (jac @ qd))

    def f(s, a):
        q2, qd1, qd2 = s[1], s[2], s[3]
        m11 = i1 + i2 + m1 * lc1 ** 2 + m2 * (l1 ** 2 + lc2 ** 2 + 2 * l1 * lc2 * np.cos(q2))
        m12 = i2 + m2 * (lc2 ** 2 + l1 * lc2 * np.cos(q2))
        m22 = i2 + m2 * lc2 ** 2
        h = m2 * l1 * lc2 * np.sin(q2)
        coriolis = np.array([-h * (2 * qd1 * qd2 + qd2 ** 2), h * qd1 ** 2])
        qdd = np.linalg.solve([[m11, m12], [m12, m22]], force(a, s[2:]) - coriolis)
        return np.concatenate([s[2:], qdd])

    s, h, tips = np.concatenate([q0, qdot0]), env.dt / fine, []
    for a in actions:
        a = np.clip(a, -1, 1)
        for _ in range(fine):
            k1 = f(s, a)
            k2 = f(s + h / 2 * k1, a)
            k3 = f(s + h / 2 * k2, a)
            k4 = f(s + h * k3, a)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        tips.append(r2d.forward_kinematics(s[:2]))
    return np.array(tips)


def test_pymunk_matches_analytic_equations_of_motion():
    target = (-0.05, 0.15)
    actions = r2d.collect_demonstrations([target], 50)[0]["trajectory"][:, 2:]
    env = r2d.Reacher2DVec(1)
    env.reset(options={"target": target})
    tips = np.array([env.step(a[None])[0][0, 10:] for a in actions])
    ref = rk4_reference(env, np.array(r2d.HOME_Q), np.zeros(2), actions)
    assert np.max(np.linalg.norm(tips - ref, axis=1)) < 0.005


def _energy_and_momentum(env):
    ke, lz = 0.0, 0.0
    for b in env.links[0]:
        p, v = b.local_to_world(b.center_of_gravity), b.velocity
        ke += 0.5 * b.mass * v.dot(v) + 0.5 * b.moment * b.angular_velocity ** 2
        lz += b.mass * (p.x * v.y - p.y * v.x) + b.moment * b.angular_velocity
    return ke, lz


def test_energy_and_momentum_conserved_without_damping_or_torque():
    env = r2d.Reacher2DVec(1, damping=0.0)
    env.reset(options={"q": (0.3, 1.2), "qdot": (2.0, -1.0)})    # joint 2 stays off its limit
    ke0, l0 = _energy_and_momentum(env)
    for _ in range(100):
        env.step(np.zeros((1, 2)))
    ke, lz = _energy_and_momentum(env)
    assert abs(ke - ke0) / ke0 < 0.01
    assert abs(lz - l0) / abs(l0) < 0.01


def test_joint_constraints_hold_and_long_runs_stay_finite():
    # 5 arms in one space (cheaper per arm than one alone), 2 minutes each: 10 minutes in all.
    env, rng = r2d.Reacher2DVec(5, seed=0), np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(1000):
        env.step(rng.uniform(-1, 1, (5, 2)))
    assert np.linalg.norm(env.fingertip - r2d.forward_kinematics(env.q), axis=1).max() < 0.001
    actions = rng.uniform(-1, 1, (5_000, 5, 2))
    top = 0.0
    for a in actions:
        obs = env.step(a)[0]
        top = max(top, np.abs(obs[:, 6:8]).max())
    # No blow-up: a damped joint's speed stays under gear / damping, the full torque's terminal
    # speed (200 rad/s; random torques reach about 50).
    assert np.all(np.isfinite(obs)) and top < r2d.GEAR / env.damping
    assert np.linalg.norm(env.fingertip - r2d.forward_kinematics(env.q), axis=1).max() < 0.001


def rotor(q0, qdot0, actions, dt=r2d.DT):
    """Reacher's joints as ideal damped rotors, qdd = gear a - damping qdot per unit armature,
    in closed form over each control step (the action held): the joint angles after each."""
    gear, damping = r2d.GEAR, r2d.DAMPING
    q, qdot, out = np.array(q0, float), np.array(qdot0, float), []
    for a in np.clip(actions, -1, 1):
        v, decay = gear * a / damping, np.exp(-damping * dt)     # v: the terminal speed
        q = q + v * dt + (qdot - v) * (1 - decay) / damping
        qdot = v + (qdot - v) * decay
        out.append(q)
    return np.array(out)


def test_reacher_joints_are_damped_rotors():
    rng, worst = np.random.default_rng(0), 0.0
    for _ in range(10):
        actions = rng.uniform(-0.2, 0.2, (50, 2))
        env = r2d.Reacher2DVec(1)
        env.reset(seed=0)
        q = np.array([env.step(a[None])[0][0, 4:6] for a in actions])
        assert np.abs(q[:, 1]).max() < r2d.JOINT2_RANGE   # off the limit
        worst = max(worst, np.abs(q - rotor(r2d.HOME_Q, (0, 0), actions)).max())
    assert worst < 1e-2, worst
    # Reacher's figures from the home pose, a = (0.1, 0) held 25 steps: q1 turns 2.13 rad and
    # is still speeding up at 7.9 rad/s.
    env = r2d.Reacher2DVec(1)
    env.reset(seed=0)
    for _ in range(25):
        env.step([(0.1, 0.0)])
    assert abs(env.q[0, 0] - r2d.HOME_Q[0] - 2.13) < 0.02 and abs(env.qdot[0, 0] - 7.9) < 0.05


def test_reacher_joint2_stops_at_its_limit_under_full_torque():
    limit = r2d.JOINT2_RANGE
    for sign in (1.0, -1.0):
        env = r2d.Reacher2DVec(1)
        env.reset(options={"q": (0.0, 0.0)})
        q2 = [env.step([(0.0, sign)])[0][0, 5] for _ in range(100)]
        assert np.max(np.abs(q2)) < limit + 0.05 and abs(q2[-1] - sign * limit) < 0.01
        assert np.linalg.norm(env.fingertip - r2d.forward_kinematics(env.q)) < 0.001


def test_positive_torque_turns_joints_counter_clockwise():
    for joint in (0, 1):
        env = r2d.Reacher2DVec(1)
        env.reset(options={"q": (0.0, 1.0)})
        a = np.zeros((1, 2))
        a[0, joint] = 1.0
        q0 = env.q
        for _ in range(3):
            env.step(a)
        assert env.q[0, joint] > q0[0, joint] + 0.01


def test_pd_controller_reaches_random_targets():
    targets = r2d.random_targets(200, np.random.default_rng(1), 0.02, 0.20)
    demos = r2d.collect_demonstrations(targets, 50)
    err = np.linalg.norm(np.array([d["trajectory"][-1, :2] for d in demos]) - targets, axis=1)
    assert np.mean(err < 0.01) >= 0.99
    assert np.abs(np.concatenate([d["trajectory"][:, 2:] for d in demos])).max() < 1.0   # no bound
    d = demos[0]
    assert d["context"].shape == (50, 2) and d["trajectory"].shape == (50, 4)
    assert d["feedback"].shape == (50, 4)


def test_pd_demonstrations_go_around_the_obstacle():
    rng = np.random.default_rng(2)
    targets = r2d.random_targets(600, rng, 0.03, 0.20)
    targets = targets[targets[:, 1] > -0.05]
    q = r2d.inverse_kinematics(targets)
    # Targets outside the obstacle where the arm, resting on the target, clears it by 5 mm (a
    # PD reach overshoots by a millimetre or so, so a goal that grazes the obstacle must collide).
    targets = targets[r2d.obstacle_clearance(q, OBSTACLE) > 0.005][:100]
    blocked = [len(r2d.plan_path(r2d.HOME_Q, g, OBSTACLE)) > 1
               for g in r2d.inverse_kinematics(targets)]
    assert np.mean(blocked) > 0.2      # the obstacle really is in the way of many reaches
    demos = r2d.collect_demonstrations(targets, 100, obstacle=OBSTACLE)
    err = np.linalg.norm(np.array([d["trajectory"][-1, :2] for d in demos]) - targets, axis=1)
    assert np.mean(err < 0.01) >= 0.99
    assert sum(int(d["collisions"].sum()) for d in demos) == 0


def test_a_target_the_pd_controller_cannot_plan_to_is_refused_by_index_and_position():
    # Behind the obstacle and outside it, but the arm resting there would cross it: no path.
    goals = [(0.1, 0.1), (0.17, 0.07)]
    assert darc.check_goals(darc.task_spec("obstacle"), goals).shape == (2, 2)
    for call in (lambda: r2d.collect_demonstrations(goals, 20, obstacle=darc.OBSTACLE),
                 lambda: darc.evaluate_pd("obstacle", goals)):
        with pytest.raises(ValueError, match=r"goal 1 at \(0\.17, 0\.07\) m: no collision-free "
                                             "path for the PD controller"):
            call()


def test_collision_flag_matches_segment_circle_geometry():
    env, rng = r2d.Reacher2DVec(1, obstacle=OBSTACLE), np.random.default_rng(3)
    hits = 0
    for q in rng.uniform([-np.pi, -np.pi], [np.pi, np.pi], (500, 2)):
        env.set_state(q, (0.0, 0.0))
        clearance = float(r2d.obstacle_clearance(q, OBSTACLE))
        if abs(clearance) < 1e-4:
            continue      # too close to the boundary to call
        assert env.in_collision()[0] == (clearance < 0)
        hits += clearance < 0
    assert 10 < hits < 490


def test_kinematics_round_trip():
    q = np.random.default_rng(4).uniform([-np.pi, 0.1], [np.pi, 3.0], (100, 2))
    p = r2d.forward_kinematics(q)
    assert np.allclose(r2d.forward_kinematics(r2d.inverse_kinematics(p)), p, atol=1e-12)


def test_reacher_same_seed_same_trajectory():
    def run():
        env, rng = r2d.Reacher2DVec(1, obstacle=OBSTACLE, seed=5), np.random.default_rng(5)
        obs, _ = env.reset(seed=5)
        out = [obs]
        for _ in range(50):
            out.append(env.step(rng.uniform(-1, 1, (1, 2)))[0])
        return np.array(out)
    assert np.array_equal(run(), run())


def test_reacher_bad_input_raises():
    env = r2d.Reacher2DVec(1)
    env.reset()
    with pytest.raises(ValueError, match="finite"):
        env.step([[np.nan, 0.0]])
    with pytest.raises(ValueError, match="shape"):
        env.step([[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="unreachable"):
        r2d.inverse_kinematics((0.5, 0.0))
    with pytest.raises(ValueError, match="radius"):
        r2d.Obstacle((0.1, 0.1), -0.02)
    with pytest.raises(ValueError, match="target"):
        env.reset(options={"target": (np.inf, 0.0)})


def test_out_of_range_actions_are_clipped():
    def final(a):
        env = r2d.Reacher2DVec(1)
        env.reset(seed=0)
        for _ in range(5):
            obs = env.step([a])[0]
        return obs
    assert np.array_equal(final([5.0, -7.0]), final([1.0, -1.0]))


def test_vector_env_matches_single_arms_step_for_step():
    # 8 arms in one space beside 8 one-arm envs, from random states, random torques, obstacle.
    rng = np.random.default_rng(6)
    q, qdot = rng.uniform(-np.pi, np.pi, (8, 2)), rng.uniform(-3, 3, (8, 2))
    q[:, 1], qdot = np.clip(q[:, 1], -2.0, 2.0), 0.3 * qdot
    vec = r2d.Reacher2DVec(8, obstacle=OBSTACLE)
    obs, info = vec.reset(options={"q": q, "qdot": qdot, "target": np.zeros((8, 2))})
    assert obs.shape == (8, r2d.OBS_DIM) and vec.single_observation_space.shape == (r2d.OBS_DIM,)
    assert vec.single_action_space.shape == (r2d.ACT_DIM,) and vec.num_envs == 8
    arms = [r2d.Reacher2DVec(1, obstacle=OBSTACLE) for _ in range(8)]
    for arm, qi, qdi in zip(arms, q, qdot):
        arm.reset(options={"q": qi, "qdot": qdi, "target": (0.0, 0.0)})
    hits = 0
    for _ in range(500):
        a = 0.05 * rng.uniform(-1.2, 1.2, (8, 2))     # gentle: Reacher's arm spins fast
        # Keep joint 2 off its limit, whose hard stop amplifies the rounding of positions kept
        # 0.5 m apart.
        a[:, 1] -= 0.01 * vec.q[:, 1]
        a[:, 0] -= 0.005 * vec.qdot[:, 0]
        obs, reward, term, trunc, info = vec.step(a)
        flags = [arm.step(ai[None])[4]["collision"][0] for arm, ai in zip(arms, a)]
        tips = np.array([arm.fingertip[0] for arm in arms])
        assert np.max(np.linalg.norm(vec.fingertip - tips, axis=1)) < 1e-5
        assert np.array_equal(info["collision"], flags)
        hits += sum(flags)
    assert hits > 50 and not term.any() and not trunc.any()
    assert np.allclose(reward, -info["distance"]) and np.allclose(obs[:, 10:], vec.fingertip)


def test_reset_with_a_seed_replays_a_fresh_env_bit_for_bit():
    # pymunk warm-starts its joints with last step's impulses: a reset must not carry them over.
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (60, 3, 2))
    vec, one = r2d.Reacher2DVec(3, obstacle=OBSTACLE), r2d.Reacher2DVec(1, obstacle=OBSTACLE)

    def episode():   # arm 1 is reset alone at step 20 (a partial reset)
        vec.reset(seed=0)
        one.reset(seed=0)
        out = []
        for t, a in enumerate(actions):
            if t == 20:
                vec.reset(options={"target": (0.1, 0.1), "reset_mask": np.array([0, 1, 0], bool)})
            out.append(np.hstack([vec.step(a)[0].ravel(), one.step(a[:1])[0][0]]))
        return np.array(out)

    first, second = episode(), episode()
    assert np.array_equal(first, second)
    fresh = r2d.Reacher2DVec(3, obstacle=OBSTACLE)
    fresh.reset(options={"target": (0.1, 0.1)})
    after = np.array([fresh.step(a)[0][1] for a in actions[20:]])
    assert np.array_equal(first[20:, 12:24], after)


def test_vector_env_partial_reset_keeps_the_other_arms():
    vec = r2d.Reacher2DVec(4, seed=0)
    vec.reset(seed=0)
    for _ in range(5):
        vec.step(np.full((4, 2), 0.5))
    q, qdot, target = vec.q, vec.qdot, vec.target
    mask = np.array([True, False, True, False])
    vec.reset(options={"reset_mask": mask, "target": (0.1, 0.1)})
    assert np.array_equal(vec.q[~mask], q[~mask]) and np.array_equal(vec.qdot[~mask], qdot[~mask])
    assert np.array_equal(vec.target[~mask], target[~mask])
    assert np.allclose(vec.q[mask], r2d.HOME_Q) and np.allclose(vec.target[mask], (0.1, 0.1))
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": [1, 0, 1, 0]})
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        vec.step(np.full((4, 2), np.nan))
    with pytest.raises(ValueError, match="num_envs"):
        r2d.Reacher2DVec(0)


def test_box_samples_inside_itself_and_checks_membership():
    box = r2d.Reacher2DVec(2).single_action_space
    box.seed(0)
    samples = np.array([box.sample() for _ in range(200)])
    assert box.dtype == np.float64 and samples.shape == (200, 2)
    assert all(box.contains(x) for x in samples) and samples.std(0).min() > 0.4
    assert not box.contains([1.5, 0.0]) and not box.contains([0.0, 0.0, 0.0])
    obs = r2d.Reacher2DVec(1).single_observation_space
    assert obs.contains(np.zeros(r2d.OBS_DIM)) and np.all(np.isfinite(obs.sample()))
    with pytest.raises(ValueError, match="low <= high"):
        r2d.Box([1.0], [0.0])


def test_render_gives_an_image_that_follows_the_arm():
    env = r2d.Reacher2DVec(1, obstacle=OBSTACLE, render_mode="rgb_array")
    env.reset(options={"target": (0.1, 0.12)})
    first = env.render()
    assert first.shape == (r2d.RENDER_SIZE, r2d.RENDER_SIZE, 3) and first.dtype == np.uint8
    assert r2d.RENDER_SIZE >= 200 and (first == (220, 40, 40)).all(-1).any()   # the target
    for _ in range(10):
        env.step([[1.0, 0.5]])
    assert (env.render() != first).any(axis=-1).sum() > 100
    assert r2d.Reacher2DVec(1).render() is None
    grid = r2d.Reacher2DVec(3, render_mode="rgb_array", render_envs=(0, 2))
    grid.reset(seed=0)
    assert grid.render().shape == (r2d.RENDER_SIZE, 2 * r2d.RENDER_SIZE, 3)
    with pytest.raises(ValueError, match="render_mode"):
        r2d.Reacher2DVec(1, render_mode="human")
    with pytest.raises(ValueError, match="render_envs"):
        r2d.Reacher2DVec(2, render_mode="rgb_array", render_envs=(2,))


def _import_alone(module):
    with tempfile.TemporaryDirectory() as tmp:
        shutil.copy(os.path.join(HERE, module + ".py"), tmp)
        out = subprocess.run([sys.executable, "-c", f"import {module}; print('ok')"],
                             cwd=tmp, capture_output=True, text=True,
                             env={**os.environ, "PYTHONPATH": ""})
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_reacher2d_works_copied_alone():
    _import_alone("reacher2d")


# ---------------------------------------------------------------------------------------
# The learner: ppo_numpy.py (gradients, the loss, GAE and returns, Adam, learn, files)
# ---------------------------------------------------------------------------------------
def numerical_grad(f, x, eps=1e-6):
    """Central finite differences of the scalar f() with respect to the array x (in place)."""
    g = np.zeros_like(x)
    for i in range(x.size):
        old = x.flat[i]
        x.flat[i] = old + eps
        up = f()
        x.flat[i] = old - eps
        down = f()
        x.flat[i] = old
        g.flat[i] = (up - down) / (2 * eps)
    return g


def rel_error(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(a) + np.linalg.norm(b), 1e-300)


class PointMass:
    """A small Gymnasium-style task for PPO's tests: move a point in [-1, 1]^2 to a random goal
    in 20 steps. obs = [p, g]; action a in [-1, 1]^2 moves p by STEP * a; reward -|p - g|_1
    after the move. The L1 reward makes the axes independent, so the optimal return is known
    exactly: each axis at full speed to the goal, then stop (optimal_return)."""
    STEP, HORIZON = 0.2, 20

    def __init__(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.p, self.g = self.rng.uniform(-1, 1, 2), self.rng.uniform(-1, 1, 2)
        self.t = 0
        return np.concatenate([self.p, self.g]), {}

    def step(self, action):
        self.p = np.clip(self.p + self.STEP * np.clip(action, -1, 1), -1, 1)
        self.t += 1
        obs = np.concatenate([self.p, self.g])
        return obs, -float(np.abs(self.p - self.g).sum()), False, self.t >= self.HORIZON, {}

    def optimal_return(self):
        """Return of the optimal policy from the current (just reset) state."""
        p, total = self.p.copy(), 0.0
        for _ in range(self.HORIZON):
            p = p + np.clip(self.g - p, -self.STEP, self.STEP)
            total -= np.abs(p - self.g).sum()
        return total


def evaluate_point_mass(agent, seeds):
    """Mean deterministic return and mean optimal return of PointMass over seeds."""
    got, best = [], []
    for s in seeds:
        env = PointMass()
        obs, _ = env.reset(seed=s)
        best.append(env.optimal_return())
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(agent.act(obs))
            total, done = total + r, term or trunc
        got.append(total)
    return float(np.mean(got)), float(np.mean(best))


def test_mlp_backward_matches_finite_differences():
    rng = np.random.default_rng(0)
    net = ppo.MLP((5, 7, 6, 3), 1.0, rng)
    net.params += 0.1 * rng.standard_normal(net.params.shape)     # non-zero biases too
    x, w = rng.standard_normal((4, 5)), rng.standard_normal((4, 3))
    loss = lambda: float(np.sum(w * net.forward(x)[0]))
    y, acts = net.forward(x)
    net.backward(acts, w)
    assert rel_error(net.grad, numerical_grad(loss, net.params)) < 1e-6


@pytest.mark.parametrize("tanh_mean, clip_vloss", [(False, True), (True, False)])
def test_ppo_loss_gradient_matches_finite_differences(tanh_mean, clip_vloss):
    rng = np.random.default_rng(1)
    agent = ppo.PPO(6, 2, hidden=(8, 8), seed=1, ent_coef=0.01, vf_coef=0.7, tanh_mean=tanh_mean,
                    clip_vloss=clip_vloss)
    for p in (agent.actor.params, agent.critic.params):
        p += 0.3 * rng.standard_normal(p.shape)
    agent.log_std[:] = [-0.3, 0.2]
    obs, act = rng.standard_normal((32, 6)), rng.standard_normal((32, 2))
    mean = agent.mean(obs)[0]
    assert np.all(np.abs(mean) < 1) or not tanh_mean
    z = (act - mean) / np.exp(agent.log_std)
    logp = -0.5 * np.sum(z ** 2, 1) - agent.log_std.sum() - ppo.LOG_2PI
    old_logp = logp + rng.uniform(-0.5, 0.5, 32)      # ratios in [0.6, 1.65]: some clipped
    adv, ret = rng.standard_normal(32), rng.standard_normal(32)
    v = agent.critic.forward(obs)[0][:, 0]
    old_val = v + rng.uniform(-0.5, 0.5, 32)          # the value clip (0.2) binds for some
    loss = lambda: agent.loss_and_grad(obs, act, old_logp, adv, ret, old_val)[0]
    _, stats = agent.loss_and_grad(obs, act, old_logp, adv, ret, old_val)
    assert 0.1 < stats["clip_frac"] < 0.9
    unclipped = 0.5 * np.mean((v - ret) ** 2)
    assert (stats["v_loss"] > unclipped) == clip_vloss and stats["v_loss"] >= unclipped
    grads = [g.copy() for g in (agent.actor.grad, agent.critic.grad, agent.log_std_grad)]
    for param, grad in zip((agent.actor.params, agent.critic.params, agent.log_std), grads):
        assert rel_error(grad, numerical_grad(loss, param)) < 1e-6


def test_float32_networks_give_the_float64_gradient_and_save_their_type(tmp_path):
    rng = np.random.default_rng(2)
    exact, fast = (ppo.PPO(6, 2, hidden=(8, 8), seed=2, dtype=d) for d in ("float64", "float32"))
    assert fast.actor.params.dtype == np.float32 and exact.actor.params.dtype == np.float64
    obs, act = rng.standard_normal((32, 6)), rng.standard_normal((32, 2))
    logp, adv, ret = -rng.random(32), rng.standard_normal(32), rng.standard_normal(32)
    loss64, _ = exact.loss_and_grad(obs, act, logp, adv, ret, ret + 0.1)
    loss32, _ = fast.loss_and_grad(obs, act, logp, adv, ret, ret + 0.1)
    assert abs(loss64 - loss32) < 1e-5
    for a, b in ((exact.actor.grad, fast.actor.grad), (exact.critic.grad, fast.critic.grad)):
        assert rel_error(a, b.astype(float)) < 1e-5
    fast.save(tmp_path / "fast.npz")
    loaded = ppo.PPO.load(tmp_path / "fast.npz")
    assert loaded.actor.params.dtype == np.float32
    assert np.array_equal(loaded.act(obs), fast.act(obs))


def _rollout(agent, n=256, seed=0):
    """A fake rollout for agent.update: observations, actions sampled from the agent's policy,
    their log-probabilities, advantages, returns and values."""
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((n, agent.obs_dim))
    eps = rng.standard_normal((n, agent.act_dim))
    act = agent.mean(obs)[0] + np.exp(agent.log_std) * eps
    logp = (-0.5 * np.sum(eps ** 2, 1) - agent.log_std.sum()
            - 0.5 * agent.act_dim * ppo.LOG_2PI)
    return (obs, act, logp, rng.standard_normal(n), rng.standard_normal(n),
            rng.standard_normal(n))


def test_kl_stop_ends_the_policy_steps_of_an_update_that_moves_too_far():
    # Spinning Up's reading (sweep_stage2's subclass). At lr 0.05 the first full-batch steps
    # move the policy far: the stop ends the policy's steps there, the critic takes all its own.
    from experiments.studies.sweep_stage2 import SpinningUpPPO
    kw = dict(hidden=(16, 16), minibatch_size=256, epochs=20, lr_actor=0.05, seed=0)
    free, stopped = ppo.PPO(4, 2, **kw), SpinningUpPPO(4, 2, target_kl=0.01, **kw)
    out_free = free.update(*_rollout(free))
    out_stopped = stopped.update(*_rollout(stopped))
    assert out_free["policy_steps"] == 20 and out_free["approx_kl"] > 0.015
    assert 1 <= out_stopped["policy_steps"] < 20
    assert stopped.actor_opt.t == out_stopped["policy_steps"] and stopped.critic_opt.t == 20
    # the stop comes at the first step whose KL, measured before it, passes 1.5 target_kl
    agent = ppo.PPO(4, 2, **kw)
    data, kls = _rollout(agent), []
    for _ in range(out_stopped["policy_steps"] + 1):
        a = (data[3] - data[3].mean()) / (data[3].std() + 1e-8)
        kls.append(agent.loss_and_grad(*data[:3], a, *data[4:])[1]["sample_kl"])
        agent.actor_opt.step([agent.actor.grad, agent.log_std_grad])
        agent.critic_opt.step([agent.critic.grad])
    assert max(kls[:-1]) <= 0.015 < kls[-1]


def test_approx_kl_stays_finite_when_the_ratio_underflows_in_float32():
    agent = ppo.PPO(4, 2, hidden=(8, 8), dtype="float32")
    obs, act, logp, adv, ret, val = _rollout(agent, n=64)
    far = (logp + 200.0).astype(np.float32)     # exp(logp - far) = exp(-200) is 0 in float32
    _, stats = agent.loss_and_grad(obs, act, far, adv, ret, val)
    # The log's (rho - 1) - log rho = e^-200 - 1 + 200; Spinning Up's -log rho = 200.
    assert np.isclose(stats["approx_kl"], 199.0, rtol=1e-4)
    assert np.isclose(stats["sample_kl"], 200.0, rtol=1e-4)
    near = logp + np.random.default_rng(0).normal(0, 0.3, len(logp))    # ratios both sides of 1
    _, stats = agent.loss_and_grad(obs, act, near.astype(np.float32), adv, ret, val)
    log_rho = (logp - near.astype(np.float32)).astype(np.float64)
    assert stats["approx_kl"] > 0 and np.isclose(stats["approx_kl"],
                                                 np.mean(np.exp(log_rho) - 1 - log_rho), rtol=1e-4)


def test_annealing_switched_off_keeps_the_learning_rates():
    def final_lrs(anneal):
        agent = ppo.PPO(4, 2, rollout_steps=64, epochs=1, anneal_lr=anneal)
        agent.learn(PointMass(0), total_steps=256, log_every=0)
        return agent.actor_opt.lr, agent.critic_opt.lr
    assert final_lrs(False) == (3e-4, 3e-4)
    assert np.allclose(final_lrs(True), (3e-4 / 4, 3e-4 / 4))   # the 4th of 4 updates


def test_a_fixed_std_stays_fixed_and_follows_its_schedule():
    fixed = ppo.PPO(4, 2, rollout_steps=64, fixed_std=0.3, ent_coef=0.01)
    history = fixed.learn(PointMass(0), total_steps=320, log_every=0)
    assert np.allclose([h["std"] for h in history], 0.3) and np.allclose(fixed.log_std,
                                                                          np.log(0.3))
    assert all(h["policy_steps"] == 10 * 1 for h in history)   # 10 epochs of one minibatch
    # PPO-PyTorch's schedule: 0.05 less every 128 steps, down to 0.2 (rounded to 4 digits)
    decayed = ppo.PPO(4, 2, rollout_steps=64, fixed_std=0.3, std_decay=(0.05, 128, 0.2))
    history = decayed.learn(PointMass(0), total_steps=512, log_every=0)
    assert np.allclose([h["std"] for h in history], [0.3, 0.3, 0.25, 0.25, 0.2, 0.2, 0.2, 0.2])
    with pytest.raises(ValueError, match="std_decay"):
        ppo.PPO(4, 2, std_decay=(0.05, 128, 0.2))
    with pytest.raises(ValueError, match="returns"):
        ppo.PPO(4, 2, returns="td")


def test_a_full_batch_update_is_the_same_in_any_order_and_draws_nothing():
    rng = np.random.default_rng(6)
    obs, act = rng.standard_normal((64, 4)), rng.standard_normal((64, 2))
    logp, adv, ret = -rng.random(64), rng.standard_normal(64), rng.standard_normal(64)
    order = rng.permutation(64)
    params = []
    for idx in (slice(None), order):
        agent = ppo.PPO(4, 2, rollout_steps=64, epochs=5, minibatch_size=64, seed=0)
        state = agent.rng.bit_generator.state
        agent.update(obs[idx], act[idx], logp[idx], adv[idx], ret[idx], ret[idx] + 0.3)
        assert agent.rng.bit_generator.state == state     # no shuffle of a full batch
        params.append(np.concatenate([agent.actor.params, agent.critic.params]))
    assert np.allclose(*params, rtol=1e-9, atol=1e-12)


def test_one_step_by_hand_is_updates_step_and_gradients_are_copies():
    # loss_and_grad, then apply_gradients: the step PPO.update takes (one epoch, one batch),
    # the gradient's norm clipped to max_grad_norm first (CleanRL's clip_grad_norm_).
    rng = np.random.default_rng(7)
    obs, act = rng.standard_normal((64, 4)), rng.standard_normal((64, 2))
    logp, adv, ret = -rng.random(64), rng.standard_normal(64), rng.standard_normal(64)
    by_hand, updated = (ppo.PPO(4, 2, epochs=1, minibatch_size=64, max_grad_norm=0.1, seed=0)
                        for _ in range(2))
    a = (adv - adv.mean()) / (adv.std(ddof=1) + 1e-8)      # update's advantage normalisation
    by_hand.loss_and_grad(obs, act, logp, a, ret, ret + 0.3)
    g = by_hand.gradients()
    norm = np.sqrt(sum(np.sum(v ** 2) for v in g.values()))
    assert norm > 0.1                                       # so the clip binds
    g["actor"][:] = 0                                       # a copy: the step does not see it
    by_hand.apply_gradients()
    updated.update(obs, act, logp, adv, ret, ret + 0.3)
    for name in ("actor", "critic"):
        assert np.array_equal(getattr(by_hand, name).params, getattr(updated, name).params)
    assert np.array_equal(by_hand.log_std, updated.log_std)
    clipped = np.sqrt(sum(np.sum(v ** 2) for v in by_hand.gradients().values()))
    assert np.isclose(clipped, 0.1 * norm / (norm + 1e-6))   # clipped in place, torch's 1e-6


def test_rewards_to_go_and_normalised_monte_carlo_returns_by_hand():
    from experiments.studies.sweep_stage2 import SpinningUpPPO    # Spinning Up's rewards-to-go
    rng = np.random.default_rng(4)
    T, n, gamma = 6, 2, 0.9
    rew, val = rng.standard_normal((T, n)), rng.standard_normal((T, n))
    end = np.zeros((T, n))
    end[2, 0] = 1.0                                  # env 0's episode ends at step 2
    boot = rng.standard_normal(n)                    # V after the rollout's last step
    next_val = np.vstack([val[1:], boot[None]])
    next_val[2, 0] = 0.0                             # terminated there
    spin = SpinningUpPPO(4, 2, gamma=gamma, gae_lambda=0.8)
    adv, ret = spin.targets(rew, val, next_val, end)
    assert np.allclose(adv, ppo.compute_gae(rew, val, next_val, end, gamma, 0.8)[0])
    by_hand = np.zeros((T, n))
    for j in range(n):
        total = boot[j]
        for t in range(T - 1, -1, -1):
            total = rew[t, j] + gamma * (0.0 if end[t, j] else total)
            by_hand[t, j] = total
    assert np.allclose(ret, by_hand)
    mc = ppo.PPO(4, 2, gamma=gamma, returns="normalized_mc")
    adv, ret = mc.targets(rew, val, next_val, end)
    plain = by_hand.copy()
    plain[3:, 0] -= gamma ** np.arange(3, 0, -1) * boot[0]     # no bootstrap at the end
    plain[:, 1] -= gamma ** np.arange(T, 0, -1) * boot[1]
    assert np.allclose(ret, (plain - plain.mean()) / plain.std(ddof=1), atol=1e-6)
    assert np.allclose(adv, ret - val)


def test_adam_minimises_a_quadratic_and_clipping_bounds_the_norm():
    rng = np.random.default_rng(2)
    a = rng.standard_normal((5, 5))
    hess, target = a @ a.T + np.eye(5), rng.standard_normal(5)
    x = np.zeros(5)
    opt = ppo.Adam([x], lr=0.05)
    for _ in range(3000):
        opt.step([hess @ (x - target)])
    assert np.allclose(x, target, atol=1e-3)
    g1, g2 = rng.standard_normal(10) * 5, rng.standard_normal(3) * 5
    norm = ppo.clip_grad_norm([g1, g2], 0.5)
    assert norm > 0.5 and np.isclose(np.sqrt(g1 @ g1 + g2 @ g2), 0.5)
    small = np.array([0.1, 0.2])
    ppo.clip_grad_norm([small], 0.5)
    assert np.array_equal(small, [0.1, 0.2])


def test_gae_matches_direct_computation_with_episode_ends():
    rng = np.random.default_rng(3)
    T, n, gamma, lam = 12, 3, 0.9, 0.8
    rew, val = rng.standard_normal((T, n)), rng.standard_normal((T, n))
    term = np.zeros((T, n), bool)
    trunc = np.zeros((T, n), bool)
    term[4, 0], trunc[7, 1], term[2, 2], trunc[9, 2] = True, True, True, True
    final_val, last_val = rng.standard_normal((T, n)), rng.standard_normal(n)
    next_val = np.vstack([val[1:], last_val[None]])
    next_val = np.where(term, 0.0, np.where(trunc, final_val, next_val))
    adv, ret = ppo.compute_gae(rew, val, next_val, term | trunc, gamma, lam)
    for j in range(n):
        for t in range(T):
            total, k = 0.0, t
            while True:     # sum (gamma lam)^l delta_{t+l} up to the end of the episode
                delta = rew[k, j] + gamma * next_val[k, j] - val[k, j]
                total += (gamma * lam) ** (k - t) * delta
                if term[k, j] or trunc[k, j] or k == T - 1:
                    break
                k += 1
            assert np.isclose(adv[t, j], total)
    assert np.allclose(ret, adv + val)


class _TwoEnds:
    """Two envs of 2-step episodes, one number observed (its step count, env 1 offset by 1):
    env 0's episodes are truncated (a time limit), env 1's terminated. Rewards are 1, and a
    reward of 1000 at the start of every fourth step, so that a scaled reward reaches the clip."""
    num_envs = 2

    def reset(self, seed=None):
        self.t, self.steps = np.zeros(2), 0
        return self._obs(), {}

    def _obs(self):
        return (0.1 * self.t + np.arange(2))[:, None]

    def step(self, action):
        self.t += 1
        self.steps += 1
        reward = np.full(2, 1000.0 if self.steps % 4 == 1 else 1.0)
        end = self.t >= 2
        final = np.where(end[:, None], self._obs(), np.nan)
        self.t[end] = 0
        return (self._obs(), reward, end & np.array([False, True]),
                end & np.array([True, False]), {"final_obs": final})


def _spy_update(agent):
    """Record what learn() hands to update(), with V of the final observations beforehand."""
    seen = []
    real = agent.update

    def spy(obs, act, logp, adv, ret, val):
        seen.append({"obs": obs.copy(), "adv": adv.copy(), "ret": ret.copy(), "val": val.copy(),
                     "v_final": agent.value(np.array([[0.2], [1.2]]))})
        return real(obs, act, logp, adv, ret, val)
    agent.update = spy
    return seen


def test_learn_bootstraps_a_truncation_from_its_final_observation_and_not_a_termination():
    agent = ppo.PPO(1, 2, hidden=(8,), rollout_steps=6, epochs=1, gamma=0.9, gae_lambda=0.0,
                    normalize_obs=False, scale_rewards=False, seed=0)
    seen = _spy_update(agent)
    agent.learn(_TwoEnds(), total_steps=6, log_every=0)
    (s,) = seen
    ret = s["ret"].reshape(3, 2)         # (step, env); lambda 0: R_t = r_t + gamma V_next
    rew = np.array([[1000.0, 1000.0], [1.0, 1.0], [1.0, 1.0]])
    assert np.isclose(ret[1, 0], rew[1, 0] + 0.9 * s["v_final"][0])    # truncated: V(final obs)
    assert ret[1, 1] == rew[1, 1]                                       # terminated: 0
    assert abs(s["v_final"][0]) > 1e-3         # so that a V(final obs) of 0 would show


def test_a_rollout_that_cuts_an_episode_without_a_bootstrap_is_counted():
    # _TwoEnds' episodes are 2 steps: 3 steps an env cut both envs' second episode in the
    # first update, and the second update ends with their third; 4 steps cut none.
    for returns, steps, cuts in (("normalized_mc", 6, [2, 0]), ("normalized_mc", 8, [0, 0]),
                                 ("gae", 6, [0, 0])):     # GAE bootstraps a cut from V(obs)
        agent = ppo.PPO(1, 2, hidden=(8,), rollout_steps=steps, epochs=1, returns=returns)
        history = agent.learn(_TwoEnds(), total_steps=2 * steps, log_every=0)
        assert [h["unbootstrapped_cuts"] for h in history] == cuts, returns
    # Every protocol whose reading does not bootstrap gives each env whole episodes.
    for protocol_name, protocol in PROTOCOLS.items():
        for task, spec in protocol.items():
            for model in ("darc", "ppo", "ppo_k1"):
                run = spec.get(model)
                if run is None or run.get("ppo_kw", {}).get("returns") != "normalized_mc":
                    continue
                run = reproduce.run_settings(protocol_name, task)[model]
                decisions = darc.TASKS[task]["steps"] // run["k"]
                per_env = run["ppo_kw"]["rollout_steps"] // run["num_envs"]
                assert per_env % decisions == 0, (task, model)


def test_running_mean_std_is_the_stream_with_its_prior():
    rng, rms, seen = np.random.default_rng(0), ppo.RunningMeanStd((3,)), []
    for n in (1, 7, 64, 5):
        x = rng.normal(2.0, 3.0, (n, 3))
        rms.update(x)
        seen.append(x)
    x = np.concatenate(seen)
    # the prior is a weight of 1e-4 at mean 0, variance 1 (CleanRL's RunningMeanStd)
    count = 1e-4 + len(x)
    mean = x.sum(0) / count
    var = (1e-4 * (1.0 + mean ** 2) + np.sum((x - mean) ** 2, 0)) / count
    assert np.allclose(rms.mean, mean, rtol=1e-12) and np.allclose(rms.var, var, rtol=1e-12)
    assert rms.count == count


def test_learn_scales_rewards_by_the_running_return_std_and_clips_them_at_10():
    agent = ppo.PPO(1, 2, hidden=(8,), rollout_steps=8, epochs=1, gamma=0.9, gae_lambda=1.0,
                    normalize_obs=False, seed=0)
    agent.critic.params[:] = 0.0       # V = 0: the targets are the scaled rewards-to-go
    seen = _spy_update(agent)
    agent.learn(_TwoEnds(), total_steps=8, log_every=0)
    # By hand, CleanRL's NormalizeReward (gym 0.23): the discounted return of each env's episode
    # so far, its running variance over every env and step (prior weight 1e-4 at variance 1),
    # the reward over sqrt(var + 1e-8), then clipped at +-10; the return is zeroed at an end.
    disc, history, scaled = np.zeros(2), [], np.zeros((4, 2))
    for step in range(4):
        r = 1000.0 if step % 4 == 0 else 1.0
        disc = disc * 0.9 + r
        history.extend(disc)
        h = np.array(history)
        count = 1e-4 + len(h)
        mean = h.sum() / count
        var = (1e-4 * (1 + mean ** 2) + np.sum((h - mean) ** 2)) / count
        scaled[step] = np.clip(r / np.sqrt(var + 1e-8), -10, 10)
        if step % 2 == 1:
            disc[:] = 0.0
    assert scaled[0, 0] == 10.0 and scaled[1, 0] < 10.0          # the clip is reached
    ret = seen[0]["ret"].reshape(4, 2)
    by_hand = np.stack([scaled[0] + 0.9 * scaled[1], scaled[1], scaled[2] + 0.9 * scaled[3],
                        scaled[3]])
    assert np.allclose(ret, by_hand, rtol=1e-12)


def test_advantages_are_normalised_per_minibatch_where_the_reading_does():
    for returns, normalised in (("gae", True), ("normalized_mc", False)):
        agent = ppo.PPO(4, 2, hidden=(8,), minibatch_size=64, epochs=2, returns=returns)
        seen, real = [], agent.loss_and_grad

        def spy(obs, act, old_logp, adv, *rest):
            seen.append(adv.copy())
            return real(obs, act, old_logp, adv, *rest)
        agent.loss_and_grad = spy
        data = _rollout(agent)
        agent.update(*data)
        assert len(seen) == 8
        if normalised:
            assert all(abs(a.mean()) < 1e-12 and np.isclose(a.std(ddof=1), 1.0) for a in seen)
        else:          # PPO-PyTorch: A as the rollout gave it, each epoch a reordering
            for epoch in (seen[:4], seen[4:]):
                assert np.array_equal(np.sort(np.concatenate(epoch)), np.sort(data[3]))


def test_ppo_pytorchs_advantage_is_the_rollouts_at_every_epoch():
    # PPO-PyTorch (since its commit 25dedb9) computes A = R - V once, from the rollout's V,
    # before its epochs. So an update given A = 0 never moves the actor, however far the
    # critic moves over the epochs; A recomputed from each epoch's critic would move it.
    agent = ppo.PPO(4, 2, hidden=(8,), minibatch_size=256, epochs=20, lr_critic=1e-2,
                    returns="normalized_mc", fixed_std=0.3, tanh_mean=True, clip_vloss=False)
    obs, act, logp, _, ret, val = _rollout(agent)
    actor, critic = agent.actor.params.copy(), agent.critic.params.copy()
    agent.update(obs, act, logp, np.zeros(256), ret, val)
    assert np.array_equal(agent.actor.params, actor)
    assert np.abs(agent.critic.params - critic).max() > 1e-2


def test_ppo_loss_is_the_clipped_objective_with_value_and_entropy_terms_by_hand():
    rng = np.random.default_rng(4)
    agent = ppo.PPO(3, 2, hidden=(8,), seed=4, clip=0.2, ent_coef=0.05, vf_coef=0.7)
    agent.log_std[:] = [-0.4, 0.3]
    obs, act = rng.standard_normal((64, 3)), rng.standard_normal((64, 2))
    mean, std = agent.mean(obs)[0], np.exp(agent.log_std)
    logp = np.sum(-0.5 * ((act - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi), 1)
    old_logp = logp - rng.uniform(-0.6, 0.6, 64)                  # ratios in [0.55, 1.8]
    adv, ret = rng.standard_normal(64), rng.standard_normal(64)
    ratio = np.exp(logp - old_logp)
    assert np.mean(np.abs(ratio - 1) > 0.2) > 0.3                   # many clipped, both signs
    l_clip = np.mean(np.minimum(ratio * adv, np.clip(ratio, 0.8, 1.2) * adv))
    v = agent.critic.forward(obs)[0][:, 0]
    entropy = np.sum(np.log(std) + 0.5 * np.log(2 * np.pi * np.e))  # a Gaussian's, per action
    old_val = v + rng.uniform(-0.6, 0.6, 64)
    by_hand = -l_clip + 0.7 * 0.5 * np.mean((v - ret) ** 2) - 0.05 * entropy
    agent.clip_vloss = False
    loss, stats = agent.loss_and_grad(obs, act, old_logp, adv, ret, old_val)
    assert np.isclose(loss, by_hand, rtol=1e-12) and np.isclose(stats["entropy"], entropy)
    # CleanRL's value clip: V_old + clip(V - V_old, -0.2, 0.2), the larger squared error
    agent.clip_vloss = True
    v_clipped = old_val + np.clip(v - old_val, -0.2, 0.2)
    v_loss = 0.5 * np.mean(np.maximum((v - ret) ** 2, (v_clipped - ret) ** 2))
    loss, stats = agent.loss_and_grad(obs, act, old_logp, adv, ret, old_val)
    assert np.isclose(loss, -l_clip + 0.7 * v_loss - 0.05 * entropy, rtol=1e-12)
    assert v_loss > 0.5 * np.mean((v - ret) ** 2)               # the clip binds
    # More entropy lowers the loss: the bonus's gradient on the log std is -ent_coef.
    base = agent.log_std_grad.copy()
    agent.ent_coef = 0.0
    agent.loss_and_grad(obs, act, old_logp, adv, ret, old_val)
    assert np.allclose(base - agent.log_std_grad, -0.05)


def test_adam_is_torchs_update_step_for_step():
    # torch.optim.Adam's algorithm as its documentation writes it (amsgrad off, no weight
    # decay): m = b1 m + (1 - b1) g, v = b2 v + (1 - b2) g^2, m_hat = m / (1 - b1^t),
    # v_hat = v / (1 - b2^t), theta -= lr m_hat / (sqrt(v_hat) + eps).
    rng = np.random.default_rng(5)
    for eps in (1e-5, 1e-8):
        start = rng.standard_normal(50)
        mine, theta = start.copy(), start.copy()
        opt = ppo.Adam([mine], lr=1e-3, eps=eps)
        m, v = np.zeros(50), np.zeros(50)
        for t in range(1, 301):
            g = rng.standard_normal(50) * 10.0 ** rng.uniform(-8, 0, 50)   # 1e-8 to 1
            opt.step([g])
            m, v = 0.9 * m + 0.1 * g, 0.999 * v + 0.001 * g * g
            theta = theta - 1e-3 * (m / (1 - 0.9 ** t)) / (np.sqrt(v / (1 - 0.999 ** t)) + eps)
        assert np.max(np.abs(mine - theta) / np.abs(theta - start)) <= 1e-10, eps


def test_ppo_learns_point_mass():
    agent = ppo.PPO(4, 2, seed=0)
    agent.learn([PointMass() for _ in range(8)], total_steps=40_000, log_every=0)
    got, best = evaluate_point_mass(agent, range(1000, 1050))
    random_agent = ppo.PPO(4, 2, seed=0)
    untrained, _ = evaluate_point_mass(random_agent, range(1000, 1050))
    # near the optimum: within 20 % of the gap between doing nothing and the best policy
    assert got > best - 0.2 * (best - untrained), (got, best, untrained)


def test_ppo_same_seed_same_history():
    def run():
        agent = ppo.PPO(4, 2, seed=3, rollout_steps=256)
        hist = agent.learn([PointMass() for _ in range(4)], total_steps=1024, log_every=0)
        return [(h["mean_return"], h["pg_loss"], h["v_loss"], h["approx_kl"]) for h in hist]
    assert run() == run()


def test_ppo_accepts_a_vector_env_as_it_takes_a_list_of_envs():
    class VecPoint:      # the same task as ListVecEnv of PointMass, as one batched object
        def __init__(self, n):
            self.num_envs, self.inner = n, ppo.ListVecEnv([PointMass() for _ in range(n)])
        def reset(self, seed=None):
            return self.inner.reset(seed)
        def step(self, a):
            assert a.shape == (self.num_envs, 2)
            return self.inner.step(a)
    a1, a2 = ppo.PPO(4, 2, seed=4, rollout_steps=256), ppo.PPO(4, 2, seed=4, rollout_steps=256)
    h1 = a1.learn(VecPoint(4), total_steps=1024, log_every=0)
    h2 = a2.learn([PointMass() for _ in range(4)], total_steps=1024, log_every=0)
    assert [h["pg_loss"] for h in h1] == [h["pg_loss"] for h in h2]


def test_a_saved_agent_resumes_its_training_bit_for_bit(tmp_path):
    # 2 updates, save, PPO.load and 2 more give the weights of 4 updates straight: the file
    # holds the running statistics with their counts, Adam's moments and step counts, the
    # sampler's state and the steps trained. A deterministic env whose episodes (20 steps) end
    # with each rollout's share of every env (40 steps), so that a new learn()'s reset is
    # where the straight run's autoreset is; anneal_lr off (a new call restarts its schedule).
    class SameStart(PointMass):
        def reset(self, seed=None, options=None):
            self.p, self.g, self.t = np.array([-0.5, 0.3]), np.array([0.6, -0.2]), 0
            return np.concatenate([self.p, self.g]), {}
    kw = dict(seed=3, rollout_steps=80, minibatch_size=16, anneal_lr=False)
    straight, first = ppo.PPO(4, 2, **kw), ppo.PPO(4, 2, **kw)
    straight.learn([SameStart() for _ in range(2)], 4 * 80, log_every=0)
    first.learn([SameStart() for _ in range(2)], 2 * 80, log_every=0)
    first.save(tmp_path / "half.npz")
    resumed = ppo.PPO.load(tmp_path / "half.npz")
    resumed.learn([SameStart() for _ in range(2)], 2 * 80, log_every=0)
    for name in ("actor", "critic"):
        assert np.array_equal(getattr(resumed, name).params, getattr(straight, name).params)
    assert np.array_equal(resumed.log_std, straight.log_std)
    assert resumed.total_steps == straight.total_steps == 320
    assert resumed.rng.bit_generator.state == straight.rng.bit_generator.state


def test_ppo_save_load_identical_actions(tmp_path):
    agent = ppo.PPO(4, 2, seed=5, rollout_steps=256)
    agent.learn([PointMass() for _ in range(2)], total_steps=512, log_every=0)
    agent.save(tmp_path / "agent.npz")
    loaded = ppo.PPO.load(tmp_path / "agent.npz")
    obs = np.random.default_rng(5).standard_normal((20, 4))
    assert np.array_equal(agent.act(obs), loaded.act(obs))
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="written by PPO.save"):
        ppo.PPO.load(tmp_path / "other.npz")
    data = dict(np.load(tmp_path / "agent.npz"))
    data["actor"] = data["actor"][:-1]
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(ValueError, match="shape"):
        ppo.PPO.load(tmp_path / "bad.npz")


def test_ppo_bad_input_and_nan_stop_training():
    agent = ppo.PPO(4, 2)
    with pytest.raises(ValueError, match="shape"):
        agent.act(np.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        agent.act([0.0, np.nan, 0.0, 0.0])

    class NaNReward(PointMass):
        def step(self, a):
            obs, r, te, tr, info = super().step(a)
            return obs, float("nan"), te, tr, info
    with pytest.raises(FloatingPointError, match="training stopped"):
        ppo.PPO(4, 2, rollout_steps=64).learn(NaNReward(), total_steps=128, log_every=0)


def test_ppo_numpy_works_copied_alone():
    _import_alone("ppo_numpy")


# ---------------------------------------------------------------------------------------
# The CESN and the tasks: darc.py's stage 1, the tasks' fields, rewards and goal sets
# ---------------------------------------------------------------------------------------
def _sine_demos(freqs, steps=60):
    """Context-conditioned signals: y(t) = sin(2 pi f t / steps) with the frequency f as context."""
    t = np.arange(steps)
    return [{"context": np.full((steps, 1), f), "feedback": np.zeros((steps, 0)),
             "trajectory": np.sin(2 * np.pi * f * t / steps)[:, None]} for f in freqs]


def test_spectral_radius_and_echo_state_property():
    cesn = darc.CESN(2, 0, 1, n_reservoir=200, spectral_radius=0.8, leak=0.5, seed=0)
    assert np.isclose(np.max(np.abs(np.linalg.eigvals(cesn.W_x))), 0.8)
    rng = np.random.default_rng(0)
    cesn.x = rng.uniform(-1, 1, (2, 200))          # two different initial states
    c = rng.uniform(-1, 1, (100, 2))
    gap0 = np.linalg.norm(cesn.x[0] - cesn.x[1])
    for t in range(100):
        cesn.update(np.repeat(c[t][None], 2, axis=0))
    assert np.linalg.norm(cesn.x[0] - cesn.x[1]) < 1e-6 * gap0


def test_ridge_readout_equals_lstsq_on_the_augmented_problem():
    demos = _sine_demos([1.0, 1.5, 2.0], steps=40)
    cesn = darc.CESN(1, 0, 1, n_reservoir=30, leak=0.3, spectral_radius=0.9, ridge=1e-3, seed=1)
    cesn.fit(demos, washout=5)
    cesn.reset(3)
    states = []
    C = np.stack([d["context"] for d in demos])
    for t in range(40):
        states.append(cesn.update(C[:, t]).copy())
    X = np.concatenate([np.hstack([np.ones((3, 1)), s]) for s in states[5:]])
    Y = np.concatenate([np.stack([d["trajectory"][t] for d in demos]) for t in range(5, 40)])
    A = np.vstack([X, np.sqrt(cesn.ridge) * np.eye(31)])     # the bias column is penalised too
    B = np.vstack([Y, np.zeros((31, 1))])
    W = np.linalg.lstsq(A, B, rcond=None)[0].T
    assert np.allclose(cesn.W_out, W, rtol=1e-6, atol=1e-9)


def test_cesn_reproduces_context_conditioned_sines():
    demos = _sine_demos([1.0, 1.25, 1.5, 1.75, 2.0])
    cesn = darc.CESN(1, 0, 1, n_reservoir=300, leak=0.2, spectral_radius=0.95, ridge=1e-8,
                     context_scale=0.5, seed=2).fit(demos)
    cesn.reset(5)
    out = np.array([cesn.step(np.array([[f] for f in (1.0, 1.25, 1.5, 1.75, 2.0)]))[:, 0]
                    for _ in range(60)])
    target = np.stack([d["trajectory"][:, 0] for d in demos], axis=1)
    assert np.sqrt(np.mean((out - target) ** 2)) < 0.05


def test_cesn_bad_input_raises(tmp_path):
    cesn = darc.CESN(2, 4, 4, n_reservoir=20)
    with pytest.raises(ValueError, match="at least one demonstration"):
        cesn.fit([])
    with pytest.raises(ValueError, match="no readout"):
        cesn.step(np.zeros(2), np.zeros(4))
    demos = r2d.collect_demonstrations([(0.1, 0.1)], 10)
    cesn.fit(demos)
    cesn.reset(1)
    with pytest.raises(ValueError, match="context must be finite with shape"):
        cesn.step(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="context must be finite"):
        cesn.step(np.array([np.nan, 0.0]), np.zeros(4))
    cesn.save(tmp_path / "cesn.npz")
    loaded = darc.CESN.load(tmp_path / "cesn.npz")
    loaded.reset(1)
    cesn.reset(1)
    f = np.array([0.1, 0.2, 0.3, 0.4])
    assert np.array_equal(loaded.step(np.ones(2) * 0.1, f), cesn.step(np.ones(2) * 0.1, f))
    data = dict(np.load(tmp_path / "cesn.npz"))
    data["W_out"] = data["W_out"][:, :5]
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(ValueError, match="shape"):
        darc.CESN.load(tmp_path / "bad.npz")


def test_a_seed_gives_one_cesn_and_two_seeds_two():
    paper = PROTOCOLS["paper"]
    small = {**paper["reach"]["cesn"], "n_reservoir": 200}     # the paper's, at a third the size
    first, again, other = (darc.fit_task_cesn("reach", s, **small) for s in (0, 0, 1))
    assert first.n_feedback == 0 and first.config["seed"] == 0    # the paper's reaching CESN
    for name in ("W_x", "W_c", "W_b", "W_out"):
        assert np.array_equal(getattr(first, name), getattr(again, name))
        assert not np.allclose(getattr(first, name), getattr(other, name))
    assert darc.fit_task_cesn("obstacle", 1, n_reservoir=100).n_feedback == 4
    # The reservoir is the same with any number of BLAS threads (the saved CESN keeps only
    # what fit() computed, and rebuilds W_x from the seed).
    code = ("import darc, sys; "
            "sys.stdout.write(darc.CESN(2, 4, 4, n_reservoir=300, seed=3).W_x.tobytes().hex())")
    threads = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    seen = {subprocess.run([sys.executable, "-c", code], cwd=HERE, capture_output=True,
                           text=True, env={**os.environ, **{k: n for k in threads}},
                           timeout=120).stdout for n in ("1", "2")}
    assert len(seen) == 1 and len(next(iter(seen))) == 2 * 8 * 300 * 300


def test_one_seed_gives_each_use_its_own_random_stream(monkeypatch):
    # Every draw of a seeded run goes through ppo_numpy.random_stream(seed, k): record them.
    used, real = [], ppo.random_stream
    monkeypatch.setattr(ppo, "random_stream",
                        lambda seed, k: used.append((seed, k)) or real(seed, k))
    cesn = darc.fit_task_cesn("reach", 5, n_reservoir=20)
    darc.train("reach", darc.target_sets("reach")["test"][:4], 4, cesn=cesn, seed=5, num_envs=4,
               log_every=0, ppo_kw=dict(rollout_steps=8))
    streams = {k for seed, k in used if seed == 5}
    assert streams == {0, 1, darc.RESERVOIR, darc.AUGMENTATION, darc.GOALS}   # five uses, five
    # The reservoir is its stream's draws, and the augmentation noise is not among them.
    W = real(5, darc.RESERVOIR).uniform(-1, 1, (20, 20))
    assert np.allclose(cesn.W_x / W, (cesn.W_x / W)[0, 0])
    noise = real(5, darc.AUGMENTATION).uniform(-1, 1, 400)
    assert not np.any(np.isin(noise, W))
    assert not np.any(np.isin(noise, real(5, 0).uniform(-1, 1, 400)))     # nor PPO's weights


def test_collision_penalty_and_circle_terminal_reward_by_hand():
    # Torque baseline (no CESN) swinging the arm through the obstacle: -10 per step in collision.
    task = darc.TASKS["obstacle"]
    goal = np.array([[0.17, 0.09]])
    env = darc.TaskEnv("obstacle", goal, num_envs=1, autoreset=False)
    env.reset(options={"goal_indices": [0]})
    arm = r2d.Reacher2DVec(1, obstacle=task["obstacle"])
    arm.reset(options={"target": goal[0]})
    hits = 0
    for _ in range(4):
        _, r, _, _, info = env.step(np.array([[1.0, -0.3]]))
        by_hand, decision_hits = 0.0, 0
        for _ in range(5):
            arm.step(np.array([[1.0, -0.3]]))
            d, hit = np.linalg.norm(arm.fingertip[0] - goal[0]), arm.in_collision()[0]
            by_hand += -0.5 * d + 1.0 * (d < 0.005) - 10.0 * hit
            decision_hits += hit
        assert np.isclose(r[0], by_hand) and info["collision_steps"][0] == decision_hits
        hits += decision_hits
    assert hits > 0
    # Circle: the terminal reward of the last decision is c - eta * (mean distance to the target).
    goals = darc.circle_goals()
    env = darc.TaskEnv("circle", goals, num_envs=1, autoreset=False)
    env.reset(options={"goal_indices": [0]})
    distances, total = [], 0.0
    for _ in range(60):
        _, r, done, _, info = env.step(np.array([[0.0, 0.0]]))
        tips = info["tips"][:, 0]
        t0 = len(distances)
        distances.extend(np.linalg.norm(tips - goals[0, t0:t0 + 5], axis=1))
        total += r[0]
    assert done[0]
    d = np.array(distances)
    running = np.sum(-0.01 * d + 0.01 * (d < 0.005) - 10.0 * 0)
    assert np.isclose(total, running + 10.0 - 100.0 * d.mean())


def test_circle_goals_follow_the_circle_and_target_sets_are_sound():
    g = darc.circle_goals()[0]
    assert g.shape == (300, 2)
    assert np.allclose(np.linalg.norm(g - [0.0, 0.11], axis=1), 0.07)
    step = np.diff(np.unwrap(np.arctan2(g[:, 1] - 0.11, g[:, 0])))
    assert np.allclose(step, 2 * np.pi / 300) and np.allclose(g[-1], [0.0, 0.04])
    for task in ("reach", "obstacle"):
        sets = darc.target_sets(task)
        n = {k: len(v) for k, v in sets.items()}
        assert n["test"] == n["heldout"] == 64 and n["train"] == (50 if task == "reach" else 80)
        assert not darc.in_region(sets["test"]).any() and not darc.in_region(sets["heldout"]).any()
        assert darc.in_region(sets["train"]).all()
        assert np.min(np.linalg.norm(sets["test"][:, None] - sets["heldout"][None], axis=2)) > 0
        pd = darc.evaluate_pd(task, sets["test"])
        assert np.all(pd["final_distance"] < 0.01) and pd["collision_steps"].sum() == 0
    obstacle = darc.TASKS["obstacle"]["obstacle"]
    assert np.all(np.linalg.norm(sets["train"] - obstacle.center, axis=1) > obstacle.radius)


def test_a_task_dict_with_changed_fields_is_obeyed_everywhere():
    # A circle of another centre and radius is scored by its own circle, not the paper's.
    mine = dict(darc.TASKS["circle"], center=(-0.02, 0.12), radius=0.05, steps=100, k=10)
    goals = darc.circle_goals(mine)
    assert goals.shape == (1, 100, 2) and np.array_equal(darc.target_sets(mine)["test"], goals)
    assert np.allclose(np.linalg.norm(goals[0] - [-0.02, 0.12], axis=1), 0.05)
    outward = (goals[0] - [-0.02, 0.12]) * 1.2 + [-0.02, 0.12]     # 1 cm outside, every step
    path = np.vstack([[0.11, -0.1], outward])[None]
    assert darc.tracking_error({"paths": path}, mine) == pytest.approx(0.01, abs=1e-12)
    assert darc.tracking_error({"paths": path}, dict(mine, radius=0.06)) < 1e-12
    with pytest.raises(ValueError, match="paths must have shape"):
        darc.radial_errors(path[:, :50], mine)
    with pytest.raises(ValueError, match="tracking task"):
        darc.tracking_error({"paths": path}, "reach")
    # Steps, k and the rewards of the dict reach TaskEnv, evaluate and train; the PD and the
    # search take it too.
    cesn = darc.fit_task_cesn(dict(darc.TASKS["reach"], demo_steps=20), n_reservoir=30)
    short = dict(darc.TASKS["reach"], steps=20, k=10)
    doubled = dict(short, alpha_d=-2.0, beta_s=4.0, bonus=200.0, gamma_L=200.0)
    goal = darc.target_sets("reach")["test"][:3]
    rewards = []
    for task in (short, doubled):
        env = darc.TaskEnv(task, goal, num_envs=3, cesn=cesn, autoreset=False)
        env.reset(options={"goal_indices": np.arange(3)})
        rewards.append(sum(env.step(np.zeros((3, 2)))[1] for _ in range(2)))
        assert env.t.tolist() == [20, 20, 20]           # two decisions of 10
    assert np.allclose(rewards[1], 2 * rewards[0]) and np.any(rewards[0] != 0)
    assert darc.evaluate(darc.zero_action, short, goal, cesn=cesn)["paths"].shape == (3, 21, 2)
    assert darc.evaluate_pd(short, goal)["paths"].shape == (3, 21, 2)
    found = darc.search_contexts(short, goal, cesn, phases=2, population=2, iterations=1)
    assert found["contexts"].shape == (3, 20, 2)
    model, history = darc.train(short, goal, 8, cesn=cesn, num_envs=4, log_every=0,
                                ppo_kw=dict(rollout_steps=8))
    assert model.task["k"] == 10 and model.task["steps"] == 20 and history[-1]["episodes"] == 8
    # An obstacle and a sector of the dict decide the targets and the collisions.
    blocked = dict(darc.TASKS["reach"], obstacle=((0.0, 0.12), 0.03), sector=(60.0, 120.0))
    sets = darc.target_sets(blocked)
    angles = np.degrees(np.arctan2(sets["test"][:, 1], sets["test"][:, 0]))
    assert np.all((60 <= angles) & (angles <= 120))
    assert np.all(darc.clears(sets["test"], darc.task_spec(blocked)["obstacle"], 0.005))
    swing = darc.evaluate(lambda obs: np.tile([1.0, 0.0], (len(obs), 1)), blocked, goal)
    free = darc.evaluate(lambda obs: np.tile([1.0, 0.0], (len(obs), 1)), "reach", goal)
    assert swing["collision_steps"].sum() > 0 == free["collision_steps"].sum()


def test_a_task_with_a_missing_unknown_or_bad_field_is_refused_by_name():
    circle = darc.TASKS["circle"]
    for bad, match in (("reech", "unknown task 'reech': the tasks are reach, obstacle, circle"),
                       (3, "a task is a name"),
                       ({k: v for k, v in circle.items() if k != "radius"}, "missing radius"),
                       (dict(circle, colour="red"), "unknown colour"),
                       (dict(circle, center=(0.0, 0.1, 0.2)), "'center' must be two finite"),
                       (dict(circle, radius=-0.05), "'radius' must be a finite number > 0"),
                       (dict(circle, radius=float("nan")), "'radius' must be a finite"),
                       (dict(circle, k=7), "'k' \\(7\\) must divide 'steps' \\(300\\)"),
                       (dict(circle, steps=2.5), "'steps' must be a positive integer"),
                       (dict(circle, k=5.0), "'k' must be a positive integer, got 5.0"),
                       (dict(circle, center=None), "'center' must be two finite numbers"),
                       (dict(circle, gamma_L=1.0), "'gamma_L' must be None in a tracking"),
                       (dict(circle, obstacle=(0.1, 0.1)), "'obstacle' must be a reacher2d"),
                       (dict(circle, center="ab"), "'center' must be two finite"),
                       (dict(darc.TASKS["reach"], sector=(150.0, -45.0)), "low < high")):
        with pytest.raises(ValueError, match=match):
            darc.task_spec(bad)
        with pytest.raises(ValueError, match=match):
            darc.target_sets(bad)
    with pytest.raises(ValueError, match="too few demonstration targets"):
        darc.target_sets(dict(darc.TASKS["obstacle"], obstacle=((0.1, 0.06), 0.05)))
    for call in (lambda: darc.TaskEnv("reech", np.zeros((1, 2))),
                 lambda: darc.evaluate_pd("reech", np.zeros((1, 2))),
                 lambda: darc.fit_task_cesn("reech"),
                 lambda: darc.circle_goals("reach")):
        with pytest.raises(ValueError):
            call()
    assert darc.task_spec(dict(circle, obstacle=((0.15, 0.05), 0.02))) == darc.task_spec(circle)


# ---------------------------------------------------------------------------------------
# TaskEnv, evaluation, training, the search and the model file
# ---------------------------------------------------------------------------------------
# ours' PPO settings (reaching DARC's, the obstacle task's, the circle's and PPO at k = 1) on
# short runs, as the code of the committed `python darc.py` run trains them (pinned numeric
# paths): updates, the sums of the actor's, the critic's and the log std's parameters, and the
# sum of the mean returns.
OURS_TRAINING = {
    "short": [3, 4.310389518737793, -21.433029174804688, -3.1444236698854215, -19.88135931341383],
    "long": [4, 5.565483093261719, -17.431886672973633, -4.0148204196812, -92.68002584347886],
    "track": [3, 5.591104030609131, -18.02235984802246, -6.007698119098629, -19.12526996242693],
    "k1": [3, 5.700078964233398, -17.769689559936523, -1.0048951032206863, 0]}


OURS_SCRIPT = """
import json, darc
from experiments.runner.protocols import PROTOCOLS
ours, cesn, out = PROTOCOLS["ours"], darc.fit_task_cesn("reach", n_reservoir=60), {}
recipe = lambda kind: darc.RECIPES[kind]["darc"]["ppo_kw"]
for name, task, episodes, ppo_kw in (
        ("short", "reach", 400, recipe("reaching")),
        ("long", "obstacle", 60, recipe("obstacle")),
        ("track", "reach", 400, recipe("tracking")),
        ("k1", dict(darc.TASKS["reach"], k=1), 20, ours["reach"]["ppo_k1"]["ppo_kw"])):
    agent, history = darc.train(task, darc.target_sets(task)["test"][:8], episodes,
                                cesn=None if name == "k1" else cesn,
                                num_envs=16, log_every=0, ppo_kw={**ppo_kw, "rollout_steps": 256},
                                env_kw={} if name == "k1" else dict(action="context"))
    agent = agent.agent      # the PPO inside the trained darc.Model
    out[name] = [len(history), float(agent.actor.params.sum()), float(agent.critic.params.sum()),
                 float(agent.log_std.sum()),
                 sum(h["mean_return"] for h in history if h["mean_return"] == h["mean_return"])]
print(json.dumps(out))
"""


@pytest.mark.skipif(not PINS_APPLY, reason="the pinned paths need an x86-64 CPU with AVX2")
def test_ours_ppo_settings_train_bit_for_bit_as_committed():
    run = subprocess.run([sys.executable, "-c", OURS_SCRIPT], cwd=HERE, capture_output=True,
                         text=True, timeout=120, env={**os.environ, **reproduce.NUMERIC_PINS})
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout.splitlines()[-1]) == OURS_TRAINING   # after train's notes


def test_task_env_actions_give_the_hand_computed_contexts_and_rewards():
    demos = r2d.collect_demonstrations([(0.12, 0.05), (0.1, 0.1)], 50)
    cesn = darc.CESN(2, 4, 4, n_reservoir=50, seed=0).fit(demos, augment="paper")
    goal = np.array([[0.12, 0.05]])
    script = [np.array([[0.3, -0.2]]), np.array([[-0.5, 0.9]])]
    offsets = [0.5 * script[0], np.clip(0.5 * script[0] + 0.5 * script[1], -1, 1)]
    by_hand_contexts = {   # the context of each of the two decisions, by hand
        "context": [0.21 * a for a in script],
        "offset": [goal + 0.2 * a for a in script],
        "increment": [goal + 0.2 * o for o in offsets],
        "alone": [goal, goal]}
    paid = 0
    for action, contexts in by_hand_contexts.items():
        kw = {"alone": dict(action="offset"), "increment": dict(action="increment", delta=0.5)}.get(
            action, dict(action=action))
        env = darc.TaskEnv("reach", goal, num_envs=1, cesn=cesn, autoreset=False, **kw)
        env.reset(options={"goal_indices": [0]})
        rewards, tips, seen = [], [env.arms.fingertip[0]], []
        for a in script if action != "alone" else [np.zeros((1, 2))] * 2:
            obs, r, done, _, info = env.step(a)
            rewards.append(r[0])
            tips.extend(info["tips"][:, 0])
            seen.append(info["contexts"][:, 0])
        assert done[0] and len(tips) == 51 and obs.shape == (1, env.obs_dim)
        assert env.obs_dim == 12 + 2 * (action == "increment")
        # Replay by hand: the same CESN (its float32 closed loop) with the context held for 25
        # steps, the same arm.
        arm, loop = r2d.Reacher2DVec(1), cesn.closed_loop()
        arm.reset(options={"target": goal[0]})
        loop.reset(1)
        by_hand, path, tip = [0.0, 0.0], 0.0, arm.fingertip[0]
        for t in range(50):
            context = contexts[t // 25]
            assert np.allclose(seen[t // 25][t % 25], context, rtol=0, atol=1e-15)
            u = loop.step(context, np.hstack([arm.q, arm.qdot]))[:, 2:]
            arm.step(np.clip(u, -1, 1))
            assert np.allclose(arm.fingertip[0], tips[t + 1])
            path += np.linalg.norm(arm.fingertip[0] - tip)
            tip = arm.fingertip[0]
            d = np.linalg.norm(tip - goal[0])
            by_hand[t // 25] += -1.0 * d + 2.0 * (d < 0.005)       # alpha r_d + beta r_s
        if d < 0.01:                                                # terminal c - gamma L
            by_hand[1] += 100.0 - 100.0 * path
            paid += 1
        assert np.allclose(rewards, by_hand)
        assert np.isclose(info["path_length"][0], path)
    assert paid >= 1      # the CESN alone reaches its training target
    # The float32 closed loop drives the arm as the float64 CESN does, to its rounding.
    loop = cesn.closed_loop()
    assert loop.W_x.dtype == np.float32 and cesn.W_x.dtype == np.float64
    c, f = np.array([[0.12, 0.05]]), np.zeros((1, 4))
    cesn.reset(1), loop.reset(1)
    for _ in range(50):
        y64, y32 = cesn.step(c, f), loop.step(c, f)
    assert y32.dtype == np.float32 and np.abs(y64 - y32).max() < 1e-5


def test_context_action_of_the_target_is_the_cesn_alone_and_bad_options_raise():
    cesn = darc.fit_task_cesn("reach", n_reservoir=60)
    goals = darc.target_sets("reach")["test"][:6]
    alone = darc.evaluate(darc.zero_action, "reach", goals, cesn=cesn)
    box = darc.evaluate(lambda obs: goals / darc.ARM_REACH, "reach", goals, cesn=cesn,
                        env_kw=dict(action="context"))
    assert np.allclose(box["paths"], alone["paths"], rtol=0, atol=1e-9)
    assert np.allclose(box["contexts"], goals[:, None], rtol=0, atol=1e-15)
    # The offset is TaskEnv's default with a CESN; the paper's box holds the whole workspace.
    assert darc.TaskEnv("reach", goals, cesn=cesn).action == "offset"
    stretched = r2d.forward_kinematics(np.array([[0.7, 0.0], [-2.0, 0.0]]))
    assert np.allclose(np.linalg.norm(stretched, axis=1), darc.ARM_REACH)   # the arm's reach
    for bad, match in ((dict(action="torque"), "action must be one of"),
                       (dict(action="increment"), "delta"),
                       (dict(action="offset", delta=0.5), "delta"),
                       (dict(action="increment", delta=3.0), "delta"),
                       (dict(action="increment", delta=0.0), "delta")):
        with pytest.raises(ValueError, match=match):
            darc.TaskEnv("reach", goals, cesn=cesn, **bad)
    with pytest.raises(ValueError, match="None without one"):
        darc.TaskEnv("reach", goals, action="offset")     # the torque baseline has no context


def test_search_returns_each_goals_best_candidate_and_never_loses_to_the_cesn_alone(
        monkeypatch):
    cesn = darc.fit_task_cesn("reach", n_reservoir=60)
    goals = darc.target_sets("reach")["test"][:6]
    # Every candidate the search plays, with its outcome (evaluate's calls, recorded).
    played, evaluate = [], darc.evaluate
    def spy(policy, task, goals_, **kw):
        actions = []
        out = evaluate(lambda obs: actions.append(policy(obs)) or actions[-1], task, goals_, **kw)
        played.append((np.stack(actions, 1), out["final_distance"]))
        return out
    monkeypatch.setattr(darc, "evaluate", spy)
    found = darc.search_contexts("reach", goals, cesn, phases=1, population=8, iterations=2)
    monkeypatch.undo()
    plans = np.concatenate([p.reshape(6, -1, 2, 2) for p, _ in played[:-1]], axis=1)
    misses = np.concatenate([d.reshape(6, -1) for _, d in played[:-1]], axis=1)
    best = np.argmin(misses, axis=1)
    assert found["rollouts"] == 16 and plans.shape == (6, 16, 2, 2)
    assert np.array_equal(found["plan"][:, 0], plans[np.arange(6), best, 0])
    # replayed alone, in a batch of 6, not 48: the float32 closed loop's rounding differs
    assert np.allclose(found["final_distance"], misses.min(axis=1), rtol=0, atol=1e-5)
    # its noise is its own stream, not the test or held-out targets' (default_rng(0) and (1))
    for seed in (0, 1):
        first = played[0][0].reshape(6, 8, 2, 2)[:, 1:, 0] / 0.5       # init_std 0.5, mean 0
        drawn = np.random.default_rng(seed).standard_normal((6, 8, 1, 2))[:, 1:, 0]
        assert not np.allclose(np.clip(first, -2, 2), np.clip(drawn, -2, 2))
    more = darc.search_contexts("reach", goals, cesn, phases=2, population=8, iterations=3)
    alone = darc.evaluate(darc.zero_action, "reach", goals, cesn=cesn)["final_distance"]
    # a = 0 (the CESN alone) is a candidate of the first iteration: the search never loses to it
    assert more["rollouts"] == 24 and np.all(more["final_distance"] <= alone + 1e-12)
    assert np.any(more["final_distance"] < alone - 1e-3)
    # hold: one phase of one decision, then the CESN alone (a = 0: the context is the target)
    first = darc.search_contexts("reach", goals, cesn, phases=1, hold=1, population=4,
                                 iterations=1)
    assert np.allclose(first["contexts"][:, 25:], goals[:, None], rtol=0, atol=1e-15)
    assert not np.allclose(first["contexts"][:, :25], goals[:, None])
    # With the paper's mapping the search starts at the CESN alone, a = target / REACH.
    box = darc.search_contexts("reach", goals, cesn, phases=2, population=4, iterations=1,
                               env_kw=dict(action="context"))
    assert np.all(box["final_distance"] <= alone + 1e-9)
    for bad in (dict(phases=3), dict(phases=0), dict(population=1), dict(iterations=0),
                dict(phases=2, hold=2)):
        with pytest.raises(ValueError):
            darc.search_contexts("reach", goals, cesn, **bad)


def test_success_curve_is_recorded_with_the_mean_action_and_ends_at_evaluate():
    sets = darc.target_sets("reach")
    cesn = darc.fit_task_cesn("reach", n_reservoir=60)
    settings = reproduce.run_settings("ours", "reach", episodes=1200)["darc"]
    run = reproduce.run_model("reach", darc.task_spec("reach"), "darc", 0, cesn, sets, settings)
    episodes, successes = np.array(run["curve"]).T
    assert len(episodes) >= 5 and np.all(np.diff(episodes) > 0) and episodes[-1] <= 1200
    assert successes[-1] == np.sum(run["test"]["final_distance"] < darc.SUCCESS_RADIUS)
    summary = reproduce.summarize(darc.task_spec("reach"), [run])
    assert summary["darc"]["success_curve"][-1] == [int(episodes[-1]), summary["darc"]["success"]]


def test_increment_actions_integrate_the_context_and_extend_the_observation():
    cesn = darc.fit_task_cesn("reach", n_reservoir=60)
    goals = darc.target_sets("reach")["test"][:4]
    env = darc.TaskEnv("reach", goals, num_envs=4, cesn=cesn, action="increment", delta=0.25,
                       time_left=True)
    obs, _ = env.reset(options={"goal_indices": np.arange(4)})
    assert obs.shape == (4, r2d.OBS_DIM + 3) and np.allclose(obs[:, -1], 1.0)
    obs, *_ = env.step(np.full((4, 2), 0.8))
    assert np.allclose(env.summed_offset, 0.2) and np.allclose(obs[:, 12:14], 0.2)
    assert np.allclose(obs[:, -1], 0.5)
    zero = darc.evaluate(lambda obs: np.zeros((4, 2)), "reach", goals, cesn=cesn,
                         env_kw=dict(action="increment", delta=0.25, time_left=True))
    alone = darc.evaluate(darc.zero_action, "reach", goals, cesn=cesn)
    assert np.allclose(zero["paths"], alone["paths"])       # a = 0 is the CESN alone here too
    for bad in (0.0, 3.0):
        with pytest.raises(ValueError, match="delta"):
            darc.TaskEnv("reach", goals, cesn=cesn, action="increment", delta=bad)


def test_focus_draws_unsolved_goals_more_and_tracks_success():
    goals = darc.target_sets("reach")["test"][:4]
    env = darc.TaskEnv("reach", goals, num_envs=8, focus=0.9, seed=0)
    env.success_rate[:] = [1.0, 1.0, 1.0, 0.0]
    share = np.mean(env._draw(20000) == 3)
    assert share == pytest.approx(1.0 / 1.3, abs=0.01)       # weights 0.1, 0.1, 0.1, 1
    env.reset(options={"goal_indices": np.array([0, 0, 1, 1, 2, 2, 3, 3])})
    env.success_rate[:] = 1.0
    for _ in range(env.steps // env.k):                       # no torque: no goal is reached
        env.step(np.zeros((8, 2)))
    # each goal ended two episodes at once: two steps of the average toward 0 from 1
    assert np.allclose(env.success_rate, 0.8 ** 2)
    assert np.array_equal(darc.TaskEnv("reach", goals, seed=5)._draw(50),
                          ppo.random_stream(5, darc.GOALS).integers(4, size=50))   # uniform
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="focus"):
            darc.TaskEnv("reach", goals, focus=bad)


def test_task_env_has_gymnasiums_spaces_reset_and_step():
    goals = darc.target_sets("reach")["test"][:3]
    env = darc.TaskEnv("reach", goals, num_envs=2, seed=0, time_left=True, autoreset=False)
    assert env.single_observation_space.shape == (r2d.OBS_DIM + 1,)
    assert env.observation_space.shape == (2, r2d.OBS_DIM + 1)
    assert env.single_action_space.shape == (2,) and env.action_space.shape == (2, 2)
    assert np.array_equal(env.action_space.low, -np.ones((2, 2)))
    obs, info = env.reset(seed=3, options={"goal_indices": [2, 0]})
    assert info == {} and np.array_equal(obs[:, 8:10], goals[[2, 0]])
    assert env.observation_space.contains(obs)
    out = env.step(env.action_space.sample())
    assert len(out) == 5 and out[0].shape == (2, r2d.OBS_DIM + 1)
    assert out[1].shape == out[2].shape == out[3].shape == (2,) and not out[2].any()
    env.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="call reset"):      # ended, and no autoreset
        env.step(np.zeros((2, 2)))
    drawn = [env.reset(seed=7)[0][:, 8:10].tolist() for _ in range(2)]   # a seed replays
    assert drawn[0] == drawn[1]
    for bad in ({"goal_indices": [0, 3]}, {"goal_indices": [0]}, {"goal_indices": [0.0, 1.0]},
                {"goals": [0, 1]}):
        with pytest.raises(ValueError, match="goal_indices"):
            env.reset(options=bad)
    env.close()
    for bad, says in ((np.zeros((0, 2)), r"got \(0, 2\)"), (np.full((2, 2), np.nan), "NaN"),
                      (np.zeros((2, 3)), r"got \(2, 3\)"), (np.zeros((2, 7, 2)), r"\(2, 7, 2\)"),
                      ([[0.1, 0.1], [0.1]], "numbers of shape"), ([0.0, 0.15], r"\[\[x, y\]\]")):
        with pytest.raises(ValueError, match="goals must.*" + says):
            darc.TaskEnv("reach", bad)
    with pytest.raises(ValueError, match="goals must"):      # not num_envs, which it derives
        darc.evaluate(darc.zero_action, "reach", np.zeros((0, 2)))
    with pytest.raises(ValueError, match="cesn must be a fitted darc.CESN"):
        darc.TaskEnv("reach", goals, cesn="cesn")
    with pytest.raises(ValueError, match="needs at least one demonstration"):
        darc.CESN(2, 4, 4, n_reservoir=10).fit([1, 2, 3])
    for bad in (0, -2, 2.5):
        with pytest.raises(ValueError, match="num_envs"):
            darc.TaskEnv("reach", goals, num_envs=bad)
    # Goals go in where the arm can take them: in reach, outside the obstacle; each refused by
    # its index and (x, y), in metres (a target in centimetres is out of reach).
    for task, bad, says in (("reach", [[0.1, 0.1], [0.5, 0.5]], r"goal 1 at \(0.5, 0.5\) m is "
                             "out of the arm's reach"), ("reach", [[5.0, 10.0]], "goal 0 at"),
                            ("obstacle", [[0.15, 0.05]], "goal 0 at \\(0.15, 0.05\\) m is "
                             "inside the obstacle")):
        for call in (lambda: darc.TaskEnv(task, bad), lambda: darc.evaluate_pd(task, bad),
                     lambda: darc.train(task, bad, 1)):
            with pytest.raises(ValueError, match=says):
                call()
    for bad in (0, -5, 2.5):
        with pytest.raises(ValueError, match="episodes must be a positive integer"):
            darc.train("reach", goals, bad)


def test_a_model_is_one_file_that_evaluates_alone_and_refuses_other_options(tmp_path):
    cesn = darc.fit_task_cesn("reach", n_reservoir=30)
    goals = darc.target_sets("reach")["test"][:4]
    for net, env_kw in ((cesn, dict(action="context")), (None, dict(time_left=True))):
        model, _ = darc.train("reach", goals, 16, cesn=net, num_envs=4, log_every=0,
                              env_kw=env_kw, ppo_kw=dict(rollout_steps=16))
        model.save(tmp_path / "model.npz")
        loaded = darc.load_model(tmp_path / "model.npz")
        assert loaded.options == model.options and loaded.task["k"] == 25
        assert loaded.task == darc.task_spec("reach")
        ran = darc.evaluate(model.act, "reach", goals, cesn=net, env_kw=env_kw)
        assert np.array_equal(loaded.evaluate(goals)["paths"], ran["paths"])
    # A task of one's own travels in the file too, its k with it (k is the task's alone).
    mine = dict(darc.TASKS["circle"], center=(-0.02, 0.12), radius=0.05, k=1)
    own = darc.Model(model.agent, mine, None, dict(time_left=True))
    own.save(tmp_path / "own.npz")
    assert darc.load_model(tmp_path / "own.npz").task == darc.task_spec(mine)
    with pytest.raises(ValueError, match="the agent observes"):     # options that do not fit
        darc.Model(model.agent, "reach", None, {})


def test_truncated_or_foreign_files_are_refused_clearly(tmp_path):
    cesn = darc.fit_task_cesn("reach", n_reservoir=20)
    agent = ppo.PPO(4, 2, hidden=(8,))
    cesn.save(tmp_path / "cesn.npz")
    agent.save(tmp_path / "agent.npz")
    darc.Model(ppo.PPO(r2d.OBS_DIM, 2, hidden=(8,)), "reach").save(tmp_path / "model.npz")
    for name, load, writer in (("cesn", darc.CESN.load, "CESN.save"),
                               ("agent", ppo.PPO.load, "PPO.save"),
                               ("model", darc.load_model, "Model.save")):
        whole = (tmp_path / f"{name}.npz").read_bytes()
        (tmp_path / "cut.npz").write_bytes(whole[:len(whole) // 2])
        (tmp_path / "text.npz").write_text("not numbers")
        for bad in ("cut.npz", "text.npz"):
            with pytest.raises(ValueError, match=f"not a file written by {writer}") as e:
                load(tmp_path / bad)
            assert "pickle" not in str(e.value)      # NumPy's advice for pickles misleads here
    with pytest.raises(ValueError, match="not a file written by Model.save"):
        darc.load_model(tmp_path / "cesn.npz")        # a CESN is not a model
    # The CESN file keeps a checksum of the weights load() regenerates from the seed.
    data = dict(np.load(tmp_path / "cesn.npz"))
    data["checksum"] = np.array("0" * 64)
    np.savez(tmp_path / "other.npz", **data)
    with pytest.raises(ValueError, match="checksum"):
        darc.CESN.load(tmp_path / "other.npz")


def test_the_docstring_example_runs_in_a_folder_of_the_three_files_and_prints_its_numbers(
        tmp_path):
    import re
    import textwrap
    doc = darc.__doc__
    example = textwrap.dedent(doc[doc.index("    import os"):])
    promised = [int(n) for n in re.findall(r"# (?:the CESN alone|DARC): (\d+) of the 64", example)]
    assert len(promised) == 2
    for name in ("darc.py", "reacher2d.py", "ppo_numpy.py"):
        shutil.copy(os.path.join(HERE, name), tmp_path)
    # Its last comment's promise: the saved file alone evaluates as the model did.
    script = example + ('\nprint(darc.successes(darc.load_model("reach_darc.npz")'
                        '.evaluate(goals)))\n')
    (tmp_path / "example.py").write_text(script)
    # Nothing set in the environment: the example pins NumPy itself.
    clean = {k: v for k, v in os.environ.items() if k not in reproduce.NUMERIC_PINS
             and k not in ("PYTHONPATH", "NPY_DISABLE_CPU_FEATURES")}
    run = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300, env=clean)
    assert run.returncode == 0, run.stderr[-2000:]
    printed = [int(line) for line in run.stdout.split("\n") if line.strip().isdigit()]
    assert len(printed) == 3 and printed[2] == printed[1]
    assert set(os.listdir(tmp_path)) - {"__pycache__"} == {
        "darc.py", "reacher2d.py", "ppo_numpy.py", "example.py", "reach_darc.npz"}
    if PINS_APPLY:      # elsewhere (no AVX2) NumPy takes other paths, and PPO other numbers
        assert printed[:2] == promised, run.stdout


def test_darc_works_copied_with_the_arm_and_the_ppo_alone(tmp_path):
    for name in ("darc.py", "reacher2d.py", "ppo_numpy.py"):
        shutil.copy(os.path.join(HERE, name), tmp_path)
    code = ("import darc; cesn = darc.fit_task_cesn('reach', n_reservoir=40); "
            "goals = darc.target_sets('reach')['test'][:4]; "
            "agent, history = darc.train('reach', goals, 64, cesn=cesn, num_envs=8, log_every=0, "
            "ppo_kw=dict(rollout_steps=64)); "
            "print(darc.successes(agent.evaluate(goals)), len(history))")
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120, env={**os.environ, "PYTHONPATH": ""})
    assert run.returncode == 0, run.stderr[-2000:]
    # the copies compute what the project's files compute, in a process like this one
    here = subprocess.run([sys.executable, "-c", code], cwd=HERE, capture_output=True,
                          text=True, timeout=120)
    assert run.stdout == here.stdout and run.stdout.split()[-1] == "2"     # 2 updates


def test_readme_tables_reads_its_figures_from_the_committed_files(tmp_path):
    from experiments.docs import readme_tables
    files = ["summary.json", "paper/summary.json", "sweeps/fair_baseline.jsonl",
             "sweeps/mujoco_check.jsonl", "sweeps/appendix_table.md"]
    for name in files:        # a copy of what the generator reads, then changed
        (tmp_path / "results" / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(os.path.join(HERE, "results", name), tmp_path / "results" / name)
    assert readme_tables.blocks(tmp_path) == readme_tables.blocks()
    path = lambda name: tmp_path / "results" / name
    ours, paper = (json.loads(path(n).read_text()) for n in ("summary.json", "paper/summary.json"))
    paper["reach"]["darc"]["success"] = 3
    paper["obstacle"]["settings"]["darc"]["ppo_kw"]["fixed_std"] = 0.2
    paper["circle"]["settings"]["darc"].update(num_envs=30)
    paper["circle"]["settings"]["darc"]["ppo_kw"]["rollout_steps"] = 30 * 60
    ours["circle"]["settings"]["seeds"] = 5
    ours["obstacle"]["settings"]["cesn"]["ridge"] = 0.3
    ours["reach"]["settings"]["darc"]["env_kw"]["delta"] = 0.5
    ours["reach"]["settings"]["darc"]["episodes"] = 30_000
    ours["reach"]["ppo"]["success"] = 120               # ours' PPO first on reaching
    for name, summary in (("summary.json", ours), ("paper/summary.json", paper)):
        path(name).write_text(json.dumps(summary))
    fair = [json.loads(line) for line in path("sweeps/fair_baseline.jsonl").open()]
    for row in fair:
        row["test"] += 2 if (row["config"], row["seed"]) == ("ppo", 0) else 0
    path("sweeps/fair_baseline.jsonl").write_text("".join(json.dumps(r) + "\n" for r in fair))
    checks = [json.loads(line) for line in path("sweeps/mujoco_check.jsonl").open()]
    moved = next(r for r in checks if r["protocol"] == "ours" and r["model"] == "darc")
    moved["mujoco"]["success"] = moved["pymunk"]["success"] - 2
    path("sweeps/mujoco_check.jsonl").write_text("".join(json.dumps(r) + "\n" for r in checks))
    appendix = path("sweeps/appendix_table.md").read_text()
    for old, new in (("| [1.26, 2.15], ±0.04 |", "| [1.3, 2.15], ±0.05 |"),
                     ("| obstacle | 303, 53 | 307, 36 |", "| obstacle | 303, 53 | 307, 40 |")):
        assert old in appendix
        appendix = appendix.replace(old, new)
    path("sweeps/appendix_table.md").write_text(appendix)
    before, after = readme_tables.blocks(), readme_tables.blocks(tmp_path)
    for name, was, now in (
            ("results", "2, 4 and 3 seeds, each",
             "2, 4 and 3 seeds (ours: 2, 4 and 5 seeds), each"),
            ("results", "ours moves by one target at most", "ours moves by two targets at most"),
            ("results", "| darc | 77/128 | 0/128 (0) |", "| darc | 77/128 | 3/128 (0) |"),
            ("results", "this DARC reaches 0/128 and", "this DARC reaches 3/128 and"),
            ("results", "a fixed std of 0.1 (2 cm of context)", "a fixed std of 0.2 (4 cm of"),
            ("results", "ours puts DARC first on every task, as the paper does (but its PPO last "
                        "on every task)", "ours puts DARC first only on the obstacle task and the "
                                          "circle (but its PPO last on the obstacle task and the"),
            ("settings", "a fixed std 0.1 falling", "a fixed std 0.2 falling"),
            ("settings", "(circle: 33 envs × 60)", "(circle: 30 envs × 60)"),
            ("settings", "ridge 1 (obstacle 0.1)", "ridge 1 (obstacle 0.3)"),
            ("settings", "(d = 1, obstacle 0.25; circle: set)", "(d = 0.5, obstacle 0.25;"),
            ("settings", "| 20k / 15k / 6k |", "| 30k / 15k / 6k, PPO 20k / 15k / 6k |"),
            ("settings", "2 seeds: 7 + 0 /128;", "2 seeds: 9 + 0 /128;"),
            ("settings", "q2 in [1.26, 2.15], q̇1 ≤ 5.95, so ± 5 % noise is ± 0.04 rad",
                         "q2 in [1.3, 2.15], q̇1 ≤ 5.95, so ± 5 % noise is ± 0.05 rad"),
            ("settings", "36 obstacle test targets, not 53", "40 obstacle test targets, not 53")):
        text = " ".join(after[name].split())         # the prose, its lines joined
        assert was in " ".join(before[name].split()) and was not in text, was
        assert now in text, now
    # --write changes the blocks and nothing else.
    readme = open(os.path.join(HERE, "README.md")).read()
    rewritten = readme_tables.write(readme, tmp_path)
    outside = lambda text: re.sub(r"<!-- readme_tables: .*?<!-- end -->", "", text, flags=re.S)
    assert rewritten != readme and outside(rewritten) == outside(readme)
    assert readme_tables.write(rewritten) == readme


# ---------------------------------------------------------------------------------------
# The runner: experiments/runner/ (python darc.py, its settings, its pinned runs)
# ---------------------------------------------------------------------------------------
def test_the_paper_protocols_std_falls_from_its_initial_std_over_each_run():
    # The schedule is a rule the runner resolves after the budget: the quick run's std falls
    # over the quick run, the full run's over the full run.
    from experiments.runner.protocols import PAPER_STD
    for task, quick in ((t, q) for t in PROTOCOLS["paper"] for q in (False, True)):
        spec = reproduce.run_settings("paper", task, quick=quick)
        for model in ("darc", "ppo"):
            steps, k = darc.TASKS[task]["steps"], darc.TASKS[task]["k"]
            decisions = spec[model]["episodes"] * steps // k
            agent = ppo.PPO(4, 2, **spec[model]["ppo_kw"])
            stds = []
            for steps in (0, decisions // 2, decisions - 1):   # the last: its last rollout's
                agent.total_steps = steps
                stds.append(agent.current_std())
            assert stds[0] == PAPER_STD > stds[1] > stds[2], (task, model)
            assert np.isclose(stds[2], PAPER_STD / 6, atol=1e-6), (task, model)


def test_a_run_into_the_committed_results_is_refused_before_it_trains(capsys):
    before = {p: os.path.getmtime(os.path.join(HERE, p))
              for p in ("results/summary.json", "results/paper/summary.json")}
    # The command as a newcomer types it, in a fresh process: refused, with no traceback.
    run = subprocess.run([sys.executable, "darc.py", "reach", "--quick", "--models", "cesn",
                          "--out", "results"], cwd=HERE, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr[-2000:]
    assert "committed" in run.stderr and "--overwrite" in run.stderr
    for out, extra in (("results/", ["--overwrite"]), (os.path.join("results", "paper"), [])):
        with pytest.raises(SystemExit) as stop:
            reproduce.main(["reach", "--quick", "--models", "cesn", "--out", out, *extra])
        assert stop.value.code == 2 and "committed" in capsys.readouterr().err
    assert before == {p: os.path.getmtime(os.path.join(HERE, p)) for p in before}
    with pytest.raises(ValueError, match="committed"):
        reproduce.check_out(os.path.join(HERE, "results"), "ours", full=True, overwrite=False)
    with pytest.raises(ValueError, match="committed"):   # the paper protocol's run is not ours'
        reproduce.check_out(os.path.join(HERE, "results"), "paper", full=True, overwrite=True)
    reproduce.check_out(os.path.join(HERE, "results"), "ours", full=True, overwrite=True)


def test_load_trained_reproduces_the_committed_reaching_success(tmp_path):
    # Evaluated as in the run: a fresh process with the pins and one BLAS thread, like a worker.
    for results in ("results", os.path.join("results", "paper")):
        code = ("import numpy as np, darc, sys; from experiments.runner import reproduce; "
                "t = reproduce.load_trained('reach', sys.argv[1]); "
                "goals = darc.target_sets('reach')['test']; "
                "print(sum(darc.successes(m.evaluate(goals)) for m in t['darc']))")
        run = subprocess.run([sys.executable, "-c", code, results], cwd=HERE,
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
        with open(os.path.join(HERE, results, "summary.json")) as f:
            assert int(run.stdout.split()[-1]) == json.load(f)["reach"]["darc"]["success"]
    with pytest.raises(ValueError, match="no trained models"):
        reproduce.load_trained("reach", str(tmp_path))
    (tmp_path / "summary.json").write_text(json.dumps({"obstacle": {}}))   # no reaching run
    with pytest.raises(ValueError, match="no trained models for 'reach'"):
        reproduce.load_trained("reach", str(tmp_path))
    with pytest.raises(ValueError, match="takes a task's name"):
        reproduce.load_trained(darc.TASKS["reach"], "results")


def test_animate_writes_a_gif_with_the_frames_asked_for(tmp_path):
    from PIL import Image      # Pillow comes with matplotlib
    cesn = darc.fit_task_cesn("reach", n_reservoir=60)
    goals = darc.target_sets("reach")["test"][:2]
    results = {"pd": darc.evaluate_pd("reach", goals),
               "darc": darc.evaluate(lambda obs: np.full((2, 2), 0.5), "reach", goals, cesn=cesn,
                                     env_kw=dict(action="offset"))}
    assert results["darc"]["contexts"].shape == (2, 50, 2)
    assert np.allclose(results["darc"]["contexts"], goals[:, None] + 0.1)
    n = figures.animate("reach", results, goals, str(tmp_path / "a.gif"), episodes=(0, 1),
                        stride=5)
    assert n == 22
    with Image.open(tmp_path / "a.gif") as gif:
        assert gif.n_frames == 22


def test_workers_load_numpy_pinned_and_a_process_that_loaded_it_first_is_not():
    with reproduce.worker_pool(2) as pool:
        seen = pool.apply(reproduce.numeric_environment)
    assert seen["pinned"] == PINS_APPLY
    assert {name: seen["env"][name] for name in reproduce.NUMERIC_PINS} == reproduce.NUMERIC_PINS
    if PINS_APPLY:   # NumPy's AVX-512 loops are off, whatever the CPU has
        assert not {"X86_V4", "AVX512_ICL", "AVX512_SPR"} & set(seen["simd"])
    first = ("import numpy, json; from experiments.runner import reproduce; "
             "print(json.dumps(reproduce.numeric_environment()))")
    env = {k: v for k, v in os.environ.items() if k not in reproduce.NUMERIC_PINS}
    run = subprocess.run([sys.executable, "-c", first], cwd=HERE, capture_output=True,
                         text=True, env=env, timeout=60)
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout)["pinned"] is False


def _summary_without_timings(entry):
    timings = ("seconds", "train_seconds")
    if isinstance(entry, dict):
        return {k: _summary_without_timings(v) for k, v in entry.items() if k not in timings}
    return entry


@slow
def test_the_command_runs_a_task_end_to_end(tmp_path):
    # The README's main command on one task at a small budget, in a fresh process.
    out = tmp_path / "results"
    run = subprocess.run([sys.executable, "darc.py", "reach", "--quick", "--episodes", "200",
                          "--out", str(out)], cwd=HERE, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    lines = run.stdout.splitlines()
    assert lines[:2] == [f"note: reach {m} trains 128 episodes, not 200: PPO trains whole updates"
                         for m in ("darc", "ppo")]       # 256 decisions an update, 2 an episode
    assert lines[2].startswith("numeric environment of the workers: {")
    assert "| darc |" in run.stdout
    entry = json.loads((out / "summary.json").read_text())["reach"]
    keys = {"success", "n", "final_distance_mean", "final_distance_sem", "path_length_mean",
            "path_length_sem", "collision_steps", "train_episodes", "train_seconds"}
    for model in ("pd", "cesn", "search", "darc", "ppo"):
        assert keys <= set(entry[model]), model
    assert "ppo_k1" not in entry                           # trained only on request
    assert entry["darc"]["heldout_n"] == 64 and entry["search"]["rollouts_per_target"] == 8
    for model in ("darc", "ppo"):    # every PPO update's std, KL and policy steps
        (history,) = entry[model]["history"]
        assert set(history) == set(reproduce.HISTORY)
        assert len(set(map(len, history.values()))) == 1
        assert np.all(np.diff(history["episodes"]) >= 0) and all(s > 0 for s in history["std"])
        assert len(entry[model]["success_curve"]) >= 1
    assert entry["environment"]["pinned"] == PINS_APPLY
    assert all(w["pinned"] == PINS_APPLY for w in entry["environment"]["workers"])
    assert entry["settings"]["darc"]["env_kw"] == json.loads(json.dumps(
        reproduce.run_settings("ours", "reach", quick=True)["darc"]["env_kw"]))
    assert len(list(out.glob("*.png"))) == 4 and (out / "reach.gif").exists()
    trained = reproduce.load_trained("reach", str(out))     # every trained model is kept
    assert all(len(trained[m]) == 1 for m in ("cesn", "darc", "ppo"))


def test_the_command_refuses_what_a_protocol_lacks_before_anything_runs(tmp_path, capsys):
    for bad, says in ((["reach", "--models", "darc,sac"], "--models"),
                      (["reach", "--models", ""], "--models"),
                      (["reach", "--protocol", "mine"], "--protocol"),
                      (["circle", "--models", "search"], "no search on 'circle'"),
                      (["--protocol", "paper", "--models", "ppo_k1"], "--models"),
                      (["reach", "--episodes", "0"], "must be positive")):
        with pytest.raises(SystemExit) as stop:     # in this process: argparse's exit
            reproduce.main(["--quick", *bad, "--out", str(tmp_path / "refused")])
        assert stop.value.code != 0 and says in capsys.readouterr().err, bad
        assert not (tmp_path / "refused").exists()


@slow
def test_pinned_runs_repeat_exactly(tmp_path):
    def reach(name):
        out = tmp_path / name
        run = subprocess.run([sys.executable, "darc.py", "reach", "--quick", "--models",
                              "cesn,darc", "--out", str(out)], cwd=HERE,
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
        return json.loads((out / "summary.json").read_text())["reach"]
    first, second = reach("a"), reach("b")
    assert _summary_without_timings(first) == _summary_without_timings(second)
    assert first["environment"]["workers"][0]["numpy"] == np.__version__


@slow
@pytest.mark.skipif(not PINS_APPLY, reason="the pinned paths need an x86-64 CPU with AVX2")
def test_the_committed_reaching_run_repeats_bit_for_bit(tmp_path):
    # `python darc.py reach` as committed in results/: every result, curve and PPO history.
    run = subprocess.run([sys.executable, "darc.py", "reach", "--out", str(tmp_path)], cwd=HERE,
                         capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stderr[-2000:]
    got = json.loads((tmp_path / "summary.json").read_text())["reach"]
    with open(os.path.join(HERE, "results", "summary.json")) as f:
        committed = json.load(f)["reach"]
    for model in ("pd", "cesn", "search", "darc", "ppo", "stage1"):
        want = _summary_without_timings(committed[model])
        assert _summary_without_timings(got[model]) == want, model


@slow
def test_every_task_of_both_protocols_runs_quick(tmp_path):
    for protocol in ("ours", "paper"):
        out = tmp_path / protocol
        run = subprocess.run([sys.executable, "darc.py", "all", "--quick", "--protocol",
                              protocol, "--out", str(out)], cwd=HERE, capture_output=True,
                             text=True, timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
        summary = json.loads((out / "summary.json").read_text())
        assert set(summary) == {"reach", "obstacle", "circle"}
        for task, entry in summary.items():
            settings = entry["settings"]
            assert settings["protocol"] == protocol and entry["seconds"] > 0
            assert set(entry) >= {"pd", "cesn", "darc", "ppo"} and "ppo_k1" not in entry
            assert ("search" in entry) == (task != "circle")
            assert entry["pd"]["n"] == (1 if task == "circle" else 64)
            spec = json.loads(json.dumps(reproduce.run_settings(protocol, task, quick=True)))
            assert settings["darc"]["env_kw"] == spec["darc"]["env_kw"]
            assert settings["augment"] == spec["cesn"]["augment"]
            assert settings["ppo"]["episodes"] == QUICK["episodes"][task]   # not the protocol's
            curve = "tracking_error_curve" if task == "circle" else "success_curve"
            assert len(entry["darc"][curve]) >= 1
            assert reproduce.load_trained(task, str(out))["protocol"] == protocol
        assert "tracking_error_sem" in summary["circle"]["darc"]
        assert len(list(out.glob("*.png"))) == 12 and len(list(out.glob("*.gif"))) == 3
    # --models runs only what it names, the models on request included
    only = tmp_path / "only"
    run = subprocess.run([sys.executable, "darc.py", "reach", "--quick", "--models",
                          "cesn,darc,ppo_k1", "--out", str(only)], cwd=HERE, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    reach = json.loads((only / "summary.json").read_text())["reach"]
    assert {m for m in reach if m in reproduce.MODELS} == {"cesn", "darc", "ppo_k1"}
    assert reach["settings"]["models"] == ["cesn", "darc", "ppo_k1"]
    assert set(reproduce.load_trained("reach", str(only))) >= {"darc", "ppo_k1"}
    # a model without a picture of its own (the search) gets the GIF and the figures
    search = tmp_path / "search"
    run = subprocess.run([sys.executable, "darc.py", "reach", "--quick", "--models", "search",
                          "--out", str(search)], cwd=HERE, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert (search / "reach.gif").exists() and (search / "reach_trajectories.png").exists()


def test_show_settings_prints_every_setting_resolved():
    run = subprocess.run([sys.executable, "darc.py", "reach", "--show-settings"], cwd=HERE,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr[-2000:]
    table = json.loads(run.stdout)["reach"]
    assert table == json.loads(json.dumps({"task": darc.task_json("reach"), "like": "reach",
                                           **reproduce.run_settings("ours", "reach")}))
    # Every PPO, TaskEnv and CESN setting is there, defaults included, as train() resolves it:
    # the recipe of the task's kind where ours' protocol says nothing.
    ppo_defaults = inspect.signature(ppo.PPO).parameters
    for model, recipe in (("darc", darc.RECIPES["reaching"]["darc"]),
                          ("ppo", darc.RECIPES["reaching"]["ppo"])):
        assert set(table[model]["ppo_kw"]) == set(ppo_defaults) - {"obs_dim", "act_dim", "seed"}
        assert table[model]["ppo_kw"]["lr_critic"] == recipe["ppo_kw"]["lr_critic"]
        assert set(table[model]["env_kw"]) == {"action", "delta", "time_left", "focus"}
        assert {**table[model]["env_kw"], **recipe["env_kw"]} == table[model]["env_kw"]
    assert table["darc"]["k"] == 25 and table["ppo_k1"]["k"] == 1
    assert table["cesn"]["ridge"] == darc.RECIPES["reaching"]["cesn"]["ridge"]
    assert table["cesn"]["n_reservoir"] == inspect.signature(darc.CESN).parameters[
        "n_reservoir"].default
    obstacle = reproduce.run_settings("ours", "obstacle")
    assert obstacle["darc"]["ppo_kw"]["lr_actor"] == ppo_defaults["lr_actor"].default
    assert obstacle["cesn"]["ridge"] == darc.RECIPES["obstacle"]["cesn"]["ridge"]
    quick = reproduce.run_settings("paper", "obstacle", quick=True)
    assert quick["seeds"] == 1 and quick["darc"]["episodes"] == QUICK["episodes"]["obstacle"]
    assert quick["search"] == {"phases": 4, **QUICK["search"]}
    assert PROTOCOLS["paper"]["obstacle"]["darc"]["episodes"] == 50_000     # left as it is


# ---------------------------------------------------------------------------------------
# The documents: the README and the notebook
# ---------------------------------------------------------------------------------------
def test_the_readmes_figures_are_what_readme_tables_writes_from_results():
    # Each generated block as `python -m experiments.docs.readme_tables --write` writes it from
    # results/ (a README that differs: run that, or change the generator, not the README).
    from experiments.docs import readme_tables
    readme = open(os.path.join(HERE, "README.md")).read()
    assert len(readme) <= 10_000
    assert readme_tables.write(readme) == readme
    for name, text in readme_tables.blocks().items():
        assert f"<!-- readme_tables: {name} -->\n{text}\n<!-- end -->\n" in readme
    with pytest.raises(ValueError, match="settings"):     # a block gone: refused, not skipped
        readme_tables.write(readme.replace("<!-- readme_tables: settings -->", ""))


@slow
def test_the_appendix_table_as_committed():
    # experiments/studies/appendix_table.py's table, as results/sweeps/appendix_table.md holds it
    # (its --rule part takes minutes: the committed file keeps that run's output).
    run = subprocess.run([sys.executable, "-m", "experiments.studies.appendix_table"], cwd=HERE,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    committed = open(os.path.join(HERE, "results", "sweeps", "appendix_table.md")).read()
    assert committed.startswith(run.stdout)


@slow
def test_the_readmes_own_task_runs_from_another_folder_and_prints_its_numbers(tmp_path):
    import re
    readme = open(os.path.join(HERE, "README.md")).read()
    section = readme[readme.index("## Reuse"):]
    block = section[section.index("```python\n") + 10:section.index("```\n", 20)]
    assert len(block.strip().splitlines()) <= 15
    promised = [float(n) for n in re.findall(r"# (?:the CESN alone|DARC): ([\d.]+) mm", block)]
    script = block + ('print(f"{darc.tracking_error(darc.load_model(\'my_circle.npz\')'
                      '.evaluate(goals), mine) * 1000:.1f} mm")\n')
    (tmp_path / "own.py").write_text(script)
    for name in ("darc.py", "reacher2d.py", "ppo_numpy.py"):     # the three files alone
        shutil.copy(os.path.join(HERE, name), tmp_path)
    run = subprocess.run([sys.executable, "own.py"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600, env={**os.environ, "PYTHONPATH": ""})
    assert run.returncode == 0, run.stderr[-2000:]
    printed = [float(line.split()[0]) for line in run.stdout.splitlines() if line.endswith(" mm")]
    assert len(printed) == 3 and printed[2] == printed[1] and printed[1] < printed[0]
    if PINS_APPLY:
        assert printed[:2] == promised, run.stdout


@slow
def test_demo_notebook_runs_headless_and_checks_each_stage_by_hand():
    import nbclient   # from requirements-dev.txt
    import nbformat
    nb = nbformat.read(os.path.join(HERE, "demo.ipynb"), as_version=4)
    tables = lambda: [o["data"]["text/markdown"] for c in nb.cells for o in c.get("outputs", [])
                      if "text/markdown" in o.get("data", {})]
    stored = tables()      # the committed runs' tables, as the committed notebook shows them
    saved = dict(os.environ)
    os.environ.pop("MPLBACKEND", None)    # the kernel's own inline backend renders the figures
    try:   # it reads the committed runs and writes nothing into the project
        nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                resources={"metadata": {"path": HERE}}).execute()
    finally:
        os.environ.clear()
        os.environ.update(saved)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count for c in code)     # every cell ran, in order
    text = "".join(o.get("text", "") for c in code for o in c.outputs)
    for shown in ("largest difference to CESN.fit",          # Eq. 3 by hand
                  "the CESN alone ends",                     # the closed loop by hand
                  "= running", "terminal",                   # one episode's rewards by hand
                  "L_CLIP", "in ppo_numpy",                  # one PPO step by hand
                  "the notebook ran in"):
        assert shown in text, shown
    mime = [key for c in code for o in c.outputs for key in o.get("data", {})]
    assert mime.count("image/gif") == 2 and mime.count("image/png") >= 10
    assert len(stored) == 6 and tables() == stored      # the notebook shows today's results/
    assert os.path.getsize(os.path.join(HERE, "demo.ipynb")) <= 1_000_000   # as committed


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--slow" in args:     # read by `slow` when pytest imports this file
        args.remove("--slow")
        os.environ["DARC_SLOW_TESTS"] = "1"
    sys.exit(pytest.main([__file__, "-q", "-p", "no:cacheprovider"] + args))
