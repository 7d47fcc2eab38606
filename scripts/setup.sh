#!/usr/bin/env bash
# Set up vlacell on a fresh machine: a Python 3.12 virtual environment in .venv with the project installed
# (editable) and the extras named as arguments (default: dev). Idempotent: re-running only adds what is
# missing. Needs only PyPI (and Debian's packages once a service needs system libraries).
#   scripts/setup.sh            # base + dev tools (tests)
#   scripts/setup.sh dev policy # also LeRobot/torch (about 5 GB)
set -euo pipefail
cd "$(dirname "$0")/.."

extras="${*:-dev}"
extras="${extras// /,}"

find_python() {
  local candidate
  for candidate in "${PYTHON:-}" python3.12 "$(pyenv root 2>/dev/null)/versions/3.12"*/bin/python3.12 \
    /root/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do
    [ -n "$candidate" ] || continue
    if command -v "$candidate" >/dev/null 2>&1 && "$candidate" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
      command -v "$candidate"
      return 0
    fi
  done
  return 1
}

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
  python="$(find_python)" || { echo "setup: Python 3.12 not found (install it, or set PYTHON=/path/to/python3.12)" >&2; exit 1; }
  echo "setup: creating .venv with $python"
  rm -rf .venv
  "$python" -m venv .venv
  .venv/bin/python -m pip install --quiet --upgrade pip
fi

# The MuJoCo twin renders offscreen through EGL (Mesa's software rasteriser on a machine without a GPU).
if [[ ",$extras," == *",robot,"* || ",$extras," == *",all,"* ]]; then
  egl_packages="libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0"
  if command -v dpkg >/dev/null 2>&1 && ! dpkg -s $egl_packages >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
      echo "setup: installing EGL/Mesa for offscreen rendering ($egl_packages)"
      DEBIAN_FRONTEND=noninteractive apt-get update -qq
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $egl_packages >/dev/null
    else
      echo "setup: offscreen rendering needs: $egl_packages (install them with your package manager)" >&2
    fi
  fi
fi

# LeRobot reads dataset videos with torchcodec, which loads the system's FFmpeg libraries: without them every
# dataset load prints a long traceback (and falls back to pyav). Debian 12's FFmpeg 5.1 is what it needs.
if [[ ",$extras," == *",policy,"* || ",$extras," == *",all,"* ]]; then
  ffmpeg_packages="libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4"
  if command -v dpkg >/dev/null 2>&1 && ! dpkg -s $ffmpeg_packages >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && apt-cache show libavutil57 >/dev/null 2>&1; then
      echo "setup: installing FFmpeg's libraries for LeRobot's video decoder ($ffmpeg_packages)"
      DEBIAN_FRONTEND=noninteractive apt-get update -qq
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $ffmpeg_packages >/dev/null
    else
      echo "setup: LeRobot's video decoder (torchcodec) needs FFmpeg's shared libraries (4-8); without them" \
        "it falls back to pyav after a traceback" >&2
    fi
  fi
fi

# The console's browser tests drive Debian's Chromium through Playwright (no browser is downloaded).
if [[ ",$extras," == *",browser,"* ]]; then
  if ! command -v chromium >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
      echo "setup: installing Chromium for the console's browser tests"
      DEBIAN_FRONTEND=noninteractive apt-get update -qq
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null
    else
      echo "setup: the console's browser tests need Chromium (install the chromium package)" >&2
    fi
  fi
fi

stamp=".venv/.vlacell-installed-$(echo "$extras" | tr ',' '-')"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing vlacell[$extras]"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -e ".[$extras]"
  touch "$stamp"
fi
