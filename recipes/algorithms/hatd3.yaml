# HATD3 (Zhong et al., JMLR 2024; HARL): as HADDPG with twin critics, target policy smoothing per
# agent (algo.policy_noise, algo.noise_clip), policy delay 2 and soft updates in the delayed step.
# docs/algorithms.md. The defaults differ from HARL's in the critic and the actor sharing
# (docs/learning.md, "Centralised critics"); emfac.recipes.paper_overrides("hatd3") restores it.
algo:
  name: hatd3
  critic_input: agent_global  # [o_i, a_i, s, a_-i]; paper (HARL): global
  actor_update: sequential
  action_penalty: 0.1    # as MATD3; paper: 0
