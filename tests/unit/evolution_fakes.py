"""What the evolution servicer's unit tests stand in for gRPC: a servicer context whose abort raises."""

from __future__ import annotations

import grpc


class Aborted(Exception):
    """Raised by :meth:`Context.abort_with_status`; carries the ``grpc.Status`` the servicer aborted with."""


class Context:
    """What the servicer uses of a grpc.ServicerContext."""

    def peer(self) -> str:
        return "ipv4:127.0.0.1:1"

    def abort_with_status(self, status: grpc.Status) -> None:
        raise Aborted(status)
