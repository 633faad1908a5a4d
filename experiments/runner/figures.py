"""The reproduction's figures and GIFs (matplotlib's object API: no display needed)."""
import os

import numpy as np

import darc
import reacher2d as r2d

COLORS = {"pd": "k", "cesn": "C0", "search": "C7", "darc": "C3", "ppo": "C2", "ppo_k1": "C1"}
# By the task's kind (darc.kind): the test goals shown and the control steps per frame.
ANIMATION = {"reaching": dict(episodes=(0, 1, 2), stride=2),
             "obstacle": dict(episodes=(0, 1, 2), stride=4),
             "tracking": dict(episodes=(0,), stride=6)}


def _task(task, name=None):
    """A task's checked dict and the name its figures carry (a TASKS name, or `name`)."""
    return darc.task_spec(task), name or (task if isinstance(task, str) else "task")


def _figure(ncols=1, size=(4.2, 4.0)):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(size[0] * ncols, size[1]), layout="constrained")
    return fig, fig.subplots(1, ncols, squeeze=False)[0]


def draw_workspace(ax, obstacle):
    """The reachable annulus (grey rings) and the obstacle, on equal axes."""
    theta = np.linspace(0, 2 * np.pi, 200)
    for r in (r2d.L1 + r2d.L2, abs(r2d.L1 - r2d.L2)):
        ax.plot(r * np.cos(theta), r * np.sin(theta), color="0.8", lw=0.8)
    if obstacle is not None:
        from matplotlib.patches import Circle
        ax.add_patch(Circle(obstacle.center, obstacle.radius, color="0.4", alpha=0.6))
    ax.set_aspect("equal")
    ax.set_xlim(-0.23, 0.23)
    ax.set_ylim(-0.23, 0.23)


def plot_targets(task, sets, name=None):
    """The target sets of a task (paper Fig. 2a); task: a name or a dict (darc.task_spec)."""
    spec, name = _task(task, name)
    fig, (ax,) = _figure()
    draw_workspace(ax, spec["obstacle"])
    style = {"train": ("o", "C0"), "interp": ("+", "C9"), "test": ("x", "C3"),
             "heldout": ("^", "C1")}
    for which, goals in sets.items():
        g = goals.reshape(-1, 2)
        if darc.kind(spec) == "tracking":
            ax.plot(g[:, 0], g[:, 1], "C3-", label="moving target")
        else:
            ax.scatter(g[:, 0], g[:, 1], s=14, marker=style[which][0], color=style[which][1],
                       label=f"{which} ({len(g)})")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(f"{name}: target sets")
    return fig


def plot_trajectories(task, runs, sets, n=10, name=None):
    """Fingertip paths of the first n test goals, one panel per model (seed 0)."""
    spec, name = _task(task, name)
    models = [m for m in COLORS if any(r["model"] == m for r in runs)]
    fig, axes = _figure(len(models), (3.2, 3.2))
    for ax, model in zip(axes, models):
        run = next(r for r in runs if r["model"] == model)
        draw_workspace(ax, spec["obstacle"])
        for i, path in enumerate(run["test"]["paths"][:n]):
            ax.plot(path[:, 0], path[:, 1], color=f"C{i % 10}", lw=1)
            g = sets["test"][i].reshape(-1, 2)
            ax.plot(g[:, 0], g[:, 1], "k--" if len(g) > 1 else "kx", lw=0.8, ms=5)
        ax.set_title(model)
    return fig


