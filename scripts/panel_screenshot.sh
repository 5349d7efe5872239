#!/usr/bin/env bash
# The add-on's panel beside a result, as a PNG for docs/ (by hand, not in CI): Blender 3.4 in a
# 1600x900 virtual screen; xdotool closes the splash screen and opens the GraMMaR tab.
#   bash scripts/panel_screenshot.sh RESULT.npz OUT.png
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
result=$1 out=$2
command -v Xvfb >/dev/null && command -v xdotool >/dev/null || {
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends xvfb xdotool >/dev/null; }
export DISPLAY=:77
Xvfb $DISPLAY -screen 0 1600x900x24 >/dev/null 2>&1 &
xvfb=$!
trap 'kill $xvfb 2>/dev/null || true' EXIT
sleep 1
GRAMMAR_SCREENSHOT_DELAY=${GRAMMAR_SCREENSHOT_DELAY:-9} BLENDER_USER_SCRIPTS="$(mktemp -d)" \
  blender --factory-startup --python scripts/panel_screenshot.py -- "$result" "$out" &
blender=$!
sleep "${GRAMMAR_SCREENSHOT_WAIT:-5}"  # until the window is up (longer when the script does more first)
xdotool mousemove 800 850 sleep 0.3 click 1  # the splash screen closes on a click outside it (status bar)
sleep 1
xdotool mousemove 1300 240 sleep 0.5 mousemove 1308 253 sleep 0.5 click 1  # the sidebar's GraMMaR tab
sleep 0.5
if [ -n "${GRAMMAR_SCREENSHOT_RETARGET:-}" ]; then  # a wider sidebar for the bone-map list: drag its edge
  for x in 1102; do
    xdotool mousemove $x 330 sleep 0.6 mousedown 1 sleep 0.4 mousemove $((x - 5)) 330 sleep 0.2 \
      mousemove $((x - 120)) 330 sleep 0.2 mousemove $((x - 240)) 330 sleep 0.4 mouseup 1
    sleep 0.5
  done
fi
sleep 0.5
xdotool mousemove 600 500
wait $blender
