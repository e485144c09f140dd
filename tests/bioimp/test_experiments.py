"""Analysis, claims, figures and report on synthetic recordings written as the recorder would.

The arm's motion is prescribed (no physics here: the real stack runs in
tests/bioimp/test_experiments_stack.py); K, u and tau come from the real law fed that motion,
so the claims are checked against what Algorithm 1 actually does with it.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from bioimp.experiments.analysis import Performance, contact_window, sawing_cycles
from bioimp.experiments.claims import ablation_claim
from bioimp.experiments.experiment import reanalyse
from bioimp.experiments.recording import load
from bioimp.experiments.report import RunResult, build, evaluate
from schemas import AdaptationState, Gains, JointState, ScenarioState, preset
from schemas.robot import joint_names
from services.controller.law import BiomimeticLaw

DT = 0.001
ROBOT = "baxter-left"
# Error amplitude per joint while the partner acts (rad): the shoulder and elbow are pushed
# far more than the wrist, as the partner's force acts on the forearm.
DISTURBANCE_AMPLITUDE = np.array([0.25, 0.3, 0.2, 0.25, 0.05, 0.05, 0.04])
SAWING_AMPLITUDE = np.array([0.0, 0.2, 0.0, 0.5, 0.0, 0.5, 0.0])
# (E1 and W1 need |e| > ~0.35 rad before K grows with the sawing preset: beta 0.2-0.24 against
# a = 0.6, b = 12.)
ErrorAt = Callable[
    [float], tuple[np.ndarray, np.ndarray, str, np.ndarray, float | None, int | None]
]


def write_run(path: Path, gains: Gains, duration: float, partner: ErrorAt) -> None:
    """Drive the law with the prescribed error and write state/adaptation/scenario to MCAP."""
    law = BiomimeticLaw(gains)
    q0 = np.array(gains.q_desired)
    names = list(joint_names())
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        channels = {}
        for kind, model in (
            ("joint_state", JointState),
            ("adaptation", AdaptationState),
            ("scenario", ScenarioState),
        ):
            schema = writer.register_schema(
                model.__name__, "jsonschema", json.dumps(model.model_json_schema()).encode()
            )
            channels[kind] = writer.register_channel(f"bioimp/{ROBOT}/{kind}", "json", schema)
        for n in range(int(duration / DT)):
            t = n * DT
            error, error_rate, phase, force, saw, cycle = partner(t)
            q, qd = q0 - error, -error_rate
            out = law.step(q.tolist(), qd.tolist())
            stamp = 1_700_000_000_000_000_000 + n * 1_000_000
            messages = {
                "joint_state": {
                    "seq": n,
                    "stamp_ns": stamp,
                    "name": names,
                    "position": q.tolist(),
                    "velocity": qd.tolist(),
                    "effort": out.torque,
                    "sim_time": t,
                },
                "adaptation": {
                    "seq": n,
                    "stamp_ns": stamp,
                    "state_seq": n,
                    "error": out.error,
                    "error_rate": out.error_rate,
                    "sliding_error": out.sliding_error,
                    "gamma": out.gamma,
                    "feedforward": out.feedforward,
                    "stiffness": out.stiffness,
                    "damping": out.damping,
                    "torque": out.torque,
                    "q_desired": out.q_desired,
                },
                "scenario": {
                    "seq": n,
                    "stamp_ns": stamp,
                    "scenario": "none",
                    "phase": phase,
                    "sim_time": t,
                    "force": dict(zip("xyz", force.tolist(), strict=True)),
                    "point": {"x": 0.0, "y": 0.0, "z": 0.0},
                    "link": "left_wrist",
                    "saw_position": saw,
                    "cycle": cycle,
                },
            }
            for kind, message in messages.items():
                writer.add_message(channels[kind], stamp, json.dumps(message).encode(), stamp, n)
        writer.finish()


def disturbance(start: float = 1.0, stop: float = 6.0) -> ErrorAt:
    phases = np.linspace(0.0, 2.0, 7)

    def at(t: float):  # type: ignore[no-untyped-def]
        if not start < t < stop:
            return (
                np.zeros(7),
                np.zeros(7),
                "idle" if t <= start else "released",
                np.zeros(3),
                None,
                None,
            )
        w = 2 * math.pi * 0.8
        error = DISTURBANCE_AMPLITUDE * np.sin(w * t + phases)
        rate = DISTURBANCE_AMPLITUDE * w * np.cos(w * t + phases)
        force = np.array([20.0 * math.sin(w * t), 10.0, 0.0])
        return error, rate, "shaking", force, None, None

    return at


def sawing(
    frequency: float = 0.5,
    start: float = 1.0,
    saw_stroke: float = 0.12,
    amplitude: np.ndarray = SAWING_AMPLITUDE,
    pulled_back: bool = True,
) -> ErrorAt:
    """The partner pulls for half a cycle and relaxes for the other half; with
    ``pulled_back=False`` the saw stays out in the relax half (the robot does not pull back)."""
    period = 1.0 / frequency

    def at(t: float):  # type: ignore[no-untyped-def]
        if t < start:
            return np.zeros(7), np.zeros(7), "idle", np.zeros(3), 0.0, 0
        cycle, within = divmod(t - start, period)
        # The saw goes out while the partner pulls and comes back while it relaxes.
        shape = math.sin(math.pi * within / period)
        rate = math.pi / period * math.cos(math.pi * within / period)
        pulling = within < period / 2
        force = (
            np.array([35.0 * math.sin(2 * math.pi * within / period), 0.0, 0.0])
            if pulling
            else np.zeros(3)
        )
        saw = saw_stroke * (shape if pulled_back or pulling else 1.0)
        return (
            amplitude * shape,
            amplitude * rate,
            "pull" if pulling else "relax",
            force,
            saw,
            int(cycle),
        )

    return at


def without_adaptation(gains: Gains) -> Gains:
    return gains.model_copy(update={"beta": [0.0] * 7})


@pytest.fixture(scope="module")
def disturbance_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("disturbance")
    runs = {}
    for name, gains in (
        ("adaptive", preset("disturbance")),
        ("beta0", without_adaptation(preset("disturbance"))),
    ):
        runs[name] = out / f"{name}.mcap"
        write_run(runs[name], gains, 11.0, disturbance())
    return runs


@pytest.fixture(scope="module")
def sawing_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("sawing")
    runs = {}
    for name, gains in (
        ("adaptive", preset("sawing")),
        ("beta0", without_adaptation(preset("sawing"))),
    ):
        runs[name] = out / f"{name}.mcap"
        write_run(runs[name], gains, 9.5, sawing())
    return runs


def verdicts(claims: list) -> dict[str, bool]:  # type: ignore[type-arg]
    return {c.id: c.passed for c in claims}


def test_recording_aligns_ticks_and_finds_the_disturbance_window(
    disturbance_runs: dict[str, Path],
) -> None:
    rec = load(disturbance_runs["adaptive"])
    assert rec.counts["ticks"] == 11_000 and not any(rec.seq_gaps.values())
    assert rec.t[0] == 0.0 and rec.t[-1] == pytest.approx(10.999)
    window = contact_window(rec)
    assert window is not None
    assert window.start == pytest.approx(1.001) and window.end == pytest.approx(5.999)
    np.testing.assert_allclose(rec.error, rec.q_desired - rec.position)


def test_disturbance_claims_hold_for_the_law_and_fail_without_adaptation(
    disturbance_runs: dict[str, Path],
) -> None:
    adaptive = evaluate("disturbance", load(disturbance_runs["adaptive"]), preset("disturbance"))
    assert verdicts(adaptive) == {"D1": True, "D2": True, "D3": True}, [
        c.measured for c in adaptive
    ]
    broken = evaluate(
        "disturbance", load(disturbance_runs["beta0"]), without_adaptation(preset("disturbance"))
    )
    assert not verdicts(broken)["D1"], broken[0].measured
    assert not verdicts(broken)["D3"]


def test_d2_fails_without_forgetting_though_d1_holds(tmp_path: Path) -> None:
    """a = 0: gamma = 0, so K never comes down once risen. D1 (it rose) still holds; D2
    (it relaxes) must fail: the claim tests the forgetting, not only the stiffening."""
    gains = preset("disturbance").model_copy(update={"a": 0.0})
    path = tmp_path / "a0.mcap"
    write_run(path, gains, 11.0, disturbance())
    claims = {c.id: c for c in evaluate("disturbance", load(path), gains)}
    assert claims["D1"].passed, claims["D1"].measured
    assert not claims["D2"].passed, claims["D2"].measured
    assert not claims["D2"].measured.startswith("not measurable")


def test_s2_fails_when_the_other_joints_are_pushed_off_too(tmp_path: Path) -> None:
    """The same sawing, but S0, E0, W0, W2 pushed off their posture as far as E1 and W1: they
    stiffen, so S2 ("the other joints stay near K_min") must fail."""
    path = tmp_path / "all-joints.mcap"
    write_run(path, preset("sawing"), 9.5, sawing(amplitude=np.full(7, 0.5)))
    claims = {c.id: c for c in evaluate("sawing", load(path), preset("sawing"))}
    assert not claims["S2"].passed, claims["S2"].measured


def test_s3_fails_when_the_saw_is_not_pulled_back(tmp_path: Path) -> None:
    """The same sawing, but the saw stays out while the partner relaxes: S3 must fail."""
    path = tmp_path / "no-return.mcap"
    write_run(path, preset("sawing"), 9.5, sawing(pulled_back=False))
    claims = {c.id: c for c in evaluate("sawing", load(path), preset("sawing"))}
    assert not claims["S3"].passed, claims["S3"].measured


def test_a1_holds_and_fails_on_its_two_ratios() -> None:
    def rows(adaptive_error: float, adaptive_k: float) -> dict[str, Performance]:
        return {
            "adaptive": Performance(adaptive_error, 1.0, adaptive_k, 1.0),
            "fixed_k_min": Performance(1.0, 1.0, 5.0, 1.0),
            "fixed_k_max": Performance(0.1, 1.0, 100.0, 1.0),
        }

    assert ablation_claim(rows(0.4, 20.0)).passed
    assert not ablation_claim(rows(0.6, 20.0)).passed  # posture no better than half K_min's
    assert not ablation_claim(rows(0.4, 60.0)).passed  # over half of K_max's stiffness


def test_d2_is_not_measurable_when_the_run_ends_too_soon(tmp_path: Path) -> None:
    path = tmp_path / "short.mcap"
    write_run(path, preset("disturbance"), 8.0, disturbance())
    claims = evaluate("disturbance", load(path), preset("disturbance"))
    d2 = next(c for c in claims if c.id == "D2")
    assert not d2.passed and d2.measured.startswith("not measurable")


def test_sawing_claims_hold_for_the_law_and_fail_without_adaptation(
    sawing_runs: dict[str, Path],
) -> None:
    rec = load(sawing_runs["adaptive"])
    cycles = sawing_cycles(rec)
    assert len(cycles) == 4 and cycles[0].start == pytest.approx(1.0, abs=2e-3)
    assert cycles[0].release - cycles[0].start == pytest.approx(1.0, abs=2e-3)
    adaptive = evaluate("sawing", rec, preset("sawing"))
    assert verdicts(adaptive) == {"S1": True, "S2": True, "S3": True}, [
        c.measured for c in adaptive
    ]
    broken = evaluate("sawing", load(sawing_runs["beta0"]), without_adaptation(preset("sawing")))
    assert not verdicts(broken)["S1"], broken[0].measured


def test_sawing_report_has_fig5_and_can_be_redone(
    sawing_runs: dict[str, Path], tmp_path: Path
) -> None:
    mcap = tmp_path / "run.mcap"
    shutil.copy(sawing_runs["adaptive"], mcap)
    run = RunResult("adaptive", mcap, preset("sawing"), 5.0)
    summary = build(tmp_path, "sawing", {"seed": 1, "preset": "sawing"}, {"adaptive": run})
    assert all(c["verdict"] == "pass" for c in summary["claims_v1"])
    assert summary["figures"] == ["fig5_sawing.png"]
    # Claims v2 S3 and S4 compare against the fixed-K runs, absent here.
    assert not summary["passed"] and [c["id"] for c in summary["claims"]] == [
        "S1",
        "S2",
        "S3",
        "S4",
    ]
    assert "![fig5_sawing.png](fig5_sawing.png)" in (tmp_path / "report.md").read_text()
    (tmp_path / "fig5_sawing.png").unlink()
    again = reanalyse(tmp_path)  # bioimp experiment sawing --analyse DIR
    assert again["claims"] == summary["claims"] and (tmp_path / "fig5_sawing.png").is_file()


def test_report_embeds_figures_and_lists_every_claim(tmp_path: Path) -> None:
    gains = preset("disturbance")
    fixed_low = gains.model_copy(update={"k_max": gains.k_min})
    fixed_high = gains.model_copy(update={"k_min": gains.k_max})
    runs = {}
    # Short runs (D2 is not measurable in them): this checks the report, not the claims.
    for name, variant in (
        ("adaptive", gains),
        ("fixed_k_min", fixed_low),
        ("fixed_k_max", fixed_high),
    ):
        path = tmp_path / f"{name}.mcap"
        write_run(path, variant, 4.0, disturbance(1.0, 3.0))
        runs[name] = RunResult(name, path, variant, 5.0)
    summary = build(tmp_path, "disturbance", {"seed": 1, "preset": "disturbance"}, runs)

    assert [c["id"] for c in summary["claims"]] == ["D1", "D2", "D3", "A1"]
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["claims"] == summary["claims"]
    assert saved["passed"] is False  # D2 cannot be measured in 4 s
    table = saved["ablation"]["table"]
    assert set(table) == {"adaptive", "fixed_k_min", "fixed_k_max"}
    # Prescribed motion: the same error in every variant, so only stiffness and torque differ.
    assert table["fixed_k_max"]["mean_stiffness_nm_per_rad"] == pytest.approx(200.0)
    assert table["fixed_k_min"]["mean_stiffness_nm_per_rad"] == pytest.approx(5.0)
    assert table["adaptive"]["rms_error_rad"] == pytest.approx(
        table["fixed_k_min"]["rms_error_rad"]
    )
    report = (tmp_path / "report.md").read_text()
    for figure in summary["figures"]:
        assert (tmp_path / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({figure})" in report
    for claim in summary["claims"]:
        assert f"| {claim['id']} |" in report
    assert saved["thresholds"]["D2_BOUND_S"] == 4.0


def test_a_recording_that_lost_its_tail_is_not_lossless(tmp_path: Path) -> None:
    """Seq gaps inside the file miss a lost tail (a torn last chunk): the states must also
    cover the run's duration."""
    gains = preset("disturbance")
    path = tmp_path / "adaptive.mcap"
    write_run(path, gains, 4.0, disturbance(1.0, 3.0))
    runs = {"adaptive": RunResult("adaptive", path, gains, 5.0)}
    for duration_s, lossless in ((4.0, True), (5.0, False)):  # 5 s: the last second missing
        out = tmp_path / f"ran-{duration_s}"
        out.mkdir()
        config = {"seed": 1, "preset": "disturbance", "duration_s": duration_s, "rate_hz": 1e3}
        integrity = build(out, "disturbance", config, runs)["runs"]["adaptive"]["integrity"]
        assert not any(integrity["seq_gaps_in_file"].values())
        assert (integrity["complete"], integrity["lossless"]) == (lossless, lossless)
        assert integrity["states_cover_s"] == [0.0, pytest.approx(3.999)]
        assert f"lossless: {lossless}" in (out / "report.md").read_text()
