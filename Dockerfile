# vlacell service images: one target per service, each the project installed with that service's extra.
#
#   docker build --target robot  -t vlacell/robot  .      # MuJoCo twin or a real UR (extra "robot")
#   docker build --target camera -t vlacell/camera .      # extra "camera"
#   docker build --target policy -t vlacell/policy .      # extra "policy": LeRobot + CUDA torch (~5 GB)
#   docker build --target recorder -t vlacell/recorder .  # extra "recorder"
#   docker build --target console -t vlacell/console .    # extra "console"
#   docker build --target router -t vlacell/router .      # `vlacell router`: where eclipse/zenoh cannot be pulled
#
# or all of them through deploy/compose.yaml (see deploy/README.md). Build with BuildKit (DOCKER_BUILDKIT=1,
# `docker buildx build`, or compose): the RUN steps use a secret and cache mounts, and BuildKit builds only the
# stages a target needs. There is deliberately no `# syntax=` line: the Dockerfile frontend built into the
# engine is used, so a build needs no registry beyond the base image.
#
# Every image: the Python base (PYTHON_IMAGE, default python:3.12-slim-bookworm; scripts/make-bases.sh makes a
# Debian 13 one with Python 3.13 for hosts without registry access), the project built once as a wheel and
# installed with pip into the virtual environment /opt/vlacell (dependencies first, in their own layer; what
# scripts/setup.sh does, without the editable install), a non-root user `vlacell` (uid 10001, group 10001),
# ENTRYPOINT `vlacell` and CMD the service command. Health checks live in the compose file.
#
# Behind a TLS-intercepting proxy, give pip the CA bundle that trusts it as the build secret `ca_bundle`:
#   docker build --secret id=ca_bundle,src=/etc/ssl/certs/ca-certificates.crt ...
# (compose: VLACELL_BUILD_CA_BUNDLE). It is mounted for the pip steps only and never stored in an image layer.
#
# The policy image takes torch from PyPI through LeRobot's pin; those wheels carry their own CUDA runtime and
# need only the NVIDIA driver on the host (NVIDIA Container Toolkit). For an older driver, pick torch's CUDA
# build with --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 (any index of torch wheels).

ARG PYTHON_IMAGE=python:3.12-slim-bookworm

# ---- common base: Python, the venv on PATH, the runtime user -------------------------------------------------
FROM ${PYTHON_IMAGE} AS base
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/vlacell \
    PATH=/opt/vlacell/bin:$PATH
RUN groupadd --system --gid 10001 vlacell \
 && useradd --system --uid 10001 --gid vlacell --create-home --home-dir /home/vlacell \
        --shell /usr/sbin/nologin vlacell
WORKDIR /home/vlacell

# ---- the project as a wheel (no dependencies), built once for every service --------------------------------
# pip runs in a throw-away venv: Debian's python3 has no pip of its own. PIP_CERT is the CA bundle secret when
# one is given (a 0-byte secret, compose's default, counts as none).
FROM base AS wheel
WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared/ shared/
COPY services/ services/
COPY tools/ tools/
RUN --mount=type=secret,id=ca_bundle --mount=type=cache,target=/root/.cache/pip \
    if [ -s /run/secrets/ca_bundle ]; then export PIP_CERT=/run/secrets/ca_bundle; fi \
 && python3 -m venv /tmp/build \
 && /tmp/build/bin/pip wheel --no-deps --wheel-dir /wheels . \
 && ls /wheels/vlacell-*.whl

# ---- one virtual environment per service, with that service's extra ----------------------------------------
# Each service image is its venv stage plus a few settings, so its layers are, from the bottom: the base, the
# dependencies, the project. scripts/image_install.py installs in two steps: `deps EXTRA` the requirements read
# from pyproject.toml (bind-mounted: that layer changes only with pyproject.toml), `project EXTRA` the wheel
# (a source change rebuilds, and a user's pull downloads, only this small layer). EXTRA "" is the core: the
# router. The pip cache is a BuildKit cache mount shared by the stages; pip trusts the ca_bundle secret when
# one is given (a 0-byte secret, compose's default, counts as none).
FROM base AS installer
ARG TORCH_INDEX_URL=""
ENV TORCH_INDEX_URL=${TORCH_INDEX_URL}
COPY scripts/image_install.py /usr/local/lib/vlacell/image_install.py

FROM installer AS venv-camera
RUN --mount=type=bind,source=pyproject.toml,target=/tmp/vlacell/pyproject.toml --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py deps camera
RUN --mount=type=bind,from=wheel,source=/wheels,target=/wheels --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py project camera

