"""A campaign spec: a base run, the axes it varies, and how they combine.

```toml
name = "fig20"
seed = 0                # the first run's seed; repeat k of a row has seed + k
repeats = 1

[base]                  # one python -m server.eval run: path, scenario or task
path = "line"
tolerance = 0.05        # its options, by their long names (max_speed, dir_tolerance, ...)
set = { "ik.eye_margin_m" = 3e-4 }   # --set KEY=VALUE for every run

[[axes]]                # a group of axes: "grid" (every combination) or "zip" (paired)
combine = "grid"
speed = [1, 2, 5, 10, 20, 40]
path = ["line", "arc", "circle", "spiral"]

[report]
figures = ["traverse_s", "pos_err_mm.max"]   # summary.json keys for report.md
```

Groups combine with each other as a full product, in their order; within a row the first
axis varies slowest. Everything is checked before anything runs: a key that is not one,
a value of the wrong type or out of its range (the evaluation's own option checks and
``server.config``'s), NaN, an empty list, a path file that does not load, and more than
``MAX_ROWS`` rows unless confirmed. ``SpecError`` names the key's path
(``axes[0].speed[2]``).
"""

from __future__ import annotations

import argparse
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from server.config import ConfigError, load_config
from server.control.paths import PATH_NAMES, PathError, load_points
from server.eval.__main__ import build_parser, check_options
from server.eval.campaign.axes import (
    NAMED,
    SEED_KEY,
    Axis,
    AxisError,
    ConfigAxis,
    Kind,
    OptionAxis,
    applies_to,
    axis,
    toml_value,
)
from server.eval.campaign.grid import rows
from server.eval.runner import EvalError

MAX_ROWS = 10_000
"""More rows than this need ``--yes``."""
TOP_KEYS = ("name", "description", "seed", "repeats", "base", "axes", "report")
KINDS: tuple[Kind, ...] = ("path", "scenario", "task")
BASE_KEYS = (*KINDS, *(n for n in NAMED if n not in ("path", "seed")), "config", "plots", "set")


class SpecError(ValueError):
    """A spec that cannot run. ``where`` is the key's path in the spec (empty: the file)."""

    def __init__(self, where: str, message: str):
        super().__init__(f"{where}: {message}" if where else message)
        self.where = where


@dataclass(frozen=True)
class Group:
    """Axes that vary together: every combination (``grid``) or paired by position
    (``zip``)."""

    combine: Literal["grid", "zip"]
    axes: tuple[tuple[Axis, tuple[Any, ...]], ...]
    where: str

    def size(self) -> int:
        if self.combine == "zip":
            return len(self.axes[0][1])
        return math.prod(len(values) for _, values in self.axes)


@dataclass(frozen=True)
class CampaignSpec:
    """A checked spec; ``base`` is the base run's argv for ``python -m server.eval``
    (without ``--out``)."""

    name: str
    description: str
    kind: Kind
    base: tuple[str, ...]
    groups: tuple[Group, ...]
    repeats: int
    seed: int
    figures: tuple[str, ...] = ()
    """``summary.json`` keys for the report (empty: the ones that vary)."""
    seed_axis: bool = False
    """The seed is an axis (else the spec's ``seed`` plus the repeat)."""

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for g in self.groups for a, _ in g.axes)

    @property
    def count(self) -> int:
        """Rows: the product of the groups' sizes, times the repeats."""
        return math.prod(g.size() for g in self.groups) * self.repeats


def load_spec(path: str | Path, *, yes: bool = False, root: Path | None = None) -> CampaignSpec:
    """Read and check a spec file; relative paths in it are relative to ``root`` (default:
    the spec's directory). Raises ``SpecError``."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise SpecError("", f"cannot read {path}: {e}") from None
    return parse_spec(text, yes=yes, root=(root or path.parent).resolve())


def parse_spec(text: str, *, yes: bool = False, root: Path) -> CampaignSpec:
    """Check a spec's text (``yes``: accept more than ``MAX_ROWS`` rows). Raises
    ``SpecError``."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError("", f"does not parse as TOML: {e}") from None
    _known(doc, TOP_KEYS, "")
    name = doc.get("name")
    if not isinstance(name, str) or not name.strip():
        raise SpecError("name", "a campaign needs a name (a non-empty string)")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise SpecError("description", "must be a string")
    seed = _int(doc.get("seed", 0), "seed", minimum=0)
    repeats = _int(doc.get("repeats", 1), "repeats", minimum=1)
    base = doc.get("base")
    if not isinstance(base, dict):
        raise SpecError("base", "a campaign needs a [base] table: the run it varies")
    groups_doc = doc.get("axes", [])
    if not isinstance(groups_doc, list) or not all(isinstance(g, dict) for g in groups_doc):
        raise SpecError("axes", "must be an array of tables ([[axes]])")
    kind = _kind(base, groups_doc)
    groups = tuple(_group(g, f"axes[{i}]", kind, root) for i, g in enumerate(groups_doc))
    base_argv, base_keys = _base(base, kind, root)
    _no_twice(groups, base_keys)
    seed_axis = any(
        isinstance(a, ConfigAxis) and a.key == SEED_KEY for g in groups for a, _ in g.axes
    )
    if seed_axis and repeats > 1:
        raise SpecError("repeats", "a seed axis and repeats both choose the seed: use one")
    spec = CampaignSpec(
        name=name.strip(),
        description=description,
        kind=kind,
        base=tuple(base_argv),
        groups=groups,
        repeats=repeats,
        seed=seed,
        figures=_figures(doc.get("report", {})),
        seed_axis=seed_axis,
    )
    if spec.count > MAX_ROWS and not yes:
        raise SpecError(
            "axes",
            f"{spec.count:,} rows: more than {MAX_ROWS:,} runs needs --yes "
            "(check the grid: each run is 10-60 s of simulation)",
        )
    _check_values(spec)
    return spec


