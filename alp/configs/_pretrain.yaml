# Stage 1 (pretraining) defaults: the paper's appendix B settings. Method configs set
# `method`, `reward` and `idm`; scales set the budget. `base: _env` brings the `env:` section.
base: _env
seed: 0
num_envs: 20            # parallel envs per rank (paper: 20 threads)
env_groups: 1           # 2: step half the envs while the policy acts for the other half (Sample Factory's
                        # double-buffered sampling); 1: act for all, then step all
total_frames: 8000000   # agent steps over all ranks (paper: 8M)
torch_threads: 1         # more threads thrash when the cores are shared
learner_threads: 0       # torch threads for the update, while the envs wait (0: as torch_threads; with
                         # ppo.overlap the envs do not wait and the update runs on torch_threads)
overlap_worker_nice: 10  # with ppo.overlap: the env workers and their engines run this much nicer (0-19), so
                         # that the update thread, which sets the pace, keeps its core. Timing only: the
                         # same numbers come out, and node keys leave it out (docs/benchmarks.md)
device: auto            # auto | cpu | cuda
model:
  backbone: {arch: resnet50, width: 1.0, norm: bn, input_pool: true}
  hidden_size: 512      # recurrent core
  core: lstm            # lstm (the paper's) | gru (Sample Factory's)
  action_embed_dim: 32
method:
  policy: learned       # learned | random (uniform actions, no learning at all)
  pg_to_backbone: true  # false: PPO trains the LSTM and heads only; the backbone gets no PG gradient
  representation: policy  # which network is exported as repr.pt: policy | reward | idm
ppo:
  num_steps: 64         # rollout length per env
  epochs: 4
  num_minibatches: 2    # split by env, whole sequences
  lr: 2.5e-4            # linearly annealed to 0
  eps: 1.0e-5
  lr_anneal: true
  clip: 0.1             # linearly annealed to 0
  clip_anneal: true
  gamma: 0.99
  gae_lambda: 0.95
  entropy_coef: 0.01
  value_coef: 0.5
  max_grad_norm: 0.5
  clip_value_loss: true
  normalize_rewards: rewards  # divide by the running std of: rewards (past rewards, as the paper) | returns (discounted, RND) | centered (rollout mean subtracted first; crl*) | false
  normalize_advantages: false  # true: standardise advantages per minibatch (most PPO code); false: not (DD-PPO, CRL)
  overlap: false        # true: the envs collect the next rollout while the update runs in a background thread,
                        # acted by the weights from before that update (a policy lag of one update;
                        # alp/rl/overlap.py, docs/benchmarks.md); false: in turn, as the paper ran
idm:
  enabled: false
  k: 8                  # actions predicted from k+1 frames
  coef: 1.0             # weight of the IDM loss added to each PPO minibatch loss
  encoder: policy       # policy: shared M_repr | own: a separate backbone trained only by IDM
  proj_hidden: 512
  proj_dim: 512
  pred_hidden: 512
  max_windows: 0        # 0: every valid window of the minibatch
reward:
  type: none            # rnd | crl | none
  encoder: policy       # policy: heads on the policy backbone's detached features | shared: the loss trains
                        # that backbone too (crl only) | own: a separate backbone
  lr: 1.0e-4
  epochs: 1
  num_minibatches: 2
  rnd_hidden: 512
  rnd_out: 64
  crl_hidden: 128
  crl_out: 128
  temperature: 0.07
  view_stats: update    # crl, encoder=shared: the augmented views update the backbone's BatchNorm running
                        # statistics (update) or leave them alone (frozen)
  draws: 1              # crl: the reward is the mean over this many pairs of views (1: the original's one pair;
                        # more only for own, policy or shared encoders)
  # momentum: 0.95      # encoder=momentum only (unset: alp.rl.rewards.MOMENTUM); no other encoder reads it
  # views: {...}        # crl's augmentation (unset: alp.config_schema.Views' defaults; crl.yaml, crl_alp.yaml set it)
speed:
  bf16: false           # true: bf16 autocast of the update's backbone and IDM passes, on CPUs with AMX or
                        # avx512_bf16 (fp32 elsewhere, with a note; alp/models/precision.py)
collect:
  enabled: true
  images_per_scene: 10000  # paper: 10,000 labelled images per train scene... sampled 100 times
  events: 100              # collections spread evenly over training
  min_instances: 0         # keep only frames holding this many labelled instances (0: the paper's uniform subset)
record_frames:
  enabled: false
  chunk_size: 1024
log:
  interval: 1              # updates between TensorBoard writes
  checkpoint_every: 50     # updates
  map_every: 100           # updates between trajectory maps (0: off)
  progress: true           # tqdm bar
  replay_on_resume: true   # replay recorded actions so the envs continue exactly
  # snapshot_frames: [100000, 300000]  # optional (unset: none): also export the representation as
                           # snapshots/repr-FRAMES.pt when the run passes each of these frame counts
                           # (the learning rate still anneals over total_frames: a budget study's probe points)
scales:
  smoke:
    num_envs: 2
    total_frames: 512
    model: {backbone: {arch: resnet18, width: 0.125}, hidden_size: 64, action_embed_dim: 8}
    ppo: {num_steps: 32, num_minibatches: 2}
    idm: {proj_hidden: 64, proj_dim: 64, pred_hidden: 64}
    reward: {rnd_hidden: 64, rnd_out: 32, crl_hidden: 64, crl_out: 64}
    # The smoke data holds objects by construction: 64-step episodes (8 starts over the run) start
    # where an object is in view (env.start_min_instances, the evaluation views' rule), and only
    # frames that hold an object are kept (collect.min_instances); collected at every update.
    env: {max_steps: 64, start_min_instances: 1}
    collect: {images_per_scene: 12, events: 8, min_instances: 1}
    log: {checkpoint_every: 4, map_every: 8}
  cpu:
    num_envs: 8
    env_groups: 2       # measured 1.3x (rnd_alp: 149 -> 194 steps/s with learner_threads 2) on 2 cores
    learner_threads: 2  # a laptop's cores are free while the envs wait; 1 if other jobs share them
    total_frames: 100000
    model: {backbone: {arch: resnet18, width: 0.125}, hidden_size: 256}
    collect: {images_per_scene: 100, events: 20}
    log: {checkpoint_every: 50, map_every: 100}
  cpu-long:
    # the 2-core scale sized to answer the paper's question (docs/calibration.md, docs/results-cpu-long.md):
    # the cpu backbone, three times the frames (one run ~40 min on 2 cores), bf16 updates, and 4,000
    # labelled images per method that each hold an object (the recipe docs/calibration.md measured on such data)
    num_envs: 8
    env_groups: 2
    learner_threads: 2
    # the budget study (docs/results-cpu-long.md): the frozen probes of rnd_alp stop improving after 300k
    # frames (measured to 1M), and rnd's from 100k to 300k
    total_frames: 300000
    model: {backbone: {arch: resnet18, width: 0.125}, hidden_size: 256}
    speed: {bf16: true}
    # 100 events, as the paper: with 20, a scene met at few of them stayed short of its quota (rnd_alp's
    # 1M-frame run of session 22 kept 2,276 of 4,000 images, 10-160 per scene)
    collect: {images_per_scene: 160, events: 100, min_instances: 1}
    log: {checkpoint_every: 50, map_every: 100, snapshot_frames: [100000]}
  paper: {}
