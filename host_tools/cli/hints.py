"""What a rejection means and what to do next, from the result code and the board's state.

The state rules are the firmware's (``firmware.staging.ALLOWED_REQUESTS``; a gait is
refused in FAULT); the ranges are the firmware's gait ranges and, for the leg speed, the
default configuration (the board may have been configured otherwise over CONFIG_LIMITS).
"""

from __future__ import annotations

from firmware.config import D_C_RANGE, OMEGA_MAX, THETA_0_RANGE, THETA_S_RANGE, FirmwareConfig
from firmware.states import Fault, ResultCode, State
from host_tools.client import CommandRejected
from host_tools.protocol import Status

#: the command a state is left by, as the operator types it
_NEXT_FROM = {
    State.FAULT: "run `sandbot clear` to clear the faults (to IDLE)",
    State.RUN: "run `sandbot stop` first (it stands at the end of the cycle)",
    State.STOPPING: "wait for STAND (the end of the cycle), then retry",
    State.BOOT: "wait for the board to finish booting, then retry",
}

_RANGES = {
    ResultCode.THETA_S_OUT_OF_RANGE: f"theta_s allowed [{THETA_S_RANGE[0]:g}, {THETA_S_RANGE[1]:g}] rad",
    ResultCode.THETA_0_OUT_OF_RANGE: f"theta_0 allowed [{THETA_0_RANGE[0]:g}, {THETA_0_RANGE[1]:g}] rad",
    ResultCode.DUTY_OUT_OF_RANGE: f"d_c allowed [{D_C_RANGE[0]:g}, {D_C_RANGE[1]:g}]",
    ResultCode.OMEGA_OUT_OF_RANGE: f"omega allowed (0, {OMEGA_MAX:g}] rad/s",
}


def fault_names(faults: Fault) -> list[str]:
    """Names of the fault bits set in ``faults``."""
    return [f.name for f in Fault if f and f in faults and f.name]


def state_text(st: Status | None) -> str:
    """``FAULT (ESTOP, WATCHDOG)``, ``RUN`` or ``unknown (no STATUS)``."""
    if st is None:
        return "unknown (no STATUS)"
    names = fault_names(st.faults)
    return f"{st.state.name} ({', '.join(names)})" if names else st.state.name


def _wrong_state(action: str, st: Status | None) -> str:
    if st is None:
        return "the board's state is unknown: run `sandbot status`"
    state = st.state
    if state in _NEXT_FROM and not (action == "stop" and state == State.STOPPING):
        return _NEXT_FROM[state]
    if action == "start" and state == State.IDLE:
        return "no gait accepted yet: run `sandbot gait set` first"
    if action == "start" and state == State.STAND:
        return "no gait accepted yet: run `sandbot gait set` first"
    if action == "stop":
        return "nothing to stop: the robot is not running"
    if action == "clear" and state == State.IDLE:
        return "nothing to clear: the board is already IDLE"
    return "run `sandbot status` to see what the board is doing"


def next_step(exc: CommandRejected, st: Status | None, action: str) -> str:
    """The advice for a rejection of ``action`` (a CLI command) in state ``st``."""
    reason = exc.reason
    if reason == ResultCode.WRONG_STATE:
        return _wrong_state(action, st)
    if reason in _RANGES:
        return _RANGES[reason]
    if reason == ResultCode.LEG_SPEED_TOO_HIGH:
        limit = FirmwareConfig().max_leg_speed
        return (
            f"a leg would turn faster than max_leg_speed ({limit:g} rad/s by default): "
            "lower --omega, or pick theta_s and d_c with slower fast and slow phases"
        )
    if reason == ResultCode.BAD_SEQUENCE:
        return "another host session used this command's counter: retry"
    if reason in (ResultCode.BAD_CRC, ResultCode.BAD_DLC):
        return "the frame was corrupted on the bus: retry"
    return "run `sandbot status` to see what the board holds"


def explain_rejection(exc: CommandRejected, st: Status | None, action: str) -> str:
    """One line: the rejection, the board's state, the next step.

    A client whose rejections already carry them (``exc.detail``, from the board's CMD_ACK)
    is taken at its word; otherwise they are worked out here from the latest STATUS.
    """
    if getattr(exc, "detail", None):
        faults = fault_names(st.faults) if st is not None and st.state == State.FAULT else []
        return f"{exc} (faults: {', '.join(faults)})" if faults else str(exc)
    return f"{exc}; board is {state_text(st)}: {next_step(exc, st, action)}"
