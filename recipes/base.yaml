# Defaults every recipe starts from: the paper's hyperparameter table, except where a measured
# setting learns better (each marked "paper:", with the paper's value one override away;
# docs/learning.md has the measurements).
# A recipe is base.yaml <- algorithms/<algo>.yaml <- scales/<n>v<n>.yaml (or envs/<env>.yaml)
# <- key=value overrides, merged in OmegaConf struct mode: a key that is not declared here is
# an error.
recipe: ???            # filled by the loader: <algo>_<n>v<n> or <algo>_<env>
seed: 0

env:
  name: perimeter_defense  # emfac.envs.ENVS: perimeter_defense | gym | mpe | vmas
  task: null           # the task within gym/mpe/vmas (Pendulum-v1, simple_spread_v4, navigation)
  n_defenders: 5       # agents in the group (1 for gym)
  n_attackers: null    # null: as many attackers as defenders
  num_envs: 64         # parallel games in one batched PerimeterDefenseEnv
  kwargs:              # passed to PerimeterDefenseEnv(**kwargs); open (not struct); an
                       # envs/<env>.yaml replaces them with its own (the task's arguments)
    action_repeat: 4   # each action held for 4 steps of dt (decisions at 5 Hz); paper: 1,
                       # which GameConfig.action_repeat keeps as the game's own default; 4 is
                       # the learners' measured setting (docs/learning.md: the velocity types
                       # learn only with it)
    obs_turn_rate: true  # the own turn rate (a gyro's reading) in the observation; paper:
                         # false (docs/references.md: without it the acceleration types are lost)

algo:
  name: ???
  learn: true          # false: scripted policy, evaluation only
  actor: mlp           # emfac.registry.ACTORS
  critic_input: local  # emfac.registry.CRITIC_INPUTS
  loss: td3            # emfac.registry.LOSSES
  actor_update: simultaneous  # one of the learner's actor_updates (HATD3, HADDPG: sequential)
  aux_losses: []       # checked by the learner (EMFAC: emfac_representation), run after every critic update
  mlp: per_agent       # per_agent (batched matmul) | multiagent_mlp (TorchRL MultiAgentMLP)
  hidden: [128, 128]
  activation: relu
  # network options (docs/learning.md); the paper: one network per agent, type as type/15
  share_params: true   # one actor and one critic for all defenders (+ one-hot agent id for a
                       # global critic); paper: false (one network per defender)
  type_input: onehot   # onehot: type/15 and its one-hot; paper: scalar (type/15 only)
  input_norm: false    # LayerNorm on the network input (HARL's feature normalisation)
  init: default        # default (nn.Linear) | orthogonal (HARL: hidden gain sqrt 2, zero bias)
  actor_out_gain: 0.01 # the actor's output-layer gain under init=orthogonal (HARL)
  exploration_noise: 0.05  # paper: 0.1 (18 degrees of heading error for the velocity types)
  exploration_noise_by_control: null  # {missile_agile: 0.1, ...}: the scale per control
                                      # variant; the variants left out keep exploration_noise
  policy_noise: 0.1        # paper: 0.2
  noise_clip: 0.25         # paper: 0.5 (HARL's default)
  num_qvalue_nets: 2
  vmap_critics: false  # TD3: the twin critics one after the other (true: in one torch.vmap, 1.2x slower on CPU; equal within float rounding)
  policy_delay: 2      # TD3 delayed policy (and target) updates
  mask_done_agents: false  # true: rows of defenders already done enter no loss (HARL's mask)
  action_penalty: 0.0  # actor loss + this * mean(a^2) (HER's action_l2); paper: 0
  loss_function: l2
  dodge: true          # rule_based only
  planner_memory: true # planner_obs only: false makes it a memoryless law, as an MLP actor is
  teacher: planner     # dagger only: the emfac.registry.ACTORS entry that labels the states
  # algo.emfac (EMFAC and its ablations) and algo.mean_field (MTMFAC, EMFAC w/o EMF): their
  # keys and defaults are emfac/options.py's EMFACOptions and MeanFieldOptions, stated there only

trainer:
  total_frames: 200000
  frames_per_batch: 1024     # frames collected between two rounds of updates
  updates_per_batch: 64      # gradient updates per collected batch (1 per 16 frames)
  init_random_frames: 20480  # uniform random actions first; paper: 2560 (PAPER_OVERRIDES,
                             # with learning_starts)
  learning_starts: 20480     # no update before the buffer holds this many frames (about two
                             # games per environment: captures and ends are in the buffer)
  batch_size: 256
  agent_rows: null           # null: every agent of every sampled frame enters the critic and
                             # actor losses; R: R (frame, agent) rows, R / n frames per agent
                             # (a multiple of n, at most batch_size x n; docs/trainer.md)
  live_rows: false           # true (with algo.mask_done_agents): the critic heads run on the
                             # rows the done mask keeps only; the same losses, less work
  buffer_size: 100000
  replay_obs_dtype: float32  # float32 | float16: the replay's stored observations (returned as
                             # float32; float16 halves the replay, emfac/replay.py)
  gamma: 0.99
  n_step: 1                  # n-step returns (emfac/replay.py): the window stops at each
                             # agent's own done; 1 is TD(0), the paper's
  tau: 0.05                  # paper: 0.005 (a 400-update lag at policy_delay 2)
  actor_lr: 0.0005
  critic_lr: 0.001
  max_grad_norm: null
  max_wall_time_s: null      # stop (evaluate, checkpoint, summarise) after this much training time
  num_threads: null          # torch.set_num_threads; null leaves the default
  device: cpu                # where the games, the replay and the networks live (cuda: one GPU)
  precision: float32         # the gradient update's matmuls: float32 | bfloat16 (autocast; weights,
                             # optimiser state, losses and output layers stay float32;
                             # emfac/precision.py); bfloat16 falls back to float32 with one line
                             # on a machine without native bfloat16 matmuls
  compile: null              # null | default | reduce-overhead | max-autotune: the critic and
                             # actor losses with their backward under torch.compile in that
                             # mode (reduce-overhead: CUDA graphs on a GPU; emfac/compiled.py)
  progress: true

eval:
  episodes: 64               # 64 games x n attackers: success to about +-0.03
  num_envs: 64
  seed: 1000003              # the same for every recipe and training seed
  every_frames: 20000
  max_steps: 2000

checkpoint:
  every_frames: 20000
  save_buffer: true          # the replay in chunks, each checkpoint the rows since the one before; false: on resume the buffer starts empty and refills; stop: a chunk only when a signal stops the run

logger:
  backend: csv               # csv | wandb (TorchRL loggers)
  project: emfac
  online: false              # wandb runs offline unless this is true
  every_frames: 2048         # one metrics.csv row per this many frames

run:
  root: runs
  id: null                   # null: <date>-<time>-s<seed>
