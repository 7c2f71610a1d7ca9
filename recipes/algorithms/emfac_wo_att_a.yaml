# EMFAC ablation without attention on the mean action: attention-weighted observation, own
# action, unweighted high-level mean action. docs/emfac.md
# The own action is a_i itself by default, the paper's a_hat_i with
# algo.emfac.critic_own_action=high_level. EMFAC's settings (high_action_dim, attention_rate,
# ...) are algo.emfac.*, stated with the paper's values in emfac/options.py (EMFACOptions).
algo:
  name: emfac_wo_att_a
  critic_input: emfac_wo_att_a
  aux_losses: [emfac_representation]
