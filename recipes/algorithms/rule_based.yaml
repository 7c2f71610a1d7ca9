# Scripted baseline: fly to the optimal breach point, dodge when too close (no learning).
algo:
  name: rule_based
  learn: false
  actor: rule_based
