"""The CLI's vocabulary is the library's: every option that sets a library quantity is spelled as its name.

A table (flag -> the dataclass or callable it feeds, and the field or parameter it sets) is checked against
the dataclasses' fields and the callables' signatures; every option of every command must be either in it
or in the short list of options that have no library counterpart (where to read and write, how to print).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect

import pytest

import robots
from planner.cli import run as run_cmd
from planner.cli.app import build_parser, main, run_experiment
from planner.cli.sense import RENAMED as SENSE_RENAMED
from planner.ik import PolynomialIK
from planner.planning.controller import Controller
from planner.planning.settings import DEFAULT_MODE, MODES, ControlSettings
from planner.runs import study
from planner.runs.closed_loop import simulate
from planner.sensing.arduino import ReplayReader, SerialReader
from planner.sensing.echo import EchoSensorModel, SensorTriplet
from planner.sensing.pipeline import SensingPipeline
from planner.sensing.readings import TripletReading
from planner.world.scenes import random_moving

#: flag -> (where the value goes, the field or parameter it sets), per command
NAMES: dict[str, dict[str, tuple[object, str]]] = {
    "ik": {
        "--n-links": (robots.nlink_arm, "n_links"),
        "--total-length": (robots.nlink_arm, "total_length"),
        "--target": (PolynomialIK.solve, "target"),
        "--critical-point": (PolynomialIK.solve, "critical_points"),  # repeatable: one point each
        "--solver": (PolynomialIK, "solver"),
    },
    "experiment": {"--quick": (run_experiment, "quick")},
    "study run": {
        "--scheduler": (study.run_study, "scheduler"),
        "--workers": (study.run_study, "workers"),
        "--limit": (study.run_study, "limit"),
        "--retry-failed": (study.run_study, "retry_failed"),
        "--flush-every": (study.run_study, "flush_every"),
    },
    "study summary": {"--by": (study.summarise, "by")},
    "view": {},
    "run": {
        "--n-links": (robots.nlink_arm, "n_links"),
        "--kind": (random_moving, "kind"),
        "--speed": (random_moving, "speed"),
        "--mode": (Controller, "mode"),
        "--duration": (simulate, "duration"),
        "--plant": (simulate, "plant"),
        "--period": (ControlSettings, "period"),
        "--port": (SerialReader, "port"),
        "--baud": (SerialReader, "baud"),
        "--frame": (TripletReading, "frame"),
    },
    "sense": {
        "--port": (SerialReader, "port"),
        "--baud": (SerialReader, "baud"),
        "--record": (SerialReader, "record"),
        "--overwrite": (SerialReader, "overwrite"),
        "--realtime": (ReplayReader, "realtime"),
        "--spacing": (SensorTriplet, "spacing"),
        "--create-below": (SensingPipeline, "create_below"),
        "--release-above": (SensingPipeline, "release_above"),
        "--danger-distance": (SensingPipeline, "danger_distance"),
        "--saturation-tolerance": (SensingPipeline, "saturation_tolerance"),
        "--temperature-c": (EchoSensorModel, "temperature_c"),
        "--frame": (TripletReading, "frame"),
        "--n-links": (robots.nlink_arm, "n_links"),
        "--q": (robots.Arm.frame_placement, "q"),
        "--max-lines": (SerialReader.readings, "max_lines"),
        "--max-readings": (SerialReader.readings, "max_readings"),
        "--duration": (SerialReader.readings, "duration"),
    },
}

#: options spelled apart from the library on purpose: flag -> (where it goes, the name there, why)
SPELLED_APART: dict[str, dict[str, tuple[object, str, str]]] = {
    "experiment": {"--out": (run_experiment, "out_dir", "every command and experiment script spells its result folder --out")},
    "study run": {"--out": (study.run_study, "out_dir", "every command spells its result folder --out")},
    "run": {"--out": (run_cmd.results_dir, "out_dir", "every command spells its result folder --out"),
            "--lockstep": (simulate, "clock", "a switch for clock='lockstep': the wall clock is the default")},
    "view": {"--http-port": (run_cmd.viz.serve, "port", "--port is a serial device in every command")},
}

#: options with no library counterpart, per command
CLI_ONLY: dict[str, set[str]] = {
    "": {"--version", "--debug"},
    "ik": set(),
    "experiment": {"--jobs"},
    "study run": {"--no-progress"},
    "study summary": {"--markdown", "--report", "--vs-oracle"},
    "view": {"--file", "--no-browser", "--print-only", "--screenshot", "--time", "--size"},
    "run": {"--scenario", "--random", "--seed", "--hil", "--hil-frames", "--hil-only", "--commands"},
    "sense": {"--replay", "--json", "--verbose", "--debug"},
}


def _commands() -> dict[str, argparse.ArgumentParser]:
    """Every command's parser by its words (``""`` the top level, ``"study run"``, ...)."""
    out: dict[str, argparse.ArgumentParser] = {}

    def walk(words: str, parser: argparse.ArgumentParser) -> None:
        out[words] = parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(f"{words} {name}".strip(), sub)

    walk("", build_parser())
    return out


