#!/usr/bin/env bash
# What `make compose-test` runs: the comanip stack in Docker compose, end to end, offline.
#
#   1. install docker.io, docker-compose and debootstrap if missing; start dockerd if it is not
#      running (and stop it at the end only if this script started it);
#   2. build a Debian bookworm base image with debootstrap + `docker import` (cached: the image
#      tag, and the rootfs tarball under .cache/compose/);
#   3. build the wheelhouse on the host (pip, CPython 3.11 manylinux wheels) and the image
#      from it with no network at all (`docker build --network none`);
#   4. `docker-compose up -d` on a network of its own (internal: no route out), and wait for
#      every service's health check;
#   5. submit a carry from the CLI in a container on that network and watch it to the end,
#      asserting success; COMPOSE_TEST_STEP5=fleet checks instead that the router, the agents'
#      liveliness tokens, the simulator and the coordinator are all up;
#   6. stop the services with SIGINT and check that each one exits cleanly; tear everything
#      down (containers, volumes, network; dockerd if started here), on every exit path.
#
# Environment (all optional):
#   COMPOSE_TEST_STEP5        carry (default) | fleet
#   COMPOSE_TEST_SERVICES     services to start (default: all of them), e.g. "router agent-d1"
#   COMPOSE_TEST_OBJECT, COMPOSE_TEST_GOAL      the carry: object name and goal x,y,yaw
#   COMPOSE_TEST_UP_TIMEOUT_S (300)  COMPOSE_TEST_CARRY_TIMEOUT_S (900)
#   COMANIP_SIM_RATE (auto)   the sim's real-time factor (auto: cores / 4 below 4 cores)
#   COMANIP_SENSORS (ideal)   the sim's sensors: ideal, or world (the world's noise)
#   COMPOSE_TEST_BUILD_NETWORK  network of `docker build` (default none: proves it is offline)
#   COMPOSE_TEST_KEEP=1       leave the stack running at the end (for debugging; dockerd too)
#   COMANIP_CACHE_DIR (.cache/compose)  COMANIP_BASE_IMAGE (comanip-base:bookworm)
#   COMANIP_IMAGE (comanip:compose-test)  COMPOSE_PROJECT_NAME (comanip-test)
#   DEBIAN_MIRROR             debootstrap mirror (default: the one apt uses on this machine)
#   PYTHON                    the host Python whose pip builds the wheelhouse
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
DEPLOY=$ROOT/deploy
CACHE=${COMANIP_CACHE_DIR:-$ROOT/.cache/compose}
BASE_IMAGE=${COMANIP_BASE_IMAGE:-comanip-base:bookworm}
IMAGE=${COMANIP_IMAGE:-comanip:compose-test}
PROJECT=${COMPOSE_PROJECT_NAME:-comanip-test}
STEP5=${COMPOSE_TEST_STEP5:-carry}
ALL_SERVICES="router sim coordinator agent-d1 agent-d2 agent-d3 agent-d4 view ros2-bridge"
SERVICES=${COMPOSE_TEST_SERVICES:-$ALL_SERVICES}
OBJECT=${COMPOSE_TEST_OBJECT:-box1}
GOAL=${COMPOSE_TEST_GOAL:-1.2,-1.0,0.0}
UP_TIMEOUT_S=${COMPOSE_TEST_UP_TIMEOUT_S:-300}
CARRY_TIMEOUT_S=${COMPOSE_TEST_CARRY_TIMEOUT_S:-900}
BUILD_NETWORK=${COMPOSE_TEST_BUILD_NETWORK:-none}
KEEP=${COMPOSE_TEST_KEEP:-0}
ROUTER_EP=tcp/router:7447
SUITE=bookworm

STARTED_DOCKERD=0
DOCKERD_PID=""
COMPOSE_STARTED=0
STAGE_NAMES=()
STAGE_SECONDS=()
STAGE_NAME=""
STAGE_T0=0
T_START=$(date +%s)

log() { printf '[compose-test %s] %s\n' "$(date -u +%H:%M:%S)" "$*" >&2; }
die() { log "FAIL: $*"; exit 1; }

