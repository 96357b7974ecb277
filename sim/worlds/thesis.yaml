# The thesis fleet (shared/reference/robots.md): d1 and d2 are Dingo-O bases with a Kinova Gen3
# Lite arm and a VLP-16-like lidar; d3 and d4 carry sensors only. A cardboard box of
# 0.5 x 0.35 x 0.25 m and 1.2 kg (heavier than one Gen3 Lite's 0.5 kg payload) stands in a
# 6 x 6 m walled arena. Units: m, rad, kg, s, Hz.
# Every robot's sensors are noisy at datasheet-like figures unless its `noise:` says otherwise
# (sim/world_config.py NoiseConfig: lidar range 0.03 m, encoders 0.002 rad, joint efforts
# 0.15 N m, odometry 3 % of each increment); `--ideal-sensors` zeroes them all.
name: thesis
timestep_s: 0.002          # physics at 500 Hz
control_rate_hz: 100.0     # driver control loop (base ramp, arm targets, gripper)
joint_state_rate_hz: 100.0
command_timeout_s: 0.25    # the Dingo's cmd_vel_timeout
floor_friction: 0.8
arena:
  walls: true
  size_m: [6.0, 6.0]
  wall_height_m: 0.5
  wall_thickness_m: 0.1
robots:
  - id: d1
    variant: arm
    start: {x: -1.6, y: -0.4, yaw: 0.0}
  - id: d2
    variant: arm
    start: {x: 1.6, y: 0.4, yaw: 3.14159265}
  - id: d3                 # looks along the box's diagonal: its lidar sees two faces
    variant: sensors
    start: {x: -1.5, y: -1.5, yaw: 0.7853982}
  - id: d4
    variant: sensors
    start: {x: 1.5, y: 1.5, yaw: -2.3561945}
boxes:
  - name: box1
    size: [0.5, 0.35, 0.25]
    mass_kg: 1.2
    pose: {x: 0.0, y: 0.0, yaw: 0.0}
    friction: 0.5
