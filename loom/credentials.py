"""What a client brings to a secured Loom service: the project CA, its own certificate, a bearer token.

    Credentials.from_env()          # LOOM_TLS_CA, LOOM_TLS_CERT, LOOM_TLS_KEY, LOOM_TOKEN
    channel("10.0.0.5:50051", Credentials(ca="ca.crt", token=t), server_name="solver")

With a CA the channel speaks TLS and checks that the server holds a certificate
of that CA for ``server_name`` — the identity of the service it means to reach
(``solver``, a model's name), whatever address it is at.  A certificate and key
make it mutual TLS (services; people who hold one); a token is sent as
``authorization: Bearer ...`` with every call.  With no CA the channel is
plaintext, which Loom's servers accept on loopback only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

from ._exceptions import LoomError


@dataclass(frozen=True)
class Credentials:
    #: The project CA's certificate (PEM): TLS on, servers checked against it.
    ca: str = ""
    #: This client's certificate and key (PEM), for mutual TLS.
    cert: str = ""
    key: str = ""
    #: A bearer token (``loom token create``), for people and CI.
    token: str = ""

    @property
    def tls(self) -> bool:
        return bool(self.ca)

    @classmethod
    def from_env(cls, **given: str) -> Credentials:
        """``given`` where not empty, else ``LOOM_TLS_CA``, ``LOOM_TLS_CERT``, ``LOOM_TLS_KEY``, ``LOOM_TOKEN``."""
        env = {"ca": "LOOM_TLS_CA", "cert": "LOOM_TLS_CERT", "key": "LOOM_TLS_KEY", "token": "LOOM_TOKEN"}
        return cls(**{k: given.get(k) or os.environ.get(v, "") for k, v in env.items()})

    def with_defaults(self, other: Credentials) -> Credentials:
        """These credentials, with every empty field taken from ``other``."""
        return replace(self, **{k: getattr(self, k) or getattr(other, k) for k in ("ca", "cert", "key", "token")})

    def read(self) -> tuple[bytes, bytes | None, bytes | None]:
        """(CA, key, certificate) as bytes; LoomError naming the file that cannot be read."""
        if bool(self.cert) != bool(self.key):
            raise LoomError("a client certificate needs its key and a key its certificate (--tls-cert and --tls-key)")

        def _read(path: str, what: str) -> bytes:
            try:
                return Path(path).read_bytes()
            except OSError as exc:
                raise LoomError(f"cannot read the {what} {path}: {exc.strerror}") from None

        return (_read(self.ca, "CA certificate"), _read(self.key, "key") if self.key else None,
                _read(self.cert, "certificate") if self.cert else None)
