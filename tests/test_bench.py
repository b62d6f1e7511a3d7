"""The speed benchmarks run and report what the speed issue asks for (not how fast: that is the bench's job)."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

from training.bench import TARGETS
from training.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_bench_command_reports_every_asked_figure(tmp_path, capsys):
    out_json = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--repeats", "1", "--json", str(out_json)]) == 0
    printed = capsys.readouterr().out
    figures = json.loads(out_json.read_text())
    asked = {"parallel_env_random_n4", "render_rgb_array_512_fps"}
    for kind in ("random", "expert"):
        asked |= {f"vector_env_{kind}_n4_b{b}" for b in (1, 64, 1024, 4096)}
        asked |= {f"vector_env_{kind}_n16_b256", f"vector_env_{kind}_n64_b64"}
    assert asked | set(TARGETS) <= set(figures)
    assert all(math.isfinite(v) and v > 0 for v in figures.values())
    for key, target in TARGETS.items():
        line = next(line for line in printed.splitlines() if line.startswith(key + " "))
        assert f"{target:,}" in line and line.rstrip().endswith("ok" if figures[key] >= target else "short")


def test_step_sections_times_every_section_of_the_real_step():
    spec = importlib.util.spec_from_file_location("step_sections", ROOT / "benchmarks" / "step_sections.py")
    step_sections = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(step_sections)
    figures = step_sections.measure(16, 4, "float64", expert=True, steps=3, rounds=1)
    labels = [label for _, _, label in step_sections.SECTIONS]
    # The expert's episodes do not end in 3 steps: no autoreset to time.
    assert set(figures) == (set(labels) - {"  autoresets"}) | {step_sections.EXPERT}
    by_name = {label.strip(): figures[label] for label in figures}
    assert by_name["task step (actions in, reward out)"] <= by_name["vector env step"]
    assert by_name["pair geometry"] <= by_name["fleet step (arc, leader, pair geometry)"]
    assert by_name["K nearest"] <= by_name["observation"]
