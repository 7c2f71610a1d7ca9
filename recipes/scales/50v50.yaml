# 50 defenders against 50 attackers.
env:
  n_defenders: 50
  num_envs: 16   # parallel games: more games make a frame cheaper (docs/trainer.md)
trainer:
  total_frames: 1000000
