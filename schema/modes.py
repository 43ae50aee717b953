"""Closed vocabularies carried in messages: board modes, SAFE reasons, law modes, health statuses.

This is their one home: boards/state.py numbers the board modes and SAFE reasons in this order (the code a
board's status row holds is the index here), and the linearizer builds the LINEARIZER_MODES. Recordings
carry these strings, so renaming one breaks every recording made before; tests/test_vocabularies.py ties
every layer to this module and pins the strings.
"""

from __future__ import annotations

# Board mode (BoardState.mode, a board's Health.mode); the firmware's code is the index.
# IDLE: never armed since boot; ARMED: applying a law; SAFE: latched.
MODE_IDLE = "idle"
MODE_ARMED = "armed"
MODE_SAFE = "safe"
BOARD_MODES: tuple[str, ...] = (MODE_IDLE, MODE_ARMED, MODE_SAFE)

# Why a board latched SAFE (BoardState.safe_reason); the firmware's code is the index.
# Empty exactly when the mode is not SAFE.
SAFE_NONE = ""
SAFE_LAW_TIMEOUT = "law_timeout"  # no valid law within the watchdog timeout
SAFE_STALE_PEER = "stale_peer"  # a peer's ring state went stale past the threshold
SAFE_LIMIT = "limit"  # a position, velocity or current limit was violated
SAFE_DISARMED = "disarmed"  # the linearizer sent ArmCommand(arm=False)
SAFE_STALE_IMU = "stale_imu"  # a floating robot's IMU went stale, and imu_stale_action is "safe"
SAFE_REASONS: tuple[str, ...] = (SAFE_NONE, SAFE_LAW_TIMEOUT, SAFE_STALE_PEER, SAFE_LIMIT, SAFE_DISARMED,
                                 SAFE_STALE_IMU)

# How the linearizer built a FeedbackLaw (FeedbackLaw.mode).
LAW_INTERP = "interp"  # A = dtau/dx, the paper's method
LAW_ZOH = "zoh"  # A = 0: torque held between controller evaluations (the paper's baseline)
LAW_DIAG = "diag"  # per-joint blocks only: the stock joint-impedance baseline
LAW_RICCATI = "riccati"  # A = −K₀, an MPC solver's own Riccati gain (controllers/mpc.py)
LAW_LOCAL = "local"  # each board's rows keep only its own joints' columns: a law without the ring
LAW_INTERP_NO_IMU = "interp-no-imu"  # a floating robot's interp with the IMU's θ and ω columns zeroed
# No law for this apply tick (the linearization was rejected): A_rows = 0, b = 0, never applied. A lockstep
# board stops waiting for the tick and keeps its current law; its watchdog decides, as in-process.
LAW_WITHHELD = "withheld"
# The modes a linearizer builds laws in (RunConfig.mode, `--modes`); a withheld law is no mode to choose.
LINEARIZER_MODES: tuple[str, ...] = (LAW_INTERP, LAW_ZOH, LAW_DIAG, LAW_RICCATI, LAW_LOCAL, LAW_INTERP_NO_IMU)
LAW_MODES: tuple[str, ...] = (*LINEARIZER_MODES, LAW_WITHHELD)

# Node health (Health.status).
STATUS_STARTING = "starting"
STATUS_OK = "ok"
STATUS_DEGRADED = "degraded"  # running, but counting rejections, overruns or late laws
STATUS_SAFE = "safe"  # a board holding the safe law
STATUS_STOPPING = "stopping"
STATUS_FAULT = "fault"
HEALTH_STATUSES: tuple[str, ...] = (
    STATUS_STARTING,
    STATUS_OK,
    STATUS_DEGRADED,
    STATUS_SAFE,
    STATUS_STOPPING,
    STATUS_FAULT,
)
