"""What each protocol changes from darc.py's own settings, one literal per protocol.

"paper": the paper's method as written, filled in where it is silent; "ours": darc.py's recipe
for each kind of task (darc.RECIPES, each choice measured over 4 seeds, 3 on the circle;
docs/research.md), which it changes only by seeds, budgets and the search. For each task:
  seeds      training seeds; seed s trains every model with CESN s (stage 1, fitted with seed s)
  cesn       what changes in darc.fit_task_cesn's arguments (the CESN's inputs, augmentation
             and settings) from the recipe's and CESN's defaults
  search     darc.search_contexts' strength (None: no search)
  darc, ppo, ppo_k1
             each trained model: its episodes and what changes from darc.train's defaults:
             parallel envs (num_envs), TaskEnv's options (env_kw) and PPO's settings (ppo_kw),
             each replacing the recipe's where given; the decision period k where it is not the
             task's; std_from, the paper's std schedule as a rule (scaled_std) that the runner
             resolves after the budget.
`python darc.py --show-settings` prints every setting, resolved, defaults included.
"""

# The paper's PPO: its numbers (actor and critic of four layers, two hidden, 2,000 transitions
# per update used over 100 epochs, read as 100 full-batch steps, Adam 1e-3 actor / 1e-4 critic),
# completed by PPO-PyTorch (nikhilbarhate99/PPO-PyTorch), whose structure and words the paper's
# text matches (experiments/studies/sweep_stage2.py holds the other reading, Spinning Up's; the
# research record measures both): tanh layers (of 32 units, not its 64, which would take the
# protocol past 3 hours), a tanh on the mean, a fixed (not learned) std, here PPO-PyTorch's
# own 0.6 lowered by 0.05 every 250,000 steps down to 0.1 (the protocol's runs replace it:
# scaled_std below, from PAPER_STD = 0.1; sweep_stage2 measures PPO-PyTorch's), gamma 0.99,
# Monte Carlo returns standardised over the rollout with advantage = return - V of the rollout,
# loss -min(...) + 0.5 MSE - 0.01 entropy (vf_coef 1, no value clip), PyTorch's Adam epsilon
# and float32; no annealing, gradient clipping, or observation or reward normalisation.
PAPER_PPO = dict(hidden=(32, 32), rollout_steps=2000, epochs=100, minibatch_size=2000,
                 gamma=0.99, clip=0.2, ent_coef=0.01, vf_coef=1.0, clip_vloss=False,
                 lr_actor=1e-3, lr_critic=1e-4,
                 anneal_lr=False, max_grad_norm=None, adam_eps=1e-8, normalize_obs=False,
                 scale_rewards=False, dtype="float32", returns="normalized_mc", fixed_std=0.6,
                 std_decay=(0.05, 250_000, 0.1), tanh_mean=True)
# The paper does not state its PPO's exploration, and the protocol's result turns on it. Its
# initial std is the noise tube's (experiments/studies/noise_tube.py; docs/research.md): the
# largest of 0.6, 0.3, 0.1 and 0.05 at which the search's best plans, played with that noise on
# every action, still earn more training reward than a = 0 (the context at the arm's base, where
# a fresh policy starts) on the obstacle task. That is 0.1 (-0.9 against -6.3, 4 seeds; at 0.2
# -16.4 against -6.3). On reaching the plans lose at sigma 0 (-37.9 against -8.7) and above it
# differ from a = 0 by less than the noise, and the circle has no search, so every run, DARC's
# and the torque baseline's, explores from 0.1, as the paper uses one PPO.
PAPER_STD = 0.1
# PPO-PyTorch's Monte Carlo returns do not bootstrap where a rollout cuts an episode, and it
# collects whole episodes (its update period is a multiple of the episode). So each env's
# share of the paper's 2,000 transitions holds whole episodes: 50 envs x 40 decisions where
# that does (reaching: 20 episodes of 2, obstacle: 2 of 20), else the whole number of episodes
# nearest to 2,000, one per env (circle: 33 envs x 60 decisions = 1,980, as one batch).
CIRCLE_ROLLOUT = dict(rollout_steps=33 * 60, minibatch_size=33 * 60)


