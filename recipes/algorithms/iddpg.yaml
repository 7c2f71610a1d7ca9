# Independent DDPG: each agent's critic sees its own observation and action.
algo:
  name: iddpg
  critic_input: local
  loss: ddpg
  policy_delay: 1
