"""Hostile variants of valid documents, for the fuzzers (``mission.sim.fuzzing``, ``fuzz_service``,
``fuzz_fleet``, ``fuzz_files``; the tests): pure and seeded.

Every variant is made from a real valid document (a VDA 5050 state, connection or factsheet, a
site's status, a request, a site file) so that it reaches as deep as a near miss can:

- ``malformed(kind, valid, rng)``: bytes broken in one way of ``KINDS`` (random bytes, invalid
  UTF-8, not JSON, wrong JSON type, wrong field type, missing field, NaN / Infinity, huge
  array, deep nesting, oversized);
- ``plausible(kind, valid, rng, bounds)``: well-formed JSON close to the valid document, with
  values that are wrong in one way of ``PLAUSIBLE`` (headerIds out of order, negative ids,
  positions off the map, control characters in strings, unknown enum values, another
  identity, absurd timestamps, extreme numbers, unknown keys, long strings);
- ``mutant(valid, rng, bounds)``: one of either, the kind chosen at random: (kind, bytes);
- ``hostile_site(text, rng)``: a site file's text made hostile in one way of ``SITE_KINDS``,
  the document's mutations above included: (kind, bytes).
"""

from __future__ import annotations

import json
import random

from transport.messages import MAX_DEPTH, MAX_PAYLOAD

KINDS = ("random bytes", "invalid UTF-8", "not JSON", "wrong JSON type", "wrong field type", "missing field", "NaN / Infinity",
         "huge array", "deep nesting", "oversized")
PLAUSIBLE = ("headerId out of order", "negative ids", "position off the map", "control characters", "unknown enum value",
             "another identity", "absurd timestamp", "extreme numbers", "unknown key", "long strings")

# text that must never reach a terminal, a log or a file as it is (issue 34's finding 2), and a lone
# surrogate, which JSON's \ud800 escape carries and UTF-8 cannot encode
CONTROL = ("\x00", "\x1b[2J\x1b[31m", "\x07", "\u202e", "\r\n", "\t", "\x7f", "\ud800", "\x1b]0;title\x07", "\u2028", "\ufeff")
WRONG_VALUES = (None, "", "x" * 1000, -1, 2**63, 1e308, [], {}, [1, "a"], {"a": None}, True)
EXTREME = (2**63, 2**64, -(2**63) - 1, 10**30, 1e308, -1e308, 5e-324, -0.0, 1e16)
STAMPS = ("9999-12-31T23:59:59.999Z", "1970-01-01T00:00:00.000Z", "0001-01-01T00:00:00Z", "not a time", "2026-13-45T99:99:99Z",
          "2026-12-17T00:00:00.000+25:00", "", "2026-12-17", "\x00", "2026-12-17T00:00:00.000Z" * 50)


