# An office furnished with meshes (issue 15): the built-in furniture of vopdata.meshes (L-desks,
# a U-counter, tables, chairs, shelves and a rolling cart), generated from trimesh primitives,
# with 6 ORCA pedestrians. Each mesh is ray-visible as its real, concave mesh; its footprint in
# the robot's height band (robot.height_band, 0-0.6 m) is labelled exactly as convex POLYGON
# pieces (a table is its four legs: the top is above the band).
name: office_mesh
description: 10 x 10 m office of mesh furniture (L-desks, U-counter, tables, chairs, shelves, a moving cart), 6 ORCA pedestrians, 4 walls

arena:
  size: [10.0, 10.0]
  start_region: [-4.6, -4.1, -1.0, 1.0]
  goal_region: [4.1, 4.6, -1.0, 1.0]
  obstacle_zone: [-3.8, 3.8, -4.8, 4.8]
  walls:
    - [-5.0, 5.0, 5.0, 5.0]
    - [-5.0, -5.0, 5.0, -5.0]
    - [-5.0, -5.0, -5.0, 5.0]
    - [5.0, -5.0, 5.0, 5.0]

obstacles:
  - name: pedestrians
    shape: cylinder
    dynamic: true
    max_count: 6
    count: max
    radius: 0.3
    height: 1.7
  - name: cart                            # a rolling cart: a moving mesh, an ORCA agent
    shape: mesh
    mesh: cart
    dynamic: true
    max_count: 1
    count: max
  - name: l_desks
    shape: mesh
    mesh: l_desk
    dynamic: false
    max_count: 4
    count: max
    placement: fixed
    poses:                                # x, y (m), yaw (rad) of the mesh's origin
      - [-3.0, 3.8, 0.0]
      - [3.0, 3.8, 1.5707963]
      - [-3.0, -3.8, -1.5707963]
      - [3.0, -3.8, 3.1415927]
  - name: counter
    shape: mesh
    mesh: u_counter
    dynamic: false
    max_count: 1
    count: max
    placement: fixed
    poses:
      - [0.0, 4.0, 3.1415927]             # the U opens towards the room
  - name: tables
    shape: mesh
    mesh: table
    dynamic: false
    max_count: 2
    count: max
    placement: fixed
    poses:
      - [-1.2, -3.8, 0.0]
      - [1.2, -3.8, 0.0]
  - name: chairs
    shape: mesh
    mesh: chair
    dynamic: false
    max_count: 4
    count: max
    placement: fixed
    poses:
      - [-1.2, -2.95, 3.1415927]
      - [1.2, -2.95, 3.1415927]
      - [-0.5, 3.0, 0.0]
      - [0.5, 3.0, 0.0]
  - name: shelves
    shape: mesh
    mesh: shelf
    dynamic: false
    max_count: 2
    count: max
    placement: fixed
    poses:
      - [-3.4, 2.0, 1.5707963]
      - [3.4, -2.0, 1.5707963]

motion:
  model: orca
  orca:
    time_horizon: 3.0
    time_horizon_obst: 1.0
    neighbor_dist: 5.0
    max_neighbors: 10
    pref_speed: [0.6, 1.3]                # m/s; the cart is pushed more slowly than people walk
    max_speed: 1.6
    r_react: 0.4
    goal_radius: 0.3

curriculum:
  levels: 10
  initial_level: 0                        # counts are fixed (count: max)

episode:
  duration: 15.0
  goal_radius: 0.3

robot:
  height_band: [0.0, 0.6]                 # m: the built-in robot's body

lidar:
  beams: 360
  range_min: 0.05
  range_max: 10.0
  mount_height: 0.3                       # below every obstacle's top (table 0.75 m, ...)
  noise_sigma: 0.01

collect:
  envs: 16
  steps: 48
  shards: 2
  chain_shards: 2
  warmup_steps: 50
