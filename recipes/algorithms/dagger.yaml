# Beyond the paper: a student actor on the observation alone, taught by the privileged
# planner (DAgger, beta = 0; emfac/losses/imitation.py). No critic, no reward in its loss:
# a reference for what the observation allows, never one of the paper's algorithms.
algo:
  name: dagger
  loss: imitation
  mask_done_agents: true
trainer:
  init_random_frames: 0   # every collected step needs the teacher's label