# --- paths into a JSON document -----------------------------------------------------------------------
def _paths(doc, prefix=()):
    """Every path to a value inside a JSON document (lists: their first three items)."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:3]):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


def _get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


def _set(doc, path, value):
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def _delete(doc, path):
    node = doc
    for p in path[:-1]:
        node = node[p]
    if isinstance(node, dict):
        node.pop(path[-1], None)
    else:
        node.pop(path[-1])


def _copy(valid):
    return json.loads(json.dumps(valid))


# --- malformed: broken on the way in ----------------------------------------------------------------
def malformed(kind: str, valid: dict, rng: random.Random, limit: int = MAX_PAYLOAD) -> bytes:
    """One payload of ``kind`` (``KINDS``), derived from the ``valid`` document where it makes
    sense; ``limit``: the entry point's own size limit (bytes): huge arrays and oversized
    payloads come just within or beyond it, or beyond the largest any entry point takes."""
    if kind == "random bytes":
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 2048)))
    if kind == "invalid UTF-8":
        text = json.dumps(valid).encode()
        cut = rng.randint(0, len(text))
        return text[:cut] + rng.choice([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\xf8\x88\x80\x80\x80"]) + text[cut:]
    if kind == "not JSON":
        text = json.dumps(valid)
        # (no empty or blank payload: to some queryables that is a valid request, "everything")
        return rng.choice([text[: rng.randint(1, len(text) - 1)], text.replace('"', "'"), "{" + text, "undefined", "[{]"]).encode()
    if kind == "wrong JSON type":
        return json.dumps(rng.choice([[], [valid], 42, -1.5, "order", None, True, {"": {}}])).encode()
    doc = _copy(valid)
    if not _paths(doc):  # (an empty document: give the mutations a field to work on)
        doc = {"x": [0]}
    paths = _paths(doc)
    if kind == "wrong field type":
        for _ in range(rng.randint(1, 3)):
            _set(doc, rng.choice(_paths(doc) or [("x",)]), _copy(rng.choice(WRONG_VALUES)))
        return json.dumps(doc).encode()
    if kind == "missing field":
        _delete(doc, rng.choice([p for p in paths if len(p) <= 2] or paths))
        return json.dumps(doc).encode()
    if kind == "NaN / Infinity":
        _set(doc, rng.choice(paths), float(rng.choice(["nan", "inf", "-inf"])))
        return json.dumps(doc).encode()  # (json.dumps writes NaN / Infinity, which JSON does not allow)
    if kind == "huge array":
        lists = [p for p in paths if isinstance(_get(doc, p), list)] or [rng.choice(paths)]
        target = rng.choice(lists)
        here = _get(doc, target)
        item = json.dumps(here[0]) if isinstance(here, list) and here else "0"
        _set(doc, target, "@@HUGE@@")
        base = json.dumps(doc)
        n = min(rng.choice([10_000, 100_000, 1_000_000]), (rng.choice([limit, MAX_PAYLOAD]) - len(base)) // (len(item) + 1))
        return base.replace('"@@HUGE@@"', "[" + ",".join([item] * max(n, 1)) + "]").encode()  # (built as text: cheap)
    if kind == "deep nesting":
        depth = rng.choice([MAX_DEPTH + 1, 1000, 100_000])
        _set(doc, rng.choice(paths), "@")
        return json.dumps(doc).replace('"@"', "[" * depth + "]" * depth).encode()
    if kind == "oversized":
        return b'{"pad": "' + b"x" * (rng.choice([limit, MAX_PAYLOAD]) + rng.randint(1, 1000)) + b'"}'
    raise ValueError(kind)


# --- plausible: well formed, and wrong -----------------------------------------------------------------
def _where(doc, test) -> list:
    """The paths whose key and value pass ``test(key, value)``."""
    return [p for p in _paths(doc) if test(p[-1], _get(doc, p))]


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _with_control(text: str, rng: random.Random) -> str:
    cut = rng.randint(0, len(text))
    return text[:cut] + rng.choice(CONTROL) + text[cut:]


def _plausible_doc(kind: str, doc, rng: random.Random, bounds) -> None:
    """Change ``doc`` in place (see ``plausible``)."""
    x0, y0, x1, y1 = bounds
    if kind == "headerId out of order":
        found = _where(doc, lambda k, v: k == "headerId" and _number(v))
        old = int(_get(doc, found[0])) if found else 0
        for p in found or [("headerId",)]:
            _set(doc, p, rng.choice([0, old - 1, old, old + 5000, old + 10**6, -1, 2**63 - 1, 2**64]))
        return
    if kind == "negative ids":
        ints = _where(doc, lambda k, v: isinstance(k, str) and _number(v) and float(v).is_integer()) or [("headerId",)]
        for p in rng.sample(ints, min(len(ints), rng.randint(1, 3))):
            _set(doc, p, rng.choice([-1, -2, -(2**31), -(2**63)]))
        return
    if kind == "position off the map":
        coords = _where(doc, lambda k, v: k in ("x", "y") and _number(v)) or [("x",), ("y",)]
        for p in coords:
            low, high = (x0, x1) if p[-1] == "x" else (y0, y1)
            _set(doc, p, rng.choice([low - 50.0, high + 50.0, -1e6, 1e6, 1e308, -1e308, high + 1e-9]))
        return
    if kind == "control characters":
        texts = _where(doc, lambda k, v: isinstance(v, str))
        for p in rng.sample(texts, min(len(texts), rng.randint(1, 3))) or [("note",)]:
            _set(doc, p, _with_control(_get(doc, p) if texts else "", rng))
        return
    if kind == "unknown enum value":  # (an enum's values are words in capitals, or known lower-case words)
        enums = _where(doc, lambda k, v: isinstance(v, str) and v and (v.isupper() or k in ("status", "kind", "state", "algorithm")))
        for p in enums or _where(doc, lambda k, v: isinstance(v, str))[:1] or [("status",)]:
            _set(doc, p, rng.choice(["BOGUS", "online", "Online", "", "FINISHED ", "ONLINE\x00", "null", "UNKNOWN" * 50]))
        return
    if kind == "another identity":
        for p in _where(doc, lambda k, v: k in ("serialNumber", "manufacturer", "site", "robot", "id") and isinstance(v, str)) or [("serialNumber",)]:
            _set(doc, p, rng.choice(["dog-1", "dog-2", "ghost", "", "*", "a/b", "../..", "patrol", "x" * 300]))
        return
    if kind == "absurd timestamp":
        for p in _where(doc, lambda k, v: k in ("timestamp", "at", "started_at")) or [("timestamp",)]:
            _set(doc, p, rng.choice([*STAMPS, -1e308, 1e308, 0]))
        return
    if kind == "extreme numbers":
        nums = _where(doc, lambda k, v: _number(v)) or [("value",)]
        for p in rng.sample(nums, min(len(nums), rng.randint(1, 4))):
            _set(doc, p, rng.choice(EXTREME))
        return
    if kind == "unknown key":
        dicts = [()] + _where(doc, lambda k, v: isinstance(v, dict))
        target = _get(doc, rng.choice(dicts)) if isinstance(doc, dict) else {}
        target[rng.choice(["bogus", "__proto__", "", "constructor", "héllo", "\x00", "x" * 200])] = rng.choice([1, "x", None, [], {}])
        return
    if kind == "long strings":
        texts = _where(doc, lambda k, v: isinstance(v, str)) or [("note",)]
        for p in rng.sample(texts, min(len(texts), rng.randint(1, 2))):
            _set(doc, p, rng.choice(["x" * 100_000, "é" * 20_000, "\u202e" * 5000]))
        return
    raise ValueError(kind)


def plausible(kind: str, valid: dict, rng: random.Random, bounds=(0.0, 0.0, 100.0, 100.0)) -> bytes:
    """Well-formed JSON of the valid document with values wrong in one way of ``PLAUSIBLE``;
    ``bounds``: the map's (x_min, y_min, x_max, y_max), to be off."""
    doc = _copy(valid)
    _plausible_doc(kind, doc, rng, bounds)
    return json.dumps(doc).encode()


