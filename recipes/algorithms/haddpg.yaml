# HADDPG (Zhong et al., JMLR 2024; HARL): one centralised critic (team reward = mean defender
# reward) on the global state and the joint
# action, per-agent actors updated one after another in a fresh random order, each seeing the
# actions already updated in this round. docs/algorithms.md
algo:
  name: haddpg
  critic_input: global
  loss: ddpg_team        # one centralised critic (HARL); `ddpg`: per-agent critics as maddpg
  policy_delay: 1
  actor_update: sequential
  share_params: false    # the heterogeneous-agent update needs one actor per agent (HARL)
