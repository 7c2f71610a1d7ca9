# MPE simple_spread (mpe2's simple_spread_v4, PettingZoo parallel API) through TorchRL's
# PettingZooWrapper: N = 3 agents cover 3 landmarks; continuous actions in [0, 1]^5, scaled
# from the actor's [-1, 1]; the env's own state() (every agent's observation) is the
# centralised critics' "state". Episodes end (truncated, not terminal) after 25 steps.
env:
  name: mpe
  task: simple_spread_v4
  n_defenders: 3
  num_envs: 8
  kwargs:
    max_cycles: 25
    local_ratio: 0.5
algo:
  exploration_noise: 0.1
  policy_noise: 0.2
  noise_clip: 0.5
trainer:
  frames_per_batch: 200
  updates_per_batch: 50    # one update per 4 frames
  init_random_frames: 2000
  learning_starts: 2000
  gamma: 0.95              # MADDPG's on MPE (Lowe et al., 2017)
  tau: 0.01
  actor_lr: 0.001
eval:
  episodes: 40
  num_envs: 40
  every_frames: 5000
  max_steps: 100
logger:
  every_frames: 1000