def mutant(valid: dict, rng: random.Random, bounds=(0.0, 0.0, 100.0, 100.0), heavy: bool = True,
           limit: int = MAX_PAYLOAD) -> tuple[str, bytes]:
    """(kind, bytes): one malformed (``limit`` as there) or plausible variant of ``valid``, half
    of each. ``heavy`` False leaves out the megabyte-sized kinds (huge array, oversized), for bounded runs."""
    if rng.random() < 0.5:
        kinds = KINDS if heavy else tuple(k for k in KINDS if k not in ("huge array", "oversized"))
        kind = rng.choice(kinds)
        return kind, malformed(kind, valid, rng, limit)
    kind = rng.choice(PLAUSIBLE)
    return kind, plausible(kind, valid, rng, bounds)


# --- requests to the service's queryables ------------------------------------------------------------
def hostile_request(kind: str, rng: random.Random, site) -> bytes:
    """A blockage or control request that must be refused (or only list): ``kind`` 'blockages'
    or 'control'. Half malformed (``KINDS``), half well formed with hostile values."""
    w, h = site.grid.size_m
    if kind == "blockages":
        valid = {"add": {"id": "fuzz", "polygon": [[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]], "reason": "fuzz"}}
        if rng.random() < 0.5:
            return malformed(rng.choice(KINDS), valid, rng)
        big = rng.choice([1e308, -1e308, 1e7, w * 10, 1e12])
        choice = rng.randrange(6)
        if choice == 0:  # off the map
            poly = [[big, big], [-big, big], [big, -big]]
        elif choice == 1:  # a bow-tie
            poly = [[10, 10], [14, 14], [14, 10], [10, 14]]
        elif choice == 2:  # on one line
            poly = [[1, 1], [2, 2], [3, 3]]
        elif choice == 3:  # too many points
            poly = [[5 + 0.001 * i, 5 + (i % 2)] for i in range(rng.choice([1001, 5000]))]
        elif choice == 4:  # not numbers
            poly = [["1", 2], [None, 3], [True, 4]]
        else:
            return json.dumps(rng.choice([{"clear": f"nope-{rng.randrange(10**6)}"}, {"clear": "x" * 500}, {"add": {"id": "../../etc"}},
                                          {"add": {"id": "a", "polygon": []}}, {"add": {"id": "a" * 65, "polygon": [[1, 1]] * 3}}])).encode()
        return json.dumps({"add": {"id": f"fuzz-{rng.randrange(10**6)}", "polygon": poly, "reason": "x" * rng.choice([0, 10, 10_000])}}).encode()
    valid = {"pause": {"robots": ["ghost"]}}  # (no mutation of it may pause the robot driving beside)
    if rng.random() < 0.5:
        return malformed(rng.choice(KINDS), valid, rng)
    return json.dumps(rng.choice([
        {"pause": {"robots": [f"ghost-{rng.randrange(10**6)}"]}}, {"resume": {"robots": ["ghost"] * rng.choice([2, 5000])}},
        {"cancel": {"mission_id": f"nope-{rng.randrange(10**6)}"}}, {"cancel": {"mission_id": "", "robots": "all"}},
        {"pause": {"robots": []}}, {"pause": {"robots": [1, 2]}}, {"stop": {}}, {"pause": {"robots": ["x" * 100_000]}},
    ])).encode()


