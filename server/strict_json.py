"""Request bodies parsed as strict JSON (RFC 8259): a non-finite number (``NaN``,
``Infinity``, or one too large for a float, such as ``1e999``) is no JSON, and gets the 422 of
any body that does not parse. Python's ``json.loads`` would pass it on to the models, and the
validation error's echo of it would then fail to encode (a 500)."""

from __future__ import annotations

import json
import math

from fastapi.routing import APIRoute
from starlette.requests import Request


class NonFinite(ValueError):
    """A number JSON cannot hold."""


def _constant(name: str) -> float:
    raise NonFinite(f"{name} is not a JSON number")


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise NonFinite(f"{text} is too large for a number")
    return value


def loads(body: bytes | str) -> object:
    """``json.loads`` refusing non-finite numbers with a :class:`json.JSONDecodeError`."""
    try:
        return json.loads(body, parse_constant=_constant, parse_float=_finite)
    except NonFinite as e:
        doc = body.decode(errors="replace") if isinstance(body, bytes) else body
        raise json.JSONDecodeError(str(e), doc, 0) from None


class StrictJSONRequest(Request):
    """A request whose ``json()`` is :func:`loads`."""

    async def json(self) -> object:
        if not hasattr(self, "_json"):
            self._json = loads(await self.body())
        return self._json


class StrictJSONRoute(APIRoute):
    """A route that parses its body with :func:`loads` (FastAPI's ``route_class``)."""

    def get_route_handler(self):
        handler = super().get_route_handler()

        async def strict(request: Request):
            return await handler(StrictJSONRequest(request.scope, request.receive))

        return strict
