"""Progress bars: on for terminals or RINKFLOW_PROGRESS=1, off otherwise."""

from __future__ import annotations

import pytest

from flows import progress


@pytest.mark.parametrize(("value", "expected"), [("1", True), ("yes", True), ("0", False), ("off", False)])
def test_the_environment_switch_wins_over_the_terminal_test(monkeypatch: pytest.MonkeyPatch, value: str, expected: bool) -> None:
    monkeypatch.setenv("RINKFLOW_PROGRESS", value)
    assert progress.progress_enabled() is expected


def test_without_the_switch_a_bar_is_drawn_only_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("RINKFLOW_PROGRESS", raising=False)
    monkeypatch.setattr("sys.stderr.isatty", lambda: False)
    assert progress.progress_enabled() is False


def test_an_enabled_bar_writes_its_description_and_count_to_stderr(monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("RINKFLOW_PROGRESS", "1")
    with progress.bar(3, "g1 chunks", "chunk") as b:
        for _ in range(3):
            b.update(1)
    err = capsys.readouterr().err
    assert "g1 chunks" in err and "3/3" in err
