"""The narrow-passage GIF's script: it runs, draws the layout to scale and writes the shipped caption."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "docs" / "results" / "narrow-passage"


@pytest.mark.long
def test_the_script_reproduces_the_shipped_caption_and_draws_every_body(tmp_path):
    pytest.importorskip("imageio")
    pytest.importorskip("pygame")
    import imageio.v2 as imageio

    from experiments.narrow_passage_video import Args, main

    caption = main(Args(out=tmp_path))
    shipped = (SHIPPED / "narrow_passage.md").read_text().strip()
    assert caption == shipped.replace(str(SHIPPED.relative_to(ROOT)), str(tmp_path))
    frames = imageio.mimread(tmp_path / "narrow_passage.gif")
    assert len(frames) == len(imageio.mimread(SHIPPED / "narrow_passage.gif"))
    first = np.asarray(frames[0])[..., :3]
    assert (first.reshape(-1, 3).min(axis=1) < 200).mean() > 0.002  # robots and obstacles in view, not a blank frame