# the robot's system libraries first: below the Python layers, installed once
FROM installer AS venv-robot
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 \
 && rm -rf /var/lib/apt/lists/*
RUN --mount=type=bind,source=pyproject.toml,target=/tmp/vlacell/pyproject.toml --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py deps robot
RUN --mount=type=bind,from=wheel,source=/wheels,target=/wheels --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py project robot

FROM installer AS venv-recorder
RUN --mount=type=bind,source=pyproject.toml,target=/tmp/vlacell/pyproject.toml --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py deps recorder
RUN --mount=type=bind,from=wheel,source=/wheels,target=/wheels --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py project recorder

FROM installer AS venv-console
RUN --mount=type=bind,source=pyproject.toml,target=/tmp/vlacell/pyproject.toml --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py deps console
RUN --mount=type=bind,from=wheel,source=/wheels,target=/wheels --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py project console

FROM installer AS venv-policy
RUN --mount=type=bind,source=pyproject.toml,target=/tmp/vlacell/pyproject.toml --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py deps policy
RUN --mount=type=bind,from=wheel,source=/wheels,target=/wheels --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py project policy

FROM installer AS venv-router
RUN --mount=type=bind,source=pyproject.toml,target=/tmp/vlacell/pyproject.toml --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py deps ""
RUN --mount=type=bind,from=wheel,source=/wheels,target=/wheels --mount=type=secret,id=ca_bundle \
    --mount=type=cache,target=/root/.cache/pip python3 /usr/local/lib/vlacell/image_install.py project ""

# ---- service images -------------------------------------------------------------------------------------------
# camera: USB / RTSP / video files through OpenCV (headless wheel), device streams on the bus. The example
# configurations are in /etc/vlacell/camera/ (twin.yaml, synthetic.yaml, reference_top.yaml); mount your own.
FROM venv-camera AS camera
COPY services/camera/vlacell/camera/examples/ /etc/vlacell/camera/
ENV VLACELL_CAMERA_HTTP_HOST=0.0.0.0
USER vlacell
EXPOSE 8001
ENTRYPOINT ["vlacell"]
CMD ["camera"]

# robot: the MuJoCo twin renders its cameras offscreen through EGL (Mesa's software rasteriser unless the
# NVIDIA driver's EGL is mounted in; the libraries are installed in venv-robot); the same image drives a real
# UR over RTDE (the ur_rtde wheel, on the Python 3.12 base).
FROM venv-robot AS robot
ENV MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    VLACELL_ROBOT_HTTP_HOST=0.0.0.0
USER vlacell
EXPOSE 8003
ENTRYPOINT ["vlacell"]
CMD ["robot"]

# recorder: episodes as MCAP files under /var/lib/vlacell/recordings (VLACELL_RECORDER_RECORDINGS_DIR in the
# compose file; mount a volume there: a new named volume takes this directory's owner, vlacell).
FROM venv-recorder AS recorder
RUN mkdir -p /var/lib/vlacell/recordings && chown -R vlacell:vlacell /var/lib/vlacell
ENV VLACELL_RECORDER_HTTP_HOST=0.0.0.0
USER vlacell
WORKDIR /var/lib/vlacell
EXPOSE 8004
ENTRYPOINT ["vlacell"]
CMD ["recorder"]

# console: the operator's web page (cameras, robot state, episodes, teleop, e-stop); it reaches the other
# services' control planes by their compose names (VLACELL_CONSOLE_*_URL).
FROM venv-console AS console
ENV VLACELL_CONSOLE_HTTP_HOST=0.0.0.0
USER vlacell
EXPOSE 8005
ENTRYPOINT ["vlacell"]
CMD ["console"]

# policy: LeRobot checkpoints (mount them, e.g. at /models) or the twin's scripted expert. The Hugging Face
# cache is ~/.cache/huggingface (mount a volume there to keep downloaded backbones between runs).
FROM venv-policy AS policy
ENV VLACELL_POLICY_HTTP_HOST=0.0.0.0 \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility
RUN mkdir -p /home/vlacell/.cache/huggingface && chown -R vlacell:vlacell /home/vlacell/.cache
USER vlacell
EXPOSE 8002
ENTRYPOINT ["vlacell"]
CMD ["policy"]

# router: `vlacell router` (a Python Zenoh session in router mode, with /healthz on 8000) for where the
# eclipse/zenoh image cannot be pulled; deploy/compose.router.yaml swaps it in. Same TLS and access control:
# it reads the cell's credentials from /run/secrets like the services.
FROM venv-router AS router
ENV VLACELL_ROUTER_HTTP_HOST=0.0.0.0
USER vlacell
EXPOSE 7447 8000
ENTRYPOINT ["vlacell"]
CMD ["router"]
