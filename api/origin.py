"""Who may talk to the service: the ``Host`` a request is addressed to, and the origin a
state change comes from.

A browser lets any web page send "simple" requests to any address: a ``POST`` with a
``text/plain``, form or multipart body, without asking the target first (no CORS
preflight). The answer is opaque to the page, but the request is served: without these
checks a page the operator has open could submit a plan, cancel a job or jog the arm of a
service on ``127.0.0.1``. And a page whose name the attacker re-points at ``127.0.0.1`` (DNS
rebinding) is same-origin with the service in the browser's eyes, so it could read and
write everything; only the ``Host`` header still names the attacker's domain.

The rules (``SameOriginPolicy.check``), for every HTTP request:

1. ``Host`` must be an allowed host (400 otherwise): the bind address, ``localhost``,
   ``127.0.0.1``, ``[::1]`` and the local address the connection arrived at (a wildcard
   bind), each without a port or with the port the connection arrived at; plus
   ``allowed_hosts`` (``name`` like the defaults, ``name:port`` exactly; ``*`` allows any
   host, and with it DNS rebinding).
2. A mutating request (``POST``, ``PUT``, ``PATCH``, ``DELETE``) is refused (403) when it
   carries an ``Origin`` that is neither the service's own origin (the request's scheme and
   ``Host``: what the dashboard sends) nor in ``allowed_origins``, or a ``Sec-Fetch-Site`` of
   ``cross-site`` or ``same-site`` (another port on the same host is the same *site*) without
   an allowed ``Origin``. A request with neither header is not a browser's (curl, scripts):
   it is served, guarded by the API keys when there are any.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from urllib.parse import urlsplit

from eif_exec.core.errors import EifError

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "[::1]")
ANY_HOST = "*"
DEFAULT_PORTS = {"http": 80, "https": 443}
#: ``Sec-Fetch-Site`` values a browser sends for a request another origin's page made
FOREIGN_SITES = frozenset({"cross-site", "same-site"})

HostPort = tuple[str, int | None]
"""A ``Host`` value: host (lower case, an IPv6 address in brackets), port or None."""
Origin = tuple[str, str, int]
"""scheme, host (as in ``HostPort``), port (the scheme's default if none is written)."""


class HostNotAllowedError(EifError):
    """The request's ``Host`` is not one the service answers to (400)."""


class CrossOriginError(EifError):
    """A state change sent by a page of another origin (403)."""


def normalize_host(host: str) -> str:
    """``host`` in lower case, an IPv6 address in brackets (``::1`` -> ``[::1]``)."""
    host = host.strip().lower()
    bare = host.strip("[]")
    try:
        if ipaddress.ip_address(bare).version == 6:
            return f"[{bare}]"
    except ValueError:
        pass
    return host


def split_host(value: str) -> HostPort:
    """A ``Host`` value as (host, port or None); ``ValueError`` if it is not one."""
    value = value.strip()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            raise ValueError(f"unclosed IPv6 address in {value!r}")
        host, rest = value[: end + 1], value[end + 1 :]
        if rest and not rest.startswith(":"):
            raise ValueError(f"not host[:port]: {value!r}")
        port_text = rest[1:] if rest else None
    else:
        host, sep, port_text_ = value.partition(":")
        port_text = port_text_ if sep else None
        if ":" in port_text_:
            raise ValueError(f"an IPv6 address needs brackets: {value!r}")
    if not host or any(c in host for c in "/?#@ \\"):
        raise ValueError(f"not host[:port]: {value!r}")
    if port_text is None:
        return normalize_host(host), None
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"bad port in {value!r}")
    return normalize_host(host), int(port_text)


def parse_origin(value: str) -> Origin:
    """``scheme://host[:port]`` (http or https, nothing after) as an ``Origin`` tuple;
    ``ValueError`` otherwise (``null``, a path, another scheme)."""
    parts = urlsplit(value.strip())
    scheme = parts.scheme.lower()
    if scheme not in DEFAULT_PORTS or parts.path not in ("", "/") or parts.query:
        raise ValueError(f"an origin is http(s)://host[:port], got {value!r}")
    if parts.fragment or parts.username or parts.password or not parts.netloc:
        raise ValueError(f"an origin is http(s)://host[:port], got {value!r}")
    host, port = split_host(parts.netloc)
    return scheme, host, DEFAULT_PORTS[scheme] if port is None else port