def scaled_std(s0, decisions):
    """PPO-PyTorch's std schedule (0.6 lowered by 0.05 every 250,000 steps to 0.1: ten steps in
    the first 5/6 of its 3,000,000) from s0 and scaled to a run of `decisions` decisions in all
    (episodes x decisions per episode): s0 lowered by s0 / 12 every decisions / 12 to s0 / 6.
    PPO.current_std rounds each lowered std to 4 digits, not the floor: 0.0167, then 0.016667."""
    return dict(fixed_std=s0, std_decay=(round(s0 / 12, 6), max(1, decisions // 12),
                                         round(s0 / 6, 6)))


# Ours is darc.py's own recipe for each kind of task (darc.RECIPES: the CESN's ridge, TaskEnv's
# options and the PPO settings of DARC and of PPO on torques); the protocol adds only its seeds,
# the search, the budgets and PPO acting every step (ppo_k1, a task of k = 1 with a wide std).
PPO_K1 = dict(env_kw=dict(time_left=True), ppo_kw=dict(init_log_std=-0.5, dtype="float32",
                                                       clip_vloss=False))

PROTOCOLS = {
    "paper": {
        # On Reacher's joints a CESN driven by the context alone must get an open-loop torque
        # sequence into a double integrator right to its last step: a slow reservoir and a
        # weak ridge reproduce most demonstrations (161/200, against 8/200 with ours' CESN).
        # 50 envs x 40 decisions: the paper's 2,000 transitions per update.
        "reach": dict(
            seeds=2, search=dict(phases=2, population=16, iterations=10),
            cesn=dict(feedback=False, augment=None, spectral_radius=0.95, leak=0.2, ridge=1e-6),
            darc=dict(episodes=50_000, num_envs=50, env_kw=dict(action="context"),
                      ppo_kw=PAPER_PPO, std_from=PAPER_STD),
            ppo=dict(episodes=200_000, num_envs=50, env_kw={}, ppo_kw=PAPER_PPO,
                     std_from=PAPER_STD)),
        # With feedback a leak of 0.3 reproduces more (314/320 against 285/320 demonstrations;
        # the circle's CESN alone 17.7 against 34.8 mm), at ridge 1 (ours' obstacle recipe has
        # 0.1). The circle reuses the obstacle task's demonstrations, as the paper its CESN.
        "obstacle": dict(
            seeds=4, search=dict(phases=4, population=16, iterations=10),
            cesn=dict(augment="paper", n_reservoir=300, leak=0.3, ridge=1.0),
            darc=dict(episodes=50_000, num_envs=50, env_kw=dict(action="context"),
                      ppo_kw=PAPER_PPO, std_from=PAPER_STD),
            ppo=dict(episodes=200_000, num_envs=50, env_kw={}, ppo_kw=PAPER_PPO,
                     std_from=PAPER_STD)),
        "circle": dict(
            seeds=3, search=None,
            cesn=dict(augment="paper", n_reservoir=300, leak=0.3),
            darc=dict(episodes=30_000, num_envs=33, env_kw=dict(action="context"),
                      ppo_kw={**PAPER_PPO, **CIRCLE_ROLLOUT}, std_from=PAPER_STD),
            ppo=dict(episodes=30_000, num_envs=33, env_kw={},
                     ppo_kw={**PAPER_PPO, **CIRCLE_ROLLOUT}, std_from=PAPER_STD)),
    },
    "ours": {
        "reach": dict(seeds=2, search=dict(phases=2, population=16, iterations=10), cesn={},
                      darc=dict(episodes=20_000), ppo=dict(episodes=20_000),
                      ppo_k1=dict(episodes=20_000, k=1, **PPO_K1)),
        "obstacle": dict(seeds=4, search=dict(phases=4, population=16, iterations=10), cesn={},
                         darc=dict(episodes=15_000), ppo=dict(episodes=15_000),
                         ppo_k1=dict(episodes=15_000, k=1, **PPO_K1)),
        "circle": dict(seeds=3, search=None, cesn={}, darc=dict(episodes=6_000),
                       ppo=dict(episodes=6_000),
                       ppo_k1=dict(episodes=6_000, k=1, env_kw={},
                                   ppo_kw=PPO_K1["ppo_kw"])),
    },
}
# --quick, the quick start: seed 0 at the smallest budget where ours' DARC is ahead, read off
# seed 0's learning curves of longer runs (`python darc.py TASK --quick --episodes N --models
# cesn,darc,ppo`, N = 6,144, 3,072, 2,432): reaching DARC 44/64 after 3,072 episodes (the CESN
# alone 12/64), the obstacle task 60/64 after 1,280 (41/64), the circle 8.5 mm after 1,216
# (10.5 mm). A run of that budget anneals its learning rates sooner, so `python darc.py --quick`
# ends lower (measured at commit 46e46d0): DARC 24/64, 54/64 and 8.55 mm, PPO on torques 1/64,
# 0/64 and 46.24 mm. The search is a small one.
QUICK = dict(seeds=1, episodes={"reach": 3072, "obstacle": 1280, "circle": 1216},
             search=dict(population=4, iterations=2))
TRAINED = ("darc", "ppo", "ppo_k1")
ON_REQUEST = ("ppo_k1",)     # trained only when --models names it
# The paper's results, printed beside ours.
PAPER_RESULTS = {
    "reach": {"cesn": "2/128", "darc": "77/128", "ppo": "15/128"},
    "obstacle": {"cesn": "0/256", "darc": "256/256", "ppo": "171/256"},
    "circle": {"pd": "ground truth", "cesn": "worst", "darc": "close to PD", "ppo": "worse"},
}
