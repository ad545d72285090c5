"""Clean text at site load (issue 34, finding 2): a site file whose text (ids, names, tags,
reasons, paths, keys) holds a control character (C0, C1, DEL, a line break) or a bidi override
or isolate is refused, naming the file, the key and the id, in a message that itself holds none
of them. On copies of the demo site."""

from __future__ import annotations

import pytest

from mission.site.loading import load_site
from mission.errors import ConfigError
from tests.sites import demo_copy


def _first(d: dict, key: str) -> dict:
    return d[key][0]


@pytest.mark.parametrize("edit, where, char", [
    (lambda d: _first(d, "inspection").update(name="Transformer\x1b[2J T1"), r"inspection[0] (T1-front).name", "U+001B"),
    (lambda d: _first(d, "inspection").update(name="T1 \u202efront"), r"inspection[0] (T1-front).name", "U+202E RIGHT-TO-LEFT OVERRIDE"),
    (lambda d: _first(d, "inspection").update(name="T1\nB1.2-CB: alarm"), r"inspection[0] (T1-front).name", "U+000A"),
    (lambda d: _first(d, "inspection").update(id="T1\u2066-front"), r"inspection[0] (T1\u2066-front).id", "U+2066 LEFT-TO-RIGHT ISOLATE"),
    (lambda d: _first(d, "inspection").update(tags=["t1", "bay\x07"]), r"inspection[0] (T1-front).tags[1]", "U+0007"),
    (lambda d: _first(d, "robots").update(id="dog\x9b31m-1"), r"robots[0] (dog\x9b31m-1).id", "U+009B"),
    (lambda d: _first(d, "robots").update(manufacturer="acme\x7f"), r"robots[0] (dog-1).manufacturer", "U+007F"),
    (lambda d: d.update(site="demo\x00"), "site", "U+0000"),
    (lambda d: d.update(map="map\u202c.yaml"), "map", "U+202C POP DIRECTIONAL FORMATTING"),
    (lambda d: d.update(zones=[{"id": "works\u2069", "kind": "keepout", "polygon": [[1, 1], [2, 1], [2, 2]]}]),
     r"zones[0] (works\u2069).id", "U+2069 POP DIRECTIONAL ISOLATE"),
    (lambda d: d.update(blackout=[{"from": "2026-12-24", "reason": "Christmas\x1b]0;owned\x07"}]), "blackout[0].reason", "U+001B"),
    (lambda d: d.update(schedule=[{"name": "morning\t", "at": "08:30"}]), r"schedule[0] (morning\x09).name", "U+0009"),
])
def test_a_control_or_bidi_character_in_a_site_file_is_refused_naming_the_key_and_the_id(tmp_path, edit, where, char):
    path = demo_copy(tmp_path, edit)
    with pytest.raises(ConfigError) as err:
        load_site(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {where}: ") and char in message, message
    assert message.isprintable(), message  # (the error names the character; it never carries it)


def test_a_key_with_a_control_character_is_refused_and_the_cli_prints_it_escaped(tmp_path, capsys):
    from mission.cli import main

    path = demo_copy(tmp_path, lambda d: _first(d, "inspection").update({"dwell\x1b[31m": 5}))
    with pytest.raises(ConfigError, match=r"inspection\[0\] \(T1-front\): the key 'dwell\\x1b\[31m' holds U\+001B"):
        load_site(path)
    # typed by hand, with YAML's own escapes: a point name that would clear the operator's screen
    path = demo_copy(tmp_path)
    path.write_text(path.read_text(encoding="utf-8").replace("name: Transformer T1, front", 'name: "Transformer T1\\e[2J\\e[31m, front"'),
                    encoding="utf-8")
    assert main(["schedule", str(path), "--date", "2026-12-14"]) == 2
    err = capsys.readouterr().err
    assert "inspection[0] (T1-front).name: 'Transformer T1\\x1b[2J\\x1b[31m, front' holds U+001B" in err and "\x1b" not in err


def test_names_people_write_in_any_script_load(tmp_path):
    names = ["Трансформатор T1, ввод A", "变压器 T1 高压套管", "محول T1", "Schütz Q1 – 110 kV, ΔT-Messung"]

    def edit(d):
        for p, name in zip(d["inspection"], names):
            p["name"] = name
        d["inspection"][0]["tags"] = ["bay-1", "été"]

    site = load_site(demo_copy(tmp_path, edit))
    assert [p.name for p in site.config.inspection[:4]] == names
