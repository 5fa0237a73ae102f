"""`sandbot track`: one robot over a track through the firmware, CAN and the rig; what it
measures against the model, that it ends at rest, and how it refuses bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from firmware.config import PRESETS
from host_tools.cli.main import main
from host_tools.plant.forces import ANISOTROPIC
from host_tools.plant.model import speed
from host_tools.plant.terrain import parse_track
from host_tools.studies.track_run import MAX_SECONDS, measure_track

SGK = PRESETS["sgk"]


def _model(phi: float) -> float:
    g = SGK
    return float(speed(g.theta_s, g.theta_0, g.d_c, g.omega, law=ANISOTROPIC.at_phi(phi)))


def _track_json(spec: str, seconds: str) -> dict:
    args = ["track", "--track", spec, "--preset", "sgk", "--seconds", seconds, "--json"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def uniform() -> dict:
    return _track_json("phi=0.605:1000", "8")


@pytest.fixture(scope="module")
def patches() -> dict:
    return _track_json("phi=0.58:0.05,phi=0.63:0.05", "8")


def test_uniform_ground_speed_is_the_models(uniform: dict) -> None:
    assert uniform["measured_s"] == pytest.approx(8.0)
    assert uniform["speed_m_s"] == pytest.approx(uniform["distance_m"] / 8.0)
    assert uniform["speed_m_s"] == pytest.approx(_model(0.605), rel=0.10)
    assert uniform["gait"] == {
        "name": "sgk",
        "theta_s": 1.1,
        "theta_0": -0.5,
        "d_c": 0.45,
        "omega": 8.0,
    }
    assert uniform["track"]["spec"] == "phi=0.605:1000"
    assert uniform["patches_crossed"] == 0
    assert uniform["time_by_phi_s"] == {"0.605": pytest.approx(8.0)}
    assert uniform["emulated_s"] > 8.0  # the stand-up before, the stopping cycle after
    assert not uniform["adaptive"]


def test_the_run_ends_at_rest(uniform: dict, patches: dict) -> None:
    for run in (uniform, patches):
        assert run["final_state"] == "IDLE"
        assert run["final_leg_speed_rad_s"] < 0.05
        assert run["at_rest"]


def test_short_patches_give_a_speed_between_the_uniform_speeds(patches: dict) -> None:
    lo, hi = sorted((_model(0.58), _model(0.63)))
    assert lo < patches["speed_m_s"] < hi
    # it crossed patches of both kinds, spending time on each
    assert patches["patches_crossed"] >= 2
    assert set(patches["time_by_phi_s"]) == {"0.58", "0.63"}
    assert sum(patches["time_by_phi_s"].values()) == pytest.approx(8.0)
    visits = patches["patch_visits"]
    assert len(visits) >= 3
    assert all(a["patch"] != b["patch"] for a, b in zip(visits, visits[1:], strict=False))
    assert sum(v["distance_m"] for v in visits) == pytest.approx(patches["distance_m"])
    # the model's time-weighted speed over the track lies between them too
    assert lo < patches["model_speed_m_s"] < hi


def test_the_measurement_from_the_window_ends_agrees_with_the_fine_one() -> None:
    track = parse_track("phi=0.58:0.5,phi=0.63:0.25")
    x = np.linspace(-0.1, 1.9, 2001)  # 2 m at constant speed over 2 s: 1 ms samples
    fine = measure_track(x, 0.001, track)
    ends = measure_track([x[0], x[-1]], 2.0, track)
    for m in (fine, ends):
        assert m.distance_m == pytest.approx(2.0)
        assert m.speed_m_s == pytest.approx(1.0)
        assert m.measured_s == pytest.approx(2.0)
        # from the previous repetition's packed end into loose (0), packed, loose, packed
        assert m.patches_crossed == 5
    assert ends.visits == ()
    assert [v.patch for v in fine.visits] == [1, 0, 1, 0, 1, 0]
    assert fine.time_by_phi_s[0.63] == pytest.approx(0.1 + 0.25 + 0.25, abs=0.002)
    assert fine.time_by_phi_s[0.58] == pytest.approx(0.5 + 0.5 + 0.4, abs=0.002)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--track", "phi=0.7:1", "--preset", "sgk", "--seconds", "1"], "0.55, 0.64"),
        (["--track", "sand", "--preset", "sgk", "--seconds", "1"], "phi=PHI:LENGTH_M"),
        (["--preset", "sgk", "--seconds", "1"], "phi=PHI:LENGTH_M"),
        (["--track", "phi=0.6:1", "--preset", "sgk", "--seconds", "0"], f"(0, {MAX_SECONDS:g}]"),
        (["--track", "phi=0.6:1", "--preset", "sgk", "--seconds", "601"], "(0, 600] s"),
        (["--track", "phi=0.6:1", "--preset", "sgk", "--seconds", "nan"], "(0, 600] s"),
        (["--track", "phi=0.6:1", "--preset", "sgk"], "--seconds"),
        (
            [
                "--track",
                "phi=0.6:1",
                "--theta-s",
                "2.5",
                "--theta-0",
                "0",
                "--dc",
                "0.5",
                "--seconds",
                "1",
            ],
            "[0, 2] rad",
        ),
        (["--track", "phi=0.6:1", "--theta-s", "1", "--seconds", "1"], "all of --theta-s"),
        (["--track", "phi=0.6:1", "--preset", "sgk", "--dc", "0.5", "--seconds", "1"], "not both"),
        (
            [
                "--track",
                "phi=0.6:1",
                "--theta-s",
                "0.1",
                "--theta-0",
                "0",
                "--dc",
                "0.95",
                "--omega",
                "20",
                "--seconds",
                "1",
            ],
            "LEG_SPEED_TOO_HIGH",
        ),
    ],
)
def test_bad_input_is_a_usage_error_naming_the_range(args: list[str], needle: str) -> None:
    result = CliRunner().invoke(main, ["track", *args])
    assert result.exit_code == 2, result.output
    assert needle in result.output
    assert "Traceback" not in result.output


def test_adaptive_run_changes_gait_by_the_ground_and_goes_further_than_the_fixed_gait() -> None:
    """`--adaptive` from HGK over loose/packed patches: the board reports (GAIT_STATUS) the
    table's rows as the ground under the legs changes, ends at rest, covers more ground than
    HGK fixed over the same track, and the batch lane in the mode (`sweep --adaptive`)
    measures the same run within 2 % (the same firmware and rig; the host's commands only
    come a few ticks apart)."""
    from firmware.config import FirmwareConfig
    from host_tools.studies.sweep import SweepSpec, run_gaits

    spec = "phi=0.58:0.15,phi=0.63:0.15"
    base = ["track", "--track", spec, "--preset", "hgk", "--seconds", "12", "--json"]
    fixed = CliRunner().invoke(main, base)
    adapt = CliRunner().invoke(main, [*base, "--adaptive"])
    assert fixed.exit_code == 0 and adapt.exit_code == 0, adapt.output
    f, a = json.loads(fixed.stdout), json.loads(adapt.stdout)
    assert a["adaptive"] and not f["adaptive"]
    assert a["final_state"] == "IDLE" and a["at_rest"]
    rows = {tuple(round(v, 3) for v in row[1:]) for row in FirmwareConfig().adapt_table}
    seen = [(round(g["theta_s"], 3), round(g["theta_0"], 3), round(g["d_c"], 3))
            for g in a["gaits_seen"]]  # fmt: skip
    hgk = PRESETS["hgk"]
    assert seen[0] == (hgk.theta_s, hgk.theta_0, hgk.d_c)  # it started from the host's gait
    assert set(seen[1:]) <= rows and len(set(seen[1:])) >= 2  # table rows, loose and packed
    assert a["gait_changes"] == len(seen) - 1 >= 3
    assert a["distance_m"] > 1.3 * f["distance_m"]
    lane = run_gaits(
        SweepSpec((0.0,), (0.0,), (0.5,), (8.0,), track=parse_track(spec), seconds=12.0,
                  adaptive=True),
        np.array([[hgk.theta_s, hgk.theta_0, hgk.d_c, hgk.omega]]),
    )  # fmt: skip
    assert lane.speed_m_s[0] == pytest.approx(a["speed_m_s"], rel=0.02)


def test_sweep_seconds_measures_as_sandbot_track_does() -> None:
    """`sandbot sweep --seconds S` (a batch lane's meter from the RUN tick for S s) and
    `sandbot track` (the host over CAN, the rig's position every tick) measure the same
    window of the same robot: the same speed, within a tick's motion at each end."""
    from firmware.config import PRESETS
    from host_tools.studies.sweep import SweepSpec, run_gaits
    from host_tools.studies.track_run import measure_track, run_track

    track = parse_track("phi=0.60:0.05,phi=0.63:0.05")
    g = PRESETS["sgk"]
    spec = SweepSpec((g.theta_s,), (g.theta_0,), (g.d_c,), (g.omega,), track=track, seconds=4.0)
    lane = run_gaits(spec, np.array([[g.theta_s, g.theta_0, g.d_c, g.omega]]))
    assert lane.measured_s[0] == pytest.approx(4.0, abs=1e-9)  # 4000 ticks from RUN
    run = run_track(track, g, 4.0)
    assert run.measurement.speed_m_s == pytest.approx(lane.speed_m_s[0], rel=0.01)
    # the lane's two window ends through the one measurement function give its own figure
    ends = measure_track([0.0, lane.speed_m_s[0] * 4.0], 4.0, track)
    assert ends.speed_m_s == pytest.approx(lane.speed_m_s[0], rel=1e-12)
