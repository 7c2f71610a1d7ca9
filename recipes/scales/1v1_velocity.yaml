# The learning ladder's first rung (docs/learning.md): one defender of one velocity type
# (12: yaw and pitch set relative to the line of sight, slow, low wind gain), no wind.
env:
  kwargs:
    dynamics_types: [12]
    wind: false
trainer:
  total_frames: 100000