ALARM_NUMBERS = ("F²", "F" + "9" * 5000, "F١٢", "F1e3", "F 1", "F-1", "F0", "F", "f1", "F1\x00", "F\u202e1", "F1.5", "F+1", "F٣",
                 2**63, 2**64, -1, 0, 1.5, True, None, "1", 10**30, [], {}, "F999999")
ALARM_NAMES = ("fuzz", "", " ", "x" * 101, "op\x1b[2J", "op\nroot", "\u202eop", "op\ud800", None, 1, "\t", "é" * 100, ["op"])
ALARM_NOTES = ("", "x" * 501, "a\x00b", "\ud800", "line\nbreak", "\x1b[31mred", None, 5, "é" * 500, "=HYPERLINK(\"x\")")


def hostile_alarms(rng: random.Random, site=None, heavy: bool = True) -> bytes:
    """A request to the alarms queryable (``patrol/{site}/alarms``): half mutants of a list, an
    ack and a reject, half an ack or reject with a hostile number, name or note."""
    if rng.random() < 0.5:
        template = rng.choice([{}, {"ack": "F1", "by": "fuzz", "note": "checked"}, {"reject": 2, "by": "fuzz", "note": ""}])
        return mutant(template, rng, heavy=heavy)[1]
    doc = {rng.choice(["ack", "reject"]): rng.choice(ALARM_NUMBERS), "by": rng.choice(ALARM_NAMES), "note": rng.choice(ALARM_NOTES)}
    for key in rng.sample(["by", "note"], rng.randint(0, 2)):
        doc.pop(key)
    if rng.random() < 0.1:
        doc[rng.choice(["ack", "reject", "list", "bogus"])] = rng.choice(ALARM_NUMBERS)
    return json.dumps(doc).encode()


def hostile_blockages(rng: random.Random, site, heavy: bool = True) -> bytes:
    """A request to the blockages queryable (``patrol/{site}/blockages``): half ``hostile_request``,
    half mutants of an add, a clear and a list."""
    if rng.random() < 0.5:
        return hostile_request("blockages", rng, site)
    template = rng.choice([{"add": {"id": f"fuzz-{rng.randrange(100)}", "polygon": [[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]], "reason": "fuzz"}},
                           {"clear": f"fuzz-{rng.randrange(100)}"}, {}])
    return mutant(template, rng, site.grid.world_bounds, heavy)[1]


