# EMFAC ablation without attention on the mean action: attention-weighted observation, own
# high-level action, unweighted high-level mean action. docs/emfac.md
# EMFAC's own settings (high_action_dim 4, attention_rate 0.3, ...) are algo.emfac.* with the
# defaults of emfac.modules.emfac_critic_inputs.DEFAULTS (the paper's values).
algo:
  name: emfac_wo_att_a
  critic_input: emfac_wo_att_a
  loss: td3
  policy_delay: 2
  aux_losses: [emfac_representation]
  hidden: [128, 128]
