# The cell's router from vlacell itself (`vlacell router`, the Dockerfile's `router` target) instead of the
# eclipse/zenoh image, for a host that cannot pull from Docker Hub. Same role: it listens with mutual TLS on
# 7447 under the router's certificate and enforces the topic table's access control (generated from the
# same table as deploy/secrets/zenohd.json5).
#
#   docker compose -f deploy/compose.yaml -f deploy/compose.cpu.yaml -f deploy/compose.router.yaml up -d --build
services:
  router:
    image: vlacell/router:${VLACELL_TAG:-latest}
    build: { context: .., dockerfile: Dockerfile, target: router, args: { PYTHON_IMAGE: "${VLACELL_PYTHON_IMAGE:-python:3.12-slim-bookworm}" }, secrets: [ca_bundle] }
    init: true
    stop_grace_period: 10s
    command: ["router"]
    volumes: !reset []
    environment: !override
      VLACELL_CELL: ${VLACELL_CELL:-default}
      VLACELL_BUS__LISTEN: tls/0.0.0.0:7447
      VLACELL_BUS__CREDENTIALS: /run/secrets
      VLACELL_BUS__SHARED_MEMORY: "false"
      VLACELL_LOG_LEVEL: ${VLACELL_LOG_LEVEL:-INFO}
      VLACELL_LOG_FORMAT: ${VLACELL_LOG_FORMAT:-json}
      VLACELL_ROUTER_HTTP_HOST: 0.0.0.0
      VLACELL_HTTP_TOKEN_FILE: /run/secrets/http_token
    secrets:
      - http_token
      - { source: ca, target: ca.pem }
      - { source: router_cert, target: router.pem }
      - { source: router_key, target: router.key }
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 30s
