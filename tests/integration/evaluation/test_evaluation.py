"""The engine driven by the road simulator, and the evaluation built on it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ap_agent.simulator import load_scenario, override
from service.engine import EngineSettings, Method
from service.evaluation import evaluate, registry_from_road, run_cli, simulate, write_outputs
from service.positioning import expected_lambda


def _short(name: str, seconds: float, **changes: object) -> object:
    return override(load_scenario(name), {"run.duration_s": seconds, **changes})


def test_noiseless_k4_windows_are_within_half_a_metre() -> None:
    """Exact ranging: every k = 4 fix of a vehicle inside its chosen subgrid is within 0.5 m.

    The subgrid choice (largest k, then the previous fix's subgrid) keeps a vehicle that
    has just crossed into the next subgrid in the previous one while that one still hears
    it with all four APs; those fixes are clamped onto the shared edge. They are checked
    separately: the vehicle is outside the chosen subgrid and the fix lies on its edge,
    no further from the truth than the truth is from the subgrid plus 0.5 m.
    """
    scenario = _short("noiseless", 300.0)
    sim, runs, _ = simulate(scenario, None, EngineSettings(), [Method.PATENT], clamps=(True,))
    registry = registry_from_road(sim.road)
    k4 = [f for f in runs[True].fixes if f.case == "k4"]
    assert len(k4) > 1000
    inside_errors, outside = [], 0
    for fix in k4:
        truth = sim.truth.position(fix.mac, fix.ts)
        subgrid = registry.geometry[fix.subgrid_id]
        assert fix.x is not None
        assert fix.y is not None
        error = math.dist((fix.x, fix.y), truth)
        if subgrid.contains(truth):
            inside_errors.append(error)
        else:
            outside += 1
            gap = math.dist(subgrid.clamp(truth), truth)
            assert error <= gap + 0.5
    assert max(inside_errors) <= 0.5
    # About one window per subgrid crossing (3.2% on this seed): a regression in the
    # subgrid choice would show here.
    assert outside < 0.05 * len(k4)


def test_same_seed_same_output_and_seed_matters() -> None:
    # 65 s: past the first calibration round (due at 60 s), so λ is in what is compared.
    scenario = _short("clean", 65.0)
    first = evaluate(scenario, seed=11).as_dict()
    again = evaluate(scenario, seed=11).as_dict()
    other = evaluate(scenario, seed=12).as_dict()
    for summary in (first, again, other):
        del summary["elapsed_s"], summary["engine_obs_per_s"]
    assert first == again
    assert first != other


def test_calibration_follows_a_stepping_exponent() -> None:
    """Exponent 2.2, then 3.2 from t = 300 s; σ = 2 dB, no AP offsets. Each accepted λ is
    the calibration maths' prediction for the exponent over its 120 s window, filter bias
    included, within 0.08 (0.047 at worst on this seed)."""
    scenario = _short(
        "clean",
        720.0,
        **{
            "channel.exponent": {"profile": "step", "before": 2.2, "after": 3.2, "at_s": 300.0},
            "channel.ap_offset_db": 0.0,
        },
    )
    sim, runs, _ = simulate(scenario, None, EngineSettings(), [Method.PATENT], clamps=(True,))
    start = sim.start_time
    road = sim.road
    ap_xy = {ap.ap_id: ap.position for ap in road.aps}
    checked = 0
    for attempt in runs[True].calibrations:
        if not attempt.result.accepted:
            continue
        t = attempt.at - start
        if 300.0 <= t < 300.0 + 120.0 + 10.0 or t < 120.0:
            continue  # the window straddles the step, or has not filled yet
        subgrid = next(sg for sg in road.subgrids if sg.subgrid_id == attempt.subgrid_id)
        ref = ap_xy[subgrid.ap_ids[0]]
        distances = [math.dist(ref, ap_xy[a]) for a in attempt.peer_ap_ids.values()]
        truth = 2.2 if t < 300.0 else 3.2
        predicted = expected_lambda(truth, 2.0, distances)
        assert attempt.result.lam == pytest.approx(predicted, abs=0.08)
        checked += 1
    assert checked >= 50


def test_evaluation_outputs_and_claims(tmp_path: Path) -> None:
    result = evaluate(_short("default", 120.0))
    written = write_outputs(result, tmp_path)
    assert {p.name for p in written} == {
        "summary.json",
        "windows.csv",
        "calibrations.csv",
        "error_cdf.png",
        "lambda.png",
        "error_by_k_case.png",
    }
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["positioning"]) == {"clamped", "unclamped"}
    for tag in ("clamped", "unclamped"):
        methods = summary["positioning"][tag]
        assert set(methods) == {
            "patent",
            "patent_fixed",
            "three_point",
            "least_squares",
            "tracker",
            "bayes",
        }
        for figures in methods.values():
            assert 0.0 < figures["all_windows"]["availability"] <= 1.0
            assert figures["all_windows"]["mean"] > 0
            assert figures["common_windows"]["windows"] <= figures["all_windows"]["windows"]
    for claim in summary["claims"].values():
        assert claim["verdict"] in {"reproduced", "partly", "not reproduced"}
        assert math.isfinite(claim["measured"])
    rows = (tmp_path / "windows.csv").read_text().splitlines()
    heard = [r for r in rows[1:] if ",tracker_predicted," not in r]
    assert len(heard) == 2 * 6 * summary["windows"]  # clamp on and off, six methods
    tracking = summary["tracking"]
    assert tracking["availability_alive"] == 1.0
    assert 0.0 < tracking["coverage_m2_le_1"] < tracking["coverage_m2_le_4"] <= 1.0
    # The per-case breakdown adds up to the windows.
    cases = summary["by_case"]["clamped"]["patent"]
    assert sum(c["windows"] for c in cases.values()) == summary["windows"]
    assert np.isclose(
        summary["ranging"]["recalibrated"]["samples"], summary["ranging"]["fixed"]["samples"]
    )


def test_cli_reports_and_rejects_bad_scenarios(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = tmp_path / "mine.toml"
    source = Path(load_scenario.__code__.co_filename).parent / "scenarios" / "clean.toml"
    good.write_text(source.read_text().replace("duration_s = 1800.0", "duration_s = 60.0"))
    assert run_cli(["--scenario", str(good), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "Claims:" in out
    assert (tmp_path / "out" / "summary.json").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text(source.read_text().replace("sigma_db = 2.0", "sigma_db = -1.0"))
    assert run_cli(["--scenario", str(bad)]) == 2
    assert "channel.sigma_db" in capsys.readouterr().err
