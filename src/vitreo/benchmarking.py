"""``vitreo bench``: discovers ``benchmarks/bench_*.py`` and collects ``{NAME: {figure: value}}``.

A benchmark script defines ``NAME: str`` and ``run(quick: bool) -> dict[str, object]``. It measures
vitreo and its peer (OpenCV's PnP, OpenCV's tracker, ...) in the same run and reports ratios;
goals are compared in the script's output (``goal_*`` keys), never asserted in unit tests.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import vitreo


def benchmarks_dir() -> Path:
    """The ``benchmarks/`` folder of the current directory, else of the source tree."""
    here = Path.cwd() / "benchmarks"
    if here.is_dir():
        return here
    source_tree = Path(vitreo.__file__).resolve().parents[2] / "benchmarks"
    if source_tree.is_dir():
        return source_tree
    raise FileNotFoundError("no benchmarks/ folder found (run from the vitreo source tree)")


def _load_module(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"vitreo_bench_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load benchmark {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def discover() -> dict[str, Callable[[bool], dict[str, Any]]]:
    """``{NAME: run}`` of every ``benchmarks/bench_*.py``, sorted by name."""
    found: dict[str, Callable[[bool], dict[str, Any]]] = {}
    for path in sorted(benchmarks_dir().glob("bench_*.py")):
        module = _load_module(path)
        found[module.NAME] = module.run
    return dict(sorted(found.items()))


def run_benchmarks(only: list[str] | None, quick: bool, json_path: Path | None) -> dict[str, Any]:
    """Run the selected benchmarks; write the JSON file when given. Unknown names raise."""
    available = discover()
    names = only if only else list(available)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; available: {sorted(available)}")
    results = {name: available[name](quick) for name in names}
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(results, indent=2, sort_keys=True), "utf-8")
    return results
