#!/usr/bin/env bash
# The report opened in a real headless Chromium: Debian's package, never a downloaded build.
# Python Playwright (the `browser` extra) drives it through its own bundled driver, pointed at
# /usr/bin/chromium; `playwright install` is never run.
set -euo pipefail
cd "$(dirname "$0")/.."
export MPLBACKEND=Agg PYTHONUNBUFFERED=1 DEBIAN_FRONTEND=noninteractive

if [ ! -x /usr/bin/chromium ]; then
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq chromium
fi
/usr/bin/chromium --version

make test-browser
