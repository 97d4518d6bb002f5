#!/bin/sh
# Checks udev rules files for errors without touching the host.
#   packaging/check-udev-rules.sh [RULES...]     (default: udev/60-compassd.rules)
# With `udevadm verify` (systemd >= 254) that is all it runs. Older udevadm
# (Debian 12 and Raspberry Pi OS bookworm ship 252) has no verify; then, as
# root, the rules are loaded by `udevadm test` inside a private mount namespace
# with tmpfs over /dev and /run - `udevadm test` really applies permissions
# and writes /run/udev, so it must not run on the host - and any complaint of
# the rule parser fails the check. Set UDEVADM to use another udevadm binary.
# The groups the rules name must exist, or the parser reports "Unknown group":
# groups that systemd/compassd.sysusers would create and the host lacks are
# added, inside the namespace only, to a copy of /etc/group.
set -eu
here="$(cd "$(dirname "$0")" && pwd)"
udevadm="${UDEVADM:-udevadm}"
[ "$#" -gt 0 ] || set -- "$here/../udev/60-compassd.rules"

if ! command -v "$udevadm" >/dev/null 2>&1; then
    echo "check-udev-rules: no udevadm found (set UDEVADM=...)" >&2
    exit 2
fi

if "$udevadm" verify --help >/dev/null 2>&1; then
    exec "$udevadm" verify "$@"
fi

if [ "$(id -u)" -ne 0 ]; then
    echo "check-udev-rules: udevadm $("$udevadm" --version) has no 'verify'; the fallback needs root" >&2
    exit 2
fi

device="$(ls -d /sys/class/tty/* | head -n 1)"
groups="$(mktemp)"
trap 'rm -f "$groups"' EXIT
cp /etc/group "$groups"
gid=60900
for g in $(awk '$1 == "g" || $1 == "u" { print $2 }' "$here/../systemd/compassd.sysusers"); do
    if ! grep -q "^$g:" "$groups"; then
        echo "$g:x:$gid:" >> "$groups"
        gid=$((gid + 1))
    fi
done
status=0
for rules in "$@"; do
    name="$(basename "$rules")"
    # shellcheck disable=SC2016
    out="$(unshare --mount --propagation private sh -c '
        mount --bind "$4" /etc/group &&
        mount -t tmpfs tmpfs /run && mount -t tmpfs tmpfs /dev &&
        mkdir -p /run/udev/rules.d && cp "$1" /run/udev/rules.d/ &&
        "$2" test --action=add "$3" 2>&1' check "$rules" "$udevadm" "$device" "$groups")"
    complaints="$(printf '%s\n' "$out" | grep "^/run/udev/rules.d/$name:[0-9]" || true)"
    if ! printf '%s\n' "$out" | grep -q "Reading rules file: /run/udev/rules.d/$name"; then
        echo "$rules: udevadm did not read it" >&2
        status=1
    elif [ -n "$complaints" ]; then
        printf '%s\n' "$complaints" | sed "s|^/run/udev/rules.d/$name|$rules|" >&2
        status=1
    else
        echo "$rules: no complaints from udevadm $("$udevadm" --version) test"
    fi
done
exit "$status"
