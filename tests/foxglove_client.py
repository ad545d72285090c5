"""A plain Foxglove WebSocket client for tests (the ``websockets`` library, subprotocol
``foxglove.sdk.v1``): the server's info, its advertised channels, subscriptions, and the binary
message frames decoded by their channel's schema (protobuf by the advertised descriptor set,
JSON as JSON)."""

from __future__ import annotations

import base64
import json
import struct
import time
from contextlib import ExitStack

from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # binary opcode: subscription id (u32), log time (u64), payload


class FoxgloveClient:
    def __init__(self, url: str, ssl=None):
        self._stack = ExitStack()
        # (a TLS handshake on a loaded machine may take seconds; one that times out can leave
        # websockets 17's sync client joining its reader thread for ever: a generous bound)
        self.ws = self._stack.enter_context(connect(url, subprotocols=[SUBPROTOCOL], open_timeout=60, max_size=None, proxy=None, ssl=ssl))
        self.info: dict = {}
        self.channels: dict[int, dict] = {}  # channel id -> its advertisement
        self._subs: dict[int, dict] = {}  # subscription id -> channel
        self._decoders: dict[int, object] = {}
        self.frames: list[tuple[str, int, object]] = []  # (topic, log time, decoded), as received

    def close(self) -> None:
        self._stack.close()

    def _take(self, raw) -> None:
        if isinstance(raw, str):
            msg = json.loads(raw)
            if msg["op"] == "serverInfo":
                self.info = msg
            elif msg["op"] == "advertise":
                self.channels.update({c["id"]: c for c in msg["channels"]})
            elif msg["op"] == "unadvertise":
                for cid in msg["channelIds"]:
                    self.channels.pop(cid, None)
            return
        if raw[0] == MESSAGE_DATA:
            sub, t = struct.unpack_from("<IQ", raw, 1)
            channel = self._subs[sub]
            self.frames.append((channel["topic"], t, self._decode(channel, raw[13:])))

    def _decode(self, channel: dict, data: bytes):
        if channel["encoding"] == "json":
            return json.loads(data)
        decoder = self._decoders.get(channel["id"])
        if decoder is None:
            schema = Schema(id=1, name=channel["schemaName"], encoding="protobuf", data=base64.b64decode(channel["schema"]))
            decoder = self._decoders[channel["id"]] = DecoderFactory().decoder_for("protobuf", schema)
        return decoder(data)

    def pump(self, seconds: float) -> None:
        """Take what the server sends for ``seconds``."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                self._take(self.ws.recv(timeout=left))
            except TimeoutError:
                return

    def until(self, cond, timeout: float, what: str):
        end = time.monotonic() + timeout
        while not (value := cond()):
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
            self.pump(0.1)
        return value

    def topics(self) -> dict[str, dict]:
        return {c["topic"]: c for c in self.channels.values()}

    def subscribe(self, *topics: str) -> None:
        wanted = [c for c in self.channels.values() if c["topic"] in topics]
        subs = []
        for c in wanted:
            sid = len(self._subs) + 1
            self._subs[sid] = c
            subs.append({"id": sid, "channelId": c["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def of(self, topic: str) -> list:
        return [(t, m) for top, t, m in self.frames if top == topic]
