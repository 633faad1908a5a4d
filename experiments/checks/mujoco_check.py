"""Every committed model, both protocols, run on Gymnasium's Reacher-v5 itself (MuJoCo) beside
reacher2d's pymunk arm: does what was learned on pymunk carry over to the arm it copies?

Needs Gymnasium's MuJoCo environments, which the project itself never imports; in a side venv,
from the project's folder:

    d=/tmp/mujoco-venv; python -m venv $d; $d/bin/pip install "gymnasium[mujoco]" -r requirements.txt
    $d/bin/python -m experiments.checks.mujoco_check [--out DIR] [--overwrite]

For each protocol (results/ = "ours", results/paper/ = "paper"), task and model (the PD
controller, the CESN alone, DARC, PPO on torques, ppo_k1 where committed) on the test goals
(and the held-out ones for reaching): the score on pymunk (the default arms, which must give
the committed summary.json's figure) and on MuJoCo (MujocoArms under darc.TaskEnv). Reaching:
goals ended within 1 cm and collision steps, summed over seeds; circle: the tracking error,
averaged over seeds. Writes one JSON line per row to OUT/mujoco_check.jsonl (OUT by default a
new folder in runs/; `--out results/sweeps --overwrite` refreshes the committed log) and prints
the table."""
import argparse
import json
import os
import time

from experiments.runner import reproduce  # first: its pins apply before NumPy loads

import gymnasium
import mujoco
import numpy as np

import darc
import reacher2d as r2d

PROTOCOLS = {"ours": "results", "paper": os.path.join("results", "paper")}


class MujocoArms:
    """num_envs Reacher-v5 arms with what darc.TaskEnv uses of reacher2d.Reacher2DVec: q, qdot
    and fingertip (n, 2), reset(options={"target", "reset_mask", "q"}) and step(torques) -> (obs,
    reward, terminated, truncated, info with "distance" and "collision"). obs is None: TaskEnv
    builds its own. MuJoCo has no obstacle: as pymunk's sensor, the links pass through it, and
    the collision flag is reacher2d's geometry (a link capsule overlapping the circle). The PD
    controller runs on it too (darc.evaluate_pd's arms)."""

    def __init__(self, num_envs, obstacle=None):
        # unwrapped: Reacher-v5's TimeLimit would truncate the 100- and 300-step episodes at 50
        self.envs = [gymnasium.make("Reacher-v5").unwrapped for _ in range(num_envs)]
        self.obstacle, self.target = obstacle, np.zeros((num_envs, 2))
        self.reset()

    def reset(self, seed=None, options=None):
        options = options or {}
        mask = options.get("reset_mask", np.ones(len(self.envs), bool))
        q0 = np.broadcast_to(np.asarray(options.get("q", r2d.HOME_Q), float), self.target.shape)
        if "target" in options:
            self.target[mask] = np.asarray(options["target"], float)[mask]
        for i in np.flatnonzero(mask):
            self.envs[i].reset(seed=0)
            qpos = np.concatenate([q0[i], self.target[i]])   # Reacher's own target: the goal
            self.envs[i].set_state(qpos, np.zeros_like(qpos))     # at rest, as reacher2d starts
        self._read()
        return None, {"distance": self._distance()}

    def step(self, torques):
        for env, a in zip(self.envs, np.asarray(torques, float)):
            env.step(a)
            # mj_step integrates after computing the bodies' positions: they (and Reacher-v5's own
            # fingertip observation) lag the joints by one 10 ms substep unless recomputed.
            mujoco.mj_kinematics(env.model, env.data)
        self._read()
        collision = (np.zeros(len(self.envs), bool) if self.obstacle is None
                     else r2d.obstacle_clearance(self.q, self.obstacle) < 0)
        no, distance = np.zeros(len(self.envs), bool), self._distance()
        return None, -distance, no, no.copy(), {"distance": distance, "collision": collision}

    def _read(self):    # fresh arrays every time: TaskEnv keeps the ones it is given
        self.q = np.array([env.data.qpos[:2] for env in self.envs])
        self.qdot = np.array([env.data.qvel[:2] for env in self.envs])
        self.fingertip = np.array([env.data.body("fingertip").xpos[:2] for env in self.envs])

    def _distance(self):
        return np.linalg.norm(self.fingertip - self.target, axis=1)


