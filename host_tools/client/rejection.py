"""A board's refusal in words: the board's state and what to do about it.

The CMD_ACK carries the result, the state the board was in, whether it holds a gait, and
for some results the limit (LEG_SPEED_TOO_HIGH: MaxLegSpeed) or the refused signal
(CONFIG_OUT_OF_RANGE, VALUE_OUT_OF_RANGE). :func:`explain` turns that into the sentence an
operator needs: the allowed range, or the next step (in FAULT: run ``sandbot clear``). An
ADAPT_CMD's range codes name a box bound (lo > hi) or a step, told apart by the page the
client sent (the ack's ``values``); :func:`rejected` makes it the :class:`~host_tools.errors.CommandRejected` the client raises.
"""

from __future__ import annotations

from firmware.states import Fault, ModeRequest, ResultCode, State, fault_names
from host_tools.client import frames as hp
from host_tools.errors import CommandRejected

RC = ResultCode
_LABELS = hp.GAIT_LABELS | hp.PD_LABELS | hp.LIMITS_LABELS | hp.COMM_LABELS | hp.ADAPT_LABELS
#: where each mode request is allowed from (firmware.staging.ALLOWED_REQUESTS)
_ALLOWED_FROM = {
    ModeRequest.IDLE: "IDLE, STAND or FAULT",
    ModeRequest.STAND: "IDLE (or RUN, to stop standing)",
    ModeRequest.RUN: "STAND, with a gait accepted",
    ModeRequest.STOP: "IDLE, STAND, RUN or STOPPING",
}
_RANGE_SIGNAL = {
    RC.THETA_S_OUT_OF_RANGE: "ThetaS",
    RC.THETA_0_OUT_OF_RANGE: "Theta0",
    RC.DUTY_OUT_OF_RANGE: "DutyCycle",
    RC.OMEGA_OUT_OF_RANGE: "Omega",
}


def _range_text(message: str, signal: str) -> str:
    lo, hi, unit = hp.signal_range(message, signal)
    unit = f" {unit}" if unit and unit not in ("count", "enum") else ""
    return f"{_LABELS.get(signal, signal)} must be in [{lo:g}, {hi:g}]{unit}"


#: ADAPT_CMD: the variable a range code names -> its box bounds' and its step's signals
_ADAPT_SIGNALS = {
    RC.THETA_S_OUT_OF_RANGE: ("AdaptThetaSLo", "AdaptThetaSHi", "AdaptStepThetaS"),
    RC.THETA_0_OUT_OF_RANGE: ("AdaptTheta0Lo", "AdaptTheta0Hi", "AdaptStepTheta0"),
    RC.DUTY_OUT_OF_RANGE: ("AdaptDutyLo", "AdaptDutyHi", "AdaptStepDuty"),
}


def _explain_adapt(ack: hp.Ack) -> str | None:
    """ADAPT_CMD's refusals (None: the common words apply): which bound or step, its
    allowed range, or what the mode needs first. ``ack.values`` (the sent frame) names the
    page and its values."""
    r, v = ack.result, ack.values
    box_page = "theta_s_lo" in v
    if r in _ADAPT_SIGNALS:
        lo_sig, hi_sig, step_sig = _ADAPT_SIGNALS[r]
        lo, hi = _LABELS[lo_sig], _LABELS[hi_sig]
        step = _range_text("ADAPT_CMD", step_sig)
        if lo not in v:  # a theta code for page DUTY_STEPS: its step
            return step
        low, high, unit = hp.signal_range("ADAPT_CMD", lo_sig)
        unit = f" {unit}" if unit != "fraction" else ""
        got = f" (got {v[lo]:g} > {v[hi]:g})" if v[lo] > v[hi] else ""
        bounds = f"{lo} and {hi} must be in [{low:g}, {high:g}]{unit} with {lo} <= {hi}{got}"
        if got or r != RC.DUTY_OUT_OF_RANGE:
            return bounds
        return f"{bounds}, and {step}"  # d_c's bounds and step share page DUTY_STEPS
    if r == RC.VALUE_OUT_OF_RANGE and ack.signal is None:
        return (
            "the gait in use must lie inside the box: widen the box (theta_s, theta_0, d_c) "
            "or set a gait inside it first"
        )
    if r == RC.WRONG_STATE and ack.state != State.FAULT:
        if box_page:
            return (
                "the box is fixed while the adaptive mode runs: leave the mode first "
                "(set_adaptive(False)), then set the box and enter again"
            )
        return (
            f"the adaptive mode is entered in RUN or STAND (board in {ack.state.name}), with "
            "no gait waiting to be applied and the mode not already on: `sandbot start` first"
        )
    return None


