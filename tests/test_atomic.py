"""Atomic output: a report folder is replaced whole or not at all (issue: atomic report folders)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from usba_ctrl.cli import main
from usba_ctrl.errors import UsageError
from usba_ctrl.output import atomic, plots
from usba_ctrl.output.atomic import atomic_directory

SAMPLE = Path(__file__).resolve().parents[1] / "usba_ctrl" / "data" / "sample_log.csv"


def old_report(folder: Path, names: tuple[str, ...]) -> dict[str, bytes]:
    """A previous run's report: every file holds its own name (so a rewrite shows)."""
    folder.mkdir(parents=True)
    for n in names:
        (folder / n).write_bytes(f"old {n}\n".encode())
    return {n: (folder / n).read_bytes() for n in names}


def contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def no_leftovers(parent: Path) -> bool:
    return not [p for p in parent.iterdir() if p.name.startswith(".")]


def test_atomic_directory_replaces_whole_or_not_at_all(tmp_path: Path) -> None:
    target = tmp_path / "rep"
    before = old_report(target, ("a.md", "b.png"))
    with pytest.raises(RuntimeError, match="halfway"):
        with atomic_directory(target) as tmp:
            (tmp / "a.md").write_text("new a\n")
            raise RuntimeError("halfway")
    assert contents(target) == before and no_leftovers(tmp_path)
    with atomic_directory(target) as tmp:
        (tmp / "a.md").write_text("new a\n")
        (tmp / "c.png").write_bytes(b"c")
    # the new folder replaces the old one whole: b.png belonged to the old run only
    assert contents(target) == {"a.md": b"new a\n", "c.png": b"c"} and no_leftovers(tmp_path)


def test_atomic_directory_creates_new_folders_and_nests(tmp_path: Path) -> None:
    target = tmp_path / "deep" / "rep"
    with atomic_directory(target) as outer:
        (outer / "x").write_text("x")
        with atomic_directory(outer) as inner:  # a writer called inside joins the same folder
            assert inner == outer
            (inner / "y").write_text("y")
        assert not target.exists()  # nothing is in place before the outer run completes
    assert sorted(contents(target)) == ["x", "y"]


def test_atomic_directory_refuses_files_and_the_current_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "file"
    f.write_text("keep")
    with pytest.raises(UsageError, match="not a directory"), atomic_directory(f):
        pass
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UsageError, match="current directory"), atomic_directory("."):
        pass
    assert f.read_text() == "keep"


def test_relocate_moves_paths_inside_the_folder_into_the_new_one(tmp_path: Path) -> None:
    tmp = tmp_path / ".rep.x.tmp"
    assert atomic.relocate(tmp_path / "rep" / "act.toml", tmp_path / "rep", tmp) == tmp / "act.toml"
    assert atomic.relocate(tmp_path / "elsewhere.toml", tmp_path / "rep", tmp) == tmp_path / "elsewhere.toml"


def failing_second_save(monkeypatch: pytest.MonkeyPatch, module=plots) -> list[Path]:
    """Make the figure writer write its first figure, then fail (a disk error, a bug...)."""
    save, calls = module.save_figure, []

    def save_then_fail(fig, path, *a, **k):
        calls.append(Path(path))
        if len(calls) > 1:
            raise RuntimeError("figure writer failed (test)")
        return save(fig, path, *a, **k)

    monkeypatch.setattr(module, "save_figure", save_then_fail)
    return calls


