#!/usr/bin/env python
"""Write docs/results.md from docs/results_spec.yaml: every section's prose, commands and table.

    tools/results_page.py --list                    the sections and the commands of each
    tools/results_page.py --run [SECTION ...]       run the sections' commands (all by default), rewrite the page
    tools/results_page.py --render-only             rebuild the page from the stored outputs, running nothing

The spec declares each section's commands and how its table is made from the JSON files they
write under results/bench/SECTION/ (written {out} in the commands). --run renders the sections it
ran from their fresh outputs and keeps every other section's table from the existing page;
--render-only renders each section from its stored outputs and keeps the page's table for the
others; where only some of a section's outputs are stored, each row without one keeps the page's
row of the same labels (after a run of some of the section's commands). A static section's table
is the spec's own (its command prints the figures): --list marks it and --run does not run it.
`make bench` is --run of every section (hours on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import string
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import MISSING, Field, dataclass, fields
from pathlib import Path
from typing import Any

from odom.errors import OdomError
from tools._common import REPO_ROOT, main_guard

DEFAULT_SPEC = REPO_ROOT / "docs" / "results_spec.yaml"
DEFAULT_PAGE = REPO_ROOT / "docs" / "results.md"
DEFAULT_RESULTS = REPO_ROOT / "results" / "bench"
INTERPRETER = ".venv/bin/python"  # how the page writes the word `python` of a command
WRAP = 120  # a displayed command breaks before an option once its line would pass this width
STATIC_NOTE = "# static table: the command prints its figures, and docs/results_spec.yaml keeps them as measured"


class ResultsPageError(OdomError):
    """The spec, a stored output or the page is invalid, or a section's command failed."""


# ---- the records a table's rows read ------------------------------------------------------------


