"""What a campaign can vary, and how each value reaches ``python -m server.eval``.

An axis is either an option of the evaluation or a configuration key given to it with
``--set``. The named axes:

=================  ========================================  ==========
axis               reaches the run as                        runs
=================  ========================================  ==========
``path``           ``--path NAME`` or ``--path FILE.json``   path
``speed``          ``--max-speed MM_S``                      path
``tolerance``      ``--tolerance MM``                        path
``dir_tolerance``  ``--dir-tolerance DEG``                   path
``timeout``        ``--timeout S``                           path
``stall``          ``--stall S``                             path
``eye_motion``     ``--set patient.motion="..."``            every kind
``rcm_policy``     ``--set rcm.policy="..."``                every kind
``seed``           ``--set fbg.seed=N``                      every kind
=================  ========================================  ==========

Any other name with a dot is a configuration key (``ik.eye_margin_m``), given as
``--set KEY=VALUE``; ``server.config`` checks its type and range. The seed is the FBG
simulator's (its noise, the tool's gains and biases): the only random draw of a run.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Literal

from server.protocol.commands import EYE_MOTIONS, RCM_POLICIES

Kind = Literal["path", "scenario", "task"]
"""What a campaign's base run is: ``--path``, ``--scenario`` or ``--task``."""

SEED_KEY = "fbg.seed"
CHOICES: dict[str, tuple[str, ...]] = {"patient.motion": EYE_MOTIONS, "rcm.policy": RCM_POLICIES}
"""Configuration keys whose values are names, checked here: the configuration tree takes
any string for them and the loop refuses a wrong one only when it starts."""


class AxisError(ValueError):
    """A value an axis cannot take, or a name that is no axis (the message says which)."""


@dataclass(frozen=True)
class OptionAxis:
    """An option of ``python -m server.eval`` (its ``flag``; ``dest`` as argparse names it)."""

    name: str
    flag: str
    dest: str
    numeric: bool

    def argv(self, value: Any) -> list[str]:
        return [self.flag, repr(value) if self.numeric else str(value)]

    def check(self, value: Any) -> Any:
        """The value as the option takes it (a float, or a string)."""
        if self.numeric:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise AxisError(f"must be a number, got {value!r}")
            return float(value)
        if not isinstance(value, str) or not value:
            raise AxisError(f"must be a non-empty string, got {value!r}")
        return value


@dataclass(frozen=True)
class ConfigAxis:
    """A configuration key, given to the run as ``--set key=VALUE``."""

    name: str
    key: str

    def argv(self, value: Any) -> list[str]:
        return ["--set", f"{self.key}={toml_value(value)}"]

    def check(self, value: Any) -> Any:
        """Names and seeds are checked here; types and ranges by ``server.config``."""
        if isinstance(value, dict):
            raise AxisError(f"must be a value, not a table: {value!r}")
        if self.key in CHOICES and value not in CHOICES[self.key]:
            raise AxisError(f"must be one of {', '.join(CHOICES[self.key])}, got {value!r}")
        if self.key == SEED_KEY and (
            isinstance(value, bool) or not isinstance(value, int) or value < 0
        ):
            raise AxisError(f"a seed must be an integer >= 0, got {value!r}")
        return value


Axis = OptionAxis | ConfigAxis

PATH_OPTIONS: tuple[OptionAxis, ...] = (
    OptionAxis("path", "--path", "path", numeric=False),
    OptionAxis("speed", "--max-speed", "max_speed", numeric=True),
    OptionAxis("tolerance", "--tolerance", "tolerance", numeric=True),
    OptionAxis("dir_tolerance", "--dir-tolerance", "dir_tolerance", numeric=True),
    OptionAxis("timeout", "--timeout", "timeout", numeric=True),
    OptionAxis("stall", "--stall", "stall", numeric=True),
)
"""The options of a path run (``--task`` and ``--scenario`` runs take none of them)."""
NAMED: dict[str, Axis] = {
    **{a.name: a for a in PATH_OPTIONS},
    "max_speed": PATH_OPTIONS[1],
    "eye_motion": ConfigAxis("eye_motion", "patient.motion"),
    "rcm_policy": ConfigAxis("rcm_policy", "rcm.policy"),
    "seed": ConfigAxis("seed", SEED_KEY),
}


def axis(name: str) -> Axis:
    """The axis called ``name``: a named one, or a configuration key (a name with a dot)."""
    if name in NAMED:
        return NAMED[name]
    if "." in name and all(part.isidentifier() for part in name.split(".")):
        return ConfigAxis(name, name)
    raise AxisError(
        f"unknown axis {name!r}: one of {', '.join(NAMED)}, or a configuration key "
        "such as ik.eye_margin_m"
    )


def applies_to(a: Axis, kind: Kind) -> bool:
    return isinstance(a, ConfigAxis) or kind == "path"


def toml_value(value: Any) -> str:
    """``value`` written as TOML, as ``--set KEY=VALUE`` parses it (floats exactly)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # A JSON string is a TOML basic string (the same escapes).
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise AxisError(f"cannot be given with --set: {value!r}")


__all__ = [
    "CHOICES",
    "NAMED",
    "PATH_OPTIONS",
    "SEED_KEY",
    "Axis",
    "AxisError",
    "ConfigAxis",
    "Kind",
    "OptionAxis",
    "applies_to",
    "axis",
    "toml_value",
]
