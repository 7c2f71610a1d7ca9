# VMAS navigation through TorchRL's VmasEnv: 3 agents each reach their own goal, avoiding the
# others; continuous actions (VMAS's [-1, 1] force), batched natively. Episodes are truncated
# at 100 steps by TorchRL's StepCounter; "state" is every agent's observation, flattened.
env:
  name: vmas
  task: navigation
  n_defenders: 3
  num_envs: 32
  kwargs:
    max_steps: 100
algo:
  exploration_noise: 0.1
  policy_noise: 0.2
  noise_clip: 0.5
trainer:
  init_random_frames: 4096
  learning_starts: 4096
eval:
  episodes: 32
  num_envs: 32
  max_steps: 200
