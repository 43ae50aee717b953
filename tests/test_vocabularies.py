"""One home for each vocabulary and each firmware number, and every layer tied to it.

schema/modes.py spells the board modes, SAFE reasons and law modes; boards/state.py numbers the first two
for the status row; the linearizer builds the law modes; nodes draw and colour them. A renamed or
reordered entry in any one layer fails here, with the layer named.
"""

from __future__ import annotations

import ast
import pathlib

import numpy as np

import vhfi.boards.config as fw
import vhfi.boards.state as state
import vhfi.schema.modes as modes
from vhfi.boards.bank import BoardBank
from vhfi.dynamics import linearizer
from vhfi.dynamics.errors import ConfigError
from vhfi.dynamics.parameters import ActuatorParams
from vhfi.dynamics.run_config import RunConfig
from vhfi.nodes.monitor.jsonwire import wire_to_json_dict
from vhfi.schema import BoardState, DecodeError, FeedbackLaw, Health, decode, encode

REPO = pathlib.Path(__file__).resolve().parents[1]

# The strings on the wire and in every recording made so far, in firmware-code order. A change here is
# a schema change: old recordings and the monitor's styles read these exact strings.
WIRE_BOARD_MODES = ("idle", "armed", "safe")
WIRE_SAFE_REASONS = ("", "law_timeout", "stale_peer", "limit", "disarmed", "stale_imu")
WIRE_LAW_MODES = ("interp", "zoh", "diag", "riccati", "local", "interp-no-imu", "withheld")
WIRE_HEALTH_STATUSES = ("starting", "ok", "degraded", "safe", "stopping", "fault")


def _codes(module, prefix: str, exclude: tuple[str, ...] = ()) -> dict[str, int]:
    """{name without prefix: int code} of a module's constants named prefix + NAME."""
    return {n[len(prefix):]: v for n, v in vars(module).items()
            if n.startswith(prefix) and n not in exclude and isinstance(v, int) and not isinstance(v, bool)}  # fmt: skip


def _mismatch(layer: str, got, expected) -> list[str]:
    return [] if got == expected else [f"{layer}: got {got!r}, expected {expected!r}"]


def _firmware_ties() -> list[str]:
    """boards/state.py: code c of the status row means schema's name [c], for every code it defines."""
    bad = _mismatch("boards.state.MODE_NAMES", tuple(state.MODE_NAMES), modes.BOARD_MODES)
    bad += _mismatch("boards.state.REASON_NAMES", tuple(state.REASON_NAMES), modes.SAFE_REASONS)
    mode_codes = {name: getattr(state, name) for name in ("IDLE", "ARMED", "SAFE")}
    for name, code in mode_codes.items():
        bad += _mismatch(f"boards.state.MODE_NAMES[{name}={code}]", state.MODE_NAMES[code], getattr(modes, f"MODE_{name}"))
    bad += _mismatch("boards.state mode codes", sorted(mode_codes.values()), list(range(len(modes.BOARD_MODES))))
    reason_codes = _codes(state, "REASON_", exclude=("REASON_NAMES",))
    for name, code in reason_codes.items():
        bad += _mismatch(f"boards.state.REASON_NAMES[REASON_{name}={code}]", state.REASON_NAMES[code],
                         getattr(modes, f"SAFE_{name}", f"<no schema SAFE_{name}>"))  # fmt: skip
    bad += _mismatch("boards.state REASON_* codes", sorted(reason_codes.values()), list(range(len(modes.SAFE_REASONS))))
    return bad


