"""Tests of the softdcs command, run as a real subprocess: sim, seeds, configuration errors, paper."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from configs import PAPER_SCENARIOS

ROOT = Path(__file__).parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
EXIT_CONFIG = 2


def softdcs(*args: str | Path) -> subprocess.CompletedProcess[str]:
    """Run ``python -m runtime.cli`` from the project root."""
    return subprocess.run(
        [sys.executable, "-m", "runtime.cli", *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def paper_yaml(name: str) -> dict[str, Any]:
    """A paper scenario file as plain data."""
    data: dict[str, Any] = yaml.safe_load((ROOT / "configs" / "paper" / f"{name}.yaml").read_text("utf-8"))
    return data


@pytest.fixture(scope="module")
def sim_c(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], Path]:
    """``softdcs sim configs/paper/sim_c.yaml --compare`` run once."""
    out = tmp_path_factory.mktemp("sim_c")
    return softdcs("sim", "configs/paper/sim_c.yaml", "--compare", "--out", out), out


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], Path]:
    """``softdcs paper`` run once (about 7 s)."""
    out = tmp_path_factory.mktemp("paper")
    return softdcs("paper", "--out", out), out


def summary_of(out: Path) -> dict[str, Any]:
    """The summary.json in ``out``."""
    data: dict[str, Any] = json.loads((out / "summary.json").read_text("utf-8"))
    return data


# -- sim ----------------------------------------------------------------------------------------------------


def test_sim_compare_writes_its_files(sim_c: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """sim --compare exits 0 and writes trend.png (a PNG), trend.csv, trend_dmc.csv and summary.json."""
    proc, out = sim_c
    assert proc.returncode == 0, proc.stderr
    assert (out / "trend.png").read_bytes()[:8] == PNG_SIGNATURE
    for name in ("trend.csv", "trend_dmc.csv"):
        lines = (out / name).read_text("utf-8").splitlines()
        assert lines[0].split(",")[0] == "t_s"
        assert {"sp", "pv", "mv", "a"} <= set(lines[0].split(","))
        scenario = paper_yaml("sim_c")
        rows = round(scenario["duration_s"] / scenario["scan_period_s"])  # one a scan
        assert len(lines) == 1 + rows  # and the header
    assert summary_of(out)["scenario"] == "sim_c"


def _check_run(run: dict[str, Any]) -> None:
    """The RUN contract of runtime/study.py: keys and types."""
    assert isinstance(run["stable"], bool)
    assert isinstance(run["a"], float) and isinstance(run["b"], float)
    assert isinstance(run["n"], int) and not isinstance(run["n"], bool)
    assert isinstance(run["iae_total"], float)
    assert isinstance(run["updates"], list)
    for u in run["updates"]:
        assert set(u) == {"t_s", "a", "b", "n"}
    assert isinstance(run["steps"], list) and run["steps"]
    for s in run["steps"]:
        assert set(s) == {"t_s", "sp", "overshoot_pct", "iae", "settling_time_s"}
        assert all(isinstance(s[k], float) for k in ("t_s", "sp", "overshoot_pct", "iae"))
        assert s["settling_time_s"] is None or isinstance(s["settling_time_s"], float)
    sm = run["suggested_model"]
    assert set(sm) == {"method", "type", "k", "tau_s", "tau2_s", "theta_s", "fit", "transients", "refused"}
    assert set(sm["fit"]) == {"nrmse", "condition"} and isinstance(sm["transients"], int)
    assert all(isinstance(sm[k], float) for k in ("k", "tau_s", "theta_s"))
    assert set(run["slope_ratio_model"]) == {"k", "theta_s"}
    assert all(isinstance(v, float) for v in run["slope_ratio_model"].values())


def test_summary_follows_the_contract(sim_c: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """summary.json has both runs with the documented keys and types; steps follow the schedule."""
    _, out = sim_c
    summary = summary_of(out)
    assert set(summary["runs"]) == {"awo", "dmc"}
    schedule = paper_yaml("sim_c")["setpoints"]
    for run in summary["runs"].values():
        _check_run(run)
        assert [s["t_s"] for s in run["steps"]] == [float(s["t_s"]) for s in schedule]
        assert [s["sp"] for s in run["steps"]] == [float(s["sp"]) for s in schedule]
        assert run["iae_total"] == pytest.approx(sum(s["iae"] for s in run["steps"]))


def test_plain_dmc_run_has_unit_weights(sim_c: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """The plain-DMC run reports a = b = 1, n = 0 and no updates."""
    _, out = sim_c
    dmc = summary_of(out)["runs"]["dmc"]
    assert (dmc["a"], dmc["b"], dmc["n"]) == (1.0, 1.0, 0)
    assert dmc["updates"] == []


def test_sim_c_weight_is_the_gain_ratio(sim_c: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """On sim_c AWO finds a = k̂/k = 2/1.4 (ALGORITHM.md §5), b = 1, n = 0, with at least one update."""
    _, out = sim_c
    awo = summary_of(out)["runs"]["awo"]
    assert awo["a"] == pytest.approx(2.0 / 1.4, abs=1e-3)
    assert (awo["b"], awo["n"]) == (1.0, 0)
    assert awo["updates"]
    assert awo["updates"][-1]["a"] == awo["a"]


def test_sim_c_suggested_model_is_the_plant(sim_c: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """The identified model is sim_c's plant, 1.4·e^-10s/(60s+1), and is printed ready to paste;
    the slope-ratio estimate is k̂/a with the model's own gain k̂ = 2 and θ̂ − n·Ts = 10 s (ALGORITHM.md §4)."""
    proc, out = sim_c
    awo = summary_of(out)["runs"]["awo"]
    sm = awo["suggested_model"]
    assert sm["refused"] == "" and sm["k"] == pytest.approx(1.4, rel=0.01)
    assert sm["tau_s"] == pytest.approx(60.0, rel=0.01) and sm["theta_s"] == pytest.approx(10.0)
    assert "model: {type: fopdt, k: 1.4, tau_s: 60, theta_s: 10}" in proc.stdout
    assert awo["slope_ratio_model"]["k"] == pytest.approx(2.0 / awo["a"], rel=1e-6)
    assert awo["slope_ratio_model"]["theta_s"] == pytest.approx(10.0)


