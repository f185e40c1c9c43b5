"""Packaging: every package folder is installed, and the scripts the README names exist."""

from __future__ import annotations

import os
import shutil
import subprocess
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_package_folder_is_listed_in_pyproject():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    mapped = {folder: name for name, folder in config["package-dir"].items()}
    found = set()
    for init in list((ROOT / "lerobot_graph_transporter").rglob("__init__.py")) + list(
        (ROOT / "envs").rglob("__init__.py")
    ):
        folder = init.parent.relative_to(ROOT).as_posix()
        if folder in mapped:
            found.add(mapped[folder])
        elif folder.startswith("envs/"):
            found.add(folder.removeprefix("envs/").replace("/", "."))
        else:
            found.add(folder.replace("/", "."))
    assert found == listed


def test_console_script_and_readme_commands():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert config["project"]["scripts"]["graph-transporter"] == "lerobot_graph_transporter.cli:main"
    assert config["project"]["name"].startswith("lerobot_policy_")
    readme = (ROOT / "README.md").read_text()
    assert "bash scripts/bootstrap.sh demo" in readme and "bash scripts/bootstrap.sh test" in readme
    assert "scripts/bootstrap.sh test" in (ROOT / ".ci" / "run").read_text()


def test_declared_license_ships_its_text():
    """The SPDX expression names Apache-2.0, so the files the wheel carries must hold that text."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "Apache-2.0"
    assert project["license-files"], "license-files lists no file"
    for name in project["license-files"]:
        text = (ROOT / name).read_text()
        assert "Apache License" in text and "Version 2.0, January 2004" in text, name
        assert "END OF TERMS AND CONDITIONS" in text, name


def test_the_wheel_carries_every_module_and_nothing_else(tmp_path):
    """What ``pip install`` of a built wheel gets (not the editable install the tests run on): every
    module of both packages under its import name, the plugin shim, the console script and the
    licence, and no tests, scripts or docs. Built from a copy, so no build/ lands in the checkout."""
    import sys
    import zipfile

    import pytest

    pytest.importorskip("setuptools")
    source = tmp_path / "source"
    for name in ("lerobot_graph_transporter", "envs"):
        shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, source / name)
    run = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--disable-pip-version-check", "--no-deps"]
        + ["--no-build-isolation", "-w", "dist", "."],
        cwd=source,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    (wheel,) = (source / "dist").glob("*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {n for n in names if n.endswith(".py")}
    expected = {
        p.relative_to(ROOT)
        .as_posix()
        .replace("lerobot_graph_transporter/plugin/", "lerobot_policy_graph_transporter/")
        for p in (ROOT / "lerobot_graph_transporter").rglob("*.py")
    } | {p.relative_to(ROOT / "envs").as_posix() for p in (ROOT / "envs").rglob("*.py")}
    assert modules == expected
    info = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert (
        "graph-transporter = lerobot_graph_transporter.cli:main" in zipfile.ZipFile(wheel).read(info).decode()
    )
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert not {n for n in names if n.split("/")[0] in ("tests", "scripts", "docs", "configs")}


def test_cli_help_lists_every_command(capsys):
    import pytest

    from lerobot_graph_transporter.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    commands = ("generate", "episodes", "merge", "pretrain-detector", "export-detector", "imitation")
    for command in (*commands, "evaluate", "reproduce", "demo"):
        assert command in out


def test_bootstrap_refuses_to_start_an_install_without_disk_space(tmp_path):
    venv = tmp_path / "env" / "venv"
    env = {**os.environ, "GT_VENV": str(venv), "GT_MIN_FREE_GB": str(10**9)}  # an exabyte
    done = subprocess.run(
        ["bash", str(ROOT / "scripts" / "bootstrap.sh"), "test"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1
    assert "MB free under" in done.stderr and "GT_MIN_FREE_GB" in done.stderr
    assert not venv.exists()  # stopped before creating anything


def test_every_command_line_option_explains_itself():
    import argparse

    from lerobot_graph_transporter.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    undocumented = [
        f"{name} {action.option_strings[0]}"
        for name, parser in sub.choices.items()
        for action in parser._actions
        if action.option_strings and not action.help
    ]
    assert undocumented == []


def test_help_shows_real_defaults_only():
    """Every subcommand's --help names its defaults, never a required option's "(default: None)"."""
    import argparse

    from lerobot_graph_transporter.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    pages = {name: parser.format_help() for name, parser in sub.choices.items()}
    assert not [name for name, page in pages.items() if "(default: None)" in page]
    assert "(default: 1500)" in pages["pretrain-detector"]  # an optional option keeps its default
    output = next(a for a in sub.choices["pretrain-detector"]._actions if "--output" in a.option_strings)
    assert output.required and "the .safetensors file to write\n" in pages["pretrain-detector"]


def test_help_keeps_examples_whole_and_says_each_default_once():
    """Wrapped help splits no word or command name, so that an example can be copied as printed."""
    import argparse

    from lerobot_graph_transporter.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    pages = {name: parser.format_help() for name, parser in sub.choices.items()}
    example = "graph_transporter:inference_masks=pick_only,place_source=chain,"
    example += "pick_prior=chain,chain_links=on_object"
    assert example in pages["reproduce"] and example in pages["demo"]
    assert "graph-transporter compare graph=" in " ".join(pages["compare"].split())
    assert "graph-transporter compare" in pages["compare"]  # not split at its hyphen
    for name, parser in sub.choices.items():
        for action in parser._actions:
            formatted = parser._get_formatter()._format_action(action)
            assert formatted.count("(default:") <= 1, (name, action.option_strings)
    assert "demo outputs/demo, paper outputs/reproduce" in " ".join(pages["demo"].split())
