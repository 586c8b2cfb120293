# Training mixture (issue 24): recorded pedestrians of the univ scene (students003.txt), with posts,
# for `datasets/mix_recipe.yaml`. The held-out replays are eth (biwi_eth) and zara1
# (crowds_zara01); zara2 is left out of the mixture too, being zara1's own place.
name: mix_univ
description: 10 x 10 m window of the univ scene (students003), recorded pedestrians, 3 posts

arena:
  size: [10.0, 10.0]
  start_region: [-5.0, -4.5, -3.0, 3.0]
  goal_region: [4.5, 5.0, -3.0, 3.0]
  obstacle_zone: [-4.0, 4.0, -5.0, 5.0]
  walls: []

obstacles:
  - name: pedestrians
    shape: cylinder
    dynamic: true
    max_count: 24
    count: max
    radius: 0.3
    height: 1.7
  - name: posts
    shape: cylinder
    dynamic: false
    max_count: 3
    count: max
    radii: [0.15, 0.25]
    height: 2.5

motion:
  model: replay
  replay:
    data: ../../shared/data/ethucy/students003.txt
    step_s: 0.4                           # s: 10 frames at 25 fps
    offset: [0.0, 0.0]
    rotation_deg: 0.0
    start_s: null

curriculum:
  levels: 10
  initial_level: 0                        # counts are fixed (count: max)

episode:
  duration: 15.0
  goal_radius: 0.3

lidar:
  beams: 360
  range_min: 0.05
  range_max: 10.0
  mount_height: 0.3
  noise_sigma: 0.01

collect:
  envs: 64
  steps: 48
  shards: 4
  chain_shards: 4
  warmup_steps: 150
