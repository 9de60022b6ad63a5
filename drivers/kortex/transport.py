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


def tcp_probe(ip: str, port: int, timeout_s: float) -> None:
    """kortex_api's TCPTransport.connect has no timeout: check reachability ourselves."""
    with socket.create_connection((ip, port), timeout=timeout_s):
        pass


def load_kortex_api() -> KortexApi:
    """The real ``kortex_api`` (lazily imported); ConfigError saying what to install."""
    try:
        from kortex_api.autogen.client_stubs.BaseClientRpc import BaseClient
        from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
        from kortex_api.autogen.messages import Base_pb2, Session_pb2
        from kortex_api.Exceptions.KServerException import KServerException
        from kortex_api.RouterClient import RouterClient, RouterClientSendOptions
        from kortex_api.SessionManager import SessionManager
        from kortex_api.TCPTransport import TCPTransport
    except ImportError as exc:
        raise ConfigError(f"{INSTALL_HINT} [{exc}]") from None
    except TypeError as exc:  # generated _pb2 modules under protobuf >= 4
        raise ConfigError(f"{INSTALL_HINT} [protobuf too new: {str(exc).splitlines()[0]}]") from None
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
    )
