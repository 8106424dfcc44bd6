#!/bin/bash
# The fresh-Debian trial of docs/setup.md ("A fresh Debian 12, tried"): a minimal Debian 12 root file
# system from Debian's own debootstrap, a clone of this checkout in it, and `make run` timed inside
# a chroot with an empty environment, as a new user on a freshly provisioned machine meets it.
# Not part of the tests (it takes ~30 minutes of both cores and ~8 GB of disk).
#
#   sudo bash scripts/try_fresh_debian.sh [DIR]     # DIR: where the root file system goes
#
# Rust: the set-up's check stops without Rust 1.95 and prints the rustup commands. rustup is not on
# a package registry, so this script puts in a rustup-less copy of the toolchain this machine runs
# (`rustc --print sysroot`), as the check asks; set FRESH_DEBIAN_NO_RUST=1 to see the check stop.
# CA: where downloads pass a TLS-intercepting proxy, FRESH_DEBIAN_CA=FILE is handed to pip and cargo
# inside (PIP_CERT, CARGO_HTTP_CAINFO); on the open internet leave it unset.
set -euo pipefail

ROOT=${1:-/var/tmp/fomo-fresh-debian}
MIRROR=http://deb.debian.org/debian
repo=$(cd "$(dirname "$0")/.." && pwd)
[ "$(id -u)" -eq 0 ] || { echo "run as root (debootstrap and chroot need it)" >&2; exit 1; }
command -v debootstrap >/dev/null || { apt-get update -q && apt-get install -y -q debootstrap; }

mounted=()
cleanup() { for m in "${mounted[@]}"; do umount -R "$m" 2>/dev/null || true; done; }
trap cleanup EXIT

[ -e "$ROOT" ] && { echo "$ROOT exists: remove it first (a trial starts from nothing)" >&2; exit 1; }
debootstrap --variant=minbase bookworm "$ROOT" "$MIRROR"
git clone -q "$repo" "$ROOT/root/fomo-eval"
cp /etc/resolv.conf "$ROOT/etc/resolv.conf"

env_inside=(HOME=/root TERM=dumb PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin)
if [ -n "${FRESH_DEBIAN_CA:-}" ]; then
  cp "$FRESH_DEBIAN_CA" "$ROOT/root/proxy-ca.crt"
  for v in PIP_CERT SSL_CERT_FILE CURL_CA_BUNDLE CARGO_HTTP_CAINFO; do env_inside+=("$v=/root/proxy-ca.crt"); done
fi
if [ -z "${FRESH_DEBIAN_NO_RUST:-}" ]; then
  sysroot=$(rustc --print sysroot)
  mkdir -p "$ROOT/opt/rust" "$ROOT/usr/local/bin"
  cp -a "$sysroot/." "$ROOT/opt/rust/"
  for b in rustc cargo rustdoc; do ln -sf "/opt/rust/bin/$b" "$ROOT/usr/local/bin/$b"; done
fi

for m in proc sys dev; do
  if [ "$m" = proc ]; then mount -t proc proc "$ROOT/proc"; else mount --rbind "/$m" "$ROOT/$m"; fi
  mounted+=("$ROOT/$m")
done

# A minimal Debian has no make (the README says so): install it as a user would, then time make run.
chroot "$ROOT" /usr/bin/env -i "${env_inside[@]}" /bin/bash -c '
  set -e
  apt-get update -q && apt-get install -y -q make
  cd /root/fomo-eval
  start=$(date +%s)
  make run
  echo "[fresh-debian] make run passed in $(( $(date +%s) - start )) s"
'