def test_seed_changes_a_noisy_scenario_only(
    tmp_path: Path, sim_c: tuple[subprocess.CompletedProcess[str], Path]
) -> None:
    """--seed: sim_a's noisy trend differs between seeds and repeats for one seed; sim_c's never changes."""
    runs = {}
    for label, seed in (("a5", 5), ("a6", 6), ("a5again", 5)):
        proc = softdcs("sim", "configs/paper/sim_a.yaml", "--seed", seed, "--out", tmp_path / label)
        assert proc.returncode == 0, proc.stderr
        runs[label] = (tmp_path / label / "trend.csv").read_bytes()
    assert runs["a5"] != runs["a6"]
    assert runs["a5"] == runs["a5again"]

    proc = softdcs("sim", "configs/paper/sim_c.yaml", "--seed", 99, "--out", tmp_path / "c99")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "c99" / "trend.csv").read_bytes() == (sim_c[1] / "trend.csv").read_bytes()


# -- configuration errors -------------------------------------------------------------------------------


def _bad_value(d: dict[str, Any]) -> None:
    d["loop"]["dmc"]["p"] = 0


def _typo(d: dict[str, Any]) -> None:
    d["loop"]["dmc"]["horizon"] = 10


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        pytest.param(
            lambda: paper_yaml("sim_c") | {"duration_s": -1}, ["duration_s", "expected"], id="field"
        ),
        pytest.param(lambda: "scenario: x\nseed: @bad\n", [":2:7:", "syntax error"], id="yaml-syntax"),
        pytest.param(None, ["cannot read"], id="missing-file"),
    ],
)
def test_bad_config_exits_2_with_a_message(tmp_path: Path, text: Any, fragments: list[str]) -> None:
    """A bad configuration exits 2, prints the file and the problem on stderr, and no traceback."""
    path = tmp_path / "bad.yaml"
    if text is not None:
        content = text()
        path.write_text(content if isinstance(content, str) else yaml.safe_dump(content), encoding="utf-8")
    proc = softdcs("sim", path, "--out", tmp_path / "out")
    assert proc.returncode == EXIT_CONFIG
    assert "Traceback" not in proc.stderr
    assert str(path) in proc.stderr
    for fragment in fragments:
        assert fragment in proc.stderr
    assert not (tmp_path / "out").exists()


def test_several_config_problems_all_reach_stderr(tmp_path: Path) -> None:
    """Each problem of a bad file gets its own line on stderr."""
    data = paper_yaml("sim_c")
    _bad_value(data)
    _typo(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    proc = softdcs("sim", path)
    assert proc.returncode == EXIT_CONFIG
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith(f"{path}: ")]
    assert len(lines) == 2
    assert any("loop.dmc.p" in ln for ln in lines) and any("loop.dmc.horizon" in ln for ln in lines)


# -- paper ------------------------------------------------------------------------------------------------


def test_paper_table_has_the_five_scenarios(paper: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """softdcs paper exits 0 and paper.md has one table row per paper scenario, in order."""
    proc, out = paper
    assert proc.returncode == 0, proc.stderr
    rows = [ln for ln in (out / "paper.md").read_text("utf-8").splitlines() if ln.startswith("| ")]
    names = [r.strip("|").split("|")[0].strip() for r in rows[2:]]  # after header and rule
    assert names == list(PAPER_SCENARIOS)


def test_paper_writes_a_trend_png_per_scenario(paper: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """softdcs paper writes each scenario's trend.png and summary.json."""
    _, out = paper
    for name in PAPER_SCENARIOS:
        assert (out / name / "trend.png").read_bytes()[:8] == PNG_SIGNATURE
        assert summary_of(out / name)["scenario"] == name


def test_paper_reports_sim_a_plain_dmc_unstable(paper: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """As ALGORITHM.md §5 says, plain DMC is unstable on sim_a and AWO-DMC is stable."""
    _, out = paper
    runs = summary_of(out / "sim_a")["runs"]
    assert runs["dmc"]["stable"] is False
    assert runs["awo"]["stable"] is True
