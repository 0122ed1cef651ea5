"""asyncio transports: the only place sockets and file descriptors live."""

from __future__ import annotations

from fdi_service.links.base import Link, LinkError, LinkStats, OnData
from fdi_service.links.serial import SerialLink
from fdi_service.links.tcp import TcpClientLink, TcpServerLink
from fdi_service.links.udp import UdpInLink, UdpOutLink
from fdi_service.links.urls import LinkSpec, LinkUrlError, Role, parse_link_url

_KINDS: dict[str, type[Link]] = {
    "udpin": UdpInLink,
    "udpout": UdpOutLink,
    "tcp": TcpClientLink,
    "tcpin": TcpServerLink,
    "serial": SerialLink,
}


def make_link(url: str, on_data: OnData | None = None, role: Role = "connect") -> Link:
    """A link for ``url`` in ``role`` (not started yet: ``await link.start()``)."""
    spec = parse_link_url(url, role)
    return _KINDS[spec.kind](spec, on_data)


__all__ = [
    "Link",
    "LinkError",
    "LinkSpec",
    "LinkStats",
    "LinkUrlError",
    "make_link",
    "parse_link_url",
]
