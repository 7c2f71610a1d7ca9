# 10 defenders against 10 attackers.
env:
  n_defenders: 10
  num_envs: 64   # parallel games: more games make a frame cheaper (docs/trainer.md)
trainer:
  total_frames: 500000   # a run by hand; an experiment trains its budget's length
                         # (emfac.experiments.learning.BUDGETS: local 393 216 frames)
