"""What compiling the motor package with mypyc would do to the tick's exchange (a measurement
for a build decision; tiltd itself is pure Python).

Copies this checkout's ``tiltd/`` to a temporary directory, makes the copy's frozen records
(``MotorCommand``, ``Frame``, ``MotorReply``, ``MotorState``) plain frozen dataclasses (their
pure-Python constructors store each field through its slot descriptor, which mypyc's native
classes do not have), compiles ``tiltd.motor`` (bus, state, mit, codec) with mypyc, and runs
the same work under the pure and the compiled package, alternately:

- a probe: ``--n`` exchanges of two emulated motors on the lockstep link ``tiltd demo
  --lockstep`` runs on, with a seeded sequence of commands (inside and beyond the torque
  bound, non-finite ones refused); the core's thread CPU of each exchange (the firmware's in
  the clock's hook subtracted, as ``tick_cpu_parts_us.exchange``) and a digest of every frame
  sent and every state returned, so the two builds can be compared bit for bit;
- ``tiltd demo --lockstep --json``: ``tick_cpu_us`` per phase and ``tick_cpu_parts_us``, and
  whether the pick and its torques are the same.

Needs a C compiler and mypy (``pip install mypy``); prints figures only.

    python bench/bench_compiled.py [--n 20000] [--rounds 2] [--no-demo] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MODULES = ["tiltd/motor/bus.py", "tiltd/motor/state.py", "tiltd/motor/mit.py",
           "tiltd/motor/codec/layout.py", "tiltd/motor/codec/mit.py",
           "tiltd/motor/codec/nc.py", "tiltd/motor/codec/types.py"]

PROBE = r"""
import asyncio, hashlib, math, random, statistics, sys, time
from tiltd.motor.bus import MotorBus
from tiltd.motor.clock import VirtualClock
from tiltd.motor.codec import MotorCommand
from tiltd.motor.profiles import load_profile
from tiltd.motor.state import MotorSpec
from tiltd.runtime.budget import CpuExcluder
from tiltd_sim.deploy import LockstepLink
from tiltd_sim.firmware import EmulatedMotors
from tiltd_sim.loads import InertiaLoad
import tiltd.motor.state as st

async def main(n):
    prof = load_profile("ht8108-j6-mit")
    link = LockstepLink("bench-compiled")
    load = InertiaLoad({1: prof.mechanics, 2: prof.mechanics}, 0.01)
    sim = EmulatedMotors(link.sim, {1: prof, 2: prof}, load, seed=0)
    clock = VirtualClock()
    budget = CpuExcluder()
    clock.add_advance_hook(budget.wrap(sim.advance_to))
    bus = MotorBus(link.daemon, [MotorSpec(1, prof), MotorSpec(2, prof)], clock)
    digest = hashlib.sha256()
    bus.frame_hook = lambda d, t, f: digest.update(b"%s %d %d %s" % (
        d.encode(), t, f.arbitration_id, f.data.hex().encode()))
    await bus.start()
    rng = random.Random(0)
    cpu = time.thread_time_ns
    core = []
    for i in range(n):
        cmds = {m: MotorCommand(rng.uniform(-1, 1), rng.uniform(-2, 2), rng.choice((0.0, 20.0, 100.0)),
                                rng.uniform(0, 3), rng.uniform(-8, 8)) for m in (1, 2)}
        t_next = clock.now_ns() + 1_000_000
        c0, e0 = cpu(), budget.excluded_ns
        states = await bus.exchange(cmds)
        c1, e1 = cpu(), budget.excluded_ns
        core.append((c1 - c0 - (e1 - e0)) / 1e3)
        for m in (1, 2):
            s = states[m]
            digest.update(repr((s.q_rad, s.dq_rad_s, s.tau_nm, s.missed)).encode())
        await clock.sleep_until(t_next)
    await bus.stop()
    core.sort()
    compiled = st.__file__.endswith(".so")
    print(f"{'compiled' if compiled else 'pure'} {statistics.median(core):.2f} "
          f"{core[int(0.99 * len(core))]:.2f} {digest.hexdigest()}")

