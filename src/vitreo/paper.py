"""The papers' own numbers (transcribed in ``data/paper_figures.toml``), for side-by-side reports.

The file is a copy of ``shared/seeds/figures.toml``: paper 000 under ``omsr``, paper 001 under
``ibvs``. These numbers are targets to print next to ours, never inputs to a controller.
"""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import resources
from typing import Any


@cache
def paper_figures() -> dict[str, Any]:
    """All transcribed figures, keyed ``{"omsr": {...}, "ibvs": {...}}``."""
    text = resources.files("vitreo.data").joinpath("paper_figures.toml").read_text("utf-8")
    return tomllib.loads(text)


def omsr_figures() -> dict[str, Any]:
    """Paper 000 (OmSR, Wang et al., RA-L 2023)."""
    return paper_figures()["omsr"]


def ibvs_figures() -> dict[str, Any]:
    """Paper 001 (uncalibrated IBVS, He et al., Electronics 2022)."""
    return paper_figures()["ibvs"]
