# One image for every comanip service (router, sim, coordinator, agents, the user CLI).
#
# Offline build: pip never reaches an index here. The build context is deploy/ and must hold a
# wheelhouse made on the host (deploy/compose_test.sh does this; see the README, "Deploying"):
#   deploy/wheelhouse/deps/     every dependency as a CPython 3.11 manylinux x86_64 wheel
#   deploy/wheelhouse/comanip/  the comanip wheel itself
#
# BASE_IMAGE is any Debian bookworm image with or without Python: the default for machines that
# reach a registry, or a local image, e.g. one made with debootstrap + `docker import`:
#   docker build --build-arg BASE_IMAGE=comanip-base:bookworm -t comanip:latest deploy
# apt runs only for what the base lacks (python3 + venv, and RUNTIME_DEBS below); a base that
# has them all builds with no network at all.
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}

ARG DEBIAN_FRONTEND=noninteractive
# Shared libraries the wheels expect from the system: OpenMP and quadmath (Pinocchio, Boost),
# OSMesa (MuJoCo's offscreen rendering with MUJOCO_GL=osmesa).
ARG RUNTIME_DEBS="libgomp1 libquadmath0 libosmesa6"
RUN set -eu; \
    need=""; \
    python3 -c 'import ensurepip, venv' 2>/dev/null || need="$need python3 python3-venv"; \
    for deb in $RUNTIME_DEBS; do \
        dpkg-query -W -f='${Status}' "$deb" 2>/dev/null | grep -q 'install ok installed' \
            || need="$need $deb"; \
    done; \
    if [ -n "$need" ]; then \
        echo "installing from apt:$need"; \
        apt-get update; \
        apt-get install -y --no-install-recommends $need; \
        rm -rf /var/lib/apt/lists/*; \
    fi; \
    python3 -c 'import sys; assert sys.version_info[:2] == (3, 11), \
        f"the wheelhouse is for CPython 3.11; this base has {sys.version.split()[0]}"'

ENV VIRTUAL_ENV=/opt/comanip \
    PATH=/opt/comanip/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_NO_INDEX=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=osmesa \
    PYOPENGL_PLATFORM=osmesa

# Dependencies first, in their own layer: a change to comanip's code does not reinstall them.
COPY wheelhouse/deps/ /tmp/wheelhouse/deps/
RUN set -eu; \
    ls /tmp/wheelhouse/deps/*.whl >/dev/null 2>&1 \
        || { echo "deploy/wheelhouse/deps/ has no wheels: build the wheelhouse first" >&2; exit 1; }; \
    python3 -m venv /opt/comanip; \
    pip install --no-index --no-cache-dir /tmp/wheelhouse/deps/*.whl; \
    rm -rf /tmp/wheelhouse

COPY wheelhouse/comanip/ /tmp/wheelhouse/comanip/
RUN set -eu; \
    pip install --no-index --no-cache-dir --no-deps /tmp/wheelhouse/comanip/comanip-*.whl; \
    pip check; \
    rm -rf /tmp/wheelhouse; \
    comanip --help >/dev/null; \
    python3 -c "from agents.mpc.kernels import compile_kernels as a; from sim.lidar import compile_kernels as b; from sim.driver import compile_kernels as c; from agents.perception_kernels import compile_kernels as d; a(); b(); c(); d()"

# The worlds and the fleet file the services load by default ship inside the comanip wheel;
# compose mounts deploy/config at /config for a deployment's own.
RUN set -eu; \
    useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin comanip; \
    mkdir -p /data; \
    chown comanip /data
USER comanip
WORKDIR /data
VOLUME ["/data"]
EXPOSE 7447
ENTRYPOINT ["comanip"]
CMD ["--help"]
