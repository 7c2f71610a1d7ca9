# The learning ladder's second rung (docs/learning.md): one defender of one rate type
# (0: agile missile, commanded yaw and pitch rates; the zero action flies straight on), no wind.
env:
  kwargs:
    dynamics_types: [0]
    wind: false
trainer:
  total_frames: 100000
