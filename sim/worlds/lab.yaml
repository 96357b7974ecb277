# A lab of 8 x 6 m: two benches, a cabinet, a cart, two pillars and a partition across the room
# whose one opening is a 1.2 m passage (x = 0.5, |y| < 0.6). The thesis fleet starts west of the
# partition with the box. Units: m, rad, kg, s, Hz. Site map: agents/sites/lab/
# (`comanip map export --world lab --out agents/sites/lab`).
name: lab
timestep_s: 0.002
control_rate_hz: 100.0
joint_state_rate_hz: 100.0
command_timeout_s: 0.25
floor_friction: 0.8
arena:
  walls: true
  size_m: [8.0, 6.0]
  wall_height_m: 0.5
  wall_thickness_m: 0.1
robots:
  - id: d1
    variant: arm
    start: {x: -3.0, y: -1.0, yaw: 0.0}
  - id: d2
    variant: arm
    start: {x: -3.0, y: 0.6, yaw: 0.0}
  - id: d3
    variant: sensors
    start: {x: -0.8, y: -2.2, yaw: 1.5708}
  - id: d4
    variant: sensors
    start: {x: -1.0, y: 2.2, yaw: -1.5708}
boxes:
  - name: box1
    size: [0.5, 0.35, 0.25]
    mass_kg: 1.2
    pose: {x: -1.2, y: 0.3, yaw: 0.0}
    friction: 0.5
obstacles:
  - {name: partition_south, size: [0.2, 2.4, 1.0], pose: {x: 0.5, y: -1.8}}
  - {name: partition_north, size: [0.2, 2.4, 1.0], pose: {x: 0.5, y: 1.8}}
  - {name: bench_west, size: [1.6, 0.7, 0.75], pose: {x: -2.6, y: 2.2}}
  - {name: bench_east, size: [1.6, 0.7, 0.75], pose: {x: 2.6, y: -2.2}}
  - {name: cabinet, size: [0.5, 1.0, 1.8], pose: {x: 3.6, y: 2.0}}
  - {name: cart, size: [0.6, 0.4, 0.9], pose: {x: -3.5, y: -2.4, yaw: 0.3}}
  - {name: pillar_1, shape: cylinder, size: [0.3, 0.3, 2.5], pose: {x: -1.5, y: -1.2}}
  - {name: pillar_2, shape: cylinder, size: [0.3, 0.3, 2.5], pose: {x: 2.2, y: 1.0}}