stage() {  # stage NAME: close the running stage, start NAME
    stage_end
    STAGE_NAME=$1
    STAGE_T0=$(date +%s)
    log "== $STAGE_NAME"
}
stage_end() {
    if [[ -n $STAGE_NAME ]]; then
        STAGE_NAMES+=("$STAGE_NAME")
        STAGE_SECONDS+=($(($(date +%s) - STAGE_T0)))
        STAGE_NAME=""
    fi
}

case $STEP5 in carry | fleet) ;; *) die "COMPOSE_TEST_STEP5=$STEP5 is not valid; use carry or fleet" ;; esac
for s in $SERVICES; do
    [[ " $ALL_SERVICES " == *" $s "* ]] || die "service '$s' in COMPOSE_TEST_SERVICES is not one of: $ALL_SERVICES"
done
[[ " $SERVICES " == *" router "* ]] || die "COMPOSE_TEST_SERVICES must include router"

compose() {
    docker-compose --project-name "$PROJECT" --project-directory "$DEPLOY" \
        -f "$DEPLOY/docker-compose.yml" -f "$CACHE/compose.test.yml" "$@"
}

project_containers() { docker ps -aq --filter "label=com.docker.compose.project=$PROJECT"; }

teardown_stack() {
    [[ -f $CACHE/compose.test.yml ]] || return 0
    compose --profile tools down --volumes --remove-orphans --timeout 20 >&2 || true
    local left
    left=$(project_containers || true)
    if [[ -n $left ]]; then
        # shellcheck disable=SC2086  # one id per word
        docker rm -f $left >/dev/null || true
    fi
    docker network rm "${PROJECT}_default" >/dev/null 2>&1 || true
}

stop_dockerd() {
    [[ $STARTED_DOCKERD == 1 && -n $DOCKERD_PID ]] || return 0
    log "stopping the dockerd this script started (pid $DOCKERD_PID)"
    kill -TERM "$DOCKERD_PID" 2>/dev/null || return 0
    local deadline=$((SECONDS + 60))
    while kill -0 "$DOCKERD_PID" 2>/dev/null; do
        ((SECONDS < deadline)) || { log "dockerd did not stop in 60 s; killing it"; kill -KILL "$DOCKERD_PID" 2>/dev/null || true; break; }
        sleep 0.5
    done
}

