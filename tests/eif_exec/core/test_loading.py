"""The kernel's model loading: every config a person writes reports errors one way."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import pytest
from pydantic import Field

from api.settings import load_settings
from eif_exec.cell.config import load_cell_config, parse_cell_config
from eif_exec.core.errors import ConfigError, PlanError, SourceError
from eif_exec.core.loading import StrictModel, load_model, load_model_file, model_at
from perception.camera import CameraConfig, load_camera_config
from sim.config import load_sim_config


class _Dog(StrictModel):
    kind: Literal["dog"]
    bark_db: float = 60.0


class _Cat(StrictModel):
    kind: Literal["cat"]
    lives: int = 9


class _Leash(StrictModel):
    length_m: float = 1.0


class _Home(StrictModel):
    pet: Annotated[_Dog | _Cat, Field(discriminator="kind")]
    only: Annotated[_Dog, Field(discriminator="kind")] | None = None
    leashes: list[_Leash] = Field(default_factory=list)
    named: dict[str, _Leash] = Field(default_factory=dict)
    either: _Dog | _Leash | None = None


def test_model_at_resolves_discriminated_unions_lists_and_dicts() -> None:
    assert model_at(_Home, ()) is _Home
    assert model_at(_Home, ("pet",)) is None  # a union, until its tag says which
    assert model_at(_Home, ("pet", "cat")) is _Cat
    assert model_at(_Home, ("pet", "dog")) is _Dog
    assert model_at(_Home, ("only", "dog")) is _Dog  # a one-member discriminated union
    assert model_at(_Home, ("leashes", 3)) is _Leash
    assert model_at(_Home, ("named", "front")) is _Leash
    assert model_at(_Home, ("either", "_Leash")) is _Leash  # a smart union names the class


def test_unknown_keys_name_the_keys_of_their_section_through_unions() -> None:
    text = "pet: {kind: cat, livs: 3}\nonly: {kind: dog, bark: 1}\nleashes: [{lenght_m: 2}]\n"
    with pytest.raises(ConfigError) as info:
        load_model(text, "home.yaml", _Home)
    assert str(info.value).splitlines() == [
        "home.yaml:1:18: unknown key 'livs'; expected one of: kind, lives",
        "home.yaml:2:19: unknown key 'bark'; expected one of: kind, bark_db",
        "home.yaml:3:12: unknown key 'lenght_m'; expected one of: length_m",
    ]


def test_a_cell_config_typo_lists_the_keys_its_section_takes() -> None:
    text = (
        "version: 1\n"
        "arm: {type: ur, hots: 10.0.0.2}\n"
        "tool: {type: canopen, chanel: can0}\n"
        "camera: {type: opencv, sorce: 0}\n"
        "board: {pose: {yw_deg: 1}}\n"
    )
    with pytest.raises(ConfigError) as info:
        parse_cell_config(text, "cell.yaml")
    lines = str(info.value).splitlines()
    assert len(lines) == 4
    assert lines[0].startswith("cell.yaml:2:17: unknown key 'hots'; expected one of: type, host,")
    assert lines[1].startswith("cell.yaml:3:23: unknown key 'chanel'; expected one of: type,")
    assert "channel" in lines[1]
    assert lines[2].startswith("cell.yaml:4:24: unknown key 'sorce'; expected one of: type, source")
    assert lines[3].startswith("cell.yaml:5:16: unknown key 'yw_deg'; expected one of: x_mm,")


@pytest.mark.parametrize(
    ("loader", "text", "expected"),
    [
        (load_cell_config, "arm: {type: ur}\ntool: {type: modbus}\ncamera: [1]\n", ":3:9: camera:"),
        (load_camera_config, "intrinsics: {fx: -3}\n", ":1:18: intrinsics.fx: input should be"),
        (load_sim_config, "ports: {rtde: 70000}\n", ":1:15: ports.rtde: input should be"),
        (load_settings, "port: 70000\n", ":1:7: port: input should be"),
        (load_settings, "prot: 8000\n", ":1:1: unknown key 'prot'; expected one of: host, port,"),
    ],
)
def test_every_config_file_reports_errors_at_file_line_column(
    tmp_path: Path, loader: object, text: str, expected: str
) -> None:
    path = tmp_path / "config.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        loader(path)  # type: ignore[operator]
    assert str(info.value).startswith(f"{path}{expected}"), str(info.value)


@pytest.mark.parametrize("loader", [load_cell_config, load_camera_config, load_sim_config])
def test_an_unreadable_config_is_a_config_error_naming_the_file(
    tmp_path: Path, loader: object
) -> None:
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match=f"{missing}:1:1: file '{missing}' does not exist"):
        loader(missing)  # type: ignore[operator]
    with pytest.raises(ConfigError, match="is a folder, not a file"):
        loader(tmp_path)  # type: ignore[operator]


def test_settings_errors_name_the_variable_or_option_that_gave_the_value(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("EIF_SSE_HEARTBEAT_S", "-1")
    with pytest.raises(ConfigError, match=r"^<environment>:1:1: EIF_SSE_HEARTBEAT_S: Input should"):
        load_settings()
    monkeypatch.delenv("EIF_SSE_HEARTBEAT_S")
    with pytest.raises(ConfigError, match=r"^<command line>:1:1: --port: Input should be"):
        load_settings(port=-1)


def test_plans_and_configs_share_one_root() -> None:
    assert issubclass(PlanError, SourceError)
    assert issubclass(ConfigError, SourceError)
    assert not issubclass(ConfigError, PlanError)
    # a config model validates as a plain model too: the base adds no behaviour of its own
    assert load_model_file.__module__ == "eif_exec.core.loading"
    assert CameraConfig().peek_height_mm > 0
