"""What the monitor knows about a running fleet, built from the messages it sees.

Everything here is cheap per message (a few dict updates); the expensive
parts (forward kinematics for the foot error) run only when the dashboard is
drawn, on the newest complete state.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
from collections.abc import Mapping

import numpy as np

from vhfi.boards.config import TICK_S
from vhfi.dynamics.robot import BOLT, robot_of
from vhfi.dynamics.robot_file import RobotFile
from vhfi.schema.errors import KeyExprError
from vhfi.schema.keys import COMMAND_TOPICS, parse_key

from vhfi.nodes.monitor.typedwire import JsonRecord

RATE_WINDOW_S = 2.0  # message rates are counted over this much wall time
SPARK_SAMPLES = 48  # torque history per joint, decimated to the dashboard's rate
LATENCY_WINDOW = 500


@functools.lru_cache(maxsize=1024)
def _parse(key: str):
    """parse_key, or None for a key outside the vhfi scheme; cached, since a fleet has a few dozen keys."""
    try:
        return parse_key(key)
    except KeyExprError:
        return None


@dataclasses.dataclass
class NodeStats:
    """One node as seen by the monitor: liveliness, and message arrival times per topic."""

    name: str
    alive: bool | None = None  # None: no liveliness token seen either way
    last_ns: int = 0
    arrivals: dict[str, collections.deque] = dataclasses.field(default_factory=dict)

    def seen(self, topic: str, now_ns: int) -> None:
        self.arrivals.setdefault(topic, collections.deque(maxlen=20000)).append(now_ns)
        self.last_ns = now_ns

    def rate_hz(self, topic: str, now_ns: int) -> float:
        q = self.arrivals.get(topic)
        if not q:
            return 0.0
        horizon = now_ns - int(RATE_WINDOW_S * 1e9)
        while q and q[0] < horizon:
            q.popleft()
        return len(q) / RATE_WINDOW_S


class FleetView:
    def __init__(self, foot_tracker=None, robot: RobotFile | None = BOLT):
        """robot: the fleet's (its joints size the state and name the dashboard's rows); None when this host
        cannot read it: the boards' states then give the sizes (the joints and boards seen so far)."""
        self.robot = robot
        self.nodes: dict[str, NodeStats] = {}
        self.boards: dict[int, dict] = {}
        self.board_health: dict[int, dict] = {}  # board id -> its newest Health counters
        self.states_by_tick: dict[int, dict[int, dict]] = {}
        self.newest_full: tuple[int, np.ndarray] | None = None  # (tick, x)
        self.compute_us: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)
        self.linearization_wall_ns: dict[int, int] = {}
        self.linearizer_latency_us: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)
        self.torque_history: dict[int, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=SPARK_SAMPLES))
        self.joints_seen = 0  # one more than the highest joint index a board reported
        self.foot_tracker = foot_tracker
        self.foot_error_mm: float | None = None
        # A floating robot's IMU member: its newest ImuState (θ, ω, the sample's stamp) and Health counters.
        self.imu: dict | None = None
        self.imu_health: dict = {}
        self.undecodable = 0
        self.messages = 0

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints if self.robot is not None else self.joints_seen

    @property
    def n_boards(self) -> int:
        return self.robot.n_boards if self.robot is not None else len(self.boards)

    def joint_name(self, j: int) -> str:
        return self.robot.joints[j] if self.robot is not None and j < self.robot.n_joints else f"joint {j}"

    def node(self, name: str) -> NodeStats:
        stats = self.nodes.get(name)
        if stats is None:
            stats = self.nodes[name] = NodeStats(name)
        return stats

    def liveliness(self, key: str, alive: bool) -> None:
        parts = _parse(key)
        if parts is None:
            return
        self.node(f"{parts.node_kind}{parts.node_id}").alive = alive

    def add(self, key: str, msg: Mapping | JsonRecord | None, now_ns: int) -> None:
        """One arrival; msg is its JSON form (typedwire.JsonRecord, or a dict of its fields), or None if it was
        rejected."""
        parts = _parse(key)
        if parts is None:
            return
        node = f"{parts.node_kind}{parts.node_id}"
        if parts.topic in COMMAND_TOPICS:  # laws and arm commands: out of the linearizer, into a board
            self.node("linearizer0").seen(parts.topic, now_ns)
            self.node(node).seen(f"{parts.topic} in", now_ns)
        else:
            self.node(node).seen(parts.topic, now_ns)
        if msg is None:
            self.undecodable += 1
            return
        self.messages += 1
        kind = msg["kind"]
        if kind == "board_state":
            self._board_state(msg)
        elif kind == "health" and msg["node"].startswith("board"):
            self.board_health[int(msg["node"].removeprefix("board"))] = msg["counters"]
        elif kind == "imu_state":
            self.imu = {"tick": msg["tick"], "theta_rad": msg["theta_rad"], "omega_rad_s": msg["omega_rad_s"],
                        "stamp_tick": msg["stamp_tick"]}  # fmt: skip
        elif kind == "health" and msg["node"] == "imu":
            self.imu_health = msg["counters"]
        elif kind == "linearization":
            self.compute_us.append(msg["compute_us"])
            self.linearization_wall_ns[msg["state_tick"]] = msg["wall_ns"]
            if len(self.linearization_wall_ns) > 64:
                del self.linearization_wall_ns[min(self.linearization_wall_ns)]
        elif kind == "feedback_law" and msg["board_id"] == 0:
            sent = self.linearization_wall_ns.get(msg["state_tick"])
            if sent is not None:
                self.linearizer_latency_us.append((msg["wall_ns"] - sent) / 1e3)

    def _board_state(self, msg: dict) -> None:
        b, tick, joints = msg["board_id"], msg["tick"], msg["joint_index"]
        self.boards[b] = {"mode": msg["mode"], "safe_reason": msg["safe_reason"], "tick": tick,
                          "law_seq": msg["law_seq"], "tau_nm": msg["tau_nm"], "joints": joints}  # fmt: skip
        states = self.states_by_tick.setdefault(tick, {})
        states[b] = msg
        self.joints_seen = max(self.joints_seen, 1 + max(joints, default=-1))
        n = self.n_joints
        if len(states) == self.n_boards and all(j < n for s in states.values() for j in s["joint_index"]):
            x = np.zeros(2 * n)
            for s in states.values():
                x[s["joint_index"]] = s["q_rad"]
                x[[n + j for j in s["joint_index"]]] = s["v_rad_s"]
            self.newest_full = (tick, x)
            for old in [t for t in self.states_by_tick if t <= tick]:
                del self.states_by_tick[old]
        elif len(self.states_by_tick) > 64:  # a dead board: forget incomplete ticks
            del self.states_by_tick[min(self.states_by_tick)]

    def sample_for_display(self) -> None:
        """Decimated per-redraw work: a torque sample per joint, the foot error at the newest full state."""
        for b in self.boards.values():
            for j, tau in zip(b["joints"], b["tau_nm"]):
                self.torque_history[j].append(float(tau))
        if self.newest_full is not None and self.foot_tracker is not None:
            tick, x = self.newest_full
            self.foot_error_mm = 1e3 * self.foot_tracker(tick * TICK_S, x[: self.n_joints])


