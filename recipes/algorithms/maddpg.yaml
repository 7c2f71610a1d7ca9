# MADDPG: centralised per-agent critics over the global state and the joint action,
# seen from each agent (its own observation and action first). MATD3 with the DDPG loss.
algo:
  name: maddpg
  critic_input: agent_global  # [o_i, a_i, s, a_-i] (docs/learning.md); paper: global
  loss: ddpg
  policy_delay: 1
  action_penalty: 0.1          # as MATD3 (docs/learning.md); paper: 0
