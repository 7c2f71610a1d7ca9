# MATD3: centralised per-agent twin critics over the global state and the joint
# action, seen from each agent (its own observation and action first).
algo:
  name: matd3
  critic_input: agent_global  # [o_i, a_i, s, a_-i] (docs/learning.md); paper: global
  action_penalty: 0.1          # keeps the actor off the saturation (docs/learning.md); paper: 0
