"""Season sources: a folder of videos or a manifest (YAML or CSV) listing the games.

Manifest fields per game (only ``video`` is required; relative paths resolve against the
manifest's folder):

``game_id`` (default: the video's stem), ``season`` (default: the manifest's or the caller's),
``date`` (ISO ``YYYY-MM-DD``), ``level`` (e.g. U13), ``home_team``, ``away_team``,
``light_team``/``dark_team`` (which team wears light / dark jerseys), ``light_colour``,
``dark_colour`` (``#rrggbb``), ``video``, ``fps`` (override), ``rink`` (template name such as
``nhl``/``international`` or a JSON file), ``roster`` (file), ``events`` (upstream impact events
file: CSV/JSON/Parquet).

YAML may be a list of games or a mapping ``{season: ..., defaults: {...}, games: [...]}``; CSV has
one header row with those field names.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from tasks.errors import ManifestError
from tasks.video import VIDEO_SUFFIXES

FIELDS: tuple[str, ...] = (
    "game_id",
    "season",
    "date",
    "level",
    "home_team",
    "away_team",
    "light_team",
    "dark_team",
    "light_colour",
    "dark_colour",
    "video",
    "fps",
    "rink",
    "roster",
    "events",
)
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")
_COLOUR_RE = re.compile(r"^#[0-9a-fA-F]{6}$")


@dataclass(frozen=True)
class GameSpec:
    """One game to ingest. ``game_id`` and ``season`` are safe as path parts (letters, digits,
    ``_ . -``)."""

    game_id: str
    season: str
    video: Path
    date: dt.date | None = None
    level: str | None = None
    home_team: str | None = None
    away_team: str | None = None
    light_team: str | None = None
    dark_team: str | None = None
    light_colour: str | None = None
    dark_colour: str | None = None
    fps: float | None = None
    rink: str = "nhl"
    roster: Path | None = None
    events: Path | None = None

    def __post_init__(self) -> None:
        for name in ("game_id", "season"):
            value = getattr(self, name)
            if not isinstance(value, str) or not _ID_RE.match(value):
                raise ManifestError(
                    f"{name} must be 1–128 letters, digits, '_', '.', '-' (starting alphanumeric), got {value!r}"
                )
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            raise ManifestError(f"game {self.game_id}: fps must be a positive number, got {self.fps!r}")
        for name in ("light_colour", "dark_colour"):
            value = getattr(self, name)
            if value is not None and not _COLOUR_RE.match(value):
                raise ManifestError(f"game {self.game_id}: {name} must look like #rrggbb, got {value!r}")


def _parse_date(value: Any, where: str) -> dt.date | None:
    if value is None or value == "":
        return None
    if isinstance(value, dt.datetime):
        return value.date()
    if isinstance(value, dt.date):
        return value
    try:
        return dt.date.fromisoformat(str(value).strip())
    except ValueError as exc:
        raise ManifestError(f"{where}: date must be YYYY-MM-DD, got {value!r}") from exc


def _opt_str(value: Any) -> str | None:
    if value is None:
        return None
    text = str(value).strip()
    return text or None


def _path(value: Any, base: Path) -> Path | None:
    text = _opt_str(value)
    if text is None:
        return None
    p = Path(text).expanduser()
    return p if p.is_absolute() else (base / p)


def _rink_spec(value: Any, base: Path) -> str:
    """A preset name as is; a template file (``.json``/``.yaml``) resolved against ``base``."""
    text = _opt_str(value) or "nhl"
    if Path(text).suffix.lower() in (".json", ".yaml", ".yml"):
        p = Path(text).expanduser()
        return str(p if p.is_absolute() else base / p)
    return text


def game_from_record(record: Mapping[str, Any], base: Path, season: str | None, where: str) -> GameSpec:
    """Build a :class:`GameSpec` from one manifest row; ``where`` names it in errors."""
    unknown = sorted(set(record) - set(FIELDS))
    if unknown:
        raise ManifestError(f"{where}: unknown field(s) {unknown}; allowed: {', '.join(FIELDS)}")
    video = _path(record.get("video"), base)
    if video is None:
        raise ManifestError(f"{where}: field 'video' is required (path to the game's video)")
    game_season = _opt_str(record.get("season")) or season
    if game_season is None:
        raise ManifestError(f"{where}: no season given (set 'season' in the row or the manifest, or --season)")
    fps_raw = record.get("fps")
    fps: float | None = None
    if _opt_str(fps_raw) is not None:
        try:
            fps = float(str(fps_raw))
        except ValueError as exc:
            raise ManifestError(f"{where}: fps must be a number, got {fps_raw!r}") from exc
    try:
        return GameSpec(
            game_id=_opt_str(record.get("game_id")) or video.stem,
            season=game_season,
            video=video,
            date=_parse_date(record.get("date"), where),
            level=_opt_str(record.get("level")),
            home_team=_opt_str(record.get("home_team")),
            away_team=_opt_str(record.get("away_team")),
            light_team=_opt_str(record.get("light_team")),
            dark_team=_opt_str(record.get("dark_team")),
            light_colour=_opt_str(record.get("light_colour")),
            dark_colour=_opt_str(record.get("dark_colour")),
            fps=fps,
            rink=_rink_spec(record.get("rink"), base),
            roster=_path(record.get("roster"), base),
            events=_path(record.get("events"), base),
        )
    except ManifestError as exc:
        raise ManifestError(f"{where}: {exc}") from exc


def _check_unique(games: Sequence[GameSpec], source: Path) -> None:
    seen: dict[tuple[str, str], Path] = {}
    for g in games:
        key = (g.season, g.game_id)
        if key in seen:
            raise ManifestError(
                f"{source}: duplicate game_id {g.game_id!r} in season {g.season!r} ({seen[key]} and {g.video})"
            )
        seen[key] = g.video


def _load_yaml(path: Path, season: str | None) -> list[GameSpec]:
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ManifestError(f"{path}: not valid YAML ({exc})") from exc
    defaults: Mapping[str, Any] = {}
    if isinstance(doc, Mapping):
        allowed = {"season", "defaults", "games"}
        unknown = sorted(set(doc) - allowed)
        if unknown:
            raise ManifestError(f"{path}: unknown top-level key(s) {unknown}; allowed: {sorted(allowed)}")
        season = _opt_str(doc.get("season")) or season
        defaults = doc.get("defaults") or {}
        if not isinstance(defaults, Mapping):
            raise ManifestError(f"{path}: 'defaults' must be a mapping, got {type(defaults).__name__}")
        rows = doc.get("games")
    else:
        rows = doc
    if not isinstance(rows, list) or not rows:
        raise ManifestError(f"{path}: expected a non-empty list of games, got {type(rows).__name__}")
    games = []
    for i, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise ManifestError(f"{path}: game #{i + 1} must be a mapping of fields, got {row!r}")
        games.append(game_from_record({**defaults, **row}, path.parent, season, f"{path}: game #{i + 1}"))
    return games


def _load_csv(path: Path, season: str | None) -> list[GameSpec]:
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if not reader.fieldnames:
            raise ManifestError(f"{path}: empty CSV (expected a header row with {', '.join(FIELDS)})")
        games = []
        for i, row in enumerate(reader):
            if None in row:
                raise ManifestError(f"{path}: line {i + 2} has more values than the header has columns")
            games.append(game_from_record(row, path.parent, season, f"{path}: line {i + 2}"))
    if not games:
        raise ManifestError(f"{path}: the CSV lists no games")
    return games


def load_season_source(source: str | Path, season: str | None = None) -> list[GameSpec]:
    """Games listed by ``source``: a folder (every video file in it, sorted, game id = stem) or a
    manifest (``.yaml``/``.yml``/``.csv``). ``season`` fills rows that name none.

    Raises:
        ManifestError: missing source, unsupported suffix, malformed rows, duplicate game ids,
            an empty folder, or a folder without a season.
    """
    src = Path(source).expanduser()
    if not src.exists():
        raise ManifestError(f"{src}: season source not found (expected a folder of videos or a manifest)")
    if src.is_dir():
        videos = sorted(p for p in src.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES)
        if not videos:
            raise ManifestError(f"{src}: folder holds no videos (looked for {', '.join(VIDEO_SUFFIXES)})")
        folder_season = season or src.name
        games = [
            game_from_record({"video": v.name}, src, folder_season, f"{src}: {v.name}") for v in videos
        ]
    elif src.suffix.lower() in (".yaml", ".yml"):
        games = _load_yaml(src, season)
    elif src.suffix.lower() == ".csv":
        games = _load_csv(src, season)
    elif src.suffix.lower() in VIDEO_SUFFIXES:
        games = [game_from_record({"video": src.name}, src.parent, season or "default", str(src))]
    else:
        raise ManifestError(f"{src}: unsupported season source suffix {src.suffix!r}; use a folder, .yaml, .csv or a video")
    _check_unique(games, src)
    return games
