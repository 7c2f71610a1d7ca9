# 5 defenders against 5 attackers.
env:
  n_defenders: 5
  num_envs: 64   # parallel games: more games make a frame cheaper (docs/trainer.md)
trainer:
  total_frames: 400000   # about 23 000 updates (docs/learning.md: the 5v5 curves)
