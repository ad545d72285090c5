"""Moving and keeping messages (VDA 5050 over Zenoh, MCAP records). Knows nothing of planning."""

from transport.errors import TransportError

__all__ = ["TransportError"]
