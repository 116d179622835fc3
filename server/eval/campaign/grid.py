"""A spec's rows: one ``python -m server.eval`` run each, in a fixed order.

Groups combine as a product in the spec's order (the first group varies slowest), a
``grid`` group as the product of its axes, a ``zip`` group by position, and the repeats
innermost. Row ``k`` of a spec is always the same run, so a row's id (``r0007``) names it in
the output directory, on any number of workers, and after a resume. Its seed comes from the
spec alone: the seed axis's value, or the spec's ``seed`` plus the repeat's index.
"""

from __future__ import annotations

import itertools
import shlex
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from server.eval.campaign.axes import SEED_KEY, ConfigAxis

if TYPE_CHECKING:
    from server.eval.campaign.spec import CampaignSpec


@dataclass(frozen=True)
class Row:
    """One run of a campaign: its axis values, seed, and the evaluation's argv (without
    ``--out``)."""

    index: int
    run_id: str
    values: dict[str, Any]
    repeat: int
    seed: int
    argv: tuple[str, ...]

    def command(self) -> str:
        """The same run by hand, from the campaign's directory."""
        out = ["--out", f"runs/{self.run_id}"]
        return "python -m server.eval " + shlex.join([*self.argv, *out])


def _combinations(spec: CampaignSpec) -> list[list[tuple[Any, ...]]]:
    """Per group, its combinations: a tuple of values (in the group's axis order) each."""
    out = []
    for g in spec.groups:
        lists = [values for _, values in g.axes]
        if g.combine == "grid":
            out.append(list(itertools.product(*lists)))
        else:
            out.append(list(zip(*lists, strict=True)))
    return out


def rows(spec: CampaignSpec) -> list[Row]:
    """Every row of ``spec``, in order."""
    axes = [a for g in spec.groups for a, _ in g.axes]
    width = max(4, len(str(spec.count - 1)))
    out = []
    for combo in itertools.product(*_combinations(spec)):
        values = [v for group in combo for v in group]
        for repeat in range(spec.repeats):
            argv = list(spec.base)
            seed = spec.seed + repeat
            for a, v in zip(axes, values, strict=True):
                argv += a.argv(v)
                if isinstance(a, ConfigAxis) and a.key == SEED_KEY:
                    seed = v
            if not spec.seed_axis:
                argv += ["--set", f"{SEED_KEY}={seed}"]
            index = len(out)
            out.append(
                Row(
                    index=index,
                    run_id=f"r{index:0{width}d}",
                    values={a.name: v for a, v in zip(axes, values, strict=True)},
                    repeat=repeat,
                    seed=seed,
                    argv=tuple(argv),
                )
            )
    return out


__all__ = ["Row", "rows"]
