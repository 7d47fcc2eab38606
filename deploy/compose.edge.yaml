# The edge/workstation split: this file runs the camera service on an edge PC next to the cameras; it joins
# the cell through the Zenoh router of the workstation, which runs deploy/compose.yaml without its camera:
#
#   workstation:  docker compose -f deploy/compose.yaml --profile real up -d --scale robot=0 --scale camera=0
#   edge PC:      VLACELL_WORKSTATION=192.168.1.20 docker compose -f deploy/compose.edge.yaml up -d --build
#
# The cameras come from a YAML file (default: the reference cell's top camera, a 1280x720 USB device turned
# and cropped to 720x720, JPEG: what crosses the network should be compressed). deploy/README.md has more.

name: vlacell-edge

services:
  camera:
    image: vlacell/camera:${VLACELL_TAG:-latest}
    build:
      context: ..
      dockerfile: Dockerfile
      target: camera
      args:
        PYTHON_IMAGE: ${VLACELL_PYTHON_IMAGE:-python:3.12-slim-bookworm}  # see compose.yaml's x-build
      secrets: [ca_bundle]
    command: ["camera"]
    restart: on-failure:5
    init: true
    stop_grace_period: 10s
    environment:
      VLACELL_CELL: ${VLACELL_CELL:-default}
      VLACELL_BUS__MODE: client
      # mutual TLS to the workstation's router: its certificate must name that address (`vlacell security
      # init deploy/secrets --san <address>` on the workstation; copy ca.pem, camera.pem, camera.key and
      # http_token to this PC's deploy/secrets)
      VLACELL_BUS__CONNECT: tls/${VLACELL_WORKSTATION:?set VLACELL_WORKSTATION to the workstation's address}:7447
      VLACELL_BUS__CREDENTIALS: /run/secrets
      VLACELL_BUS__MULTICAST_SCOUTING: "false"
      VLACELL_BUS__SHARED_MEMORY: "false"
      VLACELL_LOG_LEVEL: ${VLACELL_LOG_LEVEL:-INFO}
      VLACELL_LOG_FORMAT: ${VLACELL_LOG_FORMAT:-json}
      VLACELL_CAMERA_HTTP_HOST: 0.0.0.0
      VLACELL_CAMERA_CONFIG_FILE: /etc/vlacell/camera/cameras.yaml
      VLACELL_HTTP_TOKEN_FILE: /run/secrets/http_token  # the cell's token (vlacell security init)
    volumes:
      - ${VLACELL_CAMERA_CONFIG:-../services/camera/vlacell/camera/examples/reference_top.yaml}:/etc/vlacell/camera/cameras.yaml:ro
    devices:
      # One line per camera device the configuration opens (`device: 0` is /dev/video0).
      - ${VLACELL_CAMERA_DEVICE:-/dev/video0}:/dev/video0
    group_add:
      - video
    secrets:
      - http_token
      - { source: ca, target: ca.pem }
      - { source: camera_cert, target: camera.pem }
      - { source: camera_key, target: camera.key }
    ports:
      - "${VLACELL_HTTP_BIND:-127.0.0.1}:8001:8001"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8001/healthz', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 3
      start_period: 30s

secrets:
  ca_bundle:  # the image build's CA bundle (compose.yaml's x-build)
    file: ${VLACELL_BUILD_CA_BUNDLE:-/dev/null}
  http_token:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/http_token
  ca:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/ca.pem
  camera_cert:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/camera.pem
  camera_key:
    file: ${VLACELL_SECRETS_DIR:-./secrets}/camera.key
