# comanip in containers: a Zenoh router, the MuJoCo simulator, the coordinator, the four
# agents of the thesis fleet (d1, d2 with arms; d3, d4 sensors only), the Foxglove view and the
# ROS 2 bridge, on one Docker network.
#
#   cd deploy && docker-compose up -d        (the image: see Dockerfile; deploy/compose_test.sh)
#   docker-compose run --rm cli task carry --object box1 --to 1.2,-1.0,0.0 -e tcp/router:7447
#   docker-compose down -v
#
# Every process reaches the others through the router (multicast scouting is off: Docker
# networks do not carry multicast well). The world (thesis) and the fleet file are the ones the
# comanip package ships (sim/worlds/, agents/fleet.yaml); ./config is mounted at /config for a
# deployment's own (e.g. `--world /config/site.yaml`, `--fleet /config/fleet.yaml`, the secure/
# configs).
# On a real fleet, run only the agent on each robot: see the README, "Deploying".
version: "2.4"

x-comanip: &comanip
  image: ${COMANIP_IMAGE:-comanip:latest}
  build:
    context: .
    args:
      BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}
  init: true                 # docker-init as PID 1: forwards signals, reaps children
  stop_signal: SIGINT        # every comanip process stops cleanly on SIGINT
  stop_grace_period: 15s
  volumes:
    - ./config:/config:ro
  environment: &env
    COMANIP_LOG: ${COMANIP_LOG:-INFO}   # phases, goals, faults in `docker-compose logs`

# Health checks run `python -m comanip.router_cli health` (the `comanip health` probe without
# the rest of comanip's imports: light enough to run every few seconds in every container).
x-health: &health
  interval: 10s
  timeout: 10s
  retries: 5
  start_period: 60s

services:
  router:
    <<: *comanip
    command: [router, -l, "tcp/0.0.0.0:7447", --no-multicast-scouting]
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --router, -e, "tcp/127.0.0.1:7447",
             --no-multicast-scouting, --timeout-s, "5"]
    # Publish the router to other hosts (robots on the LAN): uncomment.
    # ports: ["7447:7447"]

  sim:
    <<: *comanip
    # The sim clock's real-time factor: `auto` is real time on 4 cores or more and slowed in
    # proportion on fewer (0.5 on two: the whole fleet shares this host's cores, where each
    # robot would have its own computer). COMANIP_SIM_RATE=1.0 forces real time.
    # COMANIP_SENSORS: `world` (the world's datasheet sensor noise, the default) or `ideal`.
    command: [sim, --world, thesis, --rate, "${COMANIP_SIM_RATE:-auto}",
              --sensors, "${COMANIP_SENSORS:-world}",
              -m, peer, -e, "tcp/router:7447", --no-multicast-scouting]
    environment:
      <<: *env
      MUJOCO_GL: osmesa      # offscreen rendering on the CPU (Mesa OSMesa), no GPU
    depends_on:
      router: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --sim, -e, "tcp/router:7447",
             --no-multicast-scouting, --timeout-s, "5"]

  coordinator:
    <<: *comanip
    command: [coordinator, --db, /data/tasks.db,
              -m, peer, -e, "tcp/router:7447", --no-multicast-scouting]
    volumes:
      - ./config:/config:ro
      - coordinator-data:/data   # the SQLite task store survives restarts
    depends_on:
      router: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --coordinator, -e, "tcp/router:7447",
             --no-multicast-scouting, --timeout-s, "5"]

  agent-d1:
    <<: *comanip
    command: [agent, --robot, d1,
              -m, peer, -e, "tcp/router:7447", --no-multicast-scouting]
    depends_on:
      router: {condition: service_healthy}
      sim: {condition: service_started}
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --robot, d1, -e, "tcp/router:7447",
             --no-multicast-scouting, --timeout-s, "5"]

  agent-d2:
    <<: *comanip
    command: [agent, --robot, d2,
              -m, peer, -e, "tcp/router:7447", --no-multicast-scouting]
    depends_on:
      router: {condition: service_healthy}
      sim: {condition: service_started}
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --robot, d2, -e, "tcp/router:7447",
             --no-multicast-scouting, --timeout-s, "5"]

  agent-d3:
    <<: *comanip
    command: [agent, --robot, d3,
              -m, peer, -e, "tcp/router:7447", --no-multicast-scouting]
    depends_on:
      router: {condition: service_healthy}
      sim: {condition: service_started}
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --robot, d3, -e, "tcp/router:7447",
             --no-multicast-scouting, --timeout-s, "5"]

  agent-d4:
    <<: *comanip
    command: [agent, --robot, d4,
              -m, peer, -e, "tcp/router:7447", --no-multicast-scouting]
    depends_on:
      router: {condition: service_healthy}
      sim: {condition: service_started}
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --robot, d4, -e, "tcp/router:7447",
             --no-multicast-scouting, --timeout-s, "5"]

  # The fleet live in Foxglove: open ws://localhost:8765 (the layout deploy/foxglove/comanip.json
  # shows the 3D scene, the press forces, the task table and the event log). It runs with the
  # operator's identity in a secure deployment (-c /config/secure/operator.json5).
  view:
    <<: *comanip
    command: [view, --host, 0.0.0.0, --port, "8765",
              -m, peer, -e, "tcp/router:7447", --no-multicast-scouting]
    ports: ["127.0.0.1:${COMANIP_VIEW_PORT:-8765}:8765"]
    depends_on:
      router: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --key, comanip/default/view/view/alive,
             -e, "tcp/router:7447", --no-multicast-scouting, --timeout-s, "5"]

  # The fleet on ROS 2 topics in rmw_zenoh's format (Jazzy; docs/ros2.md): ROS 2 nodes with
  # RMW_IMPLEMENTATION=rmw_zenoh_cpp whose Zenoh network reaches this router (e.g. the router
  # linked to the ROS host's rmw_zenohd: `-e tcp/<ros host>:7447` on its command) see /tf,
  # /<id>/joint_states, ... and RViz's goal pose on /comanip/box1/goal_pose starts a carry.
  # In a secure deployment it runs with its own identity (-c /config/secure/ros2-bridge.json5),
  # whose ACL rules allow the ROS keys it uses and no others (docs/security.md).
  ros2-bridge:
    <<: *comanip
    command: [ros2-bridge, --domain-id, "${ROS_DOMAIN_ID:-0}",
              -m, peer, -e, "tcp/router:7447", --no-multicast-scouting]
    depends_on:
      router: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: [CMD, python, -m, comanip.router_cli, health, --key,
             comanip/default/ros2/ros2-bridge/alive,
             -e, "tcp/router:7447", --no-multicast-scouting, --timeout-s, "5"]

  # The user CLI on the same network, started only on demand:
  #   docker-compose run --rm cli fleet -e tcp/router:7447
  cli:
    <<: *comanip
    profiles: [tools]
    command: [--help]
    depends_on:
      router: {condition: service_healthy}

volumes:
  coordinator-data:
