"""Mission records: one MCAP file per mission, written as it runs, checked and recovered.

``Recorder`` writes through the Foxglove SDK: zstd chunks, flushed at least every ``flush_s``
seconds (a crash loses at most the last chunk); Foxglove's messages as protobuf with the
official schemas, ours as JSON with schemas generated from our message models. It keeps a
running SHA-256 over every message (topic, log time, data), stored with the SHA-256 of each
attachment as metadata ``digest`` when the record is closed. Attachments (the site's files, the
map) are stored zstd-compressed, media type ``application/zstd`` (a 24 MB map at 5 cm takes
50 kB); their digests are of the bytes uncompressed, and ``read`` gives those back (an
attachment of any other media type, as earlier records hold them, as it is). ``check`` reads a file back with CRCs validated and recomputes the digest;
``recover`` rewrites a truncated file into a valid one holding every complete record.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import zlib
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from transport.errors import TransportError

MAGIC = b"\x89MCAP0\r\n"
ZSTD_MEDIA = "application/zstd"  # an attachment stored compressed (see the module docstring)
MAX_ATTACHMENT_BYTES = 1 << 30  # a record's attachments that say they are larger uncompressed, all together, are refused (a record is not trusted to say how much memory to take)
DIGEST_KEY = "digest"
SIGNATURE_KEY = "signature"


def _packed(data: bytes) -> bytes:
    import zstandard

    return zstandard.ZstdCompressor(level=3).compress(data)


def unpacked(what: str, media_type: str, data: bytes, limit: int | None = None) -> bytes:
    """An attachment's bytes as they were given to ``Recorder.attach`` (see the module docstring);
    TransportError naming ``what`` (the file and attachment) when they cannot be: not one whole
    zstd frame (a second frame after it would be read by ``zstd -d`` and not digested), or larger
    uncompressed than ``limit`` (default ``MAX_ATTACHMENT_BYTES``)."""
    if media_type != ZSTD_MEDIA:
        return data
    import zstandard

    limit = MAX_ATTACHMENT_BYTES if limit is None else limit
    try:
        size = zstandard.frame_content_size(data)
        if not 0 <= size <= limit:
            raise TransportError(f"{what}: {'no size stated' if size < 0 else f'{size} bytes'} uncompressed "
                                 f"(at most {limit} are read)")
        out = zstandard.ZstdDecompressor().decompress(data, allow_extra_data=False)
    except zstandard.ZstdError as exc:
        raise TransportError(f"{what}: not zstd data: {exc}") from None
    if len(out) != size:
        raise TransportError(f"{what}: {len(out)} bytes uncompressed, its frame says {size}")
    return out


def _chain(h, topic: str, log_time: int, data: bytes) -> None:
    h.update(b"".join((topic.encode("utf-8"), b"\0", log_time.to_bytes(8, "little"), len(data).to_bytes(8, "little"), data)))


class _File(io.RawIOBase):
    """The record's file, handed to the SDK's writer: its first write error is kept (the SDK
    only logs it), so the recorder can stop and say why."""

    def __init__(self, path: Path):
        self._f = open(path, "wb")
        self.error: OSError | None = None

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        try:
            return self._f.write(b)
        except OSError as exc:
            self.error = self.error or exc
            raise

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        try:
            self._f.flush()
        except OSError as exc:
            self.error = self.error or exc
            raise

    def sync_and_close(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()


class _Pooled:
    """A Foxglove ``Context`` and the channels made in it, by topic, for one record at a time."""

    def __init__(self):
        import foxglove

        self.context = foxglove.Context()
        self.channels: dict[str, tuple[tuple, object]] = {}  # topic -> (encoding and schema, channel)

    def channel(self, topic: str, schema, encoding: str):
        """The channel of ``topic`` made for an earlier record if it had the same encoding and
        schema, else a new one (the old one closed first: one channel a topic in a context)."""
        from foxglove import Channel

        key = (encoding, None) if schema is None else (encoding, schema.name, schema.encoding, bytes(schema.data))
        made = self.channels.get(topic)
        if made is not None and made[0] == key:
            return made[1]
        if made is not None:
            made[1].close()
        ch = Channel(topic, message_encoding=encoding, schema=schema, context=self.context)
        self.channels[topic] = (key, ch)
        return ch


class Contexts:
    """The Foxglove contexts of the records, each with its channels, used again by the next record
    once one is closed. The SDK's Python side (``foxglove/channel.py`` of foxglove-sdk 0.30.3)
    keeps every ``Channel`` it ever made in a module dict (``_channels_by_id``), its schema's bytes
    with it, closed or not, its context dropped or not: new channels for every record grew
    ``patrol serve`` by some 80 kB a two-robot mission (issue 38). As many contexts as records
    were open at once; a record's file holds only the channels it logged to (the writer writes a
    channel with its first message)."""

    def __init__(self):
        self._free: list[_Pooled] = []
        self._lock = threading.Lock()

    def take(self) -> _Pooled:
        with self._lock:
            if self._free:
                return self._free.pop()
        return _Pooled()

    def give(self, pooled: _Pooled) -> None:
        with self._lock:
            self._free.append(pooled)


CONTEXTS = Contexts()  # the process's; ``Recorder`` takes one for each record


class Recorder:
    """Writes one mission's MCAP file through the Foxglove SDK (a ``Context`` of its own while it
    is open, from ``CONTEXTS``, so nothing else logged in the process lands in it). ``clock()`` gives ns since the epoch (injectable).
    Foxglove messages (``foxglove.messages``) go as protobuf with the official schemas; ours as
    JSON with a JSON schema."""

    def __init__(self, path, clock: Callable[[], int] = time.time_ns, flush_s: float = 1.0, chunk_size: int = 256 * 1024):
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.clock, self.flush_s = clock, flush_s
        self._file = _File(self.path)
        self._pooled = CONTEXTS.take()
        options = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=chunk_size, compression_threads=0, profile="")
        self._writer = foxglove.open_mcap(self._file, context=self._pooled.context, writer_options=options)
        self._channels: dict[str, object] = {}  # topic -> its channel, for the topics of this record
        self._sha = hashlib.sha256()
        self._attached: dict[str, str] = {}  # attachment name -> SHA-256 of its data
        self._meta: dict[str, dict[str, str]] = {}  # metadata written, covered by the digest
        self.count = 0
        self._last_flush = time.monotonic()
        self._lock = threading.Lock()  # messages come from Zenoh's threads and the service's
        self.closed = False

    def _check(self) -> None:
        if self._file.error is not None:
            raise TransportError(f"{self.path}: cannot write the record: {self._file.error}")

    def channel(self, topic: str, schema, encoding: str = "json"):
        """The channel of ``topic`` (made on first use): ``schema`` a ``foxglove.Schema``."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = self._pooled.channel(topic, schema, encoding)
        return ch

    def log(self, topic: str, data: bytes, schema, encoding: str, log_time: int | None = None) -> None:
        """Record one message's bytes on ``topic`` (its schema and encoding used when the
        channel is first made), chained into the digest."""
        with self._lock:
            if self.closed:
                raise TransportError(f"{self.path}: record already closed")
            self._check()
            t = self.clock() if log_time is None else log_time
            self.channel(topic, schema, encoding).log(data, log_time=t)
            self._check()
            _chain(self._sha, topic, t, data)
            self.count += 1
            if time.monotonic() - self._last_flush >= self.flush_s:
                self._writer.flush()
                self._last_flush = time.monotonic()
                self._check()

    def write(self, topic: str, data: bytes, schema_name: str, schema, log_time: int | None = None) -> None:
        """Record one message (bytes of JSON) on ``topic``; ``schema`` a JSON schema (a dict or
        a pydantic model class)."""
        if topic not in self._channels:
            from transport.foxglove import json_schema

            schema = json_schema(schema_name, schema.model_json_schema() if isinstance(schema, type) else schema)
        self.log(topic, data, schema, "json", log_time)

    def write_model(self, topic: str, msg: BaseModel, schema_name: str | None = None, log_time: int | None = None) -> None:
        data = msg.model_dump_json(exclude_none=True).encode("utf-8")
        self.write(topic, data, schema_name or f"patrol.{type(msg).__name__}", type(msg), log_time)

    def write_message(self, topic: str, msg, log_time: int | None = None) -> bytes:
        """Record a Foxglove SDK message (protobuf, its official schema); returns its bytes."""
        from transport.foxglove import PROTOBUF, schema_of

        data = msg.encode()
        self.log(topic, data, None if topic in self._channels else schema_of(type(msg)), PROTOBUF, log_time)
        return data

    def attach(self, name: str, data: bytes) -> None:
        """``data`` kept in the record as attachment ``name``, compressed (``ZSTD_MEDIA``)."""
        with self._lock:
            t = self.clock()
            self._writer.attach(log_time=t, create_time=t, name=name, media_type=ZSTD_MEDIA, data=_packed(data))
            self._attached[name] = hashlib.sha256(data).hexdigest()
            self._check()

    def metadata(self, name: str, data: dict[str, str]) -> None:
        with self._lock:
            self._meta[name] = {k: str(v) for k, v in data.items()}
            self._writer.write_metadata(name, self._meta[name])
            self._check()

    def flush(self) -> None:
        """End the chunk in progress and write it out (also done every ``flush_s`` seconds)."""
        with self._lock:
            self._writer.flush()
            self._last_flush = time.monotonic()
            self._check()

    def close(self, signing_key=None) -> str:
        """Store the digest (messages, attachments, metadata), signed with ``signing_key`` (an
        Ed25519 private key) if given; finish the file; returns the digest."""
        with self._lock:
            if self.closed:
                return ""
            self.closed = True
            digest = self._sha.hexdigest()
            record = {"sha256": digest, "messages": str(self.count), "metadata_sha256": metadata_digest(self._meta),
                      **{f"attachment:{k}": v for k, v in self._attached.items()}}
            try:
                self._writer.write_metadata(DIGEST_KEY, record)
                if signing_key is not None:
                    self._writer.write_metadata(SIGNATURE_KEY, sign(record, signing_key))
                self._writer.close()
                self._check()
                self._file.sync_and_close()
            except RuntimeError as exc:  # the SDK's FoxgloveError
                raise TransportError(f"{self.path}: cannot finish the record: {self._file.error or exc}") from None
            CONTEXTS.give(self._pooled)  # (only once its writer is closed: a failed one's context is not used again)
            return digest


@dataclass
class RecordContents:
    """What a record holds, read back in file order."""

    messages: list[tuple[str, str, int, bytes]] = field(default_factory=list)  # (topic, schema name, log time, data)
    attachments: dict[str, bytes] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, tuple[str, str]] = field(default_factory=dict)  # topic -> (schema name, schema encoding)
    channels: dict[str, tuple[str, str, str, bytes]] = field(default_factory=dict)  # topic -> (message encoding, schema name, schema encoding, schema data)


FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary_start, summary_offset_start, summary_crc


def verify_bytes(path, data: bytes) -> None:
    """Every byte of a closed MCAP file under a CRC: one pass over the data section (chunk CRCs
    and the data-section CRC in DataEnd) and the summary CRC in the footer (which covers the
    schema and channel copies, the indexes and the statistics). TransportError says where."""
    if len(data) < 2 * len(MAGIC) + FOOTER.size or data[:8] != MAGIC or data[-8:] != MAGIC:
        raise TransportError(f"{path}: incomplete MCAP file (no closing magic: truncated or never closed)")
    opcode, length, summary_start, _offset_start, crc = FOOTER.unpack(data[-8 - FOOTER.size:-8])
    if opcode != 0x02 or length != 20:
        raise TransportError(f"{path}: damaged MCAP file: no valid footer")
    footer_at = len(data) - 8 - FOOTER.size
    if summary_start > footer_at:
        raise TransportError(f"{path}: damaged MCAP file: the footer points past the end")
    if crc and zlib.crc32(data[summary_start or footer_at:len(data) - 8 - 4]) != crc:
        raise TransportError(f"{path}: damaged MCAP file: the summary section (schemas, indexes, statistics) fails its CRC")
    for _rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
        pass


def read(path) -> RecordContents:
    """Read a complete MCAP file with every CRC checked. TransportError says what is wrong;
    nothing else escapes, whatever the bytes."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise TransportError(f"{path}: not an MCAP file (bad magic)")
            f.seek(0)
            verify_bytes(path, f.read())
            f.seek(0)
            reader = make_reader(f, validate_crcs=True)
            out = RecordContents()
            if reader.get_summary() is None:
                raise TransportError(f"{path}: incomplete MCAP file (no summary: truncated or never closed)")
            for schema, channel, msg in reader.iter_messages(log_time_order=False):
                out.messages.append((channel.topic, schema.name if schema else "", msg.log_time, msg.data))
                if channel.topic not in out.channels:
                    out.schemas[channel.topic] = (schema.name if schema else "", schema.encoding if schema else "")
                    out.channels[channel.topic] = (channel.message_encoding, *out.schemas[channel.topic], schema.data if schema else b"")
            left = MAX_ATTACHMENT_BYTES
            for a in reader.iter_attachments():
                out.attachments[a.name] = unpacked(f"{path}: attachment {a.name!r}", a.media_type, a.data, left)
                left -= len(out.attachments[a.name])
            for m in reader.iter_metadata():
                out.metadata[m.name] = dict(m.metadata)
            return out
    except TransportError:
        raise
    except Exception as exc:  # McapError, zstd's errors, struct.error, ...: all are damage
        raise TransportError(f"{path}: damaged MCAP file: {type(exc).__name__}: {exc}") from None


def stored_digest(path) -> dict[str, str]:
    """The digest metadata a closed record stores ({} when it stores none), read from its
    summary alone (the messages are not read). TransportError when the file cannot be read."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            for m in reader.iter_metadata():
                if m.name == DIGEST_KEY:
                    return dict(m.metadata)
        return {}
    except OSError as exc:
        raise TransportError(f"{path}: cannot read the record: {exc}") from None
    except Exception as exc:  # McapError, struct.error, ...: damage
        raise TransportError(f"{path}: damaged MCAP file: {type(exc).__name__}: {exc}") from None


def metadata_digest(meta: dict[str, dict[str, str]]) -> str:
    """SHA-256 over the metadata records (but the digest and its signature), in a canonical form."""
    doc = {k: v for k, v in meta.items() if k not in (DIGEST_KEY, SIGNATURE_KEY)}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode("utf-8")).hexdigest()


def _signed_bytes(digest_record: dict[str, str]) -> bytes:
    return json.dumps(digest_record, sort_keys=True).encode("utf-8")


def sign(digest_record: dict[str, str], private_key) -> dict[str, str]:
    """The ``signature`` metadata: Ed25519 over the digest record (which covers every message,
    attachment and metadata record), with the signer's public key."""
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

    public = private_key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)
    return {"algorithm": "ed25519", "public_key": public.hex(), "signature": private_key.sign(_signed_bytes(digest_record)).hex()}


def check_signature(contents: RecordContents, trusted_public_key: bytes | None = None) -> str:
    """'not signed', or 'signed by <key>' when the signature holds; TransportError when it does
    not, or when ``trusted_public_key`` (raw 32 bytes) is given and another key signed."""
    sig = contents.metadata.get(SIGNATURE_KEY)
    if sig is None:
        if trusted_public_key is not None:
            raise TransportError("not signed, but a signing key was expected")
        return "not signed"
    try:
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

        public = bytes.fromhex(sig["public_key"])
        key = Ed25519PublicKey.from_public_bytes(public)
        key.verify(bytes.fromhex(sig["signature"]), _signed_bytes(contents.metadata.get(DIGEST_KEY, {})))
    except ImportError:
        raise TransportError("signed, but the cryptography package is not installed to check it") from None
    except (InvalidSignature, KeyError, ValueError):
        raise TransportError("the signature does not match the digest: the record was altered") from None
    if trusted_public_key is not None and public != trusted_public_key:
        raise TransportError(f"signed by key {public.hex()[:16]}..., not by the trusted key {trusted_public_key.hex()[:16]}...")
    return f"signed by key {public.hex()[:16]}..., signature valid"


def digest_of(contents: RecordContents) -> str:
    h = hashlib.sha256()
    for topic, _schema, t, data in contents.messages:
        _chain(h, topic, t, data)
    return h.hexdigest()


def check_digest(path, contents: RecordContents) -> None:
    """Raise TransportError if the stored digest is missing or differs from the messages'."""
    stored = contents.metadata.get(DIGEST_KEY)
    if stored is None:
        raise TransportError(f"{path}: no digest stored: the record was not closed")
    if stored.get("messages") != str(len(contents.messages)):
        raise TransportError(f"{path}: digest covers {stored.get('messages')} messages, the file has {len(contents.messages)}")
    if stored.get("sha256") != digest_of(contents):
        raise TransportError(f"{path}: the messages do not match the stored SHA-256 digest: the record was altered")
    for name, data in contents.attachments.items():
        want = stored.get(f"attachment:{name}")
        if want is None or want != hashlib.sha256(data).hexdigest():
            raise TransportError(f"{path}: attachment {name!r} does not match its stored SHA-256: the record was altered")
    named = {k.removeprefix("attachment:") for k in stored if k.startswith("attachment:")}
    if named != set(contents.attachments):
        raise TransportError(f"{path}: attachments {sorted(named ^ set(contents.attachments))} added or removed: the record was altered")
    if "metadata_sha256" in stored and stored["metadata_sha256"] != metadata_digest(contents.metadata):
        raise TransportError(f"{path}: the metadata (inputs) do not match the stored SHA-256: the record was altered")


def _records(path, ends: list | None = None) -> Iterator:
    """The complete records of a (possibly cut-short) file; ``ends`` gets the byte offset after
    each record read."""
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if ends is not None:
                    ends.append(f.tell())
                yield rec
        except Exception:  # the truncated or damaged tail
            return


CHUNK_OPCODE = 0x06
CHUNK_HEADER = 9 + 44  # opcode, record length; start and end time, sizes, CRC, compression "zstd", records length


def _lost_tail(path, end: int, size: int) -> int:
    """Bytes after the last complete record that held something. The SDK's writer puts a chunk's
    header on disk when the chunk begins and its messages only when it is flushed: a tail that is
    no more than such a header held no message (what was not yet flushed is lost with or without
    it, and no reader could have known of it)."""
    tail = size - end
    if 0 < tail <= CHUNK_HEADER:
        with open(path, "rb") as f:
            f.seek(end)
            if f.read(1) == bytes([CHUNK_OPCODE]):
                return 0
    return max(0, tail)


def _numbered(messages) -> int:
    """How many messages were written before the cut, from their sequence numbers: counted per
    channel from 1 (the SDK's writer), or across the file from 0 (records written before the SDK was used)."""
    if any(m.sequence == 0 for m in messages):
        return max(m.sequence for m in messages) + 1
    last: dict[int, int] = {}
    for m in messages:
        last[m.channel_id] = max(last.get(m.channel_id, 0), m.sequence)
    return sum(last.values())


def recover(path, out_path) -> int:
    """Copy every complete record of a truncated MCAP file into a new, valid file; returns the
    number of messages saved. The digest is recomputed over what was saved and marked
    ``recovered``."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    attachments: list[Attachment] = []
    metadata: list[Metadata] = []
    ends: list = []
    for rec in _records(path, ends):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            messages.append(rec)
        elif isinstance(rec, Attachment):
            attachments.append(rec)
        elif isinstance(rec, Metadata) and rec.name not in (DIGEST_KEY, SIGNATURE_KEY):
            metadata.append(rec)
    tmp = Path(str(out_path) + ".tmp")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="substation-patrol (recovered)")
        sid = {k: w.register_schema(s.name, s.encoding, s.data) for k, s in schemas.items()}
        cid = {k: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0), dict(c.metadata)) for k, c in channels.items()}
        h = hashlib.sha256()
        n = 0
        attached = {}
        for m in messages:
            if m.channel_id not in cid:
                continue
            w.add_message(cid[m.channel_id], log_time=m.log_time, data=m.data, publish_time=m.publish_time, sequence=m.sequence)
            _chain(h, channels[m.channel_id].topic, m.log_time, m.data)
            n += 1
        left = MAX_ATTACHMENT_BYTES
        for a in attachments:
            got = unpacked(f"{path}: attachment {a.name!r}", a.media_type, a.data, left)
            left -= len(got)
            w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name, media_type=a.media_type, data=a.data)
            attached[f"attachment:{a.name}"] = hashlib.sha256(got).hexdigest()
        for md in metadata:
            w.add_metadata(md.name, dict(md.metadata))
        meta = {md.name: dict(md.metadata) for md in metadata}
        size = Path(path).stat().st_size
        lost = _lost_tail(path, ends[-1] if ends else 0, size)
        numbered = _numbered(messages)
        w.add_metadata(DIGEST_KEY, {"sha256": h.hexdigest(), "messages": str(n), "recovered": "true", "lost_bytes": str(lost),
                                    "source_bytes": str(size), "messages_numbered": str(numbered),
                                    "metadata_sha256": metadata_digest(meta), **attached})
        w.finish()
    tmp.replace(out_path)
    return n
