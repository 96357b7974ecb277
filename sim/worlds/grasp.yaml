# Two arm robots facing the thesis box from opposite ends, arms in a ready posture next to the
# box's end faces: the set-up of the flat (squeeze) grasp test, without lidars. Units: m, rad, kg.
name: grasp
arena:
  walls: true
  size_m: [4.0, 4.0]
robots:
  - id: d1
    variant: arm
    start: {x: -0.85, y: 0.0, yaw: 0.0}
    arm_start_rad: [0.447, -1.974, 1.622, -1.081, 1.978, 1.779]
    lidar: {enabled: false}
  - id: d2
    variant: arm
    start: {x: 0.85, y: 0.0, yaw: 3.14159265}
    arm_start_rad: [0.447, -1.974, 1.622, -1.081, 1.978, 1.779]
    lidar: {enabled: false}
boxes:
  - name: box
    size: [0.5, 0.35, 0.25]
    mass_kg: 1.2
    pose: {x: 0.0, y: 0.0, yaw: 0.0}
    friction: 0.5
