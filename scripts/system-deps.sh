#!/usr/bin/env bash
# System packages the test suite uses beyond Python: Chromium (dashboard browser test),
# redis-server (Redis sink test) and Node.js/npm (three.js for the dashboard).
# Installs them with apt-get when run as root on Debian; otherwise says what is missing.
set -u
need=()
command -v chromium >/dev/null 2>&1 || need+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need+=(chromium-driver)
command -v redis-server >/dev/null 2>&1 || need+=(redis-server)
command -v npm >/dev/null 2>&1 || need+=(npm)
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing system packages: ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null 2>&1 || true
  apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null || echo "warning: could not install ${need[*]}; tests that need them will skip"
else
  echo "note: ${need[*]} not installed (needs root + apt-get); tests that need them will skip"
fi
exit 0
