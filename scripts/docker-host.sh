#!/usr/bin/env bash
# Make this machine a Docker host for the cell: Docker Engine, the Compose v2 and Buildx plugins, a running
# daemon. Idempotent; run as root on Debian (12 or 13). Prints what it did on stderr.
#
#   scripts/docker-host.sh            # install what is missing, start dockerd when none answers
#
# - Docker Engine: Debian's `docker.io` when no `docker` client and `dockerd` are installed.
# - Compose v2 (>= 2.24.4, for `!reset`) and Buildx: Debian 12 packages only Compose 1.29, so the plugins are
#   taken from Debian 13's `docker-compose` and `docker-buildx` packages (static Go binaries that need only
#   libc), unpacked into /usr/local/lib/docker/cli-plugins/ without touching the system's package set.
# - The daemon: where no init system runs it (containers, CI runners without systemd), `dockerd` is started
#   in the background (log: /var/log/vlacell-dockerd.log) and awaited for up to 60 s.
set -euo pipefail

PLUGINS=/usr/local/lib/docker/cli-plugins
COMPOSE_MIN=2.24.4
say() { echo "docker-host: $*" >&2; }

version_ge() {  # version_ge A B: A >= B (dotted numbers)
  [ "$(printf '%s\n%s\n' "$2" "$1" | sort -V | head -n1)" = "$2" ]
}

if ! command -v dockerd >/dev/null || ! command -v docker >/dev/null; then
  say "installing docker.io"
  apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends docker.io >/dev/null
fi

compose_version() { docker compose version --short 2>/dev/null | sed 's/^v//'; }
buildx_ok() { docker buildx version >/dev/null 2>&1; }
if ! version_ge "$(compose_version || echo 0)" "$COMPOSE_MIN" || ! buildx_ok; then
  say "installing the Compose v2 and Buildx plugins from Debian 13 into $PLUGINS"
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT
  mkdir -p "$work/lists/partial" "$work/cache/archives/partial" "$PLUGINS"
  echo "deb [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] http://deb.debian.org/debian trixie main" \
    > "$work/sources.list"
  apt_opts=(-q -o "Dir::Etc::SourceList=$work/sources.list" -o Dir::Etc::SourceParts=/dev/null
            -o "Dir::State::Lists=$work/lists" -o "Dir::Cache=$work/cache" -o APT::Sandbox::User=root)
  apt-get "${apt_opts[@]}" update >/dev/null
  (cd "$work" && apt-get "${apt_opts[@]}" download docker-compose docker-buildx >/dev/null)
  for deb in "$work"/docker-compose_*.deb "$work"/docker-buildx_*.deb; do
    dpkg-deb -x "$deb" "$work/root"
  done
  install -m 0755 "$work/root/usr/libexec/docker/cli-plugins/docker-compose" \
    "$work/root/usr/libexec/docker/cli-plugins/docker-buildx" "$PLUGINS/"
fi
version_ge "$(compose_version || echo 0)" "$COMPOSE_MIN" \
  || { say "docker compose $(compose_version || echo missing) is older than $COMPOSE_MIN"; exit 1; }

if ! docker info >/dev/null 2>&1; then
  say "starting dockerd (log: /var/log/vlacell-dockerd.log)"
  nohup dockerd >/var/log/vlacell-dockerd.log 2>&1 &
  for _ in $(seq 1 120); do
    docker info >/dev/null 2>&1 && break
    sleep 0.5
  done
  docker info >/dev/null 2>&1 || { say "dockerd did not answer within 60 s"; tail -n 20 /var/log/vlacell-dockerd.log >&2; exit 1; }
fi
say "ready: $(docker version --format 'engine {{.Server.Version}}'), compose $(compose_version), $(docker buildx version | cut -d' ' -f1,2)"
