"""Hosts in network namespaces for the tests of several sites (``transport.netns``), and the
skip where they cannot be made here."""

from __future__ import annotations

import pytest

from transport.netns import Hosts, why_not

__all__ = ["Hosts", "need_namespaces", "why_not"]


def need_namespaces() -> None:
    reason = why_not()
    if reason:
        pytest.skip(reason)
