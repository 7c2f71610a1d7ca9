# 100 defenders against 100 attackers (beyond the paper's 50).
env:
  num_envs: 8    # parallel games: each frame is already 100 agents' rows
trainer:
  precision: bfloat16  # the update's matmuls in bfloat16: the same return as float32 at
                       # 20v20, 28-44 % less update time at 50v50 (docs/trainer.md, Precision)
  total_frames: 1000000
  replay_obs_dtype: float16  # 1e5 frames of 100 agents: 18.3 GB in float32, 9.2 GB in float16
                             # (docs/trainer.md, the memory check)
algo:
  emfac:
    pair_kernels: fused  # f_att's n (n-1) pairs in compiled kernels: the same sums, 1.5-2x
                         # cheaper updates from here on (docs/performance.md)
