# MADDPG: centralised per-agent critics over the global state and the joint action,
# seen from each agent (its own observation and action first).
algo:
  name: maddpg
  critic_input: agent_global  # [o_i, a_i, s, a_-i] (docs/learning.md); paper: global
  loss: ddpg
  policy_delay: 1
