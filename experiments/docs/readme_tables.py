"""The README's figures, generated. Each block of README.md from a `<!-- readme_tables: NAME -->`
line to the next `<!-- end -->` line is BLOCKS[NAME]: text whose figures come from the committed
runs (results/summary.json, results/paper/summary.json: their results and the settings each run
recorded), the studies' committed output (results/sweeps/: the fair baseline, the MuJoCo check,
the appendix table) and what the code fixes (darc.TASKS, darc.OBSTACLE, darc.CESN.fit's
defaults, reacher2d's start pose). The paper's own figures, which nothing here measures, are
PAPER below and protocols.PAPER_RESULTS; a protocol's cell says "the same" where it has the
paper's setting.
  results   the runs' seeds, the MuJoCo check, per task the paper's figures beside each
            protocol's run, which model each run puts first, why the paper's method does not
            reproduce (its std, the reward, its DARC's successes)
  settings  the differences from the paper: each protocol's settings beside the paper's
Then, for the record (not the README), the tight search bound of
results/sweeps/search_bound*.jsonl (experiments/studies/search_bound.py), from the searches on
each protocol's own CESN and joints.

    python -m experiments.docs.readme_tables            # print the blocks and the record
    python -m experiments.docs.readme_tables --write    # rewrite README.md's blocks in place"""
import argparse
import glob
import inspect
import json
import os
import re
import textwrap

from experiments.runner import reproduce
from experiments.studies import search_bound
from experiments.runner.protocols import PAPER_RESULTS, PROTOCOLS

import numpy as np

import darc
import reacher2d as r2d

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")   # the project
BEGIN, END = "<!-- readme_tables: {} -->", "<!-- end -->"
WIDTH = 96                       # the README's prose lines
WORDS = ("no", "one", "two", "three", "four", "five", "six")
SHORT = {"reach": "reaching", "obstacle": "obstacle", "circle": "circle"}     # in table cells
NAMES = {"reach": "reaching", "obstacle": "the obstacle task", "circle": "the circle"}

# The README's rows: the PD controller only where the paper names it (the circle's ground
# truth); every test target reaches the paper's 1 cm under PD on the other two tasks.
README_MODELS = {"reach": ("cesn", "darc", "ppo", "search"),
                 "obstacle": ("cesn", "darc", "ppo", "search"),
                 "circle": ("pd", "cesn", "darc", "ppo")}
HEADINGS = {"reach": "**Reaching** ({steps} steps, k = {k}), within {cm} cm (held-out)",
            "obstacle": "**Around the obstacle** ({steps} steps, k = {k}), within {cm} cm "
                        "(held-out), steps a link spent in the obstacle (test episodes)",
            "circle": "**Circle** ({steps} steps, k = {k}), mean radial error ± SEM (its "
                      "standard error over seeds)"}

# The paper's settings that the differences table sets beside the protocols' (its text, Table 2
# and Fig. 2a; metres as in darc.py): demonstrated targets (reaching, obstacle), test targets,
# the collision penalty, PPO's transitions per update, the episodes per task, the circle.
PAPER = dict(demonstrated=(50, 80), test=64, collision=-10.0, rollout_steps=2000,
             episodes={"darc": (50_000, 50_000, 30_000), "ppo": (200_000, 200_000, 30_000)},
             circle=dict(center=(0.0, 0.11), radius=0.07))


def num(x):
    """A figure as the README writes it: 1 (not 1.0), 0.25, 1e-6, −10 (a minus sign)."""
    x = float(x)
    text = (str(int(x)) if x == int(x) else
            f"{x:.0e}".replace("e-0", "e-") if abs(x) < 1e-3 else repr(x))
    return text.replace("-", "−") if x < 0 else text


def cm(x):
    return num(round(x * 100, 6))


def fill(text):
    """A paragraph in the README's lines."""
    return textwrap.fill(" ".join(text.split()), WIDTH, break_on_hyphens=False)


def listed(items):
    items = list(items)
    return ", ".join(items[:-1]) + " and " + items[-1] if len(items) > 1 else "".join(items)


