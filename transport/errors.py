"""The transport layer's exception: a message or link problem, naming the message and why."""


class TransportError(RuntimeError):
    """A malformed message, or a Zenoh link that cannot be set up; the message says which."""