def read_json(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ResultsPageError(f"{path}: cannot read it ({exc.strerror})") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ResultsPageError(f"{path}: not valid JSON ({exc})") from exc


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _checked(value: Any, field: Field, path: Path) -> Any:
    """`value` as `field` declares it (types written as annotations: 'float | None', 'str', ...)."""
    kind = str(field.type)
    if value is None:
        if "None" in kind:
            return None
        raise ResultsPageError(f"{path}: '{field.name}' is null")
    if kind.startswith("str"):
        ok = isinstance(value, str)
    elif kind.startswith("tuple"):
        ok = isinstance(value, list) and all(_is_number(v) for v in value)
        value = tuple(value) if ok else value
    else:
        ok = _is_number(value)
    if not ok:
        raise ResultsPageError(f"{path}: '{field.name}' should be {kind.split(' |')[0]}, got {json.dumps(value)[:60]}")
    return value


def take_fields(cls: type, data: Any, path: Path) -> Any:
    """An instance of the dataclass `cls` from the JSON object `data`, key by field name; a
    missing key is an error unless the field has a default."""
    if not isinstance(data, dict):
        raise ResultsPageError(f"{path}: expected a JSON object, got {type(data).__name__}")
    values = {}
    for f in fields(cls):
        if f.name in data:
            values[f.name] = _checked(data[f.name], f, path)
        elif f.default is MISSING:
            raise ResultsPageError(f"{path}: no key '{f.name}'")
    return cls(**values)


def span(values: Sequence[float], spec: str) -> str:
    return f"{format(min(values), spec)}–{format(max(values), spec)}"


def _check_method(data: Any, row: Row, path: Path) -> None:
    if row.method is not None and isinstance(data, dict) and data.get("method") != row.method:
        raise ResultsPageError(f"{path}: holds method {data.get('method')!r}, the row asks for {row.method!r}")


def _pick_run(items: list, row: Row, path: Path) -> Any:
    """The item of bench_odometry's odometry.json with the row's method (and sequence)."""
    if row.method is None:
        raise ResultsPageError(f"{path}: holds several runs; the row must name its method (and sequence)")
    found = [i for i in items if isinstance(i, dict) and i.get("method") == row.method
             and (row.sequence is None or i.get("sequence") == row.sequence)]
    if len(found) != 1:
        held = ", ".join(f"{i.get('sequence')} {i.get('method')}" for i in items if isinstance(i, dict))
        want = f"{row.sequence} {row.method}" if row.sequence else row.method
        raise ResultsPageError(f"{path}: {len(found)} runs match {want} (it holds: {held or 'nothing'})")
    return found[0]


def _reinit_fields(reinit: dict, data: dict, path: Path) -> dict:
    from odom.metrics import ReinitCounts

    try:
        counts = ReinitCounts(**reinit)
    except TypeError as exc:
        raise ResultsPageError(f"{path}: reinitialisations: {exc}") from exc
    stage = data.get("stage_ms") or {}
    per = None
    if counts.total and _is_number(stage.get("reinit_ms")) and _is_number(data.get("frames")):
        per = stage["reinit_ms"] * data["frames"] / counts.total
    return {"reinit_summary": counts.summary(), "ms_per_reinit": per, "ms_per_global_estimate": counts.ms_per_global_run}


@dataclass(frozen=True)
class OdometryRecord:
    """One run: a row of bench_odometry's odometry.json or run_sequence's metrics.json."""

    method: str
    sequence: str | None = None
    frames: int | None = None
    path_m: float | None = None
    kitti_t_rel_pct: float | None = None
    kitti_r_rel_deg_per_100m: float | None = None
    ate_rmse_m: float | None = None
    end_error_m: float | None = None
    rpe_rot_deg: float | None = None
    rpe_trans_m: float | None = None
    seconds_per_frame: float | None = None
    peak_rss_mb: float | None = None
    keyframes: int | None = None
    loop_closures: int | None = None
    loop_closures_withdrawn: int | None = None
    startup_frames: int | None = None
    fallbacks: int | None = None
    icp_seeded_by_rienet: int | None = None
    time_ratio_to_kiss_icp: float | None = None
    time_ratio_rounds: tuple[float, ...] | None = None
    # metrics.json's loop_closure_errors: the closures in the graph against the ground truth
    closure_max_rot_deg: float | None = None
    closure_max_trans_m: float | None = None
    closure_mean_mahalanobis2: float | None = None
    # metrics.json's reinitialisations: by trigger ("start 1, gap 6 (global kept 3)"), and the mean
    # wall time of one (its stage_ms.reinit_ms over the frames), and of one global registration in them
    reinit_summary: str | None = None
    ms_per_reinit: float | None = None
    ms_per_global_estimate: float | None = None

    @classmethod
    def load(cls, path: Path, row: Row) -> OdometryRecord:
        data = read_json(path)
        if isinstance(data, list):
            data = _pick_run(data, row, path)
        _check_method(data, row, path)
        closures = data.get("loop_closure_errors") if isinstance(data, dict) else None
        if isinstance(closures, dict):
            data = dict(data, closure_max_rot_deg=closures.get("max_rot_deg"),
                        closure_max_trans_m=closures.get("max_trans_m"),
                        closure_mean_mahalanobis2=closures.get("mean_mahalanobis2"))
        reinit = data.get("reinitialisations") if isinstance(data, dict) else None
        if isinstance(reinit, dict):
            data = dict(data, **_reinit_fields(reinit, data, path))
        return take_fields(cls, data, path)


    @property
    def path_km(self) -> float | None:
        return None if self.path_m is None else self.path_m / 1000

    @property
    def rpe_trans_cm(self) -> float | None:
        return None if self.rpe_trans_m is None else self.rpe_trans_m * 100

    @property
    def ms_per_frame(self) -> float | None:
        return None if self.seconds_per_frame is None else self.seconds_per_frame * 1000

    @property
    def closure_max_trans_cm(self) -> float | None:
        return None if self.closure_max_trans_m is None else self.closure_max_trans_m * 100

    @property
    def time_vs_kiss_icp(self) -> str | None:
        """'1.352 (1.247–1.431)': the median ratio to kiss-icp's time and its rounds' span."""
        ratio = self.time_ratio_to_kiss_icp
        if ratio is None:
            return None
        if self.method == "kiss-icp":
            return "1.0"
        rounds = self.time_ratio_rounds or ()
        return f"{ratio:.3f} ({span(rounds, '.3f')})" if len(rounds) > 1 else f"{ratio:.3g}"


@dataclass(frozen=True)
class RegistrationRecord:
    """One method of bench_registration --json-dir (odom.registration_bench.AccuracyResult)."""

    method: str
    mae_r_deg: float
    mae_t_m: float
    mie_r_deg: float
    mie_t_m: float
    ms_per_pair: float
    pairs: int
    gap: int
    inlier_auc: float | None = None
    right_fraction: float | None = None

    @classmethod
    def load(cls, path: Path, row: Row) -> RegistrationRecord:
        data = read_json(path)
        _check_method(data, row, path)
        return take_fields(cls, data, path)


@dataclass(frozen=True)
class FrontendSpeedRecord:
    """bench_speed --json: rounds of both front ends frame by frame (odom.speed.SpeedComparison)."""

    frames: int
    ratio: float
    baseline_ms: float
    candidate_ms: float
    round_baseline_ms: tuple[float, ...]
    round_candidate_ms: tuple[float, ...]
    prepare_ms: float | None = None  # the learned front end's stages, medians over rounds
    rienet_ms: float | None = None
    refine_ms: float | None = None
    covariance_ms: float | None = None
    keyframe_ms: float | None = None
    loop_closure_ms: float | None = None
    graph_ms: float | None = None
    reinit_ms: float | None = None
    other_ms: float | None = None
    ratio_without_reinit: float | None = None  # the ratio with the start's one-off re-initialisation taken out

    @classmethod
    def load(cls, path: Path, row: Row) -> FrontendSpeedRecord:
        data = read_json(path)
        rounds = data.get("rounds") if isinstance(data, dict) else None
        if not isinstance(rounds, list) or not rounds or not all(isinstance(r, dict) for r in rounds):
            raise ResultsPageError(f"{path}: 'rounds' should be a non-empty list of objects")
        stages = data.get("candidate_stages") or {}
        if not isinstance(stages, dict):
            raise ResultsPageError(f"{path}: 'candidate_stages' should be an object or null")
        flat = dict(stages, **{k: v for k, v in data.items() if k not in ("rounds", "candidate_stages")},
                    round_baseline_ms=[r.get("baseline_ms") for r in rounds],
                    round_candidate_ms=[r.get("candidate_ms") for r in rounds])
        return take_fields(cls, flat, path)

    @property
    def baseline_range(self) -> str:
        return span(self.round_baseline_ms, ".1f")

    @property
    def candidate_range(self) -> str:
        return span(self.round_candidate_ms, ".1f")

    @property
    def ratio_range(self) -> str:
        return span([c / b for b, c in zip(self.round_baseline_ms, self.round_candidate_ms)], ".3f")


@dataclass(frozen=True)
class RegistrationSpeedRecord:
    """bench_registration --speed --json (odom.registration_bench.SpeedResult)."""

    preset: str
    points: int
    ms_median: float
    peak_rss_mb: float
    kiss_icp_ms_median: float
    ratio_to_kiss_icp: float
    prepared_source_ms_median: float
    no_init_ms_median: float
    preprocess_ms_median: float
    network_ms_median: float

    @classmethod
    def load(cls, path: Path, row: Row) -> RegistrationSpeedRecord:
        return take_fields(cls, read_json(path), path)


@dataclass(frozen=True)
class TrainStepRecord:
    """bench_train_step --json: median step times [s] over the rounds and each round's speed-up."""

    threads: int
    old_s: float
    new_s: float
    new_global_s: float
    new_guided_s: float
    ratios: tuple[float, ...]

    @classmethod
    def load(cls, path: Path, row: Row) -> TrainStepRecord:
        record = take_fields(cls, read_json(path), path)
        if not record.ratios:
            raise ResultsPageError(f"{path}: 'ratios' is empty")
        return record

    old_ms = property(lambda self: self.old_s * 1e3)
    new_ms = property(lambda self: self.new_s * 1e3)
    new_global_ms = property(lambda self: self.new_global_s * 1e3)
    new_guided_ms = property(lambda self: self.new_guided_s * 1e3)
    old_steps_per_hour = property(lambda self: 3600 / self.old_s)
    new_steps_per_hour = property(lambda self: 3600 / self.new_s)

    @property
    def speedup(self) -> float:
        ordered = sorted(self.ratios)
        mid = len(ordered) // 2
        return ordered[mid] if len(ordered) % 2 else (ordered[mid - 1] + ordered[mid]) / 2

    @property
    def speedup_range(self) -> str:
        return span(self.ratios, ".2f")


@dataclass(frozen=True)
class LoggingRecord:
    """odom.rerun_viz.LoggingCost as JSON: the rerun visualizer's time per frame [ms]."""

    ms_per_frame: float
    ms_per_frame_incl_close: float

    @classmethod
    def load(cls, path: Path, row: Row) -> LoggingRecord:
        return take_fields(cls, read_json(path), path)


SOURCES: dict[str, type] = {"odometry": OdometryRecord, "registration": RegistrationRecord,
                            "frontend-speed": FrontendSpeedRecord, "registration-speed": RegistrationSpeedRecord,
                            "train-step": TrainStepRecord, "logging": LoggingRecord}


def record_attributes(cls: type) -> set[str]:
    """The names a cell template may use: the record's fields and properties."""
    return {f.name for f in fields(cls)} | {n for n, v in vars(cls).items() if isinstance(v, property)}


# ---- the spec -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    argv: tuple[str, ...]
    stdout: str | None = None  # a file of the section folder that receives the command's standard output


@dataclass(frozen=True)
class ConfigFile:
    name: str  # written to the section folder before its commands run
    text: str


@dataclass(frozen=True)
class Column:
    header: str
    cell: str  # a template: "{ate_rmse_m:.4g}", or "{alias.field}" in a row of several files


@dataclass(frozen=True)
class RowFile:
    alias: str  # "" when the row reads one file
    path: str  # relative to the section folder


@dataclass(frozen=True)
class Row:
    labels: tuple[str, ...]
    files: tuple[RowFile, ...]
    method: str | None = None
    sequence: str | None = None


@dataclass(frozen=True)
class Table:
    source: str  # a key of SOURCES
    labels: tuple[str, ...]
    columns: tuple[Column, ...]
    rows: tuple[Row, ...]


@dataclass(frozen=True)
class Section:
    name: str
    title: str
    intro: str
    notes: str
    commands: tuple[Command, ...]
    configs: tuple[ConfigFile, ...]
    table: Table | None  # None for a static section
    static: str | None  # the table as measured, for a command that prints its figures

    @property
    def is_static(self) -> bool:
        return self.static is not None


@dataclass(frozen=True)
class Group:
    title: str
    intro: str
    sections: tuple[Section, ...]


@dataclass(frozen=True)
class PageSpec:
    path: Path
    title: str
    intro: str
    groups: tuple[Group, ...]

    def sections(self) -> list[Section]:
        return [s for g in self.groups for s in g.sections]

    def select(self, names: Sequence[str]) -> list[Section]:
        """The named sections in page order (every parsed one for no names); static ones are refused."""
        known = {s.name: s for s in self.sections()}
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ResultsPageError(f"{self.path}: no section {', '.join(unknown)}; sections: {', '.join(known)}")
        static = [n for n in names if known[n].is_static]
        if static:
            raise ResultsPageError(f"section {', '.join(static)} is static: its command prints its figures, so run it "
                                   f"by hand and edit its table in {self.path}")
        return [s for s in self.sections() if (s.name in names if names else not s.is_static)]


SECTION_NAME = re.compile(r"[a-z0-9][a-z0-9-]*")


class SpecReader:
    """docs/results_spec.yaml as a PageSpec; every error names the file and the place in it."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, where: str, problem: str) -> ResultsPageError:
        return ResultsPageError(f"{self.path}: {where}: {problem}")

    def mapping(self, data: Any, where: str, required: Sequence[str], optional: Sequence[str] = ()) -> dict:
        if not isinstance(data, dict):
            raise self.fail(where, f"expected a mapping, got {type(data).__name__}")
        missing = [k for k in required if k not in data]
        extra = [k for k in data if k not in required and k not in optional]
        if missing or extra:
            raise self.fail(where, "; ".join(([f"missing {', '.join(missing)}"] if missing else [])
                                             + ([f"unknown key {', '.join(map(str, extra))}"] if extra else [])))
        return data

    def text(self, data: dict, key: str, where: str, default: str | None = None) -> str:
        value = data.get(key, default)
        if not isinstance(value, str):
            raise self.fail(where, f"'{key}' should be text")
        return value

    def texts(self, value: Any, where: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(where, "expected a list of text")
        return tuple(value)

    def read(self) -> PageSpec:
        import yaml

        try:
            data = yaml.safe_load(self.path.read_text())
        except OSError as exc:
            raise ResultsPageError(f"{self.path}: cannot read it ({exc.strerror})") from exc
        except yaml.YAMLError as exc:
            raise ResultsPageError(f"{self.path}: not valid YAML ({exc})") from exc
        top = self.mapping(data, "the top level", ["title", "groups"], ["intro"])
        if not isinstance(top["groups"], list) or not top["groups"]:
            raise self.fail("groups", "expected a non-empty list")
        groups = tuple(self.group(g, f"group {i + 1}") for i, g in enumerate(top["groups"]))
        names = [s.name for g in groups for s in g.sections]
        doubled = sorted({n for n in names if names.count(n) > 1})
        if doubled:
            raise self.fail("sections", f"names used twice: {', '.join(doubled)}")
        return PageSpec(self.path, self.text(top, "title", "the top level"), self.text(top, "intro", "the top level", ""),
                        groups)

    def group(self, data: Any, where: str) -> Group:
        g = self.mapping(data, where, ["title", "sections"], ["intro"])
        if not isinstance(g["sections"], list) or not g["sections"]:
            raise self.fail(where, "'sections' should be a non-empty list")
        sections = tuple(self.section(s, f"{where}, section {i + 1}") for i, s in enumerate(g["sections"]))
        return Group(self.text(g, "title", where), self.text(g, "intro", where, ""), sections)

    def section(self, data: Any, where: str) -> Section:
        s = self.mapping(data, where, ["name", "title", "commands"], ["intro", "notes", "configs", "table", "static"])
        name = self.text(s, "name", where)
        if not SECTION_NAME.fullmatch(name):
            raise self.fail(where, f"name {name!r} should be lower-case letters, digits and dashes")
        where = f"section {name}"
        if ("table" in s) == ("static" in s):
            raise self.fail(where, "give either 'table' or 'static'")
        if not isinstance(s["commands"], list) or not s["commands"]:
            raise self.fail(where, "'commands' should be a non-empty list")
        commands = tuple(self.command(c, f"{where}, command {i + 1}") for i, c in enumerate(s["commands"]))
        configs = tuple(self.config(c, f"{where}, config {i + 1}") for i, c in enumerate(s.get("configs") or []))
        table = self.table(s["table"], f"{where}, table") if "table" in s else None
        static = self.text(s, "static", where) if "static" in s else None
        return Section(name, self.text(s, "title", where), self.text(s, "intro", where, ""),
                       self.text(s, "notes", where, ""), commands, configs, table, static)

    def command(self, data: Any, where: str) -> Command:
        if isinstance(data, str):
            data = {"argv": data}
        c = self.mapping(data, where, ["argv"], ["stdout"])
        try:
            argv = tuple(shlex.split(c["argv"])) if isinstance(c["argv"], str) else self.texts(c["argv"], where)
        except ValueError as exc:
            raise self.fail(where, f"cannot split it into words ({exc})") from exc
        if not argv:
            raise self.fail(where, "empty command")
        return Command(argv, self.text(c, "stdout", where) if "stdout" in c else None)

    def config(self, data: Any, where: str) -> ConfigFile:
        c = self.mapping(data, where, ["name", "text"])
        return ConfigFile(self.text(c, "name", where), self.text(c, "text", where))

    def table(self, data: Any, where: str) -> Table:
        t = self.mapping(data, where, ["source", "labels", "columns", "rows"])
        if t["source"] not in SOURCES:
            raise self.fail(where, f"unknown source {t['source']!r}; sources: {', '.join(SOURCES)}")
        labels = self.texts(t["labels"], f"{where}, labels")
        if not isinstance(t["columns"], list) or not isinstance(t["rows"], list) or not t["rows"]:
            raise self.fail(where, "'columns' should be a list and 'rows' a non-empty list")
        columns = tuple(Column(self.text(c, "header", where), self.text(c, "cell", where))
                        for c in (self.mapping(c, f"{where}, column", ["header", "cell"]) for c in t["columns"]))
        rows = tuple(self.row(r, f"{where}, row {i + 1}", len(labels)) for i, r in enumerate(t["rows"]))
        table = Table(t["source"], labels, columns, rows)
        for i, row in enumerate(rows):
            for column in columns:
                self.check_cell(table, row, column, f"{where}, row {i + 1}, column '{column.header}'")
        return table

    def row(self, data: Any, where: str, label_count: int) -> Row:
        r = self.mapping(data, where, ["labels"], ["file", "files", "method", "sequence"])
        labels = self.texts(r["labels"], f"{where}, labels")
        if len(labels) != label_count:
            raise self.fail(where, f"{len(labels)} labels for {label_count} label columns")
        if ("file" in r) == ("files" in r):
            raise self.fail(where, "give either 'file' or 'files'")
        if "file" in r:
            files = (RowFile("", self.text(r, "file", where)),)
        else:
            named = r["files"]
            if not isinstance(named, dict) or not named or not all(isinstance(v, str) for v in named.values()):
                raise self.fail(where, "'files' should map aliases to paths")
            files = tuple(RowFile(str(alias), path) for alias, path in named.items())
        select = {k: self.text(r, k, where) for k in ("method", "sequence") if k in r}
        return Row(labels, files, **select)

    def check_cell(self, table: Table, row: Row, column: Column, where: str) -> None:
        allowed = record_attributes(SOURCES[table.source])
        aliases = {f.alias for f in row.files}
        for name in template_fields(column.cell, lambda problem: self.fail(where, problem)):
            alias, _, attribute = name.rpartition(".")
            if alias not in aliases:
                raise self.fail(where, f"{{{name}}} names no file of the row (files: {', '.join(sorted(aliases))})"
                                if alias else f"{{{name}}}: the row has several files, write alias.field")
            if attribute not in allowed:
                raise self.fail(where, f"{{{name}}}: {table.source} records have no field {attribute!r}")


def load_spec(path: Path) -> PageSpec:
    return SpecReader(path).read()


# ---- tables and the page ------------------------------------------------------------------------

_FORMATTER = string.Formatter()


def template_fields(template: str, fail: Callable[[str], Exception]) -> list[str]:
    """The field names of a cell template ({name} or {name:spec}); positional or converted fields are refused."""
    try:
        parsed = list(_FORMATTER.parse(template))
    except ValueError as exc:
        raise fail(f"template {template!r}: {exc}") from exc
    names = []
    for _, name, _, conversion in parsed:
        if name is None:
            continue
        if not name or conversion is not None or "[" in name:
            raise fail(f"template {template!r}: write each field as {{name}} or {{name:format}}")
        names.append(name)
    return names


def fill(template: str, lookup: Callable[[str], Any]) -> str:
    """The template with its fields formatted; '–' for the whole cell when one of them is missing (None)."""
    parts = []
    for literal, name, spec, _ in _FORMATTER.parse(template):
        parts.append(literal)
        if name is not None:
            value = lookup(name)
            if value is None:
                return "–"
            parts.append(format(value, spec or ""))
    return "".join(parts)


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def output_paths(section: Section, folder: Path) -> list[Path]:
    """The files its table reads, once each (none for a static section)."""
    if section.table is None:
        return []
    return list(dict.fromkeys(folder / f.path for row in section.table.rows for f in row.files))


def missing_outputs(section: Section, folder: Path) -> list[Path]:
    """The files its table reads that the section folder lacks."""
    return [p for p in output_paths(section, folder) if not p.is_file()]


def label_paths(rows: Sequence[Sequence[str]]) -> list[tuple[str, ...]]:
    """Each row's full labels: a blank label repeats the one above it, as the page reads."""
    paths, above = [], ()
    for labels in rows:
        path = tuple(label or (above[i] if i < len(above) else "") for i, label in enumerate(labels))
        paths.append(path)
        above = path
    return paths


def table_rows(table: str, label_count: int) -> tuple[str, dict[tuple[str, ...], list[str]]]:
    """A markdown table's header line and its rows' cells, by each row's full labels."""
    lines = table.strip().splitlines()
    cells = [[c.strip() for c in line.strip().strip("|").split(" | ")] for line in lines[2:]]
    paths = label_paths([row[:label_count] for row in cells])
    return (lines[0] if lines else ""), dict(zip(paths, cells))


def render_table(section: Section, folder: Path, kept: str | None = None) -> str:
    """The section's markdown table from its stored outputs under `folder`. With `kept` (the page's
    table), a row whose outputs are absent keeps that table's row of the same labels."""
    table = section.table
    if table is None:
        raise ResultsPageError(f"section {section.name} is static: it has no outputs to render")
    source = SOURCES[table.source]
    headers = [*table.labels, *(c.header for c in table.columns)]
    header = markdown_table(headers, []).splitlines()[0]
    kept_header, kept_rows = table_rows(kept, len(table.labels)) if kept is not None else ("", {})
    body = []
    for row, path in zip(table.rows, label_paths([r.labels for r in table.rows])):
        if kept is not None and any(not (folder / f.path).is_file() for f in row.files):
            if kept_header != header or path not in kept_rows:
                raise ResultsPageError(f"section {section.name}: row {' / '.join(path)} has no stored output "
                                       f"and the page's table has no such row")
            body.append([*row.labels, *kept_rows[path][len(table.labels):]])
            continue
        records = {f.alias: (folder / f.path, source.load(folder / f.path, row)) for f in row.files}
        cells = []
        for column in table.columns:
            def lookup(name: str) -> Any:
                alias, _, attribute = name.rpartition(".")
                return getattr(records[alias][1], attribute)
            try:
                cells.append(fill(column.cell, lookup))
            except (ValueError, TypeError) as exc:
                files = ", ".join(str(p) for p, _ in records.values())
                raise ResultsPageError(f"{files}: section {section.name}, column '{column.header}': {exc}") from exc
        body.append([*row.labels, *cells])
    return markdown_table(headers, body)


def display_command(command: Command, out: str) -> str:
    """The command as the page shows it: `python` as the project's interpreter, {out} filled, long
    lines broken before an option."""
    words = [shlex.quote(INTERPRETER if w == "python" else w.replace("{out}", out)) for w in command.argv]
    lines = [words[0]]
    for word in words[1:]:
        if word.startswith("--") and len(lines[-1]) + 1 + len(word) > WRAP:
            lines.append("    " + word)
        else:
            lines[-1] += " " + word
    text = " \\\n".join(lines)
    return text + (f" > {shlex.quote(f'{out}/{command.stdout}')}" if command.stdout else "")


def command_block(section: Section, out: str) -> str:
    lines = [STATIC_NOTE] if section.is_static else []
    lines += [f"# {out}/{c.name}: {c.text}" for c in section.configs]
    return "```\n" + "\n".join(lines + [display_command(c, out) for c in section.commands]) + "\n```"


TABLE_BLOCK = re.compile(r"^<!-- table: (?P<name>[a-z0-9-]+) -->\n(?P<body>.*?)\n<!-- /table: (?P=name) -->$",
                         re.DOTALL | re.MULTILINE)


def page_tables(page: str) -> dict[str, str]:
    """Each section's table in a page this tool wrote, by section name."""
    return {m["name"]: m["body"] for m in TABLE_BLOCK.finditer(page)}


def render_section(section: Section, table: str, out: str) -> str:
    parts = [f"### {section.title}", section.intro.strip(), command_block(section, out),
             f"<!-- table: {section.name} -->\n{table.strip()}\n<!-- /table: {section.name} -->", section.notes.strip()]
    return "\n\n".join(p for p in parts if p)


def render_page(spec: PageSpec, tables: Mapping[str, str], results: Path) -> str:
    parts = [f"# {spec.title}", spec.intro.strip()]
    for group in spec.groups:
        parts += [f"## {group.title}", group.intro.strip()]
        parts += [render_section(s, tables[s.name], out_folder(results, s)) for s in group.sections]
    return "\n\n".join(p for p in parts if p) + "\n"


def out_folder(results: Path, section: Section) -> str:
    """The section's results folder as its commands name it: relative to the repository when inside it."""
    folder = results.resolve() / section.name
    try:
        return str(folder.relative_to(REPO_ROOT))
    except ValueError:
        return str(folder)


@dataclass(frozen=True)
class SectionTable:
    text: str
    origin: str  # "static", "outputs" (rendered from the stored outputs), "outputs, N kept from the page"
    # (the rows of N absent outputs from the page's table), "page" (kept) or "missing"


def section_table(section: Section, folder: Path, kept: Mapping[str, str], prefer_outputs: bool) -> SectionTable:
    """The section's table: the spec's when static; rendered from its outputs when they are all stored
    and preferred (or the page has none); when only some are stored and preferred, those rows rendered
    and the others kept from the page's table; else the page's."""
    if section.static is not None:
        return SectionTable(section.static, "static")
    missing = missing_outputs(section, folder)
    if not missing and (prefer_outputs or section.name not in kept):
        return SectionTable(render_table(section, folder), "outputs")
    some_stored = len(missing) < len(output_paths(section, folder))
    if prefer_outputs and some_stored and section.name in kept:
        return SectionTable(render_table(section, folder, kept[section.name]), f"outputs, {len(missing)} kept from the page")
    if section.name in kept:
        return SectionTable(kept[section.name], "page")
    return SectionTable(f"No table: `tools/results_page.py --run {section.name}` measures it "
                        f"({missing[0]} is missing).", "missing")


def build_page(spec: PageSpec, results: Path, page: str, prefer: Callable[[Section], bool]) -> tuple[str, dict[str, str]]:
    """The page's text and each section's table origin; `prefer(section)` says whether its stored
    outputs win over the page's table."""
    kept = page_tables(page)
    tables = {s.name: section_table(s, results / s.name, kept, prefer(s)) for s in spec.sections()}
    return render_page(spec, {n: t.text for n, t in tables.items()}, results), {n: t.origin for n, t in tables.items()}


# ---- running sections ---------------------------------------------------------------------------


def run_section(section: Section, results: Path, status: Callable[[str], None] = lambda _: None) -> None:
    """Write the section's configs to its folder and run its commands there in turn, from the
    repository root; their output goes to commands.log (or to a command's stdout file)."""
    folder, out = results / section.name, out_folder(results, section)
    folder.mkdir(parents=True, exist_ok=True)
    for config in section.configs:
        (folder / config.name).write_text(config.text + "\n")
    log_path = folder / "commands.log"
    with log_path.open("w") as log:
        for command in section.commands:
            shown = display_command(command, out)
            status(shown.split(" \\\n")[0][:80])
            log.write(f"$ {shown}\n")
            log.flush()
            argv = [sys.executable if w == "python" else w.replace("{out}", out) for w in command.argv]
            target = (folder / command.stdout).open("w") if command.stdout else log
            try:
                code = subprocess.run(argv, cwd=REPO_ROOT, stdout=target, stderr=log).returncode
            except OSError as exc:
                raise ResultsPageError(f"section {section.name}: cannot run {argv[0]} ({exc.strerror})") from exc
            finally:
                if target is not log:
                    target.close()
            if code != 0:
                raise ResultsPageError(f"section {section.name}: `{shown}` exited with {code}; its output: {log_path}")
    missing = missing_outputs(section, folder)
    if missing:
        raise ResultsPageError(f"section {section.name}: its commands ran but wrote no {missing[0]}")


def run_sections(sections: Sequence[Section], results: Path) -> None:
    from tqdm import tqdm

    with tqdm(sections, desc="sections", unit="section", disable=len(sections) < 2) as bar:
        for section in bar:
            bar.set_description(section.name)
            run_section(section, results, status=bar.set_postfix_str if len(sections) > 1 else print)


# ---- the command line ---------------------------------------------------------------------------


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--list", action="store_true", help="print each section and its commands")
    mode.add_argument("--run", nargs="*", metavar="SECTION", help="run these sections (all but the static ones by default)")
    mode.add_argument("--render-only", action="store_true", help="rebuild the page from the stored outputs")
    p.add_argument("--spec", type=Path, default=DEFAULT_SPEC)
    p.add_argument("--page", type=Path, default=DEFAULT_PAGE)
    p.add_argument("--results", type=Path, default=DEFAULT_RESULTS, help="folder of the sections' outputs")
    return p.parse_args(argv)


def listing(spec: PageSpec, results: Path) -> str:
    lines = []
    for section in spec.sections():
        lines.append(f"{section.name}{' (static)' if section.is_static else ''}: {section.title}")
        out = out_folder(results, section)
        block = command_block(section, out).removeprefix("```\n").removesuffix("\n```")
        lines += ["    " + line for line in block.splitlines()]
    return "\n".join(lines)


def write_page(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    spec = load_spec(args.spec)
    if args.list:
        print(listing(spec, args.results))
        return 0
    fresh: set[str] = set()
    if args.run is not None:
        sections = spec.select(args.run)
        run_sections(sections, args.results)
        fresh = {s.name for s in sections}
    page = args.page.read_text() if args.page.is_file() else ""
    text, origins = build_page(spec, args.results, page, lambda s: args.render_only or s.name in fresh)
    write_page(args.page, text)
    for name, origin in origins.items():
        print(f"{name}: {origin}")
    print(f"written: {args.page}")
    return 1 if "missing" in origins.values() else 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
