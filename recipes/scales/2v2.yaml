# 2 defenders against 2 attackers.
env:
  n_defenders: 2
  num_envs: 64   # parallel games: more games make a frame cheaper (docs/trainer.md)
trainer:
  total_frames: 200000