def check_fingertip(rng):
    """Reacher-v5's fingertip body sits where reacher2d's forward kinematics puts it."""
    arms = MujocoArms(8)
    for _ in range(20):
        arms.step(rng.uniform(-1, 1, (8, 2)))
        gap = np.abs(arms.fingertip - r2d.forward_kinematics(arms.q)).max()
        assert gap < 1e-9, f"MuJoCo's fingertip is {gap:.2e} m off reacher2d's kinematics"
    print(f"fingertip: MuJoCo's body = reacher2d.forward_kinematics(q) (max gap {gap:.1e} m)")


def run(task, model, goals, trained, arms):
    """One result (evaluate()'s dict) per seed of a model on goals, on the given arms."""
    if model == "pd":
        return [darc.evaluate_pd(task, goals, arms=arms)]
    if model == "cesn":
        return [darc.evaluate(darc.zero_action, task, goals, cesn=cesn, env_kw={"arms": arms})
                for cesn in trained["cesn"]]
    return [m.evaluate(goals, arms=arms) for m in trained[model]]


def score(task, results):
    """The tables' figure over the seeds: successes and collision steps summed, or (circle) the
    tracking error in mm averaged."""
    hits = sum(int(r["collision_steps"].sum()) for r in results)
    values = [darc.score(r, task) for r in results]
    if darc.kind(darc.task_spec(task)) == "tracking":
        return {"mm": 1000 * float(np.mean(values)), "collision_steps": hits}
    return {"success": sum(values),
            "n": sum(len(r["final_distance"]) for r in results), "collision_steps": hits}


def committed(task, entry, goal_set):
    """score()'s figure as summary.json records it."""
    if darc.kind(darc.task_spec(task)) == "tracking":
        return {"mm": 1000 * entry["tracking_error_mean"],
                "collision_steps": entry["collision_steps"]}
    pre = "heldout_" if goal_set == "heldout" else ""
    return {key: entry[pre + key] for key in ("success", "n", "collision_steps")}


def cell(s):
    head = f"{s['mm']:.2f} mm" if "mm" in s else f"{s['success']}/{s['n']}"
    return f"{head}, {s['collision_steps']} coll."


def rows(protocol, directory):
    """One row per task, goal set and model of a protocol: both scores and the committed one."""
    with open(os.path.join(reproduce.ROOT, directory, "summary.json")) as f:
        summary = json.load(f)
    for task in darc.TASKS:
        trained, sets = reproduce.load_trained(task, directory), darc.target_sets(task)
        models = ["pd", "cesn"] + [m for m in reproduce.MODELS if m in trained and m != "cesn"]
        for goal_set in (s for s in ("test", "heldout") if s in sets):
            for model in models:
                if model == "pd" and goal_set == "heldout":
                    continue            # summary.json holds the PD controller on test only
                t0 = time.perf_counter()
                pm, mj = (score(task, run(task, model, sets[goal_set], trained, arms))
                          for arms in (r2d.Reacher2DVec, MujocoArms))
                want = committed(task, summary[task][model], goal_set)
                same = all(bool(np.isclose(pm[k], want[k], rtol=1e-9)) for k in want)
                yield {"task": task, "goals": goal_set, "protocol": protocol, "model": model,
                       "pymunk": pm, "mujoco": mj, "committed": want,
                       "pymunk_matches_committed": same,
                       "seconds": round(time.perf_counter() - t0, 1)}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="folder for mujoco_check.jsonl (default: a new one in "
                        "runs/); results/sweeps holds the committed log")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the log in --out if there is one")
    args = parser.parse_args()
    path = reproduce.fresh_log("mujoco_check", args.out, args.overwrite)
    start = time.perf_counter()
    check_fingertip(np.random.default_rng(0))
    table = ["| task | goals | protocol | model | pymunk | MuJoCo |", "|" + " --- |" * 6]
    with open(path, "w") as log:
        for protocol, directory in PROTOCOLS.items():
            for row in rows(protocol, directory):
                log.write(json.dumps(row) + "\n")
                log.flush()
                pm, mj = cell(row["pymunk"]), cell(row["mujoco"])
                table.append(f"| {row['task']} | {row['goals']} | {protocol} | {row['model']} "
                             f"| {pm} | {mj} |")
                check = ("= committed" if row["pymunk_matches_committed"]
                         else f"!= committed {cell(row['committed'])}")
                print(f"{table[-1]}  pymunk {check}; {row['seconds']} s, "
                      f"{time.perf_counter() - start:.0f} s in all", flush=True)
    print("\n" + "\n".join(table) + f"\n\n{time.perf_counter() - start:.0f} s; rows in "
          f"{os.path.relpath(path, reproduce.ROOT)}")
