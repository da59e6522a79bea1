"""The network rule for every address a link binds or connects to (zenoh endpoints, the CAN hub).

Loopback (127.0.0.0/8, ::1) always; another address or a host name only with an explicit
``allow_remote`` (two hosts, or a compose network where services are reached by name); a
wildcard address (0.0.0.0, ::) never, so nothing ever listens on every interface.
"""

from __future__ import annotations

import ipaddress
import re
import socket
from typing import Final

from bridge.errors import LinkConfigError

WILDCARDS: Final = frozenset({ipaddress.ip_address("0.0.0.0"), ipaddress.ip_address("::")})

_HOSTNAME: Final = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)(\.(?!-)[A-Za-z0-9-]{1,63}(?<!-))*")
"""An RFC 1123 host name (labels of letters, digits and inner hyphens)."""


def check_host(host: str, *, allow_remote: bool, what: str) -> str:
    """Validate ``host`` under the network rule; return it canonical (IPv6 without brackets,
    names lower-case). `LinkConfigError` naming ``what`` otherwise."""
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        if not allow_remote:
            raise LinkConfigError(
                f"{what}: host must be a loopback IP such as 127.0.0.1, got {host!r} "
                "(host names need allow_remote: two hosts or a compose network)"
            ) from None
        if not _HOSTNAME.fullmatch(host) or len(host) > 253 or host.replace(".", "").isdigit():
            raise LinkConfigError(
                f"{what}: {host!r} is neither an IP address nor a host name"
            ) from None
        return host.lower()
    if addr in WILDCARDS:
        raise LinkConfigError(f"{what}: wildcard addresses are never allowed")
    if not addr.is_loopback and not allow_remote:
        raise LinkConfigError(
            f"{what}: {host} is not a loopback address (set allow_remote to use it)"
        )
    return str(addr)


def is_name(host: str) -> bool:
    """Whether ``host`` is a host name rather than an IP literal."""
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return True
    return False


def resolves_to_wildcard(host: str, port: int) -> bool | None:
    """True if the name resolves to a wildcard address, False if not, None if it does not
    resolve."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError:
        return None
    return any(ipaddress.ip_address(str(info[4][0]).split("%")[0]) in WILDCARDS for info in infos)
