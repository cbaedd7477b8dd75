"""What the wheel carries, and scenarios named instead of given by path."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from setuptools import find_packages

from swarm import cli
from swarm.env import formation_v0
from swarm.scenario import ScenarioError, load_scenario, scenario_path, shipped_scenarios

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))


def test_the_wheel_lists_every_package_of_the_tree_and_the_scenarios():
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = find_packages(ROOT, include=["swarm", "swarm.*", "agents", "agents.*", "web",
                                         "web.*"])
    assert sorted(tool["packages"]) == sorted([*found, "swarm.scenarios"])
    assert tool["package-dir"] == {"swarm.scenarios": "scenarios"}
    assert tool["package-data"]["swarm.scenarios"] == ["*.toml", "*.jsonl"]


def test_the_shipped_scenarios_are_the_folder_s_files():
    assert list(shipped_scenarios()) == SHIPPED


@pytest.mark.parametrize("name", ["v5_corners", "v5_corners.toml"])
def test_a_bare_name_is_the_shipped_scenario_from_any_folder(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert scenario_path(name) == ROOT / "scenarios" / "v5_corners.toml"
    assert load_scenario(name).name == "v5_corners"


def test_a_file_is_used_before_a_shipped_name(tmp_path, monkeypatch):
    text = (ROOT / "scenarios" / "gust_only.toml").read_text()
    (tmp_path / "triangle_wind.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    assert load_scenario("triangle_wind.toml").name == "gust_only"  # the file here
    assert load_scenario("triangle_wind").name == "triangle_wind"  # no such file: the name


def test_a_path_is_a_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError, match=r"scenarios/triangle_wind\.toml: cannot read"):
        load_scenario("scenarios/triangle_wind.toml")  # (no such folder here)


def test_a_wrong_name_gets_one_line_with_every_name():
    with pytest.raises(ScenarioError) as err:
        load_scenario("triangle")
    text = str(err.value)
    assert "\n" not in text and text.startswith("triangle: no such file")
    assert all(name in text for name in SHIPPED)


@pytest.mark.parametrize("command", [["run"], ["launch"], ["compare"], ["check"],
                                     ["compare", "--controllers", "ladrc,pd"], ["warmup"]])
def test_every_command_that_takes_a_scenario_says_so_for_a_wrong_name(command, capsys):
    assert cli.main([command[0], "nope", *command[1:]]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nope: no such file" in err and "triangle_wind" in err


def test_swarm_scenarios_lists_each_shipped_scenario_in_one_line(capsys):
    assert cli.main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines[:-1]] == SHIPPED
    assert lines[-1] == f"({len(SHIPPED)} in {ROOT / 'scenarios'})"


def test_the_environment_takes_a_shipped_name_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env = formation_v0.parallel_env(scenario="gust_only", max_cycles=2)
    assert env.core.scenario.name == "gust_only"
    assert formation_v0.parallel_env(max_cycles=2).core.scenario.name == "triangle_wind"
