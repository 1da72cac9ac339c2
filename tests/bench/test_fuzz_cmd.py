"""``dancingbox bench fuzz``: the table, the JSON, and the exit status on a crash."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import strategies as st

from bench import fuzz_schemas as fz
from rt.cli import main


def test_fuzz_command_prints_the_table_and_writes_json(tmp_path: Path, capsys) -> None:
    out = tmp_path / "fuzz.json"
    rc = main(["bench", "fuzz", "--cases", "20", "--schema", "msg.click", "--schema",
               "vmc.osc", "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "schema" in text and "slowest case ms" in text and "msg.click" in text
    got = json.loads(out.read_text())
    assert got["cases_per_schema"] == 20 and [s["schema"] for s in got["schemas"]] == [
        "msg.click", "vmc.osc"]
    for s in got["schemas"]:
        assert s["cases"] == s["accepted"] + s["rejected"] > 0 and s["crashes"] == 0


class _Crashy(fz.Schema):
    name = "test.crashy"
    what = "raises on inputs of 17 and more"

    def strategy(self) -> st.SearchStrategy:
        return st.integers(0, 50)

    def check(self, case: int) -> str:
        if case >= 17:
            raise KeyError(case)
        return fz.ACCEPTED if case % 2 else fz.REJECTED


def test_a_crash_exits_non_zero_with_the_minimal_input(monkeypatch, capsys) -> None:
    monkeypatch.setitem(fz.SCHEMAS, "test.crashy", _Crashy)
    assert main(["bench", "fuzz", "--cases", "20", "--schema", "test.crashy"]) == 1
    text = capsys.readouterr().out
    assert "CRASH test.crashy" in text and "minimal: KeyError: 17 " in text


@pytest.mark.parametrize("argv", [["--schema", "no.such"], ["--cases", "0"]])
def test_bad_arguments_are_named(argv: list[str], capsys) -> None:
    assert main(["bench", "fuzz", *argv]) == 2
    err = capsys.readouterr().err
    assert "unknown schema(s) ['no.such']" in err or "--cases must be >= 1" in err
