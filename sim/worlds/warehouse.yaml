# A warehouse of 12 x 10 m: four rows of shelves 0.6 m deep and 2 m tall with 1.6 m aisles
# between them, each row split by a 1.6 m cross-aisle at x = 0.5, and two pillars in the staging
# area to the west, where the thesis fleet starts with the box. Units: m, rad, kg, s, Hz. Site
# map: agents/sites/warehouse/ (`comanip map export --world warehouse --out
# agents/sites/warehouse`).
name: warehouse
timestep_s: 0.002
control_rate_hz: 100.0
joint_state_rate_hz: 100.0
command_timeout_s: 0.25
floor_friction: 0.8
arena:
  walls: true
  size_m: [12.0, 10.0]
  wall_height_m: 0.5
  wall_thickness_m: 0.1
robots:
  - id: d1
    variant: arm
    start: {x: -5.0, y: -1.0, yaw: 0.0}
  - id: d2
    variant: arm
    start: {x: -5.0, y: 1.0, yaw: 0.0}
  - id: d3
    variant: sensors
    start: {x: -3.8, y: -4.3, yaw: 1.5708}
  - id: d4
    variant: sensors
    start: {x: -3.8, y: 4.3, yaw: -1.5708}
boxes:
  - name: box1
    size: [0.5, 0.35, 0.25]
    mass_kg: 1.2
    pose: {x: -4.0, y: 0.0, yaw: 0.0}
    friction: 0.5
obstacles:
  # Shelf units: x from -3.0 to -0.3 and from 1.3 to 4.0; rows at y = -3.3, -1.1, 1.1, 3.3.
  - {name: shelf_1w, size: [2.7, 0.6, 2.0], pose: {x: -1.65, y: -3.3}}
  - {name: shelf_1e, size: [2.7, 0.6, 2.0], pose: {x: 2.65, y: -3.3}}
  - {name: shelf_2w, size: [2.7, 0.6, 2.0], pose: {x: -1.65, y: -1.1}}
  - {name: shelf_2e, size: [2.7, 0.6, 2.0], pose: {x: 2.65, y: -1.1}}
  - {name: shelf_3w, size: [2.7, 0.6, 2.0], pose: {x: -1.65, y: 1.1}}
  - {name: shelf_3e, size: [2.7, 0.6, 2.0], pose: {x: 2.65, y: 1.1}}
  - {name: shelf_4w, size: [2.7, 0.6, 2.0], pose: {x: -1.65, y: 3.3}}
  - {name: shelf_4e, size: [2.7, 0.6, 2.0], pose: {x: 2.65, y: 3.3}}
  - {name: pillar_sw, shape: cylinder, size: [0.4, 0.4, 4.0], pose: {x: -4.5, y: -2.5}}
  - {name: pillar_nw, shape: cylinder, size: [0.4, 0.4, 4.0], pose: {x: -4.5, y: 2.5}}