def load(root=ROOT):
    """What the blocks read under `root` (the project's folder): each protocol's summary.json,
    the rows of results/sweeps' fair baseline and MuJoCo check, the appendix table's text."""
    path = lambda *parts: os.path.join(root, "results", *parts)
    runs = {}
    for protocol, folder in (("paper", "paper"), ("ours", "")):
        with open(path(folder, "summary.json")) as f:
            runs[protocol] = json.load(f)
    rows = lambda name: [json.loads(line) for line in open(path("sweeps", name)) if line.strip()]
    with open(path("sweeps", "appendix_table.md")) as f:
        appendix = f.read()
    return dict(runs=runs, fair=rows("fair_baseline.jsonl"), mujoco=rows("mujoco_check.jsonl"),
                appendix=appendix)


def comparison_table(task, summaries, models=None):
    """A markdown table of a task beside the paper's figures: one row per model (default: the
    README's), one column per protocol (summaries maps a protocol's name to its summary.json
    entry for the task). A cell is the test successes, the held-out ones in brackets and, with
    an obstacle, the collision steps; or the circle's tracking error."""
    obstacle = darc.kind(darc.task_spec(task)) == "obstacle"

    def cell(s):
        if s is None:
            return "-"
        if "tracking_error_mean" in s:
            if s["tracking_error_sem"] == 0:      # one number: the PD controller
                return f"{s['tracking_error_mean'] * 1000:.2f} mm"
            mean, sem = s["tracking_error_mean"] * 1000, s["tracking_error_sem"] * 1000
            return f"{mean:.2f} ± {sem:.2f} mm"
        held = f" ({s['heldout_success']})" if "heldout_n" in s else ""
        steps = s["collision_steps"]
        hits = f", {steps} step{'s' * (steps != 1)}" if obstacle else ""
        return f"{s['success']}/{s['n']}{held}{hits}"
    names = list(summaries)
    rows = ["| model | the paper | " + " | ".join(
                "ours" if p == "ours" else f"`--protocol {p}`" for p in names) + " |",
            "|" + " --- |" * (2 + len(names))]
    for model in models or README_MODELS[task]:
        if any(model in summaries[p] for p in names):
            rows.append(f"| {model} | {PAPER_RESULTS[task].get(model, '-')} | "
                        + " | ".join(cell(summaries[p].get(model)) for p in names) + " |")
    return "\n".join(rows)


def readme_tables(root=ROOT, data=None):
    """The README's results tables, each under its heading, from the committed runs."""
    runs = (data or load(root))["runs"]
    heading = lambda task: HEADINGS[task].format(cm=cm(darc.SUCCESS_RADIUS), **darc.TASKS[task])
    return "\n\n".join(f"{heading(task)}:\n\n"
                       + comparison_table(task, {p: s[task] for p, s in runs.items()})
                       for task in darc.TASKS)


def per_seed(data, key="n"):
    """Targets a seed (test: "n", held-out: "heldout_n"), as ours' reaching DARC counts them."""
    darc_ = data["runs"]["ours"]["reach"]["darc"]
    return darc_[key] // darc_["seeds"]


def order(summary):
    """A task's learned models (the CESN alone, DARC, PPO on torques), best first: by test
    successes, or by the circle's tracking error."""
    models = ("cesn", "darc", "ppo")
    if "tracking_error_mean" in summary["darc"]:
        return sorted(models, key=lambda m: summary[m]["tracking_error_mean"])
    return sorted(models, key=lambda m: -summary[m]["success"])


