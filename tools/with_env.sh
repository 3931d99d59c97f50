#!/usr/bin/env bash
# Run one command inside the project environment (env.sh).
set -eo pipefail
source "$(dirname "$0")/../env.sh"
exec "$@"