def _show(origin: Origin) -> str:
    scheme, host, port = origin
    return (
        f"{scheme}://{host}" if DEFAULT_PORTS.get(scheme) == port else f"{scheme}://{host}:{port}"
    )


@dataclass(frozen=True)
class SameOriginPolicy:
    """The hosts and origins one service accepts (see the module docstring)."""

    hosts: frozenset[HostPort]
    """Allowed (host, port): port None means "none written, or the port connected to"."""
    any_host: bool
    origins: frozenset[Origin]
    """Origins besides the service's own allowed to change state."""

    @classmethod
    def build(
        cls, bind_host: str, allowed_hosts: Iterable[str] = (), allowed_origins: Iterable[str] = ()
    ) -> SameOriginPolicy:
        """The policy of a service bound to ``bind_host`` (``ValueError`` on a bad entry)."""
        hosts: set[HostPort] = {(h, None) for h in LOOPBACK_HOSTS}
        bind = normalize_host(bind_host)
        if bind not in ("0.0.0.0", "[::]", ""):
            hosts.add((bind, None))
        any_host = False
        for entry in allowed_hosts:
            if entry.strip() == ANY_HOST:
                any_host = True
            else:
                hosts.add(split_host(entry))
        return cls(frozenset(hosts), any_host, frozenset(parse_origin(o) for o in allowed_origins))

    def check_host(self, value: str | None, local: tuple[str, int] | None) -> HostPort:
        """The request's (host, port) if ``Host`` is allowed, else ``HostNotAllowedError``.

        ``local`` is the (address, port) the connection arrived at (the ASGI scope's
        ``server``): its port is the one a port-less entry stands for, its address an
        allowed host too (what a client of a wildcard bind addresses).
        """
        if not value:
            raise HostNotAllowedError("refused: the request has no Host header")
        try:
            host, port = split_host(value)
        except ValueError:
            raise HostNotAllowedError(f"refused: malformed Host header {value!r}") from None
        if self.any_host or (host, port) in self.hosts:
            return host, port
        local_port = local[1] if local is not None else None
        if port is None or port == local_port:
            if (host, None) in self.hosts:
                return host, port
            if local is not None and host == normalize_host(local[0]):
                return host, port
        raise HostNotAllowedError(
            f"refused: Host {value!r} is not one this service answers to (a page whose name "
            "points at this address, DNS rebinding, is refused this way); add it to "
            "allowed_hosts (EIF_ALLOWED_HOSTS) if clients address the service by that name"
        )

    def check_origin(
        self, method: str, scheme: str, host: HostPort, headers: Mapping[str, str]
    ) -> None:
        """``CrossOriginError`` if a mutating request comes from another origin's page.

        ``host`` is the checked ``Host``; ``headers`` maps lower-case names to values.
        """
        if method.upper() not in MUTATING:
            return
        origin = headers.get("origin")
        scheme = scheme.lower()
        port = DEFAULT_PORTS.get(scheme, 0) if host[1] is None else host[1]
        own: Origin = (scheme, host[0], port)
        if origin is not None:
            try:
                parsed: Origin | None = parse_origin(origin)
            except ValueError:
                parsed = None  # "null" (a sandboxed frame, a file: page) or garbage
            if parsed is not None and parsed in self.origins:
                return  # an operator's dashboard elsewhere: cross-site by design
            if parsed != own:
                raise CrossOriginError(
                    f"refused: {method} from another origin ({origin}); this service's origin "
                    f"is {_show(own)} (allow another in allowed_origins, EIF_ALLOWED_ORIGINS)"
                )
        site = headers.get("sec-fetch-site", "").strip().lower()
        if site in FOREIGN_SITES:
            raise CrossOriginError(
                f"refused: {method} sent by a page of another origin (Sec-Fetch-Site: {site}); "
                f"this service's origin is {_show(own)}"
            )
