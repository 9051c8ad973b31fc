#!/usr/bin/env bash
# Two fresh tokens for the compose file (deploy/secrets/, not committed):
# the client token for irl (IRL_TOKEN), the worker token for irl-worker.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
mkdir -p secrets
chmod 700 secrets
for role in client worker; do
    [ -s "secrets/$role-token" ] || head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' > "secrets/$role-token"
done
chmod 600 secrets/*-token
echo "tokens in $(pwd)/secrets"