def results_block(data):
    """The runs' seeds, the MuJoCo check's largest move (ours' successes on MuJoCo's Reacher-v5
    against pymunk's, test and held-out), the results tables, which model each run puts first,
    and why the paper's method does not reproduce on the first two tasks."""
    runs = data["runs"]
    seeds = {p: [runs[p][t]["settings"]["seeds"] for t in darc.TASKS] for p in runs}
    said = lambda p: f"{listed(map(str, seeds[p]))} seeds"
    seeds = (said("ours") if seeds["ours"] == seeds["paper"] else
             f"{said('paper')} (ours: {said('ours')})")
    moved = max(abs(r["pymunk"]["success"] - r["mujoco"]["success"]) for r in data["mujoco"]
                if r["protocol"] == "ours" and "n" in r["pymunk"])
    word = WORDS[moved] if moved < len(WORDS) else str(moved)
    mujoco = (f"moves by {word} target{'s' * (moved > 1)} at most" if moved
              else "reaches the same targets")
    intro = (f"One run of each protocol (`results/`, `results/paper/`): {seeds}, each with its "
             f"own CESN, on {per_seed(data)} test targets a seed. On MuJoCo's Reacher-v5 "
             f"(`experiments/checks/`) ours {mujoco}.")

    orders = {p: {t: order(runs[p][t]) for t in darc.TASKS} for p in runs}
    tasks = lambda ts: "every task" if len(ts) == len(darc.TASKS) else listed(
        NAMES[t] for t in ts)
    first = [t for t in darc.TASKS if orders["ours"][t][0] == "darc"]
    last = [t for t in darc.TASKS if orders["ours"][t][-1] == "ppo"]
    ppo_first = sum(orders["paper"][t][0] == "ppo" for t in darc.TASKS)
    ranking = ("Of the three learned models ours puts DARC first "
               + (f"on {tasks(first)}, as the paper does" if len(first) == len(darc.TASKS) else
                  f"{'only on ' + tasks(first) if first else 'on no task'}")
               + (f" (but its PPO last on {tasks(last)})" if last else "")
               + "; the paper's method puts PPO first "
               + {0: "on no task", 1: "once", 2: "twice"}.get(ppo_first, "on every task") + ".")

    std = runs["paper"]["obstacle"]["settings"]["darc"]["ppo_kw"]["fixed_std"]
    reach, done = darc.TASKS["reach"], [runs["paper"][t]["darc"] for t in ("reach", "obstacle")]
    why = f"""**Why the paper's method does not reproduce on the first two tasks.** There PPO
        outputs the context itself, and an untrained policy outputs about a = 0: a context at
        the arm's base, far from every target. The paper does not say how widely PPO explores;
        here a fixed std of {num(std)} ({std * darc.ARM_REACH * 100:.0f} cm of context), the
        largest of 0.6, 0.3, 0.1, 0.05 at which the search's best contexts, played with that
        noise, still earn more than a = 0 around the obstacle (the [*noise
        tube*](docs/research.md#the-noise-tube-and-the-paper-protocols-exploration)). Near a =
        0 the reward hardly changes; on reaching the CESN, seeing the context alone, reaches a
        target from few, scattered contexts, often along paths so long that the bonus
        {num(reach['bonus'])} − {num(reach['gamma_L'])} L (L in metres) is small or negative.
        So this DARC reaches {done[0]['success']}/{done[0]['n']} and
        {done[1]['success']}/{done[1]['n']} targets; PPO on torques does better."""
    return "\n\n".join((fill(intro), readme_tables(data=data), fill(ranking), fill(why)))


def appendix_facts(appendix):
    """From experiments/studies/appendix_table.py's committed output: the q2 and q̇1 channels'
    (low, high, noise) for the obstacle task and in the paper's table, the paper protocol's
    context box in the CESN's units, the rule's pick of a start pose (deg), the paper
    protocol's stage 1 from today's pose and from the pick (obstacle: test successes; circle:
    mm), the slowest set-point speed at which a demonstration from the pick fails."""
    def channel(name):
        row = appendix.split(f"| {name} |")[1].split("\n")[0]
        return [tuple(map(float, cell)) for cell in
                re.findall(r"\[(-?[\d.]+), (-?[\d.]+)\], ±([\d.]+)", row)]
    q2, q1dot = channel("q2 (rad)"), channel("q̇1 (rad/s)")       # reach, obstacle, the paper
    box = re.search(r"obstacle: .* x (-[\d.]+) to ([\d.]+)", appendix).groups()
    pick = re.search(r"The rule's pick: .* = \((-?\d+), (-?\d+)\) deg", appendix).groups()
    stage1 = appendix.split("The paper protocol's stage 1")[1]   # today, the pick, (0, 0)
    stage1 = {task: [float(re.findall(r"[\d.]+", cell)[-1]) for cell in
                     re.search(rf"\n\| {task} \|(.*)\|", stage1).group(1).split("|")][:2]
              for task in ("obstacle", "circle")}
    speeds = re.search(r"\| start pose \(deg\) \|((?: [\d.]+ rad/s \|)+)\n.*\n\|[^|]*\|(.*)\|",
                       appendix)
    header, best = re.findall(r"([\d.]+) rad/s", speeds.group(1)), speeds.group(2).split("|")
    return dict(q2=q2[1], paper_q2=q2[2], q1dot=q1dot[1], paper_q1dot=q1dot[2],
                box=[float(x) for x in box], pick=[int(x) for x in pick], stage1=stage1,
                fails=min(float(s) for s, c in zip(header, best) if c.strip() == "-"))


