# Independent TD3: own observation and action, twin critics, delayed policy updates.
algo:
  name: itd3
  critic_input: local
  loss: td3
  policy_delay: 2
