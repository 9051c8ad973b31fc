# Sourced by the deploy scripts: podman, runc and debootstrap from Debian if
# missing, and the settings podman needs in these sandboxes (runc, cgroupfs,
# no default ulimits).
if ! command -v podman >/dev/null || ! command -v runc >/dev/null; then
    echo "installing podman and runc (Debian)" >&2
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq podman runc >/dev/null
fi
export CONTAINERS_CONF="${CONTAINERS_CONF:-$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/containers.conf}"
PODMAN_ARGS=(--runtime runc --cgroup-manager=cgroupfs)
