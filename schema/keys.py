"""Zenoh key expressions `vhfi/<robot>/<node_kind>/<node_id>/<topic>` and which of them command boards."""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

from vhfi.schema.errors import KeyExprError

KEY_ROOT = "vhfi"
NODE_BOARD = "board"
NODE_CONTROLLER = "controller"
NODE_IMU = "imu"  # a floating robot's IMU, the ring's last member

TOPIC_STATE = "state"  # BoardState
TOPIC_ATTITUDE = "attitude"  # ImuState
TOPIC_LAW = "law"  # FeedbackLaw
TOPIC_ARM = "arm"  # ArmCommand
TOPIC_HEALTH = "health"  # Health
TOPIC_TELEMETRY = "telemetry"  # Telemetry
TOPIC_LINEARIZATION = "linearization"  # Linearization
TOPIC_ALIVE = "alive"  # liveliness token, no payload
TOPIC_CONFIG = "config"  # the fleet's run.json (JSON), answered by the launcher's queryable
TOPICS: tuple[str, ...] = (
    TOPIC_STATE,
    TOPIC_ATTITUDE,
    TOPIC_LAW,
    TOPIC_ARM,
    TOPIC_HEALTH,
    TOPIC_TELEMETRY,
    TOPIC_LINEARIZATION,
    TOPIC_ALIVE,
    TOPIC_CONFIG,
)
# Message kind carried on each topic, so a generic subscriber can pick the decoder from the key.
TOPIC_KINDS: dict[str, str] = {
    TOPIC_STATE: "board_state",
    TOPIC_ATTITUDE: "imu_state",
    TOPIC_LAW: "feedback_law",
    TOPIC_ARM: "arm_command",
    TOPIC_HEALTH: "health",
    TOPIC_TELEMETRY: "telemetry",
    TOPIC_LINEARIZATION: "linearization",
}
# Topics that change what a board does. Only the linearizer may publish on them.
COMMAND_TOPICS: tuple[str, ...] = (TOPIC_LAW, TOPIC_ARM)

MAX_NAME_CHARS = 64
_NAME = re.compile(r"[A-Za-z0-9_.-]+")
_NAME_RULE = f"1-{MAX_NAME_CHARS} characters from [A-Za-z0-9_.-] (no '/', '*', '$', '?', '#' or spaces)"


def check_name(value: object, what: str) -> str:
    """A robot name, node kind or string node id that is safe as one key chunk."""
    if not isinstance(value, str) or len(value) > MAX_NAME_CHARS or not _NAME.fullmatch(value):
        raise KeyExprError(f"{what}: got {value!r}, expected {_NAME_RULE}")
    return value


def check_id(value: object, what: str) -> str:
    """A node id: an int >= 0, or a name as check_name. Returned as its key chunk."""
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 0:
            raise KeyExprError(f"{what}: got {value}, expected an int >= 0 or a name")
        return str(value)
    if isinstance(value, str):
        return check_name(value, what)
    raise KeyExprError(f"{what}: got {type(value).__name__} {value!r}, expected an int >= 0 or a name")


def _board_id(board_id: object) -> str:
    if isinstance(board_id, bool) or not isinstance(board_id, int) or board_id < 0:
        raise KeyExprError(f"board_id: got {board_id!r}, expected an int >= 0")
    return str(board_id)


def make_key(robot: str, node_kind: str, node_id: int | str, topic: str) -> str:
    """`vhfi/<robot>/<node_kind>/<node_id>/<topic>`, every chunk validated."""
    if topic not in TOPICS:
        raise KeyExprError(f"topic: got {topic!r}, expected one of {list(TOPICS)}")
    chunks = (check_name(robot, "robot"), check_name(node_kind, "node_kind"), check_id(node_id, "node_id"), topic)
    return "/".join((KEY_ROOT, *chunks))


def board_state_key(robot: str, board_id: int) -> str:
    return make_key(robot, NODE_BOARD, _board_id(board_id), TOPIC_STATE)


def imu_state_key(robot: str) -> str:
    """Where a floating robot's IMU member publishes θ and ω (one IMU per robot)."""
    return make_key(robot, NODE_IMU, 0, TOPIC_ATTITUDE)


def board_law_key(robot: str, board_id: int) -> str:
    return make_key(robot, NODE_BOARD, _board_id(board_id), TOPIC_LAW)