def explain(message_name: str, ack: hp.Ack) -> str:
    """What the rejection means and what to do next, in one sentence."""
    r, state = ack.result, ack.state
    if state == State.FAULT and r == RC.WRONG_STATE:
        return "the board is in FAULT: run `sandbot clear` first (then `sandbot start` again)"
    if message_name == "ADAPT_CMD" and (adapt := _explain_adapt(ack)) is not None:
        return adapt
    if r == RC.WRONG_STATE:
        if message_name.startswith("CONFIG_"):
            return (
                f"configuration is accepted only in IDLE (board in {state.name}): "
                "`sandbot stop` brings the board to rest in IDLE"
            )
        if message_name == "MODE_CMD":
            req = ack.values.get("requested_state")
            if req is not None:
                request = ModeRequest(int(req))
                if request == ModeRequest.RUN and not ack.has_gait:
                    return "no gait accepted yet: run `sandbot gait set` first"
                return f"{request.name} is allowed from {_ALLOWED_FROM[request]} only"
        return f"not allowed in {state.name}"
    if r == RC.LEG_SPEED_TOO_HIGH:
        limit = f"{ack.max_leg_speed:g} rad/s" if ack.max_leg_speed is not None else "the limit"
        need = ""
        v = ack.values
        if {"theta_s", "d_c", "omega"} <= v.keys() and 0 < v["d_c"] < 1:
            from firmware.config import Gait

            g = Gait(v["theta_s"], v.get("theta_0", 0.0), v["d_c"], v["omega"])
            need = f" (slow phase {g.omega_s:.3g}, fast phase {g.omega_f:.3g} rad/s)"
        return (
            f"the gait's leg speed{need} exceeds the board's max_leg_speed {limit}: lower "
            "omega, or raise it (`sandbot config set max_leg_speed_rad_s=...`, in IDLE)"
        )
    if r in _RANGE_SIGNAL:
        return _range_text(message_name, _RANGE_SIGNAL[r])
    if r in (RC.CONFIG_OUT_OF_RANGE, RC.VALUE_OUT_OF_RANGE):
        if ack.signal is not None:
            text = _range_text(message_name, ack.signal)
            if ack.signal == "StandSpeed":
                text += " and at most max_leg_speed"
            return f"{text} (the board's own limits)"
        return "a value is outside what the board accepts"
    if r == RC.BAD_SESSION:
        return (
            "the frame belongs to another session (another boot, or a host that never read "
            "BOARD_INFO SESSION): read the session nonce, then send again"
        )
    if r in (RC.BAD_CRC, RC.BAD_DLC):
        return "the frame arrived damaged (a transport problem): try again"
    if r == RC.BAD_SEQUENCE:
        return "another host sent the same command type at the same moment: try again"
    if r == RC.UNKNOWN_COMMAND:
        return "the board does not know this command (firmware and DBC versions differ?)"
    return r.name


def rejected(message_name: str, ack: hp.Ack) -> CommandRejected:
    """The :class:`~host_tools.errors.CommandRejected` for the board's ``ack`` to a
    ``message_name`` command, its detail :func:`explain`'s sentence."""
    return CommandRejected(message_name, ack, explain(message_name, ack))


def state_text(st: hp.Status | None) -> str:
    """``FAULT (ESTOP, WATCHDOG)``, ``RUN`` or ``unknown (no STATUS)``."""
    if st is None:
        return "unknown (no STATUS)"
    names = fault_names(st.faults)
    return f"{st.state.name} ({', '.join(names)})" if names else st.state.name


_FAULT_CAUSES = {
    Fault.ESTOP: "an ESTOP, from this or another host",
    Fault.WATCHDOG: (
        "heartbeats too rare for the board's clock: a stalled host, or an emulator "
        "running faster than real time (emulate --lockstep)"
    ),
    Fault.STALL: "a leg could not follow its trajectory",
    Fault.ENCODER_JUMP: "an encoder reading jumped",
}


def cause_text(st: hp.Status) -> str:
    """The likely reason for a state a command did not ask for, as `` (...)``; the STATUS
    is one sent after the command (ordered by the board's tick)."""
    if st.state == State.STOPPING:
        return " (a STOP from another host, or the watchdog)"
    if st.state == State.STAND:
        return " (the RUN was dropped: a STOP, an IDLE or a fault came first)"
    if st.state == State.IDLE:
        return " (stopped from elsewhere: a STOP or IDLE from another host)"
    if st.state == State.FAULT:
        causes = [text for bit, text in _FAULT_CAUSES.items() if bit in st.faults]
        return f" ({'; '.join(causes)})" if causes else ""
    return ""
