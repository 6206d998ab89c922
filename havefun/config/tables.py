"""The schema of ``tables`` (no torch: the app starts without it). See :mod:`havefun.config`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from omegaconf import MISSING

__all__ = ["TablesConfig"]


@dataclass
class TablesConfig:
    table: str = MISSING  # one of TABLES, "stage_costs", "summary" or "publish" (inputs: [a run's results/]; out_dir: the checkout)
    inputs: list[str] = field(default_factory=list)  # metrics.json files
    out_dir: str = MISSING
    name: Optional[str] = None  # file stem (default: the table name)