# --- site files -----------------------------------------------------------------------------------------
SITE_KINDS = ("random bytes", "invalid UTF-8", "truncated", "not YAML", "deep nesting", "oversized", "alias bomb", "self-reference",
              "YAML tags", "raw scalars", "duplicate keys", "empty or bare", "wrong field type", "missing field", "NaN / Infinity",
              "unknown key", "control characters", "extreme numbers", "bad references", "map path", "timezone", "off the map", "huge array")

# YAML scalars as written, unquoted: dates and times that do not exist, numbers out of range, tags
RAW = ("2026-02-30", "2026-13-01", "2026-00-10", "9999-99-99", "24:00", "99:99", "1e999", "-.inf", ".nan", "0x_", "0o999",
       "!!binary AAAA", "!!binary '!!!'", "!!timestamp 2026-02-30", "!!int abc", "!!float x", "!!str", "~", "!!null x",
       "!!python/name:os.system", "!!python/object/apply:os.system ['true']", "*nowhere", "!!set {a, b}", "!!omap [a: 1]",
       "1_000_000_000_000_000_000_000", "2026-12-23T25:00:00Z", "!!timestamp 9999-12-31T23:59:59.999999999Z", "08:30:99")
MAP_PATHS = ("../../../../etc/passwd", "/etc/passwd", "/dev/zero", "site.yaml", "map.pgm", "readings.yaml", ".", "", "..", "nope.yaml",
             "map.yaml\x00", "map.yaml/..", "x" * 5000, "map.YAML", "~/map.yaml", "file:///etc/passwd", "map.yaml ")
ZONES = ("x" * 300, "Mars/Olympus", "../../etc/passwd", "/etc/localtime", "UTC\x00", "", ".", "Europe/", "Europe//Berlin", "utc",
         "Etc/GMT+99", "Europe/Berlin" * 30, "\u202eUTC", "posix/Europe/Berlin", "right/UTC", "zone.tab", "tzdata.zi", "Factory")


def _site_doc(text: str):
    import yaml

    return yaml.safe_load(text)


def _dump(doc, raw: dict | None = None) -> bytes:
    """The document as YAML; ``raw``: placeholder -> YAML text put in unquoted."""
    import yaml

    text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=10**9)
    for mark, value in (raw or {}).items():
        text = text.replace(f"'{mark}'", value).replace(mark, value)
    return text.encode("utf-8", "surrogatepass")


def hostile_site(text: str, rng: random.Random, max_bytes: int = 320 * 1024) -> tuple[str, bytes]:
    """(kind, the file's bytes): the site file ``text`` made hostile in one way of ``SITE_KINDS``."""
    kind = rng.choice(SITE_KINDS)
    return kind, _site_variant(kind, text, rng, max_bytes)


