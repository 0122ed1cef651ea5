"""Link URLs in pymavlink style, parsed into a :class:`LinkSpec`.

- ``udpin:HOST:PORT``   listen for datagrams (replies go to the autopilot that sends)
- ``udpout:HOST:PORT``  send to HOST:PORT (and receive its replies)
- ``udp:HOST:PORT``     depends on the role, as in pymavlink and MAVProxy: for the autopilot
                        link (``--connect``, like ``--master``) it listens; for an output
                        (``--out``) it sends.
- ``tcp:HOST:PORT``     connect to a TCP server, reconnecting when it goes away
- ``tcpin:HOST:PORT``   accept TCP clients
- ``/dev/ttyX,BAUD``    serial port (also ``serial:/dev/ttyX:BAUD``); BAUD defaults to 57600

Listening links accept port 0 (any free port; tests use it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Kind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]
Role = Literal["connect", "out"]
FORMS = (
    "udpin:HOST:PORT, udp:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
    "/dev/ttyX,BAUD or serial:/dev/ttyX:BAUD"
)
WILDCARDS = ("", "0.0.0.0", "::")
DEFAULT_BAUD = 57600


class LinkUrlError(ValueError):
    def __init__(self, url: str, why: str) -> None:
        super().__init__(f"link {url!r}: {why}; allowed forms: {FORMS}")
        self.url = url


@dataclass(frozen=True)
class LinkSpec:
    kind: Kind
    url: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def address(self) -> tuple[str, int]:
        return self.host, self.port


def _host_port(url: str, rest: str) -> tuple[str, int]:
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        raise LinkUrlError(url, "missing :PORT")
    host = host.strip("[]")  # [::1]:14550
    try:
        port = int(port_text)
    except ValueError:
        raise LinkUrlError(url, f"port {port_text!r} is not a number") from None
    if not 0 <= port < 65536:
        raise LinkUrlError(url, f"port {port} not in 1..65535")
    return host, port


def _baud(url: str, text: str) -> int:
    try:
        baud = int(text)
    except ValueError:
        raise LinkUrlError(url, f"baud rate {text!r} is not a number") from None
    if baud <= 0:
        raise LinkUrlError(url, f"baud rate {baud} must be positive")
    return baud


def parse_link_url(url: str, role: Role = "connect") -> LinkSpec:
    """The spec of ``url`` in ``role``; :class:`LinkUrlError` names what is wrong and what is
    allowed. ``udp:`` listens as the autopilot link and sends as an output."""
    text = url.strip()
    if not text:
        raise LinkUrlError(url, "empty")
    scheme, sep, rest = text.partition(":")
    if text.startswith("/") or scheme == "serial":
        body = rest if scheme == "serial" else text
        if scheme == "serial" and ":" in body:
            device, _, baud_text = body.rpartition(":")
        elif "," in body:
            device, _, baud_text = body.rpartition(",")
        else:
            device, baud_text = body, str(DEFAULT_BAUD)
        if not device.startswith("/"):
            raise LinkUrlError(url, f"serial device {device!r} must be an absolute path")
        return LinkSpec("serial", url, device=device, baud=_baud(url, baud_text))
    if not sep:
        raise LinkUrlError(url, "no scheme")
    scheme = scheme.lower()
    if scheme not in ("udpin", "udp", "udpout", "tcp", "tcpin"):
        raise LinkUrlError(url, f"unknown scheme {scheme!r}")
    host, port = _host_port(url, rest)
    if scheme == "udp":
        scheme = "udpin" if role == "connect" else "udpout"
    listens = scheme in ("udpin", "tcpin")
    if port == 0 and not listens:
        raise LinkUrlError(url, "port 0 only for listening links (any free port)")
    if scheme == "udpout":
        if host in WILDCARDS:
            raise LinkUrlError(url, f"cannot send to the wildcard address {host!r}")
        return LinkSpec("udpout", url, host=host, port=port)
    if scheme == "tcp" and host in WILDCARDS:
        raise LinkUrlError(url, f"cannot connect to the wildcard address {host!r}; use tcpin:")
    return LinkSpec(scheme, url, host=host or "127.0.0.1", port=port)  # type: ignore[arg-type]
