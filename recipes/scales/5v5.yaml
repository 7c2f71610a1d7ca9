# 5 defenders against 5 attackers.
trainer:
  total_frames: 393216   # 23 360 updates: the experiments' local budget, so `make train` trains
                         # what every stored 5v5 result trained (docs/learning.md)
