"""Small words for people: counts with their nouns, durations as clock times."""


def counted(count: int, noun: str, plural: str | None = None) -> str:
    """'1 stop', '3 stops'."""
    return f"{count} {noun if count == 1 else (plural or noun + 's')}"


def clock(seconds: float) -> str:
    """Seconds as H:MM:SS."""
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h:d}:{m:02d}:{s:02d}"
