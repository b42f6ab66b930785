"""How long after a ``MotorFault`` the exit frames leave, with the services on.

Each trial runs the daemon in this process on the paced simulator (defaults: palm plant,
firmware inline, recorder and teleop on) with ``sim.fault_motor = 1``: that motor stops
answering ``--fault-after`` seconds into the run, the bus raises ``MotorFault`` after
``can.max_missed`` missed replies, and the daemon shuts down. A first part wraps the bus's
``exchange`` (the time the fault is raised) and its ``frame_hook`` (the time each frame is
sent); printed per trial and over the trials: fault -> first exit frame and fault -> last
exit frame, in ms (CLOCK_MONOTONIC on both sides).

    python bench/bench_stop.py                     # 5 trials, the fault 8 s in
    python bench/bench_stop.py --trials 10 --set teleop.service=process
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tiltd.app import daemon_parts
from tiltd.config import load_config
from tiltd.errors import MotorFault
from tiltd.runtime.daemon import Daemon
from tiltd.runtime.sdnotify import Notifier
from tiltd_sim.deploy import build_motors


# The robot's real-time settings (systemd/tiltd.toml), as the paced `tiltd demo` applies them
# (tiltd_sim.demo.demo_config): the loop under SCHED_FIFO (priority 80, realtime.priority's
# default) with a 100 us GIL switch interval. --ordinary-policy runs the config's own.
ROBOT_REALTIME = ("realtime.sched_fifo=true", "realtime.switch_interval_us=100")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Probe:
    """The first part of the run: stamps the fault and the frames sent after it."""

    def __init__(self) -> None:
        self.fault_ns = 0
        self.tx_after: list[int] = []

    def __call__(self, daemon: Daemon) -> None:
        bus = daemon.motors
        inner_exchange = bus.exchange
        chain = getattr(bus, "frame_hook", None)

        async def exchange(commands: Any, deadline_ns: int) -> Any:
            try:
                return await inner_exchange(commands, deadline_ns)
            except MotorFault:
                if not self.fault_ns:
                    self.fault_ns = time.monotonic_ns()
                raise

        def hook(direction: str, t_ns: int, frame: Any) -> None:
            if direction == "tx" and self.fault_ns:
                self.tx_after.append(time.monotonic_ns())
            if chain is not None:
                chain(direction, t_ns, frame)

        bus.exchange = exchange          # type: ignore[method-assign]
        bus.frame_hook = hook


async def trial(sets: list[str], fault_after_s: float) -> dict[str, Any]:
    cfg = load_config(environ={}, overrides=[
        "sim.fault_motor=1", f"sim.fault_after_s={fault_after_s}",
        f'zenoh.listen=["tcp/127.0.0.1:{free_port()}"]', *sets])
    probe = Probe()
    daemon = Daemon(cfg, notifier=Notifier({}), install_signals=False,
                    parts=(probe, *daemon_parts()), deploy=build_motors)
    code = await asyncio.wait_for(daemon.run(fault_after_s + 30), fault_after_s + 90)
    n_motors = len(cfg.motors)
    exits = probe.tx_after[:n_motors]
    return {"exit_code": code, "error": str(daemon.error),
            "fault_to_first_exit_ms": (exits[0] - probe.fault_ns) / 1e6 if exits else None,
            "fault_to_last_exit_ms": (exits[-1] - probe.fault_ns) / 1e6 if exits else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--fault-after", type=float, default=8.0,
                    help="seconds from the simulator's start (default 8: on a loaded machine "
                         "the services' start-up can take more than 3 s, and a motor dead "
                         "before 'enter' is no stop to measure)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--ordinary-policy", action="store_true",
                    help="the config's real-time settings instead of the robot's (SCHED_FIFO, "
                         "switch interval 100 us)")
    args = ap.parse_args()
    if not args.ordinary_policy:
        args.sets = [*ROBOT_REALTIME, *args.sets]       # --set still overrides them
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        import os

        os.chdir(tmp)                  # the recorder's logs/ go here
        for i in range(args.trials):
            r = asyncio.run(trial(args.sets, args.fault_after))
            results.append(r)
            print(f"trial {i}: exit {r['exit_code']}, fault -> first exit frame "
                  f"{r['fault_to_first_exit_ms']} ms, last {r['fault_to_last_exit_ms']} ms "
                  f"({r['error'][:80]})", flush=True)
    firsts = [r["fault_to_first_exit_ms"] for r in results
              if r["fault_to_first_exit_ms"] is not None]
    lasts = [r["fault_to_last_exit_ms"] for r in results
             if r["fault_to_last_exit_ms"] is not None]
    if firsts:
        print(f"fault -> first exit frame: median {statistics.median(firsts):.2f} ms, max "
              f"{max(firsts):.2f} ms; last exit frame: median {statistics.median(lasts):.2f} "
              f"ms, max {max(lasts):.2f} ms over {len(firsts)} trials; overrides {args.sets}")
    worst = max(lasts) if lasts else float("inf")
    early = sum(1 for r in results if r["fault_to_last_exit_ms"] is None
                and "did not answer 'enter'" in r["error"])
    print(f"target (issue 14): exit frames within 2 ms of the MotorFault: worst last exit frame "
          f"{worst:.2f} ms over {len(lasts)} of {len(results)} trials: "
          f"{'met' if lasts and worst <= 2.0 else 'NOT met'}"
          + (f"; {early} trials not measured (the motor was dead before the loop started: "
             "raise --fault-after)" if early else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
