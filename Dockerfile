# syntax=docker/dockerfile:1
#
# vlacell service images: one target per service, each the project installed with that service's extra.
#
#   docker build --target robot  -t vlacell/robot  .      # MuJoCo twin or a real UR (extra "robot")
#   docker build --target camera -t vlacell/camera .      # extra "camera"
#   docker build --target policy -t vlacell/policy .      # extra "policy": LeRobot + CUDA torch (~5 GB)
#   docker build --target recorder -t vlacell/recorder .  # extra "recorder"
#
# or all of them through deploy/compose.yaml (see deploy/README.md). Every image: Python 3.12 slim (Debian
# bookworm), the project built once as a wheel and installed with pip into the virtual environment
# /opt/vlacell (what scripts/setup.sh does, without the editable install), a non-root user `vlacell`
# (uid 10001), ENTRYPOINT `vlacell` and CMD the service command. Health checks live in the compose file.
#
# The policy image takes torch from PyPI through LeRobot's pin; those wheels carry their own CUDA runtime and
# need only the NVIDIA driver on the host (NVIDIA Container Toolkit). For an older driver, pick torch's CUDA
# build with --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 (any index of torch wheels).

ARG PYTHON_IMAGE=python:3.12-slim-bookworm

# ---- common base: Python, the venv on PATH, the runtime user -------------------------------------------------
FROM ${PYTHON_IMAGE} AS base
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/vlacell \
    PATH=/opt/vlacell/bin:$PATH
RUN groupadd --system --gid 10001 vlacell \
 && useradd --system --uid 10001 --gid vlacell --create-home --home-dir /home/vlacell \
        --shell /usr/sbin/nologin vlacell
WORKDIR /home/vlacell

# ---- the project as a wheel (no dependencies), built once for every service --------------------------------
FROM base AS wheel
WORKDIR /src
COPY pyproject.toml README.md ./
COPY shared/ shared/
COPY services/ services/
COPY tools/ tools/
RUN python -m pip wheel --no-deps --wheel-dir /wheels . \
 && ls /wheels/vlacell-*.whl

# ---- one virtual environment per service, with that service's extra ----------------------------------------
FROM base AS venv-camera
COPY --from=wheel /wheels /wheels
RUN python -m venv /opt/vlacell \
 && pip install "$(ls /wheels/vlacell-*.whl)[camera]"

FROM base AS venv-robot
COPY --from=wheel /wheels /wheels
RUN python -m venv /opt/vlacell \
 && pip install "$(ls /wheels/vlacell-*.whl)[robot]"

FROM base AS venv-recorder
COPY --from=wheel /wheels /wheels
RUN python -m venv /opt/vlacell \
 && pip install "$(ls /wheels/vlacell-*.whl)[recorder]"

FROM base AS venv-console
COPY --from=wheel /wheels /wheels
RUN python -m venv /opt/vlacell \
 && pip install "$(ls /wheels/vlacell-*.whl)[console]"

FROM base AS venv-policy
ARG TORCH_INDEX_URL=""
COPY --from=wheel /wheels /wheels
RUN python -m venv /opt/vlacell \
 && if [ -n "$TORCH_INDEX_URL" ]; then set -- --extra-index-url "$TORCH_INDEX_URL"; fi \
 && pip install "$@" "$(ls /wheels/vlacell-*.whl)[policy]"

# ---- service images -------------------------------------------------------------------------------------------
# camera: USB / RTSP / video files through OpenCV (headless wheel), device streams on the bus. The example
# configurations are in /etc/vlacell/camera/ (twin.yaml, synthetic.yaml, reference_top.yaml); mount your own.
FROM base AS camera
COPY --from=venv-camera /opt/vlacell /opt/vlacell
COPY services/camera/vlacell/camera/examples/ /etc/vlacell/camera/
ENV VLACELL_CAMERA_HTTP_HOST=0.0.0.0
USER vlacell
EXPOSE 8001
ENTRYPOINT ["vlacell"]
CMD ["camera"]

# robot: the MuJoCo twin renders its cameras offscreen through EGL (Mesa's software rasteriser unless the
# NVIDIA driver's EGL is mounted in); the same image drives a real UR over RTDE (ur_rtde wheel).
FROM base AS robot
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 \
 && rm -rf /var/lib/apt/lists/*
COPY --from=venv-robot /opt/vlacell /opt/vlacell
ENV MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    VLACELL_ROBOT_HTTP_HOST=0.0.0.0
USER vlacell
EXPOSE 8003
ENTRYPOINT ["vlacell"]
CMD ["robot"]

# recorder: episodes as MCAP files under /var/lib/vlacell/recordings (VLACELL_RECORDER_RECORDINGS_DIR in the
# compose file; mount a volume there: a new named volume takes this directory's owner, vlacell).
FROM base AS recorder
COPY --from=venv-recorder /opt/vlacell /opt/vlacell
RUN mkdir -p /var/lib/vlacell/recordings && chown -R vlacell:vlacell /var/lib/vlacell
ENV VLACELL_RECORDER_HTTP_HOST=0.0.0.0
USER vlacell
WORKDIR /var/lib/vlacell
EXPOSE 8004
ENTRYPOINT ["vlacell"]
CMD ["recorder"]

# console: the operator's web page (cameras, robot state, episodes, teleop, e-stop); it reaches the other
# services' control planes by their compose names (VLACELL_CONSOLE_*_URL).
FROM base AS console
COPY --from=venv-console /opt/vlacell /opt/vlacell
ENV VLACELL_CONSOLE_HTTP_HOST=0.0.0.0
USER vlacell
EXPOSE 8005
ENTRYPOINT ["vlacell"]
CMD ["console"]

# policy: LeRobot checkpoints (mount them, e.g. at /models) or the twin's scripted expert. The Hugging Face
# cache is ~/.cache/huggingface (mount a volume there to keep downloaded backbones between runs).
FROM base AS policy
COPY --from=venv-policy /opt/vlacell /opt/vlacell
ENV VLACELL_POLICY_HTTP_HOST=0.0.0.0 \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility
RUN mkdir -p /home/vlacell/.cache/huggingface && chown -R vlacell:vlacell /home/vlacell/.cache
USER vlacell
EXPOSE 8002
ENTRYPOINT ["vlacell"]
CMD ["policy"]
