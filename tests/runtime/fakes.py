"""A minimal stand-in for the motor layer: MIT law on a unit inertia, exchanged in-process."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from tiltd.motor.clock import Clock
from tiltd.motor.codec.types import MotorCommand


@dataclass(frozen=True, slots=True)
class FakeState:
    motor_id: int
    q_rad: float
    dq_rad_s: float
    tau_nm: float
    t_ns: int


class FakeMotors:
    """Each exchange applies the MIT law for ``dt`` since the last one (explicit Euler)."""

    def __init__(self, clock: Clock, q0_rad: Mapping[int, float], inertia: float = 0.01,
                 exchange_cost_ns: int = 0) -> None:
        self.clock = clock
        self.q = dict(q0_rad)
        self.dq = {i: 0.0 for i in q0_rad}
        self.inertia = inertia
        self.last_ns: int | None = None
        self.sent: list[dict[int, MotorCommand]] = []
        self.exchange_cost_ns = exchange_cost_ns   # virtual time one exchange takes
        self.slow: dict[int, int] = {}             # exchange index -> extra virtual ns

    async def exchange(self, commands: Mapping[int, MotorCommand],
                       deadline_ns: int) -> dict[int, FakeState]:
        index = len(self.sent)
        self.sent.append(dict(commands))
        now = self.clock.now_ns()
        dt = 0.0 if self.last_ns is None else (now - self.last_ns) * 1e-9
        self.last_ns = now
        out = {}
        for i, c in commands.items():
            tau = c.kp * (c.p_rad - self.q[i]) + c.kd * (c.v_rad_s - self.dq[i]) + c.t_ff_nm
            self.dq[i] += tau / self.inertia * dt
            self.q[i] += self.dq[i] * dt
            out[i] = FakeState(i, self.q[i], self.dq[i], tau, now)
        extra = self.exchange_cost_ns + self.slow.get(index, 0)
        if extra and hasattr(self.clock, "advance"):
            self.clock.advance(extra)                # type: ignore[attr-defined]
        return out


class FakeBus(FakeMotors):
    """FakeMotors with the motor layer's life cycle: start(), stop(), and a failure switch."""

    def __init__(self, clock: Clock, q0_rad: Mapping[int, float], fail_at: int | None = None,
                 **kw: object) -> None:
        super().__init__(clock, q0_rad, **kw)  # type: ignore[arg-type]
        self.calls: list[str] = []
        self.fail_at = fail_at

    async def start(self) -> None:
        self.calls.append("start")

    async def exchange(self, commands: Mapping[int, MotorCommand],
                       deadline_ns: int) -> dict[int, FakeState]:
        if self.fail_at is not None and len(self.sent) >= self.fail_at:
            raise RuntimeError("exchange blew up")
        return await super().exchange(commands, deadline_ns)

    async def stop(self) -> None:
        self.calls.append("stop")
