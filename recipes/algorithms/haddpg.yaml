# HADDPG (Zhong et al., JMLR 2024; HARL): actors updated one after another in a fresh random
# order, each seeing the actions already updated in this round. docs/algorithms.md. It is
# HATD3 with the DDPG loss (one critic per agent, no smoothing, no delay), so its defaults
# differ from HARL's where HATD3's do (docs/learning.md, "Centralised critics");
# emfac.recipes.paper_overrides("haddpg") restores HARL's one team critic on the global state.
algo:
  name: haddpg
  critic_input: agent_global  # [o_i, a_i, s, a_-i]; paper (HARL): global
  loss: ddpg             # per-agent critics on each defender's reward; HARL: ddpg_team
  policy_delay: 1
  actor_update: sequential
  action_penalty: 0.1    # as HATD3; paper: 0
