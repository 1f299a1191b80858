#!/usr/bin/env bash
# Create (once) the repository's virtual environment and install trajpool with its extras (test, sim,
# and dev: the linter and type checker scripts/test.sh runs).
# torch==2.13.0 goes first: a looser requirement would pull a multi-GB CUDA build.
# Re-running does nothing when pyproject.toml and this script have not changed since the last install.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
stamp="$venv/.trajpool-installed"
want="$(cat "$root/pyproject.toml" "$root/scripts/setup.sh" | sha256sum | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$venv/bin/trajpool" ]; then
  exit 0
fi
echo "setting up $venv (one time)" >&2
[ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
"$venv/bin/python" -m pip install -q "torch==2.13.0"
"$venv/bin/python" -m pip install -q -e "$root[test,sim,dev]"
# the fused LSTM kernel of CPU training (models/lstm_fused.cpp), built once here rather than in the
# first training run; without a compiler training falls back to the Python recurrence
"$venv/bin/python" -c "from trajpool.models.lstm import fused_kernel; fused_kernel()" >/dev/null 2>&1 || true
echo "$want" > "$stamp"
