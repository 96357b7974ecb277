# A fleet at work in a 10 x 8 m walled hall: six arm robots (d1-d6) and two sensor robots (d7,
# d8), three cardboard boxes heavier than one arm's payload (two robots each) in a column on the
# west side, and two small parts (0.11 x 0.012 x 0.18 m, 0.3 kg: one robot pinches each) on the
# east side. `comanip demo --world fleet` submits a task for every object at once (the boxes go
# 2.5 m east, the parts 2.2 m along the east wall and back west; comanip/fleet_demo.py) and the
# coordinator shares the fleet out among them. Units: m, rad, kg, s, Hz.
name: fleet
timestep_s: 0.002
control_rate_hz: 100.0
joint_state_rate_hz: 100.0
command_timeout_s: 0.25
floor_friction: 0.8
arena:
  walls: true
  size_m: [10.0, 8.0]
  wall_height_m: 0.5
  wall_thickness_m: 0.1
robots:
  - id: d1
    variant: arm
    start: {x: -4.3, y: -2.4, yaw: 0.0}
  - id: d2
    variant: arm
    start: {x: -4.3, y: 0.0, yaw: 0.0}
  - id: d3
    variant: arm
    start: {x: -4.3, y: 2.4, yaw: 0.0}
  - id: d4
    variant: arm
    start: {x: 1.0, y: -1.2, yaw: 3.14159265}
  - id: d5
    variant: arm
    start: {x: 1.0, y: 1.2, yaw: 3.14159265}
  # Where they were left, by the parts: each part is seen from both its broad sides (a single
  # side's view is a face, whatever might lie behind it).
  - id: d6
    variant: arm
    start: {x: 3.8, y: 2.4, yaw: 3.14159265}
  - id: d7
    variant: sensors
    start: {x: 3.8, y: 0.0, yaw: 0.0}
  - id: d8
    variant: sensors
    start: {x: 3.8, y: -2.4, yaw: 1.5707963}
boxes:
  - name: box1
    size: [0.5, 0.35, 0.25]
    mass_kg: 1.2
    pose: {x: -2.5, y: -2.4, yaw: 0.0}
    friction: 0.5
  - name: box2
    size: [0.45, 0.35, 0.3]
    mass_kg: 1.0
    pose: {x: -2.5, y: 0.0, yaw: 0.0}
    friction: 0.5
  - name: box3
    size: [0.5, 0.3, 0.25]
    mass_kg: 1.4
    pose: {x: -2.5, y: 2.4, yaw: 0.0}
    friction: 0.5
  - name: part1
    size: [0.11, 0.012, 0.18]
    mass_kg: 0.3
    pose: {x: 3.8, y: -1.2, yaw: 0.0}
    friction: 0.5
    rgba: [0.3, 0.5, 0.8, 1.0]
  - name: part2
    size: [0.11, 0.012, 0.18]
    mass_kg: 0.3
    pose: {x: 3.8, y: 1.2, yaw: 0.0}
    friction: 0.5
    rgba: [0.3, 0.5, 0.8, 1.0]