def _flags(parser: argparse.ArgumentParser) -> set[str]:
    """The long spelling of every option of ``parser`` (``-h``/``--help`` aside)."""
    return {max(a.option_strings, key=len) for a in parser._actions
            if a.option_strings and not isinstance(a, argparse._HelpAction)}


def _names(owner: object) -> set[str]:
    if dataclasses.is_dataclass(owner):
        return {f.name for f in dataclasses.fields(owner)}
    return set(inspect.signature(owner).parameters)


def test_every_option_is_a_library_name_or_listed_as_cli_only():
    commands = _commands()
    leaves = {w for w in commands if w not in ("", "study")}
    assert leaves == set(NAMES)
    for words, parser in commands.items():
        if words == "study":
            continue
        known = set(NAMES.get(words, {})) | set(SPELLED_APART.get(words, {})) | CLI_ONLY[words]
        assert _flags(parser) == known, words


@pytest.mark.parametrize("words, flag, owner, attribute",
                         [(w, f, o, a) for w, table in NAMES.items() for f, (o, a) in table.items()])
def test_options_are_spelled_as_the_library_names_them(words, flag, owner, attribute):
    assert attribute in _names(owner), (words, flag)
    action = next(a for a in _commands()[words]._actions if flag in a.option_strings)
    singular = attribute[:-1] if action.__class__.__name__ == "_AppendAction" else attribute
    assert flag == "--" + singular.replace("_", "-")


def test_options_spelled_apart_name_a_real_attribute_and_say_why():
    for words, table in SPELLED_APART.items():
        for flag, (owner, attribute, why) in table.items():
            assert attribute in _names(owner) and why, (words, flag)
    # a serial device is --port wherever a command takes one, and nothing else is
    for words, parser in _commands().items():
        if "--port" in _flags(parser):
            assert NAMES[words]["--port"] == (SerialReader, "port")


def test_scenario_choices_are_the_scenarios_own_names():
    assert set(run_cmd.SCENARIOS) == {"paper_semicircle_column", "two_obstacles", "free"}
    for name, build in run_cmd.SCENARIOS.items():
        assert build(4).name == name


def test_mode_choices_and_default_are_the_library_s():
    (mode,) = [a for a in _commands()["run"]._actions if "--mode" in a.option_strings]
    assert list(mode.choices) == [m.value for m in MODES] and mode.default == DEFAULT_MODE.value


@pytest.mark.parametrize("argv, new", [
    (["ik", "--links", "4", "--target", "0.5", "0", "0.2"], "--n-links"),
    (["ik", "--length", "1", "--target", "0.5", "0", "0.2"], "--total-length"),
    (["run", "--scenario", "free", "--links", "4"], "--n-links"),
    (["run", "--scenario", "paper_column"], "paper_semicircle_column"),
    (["view", "results/x", "--port", "8000"], "--http-port"),
    *[(["sense", "--replay", "x.log", old, "0.3"], new) for old, new in SENSE_RENAMED.items()],
])
def test_an_old_spelling_is_refused_with_the_valid_options_and_its_new_name(argv, new, capsys):
    assert main(argv) == 2
    usage, _, message = capsys.readouterr().err.partition(f"planner {argv[0]}: error: ")
    assert usage.startswith(f"usage: planner {argv[0]} ") and new in usage  # the command's usage lists its options
    assert f"is now {new}" in message
    assert main([argv[0], "--help"]) == 0
    assert "renamed to the library's names" in " ".join(capsys.readouterr().out.split())  # --help says so


def test_no_abbreviation_stands_for_an_option(capsys):
    # --release would otherwise be taken for --release-above, --danger for --danger-distance
    assert main(["sense", "--replay", "x.log", "--release", "0.5"]) == 2
    assert main(["sense", "--replay", "x.log", "--danger", "0.5"]) == 2
    assert "unrecognized arguments" in capsys.readouterr().err
