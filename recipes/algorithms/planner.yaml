# Reference planner (no learning), privileged: it reads the simulator's state (the breach
# point, the others' velocities, the own turn rate), which no deployed defender has. The top
# line of the results; never part of a learner. perimeter_defense.planner, docs/learning.md
algo:
  name: planner
  learn: false
  actor: planner
