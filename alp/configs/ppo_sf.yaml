# Throughput reference, shaped like Sample Factory's ViZDoom default run: PPO only (no reward
# model, no IDM, no label collection, no label buffers rendered), one epoch over one minibatch
# per rollout, Sample Factory's conv encoder (~1.3M parameters) on frames resized from
# 160x120 to 128x72, and a GRU 512 core. Its reward is 0, so it learns nothing useful: it is
# for `alp bench pretrain`. Like Sample Factory it overlaps simulation with inference
# (env_groups: 2, its double-buffered sampling) and learns on both cores (learner_threads: 2).
# At the 2-core scales it runs 16 envs, as many as alp/bench/sample_factory.sh gives Sample Factory
# (2 workers x 8 envs), so one update learns from 16 x 64 = 1,024 steps, Sample Factory's batch_size.
base: _pretrain
env_groups: 2
learner_threads: 2
method: {policy: learned, pg_to_backbone: true, representation: policy}
ppo: {epochs: 1, num_minibatches: 1}
idm: {enabled: false}
reward: {type: none}
collect: {enabled: false}
env: {labels: false, obs_size: 128x72, resolution: 160x120, start_min_instances: 0}  # Sample Factory's, at every scale
model: {backbone: {arch: sf_conv}, hidden_size: 512, core: gru}  # at every scale: a config's own values
                                                                  # beat its base's scales
scales:  # the env count only: the encoder above holds at every scale
  cpu: {num_envs: 16}
  cpu-long: {num_envs: 16}
