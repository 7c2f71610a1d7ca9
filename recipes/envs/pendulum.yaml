# Pendulum-v1 (gymnasium) through TorchRL's GymEnv as a one-agent group; the actor acts in
# [-1, 1], scaled to the pendulum's torque bounds [-2, 2]. Episodes are truncated (not
# terminated) at 200 steps by the id's TimeLimit. Hyperparameters as rl-baselines3-zoo's TD3
# on Pendulum-v1 (gamma 0.98, buffer 200k, lr 1e-3, net [400, 300], one gradient step per
# environment step, exploration noise 0.1, target noise 0.2 clipped at 0.5, tau 0.005),
# with learning from 1 000 steps (rl-zoo: 10 000). benchmarks/pendulum.py checks it.
env:
  name: gym
  task: Pendulum-v1
  n_defenders: 1
  num_envs: 1
algo:
  hidden: [400, 300]
  exploration_noise: 0.1
  policy_noise: 0.2
  noise_clip: 0.5
trainer:
  total_frames: 20000
  frames_per_batch: 1      # one step, then one update (SB3's train_freq 1, gradient_steps 1)
  updates_per_batch: 1
  init_random_frames: 1000
  learning_starts: 1000
  buffer_size: 200000
  gamma: 0.98
  tau: 0.005
  actor_lr: 0.001
eval:
  episodes: 20
  num_envs: 20
  every_frames: 2000
  max_steps: 200
checkpoint:
  every_frames: 10000
logger:
  every_frames: 1000
