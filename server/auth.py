"""The dashboard's token: one comparison for every route and websocket, and the session
cookie that stands for it."""

from __future__ import annotations

import hashlib
import hmac
import secrets


def token_matches(given: str | None, token: str | None) -> bool:
    """Whether ``given`` is the server's ``token`` (always, when the server has none); in
    constant time, on the UTF-8 bytes (``compare_digest`` refuses non-ASCII strings)."""
    if token is None:
        return True
    return given is not None and secrets.compare_digest(given.encode(), token.encode())


def cookie_value(token: str, run_key: bytes) -> str:
    """What the session cookie holds: a digest of the token keyed by the server run's own
    random ``run_key``, never the token itself, and void once that run ends."""
    return hmac.new(run_key, f"cm4rasse-session:{token}".encode(), hashlib.sha256).hexdigest()
