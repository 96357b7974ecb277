# The thesis fleet: d1 and d2 carry a Gen3 Lite arm and a lidar, d3 and d4 are sensors only.
# On a real fleet each robot runs `comanip agent --robot <id> --fleet this-file`.
fleet: default
site_map: sites/thesis/map.yaml  # the site the robots localize on (comanip map export)
agent:            # settings for every agent (see agents/settings.py, units in the names)
  mpc_rate_hz: 50
  driver_timeout_s: 0.2
  # `comanip agent --driver ros2`: the robot's ROS 2 drivers over rmw_zenoh (agents/ros2_settings.py;
  # these are the defaults, topics relative to the namespace, "{robot}" the robot's id).
  ros2:
    domain_id: 0
    namespace: "/{robot}"
    joint_states: joint_states                      # sensor_msgs/msg/JointState (in)
    odom: odom                                      # nav_msgs/msg/Odometry (in)
    cmd_vel: cmd_vel                                # geometry_msgs/msg/Twist (base_interface: twist|twist_stamped)
    arm_command: joint_velocity_controller/commands # arm_interface: velocity|position (Float64MultiArray)|trajectory (JointTrajectory)
    arm_interface: velocity
    gripper_command: gripper_controller/commands    # gripper_interface: position (Float64MultiArray [rad])|none
    gripper_interface: position
    scan: scan                                      # scan_interface: point_cloud2|laser_scan|none
    scan_interface: point_cloud2
robots:
  d1:
    model: dingo_gen3lite
    mount: {xyz: [0.16, 0.0, 0.20], rpy: [0.0, 0.0, 0.0]}
  d2:
    model: dingo_gen3lite
    mount: {xyz: [0.16, 0.0, 0.20], rpy: [0.0, 0.0, 0.0]}
  d3:
    model: dingo_sensors
  d4:
    model: dingo_sensors
