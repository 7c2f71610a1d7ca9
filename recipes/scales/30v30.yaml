# 30 defenders against 30 attackers.
env:
  num_envs: 32   # parallel games: more games make a frame cheaper (docs/trainer.md)
trainer:
  precision: bfloat16  # the update's matmuls in bfloat16: the same return as float32 at
                       # 20v20, 28-44 % less update time at 50v50 (docs/trainer.md, Precision)
  total_frames: 1000000
algo:
  emfac:
    pair_kernels: fused  # f_att's n (n-1) pairs in compiled kernels: the same sums, 1.5-2x
                         # cheaper updates from here on (docs/performance.md)
