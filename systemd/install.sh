#!/usr/bin/env bash
# Install tiltd on the robot (Debian 12, Ubuntu 24.04): the daemon in a venv under /opt/tiltd
# (PEP 668 forbids `pip install .` into the system Python), the systemd unit, the service
# user, can0's systemd-networkd file, the robot config and the docs page. See
# docs/deployment.md.
#
#   sudo systemd/install.sh                  install or upgrade from this checkout
#   sudo systemd/install.sh --uninstall      remove what the install put in place
#   systemd/install.sh --destdir DIR [--no-venv]
#                                            stage everything under DIR instead of / (for
#                                            tests and image builds); nothing outside DIR is
#                                            touched and no systemctl/sysusers command runs
#
# Options: --destdir DIR (or $DESTDIR), --python PY (the interpreter the venv is made from,
# default python3), --no-venv (files only), --uninstall, -h/--help.
#
# The venv is built beside the installed one (/opt/tiltd.new), checked (`tiltd run --help`),
# then swapped in: a failed upgrade leaves the running version in place. Its scripts are
# written for /opt/tiltd whatever DESTDIR is, so a staged tree works once it is the root.
# Files under /etc (config, network file) that already exist are left alone; the shipped
# version goes beside them as FILE.dist when they differ.
set -euo pipefail
umask 022              # the service user must be able to read the venv and the files

SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DESTDIR="${DESTDIR:-}"
PYTHON="${PYTHON:-python3}"
VENV=/opt/tiltd
MAKE_VENV=1
ACTION=install

usage() { sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; }
die() { echo "install.sh: error: $*" >&2; exit 1; }
usage_error() { echo "install.sh: error: $*" >&2; echo "usage: see install.sh --help" >&2; exit 2; }
say() { echo "install.sh: $*"; }

while [ $# -gt 0 ]; do
    case "$1" in
        --destdir) [ $# -ge 2 ] || usage_error "--destdir needs a directory"
                   DESTDIR="$2"; shift 2 ;;
        --destdir=*) DESTDIR="${1#*=}"; shift ;;
        --python) [ $# -ge 2 ] || usage_error "--python needs an interpreter"
                  PYTHON="$2"; shift 2 ;;
        --python=*) PYTHON="${1#*=}"; shift ;;
        --no-venv) MAKE_VENV=0; shift ;;
        --uninstall) ACTION=uninstall; shift ;;
        -h|--help) usage; exit 0 ;;
        *) usage_error "unknown argument $1" ;;
    esac
done

if [ -n "$DESTDIR" ]; then
    mkdir -p "$DESTDIR"
    DESTDIR="$(cd "$DESTDIR" && pwd)"
    [ "$DESTDIR" != / ] || DESTDIR=""
fi
LIVE=0
[ -n "$DESTDIR" ] || LIVE=1
BOOTED=0                 # systemd runs this machine (sd_booted): systemctl can talk to it
[ "$LIVE" = 1 ] && [ -d /run/systemd/system ] && BOOTED=1
if [ "$LIVE" = 1 ] && [ "$(id -u)" != 0 ]; then
    die "installing onto / needs root (sudo $0), or stage it with --destdir DIR"
fi
[ -f "$SRC/pyproject.toml" ] && [ -d "$SRC/tiltd" ] || die "$SRC is not a tiltd checkout"

# where each shipped file goes (source relative to the checkout, then target path)
UNIT=/usr/lib/systemd/system/tiltd.service
SYSUSERS=/usr/lib/sysusers.d/tiltd.conf
LIMITS=/etc/security/limits.d/90-tiltd-realtime.conf
DOC=/usr/share/doc/tiltd/deployment.md
NETWORK=/etc/systemd/network/80-can0.network
CONFIG=/etc/tiltd/tiltd.toml

put() {     # put SRC-RELATIVE TARGET: install (overwrite) a file the package owns
    install -D -m 0644 "$SRC/$1" "$DESTDIR$2"
    say "installed $2"
}

put_config() {    # put_config SRC-RELATIVE TARGET: an admin's file, never overwritten
    local target="$DESTDIR$2"
    if [ ! -e "$target" ]; then
        install -D -m 0644 "$SRC/$1" "$target"
        say "installed $2"
    elif cmp -s "$SRC/$1" "$target"; then
        say "$2 is up to date"
    else
        install -D -m 0644 "$SRC/$1" "$target.dist"
        say "kept your $2 (the shipped one is $2.dist)"
    fi
}

relocate_venv() {    # relocate_venv BUILT FINAL: scripts and pyvenv.cfg name FINAL, not BUILT
    local built="$1" final="$2" f
    while IFS= read -r -d '' f; do
        if grep -qIF "$built" "$f"; then
            sed -i "s|$built|$final|g" "$f"
        fi
    done < <(find "$built/bin" "$built/pyvenv.cfg" -maxdepth 1 -type f -print0)
    # byte code names its source: compile once, with the final paths
    "$built/bin/python" -m compileall -q -f -j 0 -s "$built" -p "$final" "$built/lib" >/dev/null
}

