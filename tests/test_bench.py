"""cfflock bench: executor independence, aggregation against hand-made rows, CLI exit codes."""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor

import pytest

from cfflock.lab import bench, bench_report
from cfflock.lab.bench import SHORT_TIMELINE, Plan, comparable, run_plan
from cfflock.lab.bench_report import aggregate, markdown_table

TINY = Plan(obstacles=[3], drones=[4], llcs=["A"], controllers=["spc", "pfc"], seeds=[1],
            overrides={"timeline": SHORT_TIMELINE})


def _run_sorted(executor) -> list[dict]:
    return sorted(run_plan(TINY.specs(), executor), key=TINY.sort_key())


@pytest.fixture(scope="module")
def pool_rows() -> list[dict]:
    with ProcessPoolExecutor(max_workers=2) as ex:
        return _run_sorted(ex)


def test_pool_rows_complete_and_keyed(pool_rows: list[dict]) -> None:
    assert [(r["controller"], r["seed"]) for r in pool_rows] == [("spc", 1), ("pfc", 1)]
    for r in pool_rows:
        assert r["outcome"] == "completed", r["reason"]
        assert r["window"] == [8.0, 16.0]
        assert r["min_dist_min"] > 0 and r["min_clear_obj"] > 0 and r["max_comp_max"] > 0
        assert {"viol_dist_thr", "viol_comp_thr", "viol_clear_thr", "wall_time_s", "realtime_factor"} <= set(r)


def test_in_process_equals_pool(pool_rows: list[dict]) -> None:
    """A run is a pure function of its key: the parent process gets the same numbers as a worker."""
    assert comparable([bench.run_one(s) for s in TINY.specs()]) == comparable(pool_rows)


@pytest.mark.slow
def test_dask_executor_equals_pool(pool_rows: list[dict]) -> None:
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        ex = client.get_executor()
        rows = _run_sorted(ex)
    assert comparable(rows) == comparable(pool_rows)


def _row(ctrl: str, seed: int, dmin: float, cmax: float, clr: float | None, **kw) -> dict:
    r = {"variant": "default", "obstacles": 3, "drones": 9, "llc": "B", "controller": ctrl, "seed": seed,
         "outcome": "completed", "min_dist_min": dmin, "max_comp_max": cmax, "min_clear_obj": clr,
         "viol_dist_thr": int(dmin < 0.2) * 7, "viol_comp_thr": int(cmax > 4.0) * 3,
         "viol_clear_thr": int(clr is not None and clr < 0.28) * 2, "dist_thr": 0.2, "comp_thr": 4.0,
         "clear_thr": 0.28}
    r.update(kw)
    return r


def test_aggregate_hand_made_rows() -> None:
    rows = [_row("spc", 0, 0.30, 1.0, 0.40), _row("spc", 1, 0.25, 1.5, 0.35), _row("spc", 2, 0.19, 1.2, 0.30),
            _row("pfc", 0, 0.10, 4.5, 0.20, outcome="aborted"), _row("pfc", 1, 0.15, 3.0, 0.29)]
    aggs = {a["controller"]: a for a in aggregate(rows)}
    s, p = aggs["spc"], aggs["pfc"]
    assert s["runs"] == 3 and s["seeds"] == [0, 1, 2]
    assert s["min_dist_min_median"] == 0.25 and s["min_dist_min_worst"] == 0.19
    assert s["max_comp_max_median"] == 1.2 and s["max_comp_max_worst"] == 1.5
    assert s["min_clear_obj_median"] == 0.35 and s["min_clear_obj_worst"] == 0.30
    assert (s["viol_runs_dist_thr"], s["viol_runs_comp_thr"], s["viol_runs_clear_thr"]) == (1, 0, 0)
    assert p["min_dist_min_median"] == pytest.approx(0.125) and p["max_comp_max_worst"] == 4.5
    assert (p["viol_runs_dist_thr"], p["viol_runs_comp_thr"], p["viol_runs_clear_thr"]) == (2, 1, 1)
    assert p["aborted"] == 1 and p["errors"] == 0
    md = markdown_table(list(aggs.values()))
    assert "**0.190 ✗**" in md and "**4.500 ✗**" in md and "| 0.250 |" in md


