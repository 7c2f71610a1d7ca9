# One defender against one attacker: all 16 dynamics types (drawn at every reset) and wind.
trainer:
  total_frames: 100000
