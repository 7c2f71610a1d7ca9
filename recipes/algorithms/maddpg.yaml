# MADDPG: centralised per-agent critics over the global state and the joint action.
algo:
  name: maddpg
  critic_input: global
  loss: ddpg
  policy_delay: 1
