# Training mixture (issue 24): a crowded hall of its own, for `datasets/mix_recipe.yaml`.
# Not one of the held-out scenes (forest, office, square, slow, eth_replay, zara_replay): a
# 12 x 7 m hall, walls on the long sides, ORCA walkers at a density the curriculum draws
# (`--initial-level uniform`: 2..24 walkers), free placement, posts and furniture scattered.
name: mix_crowd
description: 12 x 7 m hall, 2-24 ORCA walkers by level, 4 posts and 3 furniture boxes placed freely

arena:
  size: [12.0, 7.0]
  start_region: [-6.0, -5.5, -2.5, 2.5]
  goal_region: [5.5, 6.0, -2.5, 2.5]
  obstacle_zone: [-5.0, 5.0, -3.5, 3.5]
  walls:
    - [-6.0, 3.5, 6.0, 3.5]
    - [-6.0, -3.5, 6.0, -3.5]

obstacles:
  - name: walkers
    shape: cylinder
    dynamic: true
    max_count: 24
    count: curriculum                     # floor(24 * (1 + level) / 10): 2..24 walkers
    radius: 0.3
    height: 1.7
  - name: posts
    shape: cylinder
    dynamic: false
    max_count: 4
    count: max
    radii: [0.12, 0.2, 0.3]
    height: 2.5
  - name: furniture
    shape: box
    dynamic: false
    max_count: 3
    count: max
    sizes:
      - [1.2, 0.6, 0.75]                  # a desk
      - [0.8, 0.4, 1.8]                   # a shelf
      - [0.5, 0.5, 0.45]                  # a stool

motion:
  model: orca
  orca:
    time_horizon: 3.0
    time_horizon_obst: 1.0
    neighbor_dist: 5.0
    max_neighbors: 10
    pref_speed: [0.5, 1.8]                # m/s: wider than the test scenes' 1.0-1.5 on purpose
    max_speed: 2.2
    r_react: 0.5
    goal_radius: 0.3

curriculum:
  levels: 10
  initial_level: uniform                  # every env draws its density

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
