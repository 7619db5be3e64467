"""safenav.io.atomic_write: the old file survives a failed write, nothing temporary is
left behind, and the result gets the mode an ordinary open() would give it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from safenav.io import atomic_write


def test_result_has_the_umask_mode_not_mkstemps_0600(tmp_path: Path) -> None:
    previous = os.umask(0o022)
    try:
        path = atomic_write(tmp_path / "out.txt", lambda tmp: tmp.write_text("x"))
    finally:
        os.umask(previous)
    assert path.stat().st_mode & 0o777 == 0o644


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "result.csv"
    target.write_text("good")

    def half_write(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")

    with pytest.raises(RuntimeError, match="crash mid-write"):
        atomic_write(target, half_write)
    assert target.read_text() == "good"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.csv"]


def test_creates_missing_parent_directories(tmp_path: Path) -> None:
    path = atomic_write(tmp_path / "a" / "b" / "c.bin", lambda tmp: tmp.write_bytes(b"\x00"))
    assert path.read_bytes() == b"\x00"


def test_save_figure_writes_a_png_and_closes_the_figure(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from safenav.io import save_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    path = save_figure(fig, tmp_path / "plot.png", dpi=50)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(fig.number)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]
