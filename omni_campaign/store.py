"""A campaign's results on disk: one Parquet part file per finished batch, written atomically.

Layout of the output directory::

    OUT/campaign-<key>.json            the declaration (omni_campaign.space.Campaign)
    OUT/parts/<key>-<first>-<n>-<uid>.parquet   rows of one batch (sample index + campaign key inside)
    OUT/summary.json, OUT/*.png        written by omni_campaign.summary

A part is written to a temporary name in ``parts/`` and renamed into place (``os.replace``, atomic on
one file system) after an fsync, so a reader -- or a resumed run after a kill -- sees a batch
entirely or not at all: a killed run loses at most the batches in flight, never a finished one.
The set of finished samples is read back from the parts (their ``sample`` column), so only one
process should write a campaign's directory at a time (the client; workers return rows).
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any, Iterable

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from omni_campaign.space import Campaign


class CampaignStore:
    def __init__(self, out_dir: str | Path, campaign: Campaign) -> None:
        self.out = Path(out_dir)
        self.campaign = campaign
        self.key = campaign.key
        self.parts = self.out / "parts"

    def open(self) -> None:
        """Create the directory and record the declaration (refusing a file in the way)."""
        if self.out.exists() and not self.out.is_dir():
            raise ValueError(f"--out {self.out}: exists and is not a directory")
        self.parts.mkdir(parents=True, exist_ok=True)
        declaration = self.out / f"campaign-{self.key}.json"
        if not declaration.exists():
            _atomic_write_text(declaration, json.dumps(self.campaign.to_dict(), indent=2, default=str) + "\n")

    def part_files(self) -> list[Path]:
        if not self.parts.is_dir():
            return []
        return sorted(p for p in self.parts.glob(f"{self.key}-*.parquet"))

    def finished(self) -> set[int]:
        """Sample indices of this campaign with a row on disk."""
        done: set[int] = set()
        for path in self.part_files():
            table = pq.read_table(path, columns=["sample", "campaign"])
            for index, key in zip(table.column("sample").to_pylist(), table.column("campaign").to_pylist()):
                if key == self.key:
                    done.add(int(index))
        return done

    def write(self, rows: list[dict[str, Any]]) -> Path:
        """One batch's rows as a new part file, atomically."""
        if not rows:
            raise ValueError("a part needs at least one row")
        table = pa.Table.from_pylist(rows)
        first = min(int(r["sample"]) for r in rows)
        name = f"{self.key}-{first:09d}-{len(rows)}-{uuid.uuid4().hex[:8]}.parquet"
        final = self.parts / name
        temporary = self.parts / f".{name}.tmp"
        pq.write_table(table, temporary)
        with open(temporary, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, final)
        return final

    def read(self) -> pa.Table:
        """Every row of this campaign, sorted by sample index."""
        files = self.part_files()
        if not files:
            return pa.table({"sample": pa.array([], pa.int64())})
        tables = [pq.read_table(p) for p in files]
        table = pa.concat_tables(tables, promote_options="default")
        table = table.filter(pc.equal(table.column("campaign"), self.key))
        return table.sort_by("sample")

    def clear_temporaries(self) -> int:
        """Remove the half-written parts a killed run left (never a renamed, finished one)."""
        count = 0
        for path in self.parts.glob(".*.tmp") if self.parts.is_dir() else ():
            path.unlink(missing_ok=True)
            count += 1
        return count


def _atomic_write_text(path: Path, text: str) -> None:
    temporary = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)


def write_json(path: Path, data: Any) -> None:
    _atomic_write_text(path, json.dumps(data, indent=2, default=float, allow_nan=True) + "\n")


def rows_of(table: pa.Table) -> Iterable[dict[str, Any]]:
    return table.to_pylist()
