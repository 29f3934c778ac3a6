"""The robustness map (runtime/studies/robustness.py, softdcs map): verdicts, files, errors, dask."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from configs import PAPER_DIR
from configs.load import load_scenario
from edge.errors import ConfigError
from plant_sim.config import FopdtPlant, SopdtPlant
from runtime.studies import robustness
from runtime.studies.goal import harms
from runtime.studies.robustness import Case, Grid, case_config, run_map
from runtime.studies.study import run_study

SIM_C = PAPER_DIR / "sim_c.yaml"
SMALL = Grid(gain=(0.7, 1.4), tau=(0.8, 1.25), theta=(0,), structural=(0.0,), noise_seeds=1)


@pytest.fixture(scope="module")
def local_rows() -> list[dict]:
    return run_map(load_scenario(SIM_C), PAPER_DIR, SMALL, workers=1)


def test_a_case_is_the_model_scaled() -> None:
    cfg = load_scenario(SIM_C)  # model 2·e^-10s/(60s+1)
    plant = case_config(cfg, Case(0, 1.5, 0.5, -2, 0.0, 1)).plant
    assert isinstance(plant.model, FopdtPlant)
    assert (plant.model.k, plant.model.tau_s, plant.model.theta_s) == (3.0, 30.0, 8.0)
    lagged = case_config(cfg, Case(0, 1.0, 1.0, 0, 0.25, 0)).plant.model
    assert isinstance(lagged, SopdtPlant) and (lagged.tau_s, lagged.tau2_s) == (60.0, 15.0)
    assert case_config(cfg, Case(0, 1.0, 1.0, 0, 0.0, 3)).seed == cfg.seed + 3


def test_verdicts_match_per_case_studies(local_rows: list[dict]) -> None:
    """Each row is what softdcs sim --compare says of that case (the map ran the cases as a batch,
    which equals the per-case runs to rounding: the DMC's dot products are one matrix product)."""
    cfg = load_scenario(SIM_C)
    assert [r["index"] for r in local_rows] == list(range(4))
    for row, case in zip(local_rows, SMALL.cases(), strict=True):
        summary = run_study(case_config(cfg, case), PAPER_DIR, compare=True).summary
        awo, dmc = summary["runs"]["awo"], summary["runs"]["dmc"]
        assert (row["plant_stable_awo"], row["plant_stable_dmc"]) == (awo["stable"], dmc["stable"])
        assert row["a"] == pytest.approx(awo["a"], rel=1e-9) and row["n"] == awo["n"]
        assert row["iae_awo"] == pytest.approx(awo["iae_total"], rel=1e-9)
        assert row["iae_dmc"] == pytest.approx(dmc["iae_total"], rel=1e-9)
        assert row["harms"] == len(harms(summary))
    # Plant gain 0.7 of the model's (faster τ too): a sluggish loop, and AWO speeds it up.
    assert local_rows[0]["verdict"] == "improved" and local_rows[0]["a"] > 1.1


def test_the_batch_and_the_per_case_runs_give_the_same_table(local_rows: list[dict]) -> None:
    per_case = run_map(load_scenario(SIM_C), PAPER_DIR, SMALL, workers=1, batched=False)
    assert len(per_case) == len(local_rows)
    for a, b in zip(local_rows, per_case, strict=True):
        assert a.keys() == b.keys()
        for key, value in b.items():
            if isinstance(value, float):
                assert a[key] == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key
            else:
                assert a[key] == value, key


def test_processes_and_serial_give_the_same_table(local_rows: list[dict]) -> None:
    assert run_map(load_scenario(SIM_C), PAPER_DIR, SMALL, workers=2) == local_rows


def test_dask_gives_the_same_table(local_rows: list[dict]) -> None:
    """A LocalCluster of worker processes on loopback runs the same cases to the same rows."""
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster:
        rows = run_map(load_scenario(SIM_C), PAPER_DIR, SMALL, dask_address=cluster.scheduler_address)
    assert rows == local_rows


def test_counts_cover_every_verdict(local_rows: list[dict]) -> None:
    c = robustness.counts(local_rows)
    assert set(c) == {*robustness.VERDICTS, "total"}
    assert sum(c[v] for v in robustness.VERDICTS) == c["total"] == len(local_rows)


@pytest.mark.parametrize(
    ("flag", "value"),
    [
        ("--gain", "2:1:3"),
        ("--tau", "0:1:3"),
        ("--gain", "a:b:c"),
        ("--theta", "1:2"),
        ("--structural", "1.5"),
    ],
)
def test_a_bad_grid_is_a_clear_error_naming_the_flag(flag: str, value: str, tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "runtime.cli.main", "map", str(SIM_C), flag, value, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 2
    assert f"{flag}: expected" in run.stderr and "Traceback" not in run.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_bad_grid_in_the_config_names_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(SIM_C.read_text() + "map: {gain: '1:0.5:4'}\n")
    with pytest.raises(ConfigError) as err:
        load_scenario(bad)
    assert "map.gain" in str(err.value) and "bad.yaml" in str(err.value)


def test_the_command_writes_the_table_the_counts_and_the_heatmaps(tmp_path: Path) -> None:
    run = subprocess.run(
        [
            sys.executable, "-m", "runtime.cli.main", "map", str(SIM_C), "--gain", "0.7:1.4:2",
            "--tau", "1", "--theta=-2:2:2", "--workers", "1", "--out", str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "4/4 cases" in run.stderr  # the progress bar's last line
    lines = (tmp_path / "cases.csv").read_text().splitlines()
    assert len(lines) == 1 + 4 and lines[0].startswith("index,gain,tau,theta")
    doc = json.loads((tmp_path / "map.json").read_text())
    assert doc["counts"]["total"] == 4 and doc["grid"]["theta"] == [-2, 2]
    assert doc["batched"] is True and doc["qp_cases"] == 0  # sim_c has no limits
    assert {p.name for p in tmp_path.glob("*.png")} == {"map_theta-2_lag0.png", "map_theta+2_lag0.png"}
