# CPU recipe: collect -> label -> train -> evaluate VOP-Net in about 30 minutes on 2 cores.
#
# The `collect` section lists the flags of `vopdata collect sim` for three disjoint runs (the
# training pool, a validation set and a held-out test set, each with its own seed); the
# `train` section is a TrainConfig that `vopdata train --config datasets/cpu_recipe.yaml`
# reads (only the `train:` section).
#
#   vopdata collect sim --scenario training --out data/cpu/train --shards 200 --envs 64 --steps 48 --seed 0 --workers 2 --chain-shards 10 --warmup-steps 250 --initial-level uniform
#   vopdata collect sim --scenario training --out data/cpu/val   --shards 4  --envs 64 --steps 48 --seed 2 --workers 2 --chain-shards 2  --warmup-steps 250 --initial-level uniform
#   vopdata collect sim --scenario training --out data/cpu/test  --shards 20 --envs 64 --steps 48 --seed 3 --workers 2 --chain-shards 2  --warmup-steps 250 --initial-level uniform
#   vopdata train data/cpu/train --val data/cpu/val --out runs/cpu --config datasets/cpu_recipe.yaml
#   vopdata eval runs/cpu/best.pt data/cpu/test --baselines --json > runs/cpu/eval.json
#
# Why `--initial-level uniform`: the training scenario starts every env at curriculum level 0
# by default, which has no obstacle but the walls (n_o = floor(N_o * 0.1 * (1 + l)) is 0 for
# every group), and level 1 has a single cylinder, so a short collection would be almost
# static. Drawing each env's starting level uniformly from 0..9 mixes all levels from the
# first step; the curriculum then promotes/demotes envs as usual. The 250 unrecorded warm-up
# steps (5 s of sim time) only let obstacles get moving and episodes desynchronise before
# recording starts. Chains of 10 shards keep the rollouts continuous (episodes straddle shards
# inside a chain, so `vopdata train` splits DATA by chain when it holds out val itself; here
# val is a separate collection).
#
# Budget (2 cores, measured by `python bench/study_cpu_recipe.py --out runs/study24 --parallel 2
# --threads 1`, which trains two runs at a time, one core each): collecting and labelling the
# 614,400 + 12,288 + 61,440 samples took 100 s (73 + 11, and 16 for the test set, timed on its
# own with `time vopdata collect sim ...`), loading them into the trainer
# 36 s, training `time_budget_min` = 24 minutes (validations included; the cosine follows the
# budget) and evaluating the test set with both baselines 125 s (also timed on its own): about
# 28 minutes added up
# (a lone recipe run has not been timed end to end). The default
# vopnet() (T = 5) trained at about 520 samples/s on one thread: 745,856 samples seen, 1.2
# epochs (the paper: 491M samples).
#
# Why 614,400 training samples: collection is cheap next to training (about 15,000 samples/s
# against 500), and with this recipe's first pool of 122,880 the model overfitted: the same
# 24 minutes reached test MSE 0.193, no better than 6 minutes, while its training batches read
# 0.11. Why a 61,440-sample test set: a first 12,288-sample one (4 shards, seed 1) read 0.024
# IoU below the validation set, while this one agrees with it within 0.002; 128 rollout
# segments were too few.
# `num_threads: 1` because two trainings share the 2 cores in the study; a lone run on an idle
# machine may try 2. Studies on the same data and budget change one flag and the run folder:
#
#   --fraction 0.5 --out runs/cpu_half      # the 50%d study (same val set)
#   --history 1    --out runs/cpu_t1        # baseline 1: the single-frame model
#   --ego-motion   --out runs/cpu_ego       # ego-motion-compensated temporal channel
#
# `python bench/study_cpu_recipe.py --minutes M --out DIR` runs all of this (collection, the
# four trainings with M minutes each, evaluation with the baselines) and prints the tables.
# Baselines 2 (cluster-track-VO) and 3 (static world) need no training: `--baselines` above.

collect:
  scenario: training
  train: {shards: 200, envs: 64, steps: 48, seed: 0, workers: 2, chain_shards: 10, warmup_steps: 250, initial_level: uniform}  # 614,400 samples
  val: {shards: 4, envs: 64, steps: 48, seed: 2, workers: 2, chain_shards: 2, warmup_steps: 250, initial_level: uniform}     # 12,288 samples
  test: {shards: 20, envs: 64, steps: 48, seed: 3, workers: 2, chain_shards: 2, warmup_steps: 250, initial_level: uniform}   # 61,440 held out

train:
  history: 5                 # T: current frame + 4 previous
  model: {}                  # the default vopnet() (360 beams, d = 360)
  val_fraction: 0.1          # used only without --val: 1 of the 4 chains would validate
  batch_size: 128
  max_steps: 100000          # an upper bound; the time budget ends the run first
  time_budget_min: 24
  lr: 0.003
  min_lr_ratio: 0.02
  warmup_steps: 100
  weight_decay: 0.0001
  grad_clip: 1.0
  alpha: 0.2                 # the paper's loss weight
  eval_every: 100            # ~1 validation per 40 s: a learning curve of ~35 points
  ckpt_every: 250
  log_every: 50
  val_max_samples: 4000      # evenly spaced val samples per validation
  num_threads: 1             # torch CPU threads (see Budget above)
  seed: 0
