"""The reproduction around darc.py, by role; each script runs from the project's folder as a
module, e.g. `python -m experiments.checks.mujoco_check`:

  runner/   the reproduction itself: the runner behind `python darc.py` (reproduce.py), every
            setting of both protocols (protocols.py), the figures and GIFs (figures.py)
  docs/     documents built from the committed results: the README's tables, the notebook
  studies/  studies of a choice: the sweeps, the noise tube, the search bound, the PD gains,
            the circle's approach, the Appendix table, where a training's time goes (profile)
  checks/   checks against a reference: MuJoCo's Reacher-v5, PyTorch, stable-baselines3, and
            the mutations the tests must catch
"""
