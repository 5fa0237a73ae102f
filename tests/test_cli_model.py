"""``sandbot model`` and ``sandbot figures``: figures, ranges, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from host_tools.cli.main import main
from host_tools.plant import model
from host_tools.plant.forces import ISOTROPIC, make_law

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run(*args: str):
    return CliRunner().invoke(main, ["model", *args])


def as_json(*args: str) -> dict:
    res = run(*args, "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.output)


@pytest.mark.parametrize("name", ["hgk", "sgk", "opt"])
def test_named_gait_json_equals_the_model(name: str) -> None:
    data = as_json("--preset", name)
    ts, t0, dc = model.GAITS[name]
    p = model.predict(ts, t0, dc)
    assert data["speed_cm_s"] == pytest.approx(float(p.speed_m_s) * 100)
    assert data["step_cm"] == pytest.approx(float(p.step_m) * 100)
    assert data["rotary_range_rad"] == pytest.approx([float(p.beta_i_rad), float(p.beta_f_rad)])
    assert data["slow_phase_overlap_rad"] == pytest.approx([float(p.psi_i_rad), float(p.psi_f_rad)])
    # d_c as every other command names it; duty kept beside it for scripts that read it
    gait = {"name": name, "theta_s": ts, "theta_0": t0, "d_c": dc, "duty": dc, "omega": 8.0}
    assert data["gait"] == gait and data["terrain"] == "aniso"
    assert data["swimming"] is False


def test_explicit_triplet_equals_named_gait_and_options_apply() -> None:
    named = as_json("--preset", "hgk")
    explicit = as_json("--theta-s", "0.85", "--theta-0", "0.13", "--dc", "0.56")
    assert explicit["speed_cm_s"] == named["speed_cm_s"]
    no_ov = as_json("--preset", "hgk", "--no-overlap")
    # overlap from contact: no correction can only leave the speed or raise it
    assert no_ov["overlap_correction"] is False and named["overlap_correction"] is True
    assert no_ov["speed_cm_s"] >= named["speed_cm_s"]
    iso = as_json("--preset", "hgk", "--terrain", "iso")
    assert iso["speed_cm_s"] == pytest.approx(
        float(model.speed(0.85, 0.13, 0.56, law=ISOTROPIC)) * 100
    )
    stiff = as_json("--preset", "opt", "--set", "k_n_m=80", "--omega", "10")
    expect = model.speed(1.5, -0.5, 0.55, 10.0, make_law("aniso", k_n_m=80.0))
    assert stiff["speed_cm_s"] == pytest.approx(float(expect) * 100)
    assert stiff["law"]["k_n_m"] == 80.0


def test_text_output_names_every_figure() -> None:
    res = run("--preset", "sgk")
    assert res.exit_code == 0
    for word in ("speed", "8.29 cm/s", "step size", "rotary walking", "overlap", "slow phase"):
        assert word in res.output


def test_swimming_is_reported() -> None:
    res = run("--theta-s", "1.5", "--theta-0", "-0.5", "--dc", "0.05")
    assert res.exit_code == 0 and "swims" in res.output and "slip thrust" in res.output
    data = as_json("--theta-s", "1.5", "--theta-0", "-0.5", "--dc", "0.05")
    assert data["swimming"] is True and data["rotary_range_rad"] is None
    # a swimming gait advances by drag alone, at the ~1 cm/s the paper measured
    assert data["step_cm"] == 0 and 0.3 <= data["speed_cm_s"] <= 2.0
    assert data["swim_cm_s"] == pytest.approx(data["speed_cm_s"])


@pytest.mark.parametrize(
    "args, allowed",
    [
        (["--theta-s", "2.5", "--theta-0", "0", "--dc", "0.5"], "[0, 2] rad"),
        (["--theta-s", "1", "--theta-0", "-2.01", "--dc", "0.5"], "[-2, 2] rad"),
        (["--theta-s", "1", "--theta-0", "0", "--dc", "1.2"], "(0, 1]"),
        (["--preset", "sgk", "--omega", "0"], "(0, 20] rad/s"),
        (["--theta-s", "nan", "--theta-0", "0", "--dc", "0.5"], "[0, 2] rad"),
        (["--preset", "sgk", "--set", "k_n_m=-3"], "k_n_m must be"),
        (["--preset", "sgk", "--set", "depth=3"], "unknown force-law parameter"),
        (["--theta-s", "1"], "missing --theta-0, --dc"),
        (["--preset", "fast"], "'hgk'"),
        (["--preset", "sgk", "--out", "x.png"], "only used with --landscape"),
        (["--landscape"], "needs --out"),
        (["--landscape", "--preset", "sgk", "--out", "x.png"], "--landscape takes only"),
        (["--landscape", "--out", "x.txt"], "allowed: .png"),
        (["--landscape", "--out", "x"], "allowed: .png"),
        (["--preset", "sgk", "--set", "swim_efficiency=-1"], "swim_efficiency must be"),
        (["--preset", "sgk", "--phi", "0.7"], "[0.55, 0.64]"),
    ],
)
def test_bad_values_exit_2_naming_the_range(args: list[str], allowed: str) -> None:
    res = run(*args)
    assert res.exit_code == 2, res.output
    assert allowed in res.output and "Traceback" not in res.output


def test_landscape_writes_png_and_reports_peak(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "land.png"
    res = run("--landscape", "--dc", "0.5", "--out", str(out), "--json")
    assert res.exit_code == 0, res.output
    peak = json.loads(res.output)["peak"]
    assert abs(peak["theta_s"] - 1.5) < 0.1 and abs(peak["theta_0"] + 0.5) < 0.1
    assert out.read_bytes()[:8] == PNG_MAGIC
    iso = run("--landscape", "--terrain", "iso", "--out", str(tmp_path / "iso.png"))
    assert iso.exit_code == 0 and "theta_0 0.000" in iso.output
    from host_tools.studies import figures

    def not_drawn(*args: object) -> None:
        raise AssertionError("the grid was computed for a file that cannot be written")

    monkeypatch.setattr(figures, "landscape_figure", not_drawn)  # checked before drawing
    bad = run("--landscape", "--out", str(tmp_path / "no" / "dir" / "x.png"))
    assert bad.exit_code == 1 and "cannot write" in bad.output and "no such directory" in bad.output


def test_figures_command_writes_every_figure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from host_tools.studies import figures, figures_adapt

    monkeypatch.setattr(figures, "CLOSED_LOOP_GRID", (5, 9))  # the code path, not the detail
    monkeypatch.setattr(figures_adapt, "SECONDS", 13.5)
    res = CliRunner().invoke(main, ["figures", "--out", str(tmp_path / "figs")])
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == sorted(
        [
            "landscape_aniso.png",
            "landscape_iso.png",
            "speed_vs_duty.png",
            "speed_vs_theta_s.png",
            "body_ideal.png",
            "closed_loop_landscape.png",
            "closed_loop_cuts.png",
            "speed_vs_omega.png",
            "speed_vs_phi.png",
            "adaptation_boundary.png",
        ]
    )
    for n in names:
        assert (tmp_path / "figs" / n).read_bytes()[:8] == PNG_MAGIC


def test_landscape_suffix_is_checked_before_drawing(tmp_path: Path) -> None:
    out = tmp_path / "x.txt"
    res = run("--landscape", "--out", str(out))
    assert res.exit_code == 2 and "Traceback" not in res.output and not out.exists()
    assert run("--landscape", "--out", str(tmp_path / "upper.PNG")).exit_code == 0


def test_preset_with_overrides_is_labelled_custom() -> None:
    plain = as_json("--preset", "sgk")
    assert plain["gait"]["name"] == "sgk" and plain["custom"] is False
    same = as_json("--preset", "sgk", "--dc", "0.45")  # an override equal to the preset
    assert same["gait"]["name"] == "sgk" and same["custom"] is False
    custom = as_json("--preset", "sgk", "--dc", "0.3")
    assert custom["custom"] is True and custom["gait"]["name"] == "sgk (custom)"
    assert custom["gait"]["duty"] == 0.3
    text = run("--preset", "sgk", "--theta-s", "1.3").output
    assert "custom (from SGK)" in text and "SGK {" not in text
    assert "SGK {" in run("--preset", "sgk").output


def test_fluidised_slow_phase_is_reported() -> None:
    gait = ("--theta-s", "1.5", "--theta-0", "-0.5")
    fast = as_json(*gait, "--dc", "0.2")  # slow phase at 9.5 rad/s: mostly fluid
    slow = as_json(*gait, "--dc", "0.3")  # at 6.4 rad/s: mostly solid
    assert fast["omega_s_rad_s"] > fast["omega_fluid_rad_s"] > slow["omega_s_rad_s"]
    assert fast["slow_phase_fluidised"] is True and fast["slow_solid_fraction"] < 0.5
    assert slow["slow_phase_fluidised"] is False and slow["slow_solid_fraction"] > 0.5
    # the solid fraction falls off smoothly: the fluid gait still steps a little, and swims
    assert 0.0 < fast["step_cm"] < slow["step_cm"]
    assert fast["swim_cm_s"] > 0.5 and slow["speed_cm_s"] > 9.0
    # theta_s above which the slow phase is less than half solid, at this d_c and omega
    bound = slow["theta_s_fluid_bound_rad"]
    assert bound == pytest.approx(2 * 3.141592653589793 * 0.3 * slow["omega_fluid_rad_s"] / 8)


def test_paper_switch_labels_and_changes_the_speed() -> None:
    gait = ["model", "--theta-s", "1.5", "--theta-0", "-0.5", "--dc", "0.2"]
    paper = CliRunner().invoke(main, [*gait, "--paper", "--json"])
    project = CliRunner().invoke(main, [*gait, "--json"])
    assert paper.exit_code == project.exit_code == 0, paper.output + project.output
    p, q = json.loads(paper.output), json.loads(project.output)
    assert (p["model"], q["model"]) == ("paper", "project")
    # mostly fluid in the project's model, as published a whole step
    assert 0.0 < q["speed_cm_s"] < p["speed_cm_s"] / 2 and p["speed_cm_s"] > 5.0
    text = CliRunner().invoke(main, [*gait, "--paper"]).output
    assert "model as published" in text
