#!/usr/bin/env bash
# The tests marked slow (kept out of the default `python -m pytest` run by pytest.ini): run them here.
set -euo pipefail
cd "$(dirname "$0")/../.."
exec python -m pytest -m slow -p no:cacheprovider "$@"