def _law_mode_ties() -> list[str]:
    bad = _mismatch("schema LAW_MODES", modes.LAW_MODES, (*modes.LINEARIZER_MODES, modes.LAW_WITHHELD))
    bad += _mismatch("dynamics.linearizer.MODES", tuple(linearizer.MODES), modes.LINEARIZER_MODES)
    for mode in modes.LINEARIZER_MODES:
        try:
            if mode == modes.LAW_INTERP_NO_IMU:  # the IMU's columns: a floating robot's, standing
                RunConfig(mode=mode, duration_s=1.0, robot="solo12-ground", controller="stand")
            else:
                RunConfig(mode=mode, duration_s=1.0, controller="mpc" if mode == modes.LAW_RICCATI else "id")
        except ConfigError as exc:
            bad.append(f"RunConfig refuses linearizer mode {mode!r}: {exc}")
    try:
        RunConfig(mode=modes.LAW_WITHHELD, duration_s=1.0)
        bad.append(f"RunConfig accepts {modes.LAW_WITHHELD!r}, which is no mode to build laws in")
    except ConfigError:
        pass
    return bad


def _node_ties() -> list[str]:
    """The nodes' own tables keyed by a vocabulary: plot codes, dashboard and figure styles."""
    from vhfi.nodes.cli.figures import MODE_STYLE as FIGURE_STYLE
    from vhfi.nodes.cli.run_plots import MODE_CODES
    from vhfi.nodes.monitor.dashboard import MODE_STYLE as DASHBOARD_STYLE

    bad = _mismatch("nodes.cli.run_plots.MODE_CODES", dict(MODE_CODES), {n: c for c, n in enumerate(state.MODE_NAMES)})
    bad += _mismatch("nodes.monitor.dashboard.MODE_STYLE keys", set(DASHBOARD_STYLE), set(modes.BOARD_MODES))
    bad += _mismatch("nodes.cli.figures.MODE_STYLE keys", set(FIGURE_STYLE), set(modes.LINEARIZER_MODES))
    return bad


def _carried(cls, raw: bytes, **fields) -> list[str]:
    """The wire and the recording's JSON both carry each field exactly as sent."""
    msg, rec = decode(raw, cls), wire_to_json_dict(raw)
    return [f"{cls.__name__}.{k}: sent {v!r}, decoded {getattr(msg, k)!r}, recorded {rec.get(k)!r}"
            for k, v in fields.items() if not (getattr(msg, k) == v == rec.get(k))]  # fmt: skip


def _result_ties() -> list[str]:
    """Every (mode, reason) code pair the firmware can hold becomes a board result, a BoardState and a
    board's Health that the wire and a recording carry unchanged."""
    cfg = RunConfig(duration_s=1.0).firmware_config()
    bank = BoardBank(cfg)
    n_state, bad = cfg.n_state, []
    for mode_code in range(len(state.MODE_NAMES)):
        for reason_code in range(len(state.REASON_NAMES)):
            disarmed = (mode_code, reason_code) == (state.IDLE, state.REASON_DISARMED)  # after ArmCommand(arm=False)
            if (mode_code == state.SAFE) != (reason_code != state.REASON_NONE) and not disarmed:
                continue  # otherwise the firmware holds a reason exactly with SAFE (boards/tick.py)
            bank.mem.status[0, state.F_MODE], bank.mem.status[0, state.F_REASON] = mode_code, reason_code
            status = bank.status(0)
            if status.mode not in modes.BOARD_MODES or status.safe_reason not in modes.SAFE_REASONS:
                bad.append(f"board result ({status.mode!r}, {status.safe_reason!r}) of codes ({mode_code}, "
                           f"{reason_code}) is not in schema's BOARD_MODES x SAFE_REASONS")  # fmt: skip
                continue
            header = dict(sender="board0", seq=1 + mode_code * 10 + reason_code, tick=40)
            # BoardState carries a reason only with SAFE (the board node's rule); Health and results carry it as held.
            state_reason = status.safe_reason if status.mode == modes.MODE_SAFE else modes.SAFE_NONE
            try:
                board_state = BoardState(**header, board_id=0, joint_index=(0, 3), q_rad=np.zeros(2),
                                         v_rad_s=np.zeros(2), tau_nm=np.zeros(2), mode=status.mode,
                                         safe_reason=state_reason, law_seq=-1)  # fmt: skip
                health = Health(**header, node="board0", status=modes.STATUS_OK, counters={}, mode=status.mode,
                                safe_reason=status.safe_reason or None)  # fmt: skip
            except DecodeError as exc:
                bad.append(f"board result of codes ({mode_code}, {reason_code}) is no valid message: {exc}")
                continue
            bad += _carried(BoardState, encode(board_state), mode=status.mode, safe_reason=state_reason)
            bad += _carried(Health, encode(health), mode=status.mode, safe_reason=status.safe_reason or None)
    for i, mode in enumerate(modes.LAW_MODES):
        b_nm = np.zeros(2) if mode == modes.LAW_WITHHELD else np.ones(2)
        law = FeedbackLaw(sender="linearizer", seq=i + 1, tick=0, board_id=0, A_rows=np.zeros((2, n_state)), b_nm=b_nm,
                          apply_tick=40, state_tick=0, mode=mode)  # fmt: skip
        bad += _carried(FeedbackLaw, encode(law), mode=mode)
    for status_name in modes.HEALTH_STATUSES:
        health = Health(sender="plant", seq=1, tick=0, node="plant", status=status_name, counters={})
        bad += _carried(Health, encode(health), status=status_name)
    return bad


