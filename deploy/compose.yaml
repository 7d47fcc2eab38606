# The whole vlacell cell on one host: a Zenoh router, the four services and the operator console, each its own
# container.
#
#   docker compose -f deploy/compose.yaml up -d --build          # the MuJoCo twin + scripted expert
#   vlacell status --bus.mode client --bus.connect tcp/127.0.0.1:7447 --no-bus.multicast-scouting
#   docker compose -f deploy/compose.yaml --profile real up -d --scale robot=0   # a real UR10e instead
#
# First `vlacell security init deploy/secrets --group 10001`: the cell's CA, one certificate per service and the
# bearer token, readable by the images' user (group 10001).
# Every service is a Zenoh client of `router` over mutual TLS, under its own certificate (no multicast on
# Docker networks), in the cell named by VLACELL_CELL; the router lets each identity publish and subscribe only
# its rows of the topic table (deploy/secrets/zenohd.json5, generated). Each container gets the CA, its own key
# pair and the token, nothing else. Control planes (/healthz, /readyz, /metrics, ...) are published on
# 127.0.0.1 only unless VLACELL_HTTP_BIND says otherwise; every mutating route needs the token. deploy/README.md
# has the variables, the real robot, the edge/workstation split, the GPU notes and the security model.

name: vlacell

# Cell-wide settings every vlacell container reads (shared/vlacell/core/settings.py: VLACELL_CELL, VLACELL_BUS__*,
# VLACELL_LOG_*).
x-cell-env: &cell-env
  VLACELL_CELL: ${VLACELL_CELL:-default}
  VLACELL_BUS__MODE: client
  VLACELL_BUS__CONNECT: tls/router:7447
  # the CA and this service's own certificate and key (the secrets below, by service), for mutual TLS
  VLACELL_BUS__CREDENTIALS: /run/secrets
  VLACELL_BUS__MULTICAST_SCOUTING: "false"
  VLACELL_BUS__SHARED_MEMORY: "false"
  VLACELL_LOG_LEVEL: ${VLACELL_LOG_LEVEL:-INFO}
  VLACELL_LOG_FORMAT: ${VLACELL_LOG_FORMAT:-json}
  # The control planes listen on 0.0.0.0 inside their containers, so they need the cell's bearer token (a
  # service refuses to start without one).
  VLACELL_HTTP_TOKEN_FILE: /run/secrets/http_token

# How every vlacell image is built: the base image is selectable (VLACELL_PYTHON_IMAGE; scripts/make-bases.sh makes
# local/python:3.13-trixie where no registry answers) and pip trusts VLACELL_BUILD_CA_BUNDLE, a CA bundle given
# to the build as a secret (a TLS-intercepting proxy's; nothing when unset).
x-build: &build
  context: ..
  dockerfile: Dockerfile
  args:
    PYTHON_IMAGE: ${VLACELL_PYTHON_IMAGE:-python:3.12-slim-bookworm}
  secrets: [ca_bundle]

x-service: &service
  restart: on-failure:5
  init: true
  stop_grace_period: 10s
  depends_on:
    router:
      condition: service_healthy

x-health: &health
  interval: 5s
  timeout: 3s
  retries: 3
  start_period: 60s