def _site_variant(kind: str, text: str, rng: random.Random, max_bytes: int) -> bytes:
    data = text.encode("utf-8")
    if kind == "random bytes":
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 4096)))
    if kind == "invalid UTF-8":
        cut = rng.randint(0, len(data))
        return data[:cut] + rng.choice([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\x80"]) + data[cut:]
    if kind == "truncated":
        return data[: rng.randint(0, len(data))]
    if kind == "not YAML":
        cut = rng.randint(0, len(text))
        return (text[:cut] + rng.choice(["\t", "{", "]", ": :", "\n  - ]", "'", '"', "%YAML 9.9\n", "---\n...\n---\n", "? ", "&", "@"]) + text[cut:]).encode()
    if kind == "deep nesting":
        depth = rng.choice([100, 10_000, 150_000])
        return text.replace("dwell: 30.0", "dwell: " + "[" * depth + "]" * depth, 1).encode()
    if kind == "oversized":
        return data + b"\n# " + b"x" * (max_bytes + rng.randint(1, 1000)) + b"\n"
    if kind == "alias bomb":  # (a billion laughs: each line nine times the one before)
        lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"] + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
        target = rng.choice(["tags", "except", "polygon", "days", "robots", "bogus"])
        where = {"tags": "  dwell: 30.0\n", "except": "  points: all\n", "polygon": "", "days": "  points: all\n",
                 "robots": "  points: all\n", "bogus": ""}[target]
        use = f"  {target}: *a9\n"
        body = text.replace(where, where + use, 1) if where else text + ("zones:\n- {id: z, kind: keepout, polygon: *a9}\n" if target == "polygon" else "bogus: *a9\n")
        return ("\n".join(lines) + "\n" + body).encode()
    if kind == "self-reference":
        return text.replace("  dwell: 30.0\n", "  dwell: 30.0\n  tags: &loop [*loop]\n", 1).replace("robots:\n", "robots: &r\n", 1).encode() \
            if rng.random() < 0.5 else (text + "zones: &z\n- {id: z, kind: keepout, polygon: *z}\n").encode()
    if kind == "duplicate keys":
        return text.replace("site: ", f"site: {rng.choice(['a', 'other', ''])}\nsite: ", 1).encode() if rng.random() < 0.5 else \
            text.replace("  radius: 0.4\n", "  radius: 0.4\n  radius: -1\n", 1).encode()
    if kind == "empty or bare":
        return rng.choice([b"", b"\n", b"---\n", b"~\n", b"42\n", b"- a\n- b\n", b"site\n", b"\xef\xbb\xbf", b"\x00", b"{}\n", b"[]\n"])
    doc = _site_doc(text)
    raw: dict = {}
    if kind in ("YAML tags", "raw scalars"):
        pool = RAW if kind == "raw scalars" else [r for r in RAW if r.startswith("!!") or r.startswith("*")]
        for i in range(rng.randint(1, 3)):
            mark = f"@@RAW{i}@@"
            raw[mark] = rng.choice(pool)
            _set(doc, rng.choice(_paths(doc)), mark)
        entry = (doc.get("schedule") or [None])[0] if isinstance(doc.get("schedule"), list) else None
        if rng.random() < 0.3 and isinstance(entry, dict):
            entry["except"] = [f"@@RAW{i}@@" for i in range(len(raw))]
        return _dump(doc, raw)
    if kind == "map path":
        doc["map"] = rng.choice(MAP_PATHS)
    elif kind == "timezone":
        doc["timezone"] = rng.choice(ZONES)
    elif kind == "off the map":
        thing = rng.choice(doc["robots"] + doc["inspection"])
        key = "start" if "start" in thing else "pose"
        thing[key] = rng.choice([[-10.0, 5.0, 0.0], [1e9, 1e9, 0.0], [60.0, 40.0, 0.0], [0.0, 0.0, 0.0], [119.99, 79.99, 99.0], [5e-324, -0.0, 1e308]])
    elif kind == "bad references":
        choice = rng.randrange(5)
        if choice == 0:
            doc["inspection"][1]["id"] = doc["inspection"][0]["id"]
        elif choice == 1:
            doc["schedule"][0]["robots"] = ["dog-9"]
        elif choice == 2:
            doc["schedule"][0]["points"] = ["NOPE"]
        elif choice == 3:
            doc["inspection"][0].setdefault("measure", {})["ambient"] = rng.choice(["T1-front", "NOPE", doc["inspection"][0]["id"]])
        else:
            doc["inspection"][0]["robots"] = rng.choice([[], ["dog-9"], "dog-1"])
    elif kind == "huge array":
        item = rng.choice(doc["inspection"])
        n = rng.choice([2001, 5000])
        doc["inspection"] = [dict(item, id=f"P{i}") for i in range(n)] if rng.random() < 0.5 else doc["inspection"]
        doc.setdefault("zones", []).append({"id": "big", "kind": "keepout", "polygon": [[1 + (i % 2), 1 + i * 1e-3] for i in range(n)]})
    elif kind in KINDS:
        return _dump(json.loads(malformed(kind, doc, rng).decode()), raw)  # (NaN and Infinity read back as floats: .nan, .inf)
    elif kind in ("unknown key", "control characters", "extreme numbers"):
        _plausible_doc(kind, doc, rng, (0.0, 0.0, 120.0, 80.0))
    else:
        raise ValueError(kind)
    return _dump(doc, raw)

