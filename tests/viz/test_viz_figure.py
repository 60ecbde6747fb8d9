"""``corelnav figure``: a PNG of the expected size, one distinct panel per tick, clear errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from click.testing import CliRunner

from corelnav.viz.commands import figure
from corelnav.viz.figure import GAP_PX, Layout


def test_figure_size_and_panels_differ(viz_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "fig.png"
    ticks = [5, 20, 45, 70]
    res = CliRunner().invoke(figure, [str(viz_log), "--ticks", ",".join(map(str, ticks)), "--out", str(out)])
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(out), cv2.IMREAD_COLOR)
    assert img is not None
    layout = Layout(len(ticks), 2)
    assert (img.shape[1], img.shape[0]) == layout.size
    panels = [img[:, k * (layout.panel_w + GAP_PX) : k * (layout.panel_w + GAP_PX) + layout.panel_w] for k in range(len(ticks))]
    maps = [p[30 : 30 + layout.map_px, : layout.map_px].astype(np.int16) for p in panels]
    for a, b in zip(maps, maps[1:], strict=False):
        assert np.abs(a - b).mean() > 1.0  # the map and trajectories grow
    # the latest verified target is drawn red in the last panel (final target), not in the first
    red = [int(((m[:, :, 2] > 200) & (m[:, :, 1] < 60) & (m[:, :, 0] < 60)).sum()) for m in maps]
    assert red[-1] > red[0]


def test_ticks_beyond_the_log_exit_2(viz_log: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(figure, [str(viz_log), "--ticks", "10,5000", "--out", str(tmp_path / "f.png")])
    assert res.exit_code == 2
    assert "5000" in res.output and "beyond the log" in res.output
    assert not (tmp_path / "f.png").exists()


def test_bad_ticks_exit_2(viz_log: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(figure, [str(viz_log), "--ticks", "ten", "--out", str(tmp_path / "f.png")])
    assert res.exit_code == 2 and "comma-separated" in res.output
