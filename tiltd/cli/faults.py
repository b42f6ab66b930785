"""``tiltd sim faults``: the fault matrix through the daemon on the simulator (lockstep)."""

from __future__ import annotations

import argparse
from typing import Any

from tiltd.cli.common import input_file, nonnegative_int, positive_int, usage_error


def register(sim: Any) -> None:
    p = sim.add_parser("faults", help="run the fault matrix (one pick per fault, lockstep) and "
                                      "print the table")
    p.add_argument("--config", metavar="FILE", type=input_file,
                   help="deployment TOML under every cell")
    p.add_argument("--trials", type=positive_int, default=1, help="seeds per cell (default 1)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="first seed (default 0)")
    p.add_argument("--cell", action="append", default=[], metavar="NAME",
                   help="run only cells whose name contains NAME (repeatable)")
    p.add_argument("--list", action="store_true", help="list the cells and exit")
    p.set_defaults(handler=cmd_faults)


def cmd_faults(args: argparse.Namespace) -> int:
    from tiltd_sim.faultmatrix import CELLS, format_table, run_matrix

    cells = [c for c in CELLS if not args.cell or any(n in c[0] for n in args.cell)]
    if args.list:
        for name, overrides, what in CELLS:
            print(f"{name}: {what}; {' '.join(overrides) or '(defaults)'}")
        return 0
    if not cells:
        raise usage_error(f"no cell matches {args.cell} (--list shows them)")
    print(format_table([]), flush=True)
    rows = run_matrix(cells, trials=args.trials, seed=args.seed, config_path=args.config,
                      on_row=lambda r: print(format_table([r], header=False), flush=True))
    failed = check_rows(rows)
    for line in failed:
        print(line)
    return 1 if failed else 0


def check_rows(rows: list[Any]) -> list[str]:
    """What the matrix must show: the applied torque within the bound in every run (so
    corruption is never a success with a spike); a dead motor stopped within 5 ticks; reply
    loss up to 10 % picking at least 9 runs in 10; a recorder loss and a teleop loss never
    a success (the recording's error ends the run; the deadman stops it)."""
    out = []
    over = [r for r in rows if r.max_applied_nm > r.bound_nm + 1e-9]
    if over:
        out.append(f"applied torque above the bound in {len(over)} run(s)")
    slow = [r for r in rows if r.name.startswith("dead motor")
            and (r.ticks_to_stop is None or r.ticks_to_stop > 5)]
    if slow:
        out.append(f"a dead motor not stopped within 5 ticks in {len(slow)} run(s)")
    for cell in ("reply loss 1 %", "reply loss 5 %", "reply loss 10 %"):
        runs = [r for r in rows if r.name == cell]
        if runs and sum(r.success for r in runs) < 0.9 * len(runs):
            out.append(f"{cell}: {sum(r.success for r in runs)} of {len(runs)} picked")
    rec = [r for r in rows if r.name.startswith("recorder loss")
           and (r.success or "RecordError" not in r.outcome)]
    if rec:
        out.append(f"a recorder loss without the recording's error in {len(rec)} run(s)")
    tel = [r for r in rows if r.name.startswith("teleop loss") and r.success]
    if tel:
        out.append(f"a teleop loss that did not stop the pick in {len(tel)} run(s)")
    return out
