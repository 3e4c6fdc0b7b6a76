#!/usr/bin/env bash
# `make test`'s last step: no process started from this checkout's target/ may outlive the tests
# (cross-process tests start real services and must end them, also a supervisor's children).
# Waits up to 10 s for stragglers, then names what is left, kills it and fails. A `make demo` or
# a served group running from the same checkout at the same time counts too: stop it first.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd -P)
strays() {
  local p exe
  for p in /proc/[0-9]*; do
    exe=$(readlink "$p/exe" 2>/dev/null) || continue
    case $exe in "$root"/target/*) echo "${p#/proc/} $exe $(tr '\0' ' ' < "$p/cmdline" 2>/dev/null)";; esac
  done
}
for _ in $(seq 50); do
  [ -z "$(strays)" ] && { echo "== no process of the tests outlived them"; exit 0; }
  sleep 0.2
done
echo "== processes the tests started and did not end (killed now):" >&2
strays >&2
strays | awk '{print $1}' | xargs -r kill -9 2>/dev/null || true
exit 1
