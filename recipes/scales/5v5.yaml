# 5 defenders against 5 attackers.
env:
  n_defenders: 5
  num_envs: 64   # parallel games: more games make a frame cheaper (docs/trainer.md)
trainer:
  total_frames: 393216   # 23 360 updates: the experiments' local budget, so `make train` trains
                         # what every stored 5v5 result trained (docs/learning.md)
