"""State machine states, fault bits and command result codes.

The numeric values are part of the CAN protocol: they match the value tables in
``dbc/sandbot.dbc`` (a test checks that they do).
"""

from enum import IntEnum, IntFlag


class State(IntEnum):
    BOOT = 0
    IDLE = 1  # PWM 0
    STAND = 2  # legs driven at bounded speed to the clock's starting posture; clock frozen
    RUN = 3  # clock running
    STOPPING = 4  # clock runs on to the end of the cycle, then STAND (watchdog: FAULT)
    FAULT = 5  # PWM 0, latched until cleared (MODE_CMD IDLE)


class ModeRequest(IntEnum):
    """Values of MODE_CMD's requested state."""

    IDLE = 1  # from STAND; from FAULT it clears the latched faults
    STAND = 2  # from IDLE
    RUN = 3  # from STAND
    STOP = 4  # from RUN: STOPPING, then STAND


class Fault(IntFlag):
    NONE = 0
    STALL = 1 << 0  # tracking error above stall_error_rad for stall_time_s or longer
    ENCODER_JUMP = 1 << 1  # an impossible count change in one tick
    ESTOP = 1 << 2
    WATCHDOG = 1 << 3  # no HOST_HEARTBEAT within the timeout in STAND, RUN or STOPPING


def fault_names(faults: int) -> list[str]:
    """Names of the fault bits set in ``faults``, lowest bit first."""
    return [f.name for f in Fault if f and f & faults and f.name]


class ResultCode(IntEnum):
    """CMD_ACK result codes: ACCEPTED, or the reason a command was rejected."""

    ACCEPTED = 0
    BAD_CRC = 1
    BAD_SEQUENCE = 2  # stale or repeated sequence counter
    BAD_DLC = 3
    THETA_S_OUT_OF_RANGE = 4  # allowed [0, 2] rad
    THETA_0_OUT_OF_RANGE = 5  # allowed [-2, 2] rad
    DUTY_OUT_OF_RANGE = 6  # allowed [0.05, 0.95]
    OMEGA_OUT_OF_RANGE = 7  # allowed (0, 20] rad/s
    LEG_SPEED_TOO_HIGH = 8  # fast- or slow-phase leg speed above the configured maximum
    CONFIG_OUT_OF_RANGE = 9
    WRONG_STATE = 10  # not allowed in the current state
    UNKNOWN_COMMAND = 11
    VALUE_OUT_OF_RANGE = 12  # any other field outside its table or range
    BAD_SESSION = 13  # another boot's frame, or a host that never read the session nonce
