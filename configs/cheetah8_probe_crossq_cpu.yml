# MELTS on MeltsCheetah8-v0 with an exploratory prefix, on the CrossQ backbone and a 2-core CPU. The settings of
# configs/cheetah8_cpu.yml (SCALED_REFERENCE preset, learned entropy coefficient, one gradient step per 2 env steps, GRU of
# 64, episode reconstruction of 17 rows) with:
# - probe_steps 24, probe "random": the first 24 actions of every episode (training and evaluation) are a fixed table
#   of uniform random actions, and the window keeps those 24 transitions for the rest of the episode beside the last
#   16. At rest the Cheetah-8 rewards hardly tell the base tasks apart; after these 24 steps a Bayes classifier over
#   the suite's tasks names the base task about 0.9 of the time, and the cheetah never flips (the "sine" probe, as
#   informative, flips it in a third of the episodes): benchmarks/task_identification.py. A deviation from the
#   reference (docs/reference.md); the probe's steps count in every return;
# - standardize_targets: the reconstruction error of each dim of s' and r weighed by the inverse of its running
#   variance (the raw loss weighs s' far above r, while on Cheetah-8 only r carries the task);
# - the DPMM fitted on windows of the newest 10,000 transitions whose probe is complete (fit_min_context 24).
# Measured (docs/learning.md, "Cheetah-8") at 120k: 3, 1 and 1 of 8 base tasks above -150 on seeds 0, 1, 2 (mean
# -190.4; without standardize_targets 1 of 8, without the prefix 0 of 8, seed 0); at 200k (-n 200000) seeds 1 / 2:
# 2 / 1 of 8, DPMM K 9 / 9, ARI 0.48 / 0.63, base-task probe 0.59 / 0.77 on test windows; the CrossQ oracle with the
# same probe 3 and 6 of 8 (seeds 1, 2). Measured without gain at 200k on seeds 1 and 2: the posterior's mean in the
# updates (sac_context: mean) and twice the task-inference steps (ratio: 0.25). Baselines on the same settings and budget:
# --algo melts_crossq_gauss | crossq | crossq_oracle (the baselines run the same probe inside reset()).
description: "MELTS (CrossQ backbone) with a 24-step random-action probe and standardised targets on MeltsCheetah8-v0, CPU setting"
algo: melts_crossq_dpmm
env: MeltsCheetah8-v0
preset: scaled_reference
n_timesteps: 120000
eval_freq: 20000
eval_episodes: 1
num_threads: 1
hyperparams:
  ent_coef: auto
  train_freq: 2
  gradient_steps: 1
  task_inference_kwargs:
    encoder_hidden_dim: 64
    reconstruction: episode
    reconstruction_rows: 17
    probe_steps: 24
    probe: random
    standardize_targets: true
  prior_kwargs: {fit_recent: 10000, fit_min_context: 24}
