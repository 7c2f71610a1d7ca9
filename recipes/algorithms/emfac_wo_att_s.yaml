# EMFAC ablation without attention on the observation: full observation, own action,
# attention-weighted high-level mean action. docs/emfac.md
# The own action is a_i itself by default, the paper's a_hat_i with
# algo.emfac.critic_own_action=high_level. EMFAC's settings (high_action_dim, attention_rate,
# ...) are algo.emfac.*, stated with the paper's values in emfac/options.py (EMFACOptions).
algo:
  name: emfac_wo_att_s
  critic_input: emfac_wo_att_s
  aux_losses: [emfac_representation]
