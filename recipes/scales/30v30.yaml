# 30 defenders against 30 attackers.
env:
  n_defenders: 30
  num_envs: 32   # parallel games: more games make a frame cheaper (docs/trainer.md)
trainer:
  total_frames: 1000000
