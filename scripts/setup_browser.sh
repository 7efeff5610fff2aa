#!/usr/bin/env bash
# Debian's chromium and chromium-driver for the console's browser test (tests/test_console_browser.py).
# Selenium drives the system chromedriver by path, so nothing is downloaded at run time (no browser or
# driver hub is reachable here). Idempotent: exits at once when both are installed.
set -euo pipefail
if command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1; then
  echo "[browser] chromium $(chromium --version 2>/dev/null | awk '{print $2}') and chromedriver found: nothing to do"
  exit 0
fi
SUDO=""
if [ "$(id -u)" != 0 ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "[browser] need root (or sudo) to install chromium and chromium-driver" >&2; exit 1
  fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends chromium chromium-driver fonts-dejavu-core
command -v chromedriver >/dev/null 2>&1 || { echo "[browser] chromedriver missing after install" >&2; exit 1; }
echo "[browser] installed chromium $(chromium --version 2>/dev/null | awk '{print $2}')"
