# MATD3: centralised per-agent twin critics over the global state and the joint action.
algo:
  name: matd3
  critic_input: global
  loss: td3
  policy_delay: 2