def a_figure():
    """A small real figure (no pyplot state)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    fig.add_subplot().plot([0, 1], [0, 1])
    return fig


def test_compare_report_failing_halfway_leaves_the_old_report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from usba_ctrl.experiments import compare_report

    target = tmp_path / "rep"
    before = old_report(target, ("fig13_endpoints.png", "fig18_forces.png", "compare.md"))
    monkeypatch.setattr(compare_report, "comparison_endpoints_figure", lambda r: a_figure())
    monkeypatch.setattr(compare_report, "comparison_forces_figure", lambda r: a_figure())
    calls = failing_second_save(monkeypatch, compare_report)
    with pytest.raises(RuntimeError, match="figure writer"):
        compare_report.write_report(SimpleNamespace(), target)
    assert len(calls) == 2  # the first figure was written (into the new folder) before the failure
    assert contents(target) == before and no_leftovers(tmp_path)


def test_discover_report_failing_halfway_leaves_the_old_report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from usba_ctrl.experiments import discover as discover_mod
    from usba_ctrl.model.actuator import DEFAULT_ACTUATOR

    fake = SimpleNamespace(elapsed=0.0, predictions_before=[], predictions_after=[], augmented=DEFAULT_ACTUATOR,
                           effect="none", effects=(), verdict="none", outliers=(), steps=())
    monkeypatch.setattr(discover_mod, "discover", lambda *a, **k: fake)
    monkeypatch.setattr(plots, "residuals_figure", lambda d, log: a_figure())
    monkeypatch.setattr(plots, "tip_paths_figure", lambda log, sets: a_figure())
    calls = failing_second_save(monkeypatch)
    target = tmp_path / "rep"
    before = old_report(target, ("residuals.png", "tip_paths.png", "actuator_augmented.toml", "discover.md"))
    assert main(["discover", str(SAMPLE), "--report", str(target)]) == 1
    assert len(calls) == 2
    assert contents(target) == before and no_leftovers(tmp_path)


class Anything:
    """A stand-in for any result: every attribute, call or item is another one; empty when iterated."""

    def __getattr__(self, name: str) -> Anything:
        if name.startswith("__"):
            raise AttributeError(name)
        return Anything()

    def __call__(self, *a, **k) -> Anything:
        return Anything()

    def __getitem__(self, key) -> Anything:
        return Anything()

    def __iter__(self):
        return iter(())

    def keys(self):
        return ()

    def __format__(self, spec: str) -> str:
        return "0"

    def _any(self, *a) -> Anything:
        return Anything()

    __add__ = __radd__ = __sub__ = __rsub__ = __mul__ = __rmul__ = __truediv__ = __rtruediv__ = _any

    def _never(self, other) -> bool:
        return False

    __lt__ = __le__ = __gt__ = __ge__ = _never


def test_demo_report_failing_halfway_leaves_the_old_report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The demo's heavy steps are stood in for: only the report writing runs for real."""
    import usba_ctrl.commands.demo as demo
    from usba_ctrl.commands import grasp_output
    from usba_ctrl.contact import grasp as grasp_mod
    from usba_ctrl.experiments import compare as compare_mod
    from usba_ctrl.experiments import compare_report, discover_report, paper_method
    from usba_ctrl.experiments import discover as discover_mod
    from usba_ctrl.experiments import identify as identify_mod
    from usba_ctrl.solvers import inverse as inverse_mod

    for module, name in ((paper_method, "identify_paper"), (identify_mod, "fit"), (inverse_mod, "inverse_force"),
                         (discover_mod, "discover"), (discover_report, "discovery_json"), (grasp_mod, "grasp_pressure"),
                         (compare_mod, "compare_models"), (compare_report, "effects_note"), (demo, "_sweep_errors")):
        monkeypatch.setattr(module, name, Anything())
    for name in ("identification_figure", "endpoints_figure", "residuals_figure", "tip_paths_figure"):
        monkeypatch.setattr(plots, name, lambda *a, **k: a_figure())
    monkeypatch.setattr(grasp_output, "grasp_figure", lambda *a, **k: a_figure())
    calls = failing_second_save(monkeypatch)
    target = tmp_path / "rep"
    before = old_report(target, ("identification.png", "endpoints.png", "demo.md", "compare.md"))
    rrd = tmp_path / "demo.rrd"
    assert main(["demo", "--report", str(target), "--log", str(rrd), "--json"]) == 1
    assert len(calls) == 2
    assert contents(target) == before and no_leftovers(tmp_path)
    assert not rrd.exists()
