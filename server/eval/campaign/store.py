"""A campaign's output directory, written as the runs finish.

```
DIR/spec.toml        the spec as given (``--resume DIR`` reads it)
DIR/campaign.json    the campaign: its name, where the spec's relative paths start, its rows
DIR/rows/ID.json     one finished row each, written once it finished (atomically)
DIR/runs/ID/         the run's own output: summary.json, report.md, samples, run.log
DIR/results.parquet  every finished row, rebuilt from rows/
DIR/report.md        tables per axis and plots (DIR/plots/)
DIR/.campaign        a token: a worker that reads it shares this directory
```

A row with no ``rows/ID.json`` has no result: a killed campaign loses only the runs in
flight, and a resume runs exactly those.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any

from server.eval.campaign.grid import Row
from server.eval.campaign.task import TOKEN_FILE

SPEC_FILE = "spec.toml"
CAMPAIGN_FILE = "campaign.json"


class CampaignDirError(RuntimeError):
    """An output directory that cannot take this campaign, or cannot be resumed."""


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


class CampaignDir:
    """The files of one campaign under ``root``."""

    def __init__(self, root: Path):
        self.root = root.resolve()
        self.rows_dir = self.root / "rows"
        self.runs_dir = self.root / "runs"

    @classmethod
    def create(cls, root: Path, *, spec_text: str, spec_root: Path, rows: list[Row]) -> CampaignDir:
        """A new campaign in ``root``, which must be empty or not exist."""
        if (root / CAMPAIGN_FILE).exists():
            raise CampaignDirError(f"{root} holds a campaign already: --resume {root}")
        if root.exists() and (not root.is_dir() or any(root.iterdir())):
            raise CampaignDirError(f"{root} is not an empty directory")
        d = cls(root)
        d.rows_dir.mkdir(parents=True, exist_ok=True)
        d.runs_dir.mkdir(exist_ok=True)
        (d.root / SPEC_FILE).write_text(spec_text)
        meta = {"spec_root": str(spec_root), "rows": [_row_json(r) for r in rows]}
        _write_atomic(d.root / CAMPAIGN_FILE, json.dumps(meta, indent=1))
        return d

    @classmethod
    def open(cls, root: Path) -> CampaignDir:
        """An existing campaign, to resume."""
        d = cls(root)
        if not (d.root / CAMPAIGN_FILE).is_file() or not (d.root / SPEC_FILE).is_file():
            raise CampaignDirError(f"{root} holds no campaign ({CAMPAIGN_FILE}, {SPEC_FILE})")
        return d

    @property
    def spec_file(self) -> Path:
        return self.root / SPEC_FILE

    def spec_root(self) -> Path:
        return Path(self._meta()["spec_root"])

    def check_rows(self, rows: list[Row]) -> None:
        """The spec still gives the campaign's rows (``spec.toml`` was not edited)."""
        if self._meta()["rows"] != json.loads(json.dumps([_row_json(r) for r in rows])):
            raise CampaignDirError(
                f"{self.spec_file} no longer gives this campaign's rows: it was edited"
            )

    def _meta(self) -> dict[str, Any]:
        return json.loads((self.root / CAMPAIGN_FILE).read_text())

    def new_token(self) -> str:
        """A fresh token in the directory: workers that read it write here directly."""
        token = uuid.uuid4().hex
        _write_atomic(self.root / TOKEN_FILE, token)
        return token

    def finished(self) -> set[str]:
        """The ids of the rows that have a result."""
        return {p.stem for p in self.rows_dir.glob("*.json")}

    def write_result(self, rec: dict[str, Any]) -> None:
        _write_atomic(self.rows_dir / f"{rec['run_id']}.json", json.dumps(rec, indent=1))

    def results(self) -> list[dict[str, Any]]:
        """Every finished row's record, in row order."""
        recs = [json.loads(p.read_text()) for p in self.rows_dir.glob("*.json")]
        return sorted(recs, key=lambda r: r["row"])

    def run_dir(self, run_id: str) -> Path:
        return self.runs_dir / run_id

    def write_files(self, run_id: str, files: dict[str, bytes]) -> None:
        """A run's files, sent back by a worker that does not share this directory."""
        base = self.run_dir(run_id).resolve()
        for name, data in files.items():
            target = (base / name).resolve()
            if not target.is_relative_to(base):
                raise CampaignDirError(f"a worker sent a file outside its run: {name!r}")
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)

    def log_of(self, run_id: str, log_file: str) -> str | None:
        """The run's log, relative to the directory (None if it left none)."""
        path = self.run_dir(run_id) / log_file
        return str(path.relative_to(self.root)) if path.is_file() else None


def _row_json(row: Row) -> dict[str, Any]:
    return {
        "run_id": row.run_id,
        "values": row.values,
        "repeat": row.repeat,
        "seed": row.seed,
        "argv": list(row.argv),
    }


__all__ = ["CAMPAIGN_FILE", "SPEC_FILE", "CampaignDir", "CampaignDirError"]
