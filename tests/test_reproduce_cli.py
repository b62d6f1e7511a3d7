import json

import pytest

from training.cli import main


@pytest.mark.slow
def test_reproduce_writes_table_json_and_figure(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--episodes", "3", "--seed", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "cascade" in out and "collision rate" in out
    data = json.loads((tmp_path / "comparison.json").read_text())
    for part in ("paper_scenario", "monte_carlo"):
        assert {"vr", "hybrid", "cascade"} <= set(data[part])
        assert {"collision_rate", "mean_avoidance_switches", "mean_clearance_detections", "min_pair_distance_m",
                "mean_time_to_formation_s", "mean_final_formation_error_m", "mean_control_total_variation"} <= set(
            data[part]["cascade"])
    assert data["monte_carlo"]["cascade"]["episodes"] == 3
    png = (tmp_path / "fig5.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
