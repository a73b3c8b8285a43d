#!/usr/bin/env bash
# Screenshot a validation report in headless Chromium (Debian package
# `chromium`), to look at it as a person would:
#   tools/screenshot_report.sh out/report/report.html out/report/report.png
set -euo pipefail
html=$(realpath "$1"); png=${2:-${1%.html}.png}
command -v chromium >/dev/null || { echo "install chromium: apt-get install chromium" >&2; exit 2; }
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --user-data-dir="$profile" --window-size=1400,2400 --screenshot="$png" "file://$html" \
  >/dev/null 2>&1
echo "$png"
