# 10 defenders against 10 attackers.
trainer:
  total_frames: 500000   # a run by hand; an experiment trains its budget's length
                         # (emfac.experiments.learning.BUDGETS: local 393 216 frames)
