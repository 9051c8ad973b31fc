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
# The directory keeps them private on the host; the files themselves are
# readable, because compose mounts each one into its container as it is and
# irl runs there as uid 10001, not as their owner.
chmod 644 secrets/*-token
echo "tokens in $(pwd)/secrets"