def test_aggregate_without_obstacles_has_no_clearance() -> None:
    (a,) = aggregate([_row("spc", 0, 0.3, 1.0, None, obstacles=0), _row("spc", 1, 0.3, 1.0, None, obstacles=0)])
    assert a["min_clear_obj_median"] is None and a["viol_runs_clear_thr"] == 0
    assert "| — |" in markdown_table([a])


def test_plan_order_and_sweep_overrides() -> None:
    plan = Plan(obstacles=[0], drones=[4], llcs=["A"], controllers=["spc"], seeds=[0], variants=bench.SWEEPS["rate"],
                overrides={"controller.params.eps": 0.05})
    specs = plan.specs()
    assert [s.variant for s in specs] == ["rate=10Hz", "rate=20Hz", "rate=50Hz", "rate=100Hz"]
    assert specs[0].override_dict() == {"controller.params.eps": 0.05, "controller.rate_hz": 10,
                                        "radio.log_rate_hz": 10}
    m = specs[3].load()
    assert m.rate_hz == 100 and m.params.eps == 0.05
    lit = Plan(obstacles=[3], drones=[9], llcs=["B"], controllers=["spc"], seeds=[0],
               variants=bench.SWEEPS["variant"]).specs()[1].load()
    assert (lit.params.include_current, lit.params.deadband, lit.params.dyn_n_from) == (False, False, "own")
    assert lit.params.n_star == 3  # the LLC preset still applies under the variant's flags


