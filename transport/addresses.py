"""``[HOST:]PORT`` as the command line gives it (the live view's port, an MQTT broker)."""

from __future__ import annotations

from transport.errors import TransportError

LOOPBACK = "127.0.0.1"


def host_port(text: str, what: str, example: str, lowest: int) -> tuple[str, int]:
    """(host, port) of ``[HOST:]PORT`` (IPv6 hosts in brackets); the host is 127.0.0.1 unless
    given. TransportError names ``what`` and shows ``example`` when it is not that, or the port
    is not ``lowest``-65535."""
    host, _, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise TransportError(f"{what} {text!r}: expected {example}") from None
    if not lowest <= number <= 65535:
        raise TransportError(f"{what} {text!r}: port must be {lowest}-65535")
    return (host.strip("[]") or LOOPBACK), number
