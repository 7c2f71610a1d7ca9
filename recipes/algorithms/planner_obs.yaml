# Reference planner (no learning) on the actor's observation only, with a memory of the last
# decision (the attacker's velocity and the own turn rate from successive observations): what
# the observation allows. perimeter_defense.planner, docs/learning.md
algo:
  name: planner_obs
  learn: false
  actor: planner_obs
