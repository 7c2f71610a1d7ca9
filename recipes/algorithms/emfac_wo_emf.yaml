# EMFAC ablation w/o the embedded mean field: MTMFAC plus EMFAC's agent-level attention (top-k
# weighted observation, attention-weighted per-type mean actions); f_att trained by EMFAC's
# reward decoder loss (Eq. L2) only. docs/algorithms.md
algo:
  name: emfac_wo_emf
  critic_input: mtmf_attention
  aux_losses: [attention_representation]
