# One defender against one attacker: all 16 dynamics types (drawn at every reset) and wind.
env:
  n_defenders: 1
  num_envs: 64
trainer:
  total_frames: 100000
