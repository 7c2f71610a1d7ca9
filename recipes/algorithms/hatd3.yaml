# HATD3 (Zhong et al., JMLR 2024; HARL): as HADDPG with twin critics, target policy smoothing per
# agent (algo.policy_noise, algo.noise_clip), policy delay 2 and soft updates in the delayed step.
# docs/algorithms.md. The defaults differ from HARL's in the critic and the actor sharing
# (docs/learning.md, "Centralised critics"); emfac.recipes.paper_overrides("hatd3") restores it.
algo:
  name: hatd3
  critic_input: agent_global  # [o_i, a_i, s, a_-i]; paper (HARL): global
  loss: td3              # per-agent critics on each defender's reward; HARL: td3_team (one critic)
  policy_delay: 2
  actor_update: sequential
  share_params: true     # one actor, one sequential step per agent (HARL's share_param)
  action_penalty: 0.1    # as MATD3; paper: 0
