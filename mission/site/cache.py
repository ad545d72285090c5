"""The cache of what a site's map costs to derive (the decoded map, its clearance, each robot's
planning grid, their connected components, the checks of the points): what an entry's key is
made of, what an entry holds, and whether one read back can be trusted. Pure: bytes and arrays
in, keys and verdicts out; the files are ``mission.site.cache_files``.

An entry is a set of named arrays and a few plain values under a key. The key is xxh3-128 over
everything the entry is made from (the map's files, the robot's parameters, the cache's format,
the package's version and the source of the modules that derive it), so a change to any of
them is a new key, never a stale hit. The manifest names each array's dtype, shape and xxh3-128
digest, and carries a digest of itself: an entry read back is used only if every digest
matches (a flipped byte, a truncated file, another version: made again, never trusted).
xxh3 is no defence against someone who may write the cache folder (they may write anything
the user runs); it finds corruption at about 20 GB/s, where BLAKE2b costs as much as making
the arrays again (BENCHMARKS.md).
"""

from __future__ import annotations

import json

import numpy as np
import xxhash

FORMAT = 1  # raise it whenever what an entry holds, or how it is made, changes


def key_of(*parts) -> str:
    """xxh3-128 (hex) of ``parts`` (bytes or str), each length-prefixed so that no two
    different sequences of parts give the same stream."""
    h = xxhash.xxh3_128()
    for part in parts:
        data = part if isinstance(part, bytes) else str(part).encode("utf-8")
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()


def digest(arr: np.ndarray) -> str:
    """xxh3-128 (hex) of an array's dtype, shape and bytes (C order)."""
    arr = np.ascontiguousarray(arr)
    h = xxhash.xxh3_128()
    h.update(f"{arr.dtype.str}{arr.shape}".encode())
    h.update(memoryview(arr.reshape(-1)).cast("B"))
    return h.hexdigest()


def manifest(kind: str, key: str, version: str, arrays: dict, values: dict) -> bytes:
    """The manifest of an entry (JSON bytes): its kind, key, format and version, each array's
    dtype, shape and digest, the entry's plain values, and the digest of all that."""
    body = {"format": FORMAT, "version": version, "kind": kind, "key": key,
            "arrays": {name: {"dtype": a.dtype.str, "shape": list(a.shape), "xxh3_128": digest(a)} for name, a in sorted(arrays.items())},
            "values": values}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return json.dumps({"body": body, "xxh3_128": key_of(text)}, sort_keys=True, separators=(",", ":")).encode()


def read_manifest(data: bytes, kind: str, key: str, version: str) -> tuple[dict | None, str]:
    """(the manifest's body, "") if ``data`` is a sound manifest of the entry asked for, else
    (None, why not)."""
    try:
        doc = json.loads(data)
        body = doc["body"]
        whole = key_of(json.dumps(body, sort_keys=True, separators=(",", ":")))
    except (ValueError, KeyError, TypeError):
        return None, "its manifest is not readable"
    if doc.get("xxh3_128") != whole:
        return None, "its manifest does not match its digest"
    for name, want in (("format", FORMAT), ("version", version), ("kind", kind), ("key", key)):
        if body.get(name) != want:
            return None, f"it is of another {name} ({str(body.get(name))[:40]!r}, not {str(want)[:40]!r})"
    if not isinstance(body.get("arrays"), dict) or not isinstance(body.get("values"), dict):
        return None, "its manifest lacks its arrays or values"
    return body, ""


def array_problem(name: str, arr: np.ndarray, spec: dict) -> str:
    """Why ``arr``, read back as the entry's array ``name``, is not the one written ("" if it is)."""
    if arr.dtype.str != spec.get("dtype") or list(arr.shape) != spec.get("shape"):
        return f"{name} is {arr.dtype.str} {list(arr.shape)}, not {spec.get('dtype')} {spec.get('shape')}"
    if digest(arr) != spec.get("xxh3_128"):
        return f"{name} does not match its digest"
    return ""


def narrowest_labels(labels: np.ndarray) -> np.ndarray:
    """Component labels (non-negative ints) in the narrowest unsigned dtype that holds them all:
    the same values, a quarter or half the bytes."""
    top = int(labels.max()) if labels.size else 0
    for dtype in (np.uint8, np.uint16, np.uint32):
        if top <= np.iinfo(dtype).max:
            return labels.astype(dtype)
    return labels


def to_prune(entries, max_bytes: int, keep=()) -> list:
    """Which entries to remove so that the rest hold at most ``max_bytes``: the least recently
    used first (``entries``: (name, last used, bytes)); those in ``keep`` (just written or
    read) stay whatever their size."""
    total = sum(size for _n, _t, size in entries)
    out = []
    for name, _used, size in sorted(entries, key=lambda e: (e[1], e[0])):
        if total <= max_bytes:
            break
        if name in keep:
            continue
        out.append(name)
        total -= size
    return out
