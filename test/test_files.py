"""cdm_ros.files: JSON written whole, and paths as reports name them."""

from __future__ import annotations

import json

from cdm_ros.files import shown_path, write_json_atomic


def test_a_path_below_the_base_is_shown_relative_to_it(tmp_path) -> None:
    (tmp_path / "models").mkdir()
    assert shown_path(tmp_path / "models", base=tmp_path) == "models"


def test_a_path_outside_the_base_is_shown_absolute(tmp_path) -> None:
    inside, outside = tmp_path / "ws", tmp_path / "elsewhere" / "models"
    inside.mkdir()
    outside.mkdir(parents=True)
    assert shown_path(outside, base=inside) == str(outside.resolve())


def test_the_working_directory_is_the_default_base(tmp_path, monkeypatch) -> None:
    (tmp_path / "a" / "models").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "a")
    assert shown_path("models") == "models"
    assert shown_path(tmp_path / "a" / "models") == "models"


def test_json_is_written_whole_and_leaves_no_temporary_file(tmp_path) -> None:
    write_json_atomic(tmp_path / "sub" / "x.json", {"b": 1, "a": [1.5]})
    assert json.loads((tmp_path / "sub" / "x.json").read_text()) == {"a": [1.5], "b": 1}
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["x.json"]
