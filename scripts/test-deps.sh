#!/usr/bin/env bash
# Installs what the interop and browser tests need, or names what is missing.
#  - Python packages of scripts/requirements-test.txt (rosbags, mcap, eclipse-zenoh, numpy, scipy,
#    scikit-posthocs) by pip;
#  - Debian's chromium + chromium-driver by apt-get when running as root (the browser tests).
# `make test` runs it first. On a laptop a tool that cannot be installed is named and the tests
# that need it skip with the same name; under CI=true (as `.ci/run` runs) this script fails
# instead, so a green CI always means every test ran.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python3}
missing=()

if command -v "$PY" >/dev/null; then
  if ! "$PY" -c "import rosbags, mcap, zenoh, numpy, scipy, scikit_posthocs" 2>/dev/null; then
    echo "== test deps: pip install -r scripts/requirements-test.txt"
    "$PY" -m pip install --quiet --disable-pip-version-check -r scripts/requirements-test.txt \
      || true
  fi
  "$PY" -c "import rosbags, mcap, zenoh, numpy, scipy, scikit_posthocs" 2>/dev/null \
    || missing+=("Python packages of scripts/requirements-test.txt ($PY -m pip install -r scripts/requirements-test.txt)")
else
  missing+=("python3 (with pip)")
fi

have_browser() { command -v chromedriver >/dev/null && { command -v chromium >/dev/null || command -v chromium-browser >/dev/null; }; }
if ! have_browser && command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
  echo "== test deps: apt-get install chromium chromium-driver"
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; } || true
fi
have_browser || missing+=("chromium + chromedriver (Debian: apt-get install chromium chromium-driver)")

if [ ${#missing[@]} -gt 0 ]; then
  for m in "${missing[@]}"; do echo "test deps: missing: $m" >&2; done
  if [ "${CI:-}" = "true" ]; then
    echo "test deps: CI=true and tools are missing: the tests that need them would not run" >&2
    exit 1
  fi
  echo "test deps: the tests that need these skip and say so (they fail under CI=true)" >&2
fi
exit 0
