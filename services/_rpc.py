"""One way every servicer ends a call that failed: :func:`rpc`, a decorator for each RPC method.

A Loom error raised by the domain becomes its gRPC status (code, message and
ErrorInfo, from :mod:`loom._status`); anything else is a bug, logged with its
traceback and reported as INTERNAL naming the RPC, so a call never ends with
OK and no result, nor with a stack trace on the wire.  Works for unary and
server-streaming methods alike.
"""

from __future__ import annotations

import functools
import inspect
import logging
from collections.abc import Callable
from typing import Any, TypeVar

from loom._exceptions import LoomError
from loom._status import abort

log = logging.getLogger("loom.rpc")
F = TypeVar("F", bound=Callable[..., Any])


def _internal(name: str, exc: Exception) -> LoomError:
    log.exception("%s failed", name)
    return LoomError(f"{name} failed: {type(exc).__name__}: {exc}")


def rpc(method: F) -> F:
    """Map the exceptions of one servicer method to gRPC statuses."""
    name = method.__name__
    if inspect.isgeneratorfunction(method):
        @functools.wraps(method)
        def stream(self, request, context):  # noqa: ANN001, ANN202
            try:
                yield from method(self, request, context)
            except LoomError as exc:
                abort(context, exc)
            except Exception as exc:  # noqa: BLE001 - a bug: still a status, never a bare traceback
                if not context.is_active():
                    return
                abort(context, _internal(name, exc))
        return stream  # type: ignore[return-value]

    @functools.wraps(method)
    def unary(self, request, context):  # noqa: ANN001, ANN202
        try:
            return method(self, request, context)
        except LoomError as exc:
            abort(context, exc)
        except Exception as exc:  # noqa: BLE001
            abort(context, _internal(name, exc))
    return unary  # type: ignore[return-value]
