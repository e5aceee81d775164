#!/usr/bin/env bash
# Open a study's HTML report in headless Chromium and check that every image in it decodes
# (issue 13 item 7). Usage: scripts/check-report-html.sh [REPORT.html] [SCREENSHOT.png]
# Installs Debian's chromium when it is missing (not part of the test suite: it is large).
set -euo pipefail
report="$(realpath "${1:-runs/study-cpu/report/report.html}")"
shot="${2:-}"
if ! command -v chromium >/dev/null; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
probe="$(mktemp --suffix=.html -p "$(dirname "$report")")"
trap 'rm -f "$probe"' EXIT
# The probe is the report with a script that reports, once the page has loaded, how many
# images it has and how many decoded (complete, with a natural width); it sits beside the
# report so relative links resolve as in the report itself.
python3 - "$report" "$probe" <<'PY'
import sys
s = open(sys.argv[1], encoding="utf-8").read()
probe = """<script>
window.addEventListener('load', () => {
  const imgs = [...document.images];
  const ok = imgs.filter(i => i.complete && i.naturalWidth > 0);
  const p = document.createElement('pre');
  p.textContent = 'IMGCHECK ' + imgs.length + ' ' + ok.length + ' ' +
    imgs.map(i => i.naturalWidth + 'x' + i.naturalHeight).join(',');
  document.body.appendChild(p);
});
</script>"""
assert "</body>" in s, "no </body> in the report"
open(sys.argv[2], "w", encoding="utf-8").write(s.replace("</body>", probe + "</body>"))
PY
line="$(timeout 180 chromium --headless --no-sandbox --disable-gpu --virtual-time-budget=10000 \
  --dump-dom "file://$probe" 2>/dev/null | grep -o 'IMGCHECK [0-9]* [0-9]* [0-9x,]*' || true)"
read -r _ total loaded sizes <<<"$line"
if [[ -z "${total:-}" ]]; then
  echo "error: chromium did not run the probe on $report" >&2
  exit 1
fi
echo "$report: $loaded of $total images decoded (${sizes:-none})"
if [[ -n "$shot" ]]; then
  timeout 180 chromium --headless --no-sandbox --disable-gpu --window-size=1400,2400 \
    --screenshot="$shot" "file://$report" >/dev/null 2>&1
  echo "screenshot: $shot"
fi
[[ "$total" -gt 0 && "$loaded" == "$total" ]] || { echo "error: some images do not show" >&2; exit 1; }
