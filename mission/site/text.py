"""Small words for people: counts with their nouns, durations as clock times; text from
elsewhere made safe (``printable``, ``control_free``) or refused (``first_control``); and the one
rule for ids (``ID_PATTERN``)."""

import unicodedata

# Ids (the site, robots and their manufacturers, points, zones, schedule entries, groups) become
# Zenoh key chunks, record and file names and report cells: 1 to 64 letters, digits and _.:-,
# beginning with a letter or digit. The one rule, for every id a site file gives.
ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,63}$"


def counted(count: int, noun: str, plural: str | None = None) -> str:
    """'1 stop', '3 stops'."""
    return f"{count} {noun if count == 1 else (plural or noun + 's')}"


def clock(seconds: float) -> str:
    """Seconds as H:MM:SS."""
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h:d}:{m:02d}:{s:02d}"


def printable(value) -> str:
    """Text from elsewhere (a robot, a site, an operator) made safe for a terminal: control
    characters (ESC, NUL, BEL, ...) and format characters (the bidi overrides U+202E and kin)
    shown as escapes (``\\x1b``, ``\\u202e``) instead of acting on the terminal."""
    text = str(value)
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else _escape(c) for c in text)


def _escape(c: str) -> str:
    n = ord(c)
    return f"\\x{n:02x}" if n < 0x100 else (f"\\u{n:04x}" if n < 0x10000 else f"\\U{n:08x}")


def control_free(text: str) -> str:
    """Text a robot reports (a reason) with its control and format characters taken out
    (NUL, ESC sequences' ESC, BEL, the bidi overrides): what is kept, logged and shown is the
    words only. Tabs and line breaks become spaces."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else (" " if c in "\t\n\r" else "") for c in text)


def first_control(text: str, newlines: bool = True) -> str:
    """The first control or format character of ``text``, '' if there is none: C0 and C1
    controls and DEL, the bidi overrides and isolates (U+202A-U+202E, U+2066-U+2069), and what
    else Unicode does not print (zero-width characters, line and paragraph separators, NBSP);
    line breaks are allowed where ``newlines`` (a note of several lines)."""
    if text.isprintable():
        return ""
    return next((c for c in text if not c.isprintable() and not (newlines and c == "\n")), "")


def has_control(text: str) -> bool:
    """Does ``text`` hold a control or format character (refused in names and notes people type)?"""
    return bool(first_control(text))


def char_name(c: str) -> str:
    """A character for an error message: 'U+202E RIGHT-TO-LEFT OVERRIDE', 'U+001B (a control character)'."""
    name = unicodedata.name(c, "")
    return f"U+{ord(c):04X} {name}" if name else f"U+{ord(c):04X} (a {'control' if unicodedata.category(c) == 'Cc' else 'format'} character)"
