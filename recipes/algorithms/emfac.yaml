# EMFAC: per-agent TD3 critics over the attention-weighted observation, the own action and the
# attention-weighted high-level mean action (E_a, f_att trained alternately by the
# representation loss, then frozen). docs/emfac.md
# The own action is a_i itself by default, the paper's a_hat_i with
# algo.emfac.critic_own_action=high_level. EMFAC's settings (high_action_dim, attention_rate,
# ...) are algo.emfac.*, stated with the paper's values in emfac/options.py (EMFACOptions).
algo:
  name: emfac
  critic_input: emfac
  aux_losses: [emfac_representation]