def test_cli_bad_set_exits_2_with_one_line(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    from cfflock.cli import main

    for bad in (["--set", "controller.rate_hz"], ["--set", "controller.params.epsilon=0.1"],
                ["--set", "controller.rate_hz=-5"], ["--drones", "7"], ["--seeds", "2", "--seed-list", "1"],
                ["--llc-model", "zeta=0.3"], ["--llc-model", "zeta_xy=low"]):
        assert main(["bench", "--quick", "--out", str(tmp_path / "x"), *bad]) == 2, bad
        err = capsys.readouterr().err
        assert err.startswith("cfflock: error:") and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x").exists()


def test_cli_writes_outputs(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    from cfflock.cli import main

    out = tmp_path / "b"
    code = main(["bench", "--obstacles", "0", "--drones", "4", "--llc", "A", "--controller", "spc", "--seeds", "1",
                 "--short", "--jobs", "1", "--out", str(out)])
    assert code == 0
    rows = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["seed"] == 0 and rows[0]["outcome"] == "completed"
    assert (out / "aggregate.csv").read_text().startswith("variant,obstacles,drones")
    assert "| 0 | 4 | A | spc | 1 |" in (out / "aggregate.md").read_text()
    assert (out / "metrics.png").stat().st_size > 10_000
    assert json.loads((out / "meta.json").read_text())["runs"] == 1


def test_claims_on_hand_made_rows() -> None:
    rows = []
    for llc, pfc_d in (("A", 0.25), ("B", 0.12)):
        for seed in range(3):
            rows.append(_row("spc", seed, 0.30, 1.0, 0.35, llc=llc))
            rows.append(_row("pfc", seed, pfc_d if seed else 0.18, 2.0, 0.26, llc=llc))
    claims = {c["claim"]: c for c in bench_report.check_claims(aggregate(rows))}
    assert all(claims[n]["holds"] for n in (1, 2, 3, 4)), claims
    assert "PFC with LLC B worse" in claims[2]["evidence"]
    rows.append(_row("spc", 3, 0.10, 4.2, 0.20, llc="A"))
    rows.append(_row("spc", 4, 0.10, 4.2, 0.20, llc="A"))
    rows.append(_row("spc", 5, 0.10, 4.2, 0.20, llc="A"))
    rows.append(_row("spc", 6, 0.10, 4.2, 0.20, llc="A"))
    claims = {c["claim"]: c for c in bench_report.check_claims(aggregate(rows))}
    assert claims[1]["holds"] is True  # one bad scenario of two is allowed
    assert claims[3]["holds"] is False and claims[4]["holds"] is False
    assert "| **no** |" in bench_report.claims_markdown(aggregate(rows))
    # a grid without LLC B (the quick grid) cannot test claim 2: "not tested", never "no"
    only_a = [r for r in rows if r["llc"] == "A"]
    claims = {c["claim"]: c for c in bench_report.check_claims(aggregate(only_a))}
    assert claims[2]["holds"] is None and "needs SPC and PFC runs with both LLC A and B" in claims[2]["evidence"]
    assert "| not tested |" in bench_report.claims_markdown(aggregate(only_a))


def test_llc_model_changes_the_run_and_leaves_the_table_alone() -> None:
    from cfflock.sim.llc import LLC_MODELS

    before = LLC_MODELS["A"]
    spec = TINY.specs()[0]
    slow = bench.run_one(bench.RunSpec(**{**spec.__dict__, "llc_model": (("wn_xy", 1.0),)}))
    assert LLC_MODELS["A"] is before
    assert slow["llc_model"] == {"wn_xy": 1.0} and slow["outcome"] == "completed"
    assert slow["max_comp_max"] != bench.run_one(spec)["max_comp_max"]


def test_any_controllers_sort_compare_and_plot(tmp_path) -> None:
    """Four controllers (and a module:Name) through the plan order, the comparison table and the figure."""
    from cfflock.lab.bench_plot import plot_metrics

    ctls = ["olfati", "spc", "mymod:Ctl", "reynolds"]
    plan = Plan(obstacles=[3], drones=[9], llcs=["B"], controllers=ctls, seeds=[0, 1])
    rows = []
    for c, d in (("spc", 0.30), ("reynolds", 0.35), ("olfati", 0.15), ("mymod:Ctl", 0.25)):
        rows += [_row(c, s, d, 1.0 + s, 0.30 if c != "olfati" else 0.20) for s in (1, 0)]
    rows = sorted(rows, key=plan.sort_key())
    assert [(r["controller"], r["seed"]) for r in rows][::2] == [(c, 0) for c in ctls]
    md = bench_report.compare_markdown(aggregate(rows))
    lines = {ln.split(" | ")[0][2:]: ln for ln in md.splitlines() if ln.startswith("| ") and " | 2 | " in ln}
    assert set(lines) == set(ctls)
    assert "| 1/1 / 0/1 / 1/1 |" in lines["olfati"] and "**0.150 ✗**" in lines["olfati"]  # dist and clear past
    assert lines["reynolds"].endswith("| 1/1 / 0/1 / 0/1 |")  # beats SPC on dist_min only (comp, clear equal)
    assert lines["spc"].endswith("| — / — / — |")
    assert "| 3 | B | 2 / 2 (2) | 0 / 0 (2) | 0 / 0 (2) | 0 / 0 (2) |" in md  # plan order: olfati first
    plot_metrics(aggregate(rows), tmp_path / "m.png")
    assert (tmp_path / "m.png").stat().st_size > 10_000


def test_cli_controllers_option(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    from cfflock.cli import build_parser, main

    p = build_parser()
    assert p.parse_args(["bench", "--controllers", "all"]).controller == ["spc", "pfc", "reynolds", "olfati"]
    assert p.parse_args(["bench", "--controller", "SPC,reynolds"]).controller == ["spc", "reynolds"]
    for bad in ("spc,mpc", "spc,spc", ","):
        assert main(["bench", "--quick", "--out", str(tmp_path / "x"), "--controllers", bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("cfflock: error:") and len(err.strip().splitlines()) == 1, err
