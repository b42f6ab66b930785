"""Every zenoh key expression, MCAP topic and schema name tiltd uses, in one place.

Zenoh keys live under ``tiltd/<robot>/``. MCAP topics start with ``/``. Schema names are
versioned (``tiltd.<Type>.v<N>``); a change to a message's shape bumps its version.
"""

from __future__ import annotations

KEY_ROOT = "tiltd"
DEFAULT_ROBOT = "palm"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def key(robot: str, leaf: str) -> str:
    """The zenoh key expression ``tiltd/<robot>/<leaf>``."""
    return f"{KEY_ROOT}/{robot}/{leaf}"


# Zenoh leaves under tiltd/<robot>/ (see docs/teleop.md).
KEY_CMD = "cmd"                # queryable: commands in, ack/refusal as the reply
KEY_ESTOP = "estop"            # queryable: emergency stop from any authorised client (watchers too)
KEY_HEARTBEAT = "heartbeat"    # put: deadman heartbeats from the control holder
KEY_EVENTS = "events"          # put: phase transitions, faults, refusals
KEY_TELEMETRY = "telemetry"    # put: motor states, phase, theta/delta, timing
KEY_STATUS = "status"          # queryable
KEY_CONFIG = "config"          # queryable: effective config
KEY_PLAN = "plan"              # queryable: the current tilt plan
KEY_ALIVE = "alive"            # liveliness token of the daemon
KEY_CLIENT_ALIVE = "clients"   # liveliness tokens of clients: tiltd/<robot>/clients/<id>

# MCAP topics.
TOPIC_TICK = "/tiltd/tick"                 # per tick: timing, phase, controller in/out
TOPIC_MOTOR_CMD = "/tiltd/motor/command"   # decoded motor commands, per tick
TOPIC_MOTOR_STATE = "/tiltd/motor/state"   # decoded replies, per tick
TOPIC_CAN_RAW = "/tiltd/can/raw"           # raw frames, both directions
TOPIC_ESTIMATE = "/tiltd/estimate"         # estimated theta, delta
TOPIC_EVENTS = "/tiltd/events"
TOPIC_TELEOP = "/tiltd/teleop"             # teleop commands and their replies
TOPIC_FAULTS = "/tiltd/faults"
TOPIC_TRUTH = "/sim/truth"                 # simulator ground truth (never to the controller)
TOPIC_SCENE = "/scene"                     # foxglove.SceneUpdate
TOPIC_TF = "/tf"                           # foxglove.FrameTransforms
TOPIC_LOG = "/log"                         # foxglove.Log
TOPIC_RECORDER = "/tiltd/recorder"         # writer statistics: drops, queue depth
TOPIC_TELEMETRY = "/tiltd/telemetry"       # what was published on KEY_TELEMETRY (for --publish)
