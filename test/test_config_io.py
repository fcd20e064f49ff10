"""The shared YAML -> dataclass loader: dotted-path errors, conversions by annotation, plain round trip."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from objdepth_ros.config_io import dataclass_from_dict, read_yaml_mapping, to_plain


@dataclass
class Inner:
    rate: float = 1.0
    count: int = 2
    size: tuple[int, int] | None = None
    names: tuple[str, ...] = ("a", "b")
    span: list[float] = field(default_factory=lambda: [0.0, 1.0])


@dataclass
class Outer:
    name: str = "x"
    inner: Inner = field(default_factory=Inner)
    extra: dict = field(default_factory=dict)


def test_unknown_nested_key_names_its_dotted_path_and_the_known_keys():
    with pytest.raises(ValueError, match=r"unknown key\(s\) inner\.rte; known: rate, count, size, names, span"):
        dataclass_from_dict(Outer, {"inner": {"rte": 2}})
    with pytest.raises(ValueError, match=r"^world: unknown key\(s\) nme"):
        dataclass_from_dict(Outer, {"nme": "y"}, what="world")


def test_values_are_converted_by_the_field_annotation():
    cfg = dataclass_from_dict(Outer, {"inner": {"rate": 3, "count": 4.0, "size": [64, 32], "names": ["c"],
                                                "span": [1, 2]}})
    assert cfg.inner == Inner(rate=3.0, count=4, size=(64, 32), names=("c",), span=[1.0, 2.0])
    assert type(cfg.inner.rate) is float and type(cfg.inner.count) is int and type(cfg.inner.span[0]) is float
    assert dataclass_from_dict(Outer, {"inner": {"size": None}}).inner.size is None


@pytest.mark.parametrize("data, message", [
    ({"inner": {"rate": "fast"}}, r"inner\.rate must be a number, got 'fast' \(str\)"),
    ({"inner": {"rate": True}}, r"inner\.rate must be a number"),
    ({"inner": {"count": 2.5}}, r"inner\.count must be an integer, got 2\.5"),
    ({"inner": {"size": [64]}}, r"inner\.size must be a list of 2 items"),
    ({"inner": {"span": [0, "b"]}}, r"inner\.span\[1\] must be a number"),
    ({"inner": {"names": "abc"}}, r"inner\.names must be a list"),
    ({"inner": 3}, r"'inner' must be a mapping, got 3 \(int\)"),
    ([1, 2], r"'top level' must be a mapping"),
])
def test_wrong_values_say_where_and_what(data, message):
    with pytest.raises(ValueError, match=message):
        dataclass_from_dict(Outer, data)


def test_empty_sections_keep_the_defaults():
    assert dataclass_from_dict(Outer, None) == Outer()
    assert dataclass_from_dict(Outer, {"inner": None}) == Outer()


def test_to_plain_round_trips_through_from_dict():
    cfg = Outer(name="y", inner=Inner(rate=0.5, size=(64, 32)), extra={"k": (1, 2)})
    plain = to_plain(cfg)
    assert plain == {"name": "y", "inner": {"rate": 0.5, "count": 2, "size": [64, 32], "names": ["a", "b"],
                                            "span": [0.0, 1.0]}, "extra": {"k": [1, 2]}}
    assert dataclass_from_dict(Outer, plain).inner == cfg.inner


def test_yaml_file_errors_name_the_file(tmp_path):
    p = tmp_path / "c.yaml"
    with pytest.raises(FileNotFoundError, match=r"world config .*c\.yaml does not exist \(see here\.yaml\)"):
        read_yaml_mapping(p, "world config", see="here.yaml")
    p.write_text("a: [1,\n")
    with pytest.raises(ValueError, match=r"c\.yaml is not valid YAML"):
        read_yaml_mapping(p, "world config")
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match=r"c\.yaml must be a mapping of keys, got list"):
        read_yaml_mapping(p, "world config")
    p.write_text("# nothing set\n")
    assert read_yaml_mapping(p, "world config") == {}
    p.write_text("inner:\n  rate: 2\n")
    assert read_yaml_mapping(p, "world config") == {"inner": {"rate": 2}}