class FootTracker:
    """The task frames' mean position error against the fleet's circles (Bolt: the right foot's), from q."""

    def __init__(self, run_table: dict):
        import pinocchio as pin

        from vhfi.dynamics.reference import CircleReference
        from vhfi.dynamics.robot import pinocchio_model

        self._pin = pin
        self.robot = run_robot(run_table)
        self.model = pinocchio_model(robot=self.robot)
        self.data = self.model.createData()
        self.fids = [self.model.getFrameId(f) for f in self.robot.task_frames]
        kw = {k: run_table[k] for k in ("radius_m", "frequency_hz", "plane") if k in run_table}
        self.references = CircleReference.for_task_frames(self.robot, model=self.model, **kw)

    def __call__(self, t_s: float, q_rad: np.ndarray) -> float:
        self._pin.forwardKinematics(self.model, self.data, q_rad)
        errors = []
        for fid, reference in zip(self.fids, self.references):
            self._pin.updateFramePlacement(self.model, self.data, fid)
            errors.append(np.linalg.norm(self.data.oMf[fid].translation - reference.position_m(t_s)))
        return float(np.mean(errors))


def run_robot(run_table: dict | None) -> RobotFile:
    """The robot a fleet's run table names (run.json's "run"; Bolt when it names none)."""
    name = (run_table or {}).get("robot", "bolt")
    return robot_of(name) if isinstance(name, str) else BOLT


class Tally:
    """A FleetView that only counts: for a monitor that records and draws nothing (the fleet's monitor node),
    where the dashboard's bookkeeping would be a fifth of its cost."""

    def __init__(self):
        self.messages = 0
        self.undecodable = 0

    def liveliness(self, key: str, alive: bool) -> None:
        pass

    def add(self, key: str, msg: Mapping | JsonRecord | None, now_ns: int) -> None:
        if _parse(key) is None:
            return  # not a vhfi key: FleetView counts it neither
        if msg is None:
            self.undecodable += 1
        else:
            self.messages += 1
