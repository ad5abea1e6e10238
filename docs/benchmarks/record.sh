#!/usr/bin/env bash
# Run one `shbmm bench ...` command and save its standard output verbatim under docs/benchmarks/,
# after a header of `# key: value` lines (command, date, commit) that docs/_ext/benchmarks.py reads.
#   docs/benchmarks/record.sh scene.txt shbmm bench scene --repeats 3
#   docs/benchmarks/record.sh fit.txt   shbmm bench fit --repeats 3
# Only git commands that read are used (rev-parse, and status without optional locks).
set -euo pipefail
cd "$(dirname "$0")/../.."
name="$1"; shift
out="docs/benchmarks/$name"
tmp="$(mktemp)"
trap 'rm -f "$tmp"' EXIT
start="$(date -u +%Y-%m-%dT%H:%M:%SZ)"
"$@" >"$tmp"
commit="$(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
if [ -n "$(git --no-optional-locks status --porcelain --untracked-files=no 2>/dev/null)" ]; then
  commit="$commit (working tree with uncommitted changes)"
fi
{
  echo "# command: $*"
  echo "# date: $start"
  echo "# commit: $commit"
  echo "# load: $(cut -d' ' -f1-3 /proc/loadavg) (1, 5, 15 min load average when it ended)"
  echo "#"
  cat "$tmp"
} >"$out"
echo "wrote $out"
