# HATD3 (Zhong et al., JMLR 2024; HARL): as HADDPG with twin critics, target policy smoothing per
# agent (algo.policy_noise, algo.noise_clip), policy delay 2 and soft updates in the delayed step.
# docs/algorithms.md
algo:
  name: hatd3
  critic_input: global
  loss: td3_team         # one centralised twin critic (HARL); `td3`: per-agent critics as matd3
  policy_delay: 2
  actor_update: sequential
  share_params: false    # the heterogeneous-agent update needs one actor per agent (HARL)