def settings_block(data):
    """The differences table: per setting the paper's, each protocol's (as its committed run
    recorded it, or as the code fixes it) and why, with the code or study that holds it."""
    paper = {t: data["runs"]["paper"][t]["settings"] for t in darc.TASKS}
    ours = {t: data["runs"]["ours"][t]["settings"] for t in darc.TASKS}
    a = appendix_facts(data["appendix"])
    fit = inspect.signature(darc.CESN.fit).parameters
    same = lambda mine, theirs, text: "the same" if mine == theirs else text
    point = lambda p: f"({cm(p[0])}, {cm(p[1])})"
    circle, obstacle = darc.TASKS["circle"], darc.OBSTACLE

    (o_today, o_pick), (c_today, c_pick) = a["stage1"]["obstacle"], a["stage1"]["circle"]
    verdict = "worse" if o_pick < o_today and c_pick > c_today else "differently"
    home = [round(float(np.degrees(q))) for q in r2d.HOME_Q]
    pose = (f"from ({num(a['pick'][0])}°, {num(a['pick'][1])}°), closest to the Appendix table, "
            f"the protocol's CESN alone does {verdict}: {o_pick:.0f} obstacle test targets, not "
            f"{o_today:.0f}; the circle {c_pick:.1f} mm, not {c_today:.1f}; `HOME_Q`")
    (lo, hi, noise), (p_lo, p_hi, p_noise) = a["q2"], a["paper_q2"]
    demos = (f"obstacle task: q2 in [{lo}, {hi}], q̇1 ≤ {a['q1dot'][1]}, so "
             f"± {num(fit['noise'].default * 100)} % noise is ± {noise} rad, not ± {p_noise}")
    speed = (f"the PD's set-point moves at {num(r2d.REF_SPEED)} rad/s: at {num(a['fails'])} "
             "some demonstrations fail; `experiments/studies/appendix_table.py`")
    counts = (len(darc.training_targets()[0]), len(darc.training_targets(obstacle)[0]))
    told = lambda n, test: f"{n[0]} ({n[1]}) demonstrated, {test} test"
    targets = same((counts, per_seed(data)), (PAPER["demonstrated"], PAPER["test"]),
                   told(counts, per_seed(data))).replace("the same", "those counts")
    box = ", ".join(num(round(x, 1)) for x in a["box"])

    keys = {"n_reservoir": "{}", "leak": "leak {}", "spectral_radius": "spectral radius {}",
            "ridge": "ridge {}"}
    p_obstacle, p_reach = paper["obstacle"]["cesn"], paper["reach"]["cesn"]
    reaching = ", ".join(f.format(num(p_reach[k])) for k, f in keys.items()
                         if p_reach[k] != p_obstacle[k])
    paper_cesn = (f"one per seed; {num(p_obstacle['n_reservoir'])} units, leak "
                  f"{num(p_obstacle['leak'])}" + (f" (reaching: {reaching})" if reaching else ""))
    mine = ours["reach"]["cesn"]
    ridges = [f"{SHORT[t]} {num(ours[t]['cesn']['ridge'])}" for t in ("obstacle",)
              if ours[t]["cesn"]["ridge"] != mine["ridge"]]
    ours_cesn = (f"{num(mine['n_reservoir'])} units, leak {num(mine['leak'])}, ridge "
                 f"{num(mine['ridge'])}" + (f" ({', '.join(ridges)})" if ridges else "")
                 + "; feedback on reaching too" * ours["reach"]["feedback"])
    bare = [SHORT[t] for t in darc.TASKS if paper[t]["augment"] is None]
    augment = (f"the same, {fit['copies'].default} copies"
               + (f" (none on {listed(bare)})" if bare else ""))

    env = lambda t: ours[t]["darc"]["env_kw"]
    stepped = [t for t in darc.TASKS if env(t).get("action") == "increment"]
    deltas = ", ".join(("" if t == stepped[0] else f"{SHORT[t]} ") + num(env(t)["delta"])
                       for t in stepped)
    held = [SHORT[t] for t in darc.TASKS if env(t).get("action") == "offset"]
    action = (f"an offset from the target, changed by d · a (d = {deltas}"
              + (f"; {listed(held)}: set" if held else "") + "); sees it and the time left")

    ppo = paper["obstacle"]["darc"]["ppo_kw"]
    shape = {t: (paper[t]["darc"]["num_envs"], paper[t]["darc"]["ppo_kw"]["rollout_steps"])
             for t in darc.TASKS}
    batches = [f"{SHORT[t]}: {n} envs × {steps // n}" for t, (n, steps) in shape.items()
               if steps != PAPER["rollout_steps"]]
    paper_ppo = (f"PPO-PyTorch's (nikhilbarhate99); {WORDS[len(ppo['hidden'])]} hidden layers of "
                 f"{ppo['hidden'][0]} (64: 3 hours); a fixed std {num(ppo['fixed_std'])} falling "
                 f"to {ppo['std_decay'][2]:.3f}; whole episodes a batch"
                 + (f" ({'; '.join(batches)})" if batches else ""))
    fair = sorted(data["fair"], key=lambda r: r["seed"])
    fair_seeds = len({r["seed"] for r in fair if r["config"] == "ppo"})
    test = lambda config: " + ".join(str(r["test"]) for r in fair if r["config"] == config)
    torques = (f"its own initial std; sees the time left, as DARC (reaching, {fair_seeds} seeds: "
               f"{test('ppo')} /{fair_seeds * per_seed(data)}; without the time left "
               f"{test('ppo_no_time_left')})")

    episodes = lambda runs, model: tuple(runs[t][model]["episodes"] for t in darc.TASKS)
    k = lambda counts: " / ".join(f"{e // 1000}k" for e in counts)
    both = lambda darc_, ppo_: k(darc_) + ("" if ppo_ == darc_ else f", PPO {k(ppo_)}")
    paper_runs = (episodes(paper, "darc"), episodes(paper, "ppo"))
    torque_episodes = same(paper_runs[1], PAPER["episodes"]["ppo"],
                           f"{k(paper_runs[1])} episodes").replace("the same", "Table 2's episodes")
    gap = (np.linalg.norm(np.subtract(circle["center"], obstacle.center)) - circle["radius"]
           - obstacle.radius)
    ring = lambda c: f"centre {point(c['center'])} cm, radius {cm(c['radius'])} cm"
    own_circle = same(paper["circle"]["cesn"], paper["obstacle"]["cesn"], "one of its own")

    rows = [
        ("setting", "the paper", "`--protocol paper`", "ours", "why; code"),
        ("arm", "MuJoCo's Reacher-v5", "pymunk, Reacher-v5's links and joints", "the same",
         "angles within 4.7e-3 rad of MuJoCo's"),
        ("start pose", "not given (Reacher-v5: (0, 0) ± 0.1 rad)",
         f"({num(home[0])}°, {num(home[1])}°), always", "the same", pose),
        ("demonstrations", f"q2 in [{p_lo}, {p_hi}] rad, q̇1 ≤ {a['paper_q1dot'][1]} rad/s "
         "(Appendix)", demos, "the same", speed),
        ("targets, obstacle", f"{told(PAPER['demonstrated'], PAPER['test'])}, in Fig. 2a (blank "
         "in the source)", f"{targets}, placed by us; the obstacle r = {cm(obstacle.radius)} cm "
         f"at {point(obstacle.center)} cm", f"and {per_seed(data, 'heldout_n')} held-out",
         "`target_sets`"),
        ("collisions", num(PAPER["collision"]), "the links pass through the obstacle; "
         f"{num(darc.COLLISION_PENALTY)} a step in it", "the same", "Reacher-v5 has none"),
        ("CESN inputs", "context, feedback", "each scaled to [−1, 1] over the demonstrations, "
         "plus a bias W_b", "the same", f"`CESN.fit`; the ± {darc.ARM_REACH:.2f} m context box "
         f"is thus [{box}] to the CESN"),
        ("CESN", "one; context only on reaching; sizes not given", paper_cesn, ours_cesn,
         "`experiments/studies/sweep_stage1.py`"),
        ("augmentation", "noisy feedback, clean outputs", augment, "relabelled",
         "to correct a perturbed arm"),
        ("DARC's action", "the context",
         f"the context, c = {darc.ARM_REACH:.2f} m · a (our scale)", action,
         "a = 0 is the CESN alone"),
        ("reward", "per step", "a decision's: the sum over its k steps", "the same", ""),
        ("training targets", "not given", "uniform", "the least solved more often", "`focus`"),
        ("PPO", "4 layers, 2,000 a batch, 100 epochs, Adam 1e-3 / 1e-4", paper_ppo,
         "CleanRL's, per task", "`experiments/runner/protocols.py`"),
        ("PPO on torques", "text: DARC's settings; Table 2: 200k episodes, not 50k",
         f"DARC's settings, {torque_episodes}", torques, "the same observation as DARC"),
        ("episodes", both(*PAPER["episodes"].values()),
         same(paper_runs, tuple(PAPER["episodes"].values()), both(*paper_runs)),
         both(episodes(ours, "darc"), episodes(ours, "ppo")), "a 25-min run"),
        ("circle", f"{ring(PAPER['circle'])}, around the obstacle",
         f"{same(ring(circle), ring(PAPER['circle']), ring(circle))}, counter-clockwise from "
         f"the bottom; {gap * 100:.0f} cm from our obstacle", "the same", "`circle_goals`"),
        ("circle's CESN", "the obstacle task's", own_circle, "one of its own on those "
         f"demonstrations, ridge {num(ours['circle']['cesn']['ridge'])}", "measured"),
        ("models", "PD, CESN, DARC, PPO", "and the search", "and, on request, PPO every step", ""),
    ]
    line = lambda cells: ("| " + " | ".join(cells) + " |").replace("|  |", "| |")
    return "\n".join([line(rows[0]), "|" + " --- |" * len(rows[0])] + list(map(line, rows[1:])))


