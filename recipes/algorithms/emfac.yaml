# EMFAC: per-agent TD3 critics over the attention-weighted observation, the own high-level
# action and the attention-weighted high-level mean action (E_a, f_att trained alternately by
# the representation loss, then frozen). docs/emfac.md
# EMFAC's own settings (high_action_dim 4, attention_rate 0.3, ...) are algo.emfac.* with the
# defaults of emfac.modules.emfac_critic_inputs.DEFAULTS (the paper's values).
algo:
  name: emfac
  critic_input: emfac
  loss: td3
  policy_delay: 2
  aux_losses: [emfac_representation]
  hidden: [128, 128]
