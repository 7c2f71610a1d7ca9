# 20 defenders against 20 attackers.
env:
  num_envs: 32   # parallel games: more games make a frame cheaper (docs/trainer.md)
trainer:
  total_frames: 1000000  # the paper's length; an experiment trains its budget's
                         # (emfac.experiments.learning.BUDGETS: local 393 216 frames)
