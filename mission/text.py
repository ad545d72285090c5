"""Small words for people: counts with their nouns, durations as clock times."""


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


def has_control(text: str) -> bool:
    """Does ``text`` hold a control or format character (refused in names and notes people type)?"""
    return not text.replace("\n", "").isprintable()
