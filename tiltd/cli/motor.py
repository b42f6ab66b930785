"""Motor-layer subcommands: ``profiles``, ``frame`` and ``sim serve``. Thin: logic lives in
:mod:`tiltd.motor.profiles`, :mod:`tiltd.motor.codec` and :mod:`tiltd_sim.serve`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

from tiltd.cli.common import nonnegative_int, positive_float, positive_int
from tiltd.motor.codec import Frame, MotorCommand, codec_for
from tiltd.motor.profiles import FirmwareProfile, list_profiles, load_profile, load_profile_file


def _jsonable(x: Any) -> Any:
    if isinstance(x, bytes):
        return x.hex().upper()
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def profile_summary(p: FirmwareProfile) -> dict[str, Any]:
    """A profile as a JSON-safe dict (what ``tiltd profiles show`` prints)."""
    d = _jsonable(dataclasses.asdict(p))
    d["derived"] = {"reflected_inertia_kg_m2": p.mechanics.reflected_inertia_kg_m2,
                    "encoder_step_rad": p.mechanics.encoder_step_rad,
                    "torque_limit_nm": p.torque_limit_nm}
    return d


def _profiles_list(args: argparse.Namespace) -> int:
    for name in list_profiles():
        p = load_profile(name)
        print(f"{name:20s} {p.family:4s} {p.description}")
    return 0


def _profiles_show(args: argparse.Namespace) -> int:
    print(json.dumps(profile_summary(load_profile(args.name)), indent=2))
    return 0


def _profiles_check(args: argparse.Namespace) -> int:
    p = load_profile_file(args.file)
    print(f"{args.file}: ok ({p.name}, family {p.family})")
    return 0


def _frame_encode(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile)
    codec = codec_for(profile)
    special = next((n for n in ("enter", "exit", "zero") if getattr(args, n)), None)
    if special is not None:
        frame = codec.encode_special(args.motor, special)
    else:
        frame = codec.encode_command(args.motor, MotorCommand(args.p, args.v, args.kp, args.kd,
                                                              args.t))
    print(frame.cansend(profile.ids.extended))
    return 0


def decode_any(profile: FirmwareProfile, frame: Frame) -> dict[str, Any]:
    """Decode a frame of either direction into a JSON-safe dict (``tiltd frame decode``)."""
    codec = codec_for(profile)
    if codec.reply_motor_id(frame) is not None:
        return {"type": "reply", **codec.decode_reply(frame).to_dict()}
    c = codec.decode_command(frame)
    out: dict[str, Any] = {"type": c.kind, "motor_id": c.motor_id}
    if c.command is not None:
        out.update(c.command.to_dict())
    if c.duration_s is not None:
        out["duration_s"] = c.duration_s
    return out


def _frame_decode(args: argparse.Namespace) -> int:
    frame = Frame.parse(" ".join(args.frame))
    print(json.dumps(decode_any(load_profile(args.profile), frame)))
    return 0


def _sim_serve(args: argparse.Namespace) -> int:
    from tiltd_sim.serve import serve  # the simulator is only needed for this command

    motors = args.motors
    load_profile(args.profile)          # a bad profile: its error before the bus opens
    print(f"serving motors {motors} ({args.profile}) on {args.interface}:{args.channel}; "
          "Ctrl-C stops", file=sys.stderr)
    serve(args.interface, args.channel, args.profile, motors, seed=args.seed,
          bitrate=args.bitrate, duration_s=args.duration)
    return 0


def _motor_ids(text: str) -> list[int]:
    """Argparse type: ``1,2`` -> ``[1, 2]`` (CAN ids, at least one)."""
    try:
        ids = [int(m) for m in text.split(",") if m.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ids like 1,2, got {text!r}") from None
    if not ids or any(i < 0 for i in ids):
        raise argparse.ArgumentTypeError(f"expected ids like 1,2, got {text!r}")
    return ids


def register(subparsers: argparse._SubParsersAction, sim: argparse._SubParsersAction) -> None:
    prof = subparsers.add_parser("profiles", help="firmware profiles: list, show, check")
    ps = prof.add_subparsers(dest="profiles_command", metavar="ACTION", required=True)
    ps.add_parser("list", help="list shipped profiles").set_defaults(handler=_profiles_list)
    show = ps.add_parser("show", help="print a profile as JSON")
    show.add_argument("name", help="profile name or path")
    show.set_defaults(handler=_profiles_show)
    check = ps.add_parser("check", help="validate a profile file (exit 0 if valid)")
    check.add_argument("file", help="a firmware profile TOML file")
    check.set_defaults(handler=_profiles_check)

    frame = subparsers.add_parser("frame", help="encode/decode CAN frames (cansend form)")
    fs = frame.add_subparsers(dest="frame_command", metavar="ACTION", required=True)
    enc = fs.add_parser("encode", help="print a command frame as ID#HEXDATA")
    enc.add_argument("--profile", required=True, help="firmware profile name or path")
    enc.add_argument("--motor", type=nonnegative_int, required=True, help="motor (CAN) id")
    for flag, helptext in (("--p", "position, rad"), ("--v", "velocity, rad/s"),
                           ("--kp", "stiffness, Nm/rad"), ("--kd", "damping, Nm s/rad"),
                           ("--t", "feed-forward torque, Nm")):
        enc.add_argument(flag, type=float, default=0.0, help=helptext)
    sp = enc.add_mutually_exclusive_group()
    sp.add_argument("--enter", action="store_true", help="enter motor mode frame")
    sp.add_argument("--exit", action="store_true", help="exit motor mode frame")
    sp.add_argument("--zero", action="store_true", help="set zero frame")
    enc.set_defaults(handler=_frame_encode)
    dec = fs.add_parser("decode", help="decode ID#HEXDATA into one JSON object")
    dec.add_argument("--profile", required=True, help="firmware profile name or path")
    dec.add_argument("frame", nargs="+",
                     help="frame in cansend form (000#017FFF7FF7FF) or a candump line")
    dec.set_defaults(handler=_frame_decode)

    serve = sim.add_parser(
        "serve", help="serve emulated motors on a CAN channel from this process")
    serve.add_argument("--interface", default="socketcan",
                       help="python-can interface (default socketcan; virtual or socketcand "
                            "over loopback where the kernel has no CAN)")
    serve.add_argument("--channel", default="vcan0", help="CAN channel (default vcan0)")
    serve.add_argument("--bitrate", type=positive_int, default=1_000_000,
                       help="bit rate, bit/s (default 1000000)")
    serve.add_argument("--profile", default="ht8108-j6-mit",
                       help="firmware profile the motors emulate (default ht8108-j6-mit)")
    serve.add_argument("--motors", type=_motor_ids, default=[1, 2], metavar="ID[,ID...]",
                       help="comma-separated motor ids (default 1,2)")
    serve.add_argument("--seed", type=int, default=0,
                       help="seed of the injected faults (default 0)")
    serve.add_argument("--duration", type=positive_float, default=None, metavar="S",
                       help="stop after S seconds (default: until Ctrl-C)")
    serve.set_defaults(handler=_sim_serve)


__all__ = ["decode_any", "profile_summary", "register"]
