#!/usr/bin/env bash
# snowpipe: install what is missing, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")"
./setup.sh --no-demo
exec .venv/bin/python -m pytest -n "${SNOWPIPE_TEST_WORKERS:-2}" --dist loadgroup "$@"
