"""The transport seam of the Kortex adapter: the part of ``kortex_api`` it uses.

:class:`KortexApi` names the handful of ``kortex_api`` objects the adapter
(:mod:`drivers.kortex.adapter`) calls: ``TCPTransport``, ``RouterClient``,
``RouterClientSendOptions``, ``SessionManager``, ``BaseClient``,
``BaseCyclicClient``, ``Base_pb2``, ``Session_pb2``, ``KServerException``,
plus a reachability probe. The real package fills it (:func:`load_kortex_api`,
imported lazily: it is not on PyPI) and so does the fake
(:func:`drivers.kortex.fake.make_api`). The adapter and the fake both depend
on this module; neither depends on the other's internals.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from spjctl.config import ConfigError

INSTALL_HINT = (
    "driver kortex needs Kinova's kortex_api package, which is not on PyPI: download the kortex_api "
    "wheel from Kinova's Kortex releases (github.com/Kinovarobotics/kortex) and run "
    "`pip install kortex_api-<version>-py3-none-any.whl protobuf==3.20.3` (Python >= 3.10 needs protobuf 3.20)"
)


@dataclass(frozen=True)
class KortexApi:
    """The part of ``kortex_api`` the adapter uses (the transport seam)."""

    name: str
    TCPTransport: Any
    RouterClient: Any
    RouterClientSendOptions: Any
    SessionManager: Any
    BaseClient: Any
    BaseCyclicClient: Any
    Base_pb2: Any
    Session_pb2: Any
    KServerException: type[BaseException]
    #: probe(ip, port, timeout_s): return when something answers, raise OSError otherwise.
    probe: Callable[[str, int, float], None]
    #: ``Errors_pb2`` (``SubErrorCodes.Name``), when the package has it.
    Errors_pb2: Any = None
    #: ``Common_pb2`` (``ArmState.Name``), when the package has it.
    Common_pb2: Any = None
    #: The vision module's services (intrinsics of the colour sensor), when there are any.
    DeviceManagerClient: Any = None
    VisionConfigClient: Any = None
    DeviceConfig_pb2: Any = None
    VisionConfig_pb2: Any = None


def tcp_probe(ip: str, port: int, timeout_s: float) -> None:
    """kortex_api's TCPTransport.connect has no timeout: check reachability ourselves."""
    with socket.create_connection((ip, port), timeout=timeout_s):
        pass


def load_kortex_api() -> KortexApi:
    """The real ``kortex_api`` (lazily imported); ConfigError saying what to install."""
    try:
        from kortex_api.autogen.client_stubs.BaseClientRpc import BaseClient
        from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
        from kortex_api.autogen.messages import Base_pb2, Common_pb2, Errors_pb2, Session_pb2
        from kortex_api.Exceptions.KServerException import KServerException
        from kortex_api.RouterClient import RouterClient, RouterClientSendOptions
        from kortex_api.SessionManager import SessionManager
        from kortex_api.TCPTransport import TCPTransport
    except ImportError as exc:
        raise ConfigError(f"{INSTALL_HINT} [{exc}]") from None
    except TypeError as exc:  # generated _pb2 modules under protobuf >= 4
        raise ConfigError(f"{INSTALL_HINT} [protobuf too new: {str(exc).splitlines()[0]}]") from None
    try:  # the same wheel; only the camera needs them
        from kortex_api.autogen.client_stubs.DeviceManagerClientRpc import DeviceManagerClient
        from kortex_api.autogen.client_stubs.VisionConfigClientRpc import VisionConfigClient
        from kortex_api.autogen.messages import DeviceConfig_pb2, VisionConfig_pb2
    except ImportError:
        DeviceManagerClient = VisionConfigClient = DeviceConfig_pb2 = VisionConfig_pb2 = None
    return KortexApi(
        name="kortex_api",
        TCPTransport=TCPTransport,
        RouterClient=RouterClient,
        RouterClientSendOptions=RouterClientSendOptions,
        SessionManager=SessionManager,
        BaseClient=BaseClient,
        BaseCyclicClient=BaseCyclicClient,
        Base_pb2=Base_pb2,
        Session_pb2=Session_pb2,
        KServerException=KServerException,
        probe=tcp_probe,
        Errors_pb2=Errors_pb2,
        Common_pb2=Common_pb2,
        DeviceManagerClient=DeviceManagerClient,
        VisionConfigClient=VisionConfigClient,
        DeviceConfig_pb2=DeviceConfig_pb2,
        VisionConfig_pb2=VisionConfig_pb2,
    )


