"""The dashboard's token: one comparison for the REST API and the 3D views' relay."""

from __future__ import annotations

import hashlib
import secrets


def token_matches(given: str | None, token: str | None) -> bool:
    """Whether ``given`` is the server's ``token`` (always, when the server has none); in
    constant time, on the UTF-8 bytes (``compare_digest`` refuses non-ASCII strings)."""
    if token is None:
        return True
    return given is not None and secrets.compare_digest(given.encode(), token.encode())


def cookie_value(token: str) -> str:
    """What the relay's cookie holds: a digest of the token, never the token itself."""
    return hashlib.sha256(f"cm4rasse-view:{token}".encode()).hexdigest()
