# The thesis fleet: d1 and d2 carry a Gen3 Lite arm and a lidar, d3 and d4 are sensors only.
# On a real fleet each robot runs `comanip agent --robot <id> --fleet this-file`.
fleet: default
site_map: sites/thesis/map.yaml  # the site the robots localize on (comanip map export)
agent:            # settings for every agent (see agents/settings.py, units in the names)
  mpc_rate_hz: 50
  driver_timeout_s: 0.2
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
