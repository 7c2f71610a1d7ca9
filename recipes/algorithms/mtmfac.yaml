# MTMFAC (Subramanian et al., 2020), actor-critic form on TD3: defender i's critic sees o_i, a_i
# and, for each of the 16 dynamics types, the mean action of the other live defenders of that
# type with a presence flag. docs/algorithms.md
algo:
  name: mtmfac
  critic_input: mtmf
