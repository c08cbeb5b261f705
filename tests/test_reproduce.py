"""genh2r-reproduce: stages run once, resume after an interruption, and fail loudly with their log."""

from __future__ import annotations

import sys

import pytest

from genh2r_plugin.reproduce import SCALES, Pipeline, _markdown


def test_stages_run_once_and_resume(tmp_path):
    p = Pipeline(tmp_path, workers=1, device="cpu", ray_address=None)
    counter = tmp_path / "count.txt"
    cmd = [
        sys.executable,
        "-c",
        f"import pathlib; f = pathlib.Path({str(counter)!r}); "
        "f.write_text(str(int(f.read_text() if f.exists() else 0) + 1))",
    ]
    p.stage("count", cmd)
    p.stage("count", cmd)  # done before: skipped
    assert counter.read_text() == "1"
    assert (tmp_path / "stages" / "count.json").exists() and (tmp_path / "logs" / "count.log").exists()
    with pytest.raises(RuntimeError, match=r"stage broken failed \(exit 3\); see .*broken.log"):
        p.stage("broken", [sys.executable, "-c", "print('boom'); raise SystemExit(3)"])
    assert "boom" in (tmp_path / "logs" / "broken.log").read_text()
    assert not (tmp_path / "stages" / "broken.json").exists()  # a failed stage runs again next time


def test_scales_are_ordered_and_the_table_is_written():
    sizes = [SCALES[k].demo_scenes for k in ("tiny", "small", "medium", "paper")]
    assert sizes == sorted(sizes) and SCALES["paper"].demo_scenes == 1_000_000
    row = {
        "method": "genh2r from landmark demonstrations",
        "success_rate": 50.0,
        "mean_success_time": None,
        "average_success": 20.0,
        "hand_contact_rate": 25.0,
        "drop_rate": 0.0,
        "timeout_rate": 25.0,
        "num_episodes": 4,
    }
    from dataclasses import asdict

    md = _markdown(
        {"scale": "tiny", "config": asdict(SCALES["tiny"]), "commit": "abc", "wall_s": 60, "rows": [row]}
    )
    assert "| genh2r from landmark demonstrations | 50.0 | - | 20.0 | 25.0 | 0.0 | 25.0 | 4 |" in md
