#!/usr/bin/env bash
# The test suite: sets up the environment if needed, then the linter (ruff) and the type checker (mypy,
# configured in pyproject.toml), then pytest; any of them failing fails the script. Extra arguments go
# to pytest.
# The report test renders the HTML in a real headless browser: Debian's chromium is installed once
# when it is missing and we may (root with apt-get); without it that one test is skipped, loudly.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
if [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing Debian's chromium for the report test (one time)" >&2
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } >/dev/null 2>&1 \
    || echo "warning: could not install chromium; the browser test will be skipped" >&2
fi
cd "$root"
echo "ruff check src tests benchmarks scripts" >&2
"$root/.venv/bin/python" -m ruff check src tests benchmarks scripts
echo "mypy (src/trajpool)" >&2
"$root/.venv/bin/python" -m mypy
exec "$root/.venv/bin/python" -m pytest -q "$@"
