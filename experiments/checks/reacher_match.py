"""reacher2d's Reacher joints against Gymnasium's Reacher-v5 (MuJoCo) itself: from the home
pose, the same actions in both, the joint angles compared after every control step.

Needs Gymnasium's MuJoCo environments, which the project itself never imports; in a side venv,
from the project's folder:

    d=$(mktemp -d) && python -m venv "$d" && "$d/bin/pip" install "gymnasium[mujoco]" -r requirements.txt
    "$d/bin/python" -m experiments.checks.reacher_match [TRIALS]

Random torques uniform in +-0.05 and +-0.2, 50 steps, trials whose joint 2 stays 0.1 rad off
its limit (MuJoCo's limit is soft, pymunk's hard); then a = (0.1, 0) and (1, 0) held 25 steps."""
import sys

import gymnasium
import numpy as np

import reacher2d as r2d


def mujoco_angles(env, actions):
    """Reacher-v5's joint angles (and speeds) after each action, from the home pose at rest."""
    env.reset(seed=0)
    qpos = env.unwrapped.init_qpos.copy()
    qpos[:2] = r2d.HOME_Q
    env.unwrapped.set_state(qpos, np.zeros_like(qpos))
    out = []
    for a in actions:
        env.step(np.asarray(a, np.float64))
        out.append(np.concatenate([env.unwrapped.data.qpos[:2], env.unwrapped.data.qvel[:2]]))
    return np.array(out)


def pymunk_angles(actions):
    arm = r2d.Reacher2DVec(1)
    arm.reset(options={"q": r2d.HOME_Q})
    return np.array([arm.step([a])[0][0, 4:8] for a in actions])


if __name__ == "__main__":
    trials = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    env, rng = gymnasium.make("Reacher-v5"), np.random.default_rng(0)
    for scale in (0.05, 0.2):
        worst, used = 0.0, 0
        for _ in range(trials):
            actions = rng.uniform(-scale, scale, (50, 2))
            mj, pm = mujoco_angles(env, actions), pymunk_angles(actions)
            if np.abs(mj[:, 1]).max() > r2d.JOINT2_RANGE - 0.1:
                continue
            worst, used = max(worst, np.abs(mj[:, :2] - pm[:, :2]).max()), used + 1
        print(f"random torques in +-{scale}, 50 steps, {used} trials off the limit: "
              f"max |q_pymunk - q_mujoco| = {worst:.2e} rad")
    for a1 in (0.1, 1.0):
        actions = np.tile([a1, 0.0], (25, 1))
        mj, pm = mujoco_angles(env, actions), pymunk_angles(actions)
        print(f"a = ({a1}, 0) held 25 steps: q1 turns {mj[-1, 0] - r2d.HOME_Q[0]:.3f} rad in "
              f"MuJoCo ({mj[-1, 2]:.2f} rad/s), {pm[-1, 0] - r2d.HOME_Q[0]:.3f} rad in pymunk "
              f"({pm[-1, 2]:.2f} rad/s)")
