#!/usr/bin/env bash
# The main job end to end on the built-in (simulated) data. Extra arguments go to `trajpool demo`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
cd "$root"
exec "$root/.venv/bin/trajpool" demo "$@"