def board_arm_key(robot: str, board_id: int) -> str:
    return make_key(robot, NODE_BOARD, _board_id(board_id), TOPIC_ARM)


def board_health_key(robot: str, board_id: int) -> str:
    return make_key(robot, NODE_BOARD, _board_id(board_id), TOPIC_HEALTH)


def linearization_key(robot: str, controller_id: int | str = 0) -> str:
    return make_key(robot, NODE_CONTROLLER, controller_id, TOPIC_LINEARIZATION)


def health_key(robot: str, node_kind: str, node_id: int | str) -> str:
    return make_key(robot, node_kind, node_id, TOPIC_HEALTH)


def telemetry_key(robot: str, node_kind: str, node_id: int | str) -> str:
    return make_key(robot, node_kind, node_id, TOPIC_TELEMETRY)


def liveliness_key(robot: str, node_kind: str, node_id: int | str) -> str:
    return make_key(robot, node_kind, node_id, TOPIC_ALIVE)


def fleet_config_key(robot: str) -> str:
    """Where a late joiner (a monitor) asks for the running fleet's configuration."""
    return make_key(robot, "fleet", 0, TOPIC_CONFIG)


def topic_pattern(robot: str | None, node_kind: str | None, topic: str) -> str:
    """Subscription pattern for one topic over all ids (and all robots/node kinds when None)."""
    if topic not in TOPICS:
        raise KeyExprError(f"topic: got {topic!r}, expected one of {list(TOPICS)}")
    robot_chunk = "*" if robot is None else check_name(robot, "robot")
    kind_chunk = "*" if node_kind is None else check_name(node_kind, "node_kind")
    return f"{KEY_ROOT}/{robot_chunk}/{kind_chunk}/*/{topic}"


def command_key_patterns(robot: str | None = None) -> tuple[str, ...]:
    """Patterns covering every command key (board law and arm) of `robot`, or of every robot."""
    return tuple(topic_pattern(robot, NODE_BOARD, topic) for topic in COMMAND_TOPICS)


def is_command_key(key_expr: str) -> bool:
    """True if `key_expr` (possibly with '*' / '**' wildcards) intersects any command key.

    Conservative: a chunk holding a partial wildcard ('$*') is treated as '*',
    so a publisher that passes this check cannot reach a board's law or arm.
    """
    if not isinstance(key_expr, str) or not key_expr:
        raise KeyExprError(f"key_expr: got {key_expr!r}, expected a non-empty str")
    chunks = tuple(key_expr.split("/"))
    return any(_intersects(chunks, tuple(p.split("/"))) for p in command_key_patterns())


def _chunk_intersects(a: str, b: str) -> bool:
    # Any '*' in a chunk ('*' or the partial '$*') is taken as matching anything.
    return a == b or "*" in a or "*" in b


@lru_cache(maxsize=256)
def _intersects(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    # '**' matches zero or more chunks on either side.
    if not a and not b:
        return True
    if a and a[0] == "**":
        return _intersects(a[1:], b) or (bool(b) and _intersects(a, b[1:]))
    if b and b[0] == "**":
        return _intersects(a, b[1:]) or (bool(a) and _intersects(a[1:], b))
    if not a or not b:
        return False
    return _chunk_intersects(a[0], b[0]) and _intersects(a[1:], b[1:])


@dataclass(frozen=True)
class KeyParts:
    """The chunks of a concrete vhfi key."""

    robot: str
    node_kind: str
    node_id: str
    topic: str


def parse_key(key: str) -> KeyParts:
    """Split a concrete key (no wildcards); raise KeyExprError naming the bad chunk."""
    if not isinstance(key, str):
        raise KeyExprError(f"key: got {type(key).__name__}, expected a str")
    chunks = key.split("/")
    if len(chunks) != 5 or chunks[0] != KEY_ROOT:
        raise KeyExprError(f"key: got {key!r}, expected '{KEY_ROOT}/<robot>/<node_kind>/<node_id>/<topic>'")
    _, robot, node_kind, node_id, topic = chunks
    if topic not in TOPICS:
        raise KeyExprError(f"key {key!r}: topic {topic!r}, expected one of {list(TOPICS)}")
    return KeyParts(check_name(robot, "robot"), check_name(node_kind, "node_kind"), check_id(node_id, "node_id"), topic)
