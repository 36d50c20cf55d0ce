"""plot-outputs: the title stays inside the figure, whatever the number of panels."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluation.plot_outputs import plot


def test_the_title_is_not_cut_with_one_policy(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    demonstrated = rng.normal(size=(200, 2))
    title = "follow: predicted vs demonstrated (v, ω) on the test episodes, seed 0, 9000 steps"
    for predicted in ({"dbsoc": demonstrated * 0.9}, {k: demonstrated for k in ("a", "b", "c")}):
        out = tmp_path / f"{len(predicted)}.png"
        layout = plot(demonstrated, predicted, out, title)
        assert out.stat().st_size > 5000
        assert layout["title_inside"], len(predicted)