asyncio.run(main(int(sys.argv[1])))
"""


def _plain_records(path: Path, classes: list[tuple[str, str]]) -> None:
    """``classes``' slot-descriptor constructors and setter tuples out: plain frozen
    dataclasses (mypyc's native classes build them without descriptors)."""
    s = path.read_text()
    for cls, setter in classes:
        s = re.sub(r"@dataclass\(frozen=True, slots=True, init=False\)\nclass " + cls + r"\b",
                   "@dataclass(frozen=True)\nclass " + cls, s)
        start = s.index(f"class {cls}")
        init = s.index("    def __init__", start)
        after = s.index("\n    def ", init + 10) + 1
        s = s[:init] + s[after:]
        m = re.search(r"\n" + setter + r" = tuple\(.*?\)\)?\n", s, flags=re.S)
        if m is None:
            raise SystemExit(f"bench_compiled: {path}: no {setter} tuple")
        s = s[:m.start()] + "\n" + s[m.end():]
    path.write_text(s)


def build(dest: Path) -> Path:
    """The compiled copy of tiltd in ``dest`` (its path for PYTHONPATH)."""
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copytree(REPO / "tiltd", dest / "tiltd",
                    ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.c"))
    _plain_records(dest / "tiltd/motor/codec/types.py",
                   [("MotorCommand", "_cmd_set"), ("Frame", "_frame_set"),
                    ("MotorReply", "_reply_set")])
    _plain_records(dest / "tiltd/motor/state.py", [("MotorState", "_state_set")])
    state = dest / "tiltd/motor/state.py"
    s = state.read_text()
    s, k = re.subn(r"(= cl\.field\(.*\.step)\n", r"\1  # type: ignore[union-attr]\n", s)
    if k != 3:
        raise SystemExit(f"bench_compiled: {state}: expected three cl.field(...).step lines, "
                         f"found {k} (the source changed; update the bench's transformation)")
    state.write_text(s)
    # the controller's commands: built on a writable twin of MotorCommand's slots, given the
    # class after (a native class has neither): the constructor instead
    phases = dest / "tiltd/control/phases.py"
    s = phases.read_text()
    start, end = s.find("class _CommandSlots:"), s.find("@dataclass(frozen=True, slots=True)\nclass PickParams")
    if start < 0 or end < 0:
        raise SystemExit(f"bench_compiled: {phases}: no _CommandSlots twin before PickParams "
                         "(the source changed; update the bench's transformation)")
    s = s[:start] + ("def command(p_rad: float, v_rad_s: float, kp: float, kd: float, "
                     "t_ff_nm: float) -> MotorCommand:\n"
                     "    return MotorCommand(p_rad, v_rad_s, kp, kd, t_ff_nm)\n\n\n") + s[end:]
    phases.write_text(s)
    r = subprocess.run([sys.executable, "-m", "mypyc", *MODULES], cwd=dest,
                       capture_output=True, text=True)
    if r.returncode != 0:
        errors = [ln for ln in r.stdout.splitlines() + r.stderr.splitlines() if "error" in ln]
        raise SystemExit("bench_compiled: mypyc failed:\n" + "\n".join(errors[:20]))
    return dest


def run_probe(pythonpath: str | None, n: int) -> tuple[str, float, float, str]:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run([sys.executable, "-c", PROBE, str(n)], env=env, capture_output=True,
                         text=True, check=True, cwd=tempfile.gettempdir()).stdout.split()
    return out[0], float(out[1]), float(out[2]), out[3]


def run_demo(pythonpath: str | None, workdir: Path, tag: str) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = workdir / f"demo-{tag}.json"
    r = subprocess.run([sys.executable, "-m", "tiltd", "demo", "--lockstep", "--json", str(out)],
                       env=env, cwd=workdir, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"bench_compiled: the {tag} demo failed:\n{r.stdout[-2000:]}"
                         f"{r.stderr[-2000:]}")
    return json.loads(out.read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20_000, help="exchanges per probe")
    ap.add_argument("--rounds", type=int, default=2, help="pure/compiled pairs, alternating")
    ap.add_argument("--no-demo", action="store_true", help="the probe only")
    ap.add_argument("--keep", type=Path, help="build the compiled copy here and keep it")
    args = ap.parse_args()
    try:
        import mypyc  # noqa: F401
    except ImportError:
        print("bench_compiled: needs mypy (pip install mypy) and a C compiler", file=sys.stderr)
        return 2
    tmp = Path(tempfile.mkdtemp(prefix="tiltd-mypyc-"))
    dest = args.keep or tmp / "compiled"      # not the demos' directory: python -m puts
    runs = tmp / "runs"                       # its working directory first on sys.path
    runs.mkdir()
    try:
        build(dest)
        print(f"compiled with mypyc: {', '.join(MODULES)} (copy in {dest})")
        probes: dict[str, list[tuple[float, float]]] = {"pure": [], "compiled": []}
        digests: dict[str, set[str]] = {"pure": set(), "compiled": set()}
        demos: dict[str, list[dict]] = {"pure": [], "compiled": []}
        for _ in range(args.rounds):
            for path in (None, str(dest)):
                kind, p50, p99, digest = run_probe(path, args.n)
                probes[kind].append((p50, p99))
                digests[kind].add(digest)
                if not args.no_demo:
                    demos[kind].append(run_demo(path, runs, f"{kind}{len(demos[kind])}"))
        for kind in ("pure", "compiled"):
            p50s = ", ".join(f"{a:.1f}/{b:.1f}" for a, b in probes[kind])
            print(f"probe, exchange core CPU p50/p99 (us), {kind:8s}: {p50s}")
        pure50 = statistics.median(a for a, _ in probes["pure"])
        comp50 = statistics.median(a for a, _ in probes["compiled"])
        print(f"probe: compiled / pure (median of p50s) = {comp50 / pure50:.2f}; "
              f"frames and states {'identical' if digests['pure'] == digests['compiled'] and len(digests['pure']) == 1 else 'DIFFERENT'} "
              f"({len(digests['pure'] | digests['compiled'])} digest(s))")
        if not args.no_demo:
            keys = ("success", "final_phase", "max_torque_nm", "max_torque_tilt_nm",
                    "eot_detected_s", "last_event")
            for kind in ("pure", "compiled"):
                for d in demos[kind]:
                    phases = " ".join(f"{ph} {v['p50']:.0f}/{v['p99']:.0f}"
                                      for ph, v in d["tick_cpu_us"].items())
                    parts = " ".join(f"{k} {v['p50']:.0f}/{v['p99']:.0f}"
                                     for k, v in d["tick_cpu_parts_us"].items())
                    print(f"demo {kind:8s}: tick_cpu p50/p99 {phases} | parts {parts}")
            same = all({k: d[k] for k in keys} == {k: demos["pure"][0][k] for k in keys}
                       for kind in demos for d in demos[kind])
            print(f"demo: the pick ({', '.join(keys)}) {'the same' if same else 'DIFFERENT'} "
                  "in every run")
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
