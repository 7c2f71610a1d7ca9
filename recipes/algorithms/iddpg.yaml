# Independent DDPG: each agent's critic sees its own observation and action.
algo:
  name: iddpg
  loss: ddpg
  policy_delay: 1