def _known(table: dict[str, Any], keys: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in keys:
            path = f"{where}.{key}" if where else key
            raise SpecError(path, f"unknown key (known here: {', '.join(keys)})")


def _int(value: Any, where: str, *, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SpecError(where, f"must be an integer >= {minimum}, got {value!r}")
    return value


def _kind(base: dict[str, Any], groups: list[dict[str, Any]]) -> Kind:
    given: list[Kind] = [k for k in KINDS if k in base]
    if not given and any("path" in g for g in groups):
        return "path"
    if len(given) != 1:
        raise SpecError("base", "give exactly one of path, scenario or task")
    return given[0]


def _flatten(table: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """TOML's dotted keys (``ik.eye_margin_m = ...``) are nested tables: back to names."""
    out = []
    for key, value in table.items():
        name = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            out.extend(_flatten(value, name))
        else:
            out.append((name, value))
    return out


def _axis(name: str, where: str, kind: Kind) -> Axis:
    try:
        a = axis(name)
    except AxisError as e:
        raise SpecError(where, str(e)) from None
    if not applies_to(a, kind):
        raise SpecError(where, f"{a.name} is an option of path runs; the base is a {kind} run")
    if isinstance(a, ConfigAxis) and a.key == SEED_KEY and a.name != "seed":
        raise SpecError(where, "the seed is the axis `seed` (and the spec's seed and repeats)")
    return a


def _value(a: Axis, value: Any, where: str, root: Path) -> Any:
    try:
        value = a.check(value)
    except AxisError as e:
        raise SpecError(where, str(e)) from None
    if isinstance(a, OptionAxis) and a.dest == "path":
        return _path_value(value, where, root)
    return value


def _path_value(value: str, where: str, root: Path) -> str:
    """A named path, or a path file (made absolute) that loads."""
    if not value.endswith(".json"):
        if value not in PATH_NAMES:
            raise SpecError(where, f"not a path: one of {', '.join(PATH_NAMES)} or a .json file")
        return value
    file = (root / value).resolve()
    try:
        load_points(str(file))
    except PathError as e:
        raise SpecError(where, str(e)) from None
    return str(file)


def _group(doc: dict[str, Any], where: str, kind: Kind, root: Path) -> Group:
    combine = doc.get("combine", "grid")
    if combine not in ("grid", "zip"):
        raise SpecError(f"{where}.combine", f'must be "grid" or "zip", got {combine!r}')
    axes = []
    for name, values in _flatten({k: v for k, v in doc.items() if k != "combine"}):
        at = f"{where}.{name}"
        a = _axis(name, at, kind)
        if not isinstance(values, list):
            raise SpecError(at, f"an axis is a list of values, got {values!r}")
        if not values:
            raise SpecError(at, "an empty list: the grid would have no rows")
        axes.append((a, tuple(_value(a, v, f"{at}[{j}]", root) for j, v in enumerate(values))))
    if not axes:
        raise SpecError(where, "a group with no axes: the grid would have no rows")
    if combine == "zip" and len({len(v) for _, v in axes}) > 1:
        lengths = ", ".join(f"{a.name}: {len(v)}" for a, v in axes)
        raise SpecError(where, f"zip pairs lists of one length, got {lengths}")
    return Group(combine, tuple(axes), where)


def _base(base: dict[str, Any], kind: Kind, root: Path) -> tuple[list[str], dict[str, str]]:
    """The base run's argv, and what it sets (axis key → where) for the duplicate check."""
    _known(base, BASE_KEYS, "base")
    argv: list[str] = []
    keys: dict[str, str] = {}
    if kind in base:
        value = base[kind]
        if not isinstance(value, str) or not value:
            raise SpecError(f"base.{kind}", f"must be a non-empty string, got {value!r}")
        if kind == "path":
            value = _path_value(value, "base.path", root)
        argv += [f"--{kind}", value]
        keys[_key(NAMED["path"])] = "base.path"
    for name, value in base.items():
        if name in (*KINDS, "config", "plots", "set"):
            continue
        a = _axis(name, f"base.{name}", kind)
        if _key(a) in keys:
            raise SpecError(f"base.{name}", f"already given by {keys[_key(a)]}")
        argv += a.argv(_value(a, value, f"base.{name}", root))
        keys[_key(a)] = f"base.{name}"
    if "config" in base:
        config = base["config"]
        if not isinstance(config, str) or not (root / config).is_file():
            raise SpecError("base.config", f"not a readable TOML file: {config!r}")
        argv += ["--config", str((root / config).resolve())]
    sets = base.get("set", {})
    if not isinstance(sets, dict):
        raise SpecError("base.set", "must be a table of configuration keys")
    for name, value in _flatten(sets):
        at = f"base.set.{name}"
        a = _axis(name, at, kind)
        if not isinstance(a, ConfigAxis) or a.name != a.key:
            raise SpecError(at, "base.set takes configuration keys (section.field)")
        argv += a.argv(_value(a, value, at, root))
        keys[a.key] = at
    plots = base.get("plots", False)
    if not isinstance(plots, bool):
        raise SpecError("base.plots", f"must be true or false, got {plots!r}")
    if not plots:
        argv.append("--no-plots")
    return argv, keys


def _key(a: Axis) -> str:
    return a.key if isinstance(a, ConfigAxis) else a.dest


def _no_twice(groups: tuple[Group, ...], keys: dict[str, str]) -> None:
    seen = dict(keys)
    for g in groups:
        for a, _ in g.axes:
            at = f"{g.where}.{a.name}"
            if _key(a) in seen:
                raise SpecError(at, f"already given by {seen[_key(a)]}")
            seen[_key(a)] = at


def _figures(report: Any) -> tuple[str, ...]:
    if not isinstance(report, dict):
        raise SpecError("report", "must be a table")
    _known(report, ("figures",), "report")
    figures = report.get("figures", [])
    if not isinstance(figures, list) or not all(isinstance(f, str) and f for f in figures):
        raise SpecError("report.figures", "must be a list of summary.json keys (strings)")
    return tuple(figures)


def check_run(argv: list[str]) -> None:
    """Check one run's argv as ``python -m server.eval`` would, without running it: its
    options (``check_options``) and its configuration (``load_config``). Raises
    ``ValueError`` with the evaluation's or the configuration's message."""
    try:
        args = build_parser(exit_on_error=False).parse_args([*argv, "--out", "-"])
    except argparse.ArgumentError as e:
        raise ValueError(str(e)) from None
    try:
        check_options(args)
        load_config(args.config, args.set)
    except (EvalError, ConfigError) as e:
        raise ValueError(str(e)) from None
    except OSError as e:
        raise ValueError(f"cannot read --config {args.config}: {e}") from None


def _check_values(spec: CampaignSpec) -> None:
    """Each value on the base run (the error names the value), then each combination of the
    configuration axes (a field checked against another)."""
    base = list(spec.base)
    paths = [v for g in spec.groups for a, v in g.axes if a is NAMED["path"]]
    probe = base if "--path" in base or not paths else [*base, "--path", paths[0][0]]
    try:
        check_run(probe)
    except ValueError as e:
        raise SpecError("base", _plain(e)) from None
    for g in spec.groups:
        for a, values in g.axes:
            for j, value in enumerate(values):
                try:
                    check_run([*(base if a is NAMED["path"] else probe), *a.argv(value)])
                except ValueError as e:
                    said = _plain(e)
                    said += "" if "got" in said else f" (got {value!r})"
                    raise SpecError(f"{g.where}.{a.name}[{j}]", said) from None
    config_axes = [a.name for g in spec.groups for a, _ in g.axes if isinstance(a, ConfigAxis)]
    if len(config_axes) < 2:
        return
    checked: set[tuple[str, ...]] = set()
    for row in rows(spec):
        sets = tuple(f"{n}={toml_value(row.values[n])}" for n in config_axes)
        if sets in checked:
            continue
        checked.add(sets)
        try:
            check_run(list(row.argv))
        except ValueError as e:
            where = ", ".join(f"{n}={row.values[n]!r}" for n in config_axes)
            raise SpecError(f"axes ({where})", _plain(e)) from None


def _plain(e: Exception) -> str:
    return str(e).removeprefix("error: ")


__all__ = ["MAX_ROWS", "CampaignSpec", "Group", "SpecError", "check_run", "load_spec", "parse_spec"]
