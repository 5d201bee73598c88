"""Configuration files (docs/configuration.md): each section one options dataclass, every key
checked against its field's type, range and choices with errors that name the file, key and
value; ``config show`` writes a file that reads back to the same options; the docs list the
current defaults."""

import re
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from warpknee.deck.errors import DeckError
from warpknee.deck.options_table import field_comments, options_as_toml_values, read_options, toml_value
from warpknee.deck.reader import Table
from warpknee.instant.options import DriverOptions
from warpknee.knee.options import KneeRunOptions
from warpknee.studies.configuration import COMMANDS, SECTIONS, default_configuration, load_configuration

DOCS = Path(__file__).resolve().parents[2] / "docs" / "configuration.md"


@dataclass
class Sample:
    # a count
    n: int = 1
    x: float = field(default=0.5, metadata={"range": (0.0, 1.0)})  # a share
    word: str = field(default="a", metadata={"choices": ("a", "b")})
    flag: bool = False
    pair: tuple[float, float] = (1.0, 2.0)
    many: tuple[float, ...] = ()
    scales: dict[str, float] = field(default_factory=dict)


def _read(data: dict) -> Sample:
    return read_options(Sample, Table("f.toml", "sample", data))


def test_each_type_is_read_and_checked():
    s = _read({"n": 3, "x": 1, "word": "b", "flag": True, "pair": [3, 4.5], "many": [1, 2, 3], "scales": {"SO": 1.2}})
    assert s == Sample(3, 1.0, "b", True, (3.0, 4.5), (1.0, 2.0, 3.0), {"SO": 1.2})
    assert isinstance(s.x, float) and isinstance(s.pair[0], float)
    assert _read({}) == Sample()
    bad = [
        ({"n": 1.5}, "sample.n = 1.5: expected a whole number"),
        ({"n": True}, "sample.n = True: expected a whole number"),
        ({"x": 1.5}, "sample.x = 1.5: expected a number in [0, 1]"),
        ({"x": "half"}, "sample.x = 'half': expected a finite number"),
        ({"x": float("nan")}, "expected a finite number"),
        ({"word": "c"}, "sample.word = 'c': expected one of 'a', 'b'"),
        ({"flag": 1}, "sample.flag = 1: expected true or false"),
        ({"pair": [1.0]}, "sample.pair = [1.0]: expected a list of 2 values"),
        ({"scales": {"SO": "big"}}, "sample.scales.SO"),
        ({"typo": 1}, "sample.typo = 1: unknown key; the keys of [sample] are n, x, word"),
    ]
    for data, words in bad:
        with pytest.raises(DeckError, match=re.escape(words)):
            _read(data)
    with pytest.raises(DeckError, match=r"^f\.toml: "):
        _read({"n": "3"})


def test_field_comments_are_the_lines_above_or_the_one_after():
    notes = field_comments(Sample)
    assert notes["n"] == "a count" and notes["x"] == "a share" and notes["word"] == ""


def test_toml_values_read_back():
    import tomllib

    values = options_as_toml_values(Sample(pair=(0.1, 1e-9), scales={"a b": 2.0}, word='b"'))
    text = "\n".join(f"{k} = {toml_value(v)}" for k, v in values.items())
    assert tomllib.loads(text) == values


@pytest.mark.parametrize("command", COMMANDS)
def test_show_writes_a_file_that_reads_back_to_the_same_configuration(command, tmp_path):
    config = default_configuration(command)
    changed = {
        "stance": ("instant", {"adduction": "passive", "tolerance_Nm": 0.05}),
        "compression": ("compression", {"levels": 3, "maps_at": (250.0, 500.0)}),
        "flexion": ("flexion", {"step_deg": 30.0}),
        "laxity": ("laxity", {"angles_deg": (0.0, 45.0), "drawer_N": 134.0}),
        "validate": ("dimensions", {"medial_slope_deg": 6.0}),
        "muscle": ("muscle", {"group": "hamstrings", "held": "internal", "origin_shift_mm": (4.0, 0.0, -4.0)}),
    }[command]
    config = config.with_values(changed[0], **changed[1]).with_values("knee_run", rtol=1e-4, stabilization=(1.0, 2.0))
    path = tmp_path / "c.toml"
    path.write_text(config.toml())
    again = load_configuration(command, path)
    assert again.sections == config.sections and again.source == str(path)
    assert again.record()["knee_run"]["stabilization"] == [1.0, 2.0]


def test_a_file_with_an_unknown_section_or_bad_syntax_is_refused_by_name(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[knee]\nrtol = 1e-4\n")
    with pytest.raises(DeckError, match=r"c\.toml: knee = .*not a section of warpknee stance's configuration"):
        load_configuration("stance", path)
    path.write_text("[instant]\nmode = \n")
    with pytest.raises(DeckError, match=r"c\.toml: \(syntax\)"):
        load_configuration("stance", path)
    path.write_text("instant = 3\n")
    with pytest.raises(DeckError, match="expected a table"):
        load_configuration("stance", path)
    with pytest.raises(DeckError, match="no such configuration file"):
        load_configuration("stance", tmp_path / "missing.toml")
    with pytest.raises(ValueError, match="no configuration for 'drawer'"):
        load_configuration("drawer")


def test_the_stance_sections_make_the_drivers_options():
    config = default_configuration("stance").with_values("knee_run", path_rtol=0.0)
    options = config.driver_options()
    assert isinstance(options, DriverOptions) and options.run == KneeRunOptions(path_rtol=0.0)
    assert options == DriverOptions(run=KneeRunOptions(path_rtol=0.0))
    # every field the file sets has a comment users read in config show
    for command in COMMANDS:
        for name, (cls, _) in SECTIONS[command].items():
            if name == "dimensions":
                continue
            notes = field_comments(cls)
            missing = [f for f in options_as_toml_values(cls()) if not notes.get(f)]
            assert not missing, f"{cls.__name__}: no comment for {missing}"


def test_the_docs_list_the_current_defaults():
    text = DOCS.read_text()
    for command in COMMANDS:
        block = re.search(rf"### `{command}`\n\n```toml\n(.*?)```", text, re.S)
        assert block, command
        assert block.group(1) == default_configuration(command).toml(), (
            f"docs/configuration.md is out of date for {command}: regenerate its block from "
            f"`warpknee config show {command}`"
        )
