"""Who may do what on the dashboard: the command token, its file, and the Host check.

Commands need ``Authorization: Bearer TOKEN``; the token is random, made at each start and
written 0600 beside the control socket (``http.token``), removed at shutdown. Reads need nothing
on a loopback address (only this machine reaches it; the Host header must then name loopback
too, so a web page elsewhere cannot read it through a DNS name that points here), and need the
token on any other address.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import os
import secrets
from pathlib import Path

TOKEN_NAME = "http.token"


def token_path(socket_path: Path) -> Path:
    """Where the token of a daemon with this control socket is written."""
    return socket_path.parent / TOKEN_NAME


class TokenFile:
    """A fresh token in a file only its owner reads: ``write()`` once, ``remove()`` at the end
    (only the file this one wrote: a newer daemon may have replaced it)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.token = secrets.token_urlsafe(32)
        self._inode: int | None = None

    def write(self) -> None:
        """Write the token (mode 0600 from the start, replacing a stale file atomically);
        ``OSError`` if it cannot be written."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        temporary = self.path.with_name(f".{self.path.name}.{os.getpid()}")
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()  # left by a process of the same pid
        # O_EXCL: a fresh file, never through a link someone put there (a shared /tmp).
        fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.fchmod(fd, 0o600)  # whatever the umask, whatever was there
            os.write(fd, self.token.encode() + b"\n")
            self._inode = os.fstat(fd).st_ino
        finally:
            os.close(fd)
        os.replace(temporary, self.path)

    def remove(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            if self._inode is not None and os.stat(self.path).st_ino == self._inode:
                self.path.unlink()
        self._inode = None

    def matches(self, authorization: str | None) -> bool | None:
        """Whether an ``Authorization`` header carries this token (None: no bearer token)."""
        scheme, _, given = (authorization or "").partition(" ")
        if scheme.lower() != "bearer" or not given.strip():
            return None
        return hmac.compare_digest(given.strip().encode(), self.token.encode())


def loopback_host(host_header: str | None) -> bool:
    """Whether a Host header names this machine's loopback (``localhost``, 127.0.0.0/8,
    ``[::1]``), with or without a port."""
    if not host_header:
        return False
    host = host_header.strip()
    if host.startswith("["):
        host = host[1 : host.find("]")] if "]" in host else ""
    elif host.count(":") == 1:
        host = host.partition(":")[0]
    if host.lower() in ("localhost", "localhost."):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
