"""Build demo.ipynb from the cells below: `python -m experiments.docs.build_notebook` (from the
project's folder), then run it headless to store its outputs (README: the notebook)."""
import nbformat

cells = []
md = lambda s: cells.append(nbformat.v4.new_markdown_cell(s.strip("\n")))
code = lambda s: cells.append(nbformat.v4.new_code_cell(s.strip("\n")))

md(r'''
# DARC in NumPy: a walk-through

**DARC** (Dynamic Adaptive Reservoir Computing; Koulaeizadeh & Oztop, [*Modulating Reservoir Dynamics
via Reinforcement Learning for Efficient Robot Skill Synthesis*](https://arxiv.org/abs/2411.10991),
arXiv 2411.10991) learns a skill in two stages:

1. **Stage 1: learning from demonstration.** A *Context-based Echo State Network* (CESN), a fixed
   random recurrent network whose linear readout is fitted by ridge regression, learns to drive a
   2-link arm from PD-controller demonstrations. Its *context* input is the target.
2. **Stage 2: reinforcement learning.** The readout is frozen. A PPO agent learns to *choose the
   context* every `k` steps, so that the same CESN reaches targets it was never shown, avoids an
   obstacle, or tracks a moving target.

Every step below runs the project's own code: `reacher2d.py` (the arm), `ppo_numpy.py` (PPO),
`darc.py` (the method) and `experiments/` (the reproduction). Nothing is trained here but in
section 8: the tables, curves and trajectories come from the committed runs (`results/` for `python
darc.py`, `results/paper/` for `python darc.py --protocol paper`). On a 2-core AMD EPYC,
`python darc.py --quick` trains all three tasks in about 80 s, and "Run all" here takes 50-60 s,
most of it section 8, which trains DARC on a new task. The README's "Words" explains the
project's terms (test and held-out targets, the search, relabelled augmentation).
''')
code(r'''
import os
# One BLAS thread, set before NumPy loads: these matrices are small, and a thread per core fights over them.
for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(name, "1")
import json, tempfile, time
import numpy as np
import matplotlib.pyplot as plt
from matplotlib.colors import LogNorm
plt.rcParams["figure.dpi"] = 60     # inline figures small enough to keep the notebook light
from IPython.display import Image, Markdown, display

import darc
import ppo_numpy
import reacher2d as r2d
from experiments.runner import figures, reproduce
from experiments.runner.protocols import PAPER_STD, PROTOCOLS

RESULTS = {"paper": "results/paper", "ours": "results"}   # the committed runs
t_start = time.perf_counter()
''')
md(r'''
## 1. The arm, the obstacle and the target sets

A planar arm with Gymnasium Reacher-v5's links (0.1 m and 0.11 m) and joints, simulated with
pymunk: torques in [-1, 1] through a gear of 200 N·m, a rotor inertia (armature) of 1 kg·m² and
damping of 1 N·m·s/rad on each joint, joint 2 within ±3 rad, 50 control steps per second, no
gravity. Each joint is nearly a damped rotor with a time constant of 1 s: a torque accelerates
the arm, it does not set its speed. It starts folded at `HOME_Q` = (-90°, 90°). The grey rings
bound the workspace. The **training** targets (the CESN's demonstrations) fill a sector; the
**interpolated** ones lie between them (to check the CESN alone in between); the **test**
targets, on which the RL module trains and is tested as in the paper, and the **held-out** ones,
which it never sees, lie outside that sector (outside `darc.DEMO_REGION`).
''')
code(r'''
sets = darc.target_sets("reach")
print({name: goals.shape for name, goals in sets.items()})
fig, ax = plt.subplots(figsize=(4.3, 4.3))
figures.draw_workspace(ax, darc.OBSTACLE)
r2d.draw(ax, q=r2d.HOME_Q, target=sets["test"][0])
ax.set_title("the arm at home, a test target and the obstacle")
plt.show()
for task in ("reach", "obstacle"):
    display(figures.plot_targets(task, darc.target_sets(task)))
''')
md(r'''
## 2. Demonstrations

A joint-space PD controller follows a smooth reference to the inverse-kinematics pose of each
target (around the obstacle when there is one, through via-points). Every step records the paper's
data set: the **context** c (the target), the **trajectory** y = (tip x, tip y, u1, u2) and the
**feedback** f = (q1, q2, q̇1, q̇2).
''')
code(r'''
demos = r2d.collect_demonstrations(sets["train"], darc.TASKS["reach"]["steps"])
print("episodes:", len(demos), "| per episode:",
      {key: demos[0][key].shape for key in ("context", "trajectory", "feedback")})
fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
figures.draw_workspace(axes[0], None)
for d in demos[::7]:
    axes[0].plot(*d["trajectory"][:, :2].T, lw=1)
    axes[0].plot(*d["context"][0], "kx")
axes[0].set_title("PD demonstrations")
t = np.arange(50) * r2d.DT
d = demos[23]
axes[1].plot(t, d["trajectory"][:, 2:]); axes[1].set_title("torques u1, u2"); axes[1].set_xlabel("s")
axes[2].plot(t, d["feedback"][:, :2]); axes[2].set_title("joint angles q1, q2 (rad)"); axes[2].set_xlabel("s")
plt.show()
''')
md(r'''
## 3. Stage 1: the CESN

The reservoir update (paper Eq. 1–2) and readout (Eq. 3–4), as in `darc.CESN`:

$$x_{net} = W_x x(t-1) + W_c c(t) + W_f f(t) + W_b,\qquad x(t) = (1-\alpha)\,x(t-1) + \alpha \tanh(x_{net})$$
$$y(t) = W_{out}[1; x(t)],\qquad W_{out} = Y X^\top (X X^\top + \lambda I)^{-1}$$

`W_x` is random, scaled to spectral radius 0.5 so that the state forgets where it started (the
echo-state property), and a bias `W_b` is added to x_net (Eq. 1 has none); here there is no
input u. The two protocols fit different CESNs:

* **ours** (`darc.CESN`'s defaults, 600 units, leak α = 1, ridge λ = 1; 0.1 on the obstacle
  task) feeds back the joints on every task, and fits its readout on the demonstrations plus
  10 noisy copies whose torque targets are the PD controller's action at the noisy state
  (`augment="relabel"`), so that the closed loop learns to correct a perturbed arm;
* **the paper's** feeds the context alone on reaching, so its torques drive the arm open loop,
  which only a slow reservoir does well (600 units, leak 0.2, spectral radius 0.95, ridge
  1e-6); on the other tasks it feeds back the joints too (300 units, leak 0.3), with Appendix
  A's 10 noisy copies and clean outputs (`augment="paper"`).

Ours is `darc.fit_task_cesn(task, s)`'s default (the recipe of the task's kind,
`darc.RECIPES`); the paper's changes are in `experiments/runner/protocols.py`, and
`python darc.py --show-settings` prints every setting resolved. Each training seed s has its
own CESN.
''')
md(r'''
### Eq. 3 by hand

The readout is a ridge regression of the demonstrations' outputs Y on the reservoir states X,
teacher-forced with each demonstration's own context and feedback. Here it is computed from the
demonstrations above and checked against `CESN.fit`, for a CESN fitted on them alone (the
protocols' CESNs add the noisy copies of Appendix A: more rows in the same regression).
''')
code(r'''
small = darc.CESN(2, 4, 4, n_reservoir=300, seed=0)   # ridge 1, the default
small.fit(demos)                          # no augmentation: the demonstrations as they are
C, F, Y = (np.stack([d[key] for d in demos]) for key in ("context", "feedback", "trajectory"))
small.reset(len(demos))                   # all demonstrations at once, teacher-forced
X = np.stack([small.update(C[:, t], F[:, t]) for t in range(C.shape[1])], axis=1)
X1 = np.concatenate([np.ones(X.shape[:2] + (1,)), X], axis=2).reshape(-1, 1 + small.n_reservoir)
Y = Y.reshape(-1, 4)
# W_out = Y X^T (X X^T + ridge I)^-1, solved rather than inverted
W_out = np.linalg.solve(X1.T @ X1 + small.ridge * np.eye(X1.shape[1]), X1.T @ Y).T
print("X:", X1.shape, "| W_out:", W_out.shape, "| largest difference to CESN.fit:",
      np.abs(W_out - small.W_out).max())
assert np.allclose(W_out, small.W_out, rtol=1e-8, atol=1e-10)
small.reset()
''')
md(r'''
The committed runs' models load without training (`reproduce.load_trained`): seed 0's CESN and
policies of each protocol and task.
''')
code(r'''
trained = {p: {task: reproduce.load_trained(task, RESULTS[p], seeds=[0]) for task in darc.TASKS}
           for p in RESULTS}
cesn, paper_cesn = trained["ours"]["reach"]["cesn"][0], trained["paper"]["reach"]["cesn"][0]
print("ours' reaching CESN: spectral radius of W_x", round(float(np.max(np.abs(np.linalg.eigvals(cesn.W_x)))), 3),
      "| units:", cesn.n_reservoir, "| leak (alpha):", cesn.leak, "| ridge:", cesn.ridge)
cesn.reset(1)                             # teacher-forced reservoir states on one demonstration
states = np.array([cesn.update(d["context"][t], d["feedback"][t])[0] for t in range(50)])
cesn.reset()
plt.figure(figsize=(6, 3)); plt.plot(t, states[:, :8]); plt.title("8 reservoir units, teacher-forced")
plt.xlabel("s"); plt.show()
''')
md(r'''
### The closed loop, one step at a time

In closed loop the CESN drives the arm with its own torque outputs and the arm's real state is the
feedback: context → CESN → torque → arm → feedback. Written out for one test target, with the
context held at the target (the CESN alone), and checked against `darc.evaluate`, which runs the
same loop inside `darc.TaskEnv`:
''')
code(r'''
goal = sets["test"][3:4]
arm = r2d.Reacher2DVec(1)
arm.reset(options={"target": goal})
loop = cesn.closed_loop()                       # the CESN in float32, as TaskEnv drives the arm
loop.reset(1)
tips = [arm.fingertip[0]]
for step in range(darc.TASKS["reach"]["steps"]):
    c = goal                                    # the context: here the target itself
    f = np.hstack([arm.q, arm.qdot])            # the feedback: the arm's joint angles and speeds
    y = loop.step(c, f)                         # Eq. 1-2, then Eq. 4: y = (tip x, tip y, u1, u2)
    torque = np.clip(y[:, 2:4], -1.0, 1.0)      # the CESN's torque outputs drive the arm
    arm.step(torque)
    tips.append(arm.fingertip[0])
tips = np.array(tips)
alone = darc.evaluate(darc.zero_action, "reach", goal, cesn=cesn)   # offset 0: context = target
assert np.array_equal(tips, alone["paths"][0])
print(f"the CESN alone ends {np.linalg.norm(tips[-1] - goal[0]) * 1000:.1f} mm from the target")
''')
md(r'''
The panels count the targets each CESN alone reaches within 1 cm: ours reproduces its training
demonstrations and the interpolated targets, the paper's (context only, open loop) fewer, and both
miss most targets outside the demonstrated region. That is the gap DARC's RL module fills.
''')
code(r'''
fig, axes = plt.subplots(2, 4, figsize=(14, 7))
for row, (label, net) in zip(axes, (("paper's CESN", paper_cesn), ("our CESN", cesn))):
    for ax, name in zip(row, ("train", "interp", "test", "heldout")):
        ok = darc.evaluate(darc.zero_action, "reach", sets[name], cesn=net)["final_distance"] < darc.SUCCESS_RADIUS
        figures.draw_workspace(ax, None)
        ax.scatter(*sets[name][ok].T, c="g", s=16, label="within 1 cm")
        ax.scatter(*sets[name][~ok].T, c="r", s=16, marker="x", label="missed")
        ax.set_title(f"{label} alone, {name}: {ok.sum()}/{len(ok)}", fontsize=9)
        ax.legend(fontsize=7)
plt.show()
''')
md(r'''
## 4. Stage 2: PPO chooses the context

`darc.TaskEnv` is the paper's MDP: a batch of arms that the frozen CESN drives, seen through the
state [cos q, sin q, q, q̇, p_target, p_tip]; every `k` steps (reaching 25, the other tasks 5)
the agent's action a ∈ [-1, 1]² sets the CESN's context for the next k steps, and the reward is
Eq. 5 summed over them. In the paper's method the action *is* the context, c = 0.21 m · a (the
arm's reach: the paper gives no scale), so an untrained policy (a = 0) starts at the arm's base;
in ours it moves an offset from the target, c = target + 0.2 m · o, where o starts at 0 and each
action adds d · a to it (`action="increment"`; on the circle the action is o itself,
`"offset"`), so a = 0 is the CESN alone. Every other setting of both is in
`experiments/runner/protocols.py`, and the README's differences table lists them beside the paper's.
''')
md(r'''
### One episode by hand

The paper's MDP on one episode, with the CESN alone as the policy (with `action="context"`,
a = target / 0.21 m makes the context the target itself), on the first training target it
reaches. Each decision's reward is computed here from the fingertip's k = 25 positions and
asserted equal to what `TaskEnv.step` returns: α r_d + β r_s summed over the steps, plus the
terminal c − γ L at the last step, since the tip ends within 1 cm.
''')
code(r'''
task = darc.TASKS["reach"]
reached = darc.evaluate(darc.zero_action, "reach", sets["train"], cesn=paper_cesn)["final_distance"]
first = int(np.argmax(reached < darc.SUCCESS_RADIUS))   # the first training target it reaches
goal = sets["train"][first:first + 1]
env = darc.TaskEnv("reach", goal, num_envs=1, cesn=paper_cesn, action="context", autoreset=False)
obs, _ = env.reset(options={"goal_indices": [0]})
print("state s = [cos q, sin q, q, qdot, p_target, p_tip]:", np.round(obs[0], 3))
tip, path = env.arms.fingertip[0], 0.0
for decision in range(env.steps // env.k):
    a = goal / darc.ARM_REACH                               # the paper's action for "context = target"
    obs, reward, done, _, info = env.step(a)
    tips = info["tips"][:, 0]                               # the k fingertip positions
    path += np.linalg.norm(np.diff(np.vstack([tip, tips]), axis=0), axis=1).sum()
    tip, d = tips[-1], np.linalg.norm(tips - goal[0], axis=1)
    running = np.sum(task["alpha_d"] * d + task["beta_s"] * (d < darc.STAY_RADIUS))  # Eq. 5, no obstacle
    terminal = task["bonus"] - task["gamma_L"] * path if done[0] else 0.0          # c - gamma L
    print(f"decision {decision}: context {np.round(info['contexts'][0, 0], 3)} m, reward "
          f"{reward[0]:.3f} = running {running:.3f} + terminal {terminal:.3f}; tip "
          f"{d[-1] * 1000:.1f} mm from the target")
    assert np.isclose(reward[0], running + terminal)
assert done[0] and d[-1] < darc.SUCCESS_RADIUS and terminal > 0   # the terminal reward was paid
# Ours' "increment" action extends the state by the offset so far and the share of the episode left.
ours_env = darc.TaskEnv("reach", goal, num_envs=1, cesn=cesn, autoreset=False,
                        **darc.RECIPES["reaching"]["darc"]["env_kw"])
print("ours' observation:", ours_env.reset()[0].shape[1], "numbers, the last three",
      ours_env.step(np.array([[0.5, -0.5]]))[0][0, -3:])
''')
md(r'''
### One PPO step by hand

`ppo_numpy.PPO.learn` collects `rollout_steps` transitions with its Gaussian policy
a = μ(s) + σ ε, computes advantages with its critic, and takes `epochs` passes of gradient steps
on the clipped objective

$$L^{CLIP} = -\,\mathrm{mean}\big(\min(\rho A,\ \mathrm{clip}(\rho, 1-\epsilon, 1+\epsilon) A)\big),\qquad \rho = \pi(a|s) / \pi_{old}(a|s).$$

Here, with ours' reaching settings: one decision of 64 episodes, its log-probabilities and
advantages by hand, the objective checked against `PPO.loss_and_grad`, the log std's gradient
by hand against `PPO.gradients`, one optimiser step (`PPO.apply_gradients`: the gradient's norm
clipped at 0.5, then Adam) by hand, and the objective again, now with ρ ≠ 1.
''')
code(r'''
agent = ppo_numpy.PPO(ours_env.obs_dim, 2, seed=0, **darc.RECIPES["reaching"]["darc"]["ppo_kw"])
env = darc.TaskEnv("reach", sets["test"], num_envs=64, cesn=cesn, seed=0,
                   **darc.RECIPES["reaching"]["darc"]["env_kw"])
obs, _ = env.reset()
x = agent.normalize(obs)                       # running statistics, still at their start
mu, std = agent.mean(x)[0], np.exp(agent.log_std)
eps = np.random.default_rng(0).standard_normal(mu.shape)
act = mu + std * eps                           # the Gaussian policy's sample
_, reward, _, _, _ = env.step(np.clip(act, -1, 1))
log_prob = lambda z, log_std: np.sum(-0.5 * z ** 2 - log_std - 0.5 * np.log(2 * np.pi), axis=1)
logp_old = log_prob(eps, agent.log_std)
adv = reward - agent.value(obs)                # a one-step advantage, r - V(s) ...
adv = (adv - adv.mean()) / (adv.std(ddof=1) + 1e-8)   # ... normalised as PPO.update does
ret, val = reward, agent.value(obs)             # the critic's targets, and its values (the clip's)

def clipped_objective(logp_new):
    rho = np.exp(logp_new - logp_old)
    return -np.mean(np.minimum(rho * adv, np.clip(rho, 1 - agent.clip, 1 + agent.clip) * adv)), rho

z = (act - agent.mean(x)[0]) / np.exp(agent.log_std)
by_hand, rho = clipped_objective(log_prob(z, agent.log_std))
_, stats = agent.loss_and_grad(x, act, logp_old, adv, ret, val)
print(f"before the step: L_CLIP {by_hand:.3e} by hand, {stats['pg_loss']:.3e} in ppo_numpy (rho = 1)")
assert np.isclose(by_hand, stats["pg_loss"]) and np.allclose(rho, 1)
# dL/dlog_std by hand: at rho = 1 the loss is -mean(rho A) and dlog pi/dlog_std = z^2 - 1.
g = agent.gradients()
grad = -np.mean(adv[:, None] * (z ** 2 - 1), axis=0) - agent.ent_coef
assert np.allclose(grad, g["log_std"])
# The step: every gradient scaled so that their norm is at most max_grad_norm, then Adam, whose
# first step is lr * m_hat / (sqrt(v_hat) + eps) with m_hat = g, v_hat = g^2.
norm = np.sqrt(sum(np.sum(v ** 2) for v in g.values()))
scaled = grad * min(1.0, agent.max_grad_norm / (norm + 1e-6))
expected = agent.log_std - agent.lr_actor * scaled / (np.abs(scaled) + agent.adam_eps)
agent.apply_gradients()
assert np.allclose(agent.log_std, expected)
z = (act - agent.mean(x)[0]) / np.exp(agent.log_std)
after, rho = clipped_objective(log_prob(z, agent.log_std))
_, stats = agent.loss_and_grad(x, act, logp_old, adv, ret, val)
print(f"gradient norm {norm:.3f}; after one step the log std is {np.round(expected, 4)}: "
      f"L_CLIP {after:.3e} by hand, {stats['pg_loss']:.3e} in ppo_numpy; rho from "
      f"{rho.min():.4f} to {rho.max():.4f}")
assert np.isclose(after, stats["pg_loss"]) and after < by_hand
''')
md(r'''
## 5. The three tasks against the baselines

Each task compares **PD** (ground truth), the **CESN** alone (context = target), **DARC**, **PPO**
alone on torques at the same period k with the same reward (the paper's baseline; the paper
protocol gives it 200,000 reaching and obstacle episodes against DARC's 50,000, ours the same
episodes), and the **search**, the cross-entropy method over a few offsets per target, each held
for part of the episode: a yardstick of what fixed contexts get from the CESN (DARC, which sees
the arm at every decision, can pass it). The tables are the committed
runs', each seed with its own CESN.
''')
code(r'''
summaries = {}
for protocol, out in RESULTS.items():
    with open(os.path.join(out, "summary.json")) as f:
        summaries[protocol] = json.load(f)
    for task in darc.TASKS:
        models = {m: s for m, s in summaries[protocol][task].items() if m in reproduce.MODELS}
        display(Markdown(f"### {task}, protocol `{protocol}` (`{out}/`)\n\n"
                         + reproduce.markdown_table(task, models)))
''')
md(r'''
### Learning curves

The test success (the circle: the tracking error) of DARC's and PPO's mean action during training,
seeds pooled, beside the models that need no training (dashed). Ours above, the paper protocol
below.
''')
code(r'''
for protocol in ("ours", "paper"):
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.6), layout="constrained")
    for ax, task in zip(axes, darc.TASKS):
        summary = {m: s for m, s in summaries[protocol][task].items() if m in reproduce.MODELS}
        tracking = darc.kind(darc.task_spec(task)) == "tracking"
        for model, s in summary.items():
            curve = s.get("tracking_error_curve" if tracking else "success_curve")
            scale = 1000 if tracking else 1 / s["n"]
            if curve:
                e, v = np.array(curve).T
                ax.plot(e, v * scale, "o-", ms=3, color=figures.COLORS[model], label=model)
            else:
                level = s["tracking_error_mean"] if tracking else s["success"]
                ax.axhline(level * scale, color=figures.COLORS[model], ls="--", lw=1, label=model)
        ax.set_title(f"{protocol}: {task}")
        ax.set_ylabel("tracking error (mm)" if tracking else "share within 1 cm")
        ax.set_xlabel("training episodes")
        ax.legend(fontsize=7)
    plt.show()
''')
md(r'''
### The three tasks' trajectories

Ours' seed-0 models on three test targets per task (for the obstacle task the first three past
the obstacle), and on the circle's moving target: the PD controller, the CESN alone, DARC and PPO
on torques. The obstacle is grey; the circle's target runs counter-clockwise. On the obstacle
task the CESN alone wanders round the whole workspace for one target, 20 cm out, near the arm's
full reach: it overshoots, its elbow leaves the range of angles the demonstrations covered
(printed below), and from there the feedback it is fed is unlike anything its readout was fitted
on, so its torques no longer bring the arm back. DARC, steering the same CESN, reaches all three. Below, the committed run's animation of the obstacle task: DARC's circle is
the context it sets.
''')
code(r'''
fig, axes = plt.subplots(3, 4, figsize=(11, 8.4), layout="constrained")
for row, task in zip(axes, darc.TASKS):
    models, goals, kind = trained["ours"][task], darc.target_sets(task)["test"], darc.kind(darc.task_spec(task))
    if kind == "obstacle":     # past the obstacle: over 15 cm out, above 20 degrees
        r, angle = np.linalg.norm(goals, axis=1), np.arctan2(goals[:, 1], goals[:, 0])
        goals = goals[(r > 0.15) & (angle > np.radians(20))]
    goals, net = goals[:3], models["cesn"][0]
    runs = {"pd": darc.evaluate_pd(task, goals),
            "cesn": darc.evaluate(darc.zero_action, task, goals, cesn=net),
            "darc": models["darc"][0].evaluate(goals),     # with its own CESN, k and options
            "ppo": models["ppo"][0].evaluate(goals)}
    for ax, (name, r) in zip(row, runs.items()):
        figures.draw_workspace(ax, darc.TASKS[task]["obstacle"])
        for i, path in enumerate(r["paths"]):
            ax.plot(*path.T, color=f"C{i}", lw=1)
            g = goals[i].reshape(-1, 2)
            ax.plot(*g.T, "k--" if kind == "tracking" else "kx", lw=0.8, ms=6)
        score = (f"{darc.score(r, task) * 1000:.1f} mm" if kind == "tracking"
                 else f"{darc.score(r, task)}/{len(goals)} within 1 cm")
        ax.set_title(f"{task}, {name}: {score}", fontsize=9)
        ax.set_xticks([]); ax.set_yticks([])
        if kind == "obstacle" and name == "cesn":
            wander = r
plt.show()
# The CESN alone around the obstacle: its elbow angle q2 against the demonstrations' range.
shown = np.concatenate([d["feedback"][:, 1] for d in r2d.collect_demonstrations(
    darc.training_targets(darc.OBSTACLE)[0], darc.TASKS["obstacle"]["demo_steps"], darc.OBSTACLE)])
for i, q in enumerate(wander["q"]):
    print(f"obstacle target {i}: the CESN alone's q2 from {q[:, 1].min():.2f} to {q[:, 1].max():.2f} "
          f"rad (demonstrations: {shown.min():.2f} to {shown.max():.2f}), q1 over "
          f"{np.ptp(q[:, 0]) / (2 * np.pi):.1f} turns, {wander['final_distance'][i] * 1000:.0f} mm "
          "from the target at the end")
display(Image(filename="results/obstacle.gif"))
''')
md(r'''
## 6. Why the paper protocol's DARC does not learn to reach here

Each panel holds every context kept fixed through one reaching episode, over the protocol's
action box, coloured by how far from the test target (×) the CESN alone ends; red outlines the
contexts that end within 1 cm, the white dot is where the untrained policy starts and the white
circle how far it explores (seed 0's committed CESNs). The paper's CESN sees the context alone,
so neighbouring contexts send the arm to far-apart places: its few red cells are isolated and
far from the start, and many pay little even when found, as their paths are long (the bonus
100 − 100 L loses 1 a centimetre; printed below). Ours' CESN also sees the arm's joints: the distance falls
smoothly into a basin next to the target, within the reach of its exploration.
''')
code(r'''
goal, n = sets["test"][3], 31
grid = np.stack(np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n)), -1).reshape(-1, 2)
fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), layout="constrained")
for ax, protocol, action in zip(axes, ("paper", "ours"), ("context", "offset")):
    net = trained[protocol]["reach"]["cesn"][0]
    out = darc.evaluate(lambda obs: grid, "reach", np.repeat(goal[None], len(grid), 0),
                        cesn=net, env_kw=dict(action=action))
    held = out["final_distance"].reshape(n, n)
    if protocol == "paper":     # what the red cells pay: the bonus c - gamma L of their paths
        L = out["path_length"][out["final_distance"] < darc.SUCCESS_RADIUS]
        paths = f"paths {L.min():.2f} to {L.max():.2f} m, bonus {100 - 100 * L.max():.0f} to " \
                f"{100 - 100 * L.min():.0f}" if len(L) else "none"
    context = grid * darc.ARM_REACH if action == "context" else goal + darc.OFFSET_RANGE * grid
    cx, cy = (context[:, i].reshape(n, n) for i in (0, 1))
    mesh = ax.pcolormesh(cx, cy, held, norm=LogNorm(1e-3, 0.3), cmap="viridis_r", shading="nearest")
    ax.contour(cx, cy, held, levels=[darc.SUCCESS_RADIUS], colors="r")
    start = (0.0, 0.0) if protocol == "paper" else goal
    spread = PAPER_STD * darc.ARM_REACH if protocol == "paper" else np.exp(-1.5) * darc.OFFSET_RANGE
    ax.plot(*start, "wo", ms=6)
    ax.add_patch(plt.Circle(start, spread, fill=False, color="w", lw=1.5))
    ax.plot(*goal, "kx", ms=10, mew=2)
    ax.set_aspect("equal")
    ax.set_title(f"{protocol}: {np.sum(held < darc.SUCCESS_RADIUS)} of {n * n} held contexts "
                 "within 1 cm", fontsize=10)
    ax.set_xlabel("context x (m)"); ax.set_ylabel("context y (m)")
fig.colorbar(mesh, ax=axes, label="final distance to the target (m)")
plt.show()
std = summaries["paper"]["reach"]["darc"]["history"][0]["std"]
print(f"the paper protocol's DARC, seed 0: policy std {std[0]:.3f} at its first update, "
      f"{std[-1]:.3f} at its last ({len(std)} updates); its red cells: {paths}")
paper = summaries["paper"]
print("the paper protocol's committed runs: DARC " + ", ".join(
    f"{paper[t]['darc']['success']}/{paper[t]['darc']['n']} on {t}" for t in ("reach", "obstacle"))
    + f" (the CESN alone {paper['obstacle']['cesn']['success']}/{paper['obstacle']['cesn']['n']} "
    "around the obstacle)")
''')
md(r'''
## 7. Your own target

Set `my_target` to any point the arm can reach (1 to 21 cm from the base), inside or outside the
demonstrated region, and run the cell: the CESN alone, DARC and PPO, as `python darc.py` trained
them (nothing is trained here), reach for it beside the PD controller. The animation shows the
context DARC sets as a circle that moves while the target stays put.
''')
code(r'''
my_target = (-0.08, 0.12)     # (x, y) in metres

models = trained["ours"]["reach"]
goal = np.array([my_target], float)
try:
    r2d.inverse_kinematics(goal)
except ValueError as e:
    print(f"Pick another target: {e}")
else:
    net = models["cesn"][0]       # seed 0's CESN, which seed 0's DARC was trained with
    runs = {"pd": darc.evaluate_pd("reach", goal),
            "cesn": darc.evaluate(darc.zero_action, "reach", goal, cesn=net),
            "darc": models["darc"][0].evaluate(goal),
            "ppo": models["ppo"][0].evaluate(goal)}
    fig, ax = plt.subplots(figsize=(4.5, 4.5)); figures.draw_workspace(ax, None)
    for name, r in runs.items():
        ax.plot(*r["paths"][0].T, color=figures.COLORS[name],
                label=f"{name}: {r['final_distance'][0] * 1000:.1f} mm from the target")
    ax.plot(*goal[0], "kx", ms=10, mew=2); ax.legend(fontsize=8); plt.show()
    gif = os.path.join(tempfile.mkdtemp(), "my_target.gif")
    figures.animate("reach", runs, goal, gif, stride=5, dpi=50)
    display(Image(filename=gif))
''')
md(r'''
## 8. Your own task

A task is a value: a dict of `darc.TASKS`' fields, and a changed copy of one is a new task that
every function obeys (its steps, k, rewards, obstacle and circle). The paper's claim is that the
RL module extends the action repertoire without new data collection. Here the committed circle
CESN (seed 0, stage 1 of ours' circle run, fitted to the obstacle task's point-to-point
demonstrations) tracks a circle it was never shown: radius 4 cm instead of 7, centred at
(-3, 13) cm instead of (0, 11). Alone, with the moving target as its context, it lags and cuts
the circle short. DARC's stage 2 trains on the new circle here, from scratch, at ours' circle
settings (`darc.train`'s defaults for a tracking task) for 1,536 episodes (a whole number of
PPO updates; 30-65 s on a 2-core AMD EPYC), and tracks it more closely.
Change `my_task` and run the cell again to try another circle: the arm must be able to reach it
(1 to 21 cm from the base).
''')
code(r'''
my_task = dict(darc.TASKS["circle"], center=(-0.03, 0.13), radius=0.04)   # metres
net, goals = trained["ours"]["circle"]["cesn"][0], darc.circle_goals(my_task)
t0 = time.perf_counter()       # darc.train's defaults: the recipe for a tracking task
model, history = darc.train(my_task, goals, 1536, cesn=net, seed=0, log_every=0)
print(f"stage 2 on my_task: {history[-1]['episodes']} episodes in {time.perf_counter() - t0:.0f} s")
runs = {"pd": darc.evaluate_pd(my_task, goals),
        "cesn": darc.evaluate(darc.zero_action, my_task, goals, cesn=net),
        "darc": model.evaluate(goals)}
error = {name: darc.tracking_error(r, my_task) for name, r in runs.items()}
fig, ax = plt.subplots(figsize=(4.5, 4.5)); figures.draw_workspace(ax, my_task["obstacle"])
ax.plot(*goals[0].T, color="0.6", lw=4, alpha=0.6, label="the target's circle")
for name, r in runs.items():
    ax.plot(*r["paths"][0].T, color=figures.COLORS[name], lw=1.2,
            label=f"{name}: mean radial error {error[name] * 1000:.1f} mm")
(x, y), r = my_task["center"], my_task["radius"]
ax.set_xlim(x - 2 * r, x + 2 * r); ax.set_ylim(y - 2 * r, y + 2 * r)   # the circle, close up
ax.set_title("my_task: the paths close up (they start at HOME_Q)", fontsize=9)
ax.legend(fontsize=7, loc="lower left"); plt.show()
print({name: f"{e * 1000:.1f} mm" for name, e in error.items()}, "mean radial error")
assert error["darc"] < error["cesn"]      # DARC tracks the new circle better than the CESN alone
print(f"the notebook ran in {time.perf_counter() - t_start:.0f} s")
''')

nb = nbformat.v4.new_notebook(cells=cells, metadata={
    "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
    "language_info": {"name": "python"}})
nbformat.write(nb, "demo.ipynb")
