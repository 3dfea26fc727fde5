#!/usr/bin/env bash
# Prints this machine's short name for bench/results/<date>-<machine>/: $MACHINE if set, else
# the CPU's family from /proc/cpuinfo (the first word of its model name after the vendor,
# lower case) and the core count, e.g. "epyc-2core"; the host name when the CPU has no model
# name. Every benchmark that writes under bench/results/ names its machine with this.
#   bench/machine.sh            # epyc-2core
#   MACHINE=laptop bench/machine.sh
set -euo pipefail
if [[ -n ${MACHINE:-} ]]; then
  echo "$MACHINE"
  exit 0
fi
family=$(awk -F: '/^model name/ {
    n = split(tolower($2), w, /[ \t]+/)
    for (i = 1; i <= n; i++) {
      gsub(/\([^)]*\)|[^a-z0-9-]/, "", w[i])
      if (w[i] != "" && w[i] != "amd" && w[i] != "intel" && w[i] != "genuine") { print w[i]; exit }
    }
  }' /proc/cpuinfo 2>/dev/null || true)
[[ -n $family ]] || family=$(hostname -s 2>/dev/null || echo machine)
echo "$family-$(nproc)core"