cleanup() {
    local rc=$?
    set +e
    trap - EXIT INT TERM
    stage_end
    if [[ $COMPOSE_STARTED == 1 ]]; then
        if [[ $rc != 0 ]]; then
            local logf
            logf=$CACHE/logs/compose-$(date -u +%Y%m%dT%H%M%SZ).log
            mkdir -p "$CACHE/logs"
            compose --profile tools logs --no-color --timestamps >"$logf" 2>&1
            log "service logs: $logf (last lines below)"
            tail -n 60 "$logf" >&2
        fi
        if [[ $KEEP == 1 ]]; then
            log "COMPOSE_TEST_KEEP=1: leaving project $PROJECT running"
        else
            log "== teardown"
            teardown_stack
        fi
    fi
    [[ $KEEP == 1 ]] || stop_dockerd
    log "stage times [s]:"
    local i
    for i in "${!STAGE_NAMES[@]}"; do
        printf '  %-28s %5d\n' "${STAGE_NAMES[$i]}" "${STAGE_SECONDS[$i]}" >&2
    done
    printf '  %-28s %5d\n' "total" $(($(date +%s) - T_START)) >&2
    if [[ $rc == 0 ]]; then log "PASSED ($STEP5)"; else log "FAILED with exit code $rc"; fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# wait_for SECONDS DESCRIPTION COMMAND...: poll COMMAND until it succeeds, or fail.
wait_for() {
    local timeout_s=$1 what=$2
    shift 2
    local deadline=$((SECONDS + timeout_s))
    until "$@" >/dev/null 2>&1; do
        ((SECONDS < deadline)) || die "$what: not ready after ${timeout_s} s"
        sleep 0.5
    done
}

# --- 1. docker, docker-compose, debootstrap, dockerd -------------------------------------------
stage "1 docker engine"
mkdir -p "$CACHE"
printf '*\n' >"$ROOT/.cache/.gitignore" 2>/dev/null || true
missing=()
command -v dockerd >/dev/null || missing+=(docker.io)
command -v docker >/dev/null || missing+=(docker.io)
command -v docker-compose >/dev/null || missing+=(docker-compose)
command -v debootstrap >/dev/null || missing+=(debootstrap)
if ((${#missing[@]})); then
    [[ $(id -u) == 0 ]] || die "need root to install ${missing[*]} (or install them first)"
    log "installing ${missing[*]} with apt"
    export DEBIAN_FRONTEND=noninteractive
    # shellcheck disable=SC2046  # unique package names
    { apt-get update -qq && apt-get install -y -qq --no-install-recommends \
        $(printf '%s\n' "${missing[@]}" | sort -u); } >"$CACHE/apt.log" 2>&1 ||
        { tail -n 30 "$CACHE/apt.log" >&2; die "apt-get install ${missing[*]} failed (log: $CACHE/apt.log)"; }
fi
if docker info >/dev/null 2>&1; then
    log "dockerd is already running; it stays running"
else
    [[ $(id -u) == 0 ]] || die "dockerd is not running and only root can start it"
    log "starting dockerd (log: $CACHE/dockerd.log)"
    # Its own session: a Ctrl-C to this script must not kill it before the teardown has run.
    setsid dockerd --pidfile "$CACHE/dockerd.pid" >"$CACHE/dockerd.log" 2>&1 </dev/null &
    STARTED_DOCKERD=1
    DOCKERD_PID=$!
    deadline=$((SECONDS + 90))
    until docker info >/dev/null 2>&1; do
        kill -0 "$DOCKERD_PID" 2>/dev/null || { tail -n 30 "$CACHE/dockerd.log" >&2; die "dockerd exited while starting"; }
        ((SECONDS < deadline)) || { tail -n 30 "$CACHE/dockerd.log" >&2; die "dockerd did not answer in 90 s"; }
        sleep 0.5
    done
fi
log "docker $(docker version --format '{{.Server.Version}}'), $(docker-compose version --short)"

# A stale stack from an interrupted run would hold the names and the network.
printf 'version: "2.4"\nnetworks:\n  default:\n    internal: true\n' >"$CACHE/compose.test.yml"
teardown_stack

# --- 2. base image: debootstrap + docker import ------------------------------------------------
stage "2 base image"
debian_mirror() {
    if [[ -n ${DEBIAN_MIRROR:-} ]]; then echo "$DEBIAN_MIRROR"; return; fi
    local uri
    uri=$(cat /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources 2>/dev/null |
        grep -E '^[[:space:]]*(URIs:|deb[[:space:]])' | grep -oE 'https?://[^[:space:]]+/debian/?' |
        grep -v -- '-security' | head -n 1 || true)
    echo "${uri:-http://deb.debian.org/debian}"
}
# python3 + venv and the Dockerfile's RUNTIME_DEBS in the base: the image build needs no apt.
BASE_DEBS=python3,python3-venv,libgomp1,libquadmath0,libosmesa6,ca-certificates
BASE_KEY=$(printf '%s %s' "$SUITE" "$BASE_DEBS" | sha256sum | cut -c1-12)
TARBALL=$CACHE/base/debian-$SUITE-$BASE_KEY-rootfs.tar
if [[ $(docker image inspect --format '{{index .Config.Labels "comanip.base.key"}}' "$BASE_IMAGE" 2>/dev/null || true) == "$BASE_KEY" ]]; then
    log "base image $BASE_IMAGE exists (key $BASE_KEY): skipping debootstrap"
else
    if [[ ! -s $TARBALL ]]; then
        mirror=$(debian_mirror)
        rootfs=$CACHE/base/rootfs
        rm -rf "$rootfs" "$CACHE"/base/*-rootfs.tar*  # one tarball: the current key's
        mkdir -p "$rootfs"
        keyring=()
        [[ -f /usr/share/keyrings/debian-archive-keyring.gpg ]] &&
            keyring=(--keyring /usr/share/keyrings/debian-archive-keyring.gpg)
        log "debootstrap $SUITE from $mirror (log: $CACHE/base/debootstrap.log)"
        if ! debootstrap "${keyring[@]}" --variant=minbase --include="$BASE_DEBS" \
            "$SUITE" "$rootfs" "$mirror" >"$CACHE/base/debootstrap.log" 2>&1; then
            tail -n 30 "$CACHE/base/debootstrap.log" >&2
            die "debootstrap failed (mirror $mirror; set DEBIAN_MIRROR to use another)"
        fi
        rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
        tar --numeric-owner -C "$rootfs" -cf "$TARBALL.partial" .
        mv "$TARBALL.partial" "$TARBALL"
        rm -rf "$rootfs"
    else
        log "using the cached rootfs $TARBALL"
    fi
    log "docker import -> $BASE_IMAGE"
    docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'CMD ["/bin/bash"]' \
        --change "LABEL comanip.base.key=$BASE_KEY" \
        "$TARBALL" "$BASE_IMAGE" >/dev/null
fi

# --- 3. wheelhouse on the host, then the image offline ----------------------------------------
stage "3a wheelhouse"
if [[ -n ${PYTHON:-} ]]; then
    PY=$PYTHON
elif [[ -x $ROOT/.venv/bin/python ]]; then
    PY=$ROOT/.venv/bin/python
else
    PY=python3
fi
"$PY" -m pip --version >/dev/null 2>&1 || die "$PY has no pip: run 'make venv' first, or set PYTHON"
WH=$DEPLOY/wheelhouse
mkdir -p "$WH/deps" "$WH/comanip"
printf '*\n' >"$WH/.gitignore"
rm -f "$WH"/comanip/*.whl
log "comanip wheel"
# A fixed timestamp: the same sources give the same wheel, so docker reuses its layer.
SOURCE_DATE_EPOCH=315532800 "$PY" -m pip wheel --no-deps --wheel-dir "$WH/comanip" "$ROOT" \
    >"$CACHE/wheel.log" 2>&1 || { tail -n 40 "$CACHE/wheel.log" >&2; die "pip wheel failed (log: $CACHE/wheel.log)"; }
app_wheel=$(ls "$WH"/comanip/comanip-*.whl)
deps_key=$(sha256sum "$ROOT/pyproject.toml" | cut -c1-16)
if [[ $(cat "$WH/deps/.key" 2>/dev/null || true) == "$deps_key" ]]; then
    log "dependency wheels are up to date for this pyproject.toml"
else
    log "downloading the dependency wheels (CPython 3.11, manylinux x86_64)"
    rm -f "$WH"/deps/*.whl "$WH/deps/.key"
    platforms=()
    for n in $(seq 39 -1 5); do platforms+=(--platform "manylinux_2_${n}_x86_64"); done
    platforms+=(--platform manylinux2014_x86_64 --platform manylinux2010_x86_64 --platform manylinux1_x86_64)
    "$PY" -m pip download --quiet --dest "$WH/deps" --only-binary=:all: \
        --python-version 3.11 --implementation cp --abi cp311 --abi abi3 --abi none \
        "${platforms[@]}" "$app_wheel" >&2
    rm -f "$WH"/deps/comanip-*.whl
    echo "$deps_key" >"$WH/deps/.key"
fi
log "wheelhouse: $(find "$WH/deps" -name '*.whl' | wc -l) dependency wheels + $(basename "$app_wheel")"

stage "3b image (offline)"
log "docker build --network $BUILD_NETWORK --build-arg BASE_IMAGE=$BASE_IMAGE -t $IMAGE"
DOCKER_BUILDKIT=0 docker build --force-rm --network "$BUILD_NETWORK" \
    --build-arg BASE_IMAGE="$BASE_IMAGE" -t "$IMAGE" -f "$DEPLOY/Dockerfile" "$DEPLOY" \
    >"$CACHE/build.log" 2>&1 || { tail -n 40 "$CACHE/build.log" >&2; die "docker build failed (log: $CACHE/build.log)"; }
log "image $IMAGE built (log: $CACHE/build.log)"

# --- 4. compose up, wait for health -----------------------------------------------------------
stage "4 compose up"
export COMANIP_IMAGE=$IMAGE BASE_IMAGE
# This test is of the deployment (an offline image build, the stack's health, a carry through
# the CLI), run with exact sensors so that a failure here is the deployment's; the carry under
# datasheet noise is the e2e demo test's and bench scenarios'. COMANIP_SENSORS=world runs this
# one with noise too (the stack's own default).
export COMANIP_SENSORS=${COMANIP_SENSORS:-ideal}
# The view's port on this host's loopback: a free one, so the test never collides with a view
# a user runs.
COMANIP_VIEW_PORT=${COMANIP_VIEW_PORT:-$("$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
export COMANIP_VIEW_PORT
COMPOSE_STARTED=1
if [[ $SERVICES == "$ALL_SERVICES" ]]; then
    # shellcheck disable=SC2086  # service names are single words
    compose up -d --no-build $SERVICES >&2
else
    # A subset: depends_on would start the rest too, so start the router first, then the others.
    compose up -d --no-build router >&2
    # shellcheck disable=SC2016  # $1 is for the inner bash
    wait_for "$UP_TIMEOUT_S" "router health" \
        bash -c '[[ $(docker inspect --format "{{.State.Health.Status}}" "$1") == healthy ]]' _ "$(compose ps -q router)"
    others=${SERVICES//router/}
    # shellcheck disable=SC2086
    [[ -z ${others// /} ]] || compose up -d --no-build --no-deps $others >&2
fi

services_healthy() {  # prints what is not healthy yet; fails if a container has exited
    local s cid status bad=0
    for s in $SERVICES; do
        cid=$(compose ps -q "$s")
        [[ -n $cid ]] || { echo "$s: no container"; bad=1; continue; }
        status=$(docker inspect --format '{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{else}}none{{end}} {{.State.ExitCode}}' "$cid")
        case $status in
            "running healthy "*) ;;
            exited* | dead*) echo "$s: $status"; return 2 ;;
            *) echo "$s: $status"; bad=1 ;;
        esac
    done
    return $bad
}
deadline=$((SECONDS + UP_TIMEOUT_S))
while true; do
    rc=0
    report=$(services_healthy) || rc=$?
    ((rc == 0)) && break
    ((rc == 2)) && die "a service exited: $report"
    ((SECONDS < deadline)) || die "services not healthy after ${UP_TIMEOUT_S} s: $(echo "$report" | tr '\n' ';')"
    sleep 1
done
log "healthy: $SERVICES"

# --- 5. a carry from the CLI (or the fleet check) ---------------------------------------------
ZFLAGS=(-e "$ROUTER_EP" --no-multicast-scouting)
# The user CLI in a throwaway container on the stack's network (labelled, so teardown finds it).
in_net() {
    docker run --rm --network "${PROJECT}_default" --label "com.docker.compose.project=$PROJECT" \
        "$IMAGE" "$@"
}
ROBOTS=()
for s in $SERVICES; do [[ $s != agent-* ]] || ROBOTS+=("${s#agent-}"); done

fleet_ready() {  # the coordinator sees every started robot alive, with a variant, not in fault
    local out
    out=$(in_net fleet --json --timeout 10 "${ZFLAGS[@]}" 2>&1) || { echo "$out"; return 1; }
    printf '%s\n' "$out" | tail -n 1 | "$PY" -c '
import json, sys
want = set(sys.argv[1:])
fleet = {f["robot_id"]: f for f in json.loads(sys.stdin.read())}
bad = [r for r in sorted(want) if r not in fleet or not fleet[r]["alive"] or not fleet[r]["variant"]
       or fleet[r]["mode"] == "fault"]
print("not ready: " + ", ".join(f"{r} {fleet.get(r)}" for r in bad) if bad else "ready")
sys.exit(1 if bad else 0)' "${ROBOTS[@]}"
}

if [[ " $SERVICES " == *" coordinator "* ]]; then
    stage "5a coordinator sees fleet"
    deadline=$((SECONDS + UP_TIMEOUT_S))
    until report=$(fleet_ready); do
        ((SECONDS < deadline)) || die "the coordinator does not see the fleet after ${UP_TIMEOUT_S} s: $report"
        sleep 1
    done
    log "the coordinator sees ${ROBOTS[*]} alive and not in fault"
fi

if [[ $STEP5 == fleet ]]; then
    stage "5 fleet check"
    probe=(health --router --timeout-s 60 --json)
    for r in "${ROBOTS[@]}"; do probe+=(--robot "$r"); done
    [[ " $SERVICES " != *" sim "* ]] || probe+=(--sim)
    [[ " $SERVICES " != *" coordinator "* ]] || probe+=(--coordinator)
    log "docker-compose run cli ${probe[*]} ${ZFLAGS[*]}"
    out=$(compose run --rm -T --no-deps cli "${probe[@]}" "${ZFLAGS[@]}") || die "fleet check failed: $out"
    log "fleet up: $(printf '%s\n' "$out" | tail -n 1)"
else
    stage "5 carry"
    [[ " $SERVICES " == *" coordinator "* && " $SERVICES " == *" sim "* ]] ||
        die "a carry needs the sim and the coordinator in COMPOSE_TEST_SERVICES (or COMPOSE_TEST_STEP5=fleet)"
    docker run --rm --network none "$IMAGE" task --help >/dev/null 2>&1 ||
        die "the image's comanip has no 'task' command: set COMPOSE_TEST_STEP5=fleet to check the stack without a carry"
    log "docker-compose run cli task carry --object $OBJECT --to $GOAL --json ${ZFLAGS[*]}"
    out=$(compose run --rm -T --no-deps cli task carry --object "$OBJECT" --to "$GOAL" --json \
        "${ZFLAGS[@]}") || die "task carry was refused: $out"
    task_id=$(printf '%s\n' "$out" | tail -n 1 | "$PY" -c \
        'import json, sys; d = json.loads(sys.stdin.read()); print(d.get("task_id") or d["id"])') ||
        die "task carry printed no task id in its last JSON line: $out"
    log "task $task_id submitted; comanip task watch $task_id (at most ${CARRY_TIMEOUT_S} s)"
    watch_rc=0
    out=$(timeout "$((CARRY_TIMEOUT_S + 60))" docker run --rm --network "${PROJECT}_default" \
        --label "com.docker.compose.project=$PROJECT" "$IMAGE" \
        task watch "$task_id" --json --watch-timeout "$CARRY_TIMEOUT_S" "${ZFLAGS[@]}") || watch_rc=$?
    printf '%s\n' "$out" | tail -n 5 >&2
    ((watch_rc != 124)) || die "task $task_id: task watch did not return within ${CARRY_TIMEOUT_S} s"
    ((watch_rc == 0)) || die "task $task_id did not succeed (task watch exit code $watch_rc): $(printf '%s\n' "$out" | tail -n 1)"
    printf '%s\n' "$out" | tail -n 1 | "$PY" -c '
import json, sys
d = json.loads(sys.stdin.read())
state = str(d.get("state", d.get("status", ""))).lower()
sys.exit(0 if d.get("success", state in ("done", "succeeded", "success")) else 1)' ||
        die "task $task_id ended without success: $(printf '%s\n' "$out" | tail -n 1)"
    in_net task show "$task_id" "${ZFLAGS[@]}" >&2 || true
    # The coordinator's word, then the physics': the simulator's ground truth puts the box
    # within 5 cm of the goal (it started 1.6 m away).
    truth=$(timeout 60 docker run --rm --network "${PROJECT}_default" --label "com.docker.compose.project=$PROJECT" \
        --entrypoint python "$IMAGE" -c '
import os, sys, threading, zenoh
from common.keys import Keys
from common.messages import Truth, decode
conf = zenoh.Config()
conf.insert_json5("mode", "\"client\"")
conf.insert_json5("connect/endpoints", "[\"" + sys.argv[1] + "\"]")
conf.insert_json5("scouting/multicast/enabled", "false")
got, ev = [], threading.Event()
def on(sample):
    got.append(decode(Truth, sample.payload.to_bytes())); ev.set()
s = zenoh.open(conf)
sub = s.declare_subscriber(Keys().sim_truth, on)
ok = ev.wait(20)
box = [o for o in got[-1].objects if o.object_id == sys.argv[2]] if ok else []
print(" ".join(f"{v:.3f}" for v in box[0].pose[:3]) if box else "none", flush=True)
os._exit(0)' "$ROUTER_EP" "$OBJECT" 2>&1 | tail -n 1) || die "no ground truth from the simulator: $truth"
    "$PY" - "$truth" "$GOAL" <<'PYEOF' || die "task $task_id succeeded but the box is not at the goal: truth $truth, goal $GOAL"
import math, sys
x, y, z = (float(v) for v in sys.argv[1].split())
gx, gy = (float(v) for v in sys.argv[2].split(",")[:2])
err = math.hypot(x - gx, y - gy)
print(f"box at ({x:.3f}, {y:.3f}, {z:.3f}), {err:.3f} m from the goal", file=sys.stderr)
sys.exit(0 if err <= 0.05 else 1)
PYEOF
    log "task $task_id succeeded: $OBJECT at $truth (ground truth), goal $GOAL"
fi

if [[ " $SERVICES " == *" view "* ]]; then
    stage "5b view"
    # A Foxglove-protocol client on this host, at the view container's address on the stack's
    # network (internal here, so the published port is not forwarded): every robot's base on
    # /tf, and the scene.
    view_ip=$(docker inspect --format '{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}' "$(compose ps -q view)")
    (cd "$ROOT" && "$PY" - "$view_ip" "${ROBOTS[@]}" <<'PYEOF') || die "the view at $view_ip:8765 does not show the fleet"
import sys
from lab.foxglove_client import FoxgloveClient
host, robots = sys.argv[1], sys.argv[2:]
want = {f"{r}/base_link" for r in robots}
with FoxgloveClient(f"ws://{host}:8765") as c:
    c.subscribe("/tf", "/scene")
    def seen() -> set[str]:
        return {t["child_frame_id"] for _, m in c.received("/tf") for t in m.get("transforms", [])}
    c.wait(lambda: want <= seen(), 30, f"frames {sorted(want)} on /tf")
    c.wait(lambda: len(c.received("/scene")) > 0, 30, "a scene update")
print(f"view: {sorted(want)} on /tf", file=sys.stderr)
PYEOF
    log "the view serves every robot on ws://$view_ip:8765"
fi

if [[ " $SERVICES " == *" ros2-bridge "* ]]; then
    stage "5c ros2-bridge"
    # The ROS 2 graph as a ROS host would see it through the router: the bridge's node and a
    # publisher per robot's joint states, from rmw_zenoh's liveliness tokens.
    router_ip=$(docker inspect --format '{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}' "$(compose ps -q router)")
    (cd "$ROOT" && "$PY" - "$router_ip" "${ROBOTS[@]}" <<'PYEOF') || die "the ROS 2 graph through $router_ip:7447 lacks the bridge's topics"
import sys, time
import zenoh
from comanip.ros2_wire import EntityKind, GraphEntity
host, robots = sys.argv[1], sys.argv[2:]
want = {"/tf", *(f"/{r}/joint_states" for r in robots)}
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", f'["tcp/{host}:7447"]')
conf.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(conf) as s:
    deadline = time.monotonic() + 60
    while True:
        graph = [GraphEntity.parse(str(r.ok.key_expr)) for r in s.liveliness().get("@ros2_lv/0/**", timeout=5) if r.ok is not None]
        nodes = {e.node_name for e in graph if e.kind == EntityKind.NODE}
        topics = {e.topic for e in graph if e.kind == EntityKind.PUBLISHER}
        if nodes and want <= topics:
            break
        if time.monotonic() > deadline:
            sys.exit(f"nodes {sorted(nodes)}, publishers {sorted(topics)}; want {sorted(want)}")
        time.sleep(1)
print(f"ros2: node {sorted(nodes)}, publishers of {sorted(want)}", file=sys.stderr)
PYEOF
    log "the ROS 2 graph has the bridge's node and every robot's joint states"
fi

# --- 6. a clean stop, then teardown (in cleanup, on every exit path) --------------------------
stage "6 clean stop"
# shellcheck disable=SC2086
compose stop --timeout 20 $SERVICES >&2
unclean=()
for s in $SERVICES; do
    code=$(docker inspect --format '{{.State.ExitCode}}' "$(compose ps -q "$s")")
    # 0, or 130 from a KeyboardInterrupt; 137 would mean SIGKILL after the grace period.
    [[ $code == 0 || $code == 130 ]] || unclean+=("$s exited $code")
done
((${#unclean[@]} == 0)) || die "services did not stop cleanly on SIGINT: ${unclean[*]}"
log "every service stopped on SIGINT within the grace period"
stage_end
