# Training mixture (issue 24): walkers among posts on a jittered grid, for
# `datasets/mix_recipe.yaml`. Not a held-out scene: 9 x 9 m and no walls, a 3 x 4 grid of
# posts (forest has 20 trees on 4 x 5), two boxes, and 1-14 ORCA walkers by curriculum level.
name: mix_posts
description: 9 x 9 m, 1-14 ORCA walkers by level, 12 posts on a jittered 3 x 4 grid, 2 boxes, no walls

arena:
  size: [9.0, 9.0]
  start_region: [-4.5, -4.0, -3.0, 3.0]
  goal_region: [4.0, 4.5, -3.0, 3.0]
  obstacle_zone: [-3.5, 3.5, -4.5, 4.5]
  walls: []

obstacles:
  - name: walkers
    shape: cylinder
    dynamic: true
    max_count: 14
    count: curriculum                     # floor(14 * (1 + level) / 10): 1..14 walkers
    radius: 0.3
    height: 1.7
  - name: posts
    shape: cylinder
    dynamic: false
    max_count: 12
    count: max
    radii: [0.1, 0.2, 0.35]
    height: 3.0
    placement: grid
    grid: [3, 4]                          # rows (y) x cols (x) over the zone: 3 x 1.75 m cells
    jitter: 0.6
  - name: boxes
    shape: box
    dynamic: false
    max_count: 2
    count: max
    sizes:
      - [0.6, 0.6, 1.0]
      - [1.0, 0.5, 0.8]

motion:
  model: orca
  orca:
    time_horizon: 2.0
    time_horizon_obst: 1.0
    neighbor_dist: 4.0
    max_neighbors: 8
    pref_speed: [0.4, 1.6]
    max_speed: 2.0
    r_react: 0.3
    goal_radius: 0.3

curriculum:
  levels: 10
  initial_level: uniform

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