#: Errors_pb2.SubErrorCodes the adapter may meet, by value (Kinova's API reference,
#: ``api_python/doc/markdown/enums/Api/SubErrorCodes.md``): names for when the wheel is absent.
SUB_ERROR_NAMES: dict[int, str] = {
    0: "SUB_ERROR_NONE",
    1: "METHOD_FAILED",
    2: "UNIMPLEMENTED",
    3: "INVALID_PARAM",
    4: "UNSUPPORTED_SERVICE",
    5: "UNSUPPORTED_METHOD",
    6: "TOO_LARGE_ENCODED_FRAME_BUFFER",
    7: "FRAME_ENCODING_ERR",
    8: "FRAME_DECODING_ERR",
    9: "INCOMPATIBLE_HEADER_VERSION",
    10: "UNSUPPORTED_FRAME_TYPE",
    11: "UNREGISTERED_NOTIFICATION_RECEIVED",
    12: "INVALID_SESSION",
    13: "PAYLOAD_DECODING_ERR",
    14: "UNREGISTERED_FRAME_RECEIVED",
    15: "INVALID_PASSWORD",
    16: "USER_NOT_FOUND",
    17: "ENTITY_NOT_FOUND",
    18: "ROBOT_MOVEMENT_IN_PROGRESS",
    19: "ROBOT_NOT_MOVING",
    20: "NO_MORE_STORAGE_SPACE",
    21: "ROBOT_NOT_READY",
    22: "ROBOT_IN_FAULT",
    23: "ROBOT_IN_MAINTENANCE",
    24: "ROBOT_IN_UPDATE_MODE",
    25: "ROBOT_IN_EMERGENCY_STOP",
    26: "SINGLE_LEVEL_SERVOING",
    27: "LOW_LEVEL_SERVOING",
    48: "VALUE_IS_ABOVE_MAXIMUM",
    49: "VALUE_IS_BELOW_MINIMUM",
    50: "DEVICE_DISCONNECTED",
    51: "DEVICE_NOT_READY",
    52: "INVALID_DEVICE",
    53: "SAFETY_THRESHOLD_REACHED",
    54: "INVALID_USER_SESSION_ACCESS",
    55: "CONTROL_MANUAL_STOP",
    56: "CONTROL_OUTSIDE_WORKSPACE",
    57: "CONTROL_ACTUATOR_COUNT_MISMATCH",
    58: "CONTROL_INVALID_DURATION",
    59: "CONTROL_INVALID_SPEED",
    60: "CONTROL_LARGE_SPEED",
    61: "CONTROL_INVALID_ACCELERATION",
    64: "CONTROL_WRONG_MODE",
    65: "CONTROL_JOINT_POSITION_LIMIT",
    72: "CONTROL_UNINITIALIZED",
    74: "CONTROL_UNDEFINED",
    75: "WRONG_SERVOING_MODE",
    76: "CONTROL_WRONG_STARTING_SPEED",
    108: "ROUTER_UNVAILABLE",  # sic: Kinova's spelling
    130: "SESSION_NOT_IN_CONTROL",
    131: "METHOD_TIMEOUT",
}


def sub_code_name(sub: int, errors_pb2: Any = None) -> str:
    """The SubErrorCodes name of ``sub``: the wheel's own enum when given, else the table."""
    if errors_pb2 is not None:
        try:
            return str(errors_pb2.SubErrorCodes.Name(int(sub)))
        except (ValueError, AttributeError, TypeError):
            pass  # a code newer than the wheel, or no enum: fall back to the table
    return SUB_ERROR_NAMES.get(int(sub), f"UNKNOWN_SUB_ERROR_{int(sub)}")


#: Common_pb2.ArmState (Kinova's API reference, ``enums/Common/ArmState.md``).
ARM_STATE_NAMES: dict[int, str] = {
    0: "ARMSTATE_UNSPECIFIED",
    1: "ARMSTATE_BASE_INITIALIZATION",
    2: "ARMSTATE_IDLE",
    3: "ARMSTATE_INITIALIZATION",
    4: "ARMSTATE_IN_FAULT",
    5: "ARMSTATE_MAINTENANCE",
    6: "ARMSTATE_SERVOING_LOW_LEVEL",
    7: "ARMSTATE_SERVOING_READY",
    8: "ARMSTATE_SERVOING_PLAYING_SEQUENCE",
    9: "ARMSTATE_SERVOING_MANUALLY_CONTROLLED",
    255: "ARMSTATE_RESERVED",
}


def arm_state_name(state: int, common_pb2: Any = None) -> str:
    """The ArmState name of ``state``: the wheel's enum when given, else the table."""
    if common_pb2 is not None:
        try:
            return str(common_pb2.ArmState.Name(int(state)))
        except (ValueError, AttributeError, TypeError):
            pass
    return ARM_STATE_NAMES.get(int(state), f"UNKNOWN_ARM_STATE_{int(state)}")