BLOCKS = {"results": results_block, "settings": settings_block}


def blocks(root=ROOT):
    """Each generated block's text, by name, from the committed files under `root`."""
    data = load(root)
    return {name: make(data) for name, make in BLOCKS.items()}


def write(readme, root=ROOT):
    """The README's text with each block's lines (from its `<!-- readme_tables: NAME -->` line
    to the next `<!-- end -->` line) replaced by BLOCKS[NAME]'s text from the files under
    `root`. A ValueError names a block the README does not hold exactly once."""
    for name, text in blocks(root).items():
        begin = BEGIN.format(name)
        pattern = re.compile(f"^{re.escape(begin)}\n.*?^{re.escape(END)}$", re.S | re.M)
        if len(pattern.findall(readme)) != 1:
            raise ValueError(f"README.md holds no single {begin} ... {END} block")
        readme = pattern.sub(lambda _: f"{begin}\n{text}\n{END}", readme)
    return readme


TIGHT = {"reach": (2, 32, 20), "obstacle": (10, 32, 20)}   # phases, population, iterations


def tight_bound(rows, protocol, task):
    """The tight search's entry in summary.json's format (success, n, held-out), summed over
    the seeds it ran for, with the protocol's CESN size (None if it has not run)."""
    cesn = reproduce.run_settings(protocol, task)["cesn"]     # resolved, defaults included
    own = (protocol, task, cesn["n_reservoir"], cesn["ridge"], search_bound.JOINTS)
    mine = [r for r in map(search_bound.with_defaults, rows)
            if (r["protocol"], r["task"], r["n_reservoir"], r["ridge"], r["joints"]) == own
            and (r["cesn"], r["action"]) == ({}, "offset")
            and (r["phases"], r["population"], r["iterations"]) == TIGHT.get(task)]
    part = lambda name, key: sum(r[key] for r in mine if r["set"] == name)
    if not mine:
        return None
    return {"success": part("test", "success"), "n": part("test", "n"), "collision_steps": 0,
            "heldout_success": part("heldout", "success"), "heldout_n": part("heldout", "n")}


