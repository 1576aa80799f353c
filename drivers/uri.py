"""Reading the query of a driver's URI: every key known, every value checked, each error a
UriError that names the URI, the key and what was expected."""

from __future__ import annotations

import ipaddress
from urllib.parse import SplitResult, parse_qs, urlsplit

from drivers.errors import UriError


class Query:
    """The parameters of `uri` (its scheme must be `scheme`), restricted to `known`."""

    def __init__(self, uri: str, scheme: str, known: set[str]) -> None:
        self.uri = uri
        self.parts: SplitResult = urlsplit(uri)
        if self.parts.scheme.lower() != scheme:
            raise UriError(f"{uri}: not a {scheme}:// URI")
        self.values = {k: v[-1] for k, v in parse_qs(self.parts.query, True).items()}
        unknown = sorted(set(self.values) - known)
        if unknown:
            raise UriError(
                f"{uri}: unknown parameter {unknown[0]!r}; known: {', '.join(sorted(known))}"
            )

    def text(self, key: str, default: str | None = None) -> str | None:
        return self.values.get(key, default)

    def port(self, key: str, default: int) -> int:
        text = self.values.get(key)
        if text is None:
            return default
        try:
            port = int(text)
        except ValueError:
            raise UriError(f"{self.uri}: {key} must be a port number, got {text!r}") from None
        if not 0 <= port <= 65535:
            raise UriError(f"{self.uri}: {key} {port} is not in 0-65535")
        return port

    def number(self, key: str, default: float, lo: float, hi: float) -> float:
        text = self.values.get(key)
        if text is None:
            return default
        try:
            v = float(text)
        except ValueError:
            raise UriError(f"{self.uri}: {key} must be a number, got {text!r}") from None
        if not lo <= v <= hi:
            raise UriError(f"{self.uri}: {key} {v:g} is not in [{lo:g}, {hi:g}]")
        return v

    def choice(self, key: str, default: str, options: tuple[str, ...]) -> str:
        v = self.values.get(key, default).lower()
        if v not in options:
            raise UriError(f"{self.uri}: {key} must be one of {', '.join(options)}, got {v!r}")
        return v

    def address(self, key: str, default: str | None) -> str | None:
        text = self.values.get(key)
        if text is None:
            return default
        return check_address(self.uri, key, text)


def check_address(uri: str, key: str, text: str) -> str:
    """An IP address (v4 or v6), as text; UriError otherwise."""
    try:
        return str(ipaddress.ip_address(text.strip("[]")))
    except ValueError:
        raise UriError(f"{uri}: {key} must be an IP address, got {text!r}") from None