def test_every_layer_spells_each_vocabulary_as_schema_modes():
    bad = _mismatch("schema BOARD_MODES", modes.BOARD_MODES, WIRE_BOARD_MODES)
    bad += _mismatch("schema SAFE_REASONS", modes.SAFE_REASONS, WIRE_SAFE_REASONS)
    bad += _mismatch("schema LAW_MODES", modes.LAW_MODES, WIRE_LAW_MODES)
    bad += _mismatch("schema HEALTH_STATUSES", modes.HEALTH_STATUSES, WIRE_HEALTH_STATUSES)
    bad += _firmware_ties() + _law_mode_ties() + _node_ties() + _result_ties()
    assert not bad, "vocabularies disagree:\n  " + "\n  ".join(bad)


# Firmware numbers: boards/config.py is their home; any other module defining one is a second copy.
FIRMWARE_NUMBERS = ("TICK_HZ", "TICK_S", "KT_NM_PER_A", "GEAR_RATIO", "CURRENT_LIMIT_A", "TORQUE_LIMIT_NM",
                    "PUBLISH_EVERY_TICKS", "RING_HOP_TICKS", "VELOCITY_CUTOFF_HZ", "LAW_TIMEOUT_S", "PEER_STALE_S",
                    "LAW_TIMEOUT_TICKS", "PEER_STALE_TICKS", "SAFE_DAMPING_NMS_PER_RAD",
                    "JOINT_VELOCITY_LIMIT_RAD_S")  # fmt: skip
HOME = REPO / "boards" / "config.py"


def _module_level_definitions(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        for target in targets:
            for leaf in ast.walk(target):
                if isinstance(leaf, ast.Name):
                    names.add(leaf.id)
    return names


def test_each_firmware_number_has_one_home():
    home = _module_level_definitions(HOME)
    assert set(FIRMWARE_NUMBERS) <= home, f"boards/config.py lacks {sorted(set(FIRMWARE_NUMBERS) - home)}"
    copies = []
    for package in ("schema", "boards", "dynamics", "nodes"):
        for path in sorted((REPO / package).rglob("*.py")):
            if path != HOME:
                copies += [f"{path.relative_to(REPO)}: {n}" for n in sorted(_module_level_definitions(path) & set(FIRMWARE_NUMBERS))]
    assert not copies, f"firmware numbers defined outside boards/config.py (import them instead): {copies}"
    # The plant's actuator and the run configuration reach the firmware's defaults by their own routes.
    assert ActuatorParams().torque_limit_nm == fw.TORQUE_LIMIT_NM
    run_fw = RunConfig(duration_s=1.0).firmware_config()
    assert run_fw == fw.FirmwareConfig(joint_index=run_fw.joint_index), "RunConfig's defaults differ from FirmwareConfig's"

