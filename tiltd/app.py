"""The daemon as it runs: a :class:`~tiltd.runtime.daemon.Daemon` given its parts explicitly.

:func:`build_daemon` is what ``tiltd run`` builds: the pick controller (``tiltd.control.pick``),
the recorder (``tiltd.record.service``) and teleop (``tiltd.teleop.service``), in that order
(the recorder wraps the pick's controller; teleop records into the recorder). The simulator's
commands pass ``deploy=tiltd_sim.deploy.build_motors``; on the robot the default builds the
real CAN bus (``tiltd.runtime.deploy.build_motors``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from tiltd.config import DaemonConfig
from tiltd.control import pick
from tiltd.record import service as record_service
from tiltd.runtime.daemon import Daemon, Part
from tiltd.teleop import service as teleop_service


def daemon_parts(*, pick_controller: bool = True, record: bool = True,
                 teleop: bool = True) -> tuple[Part, ...]:
    """The parts of a run, in the order they are attached."""
    parts: list[Part] = []
    if pick_controller:
        parts.append(pick.attach)
    if record:
        parts.append(record_service.attach)
    if teleop:
        parts.append(teleop_service.attach)
    return tuple(parts)


def build_daemon(cfg: DaemonConfig, *, parts: Sequence[Part] | None = None,
                 daemon_cls: type[Daemon] = Daemon, **kwargs: Any) -> Daemon:
    """A daemon for ``cfg`` with the pick, the recorder and teleop (or ``parts``).
    ``kwargs`` go to the daemon (``deploy``, ``motors``, ``clock``, ``notifier``, ...)."""
    return daemon_cls(cfg, parts=daemon_parts() if parts is None else tuple(parts), **kwargs)
