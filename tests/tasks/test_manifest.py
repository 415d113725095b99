"""Season sources: folders of videos, YAML and CSV manifests, and the errors malformed ones give."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest

from tasks.errors import ManifestError
from tasks.manifest import load_season_source


def _touch(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")
    return path


def test_a_folder_lists_its_videos_sorted_with_stem_ids_and_the_folder_as_season(tmp_path: Path) -> None:
    folder = tmp_path / "s2026"
    for name in ("g2.mp4", "g1.MOV", "notes.txt"):
        _touch(folder / name)
    games = load_season_source(folder)
    assert [(g.game_id, g.season) for g in games] == [("g1", "s2026"), ("g2", "s2026")]
    assert load_season_source(folder, season="2025-26")[0].season == "2025-26"


def test_a_yaml_manifest_applies_defaults_and_resolves_relative_paths(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text(
        """
season: "2025-26"
defaults: {level: U13, rink: nhl, light_colour: "#f0f0f0"}
games:
  - {game_id: g1, video: vids/a.mp4, date: 2025-11-02, home_team: Hawks, away_team: Owls, fps: 29.97,
     events: ev/g1.csv}
  - {video: /abs/b.mp4, level: U15, season: other, rink: rinks/small.json}
"""
    )
    g1, g2 = load_season_source(tmp_path / "m.yaml")
    assert g1.video == tmp_path / "vids/a.mp4" and g1.events == tmp_path / "ev/g1.csv"
    assert (g1.season, g1.level, g1.date, g1.fps, g1.home_team) == ("2025-26", "U13", dt.date(2025, 11, 2), 29.97, "Hawks")
    assert g1.light_colour == "#f0f0f0"
    assert (g2.game_id, g2.season, g2.level, g2.video) == ("b", "other", "U15", Path("/abs/b.mp4"))
    assert (g1.rink, g2.rink) == ("nhl", str(tmp_path / "rinks/small.json"))


def test_a_csv_manifest_reads_one_game_per_line(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text("game_id,video,date,fps\nx1,a.mp4,2026-01-05,\nx2,b.mp4,,25\n")
    games = load_season_source(tmp_path / "m.csv", season="s1")
    assert [(g.game_id, g.season, g.fps) for g in games] == [("x1", "s1", None), ("x2", "s1", 25.0)]
    assert games[0].date == dt.date(2026, 1, 5)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("games: [{game_id: a}]", "field 'video' is required"),
        ("games: [{video: a.mp4, colour: red}]", r"unknown field\(s\) \['colour'\]"),
        ("games: [{video: a.mp4, date: 02/11/2025}]", "date must be YYYY-MM-DD"),
        ("games: [{video: a.mp4, fps: fast}]", "fps must be a number"),
        ("games: [{video: a.mp4, fps: -3}]", "fps must be a positive number"),
        ("games: [{video: a.mp4, game_id: 'bad id/..'}]", "game_id must be"),
        ("games: [{video: a.mp4, dark_colour: navy}]", "dark_colour must look like #rrggbb"),
        ("games: [{video: a.mp4}, {video: b/a.mp4}]", "duplicate game_id 'a'"),
        ("games: []", "non-empty list of games"),
        ("seasons: x", r"unknown top-level key\(s\) \['seasons'\]"),
        ("games: [3]", "game #1 must be a mapping"),
        ("games: [{video: a.mp4", "not valid YAML"),
    ],
)
def test_a_malformed_yaml_manifest_names_the_file_the_game_and_the_problem(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("season: s1\n" + text if not text.startswith("season") else text)
    with pytest.raises(ManifestError, match=message) as err:
        load_season_source(path)
    assert "m.yaml" in str(err.value)


def test_a_yaml_manifest_without_any_season_asks_for_one(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text("- {video: a.mp4}\n")
    with pytest.raises(ManifestError, match="no season given"):
        load_season_source(tmp_path / "m.yaml")
    assert load_season_source(tmp_path / "m.yaml", season="s9")[0].season == "s9"


def test_malformed_csv_rows_and_sources_are_rejected(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text("game_id,video\nx1,a.mp4,extra\n")
    with pytest.raises(ManifestError, match="line 2 has more values"):
        load_season_source(tmp_path / "m.csv", season="s")
    (tmp_path / "e.csv").write_text("")
    with pytest.raises(ManifestError, match="empty CSV"):
        load_season_source(tmp_path / "e.csv", season="s")
    with pytest.raises(ManifestError, match="not found"):
        load_season_source(tmp_path / "missing")
    (tmp_path / "m.toml").write_text("")
    with pytest.raises(ManifestError, match="unsupported season source suffix"):
        load_season_source(tmp_path / "m.toml")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ManifestError, match="holds no videos"):
        load_season_source(tmp_path / "empty")


def test_a_single_video_is_a_one_game_season(tmp_path: Path) -> None:
    (game,) = load_season_source(_touch(tmp_path / "match_7.mp4"), season="s")
    assert (game.game_id, game.season) == ("match_7", "s")


def test_a_relative_folder_or_video_resolves_to_the_files_themselves(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # `rinkflow ingest season` from the folder's parent: the path was once joined to the folder twice
    _touch(tmp_path / "season" / "g1.mp4")
    monkeypatch.chdir(tmp_path)
    (game,) = load_season_source("season")
    assert game.video.is_file() and game.video.resolve() == (tmp_path / "season" / "g1.mp4").resolve()
    (one,) = load_season_source("season/g1.mp4")
    assert one.video.is_file() and one.video.resolve() == game.video.resolve()
