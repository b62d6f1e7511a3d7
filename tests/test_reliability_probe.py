"""A fast sample of benchmarks/reliability_probe.py: the env-level surfaces give no crash, hang or silent result."""

import importlib.util
import random
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV_SURFACES = ("options", "actions", "seeds", "render")


def _probe():
    spec = importlib.util.spec_from_file_location("reliability_probe", ROOT / "benchmarks" / "reliability_probe.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_the_probe_covers_enough_cases_on_every_surface(tmp_path):
    probe = _probe()
    cases = probe.all_cases(tmp_path)
    counts = {s: sum(c.surface == s for c in cases) for s in probe.SURFACES}
    assert sum(counts.values()) >= 400 and min(v for k, v in counts.items() if k != "outputs") >= 30, counts
    assert counts["outputs"] >= 12, counts
    assert all(c.expect in ("accept", "refuse", "either") and c.names for c in cases)


def test_env_level_inputs_are_accepted_correctly_or_refused_clearly(tmp_path):
    probe = _probe()
    cases = probe.all_cases(tmp_path, ENV_SURFACES)
    sample = random.Random(0).sample(range(len(cases)), 60)
    # Every reset_mask, before-reset and far-pose case: the defects these surfaces were fixed for.
    sample += [i for i, c in enumerate(cases) if "reset_mask" in c.label or "before reset" in c.label
               or "1e300 away" in c.label or "after the episode" in c.label]
    results = probe.run_cases(cases, ENV_SURFACES, tmp_path, timeout_s=20.0, progress=False, only=sample)
    bad = [r for r in results if r["category"] not in ("ok", "clear")]
    assert not bad, "\n".join(f"[{r['category']}] {r['case']}: {r['detail']}" for r in bad)
    assert {r["category"] for r in results} >= {"ok", "clear"}


def test_every_config_input_is_accepted_correctly_or_refused_clearly(tmp_path):
    """The whole config surface (the core's bounds): no crash, hang, silent or unclear case."""
    probe = _probe()
    cases = probe.all_cases(tmp_path, ("config",))
    results = probe.run_cases(cases, ("config",), tmp_path, timeout_s=20.0, progress=False)
    bad = [r for r in results if r["category"] not in ("ok", "clear")]
    assert not bad, "\n".join(f"[{r['category']}] {r['case']}: {r['detail']}" for r in bad)


def test_the_probe_classifies_what_it_sees(tmp_path):
    probe = _probe()

    def raise_(exc):
        def run():
            raise exc
        return run

    def wrong():
        raise probe.Wrong("reward not finite")

    cases = [probe.Case("t", "named", ("seed",), "refuse", raise_(ValueError("seed must be >= 0"))),
             probe.Case("t", "unnamed", ("seed",), "refuse", raise_(ValueError("bad value"))),
             probe.Case("t", "deep", ("seed",), "refuse", raise_(IndexError("index out of bounds"))),
             probe.Case("t", "valid refused", ("seed",), "accept", raise_(ValueError("seed must be >= 0"))),
             probe.Case("t", "accepted", ("seed",), "refuse", lambda: None),
             probe.Case("t", "wrong result", ("seed",), "either", wrong),
             probe.Case("t", "fine", ("seed",), "accept", lambda: None)]
    assert [probe.run_in_process(c)[0] for c in cases] == ["clear", "unclear", "crash", "unclear", "silent",
                                                           "silent", "ok"]
    report = probe.format_report([{"surface": "seeds", "case": "x", "category": "hang", "detail": "past 1 s"}])
    assert "[hang] seeds: x -- past 1 s" in report


@pytest.mark.slow
def test_bad_model_files_and_unclear_messages_are_one_line_naming_flag_and_file(tmp_path):
    """The CLI cases of bad model files and of the messages that named no flag (a subprocess each)."""
    probe = _probe()
    cases = probe.all_cases(tmp_path, ("cli",))
    names = [name for name, _ in probe.BAD_MODELS]
    chosen = [i for i, c in enumerate(cases) if any(n in c.label for n in names) or "dataset" in c.label]
    assert len(chosen) >= 3 * len(names)
    results = probe.run_cases(cases, ("cli",), tmp_path, progress=False, only=chosen)
    bad = [r for r in results if r["category"] not in ("ok", "clear")]
    assert not bad, "\n".join(f"[{r['category']}] {r['case']}: {r['detail']}" for r in bad)


@pytest.mark.slow
def test_every_output_case_is_clear_or_ok(tmp_path):
    """Devices, symlinks, failed recordings, interrupts, full disks, datasets, a bug's traceback: all handled."""
    probe = _probe()
    cases = probe.all_cases(tmp_path, ("outputs",))
    results = probe.run_cases(cases, ("outputs",), tmp_path, progress=False)
    bad = [r for r in results if r["category"] not in ("ok", "clear")]
    assert not bad, "\n".join(f"[{r['category']}] {r['case']}: {r['detail']}" for r in bad)