services:
  router:
    # zenohd at the version of the eclipse-zenoh Python package the services use (1.10.2).
    image: eclipse/zenoh:1.10.2
    restart: on-failure:5
    command: ["-c", "/etc/zenoh/router.json5"]
    environment:
      RUST_LOG: ${VLACELL_ZENOH_LOG:-info}
    volumes:
      # written by `vlacell security init`: mutual TLS on 7447 and the topic table's access control
      - ${VLACELL_SECRETS_DIR:-./secrets}/zenohd.json5:/etc/zenoh/router.json5:ro
    secrets:
      - { source: ca, target: ca.pem }
      - { source: router_cert, target: router.pem }
      - { source: router_key, target: router.key }
    ports:
      - "${VLACELL_ZENOH_BIND:-0.0.0.0}:7447:7447"
    healthcheck:
      # The image is Alpine-based: busybox wget asks the REST plugin (loopback only) for the router's own
      # admin-space entry; it answers once zenohd has started its runtime.
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8000/@/*/router"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 5s

  robot:
    <<: *service
    image: vlacell/robot:${VLACELL_TAG:-latest}
    build: { <<: *build, target: robot }
    command: ["robot"]
    secrets:
      - http_token
      - { source: ca, target: ca.pem }
      - { source: robot_cert, target: robot.pem }
      - { source: robot_key, target: robot.key }
    environment:
      <<: *cell-env
      VLACELL_ROBOT_HTTP_HOST: 0.0.0.0
      # The scripted expert plans 0.15 m/s per unit of normalised action (its runner's linear_scale_mps);
      # a LeRobot checkpoint trained on the reference cell expects 0.05 (see deploy/README.md).
      VLACELL_ROBOT_ACTION_MAPPING__LINEAR_SCALE_MPS: ${VLACELL_TWIN_LINEAR_SCALE_MPS:-0.15}
    ports:
      - "${VLACELL_HTTP_BIND:-127.0.0.1}:8003:8003"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8003/healthz', timeout=2)"]

  robot-real:
    # A real UR e-series over RTDE with a Robotiq gripper on its URCap socket. Start it with
    # `--profile real --scale robot=0`: the twin and a real arm must never share a cell.
    <<: *service
    profiles: [real]
    image: vlacell/robot:${VLACELL_TAG:-latest}
    build: { <<: *build, target: robot }
    command: ["robot"]
    secrets:
      - http_token
      - { source: ca, target: ca.pem }
      - { source: robot_cert, target: robot.pem }
      - { source: robot_key, target: robot.key }
    # Host networking: no NAT between the 500 Hz RTDE loop and the controller. The router is then reached
    # on the host's published port.
    network_mode: host
    # Never restarted automatically: a restart would clear a latched software e-stop.
    restart: "no"
    environment:
      <<: *cell-env
      VLACELL_BUS__CONNECT: tls/127.0.0.1:7447
      VLACELL_ROBOT_HTTP_HOST: ${VLACELL_HTTP_BIND:-127.0.0.1}
      VLACELL_ROBOT_BACKEND__TYPE: ur_rtde
      # Empty when unset: the service then refuses to start ("backend.host: at least 1 character"). A
      # ${VLACELL_UR_HOST:?...} here would break `docker compose up` of the twin, because compose
      # interpolates every service, also those of inactive profiles.
      VLACELL_ROBOT_BACKEND__HOST: ${VLACELL_UR_HOST:-}
      VLACELL_ROBOT_BACKEND__GRIPPER_ENABLED: ${VLACELL_UR_GRIPPER:-true}
      # The safety layer's limits for this cell (defaults: SafetyLimits in services/robot/vlacell/robot/safety.py): set the
      # TCP workspace box (base frame, metres) to the real cell's free space before the first motion. Tuples
      # go in the JSON form of the whole group; single numbers can use LIMITS__<FIELD>.
      VLACELL_ROBOT_LIMITS: >-
        {"workspace_min_m": ${VLACELL_UR_WORKSPACE_MIN_M:-[-1.0, -1.0, 0.0]},
        "workspace_max_m": ${VLACELL_UR_WORKSPACE_MAX_M:-[1.0, 1.0, 1.2]}}
      VLACELL_ROBOT_LIMITS__MAX_LINEAR_SPEED_MPS: ${VLACELL_UR_MAX_LINEAR_SPEED_MPS:-0.25}
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8003/healthz', timeout=2)"]

  camera:
    <<: *service
    image: vlacell/camera:${VLACELL_TAG:-latest}
    build: { <<: *build, target: camera }
    command: ["camera"]
    secrets:
      - http_token
      - { source: ca, target: ca.pem }
      - { source: camera_cert, target: camera.pem }
      - { source: camera_key, target: camera.key }
    environment:
      <<: *cell-env
      VLACELL_CAMERA_HTTP_HOST: 0.0.0.0
      # The twin's three device streams (services/camera/vlacell/camera/examples/, copied into the image).
      VLACELL_CAMERA_CONFIG_FILE: /etc/vlacell/camera/twin.yaml
    ports:
      - "${VLACELL_HTTP_BIND:-127.0.0.1}:8001:8001"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8001/healthz', timeout=2)"]

  policy:
    <<: *service
    image: vlacell/policy:${VLACELL_TAG:-latest}
    build: { <<: *build, target: policy }
    command: ["policy"]
    secrets:
      - http_token
      - { source: ca, target: ca.pem }
      - { source: policy_cert, target: policy.pem }
      - { source: policy_key, target: policy.key }
    environment:
      <<: *cell-env
      VLACELL_POLICY_HTTP_HOST: 0.0.0.0
    volumes:
      - hf-cache:/home/vlacell/.cache/huggingface
    ports:
      - "${VLACELL_HTTP_BIND:-127.0.0.1}:8002:8002"
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    healthcheck:
      <<: *health
      start_period: 300s  # loading a checkpoint (and its VLM backbone) takes a while
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8002/healthz', timeout=2)"]

  recorder:
    <<: *service
    image: vlacell/recorder:${VLACELL_TAG:-latest}
    build: { <<: *build, target: recorder }
    command: ["recorder"]
    secrets:
      - http_token
      - { source: ca, target: ca.pem }
      - { source: recorder_cert, target: recorder.pem }
      - { source: recorder_key, target: recorder.key }
    environment:
      <<: *cell-env
      VLACELL_RECORDER_HTTP_HOST: 0.0.0.0
      VLACELL_RECORDER_RECORDINGS_DIR: /var/lib/vlacell/recordings
    volumes:
      - recordings:/var/lib/vlacell/recordings
    ports:
      - "${VLACELL_HTTP_BIND:-127.0.0.1}:8004:8004"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8004/healthz', timeout=2)"]

  console:
    # The operator's page: http://127.0.0.1:8005/ (teleop and e-stop reset included: keep it on a trusted
    # network, like every control plane here).
    <<: *service
    image: vlacell/console:${VLACELL_TAG:-latest}
    build: { <<: *build, target: console }
    command: ["console"]
    secrets:
      - http_token
      - { source: ca, target: ca.pem }
      - { source: console_cert, target: console.pem }
      - { source: console_key, target: console.key }
    environment:
      <<: *cell-env
      VLACELL_CONSOLE_HTTP_HOST: 0.0.0.0
      VLACELL_CONSOLE_ROBOT_URL: http://robot:8003
      VLACELL_CONSOLE_CAMERA_URL: http://camera:8001
      VLACELL_CONSOLE_POLICY_URL: http://policy:8002
      VLACELL_CONSOLE_RECORDER_URL: http://recorder:8004
    ports:
      - "${VLACELL_HTTP_BIND:-127.0.0.1}:8005:8005"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8005/healthz', timeout=2)"]

volumes:
  recordings: {}
  hf-cache: {}

secrets:
  # for the image builds only: the CA bundle pip trusts (see x-build); /dev/null when unset
  ca_bundle:
    file: ${VLACELL_BUILD_CA_BUNDLE:-/dev/null}
  # `vlacell security init deploy/secrets --group 10001` writes the others (keys and token mode 0640)
  http_token:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/http_token
  ca:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/ca.pem
  router_cert:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/router.pem
  router_key:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/router.key
  robot_cert:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/robot.pem
  robot_key:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/robot.key
  camera_cert:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/camera.pem
  camera_key:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/camera.key
  policy_cert:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/policy.pem
  policy_key:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/policy.key
  recorder_cert:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/recorder.pem
  recorder_key:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/recorder.key
  console_cert:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/console.pem
  console_key:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/console.key