def main(argv=None):
    parser = argparse.ArgumentParser(description="The README's figures, from results/.")
    parser.add_argument("--write", action="store_true",
                        help="rewrite README.md's generated blocks in place")
    args = parser.parse_args(argv)
    if args.write:
        path = os.path.join(ROOT, "README.md")
        with open(path) as f:
            readme = f.read()
        new = write(readme)
        with open(path, "w") as f:
            f.write(new)
        print(f"README.md {'rewritten' if new != readme else 'unchanged'}: {len(new)} characters")
        return
    for name, text in blocks().items():
        print(f"{BEGIN.format(name)}\n{text}\n{END}\n")
    # For the record, not the README: the tight search (experiments/studies/search_bound.py, more
    # phases and a larger population), summed over the seeds it ran for.
    bounds = [json.loads(line) for log in glob.glob(os.path.join(ROOT, "results", "sweeps",
                                                                  "search_bound*.jsonl"))
              for line in open(log)]
    for protocol in PROTOCOLS:
        for task in TIGHT:
            tight = tight_bound(bounds, protocol, task)
            if tight is not None:
                print(f"(the record) tight search, {protocol}, {task}: "
                      f"{tight['success']}/{tight['n']} "
                      f"({tight['heldout_success']}/{tight['heldout_n']} held-out)")


if __name__ == "__main__":
    main()
