"""Shared test set-up: private XDG/home directories, a headless backend, the bundled sample, and
expensive results computed once per session.

The quick tier is ``python -m pytest -m "not slow"``; ``slow`` marks the heavy tests (discovery,
coverage studies over many synthetic logs, closed-loop runs, the demo, long fits).
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as usba_ctrl sets it when imported first
from importlib.resources import files
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # tests/reference.py, the independent solver

SAMPLE_DIR = Path(str(files("usba_ctrl") / "data"))  # the sample ships as package data


@pytest.fixture(scope="session", autouse=True)
def _compiled_functions(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> None:
    """One cache of compiled functions for the session (subprocesses inherit it), warmed first,
    so no test sees the one-time "compiling" line on its stderr. It lives in pytest's cache
    folder (``.pytest_cache``), so later sessions reuse it; without the cache plugin, in a
    temporary folder."""
    import os

    cache = getattr(request.config, "cache", None)
    folder = cache.mkdir("usba-ctrl-jit") if cache is not None else tmp_path_factory.mktemp("jit")
    os.environ.setdefault("USBA_CTRL_CACHE_DIR", str(folder))
    from usba_ctrl.compiled import numeric
    from usba_ctrl.model.rod import rod_newton_function
    from usba_ctrl.solvers.branch import branch_function
    from usba_ctrl.solvers.sensitivity import sensitivity_columns_function

    for contact in (False, True):
        numeric(rod_newton_function, contact)
        numeric(branch_function, contact)
        numeric(sensitivity_columns_function, contact, ("ei", "ea", "pressure"))
    # a function first compiled inside a test stays silent too (the line is said once a process)
    from usba_ctrl import compiled

    compiled._said.add("compile")


@pytest.fixture(autouse=True)
def _fresh_paths() -> None:
    """Every test starts without remembered loading paths (the public solve's memo), so that a
    test that patches the solver sees its own path from zero."""
    from usba_ctrl.solvers.solve import clear_path_cache

    clear_path_cache()


@pytest.fixture(autouse=True)
def _private_dirs(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keep rerun's and matplotlib's config and caches out of the home directory."""
    home = tmp_path_factory.mktemp("home")
    for var in ("XDG_CACHE_HOME", "XDG_DATA_HOME", "XDG_CONFIG_HOME", "XDG_STATE_HOME"):
        monkeypatch.setenv(var, str(home / var.lower()))
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def sample_log_path() -> Path:
    """The bundled sample log (hidden self-weight, see ``sample_truth``)."""
    return SAMPLE_DIR / "sample_log.csv"


@pytest.fixture(scope="session")
def sample_actuator_path() -> Path:
    """The bundled sample's actuator file (geometry only)."""
    return SAMPLE_DIR / "sample_actuator.toml"


@pytest.fixture(scope="session")
def sample_truth() -> dict:
    """The truth the sample was generated from (EI, EA, the hidden self_weight w = 1.5 N/m, ...)."""
    return json.loads((SAMPLE_DIR / "sample_truth.json").read_text(encoding="utf-8"))


class _DiscoveryMemo:
    """Results of ``discover`` by (actuator, log rows, options), with the progress lines each run
    printed, so that a repeated call returns the same result and replays the same lines."""

    def __init__(self) -> None:
        self.entries: list[tuple[object, tuple, dict, object, list[str]]] = []

    def call(self, original, act, log, progress=None, **options):
        for a, rows, opts, result, lines in self.entries:
            if a == act and rows == log.rows and opts == options:
                for line in lines if progress is not None else ():
                    progress(line)
                return result
        lines: list[str] = []

        def record(line: str) -> None:
            lines.append(line)
            if progress is not None:
                progress(line)

        result = original(act, log, progress=record, **options)
        self.entries.append((act, log.rows, dict(options), result, lines))
        return result


@pytest.fixture(scope="session")
def _discovery_memo() -> _DiscoveryMemo:
    return _DiscoveryMemo()


@pytest.fixture
def shared_discovery(_discovery_memo: _DiscoveryMemo, monkeypatch: pytest.MonkeyPatch) -> _DiscoveryMemo:
    """Discovery (``usba_ctrl.experiments.discover.discover``) runs once per session for each
    actuator, log and options: the sample's discovery behind ``compare`` and ``demo`` is shared by
    every test that asks for this fixture instead of being repeated (it is deterministic)."""
    from usba_ctrl.experiments import discover as discover_mod

    original = discover_mod.discover

    def discover(act, log, *, progress=None, **options):
        return _discovery_memo.call(original, act, log, progress=progress, **options)

    monkeypatch.setattr(discover_mod, "discover", discover)
    return _discovery_memo
