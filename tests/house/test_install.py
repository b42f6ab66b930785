"""The robot install (systemd/install.sh) into a temporary root, checked with systemd's tools.

``install.sh --destdir ROOT`` puts the unit, the sysusers file, the pam_limits file, the
networkd file for can0, the robot config, the docs page and the venv under ROOT. The tests
check the staged tree as systemd would see it as its root: ``systemd-analyze verify --root``
on the installed unit (ROOT gets a copy of this machine's own unit directory, as a real root
has, so the unit's dependencies resolve), ``systemd-sysusers --root`` on the installed
sysusers file, the network file's keys against this systemd-networkd. One test builds the
venv for real (pip from this checkout, no extras) and checks it has no MuJoCo and no
matplotlib and that its ``tiltd run --help`` works, also from /opt/tiltd itself. The robot's
own path (no ``--destdir``, as root) runs in a private mount namespace whose /etc, /usr and
/opt are overlays, so this machine stays as it was.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "systemd" / "install.sh"
SYSTEM_UNITS = Path("/usr/lib/systemd/system")
NETWORKD = next((p for p in (Path("/usr/lib/systemd/systemd-networkd"),
                             Path("/lib/systemd/systemd-networkd")) if p.exists()), None)

needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                   reason="systemd-analyze is not installed (package systemd)")

INSTALLED = (
    "usr/lib/systemd/system/tiltd.service",
    "usr/lib/sysusers.d/tiltd.conf",
    "etc/security/limits.d/90-tiltd-realtime.conf",
    "usr/share/doc/tiltd/deployment.md",
    "etc/systemd/network/80-can0.network",
    "etc/tiltd/tiltd.toml",
)


HOST_PATHS = tuple(Path(p) for p in ("/usr/lib/systemd/system/tiltd.service",
                                      "/usr/lib/sysusers.d/tiltd.conf",
                                      "/etc/tiltd/tiltd.toml", "/opt/tiltd"))


def run_install(*args: str, timeout: float = 60,
                umask: int = 0o022) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "DESTDIR"}
    return subprocess.run(["bash", str(INSTALL), *args], capture_output=True, text=True,
                          check=False, timeout=timeout, env=env,
                          preexec_fn=lambda: os.umask(umask))


def unit_settings(path: Path) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith(("#", ";")):
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def ini_keys(path: Path) -> list[tuple[str, str, str]]:
    """(section, key, value) for every setting of a systemd-style file."""
    out, section = [], ""
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
        else:
            key, _, value = line.partition("=")
            out.append((section, key.strip(), value.strip()))
    return out


def give_system_units(root: Path) -> None:
    """The staged root gets this machine's systemd units (sysinit.target, ...), as a real
    root has; the installed tiltd.service stays the one the install put there."""
    target = root / "usr/lib/systemd/system"
    ours = (target / "tiltd.service").read_bytes()
    shutil.copytree(SYSTEM_UNITS, target, symlinks=True, dirs_exist_ok=True)
    (target / "tiltd.service").write_bytes(ours)


def verify(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["systemd-analyze", "verify", f"--root={root}", "tiltd.service"],
                          capture_output=True, text=True, check=False, timeout=60)


def _overlays(upper: Path, dirs: tuple[str, ...]) -> str:
    script = "".join(
        f"mkdir -p {upper}/{d}/up {upper}/{d}/work\n"
        f"mount -t overlay overlay -o lowerdir=/{d},upperdir={upper}/{d}/up,"
        f"workdir={upper}/{d}/work /{d}\n" for d in dirs)
    return script + "if [ -d /run/systemd ]; then mount -t tmpfs tmpfs /run/systemd; fi\n"


def private_root_refused(upper: Path) -> str:
    """Why this machine allows no private mount namespace with overlays ("" if it does)."""
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return "the install onto / needs root and unshare (util-linux)"
    if upper.resolve().parts[1] in ("etc", "usr", "opt"):
        return f"the overlays' upper directory {upper} lies inside what they cover"
    probe = subprocess.run(["unshare", "--mount", "--propagation", "private", "bash", "-euc",
                            _overlays(upper, ("opt",))], capture_output=True, text=True,
                           check=False, timeout=60)
    shutil.rmtree(upper, ignore_errors=True)
    if probe.returncode != 0:
        return f"no private mount namespace with overlays here: {probe.stderr.strip()}"
    return ""


def in_private_root(upper: Path, script: str, timeout: float = 120,
                    dirs: tuple[str, ...] = ("etc", "usr", "opt")
                    ) -> subprocess.CompletedProcess[str]:
    """Run ``script`` (bash) in a private mount namespace where ``/etc``, ``/usr`` and
    ``/opt`` are overlays whose writes land in ``upper`` (which must lie outside them), and
    ``/run/systemd`` is empty (no systemctl reaches this machine's service manager): the
    install onto / as root, without touching this machine."""
    env = {k: v for k, v in os.environ.items() if k != "DESTDIR"}
    return subprocess.run(["unshare", "--mount", "--propagation", "private", "bash", "-euc",
                           _overlays(upper, dirs) + script], capture_output=True, text=True,
                          check=False, timeout=timeout, env=env)


def fake_tiltd(root: Path) -> None:
    exe = root / "opt/tiltd/bin/tiltd"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\nexit 0\n")
    exe.chmod(0o755)


def test_install_puts_every_file_in_place_and_the_unit_names_them(tmp_path: Path) -> None:
    res = run_install("--destdir", str(tmp_path), "--no-venv", umask=0o077)
    assert res.returncode == 0, res.stderr
    for rel in INSTALLED:
        assert (tmp_path / rel).is_file(), rel
        assert (tmp_path / rel).stat().st_mode & 0o777 == 0o644, rel
        for parent in (tmp_path / rel).relative_to(tmp_path).parents:
            if parent != Path("."):
                assert (tmp_path / parent).stat().st_mode & 0o777 == 0o755, parent
    assert not (tmp_path / "opt/tiltd").exists()            # --no-venv
    u = unit_settings(tmp_path / "usr/lib/systemd/system/tiltd.service")
    doc = u["Documentation"][0]
    assert doc.startswith("file:/") and (tmp_path / doc.removeprefix("file:/")).is_file(), doc
    config = u["ExecStart"][0].split("--config", 1)[1].split()[0]
    assert (tmp_path / config.lstrip("/")).is_file(), config
    assert u["ExecStart"][0].split()[0] == "/opt/tiltd/bin/tiltd"
    # nothing outside the staged root: no systemctl, no sysusers on this machine
    assert "systemctl" not in res.stdout and not (tmp_path / "etc/passwd").exists()


@needs_analyze
def test_systemd_analyze_verify_passes_on_the_installed_unit(tmp_path: Path) -> None:
    assert run_install("--destdir", str(tmp_path), "--no-venv").returncode == 0
    give_system_units(tmp_path)
    out = verify(tmp_path)                                  # ExecStart's binary is missing
    assert out.returncode != 0 and "/opt/tiltd/bin/tiltd" in out.stderr, out.stderr
    fake_tiltd(tmp_path)
    out = verify(tmp_path)
    assert out.returncode == 0, out.stderr
    assert "tiltd.service" not in out.stderr, out.stderr    # no warning about our unit


def test_enabling_the_installed_unit_ties_it_to_boot_and_to_can0(tmp_path: Path) -> None:
    if shutil.which("systemctl") is None:
        pytest.skip("systemctl is not installed (package systemd)")
    assert run_install("--destdir", str(tmp_path), "--no-venv").returncode == 0
    res = subprocess.run(["systemctl", f"--root={tmp_path}", "enable", "tiltd.service"],
                         capture_output=True, text=True, check=False, timeout=60)
    assert res.returncode == 0, res.stderr
    wants = tmp_path / "etc/systemd/system"
    for target in ("multi-user.target", "sys-subsystem-net-devices-can0.device"):
        link = wants / f"{target}.wants" / "tiltd.service"
        assert link.is_symlink(), target
        assert os.readlink(link) == "/usr/lib/systemd/system/tiltd.service"


def test_sysusers_creates_the_service_user_in_the_realtime_group(tmp_path: Path) -> None:
    if shutil.which("systemd-sysusers") is None:
        pytest.skip("systemd-sysusers is not installed (package systemd)")
    assert run_install("--destdir", str(tmp_path), "--no-venv").returncode == 0
    (tmp_path / "etc").mkdir(exist_ok=True)
    res = subprocess.run(["systemd-sysusers", f"--root={tmp_path}"], capture_output=True,
                         text=True, check=False, timeout=60)
    assert res.returncode == 0, res.stderr
    users = {line.split(":")[0]: line.split(":") for line in
             (tmp_path / "etc/passwd").read_text().splitlines()}
    groups = {line.split(":")[0]: line.split(":") for line in
              (tmp_path / "etc/group").read_text().splitlines()}
    tiltd = users["tiltd"]
    assert tiltd[5] == "/var/lib/tiltd" and tiltd[6].endswith("nologin")
    assert groups["tiltd"][2] == tiltd[3]                   # primary group tiltd
    assert "tiltd" in groups["realtime"][3].split(",")
    limits = (tmp_path / "etc/security/limits.d/90-tiltd-realtime.conf").read_text()
    rules = [line.split() for line in limits.splitlines() if line.startswith("@")]
    assert ["@realtime", "-", "rtprio", "90"] in rules
    assert ["@realtime", "-", "memlock", "unlimited"] in rules


def test_can0_network_file_uses_keys_this_systemd_networkd_knows(tmp_path: Path) -> None:
    if NETWORKD is None or shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-networkd or systemd-analyze is not installed (package systemd)")
    assert run_install("--destdir", str(tmp_path), "--no-venv").returncode == 0
    settings = ini_keys(tmp_path / "etc/systemd/network/80-can0.network")
    known = NETWORKD.read_bytes()          # networkd's key table holds b"CAN.BitRate\0" ...
    for section, key, _ in settings:
        assert f"{section}.{key}".encode() + b"\0" in known, f"[{section}] {key}"
    values = {(s, k): v for s, k, v in settings}
    assert values[("Match", "Name")] == "can0"
    robot = tomllib.loads((tmp_path / "etc/tiltd/tiltd.toml").read_text())
    assert int(values[("CAN", "BitRate")]) == robot["can"]["bitrate"] == 1_000_000
    span = subprocess.run(["systemd-analyze", "timespan", values[("CAN", "RestartSec")]],
                          capture_output=True, text=True, check=False, timeout=30)
    assert span.returncode == 0 and "μs: 100000" in span.stdout, span.stdout + span.stderr
    # a typo'd key would not be in the table
    assert b"CAN.Bitrate\0" not in known


def test_install_keeps_an_edited_config_and_uninstall_keeps_the_admins_files(
        tmp_path: Path) -> None:
    assert run_install("--destdir", str(tmp_path), "--no-venv").returncode == 0
    config = tmp_path / "etc/tiltd/tiltd.toml"
    config.write_text(config.read_text() + "\n# edited on the robot\n")
    edited = config.read_text()
    fake_tiltd(tmp_path)
    res = run_install("--destdir", str(tmp_path), "--no-venv")
    assert res.returncode == 0, res.stderr
    assert config.read_text() == edited
    assert (tmp_path / "etc/tiltd/tiltd.toml.dist").read_text() == \
        (ROOT / "systemd/tiltd.toml").read_text()
    assert "kept your /etc/tiltd/tiltd.toml" in res.stdout
    enabled = tmp_path / "etc/systemd/system/multi-user.target.wants/tiltd.service"
    if shutil.which("systemctl") is not None:
        subprocess.run(["systemctl", f"--root={tmp_path}", "enable", "tiltd.service"],
                       capture_output=True, check=True, timeout=60)
        assert enabled.is_symlink()
    res = run_install("--destdir", str(tmp_path), "--uninstall")
    assert res.returncode == 0, res.stderr
    assert not enabled.is_symlink()
    for rel in ("usr/lib/systemd/system/tiltd.service", "usr/lib/sysusers.d/tiltd.conf",
                "etc/security/limits.d/90-tiltd-realtime.conf", "usr/share/doc/tiltd",
                "opt/tiltd"):
        assert not (tmp_path / rel).exists(), rel
    assert config.read_text() == edited
    assert (tmp_path / "etc/systemd/network/80-can0.network").is_file()


def test_install_onto_the_root_creates_the_user_and_uninstall_removes_the_files(
        tmp_path: Path) -> None:
    """The robot's path (no --destdir, as root): sysusers runs on the real /etc, systemctl
    only where systemd runs (not here), uninstall removes what install put in place."""
    script = f"""
bash {INSTALL} --no-venv
id tiltd
getent group realtime
test -f /usr/lib/systemd/system/tiltd.service
test -f /etc/tiltd/tiltd.toml
bash {INSTALL} --uninstall
test ! -e /usr/lib/systemd/system/tiltd.service
test ! -e /usr/lib/sysusers.d/tiltd.conf
test -f /etc/tiltd/tiltd.toml
echo all-checked
"""
    refused = private_root_refused(tmp_path / "upper")
    if refused:
        pytest.skip(refused)
    host_before = {p: p.exists() for p in HOST_PATHS}
    res = in_private_root(tmp_path / "upper", script)
    assert res.returncode == 0 and res.stdout.rstrip().endswith("all-checked"), \
        res.stdout + res.stderr
    assert "uid=" in res.stdout and "groups=" in res.stdout
    user = next(line for line in res.stdout.splitlines() if line.startswith("uid="))
    assert "(tiltd)" in user and "(realtime)" in user.split("groups=")[1]
    assert "no daemon-reload" in res.stdout           # /run/systemd hidden: not booted
    # what it wrote landed in the overlays, and this machine is as it was
    assert (tmp_path / "upper/etc/up/tiltd/tiltd.toml").is_file()
    assert "tiltd:" in (tmp_path / "upper/etc/up/passwd").read_text()
    assert {p: p.exists() for p in HOST_PATHS} == host_before


def test_installer_refuses_bad_arguments(tmp_path: Path) -> None:
    res = run_install("--destdir")
    assert res.returncode == 2 and "--destdir needs a directory" in res.stderr
    res = run_install("--frobnicate", "--destdir", str(tmp_path))
    assert res.returncode == 2 and "unknown argument --frobnicate" in res.stderr
    assert not any(tmp_path.iterdir())
    res = run_install("--help")
    assert res.returncode == 0 and "--destdir DIR" in res.stdout


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_install_builds_the_robot_venv_without_simulator_or_plotting(tmp_path: Path) -> None:
    """The real install path: a venv from this Python, ``pip install`` of this checkout with
    no extras, relocated to /opt/tiltd; then the staged unit verifies with its real
    ExecStart binary."""
    # root's umask may be 077 (hardened sudo): the service user must still read the venv
    res = run_install("--destdir", str(tmp_path), "--python", sys.executable, timeout=840,
                      umask=0o077)
    assert res.returncode == 0, res.stdout + res.stderr
    venv = tmp_path / "opt/tiltd"
    python = venv / "bin/python"
    package = next((venv / "lib").glob("python3*/site-packages/tiltd"))
    for path in (venv, venv / "bin", package, package / "runtime"):
        assert path.stat().st_mode & 0o777 == 0o755, path
    assert (package / "runtime/daemon.py").stat().st_mode & 0o777 == 0o644
    assert (venv / "bin/tiltd").stat().st_mode & 0o777 == 0o755
    assert (venv / "bin/tiltd").read_text().splitlines()[0] == "#!/opt/tiltd/bin/python"
    assert not (tmp_path / "opt/tiltd.new").exists()
    listing = subprocess.run([str(python), "-m", "pip", "list", "--format=freeze"],
                             capture_output=True, text=True, check=True, timeout=120).stdout
    names = {line.split("==")[0].lower() for line in listing.splitlines()}
    assert "tiltd" in names and "python-can" in names
    assert not names & {"mujoco", "matplotlib"}, names
    helped = subprocess.run([str(python), "-m", "tiltd", "run", "--help"], capture_output=True,
                            text=True, check=False, timeout=120, cwd=tmp_path)
    assert helped.returncode == 0 and "usage: tiltd run" in helped.stdout, helped.stderr
    # the venv runs from its own site-packages, not from this checkout
    where = subprocess.run([str(python), "-c", "import tiltd; print(tiltd.__file__)"],
                           capture_output=True, text=True, check=True, timeout=60,
                           cwd=tmp_path).stdout
    assert where.startswith(str(venv / "lib")), where
    if shutil.which("systemd-analyze") is not None:
        give_system_units(tmp_path)
        out = verify(tmp_path)
        assert out.returncode == 0, out.stderr
    # at its final path (the staged venv mounted on /opt/tiltd in a private namespace), the
    # unit's ExecStart runs through its own shebang and imports from /opt/tiltd
    if not private_root_refused(tmp_path / "upper"):
        res = in_private_root(tmp_path / "upper", f"""
mkdir -p /opt/tiltd
mount --bind {venv} /opt/tiltd
/opt/tiltd/bin/tiltd run --help | head -1
cd / && /opt/tiltd/bin/python -c 'import tiltd; print(tiltd.__file__)'
""", dirs=("opt",))
        assert res.returncode == 0, res.stderr
        assert res.stdout.splitlines()[0].startswith("usage: tiltd run"), res.stdout
        assert res.stdout.splitlines()[1].startswith("/opt/tiltd/lib/python3"), res.stdout
