#!/usr/bin/env bash
# Run the compose topology as plain processes on 127.0.0.1 (see compose/launch_local.py --help).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
py="${PYTHON:-$here/../.venv/bin/python}"
[ -x "$py" ] || py=python3
exec "$py" "$here/launch_local.py" "$@"
