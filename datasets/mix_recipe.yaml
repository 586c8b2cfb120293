# Training-mixture recipe (issue 24): the CPU recipe's training arena plus crowd scenes of its
# own, so that a model meets crowds before the held-out scenes (forest, office, square, slow,
# eth_replay, zara_replay, none of which is in the mixture) test it.
#
# The mixture, 614,400 samples beside the arena's 614,400 (`datasets/cpu_recipe.yaml`'s pool):
#   mix_crowd  12 x 7 m hall, 2-24 ORCA walkers by curriculum level, posts and furniture, free placement
#   mix_posts  9 x 9 m, 1-14 ORCA walkers, 12 posts on a jittered 3 x 4 grid, 2 boxes, no walls
#   mix_hotel  recorded pedestrians of ETH's hotel scene (biwi_hotel), 3 posts
#   mix_univ   recorded pedestrians of UCY's univ scene (students003), 3 posts
# `--initial-level uniform` draws each env's density in the two ORCA scenes; zara2 is left out,
# being the held-out zara1's own place.
#
#   for s in mix_crowd mix_posts mix_hotel mix_univ; do
#     vopdata collect sim --scenario $s --out data/mix/$s  --shards 50 --envs 64 --steps 48 --seed 101 --workers 2 --chain-shards 10 --warmup-steps 250 --initial-level uniform
#     vopdata collect sim --scenario $s --out data/mixv/$s --shards 1  --envs 64 --steps 48 --seed 102 --workers 2 --chain-shards 1  --warmup-steps 250 --initial-level uniform
#   done
#   vopdata train data/cpu/train data/mix/* --val data/cpu/val data/mixv/* --out runs/mix --config datasets/mix_recipe.yaml --model vopnet-static --ego-motion
#
# The train section is the CPU recipe's, unchanged, so a run differs from the recipe's only in
# its data (same 24 minutes, same validation cadence; val is the arena's 12,288 samples plus
# 3,072 of each mixture scene).

train:
  history: 5
  model: {}
  val_fraction: 0.1
  batch_size: 128
  max_steps: 100000
  time_budget_min: 24
  lr: 0.003
  min_lr_ratio: 0.02
  warmup_steps: 100
  weight_decay: 0.0001
  grad_clip: 1.0
  alpha: 0.2
  eval_every: 100
  ckpt_every: 250
  log_every: 50
  val_max_samples: 4000
  num_threads: 1
  seed: 0
