# A small demo collection in the training arena (see training.yaml for every field), sized for the
# README's main job on 2 cores: each shard is its own rollout that starts fresh, so every episode
# in a shard starts at step 0, with envs spread over all curriculum levels.
#
# World frame: x along the arena (start region at -x, goal region at +x), y to the left, the
# arena centred at the origin. Units: metres, seconds, radians, m/s. Every field is optional
# unless marked required; the values below are the defaults spelt out. Validated on load: a bad
# field fails with one line naming this file and the field.
name: demo
description: small demo of the training arena (6 shards of 32 envs x 150 steps; vopdata demo also collects 2 held-out shards)

arena:
  size: [10.0, 5.0]                       # length (x) and width (y)
  start_region: [-5.0, -4.5, -2.0, 2.0]   # x_min, x_max, y_min, y_max: 0.5 x 4 m at the -x end
  goal_region: [4.5, 5.0, -2.0, 2.0]      # 0.5 x 4 m at the +x end
  obstacle_zone: [-4.0, 4.0, -2.5, 2.5]   # central 8 x 5 m; 0.5 m buffers to both regions
  walls:                                  # zero-thickness segments [x0, y0, x1, y1]: the long sides
    - [-5.0, 2.5, 5.0, 2.5]
    - [-5.0, -2.5, 5.0, -2.5]
  wall_height: 2.0
  wall_thickness: 0.1                     # MuJoCo solid behind each segment, away from the centre
  terrain_roughness: 0.0                  # must be 0: a planar base does not feel the floor

obstacles:                                # groups of obstacle slots; counts follow the curriculum
  - name: dynamic_cylinders
    shape: cylinder
    dynamic: true
    max_count: 8                          # active: floor(8 * (1 + level) / 10)
    radius: 0.5
    height: 1.7
  - name: static_posts
    shape: cylinder
    dynamic: false
    max_count: 2
    radius: 0.2
    height: 2.0
  - name: cuboids
    shape: box
    dynamic: false
    max_count: 4
    sizes:                                # full sides x, y, z; one drawn per cuboid per episode
      - [0.5, 0.5, 1.0]
      - [0.5, 0.5, 0.5]
      - [1.2, 0.6, 0.6]

motion:                                   # dynamic obstacles (see collectors/sim/obstacles.py)
  speed_min: 0.5                          # v_min^obj
  speed_max: 1.5                          # v_max^obj
  change_interval: 100                    # control steps between stochastic updates
  change_prob_per_level: 0.05             # p_change = 0.05 * level
  halt_prob: 0.1                          # an update halts the obstacle with this probability
  halt_steps: 100                         # ... and it resumes this many steps later

curriculum:
  levels: 10
  initial_level: uniform                  # envs start at random levels
  promote_distance: 0.5                   # final goal distance < 0.5 m: level + 1
  demote_distance: 2.0                    # final goal distance > 2.0 m: level - 1

episode:
  duration: 10.0                          # s; ends earlier on the goal or a collision
  goal_radius: 0.3                        # m

robot:
  mjcf: null                              # a plug-in MJCF (path relative to this file), or the built-in disk
  base_body: base
  radius: 0.35
  control_hz: 50
  substeps: 1                             # MuJoCo steps per control step (implicitfast, 20 ms)
  max_speed: 4.5                          # m/s
  max_yaw_rate: 3.0                       # rad/s
  max_accel: 4.0                          # m/s^2: quadruped-like acceleration limit
  max_yaw_accel: 12.0                     # rad/s^2

lidar:
  beams: 360
  range_min: 0.05
  range_max: 10.0
  mount_height: 0.3                       # below every obstacle's top
  noise_sigma: 0.01                       # m; `--lidar-noise 0` turns all noise off
  dropout: 0.0                            # per-beam probability of no return
  no_return: inf                          # inf (schema policy) or max

driver:
  kind: basic                             # basic | torchscript (path: file.pt) | callable (path: module:function)

collect:                                  # defaults of `vopdata collect sim` (flags override)
  envs: 32
  steps: 150
  shards: 6
  chain_shards: 1                         # every shard a fresh rollout: episodes start in the shard
  warmup_steps: 0
