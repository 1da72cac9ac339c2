"""The README's two set-up commands and CI agree."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _setup_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set up", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(?:bash|sh)?\n(.+?)\n```", section)


def test_readme_has_exactly_two_single_line_setup_commands() -> None:
    cmds = _setup_commands()
    assert len(cmds) == 2, cmds
    assert all("\n" not in c for c in cmds)
    assert "dancingbox demo" in cmds[0]
    assert "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    test_cmd = _setup_commands()[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in ci


def test_pyproject_pins_torch_exactly() -> None:
    py = (ROOT / "pyproject.toml").read_text()
    assert '"torch==2.13.0"' in py
    assert re.search(r'"torch[<>~]', py) is None


def test_readme_test_command_installs_the_browser_test_packages() -> None:
    """A fresh machine has no chromium: the README's own command installs it (issue 18)."""
    import os

    test_cmd = _setup_commands()[1]
    first = test_cmd.split("&&")[0].strip()
    assert first == ".ci/system-deps", test_cmd
    script = ROOT / ".ci" / "system-deps"
    assert os.access(script, os.X_OK)
    text = script.read_text()
    for needed in ("chromium", "chromium-driver", "command -v chromedriver", "apt-get install"):
        assert needed in text, needed


def test_plotting_dependency_is_in_the_base_install() -> None:
    """Every command plots on the plain install (``pip install -e .``, issue 18)."""
    py = (ROOT / "pyproject.toml").read_text()
    base = py.split("dependencies = [", 1)[1].split("]", 1)[0]
    assert '"matplotlib' in base