source_files() {    # the checkout's files, NUL-separated, relative to $SRC
    if git -C "$SRC" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
        # tracked and untracked-but-not-ignored files: no build/, *.egg-info, logs
        git -C "$SRC" ls-files -z --cached --others --exclude-standard |
            while IFS= read -r -d '' f; do [ -f "$SRC/$f" ] && printf '%s\0' "$f"; done
    else
        (cd "$SRC" && find . \( -name .git -o -name build -o -name dist -o -name '*.egg-info' \
            -o -name __pycache__ -o -name logs -o -name site -o -name .venv \) -prune \
            -o -type f -print0)
    fi
}

make_venv() {
    local final="$DESTDIR$VENV" new="$DESTDIR$VENV.new" old="$DESTDIR$VENV.old"
    # pip builds a local directory in place (build/, *.egg-info in the checkout, where files
    # left from an earlier build would go into the wheel): build from a clean copy instead
    WORK="$(mktemp -d)"
    trap 'rm -rf "$WORK"' EXIT
    mkdir "$WORK/src"
    source_files | tar -C "$SRC" --null -T - -cf - | tar -C "$WORK/src" -xf -
    command -v "$PYTHON" >/dev/null || die "no $PYTHON (apt install python3 python3-venv)"
    rm -rf "$new" "$old"
    mkdir -p "$(dirname "$new")"
    if ! "$PYTHON" -m venv "$new"; then
        rm -rf "$new"
        die "could not create a venv with $PYTHON (on Debian and Ubuntu: apt install python3-venv)"
    fi
    say "installing tiltd from $SRC into $VENV (no extras: no simulator, no plotting)"
    # --no-compile: relocate_venv compiles with the final paths
    if ! "$new/bin/python" -m pip install --no-compile --quiet "$WORK/src"; then
        rm -rf "$new"
        die "pip install failed; $VENV is unchanged"
    fi
    if ! "$new/bin/python" -I -m tiltd run --help >/dev/null; then
        rm -rf "$new"
        die "the new venv's tiltd does not start; $VENV is unchanged"
    fi
    relocate_venv "$new" "$VENV"
    if [ -e "$final" ]; then
        mv "$final" "$old"
    fi
    mv "$new" "$final"
    rm -rf "$old"
    say "installed $VENV ($("$final/bin/python" -I -c 'import importlib.metadata as m; print("tiltd", m.version("tiltd"))'))"
}

install_all() {
    put systemd/tiltd.service "$UNIT"
    put systemd/tiltd.sysusers "$SYSUSERS"
    put systemd/90-tiltd-realtime.conf "$LIMITS"
    put docs/deployment.md "$DOC"
    put_config systemd/80-can0.network "$NETWORK"
    put_config systemd/tiltd.toml "$CONFIG"
    if [ "$MAKE_VENV" = 1 ]; then
        make_venv
    else
        say "skipped the venv (--no-venv): $VENV/bin/tiltd must come from elsewhere"
    fi
    if [ "$LIVE" = 1 ]; then
        systemd-sysusers "$SYSUSERS"
        say "service user: $(id tiltd)"
        if [ "$BOOTED" = 1 ]; then
            systemctl daemon-reload
            if systemctl is-active --quiet systemd-networkd; then
                networkctl reload
            fi
        else
            say "systemd is not running here: no daemon-reload (it reads the unit at boot)"
        fi
        cat <<EOF
install.sh: done. Next:
  systemctl enable --now systemd-networkd   # can0 up at 1 Mbit/s ($NETWORK)
  sudoedit $CONFIG            # motors, CPU, record dir
  systemctl enable --now tiltd              # after an upgrade: systemctl restart tiltd
  journalctl -u tiltd -f
EOF
    fi
}

uninstall_all() {
    if [ "$BOOTED" = 1 ]; then
        systemctl disable --now tiltd.service 2>/dev/null || true
    fi
    # the links `systemctl enable` made (also in a staged tree)
    rm -f "$DESTDIR/etc/systemd/system/multi-user.target.wants/tiltd.service" \
          "$DESTDIR/etc/systemd/system/sys-subsystem-net-devices-can0.device.wants/tiltd.service"
    rm -f "$DESTDIR$UNIT" "$DESTDIR$SYSUSERS" "$DESTDIR$LIMITS"
    rm -rf "$DESTDIR$(dirname "$DOC")" "$DESTDIR$VENV" "$DESTDIR$VENV.new" "$DESTDIR$VENV.old"
    say "removed $UNIT $SYSUSERS $LIMITS $(dirname "$DOC") $VENV"
    if [ "$BOOTED" = 1 ]; then
        systemctl daemon-reload
    fi
    say "kept $CONFIG, $NETWORK, /var/lib/tiltd, /var/log/tiltd and the user tiltd" \
        "(remove them by hand if you want them gone)"
}

case "$ACTION" in
    install) install_all ;;
    uninstall) uninstall_all ;;
esac
