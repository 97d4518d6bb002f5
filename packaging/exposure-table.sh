#!/bin/sh
# Measures what each hardening directive of systemd/compassd.service is worth
# in `systemd-analyze security --offline=yes` exposure: the unit as shipped,
# then the unit with one directive (or group) removed, and a few alternatives
# that were considered and rejected. Prints one Markdown table row per case;
# docs/install.md holds the result. Needs systemd-analyze (systemd >= 250).
set -eu
unit="${1:-$(dirname "$0")/../systemd/compassd.service}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

# Exposure as systemd computes it internally (0..100, shown divided by ten):
# the smallest --threshold that the unit passes.
exposure() {
    t=0
    while [ "$t" -le 100 ]; do
        if systemd-analyze security --offline=yes --threshold="$t" "$1" >/dev/null 2>&1; then
            echo "$t"
            return
        fi
        t=$((t + 1))
    done
    echo "?"
}

fmt() { echo "$1" | awk '{ printf "%.1f", $1 / 10 }'; }

# The checks a unit fails, with systemd's own per-check exposure column.
failing() {
    systemd-analyze security --offline=yes "$1" 2>/dev/null |
        awk '/^✗/ { name = $2; value = $NF; print name " " value }' | sort
}

# Signed difference of two internal exposures, formatted.
delta() {
    d=$(($1 - $2))
    if [ "$d" -ge 0 ]; then sign="+"; else sign="-"; d=$((-d)); fi
    echo "$sign$(fmt "$d")"
}

# The checks whose result differs from the unit as shipped, with the exposure
# systemd gives each: "worse" for checks that fail now or fail by more,
# "better" for checks that failed as shipped and pass now or fail by less.
changed() {
    failing "$1" > "$work/now"
    awk '
        FNR == NR { base[$1] = $2; next }
        { now[$1] = $2 }
        END {
            for (k in now)
                if (!(k in base)) print "worse " k " " now[k]
                else if (now[k] > base[k]) print "worse " k " " base[k] "->" now[k]
            for (k in base)
                if (!(k in now)) print "better " k " (was " base[k] ")"
                else if (now[k] < base[k]) print "better " k " " base[k] "->" now[k]
        }' "$work/base" "$work/now" | sort | sed 's/|/\\|/g' > "$work/changes"
    worse="$(sed -n 's/^worse //p' "$work/changes" | paste -sd, - | sed 's/,/, /g')"
    better="$(sed -n 's/^better //p' "$work/changes" | paste -sd, - | sed 's/,/, /g')"
    [ -n "$worse" ] && printf 'worse: %s' "$worse"
    [ -n "$worse" ] && [ -n "$better" ] && printf '; '
    [ -n "$better" ] && printf 'better: %s' "$better"
    true
}

base="$(exposure "$unit")"
failing "$unit" > "$work/base"
echo "| change | overall exposure | difference | checks that change (exposure systemd gives each) |"
echo "|---|---|---|---|"
echo "| as shipped | $(fmt "$base") | - | - |"

# without KEY...: drop every line that sets one of the keys.
without() {
    label="$1"; shift
    pattern="$(printf '%s\n' "$@" | sed 's/.*/^&=/' | paste -sd'|' -)"
    grep -Ev "$pattern" "$unit" > "$work/compassd.service"
    e="$(exposure "$work/compassd.service")"
    echo "| without $label | $(fmt "$e") | $(delta "$e" "$base") | $(changed "$work/compassd.service") |"
}

# with LABEL LINE...: append lines to [Service] (the last section before [Install]).
with() {
    label="$1"; shift
    awk -v extra="$(printf '%s\n' "$@")" '
        /^\[Install\]/ { print extra; print ""; }
        { print }' "$unit" > "$work/compassd.service"
    e="$(exposure "$work/compassd.service")"
    echo "| $label | $(fmt "$e") | $(delta "$e" "$base") | $(changed "$work/compassd.service") |"
}

for key in User DevicePolicy ProtectSystem ProtectHome PrivateTmp PrivateMounts \
           ProtectProc ProcSubset ProtectKernelTunables ProtectKernelModules \
           ProtectKernelLogs ProtectControlGroups ProtectClock ProtectHostname \
           NoNewPrivileges CapabilityBoundingSet RestrictSUIDSGID KeyringMode RemoveIPC \
           LockPersonality MemoryDenyWriteExecute RestrictNamespaces RestrictRealtime \
           SystemCallArchitectures RestrictAddressFamilies UMask NotifyAccess \
           SupplementaryGroups; do
    without "$key" "$key"
done
without "DevicePolicy + DeviceAllow" DevicePolicy DeviceAllow
without "SystemCallFilter" SystemCallFilter SystemCallErrorNumber
without "IPAddressDeny + IPAddressAllow" IPAddressDeny IPAddressAllow

with "IPAddressAllow=localhost only (no LAN clients)" "IPAddressDeny=any" "IPAddressAllow=" "IPAddressAllow=localhost"
with "RestrictAddressFamilies=AF_UNIX only (no NMEA over IP)" "RestrictAddressFamilies=" "RestrictAddressFamilies=AF_UNIX" "IPAddressAllow=" "IPAddressAllow=localhost"
with "UMask=0077" "UMask=0077"
with "PrivateUsers=yes (rejected)" "PrivateUsers=yes"
with "PrivateDevices=yes (rejected)" "PrivateDevices=yes"
with "PrivateNetwork=yes (rejected)" "PrivateNetwork=yes"
