#!/usr/bin/env bash
# Check docker/runtime-packages.txt without a Docker engine: make a clean Debian 12 root with
# debootstrap, install only those packages in it, copy in the installed binaries, and start
# quadcloud-server there as an unprivileged user until /livez answers. Needs root and Debian's
# archive; takes a few minutes, so it is run by hand, not in CI:
#   sudo scripts/check-runtime-root.sh [BUILD_DIR]      (default: build)
set -euo pipefail
cd "$(dirname "$0")/.."
build_dir=${1:-build}
[ "$(id -u)" -eq 0 ] || { echo "check-runtime-root: needs root (debootstrap, chroot)" >&2; exit 2; }
command -v debootstrap >/dev/null || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null
work=$(mktemp -d /tmp/quadcloud-root.XXXXXX)
root="$work/root"
cleanup() {
  [ -n "${server_pid:-}" ] && kill "$server_pid" 2>/dev/null || true
  umount "$root/proc" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT
echo "check-runtime-root: debootstrap bookworm (minbase) into $root"
debootstrap --variant=minbase bookworm "$root" http://deb.debian.org/debian >"$work/debootstrap.log" 2>&1 \
  || { tail -20 "$work/debootstrap.log"; exit 1; }
mount -t proc proc "$root/proc"
packages=$(grep -v '^#' docker/runtime-packages.txt | xargs)
echo "check-runtime-root: apt-get install $packages"
chroot "$root" sh -c "apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $packages" \
  >"$work/apt.log" 2>&1 || { tail -20 "$work/apt.log"; exit 1; }
cmake --install "$build_dir" --prefix "$root/opt/quadcloud" >/dev/null
chroot "$root" useradd --system --uid 10001 --user-group --home-dir /data quadcloud
mkdir -p "$root/data" && chroot "$root" chown quadcloud:quadcloud /data
chroot --userspec=quadcloud:quadcloud "$root" /opt/quadcloud/bin/quadcloud version
chroot --userspec=quadcloud:quadcloud "$root" /opt/quadcloud/bin/quadcloud-server \
  --listen 127.0.0.1:0 --data-dir /data >"$work/server.log" 2>&1 &
server_pid=$!
for _ in $(seq 1 100); do
  url=$(grep -o 'http://127.0.0.1:[0-9]*' "$work/server.log" | head -1 || true)
  [ -n "$url" ] && break
  sleep 0.1
done
[ -n "$url" ] || { cat "$work/server.log"; echo "check-runtime-root: the server did not start" >&2; exit 1; }
chroot "$root" curl -fsS "$url/livez"
echo
# The engine too (CHOLMOD, OpenBLAS): mesh a small generated sphere with the installed CLI.
"$build_dir/bench/gen_cloud" sphere 5000 "$root/data/sphere.ply" >/dev/null
chmod a+r "$root/data/sphere.ply"
chroot --userspec=quadcloud:quadcloud "$root" /opt/quadcloud/bin/quadcloud mesh /data/sphere.ply \
  -o /data/sphere-quads.obj --faces 500 --diagnostics /data/diag.json
grep -q '"euler": *2' "$root/data/diag.json" \
  || { echo "check-runtime-root: the sphere's mesh is not a sphere" >&2; exit 1; }
echo "check-runtime-root: ok: quadcloud-server runs in a clean Debian 12 root with only docker/runtime-packages.txt ($url/livez answered)"