def plot_learning(task, summary, name=None):
    """Above: test-set success (or the circle's tracking error) of the mean action during
    training, seeds pooled, beside the search and the models that need no training.
    Below: the policy's std at every PPO update, one line per seed (a std that collapses
    stops exploring)."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(5.0, 4.6), layout="constrained")
    ax, ax_std = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    spec, name = _task(task, name)
    circle = darc.kind(spec) == "tracking"
    for model, s in summary.items():
        curve = s.get("tracking_error_curve" if circle else "success_curve")
        if curve:
            e, v = np.array(curve).T
            ax.plot(e, v * 1000 if circle else v / s["n"], "o-", ms=3, color=COLORS[model],
                    label=model)
            for seed, h in enumerate(s["history"]):
                ax_std.plot(h["episodes"], h["std"], color=COLORS[model], lw=0.8,
                            label=model if seed == 0 else None)
        elif model in ("pd", "cesn", "search"):
            level = s["tracking_error_mean"] * 1000 if circle else s["success"] / s["n"]
            ax.axhline(level, color=COLORS[model], ls="--", lw=1, label=model)
    ax.set_ylabel("tracking error (mm)" if circle else "share of test targets within 1 cm")
    ax.set_title(f"{name}: learning curves (mean action)")
    ax.legend(fontsize=8)
    ax_std.set_yscale("log")
    ax_std.set_ylabel("policy std")
    ax_std.set_xlabel("training episodes")
    return fig


def plot_contexts(task, result, goals, n=4, name=None):
    """DARC's context beside the target over the episode, for the first n goals: the context it
    set (circles, joined in time order), the target (x, or the moving target's path) and the
    fingertip path it produced (thin)."""
    spec, name = _task(task, name)
    fig, (ax,) = _figure()
    draw_workspace(ax, spec["obstacle"])
    goals = np.asarray(goals, float).reshape(len(goals), -1, 2)
    for i in range(min(n, len(goals))):
        ax.plot(*result["paths"][i].T, color=f"C{i}", lw=0.8, alpha=0.6)
        ax.plot(*goals[i].T, "--" if goals.shape[1] > 1 else "x", color=f"C{i}", ms=8, mew=2)
        held = result["contexts"][i, ::spec["k"]]       # one per decision
        ax.plot(*held.T, "o-", color=f"C{i}", mfc="none", ms=4, lw=0.8)
    ax.set_title(f"{name}: DARC's contexts (o) and targets")
    return fig


def animate(task, results, goals, path, episodes=(0,), stride=2, fps=15, dpi=60):
    """Write an animated GIF of several models on the same goals, side by side: results maps a
    model name to its evaluate() (or evaluate_pd()) dict; the episodes play one after another,
    every stride-th step a frame. A model with "contexts" (DARC) also shows the context it set,
    a circle that moves while the target stays put. Returns the number of frames."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    names = list(results)
    fig, axes = _figure(len(names), (2.6, 2.7))
    goals = np.asarray(goals, float).reshape(len(goals), -1, 2)
    spec = darc.task_spec(task)
    steps = spec["steps"]
    frames = [(e, t) for e in episodes for t in range(0, steps + 1, stride)]
    drawn = []
    for ax, name in zip(axes, names):
        draw_workspace(ax, spec["obstacle"])
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(name, fontsize=10)
        color = COLORS.get(name, "C3")
        drawn.append([ax.plot([], [], style, **kw)[0] for style, kw in (
            ("-", dict(color=color, lw=1)),                                  # trail
            ("-o", dict(color="0.3", lw=3, ms=3)),                           # arm
            ("x", dict(color="k", ms=8, mew=2)),                             # target
            ("o", dict(color=color, mfc="none", ms=9, mew=1.5)))])           # context

    def draw(frame):
        e, t = frame
        for name, (trail, arm, target, context) in zip(names, drawn):
            r, q = results[name], results[name]["q"][e, t]
            trail.set_data(*r["paths"][e, :t + 1].T)
            arm.set_data(*np.vstack([[0, 0], r2d.elbow_position(q), r2d.forward_kinematics(q)]).T)
            target.set_data(*goals[e, min(t, goals.shape[1] - 1), :, None])
            if "contexts" in r:
                context.set_data(*r["contexts"][e, min(t, steps - 1), :, None])
        return [a for artists in drawn for a in artists]

    FuncAnimation(fig, draw, frames=frames).save(path, writer=PillowWriter(fps=fps), dpi=dpi)
    return len(frames)


def save_figures(task, runs, summary, sets, out, name=None):
    """out/NAME.gif (seed 0's PD, CESN, DARC and PPO on the first test goals, those that ran; else
    the search) and the figures
    out/NAME_targets.png, _trajectories.png, _learning.png and, with DARC, _contexts.png."""
    spec, name = _task(task, name)
    seed0 = {r["model"]: r["test"] for r in runs if r["seed"] == 0}
    shown = {m: seed0[m] for m in ("pd", "cesn", "darc", "ppo") if m in seed0} or seed0
    animate(spec, shown, sets["test"], os.path.join(out, f"{name}.gif"),
            **ANIMATION[darc.kind(spec)])
    figures = {"targets": plot_targets(spec, sets, name=name),
               "trajectories": plot_trajectories(spec, runs, sets, name=name),
               "learning": plot_learning(spec, summary, name=name)}
    if "darc" in seed0:
        figures["contexts"] = plot_contexts(spec, seed0["darc"], sets["test"], name=name)
    for which, fig in figures.items():
        fig.savefig(os.path.join(out, f"{name}_{which}.png"), dpi=110)


