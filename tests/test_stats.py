"""Paired statistics, stop reasons a recorded run ends with, and the authors' final move."""

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from mts_eval.cli import main
from mts_eval.errors import MtsError
from mts_eval.report.runs import eps_never_fired
from mts_eval.report.stats import mean_ci, median_ci, pairs
from mts_eval.report.tables import paper_table, single_view_table, to_markdown


def _trials(d_mts, d_naive, censored=()):
    rows = []
    for k, (a, b) in enumerate(zip(d_mts, d_naive, strict=True)):
        for method, v in (("3dmts", a), ("naive", b)):
            rows.append(
                {
                    "trial": f"t{k:04d}-{method}",
                    "method": method,
                    "delta_area_pct": v,
                    "f_N": v / 100,
                    "censored": (k, method) in censored,
                    "theta": 0.0,
                }
            )
    return pd.DataFrame(rows)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=2, max_size=30), st.floats(-20, 20))
def test_interval_holds_the_mean_and_shifts_with_the_data(x, c):
    mean, lo, hi = mean_ci(x)
    assert lo - 1e-9 <= mean <= hi + 1e-9
    m2, lo2, hi2 = mean_ci(np.asarray(x) + c)
    assert (m2, lo2, hi2) == pytest.approx((mean + c, lo + c, hi + c), abs=1e-6)


def test_the_mean_interval_covers_as_often_as_it_says_with_few_pairs():
    """2000 samples of 5 normal values: the Student-t interval holds the true mean in
    95 % of them. The percentile bootstrap it replaced held it in about 85 % (75 % at
    n = 3), so a table of a few real-robot pairs claimed more than it knew; a normal
    (z) interval would give about 88 %."""
    rng = np.random.default_rng(7)
    x = rng.normal(2.0, 5.0, (2000, 5))
    hits = [lo <= 2.0 <= hi for lo, hi in (mean_ci(row)[1:] for row in x)]
    assert 0.94 <= np.mean(hits) <= 0.96
    m, lo, hi = mean_ci([15.0, 20.0])  # t(1) = 12.71: two pairs know little
    assert m == 17.5 and hi - lo == pytest.approx(2 * 12.7062 * 2.5, rel=1e-4)


def test_the_median_interval_is_two_order_statistics():
    """[x_(k), x_(n+1-k)], k the largest with P(Binomial(n, 1/2) < k) <= 2.5 %: for n = 10
    k = 2 (P(B <= 1) = 11/1024), covering 97.9 %; below 6 values no interval reaches 95 %."""
    x = np.arange(10, 0, -1, dtype=float)
    assert median_ci(x) == (5.5, 2.0, 9.0)
    m, lo, hi = median_ci(x[:5])
    assert m == 8.0 and np.isnan(lo) and np.isnan(hi)
    rng = np.random.default_rng(3)
    samples = rng.exponential(1.0, (2000, 10))
    hits = [lo <= np.log(2) <= hi for lo, hi in (median_ci(row)[1:] for row in samples)]
    assert np.mean(hits) >= 0.96  # exact coverage 1 - 22/1024 = 0.979


def test_pairs_are_scenes_and_censoring_drops_both_sides():
    t = _trials([30.0, 20.0, 10.0], [10.0, 5.0, 0.0], censored={(2, "naive")})
    paired = pairs(t, "delta_area_pct")
    assert sorted(paired.diffs.tolist()) == [15.0, 20.0] and paired.dropped == 1
    table = paper_table(t, "theta")
    row = table.iloc[0]
    assert (row["pairs"], row["dropped_pairs"]) == (2, 1)
    assert row["paired_delta_area_pct"] == pytest.approx(17.5)
    lo, hi = row["paired_delta_area_pct_lo"], row["paired_delta_area_pct_hi"]
    assert (lo, hi) == pytest.approx(mean_ci([15.0, 20.0])[1:])


def test_the_table_marks_the_higher_mean_of_each_metric_and_no_tie():
    """Per row and metric the method with the higher mean is bold: here naive's f_N and
    3DMTS's dA; a tie as printed marks neither."""
    t = _trials([30.0, 20.0], [10.0, 5.0]).assign(f_N=[0.1, 0.3, 0.1, 0.3])
    row = to_markdown(paper_table(t, "theta"), "theta").splitlines()[2]
    assert row.startswith("| 0 | **0.300** | 7.5 | 0.100 | **25.0** |"), row
    tied = _trials([10.0], [10.0])
    assert "**" not in to_markdown(paper_table(tied, "theta"), "theta").splitlines()[2]


def test_a_scene_run_by_one_method_only_is_counted_unpaired():
    """A naive trial that failed to read leaves its 3DMTS partner in the 3DMTS mean and in
    no pair: the table counts it as unpaired instead of saying nothing."""
    t = _trials([30.0, 20.0, 10.0], [10.0, 5.0, 0.0])
    t = t[t["trial"] != "t0002-naive"].reset_index(drop=True)
    assert pairs(t, "f_N").unpaired == 1 and pairs(_trials([1.0], [0.0]), "f_N").unpaired == 0
    row = paper_table(t, "theta").iloc[0]
    assert (row["pairs"], row["dropped_pairs"], row["unpaired"]) == (2, 0, 1)
    assert "2 (0 dropped, 1 unpaired)" in to_markdown(paper_table(t, "theta"), "theta")
    assert "(0 dropped)" in to_markdown(paper_table(_trials([1.0], [0.0]), "theta"), "theta")


def test_repeated_trials_of_a_scene_are_averaged_and_counted():
    """Two 3DMTS runs of one scene: before, the pair silently used the first only."""
    t = _trials([30.0, 20.0], [10.0, 5.0])
    again = t.iloc[[0]].assign(trial="t0000-3dmts", delta_area_pct=50.0)
    t = pd.concat([t, again], ignore_index=True)
    paired = pairs(t, "delta_area_pct")
    assert sorted(paired.diffs.tolist()) == [15.0, 30.0]  # (30 + 50) / 2 - 10
    assert (paired.dropped, paired.unpaired, paired.repeated) == (0, 0, 1)
    assert "2 (0 dropped, 1 repeated, averaged)" in to_markdown(paper_table(t, "theta"), "theta")
    # the repeat that is censored does not count; the scene still pairs on the other run
    t.loc[len(t) - 1, "censored"] = True
    assert sorted(pairs(t, "delta_area_pct").diffs.tolist()) == [15.0, 20.0]


def test_the_single_view_table_leaves_censored_trials_out_of_its_mean():
    """Single-view dA 30 and 10 on two scenes, the second censored: its mean is 30, its
    n 1 (1 censored), and its pairs with 3DMTS (dA 20, 5) are one."""
    t = _trials([20.0, 5.0], [0.0, 0.0])
    sv = t[t["method"] == "3dmts"].assign(
        method="single-view",
        trial=["t0000-single-view", "t0001-single-view"],
        delta_area_pct=[30.0, 10.0],
        censored=[False, True],
    )
    row = single_view_table(pd.concat([t, sv], ignore_index=True), "theta").iloc[0]
    assert row["single_view_n"] == "1 (1)" and row["single_view_delta_area_pct"] == 30.0
    assert row["3dmts_delta_area_pct"] == 12.5
    assert row["vs_3dmts"] == "+10.0 no interval 1 (1 dropped)"


def test_the_method_details_leave_censored_trials_out_of_their_means():
    """p_N, steps and path length are means over the scored trials; the stop reasons
    count every trial."""
    from mts_eval.report.tables import method_details

    t = _trials([20.0, 5.0], [0.0, 0.0], censored={(1, "3dmts")}).assign(
        p_N=[0.3, 0.1, 0.9, 0.2], steps=[10, 1, 125, 1], path_length=[0.1, 0.2, 0.9, 0.2],
        stop_reason=["gradient", "moved", "censored", "moved"],
    )  # fmt: skip
    mts = method_details(t, "theta").set_index("method").loc["3dmts"]
    assert (mts["n"], mts["p_N"], mts["steps"], mts["path_length_m"]) == (1, 0.3, 10, 0.1)
    assert mts["stop_reasons"] == "censored 1, gradient 1"


def test_a_condition_is_numbers_only_where_every_value_is_one():
    from mts_eval.report.tables import condition_values

    assert condition_values(pd.Series([0.06, "0.06", None])).tolist()[:2] == [0.06, 0.06]
    mixed = condition_values(pd.Series([45, "leafy", None])).tolist()
    assert mixed[:2] == ["45", "leafy"] and pd.isna(mixed[2])


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_metric_that_is_not_finite_drops_its_pair_and_says_so(value):
    t = _trials([30.0, 20.0], [10.0, 5.0])
    t.loc[t["trial"] == "t0001-naive", "delta_area_pct"] = value
    paired = pairs(t, "delta_area_pct")
    assert paired.diffs.tolist() == [20.0] and paired.dropped == 1


def test_only_a_paired_scene_run_twice_counts_as_repeated():
    """A scene one method ran twice and the other never is unpaired, not repeated: the
    pairs cell counts repeats among the pairs it averages."""
    t = _trials([30.0, 20.0], [10.0, 5.0])
    t = pd.concat([t, t.iloc[[2]]], ignore_index=True)  # scene 1's 3DMTS run twice
    t = t[t["trial"] != "t0001-naive"]
    paired = pairs(t, "delta_area_pct")
    assert (len(paired.diffs), paired.dropped, paired.unpaired, paired.repeated) == (1, 0, 1, 0)


def test_eps_warning_only_when_the_rule_never_fired():
    t = pd.DataFrame(
        {
            "trial": ["a", "b", "a"],  # a sweep: trial a at two settings counts once
            "method": ["3dmts", "naive", "3dmts"],
            "stop_reason": ["p_max", "recorded end", "p_max"],
        }
    )
    assert "stopped none of 1 3DMTS trial(s) (their 2 runs at the settings ended: p_max 2)" in (
        eps_never_fired(t)
    )
    steps = pd.DataFrame({"method": ["3dmts", "3dmts", "naive"], "grad_norm": [1.0, 3.0, 90.0]})
    assert eps_never_fired(t, steps).endswith(
        "; median |grad f| 2: eps may be far below the gradient scale"
    )
    t.loc[2, "stop_reason"] = "k_max"  # any stop but the eps rule's
    said = eps_never_fired(t)
    assert "stopped none of 1 3DMTS trial(s)" in said and "k_max 1" in said and "p_max 1" in said
    t.loc[2, "stop_reason"] = "gradient"
    assert eps_never_fired(t) is None


def test_other_weights_are_said_only_against_recorded_ones():
    """f scored with weights other than the trial's recorded condition is one line; a
    trial that recorded no weights has none to differ from."""
    from mts_eval.report.runs import reweighted_lines

    t = pd.DataFrame(
        {
            "trial": ["a", "b", "c"],
            "w1": [1.0, 0.8, float("nan")],
            "w2": [0.0, 0.2, float("nan")],
            "f_w1": [0.8, 0.8, 0.8],
            "f_w2": [0.2, 0.2, 0.2],
        }
    )
    (line,) = reweighted_lines(t)
    assert line.startswith("1 trial(s) scored f with w1, w2 = 0.8, 0.2, not their recorded")
    assert reweighted_lines(t.iloc[1:]) == []
    # one weight as recorded, the other not, is other weights too
    one = t.iloc[[0]].assign(f_w1=1.0, f_w2=0.5)
    (line,) = reweighted_lines(one)
    assert line.startswith("1 trial(s) scored f with w1, w2 = 1, 0.5, not their recorded")


def test_a_sweeps_rows_are_not_said_to_use_other_weights():
    """A sweep's rows (a trial at each setting) use other weights than recorded by
    design: replay's lines on other weights and blind starts are not the sweep's."""
    from mts_eval.report.runs import replay_warnings

    rows = pd.DataFrame(
        {
            "trial": ["a", "a"],
            "method": ["3dmts", "3dmts"],
            "stop_reason": ["gradient", "gradient"],
            "w1": [1.0, 1.0],
            "w2": [0.0, 0.0],
            "f_w1": [1.0, 0.5],
            "f_w2": [0.0, 0.5],
            "p_0": [0.0, 0.0],
        }
    )
    assert replay_warnings(rows) == []
    # a count of the trial's recording, or a value it assumed, is said once, not once per
    # setting
    (line,) = replay_warnings(rows.assign(dropped_captures=2))
    assert line.startswith("a: 2 capture(s) dropped by the synchroniser")
    (line,) = replay_warnings(rows.assign(assumed="method 3dmts"))
    assert line.startswith("1 trial(s): assumed method 3dmts")
    one = replay_warnings(rows.iloc[[1]])  # replayed once with other weights: said
    assert [w.split(" (")[0][:30] for w in one] == [
        "1 trial(s) scored f with w1, w",
        "1 trial(s) show no target in t",
    ]


def test_each_set_of_assumed_values_and_each_offset_error_is_said():
    """Every distinct set of assumed values is its own line with its count, and a camera
    offset error is said from just above the tolerance (1 mm)."""
    from mts_eval.geometry import OFFSET_TOLERANCE_MM
    from mts_eval.report.runs import assumed_lines, offset_lines

    t = pd.DataFrame({"trial": ["a", "b", "c", "d"], "assumed": ["x 1", "y 2", "x 1", None]})
    assert assumed_lines(t) == [
        "2 trial(s): assumed x 1 (recorded nowhere; set them in the manifest, the recording "
        "or by option)",
        "1 trial(s): assumed y 2 (recorded nowhere; set them in the manifest, the recording "
        "or by option)",
    ]
    near = OFFSET_TOLERANCE_MM * 1.5
    t = pd.DataFrame(
        {"trial": ["a", "b", "c"], "array": ["g", "g", "h"], "offset_error_mm": [near, 0.2, 0.9]}
    )
    assert offset_lines(t) == [
        "1 trial(s): the recordings' tf puts the cameras up to 1.5 mm from the offsets of "
        "array g, which the gradient uses (offset_error_mm)"
    ]


@pytest.mark.slow
def test_authors_loop_replays_to_its_own_stops(tmp_path):
    """The authors-vrep grid's runs (final move, half centring, unclipped noise) replay,
    from their logged values, to exactly the simulator's summary; runs that ended out of
    reach are scored, not censored."""
    sim, rep = tmp_path / "sim", tmp_path / "rep"
    runner = CliRunner()
    res = runner.invoke(
        main,
        [
            "simulate",
            str(sim),
            "--grid",
            "authors-vrep",
            "--trials",
            "3",
            "--seed",
            "2",
            "--jobs",
            "2",
        ],
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["replay", str(sim), "--segmenter", "logged", "--out", str(rep)])
    assert res.exit_code == 0, res.output
    got = pd.read_csv(rep / "trials.csv").set_index("trial")
    want = pd.read_csv(sim / "summary.csv").set_index("trial")
    for trial, w in want.iterrows():
        g = got.loc[trial]
        assert g["steps"] == w["steps"] and g["delta_area_pct"] == pytest.approx(
            w["delta_area_pct"]
        )
        if w["method"] == "3dmts":
            assert g["stop_reason"] == w["stop_reason"]
    assert not got["censored"].any()


def test_calibration_pairs_each_scene_across_sigma(tmp_path):
    """One scene of the authors-vrep grid at both sigmas, both methods: the sigma effect is
    the paired difference of the two runs' dA, and the stop shares cover the runs."""
    out = tmp_path / "cal"
    res = CliRunner().invoke(
        main, ["calibrate", str(out), "--scenes", "1", "--option", "authors", "--jobs", "2"]
    )
    assert res.exit_code == 0, res.output
    runs = pd.read_csv(out / "runs.csv")
    table = pd.read_csv(out / "calibration.csv").set_index("option")
    mts = runs[runs["method"] == "3dmts"].set_index("sigma")
    assert len(runs) == 4 and sorted(mts.index) == [0.001, 0.01]
    # the pair is one scene with one seed: its noise draws are common to both sigmas
    from mts_eval.sim.calibrate import calibration_specs
    from mts_eval.sim.run import load_grid

    specs = calibration_specs(load_grid("authors-vrep"), 3, 0)
    assert [s.sigma for s in specs[:2]] == [0.001, 0.01] and specs[0].seed == specs[1].seed
    assert len({s.seed for s in specs}) == 3 and specs[0].condition()["scene"] == 0
    row = table.loc["authors"]
    effect = mts.loc[0.001, "delta_area_pct"] - mts.loc[0.01, "delta_area_pct"]
    assert row["sigma_effect"] == pytest.approx(effect)
    assert row["scenes"] == 1
    shares = [row[c] for c in table.columns if c.startswith("stop_")]
    assert sum(shares) == pytest.approx(1.0)
    res = CliRunner().invoke(main, ["calibrate", str(out), "--scenes", "1", "--option", "x"])
    assert res.exit_code == 2 and "exists" in res.output


def test_the_calibration_table_is_of_each_options_own_runs():
    """Per option, the 3DMTS means are over its 3DMTS runs only (p_N 0.3 and 0.5, not the
    naive runs' 0.1), and the sigma effect pairs each scene's two runs."""
    from mts_eval.sim.calibrate import calibration_table

    runs = pd.DataFrame(
        {
            "option": ["authors"] * 4 + ["eps-5"] * 4,
            "method": ["3dmts", "3dmts", "naive", "naive"] * 2,
            "scene": [0, 1, 0, 1] * 2,
            "sigma": [0.001, 0.01] * 4,
            "delta_area_pct": [30.0, 20.0, 5.0, 5.0, 10.0, 16.0, 0.0, 0.0],
            "p_N": [0.3, 0.5, 0.1, 0.1, 0.2, 0.2, 0.0, 0.0],
            "steps": [10, 20, 1, 1, 5, 5, 1, 1],
            "stop_reason": ["gradient", "p_max", "moved", "moved"] * 2,
        }
    )
    table = calibration_table(runs).set_index("option")
    assert table.loc["authors", "3dmts_p_N"] == 0.4 and table.loc["authors", "3dmts_steps"] == 15
    assert table.loc["authors", "sigma_effect"] == 10.0 and table.loc["eps-5", "sigma_effect"] == -6
    assert table.loc["eps-5", "naive_dA"] == 0 and table.loc["authors", "stop_p_max"] == 0.5


def test_each_calibration_option_changes_what_it_names(monkeypatch):
    """Each option's runs are of the authors-vrep grid with its own overrides."""
    from mts_eval.sim import calibrate

    seen = []

    def record(fn, tasks, *args, **kw):
        seen.extend(tasks)
        return [{} for _ in tasks]

    monkeypatch.setattr(calibrate, "parallel_map", record)
    calibrate.run_calibration(1, 0, 1, ["authors", "eps-5", "no-final-move", "hsv-threshold"])
    by = {}
    for spec, method, segmenter in seen:
        by.setdefault((spec.eps, spec.loop["final_move"], segmenter), set()).add(method)
    assert set(by) == {
        (1.5, True, "ground-truth"),
        (5.0, True, "ground-truth"),
        (1.5, False, "ground-truth"),
        (1.5, True, "hsv-threshold"),
    }


def test_a_calibration_whose_worker_is_killed_says_so_and_gives_the_same_runs(
    tmp_path, monkeypatch
):
    """A worker killed from outside (the out-of-memory killer, say): its runs are done
    again, the same, and a warning line says so."""
    import os
    import signal

    from mts_eval.sim import calibrate

    real, marker = calibrate.simulate_trial, tmp_path / "killed"

    def killed_once(spec, method, *args):
        if method == "naive" and not marker.exists():
            marker.write_text("")
            os.kill(os.getpid(), signal.SIGKILL)
        return real(spec, method, *args)

    args = ["calibrate", "--scenes", "1", "--option", "authors", "--jobs", "2"]
    assert CliRunner().invoke(main, [args[0], str(tmp_path / "a"), *args[1:]]).exit_code == 0
    monkeypatch.setattr(calibrate, "simulate_trial", killed_once)
    res = CliRunner().invoke(main, [args[0], str(tmp_path / "b"), *args[1:]])
    assert res.exit_code == 0, res.output
    assert marker.exists() and "warning: a worker process died with " in res.output
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "a" / "runs.csv"), pd.read_csv(tmp_path / "b" / "runs.csv")
    )


def test_a_trial_without_the_condition_is_a_row_not_dropped():
    t = _trials([30.0, 20.0], [10.0, 5.0])
    t.loc[t["trial"].str.startswith("t0001"), "theta"] = np.nan
    table = paper_table(t, "theta")
    assert len(table) == 2 and table["3dmts_n"].sum() == 2


def test_one_value_has_no_interval():
    """One value has no interval (a paired cell of one pair, a sweep setting that scores
    one trial): not the width of zero that resampling it gave."""
    for ci in (mean_ci, median_ci):
        mean, lo, hi = ci([3.5])
        assert mean == 3.5 and np.isnan(lo) and np.isnan(hi)


def test_a_setting_that_scores_few_trials_ranks_after_those_that_score_most():
    """Setting a stops one 3DMTS trial of four within the recording (three censored) at
    dA 50; setting b stops all four at dA 30. a's mean comes from one trial and ranked
    first; it now ranks after b, flagged few_scored."""
    from mts_eval.sweep import SweepGrid, summarise

    rows = []
    for w1, values, censored in ((1.0, [50, 0, 0, 0], (1, 2, 3)), (0.8, [30] * 4, ())):
        t = _trials(values, [0] * 4, {(k, "3dmts") for k in censored})
        rows.append(t.assign(w1=w1, w2=round(1 - w1, 12), segmenter="s", geometry="g"))
    summary = summarise(pd.concat(rows), SweepGrid((), {"w1": [1.0, 0.8]}))
    assert list(summary["w1"]) == [0.8, 1.0] and list(summary["few_scored"]) == [False, True]
    assert summary.loc[1, "3dmts_delta_area_pct"] == 50 and summary.loc[1, "3dmts_n"] == 1


def test_a_sweep_compares_each_setting_with_the_best_on_the_same_trials():
    """Six scenes at three eps: 1.5 the best, 1.0 five points worse on every trial (its
    paired difference's interval excludes 0: no tie, vs_best -5), 2.0 as good up to
    noise (a tie). The ranking statistic's interval is over the scored trials only, and a
    setting that scores a single trial is few_scored even where it has no other."""
    from mts_eval.sweep import SweepGrid, inert_parameters, summarise

    base = [30.0, 12.0, 25.0, 40.0, 18.0, 33.0]
    noise = [0.3, -0.2, 0.1, -0.3, 0.2, -0.1]
    rows = []
    for eps, values in (
        (1.5, base),
        (1.0, [v - 5 for v in base]),
        (2.0, [v + e for v, e in zip(base, noise, strict=True)]),
    ):
        t = _trials(values, [0.0] * 6, censored={(5, "3dmts")} if eps == 2.0 else ())
        rows.append(t.assign(eps=eps, segmenter="s", geometry="g"))
    rows = pd.concat(rows, ignore_index=True)
    grid = SweepGrid((), {"eps": [1.0, 1.5, 2.0]})
    summary = summarise(rows, grid).set_index("eps")
    assert list(summary.index) == [1.5, 2.0, 1.0]
    assert summary.loc[1.0, "vs_best"] == pytest.approx(-5.0) and summary.loc[1.0, "vs_best_n"] == 6
    assert list(summary["tie_with_best"]) == [False, True, False]
    scored = [v + e for v, e in zip(base[:5], noise[:5], strict=True)]  # the sixth censored
    _, lo, hi = mean_ci(scored)
    assert (
        summary.loc[2.0, "3dmts_delta_area_pct_lo"],
        summary.loc[2.0, "3dmts_delta_area_pct_hi"],
    ) == pytest.approx((lo, hi))
    assert summary.loc[2.0, "vs_best_n"] == 5
    one = summarise(rows[rows["trial"].str.startswith("t0000")], grid)
    assert one["few_scored"].all()  # one trial per setting: never enough to rank on
    # eps changes no dA here but which trials are censored: it is not inert
    same = pd.concat([rows[rows["eps"] == 1.5].assign(eps=e) for e in (1.5, 2.0)])
    same.loc[(same["eps"] == 2.0) & (same["trial"] == "t0005-3dmts"), "censored"] = True
    assert inert_parameters(same, SweepGrid((), {"eps": [1.5, 2.0]}), "delta_area_pct") == []


def test_weights_a_sweep_leaves_alone_do_not_split_its_settings():
    """Trials recorded at two weights (w2 0 and 0.2, a condition) swept over eps only:
    each eps is one setting over all four trials. w2 was taken as a setting: each eps
    split in two by the trials' own w2, the best was picked among halves of the data,
    and the replay command forced that w2 on every trial."""
    from mts_eval.sweep import SweepGrid, replay_command, setting_keys, summarise

    rows = []
    for eps in (1.0, 1.5):
        t = _trials([30 + eps, 31, 32, 33], [0] * 4)
        t["w2"] = [0.0, 0.0, 0.2, 0.2, 0.0, 0.0, 0.2, 0.2]
        rows.append(t.assign(eps=eps, segmenter="logged", geometry="recorded"))
    rows = pd.concat(rows)
    grid = SweepGrid((), {"eps": [1.0, 1.5]})
    summary = summarise(rows, grid)
    assert len(summary) == 2 and list(summary["3dmts_n"]) == [4, 4]
    assert "w2" not in setting_keys(rows, grid)
    command = replay_command(summary.iloc[0], setting_keys(rows, grid), ["data"])
    assert "--w2" not in command and "--eps 1.5" in command


def test_a_sweep_is_ranked_with_what_changes_nothing_and_what_is_swept():
    """rank: dA depends on w1 only, so w1 = 1 is best and eps changes nothing (inert, on a
    full grid; a tune's samples say nothing of it); w2 = 1 - w1 goes with w1, not as a
    parameter swept of its own, and the segmenter, one in every setting, is fixed."""
    from mts_eval.sweep import SweepGrid, rank

    rows = []
    for eps in (1.0, 1.5):
        for w1, base in ((1.0, 40), (0.8, 30)):
            t = _trials([base, base + 1, base + 2, base + 3], [0] * 4)
            rows.append(t.assign(eps=eps, w1=w1, w2=round(1 - w1, 12), segmenter="s"))
    rows = pd.concat(rows, ignore_index=True)
    grid = SweepGrid((), {"eps": [1.0, 1.5], "w1": [1.0, 0.8]})
    r = rank(rows, grid, "delta_area_pct")
    assert r.best is not None and r.best["w1"] == 1.0
    assert r.best["3dmts_delta_area_pct"] == pytest.approx(41.5)
    assert r.inert == ["eps"] and sorted(r.swept) == ["eps", "w1"] and "w2" in r.keys
    assert "segmenter" in r.fixed and "segmenter" not in r.shown.columns
    assert len(r.summary) == len(r.shown) == 4
    assert rank(rows, grid, "delta_area_pct", full_grid=False).inert == []


def test_the_replay_command_carries_each_number_exactly():
    """The best setting's numbers reach the replay command as the floats they are: a
    threshold rounded to 6 digits (as before) could fall on the other side of a colour's
    log-likelihood, and the replay would not reproduce the sweep's number."""
    import shlex

    from mts_eval.sweep import replay_command

    best = pd.Series(
        {"segmenter": "rotated-hsv-gaussian", "geometry": "recorded", "k_max": 125.0}
        | {"log_tau": -28.666666666666668, "eps": 2.9091569012525733, "p_max": 0.3}
    )
    args = shlex.split(replay_command(best, ["log_tau", "eps", "p_max", "k_max"], ["d"]))
    assert args[args.index("--segmenter") + 1] == "rotated-hsv-gaussian:log_tau=-28.666666666666668"
    assert float(args[args.index("--eps") + 1]) == best["eps"]
    assert args[args.index("--p-max") + 1] == "0.3" and args[args.index("--k-max") + 1] == "125"
    from mts_eval.replay import ReplayConfig  # and the settings the sweep itself ran with

    base = ReplayConfig(queue_init=0.0, moving_average=True)
    args = shlex.split(replay_command(best, ["eps"], ["d"], base, ("--rig", "r.toml")))
    assert args[args.index("--queue-init") + 1] == "0" and "--moving-average" in args
    assert args[args.index("--rig") + 1] == "r.toml" and "--p-max" not in args
    # the geometry the sweep ran with, where the best setting is the trials' recorded one
    base = ReplayConfig(geometry="sphere:r=0.06")
    args = shlex.split(replay_command(best, ["eps"], ["d"], base))
    assert args[args.index("--geometry") + 1] == "sphere:r=0.06"
    assert "--geometry" not in shlex.split(replay_command(best, ["eps"], ["d"]))


def test_a_held_out_best_is_not_the_best_of_many_noisy_ones():
    """20 settings that are all equally good (dA ~ N(30, 5) per trial, 40 scenes): the one
    that ranks first on all trials looks better than it is, the best of 20 noisy means.
    Chosen on 28 scenes and measured on the 12 held out, it does not: that figure is an
    honest estimate. Both methods of a scene stay on one side."""
    from mts_eval.sweep import SweepGrid, held_out, held_out_result, summarise

    rng = np.random.default_rng(5)
    rows = []
    for tau in range(20):
        t = _trials(list(rng.normal(30, 5, 40)), [0.0] * 40)
        rows.append(t.assign(log_tau=float(tau), segmenter="s", geometry="g"))
    rows = pd.concat(rows, ignore_index=True)
    grid = SweepGrid((), {"log_tau": [float(t) for t in range(20)]})
    in_sample = summarise(rows, grid).iloc[0]["3dmts_delta_area_pct"]
    held = held_out(rows, 0.3, seed=1)
    scenes = rows.assign(h=held, s=rows["trial"].str[:5]).groupby("s")["h"].nunique()
    assert (scenes == 1).all() and rows[held]["trial"].str[:5].nunique() == 12
    best = summarise(rows[~held], grid).iloc[0]
    out = held_out_result(rows, held, best, grid, "delta_area_pct")[0]
    assert out["log_tau"] == best["log_tau"] and out["3dmts_n"] == 12
    mine = rows[held & (rows["log_tau"] == best["log_tau"]) & (rows["method"] == "3dmts")]
    assert out["3dmts_delta_area_pct"] == pytest.approx(mine["delta_area_pct"].mean())
    assert in_sample > 31.2 and abs(out["3dmts_delta_area_pct"] - 30) < 2.5
    with pytest.raises(MtsError, match="40 scene"):
        held_out(rows, 0.001)
    held = held_out(rows, 0.32)  # 12.8 scenes: the nearest count, 13
    assert rows[held]["trial"].str[:5].nunique() == 13


def test_a_sweep_of_one_setting_still_shows_it():
    """A key with one value in every setting is left out of the printed table (it is in
    the header) only when there are several settings: one setting alone keeps its columns."""
    from mts_eval.sweep import SweepGrid, rank

    rows = _trials([30.0, 31.0, 29.0], [10.0, 11.0, 9.0]).assign(
        log_tau=-20.0, segmenter="s", geometry="g"
    )
    one = rank(rows, SweepGrid((-20.0,), {}), "delta_area_pct")
    assert one.fixed == [] and {"segmenter", "geometry", "log_tau"} <= set(one.shown.columns)
    two = pd.concat([rows, rows.assign(log_tau=-10.0)], ignore_index=True)
    both = rank(two, SweepGrid((-20.0, -10.0), {}), "delta_area_pct")
    assert both.fixed == ["segmenter", "geometry"] and "segmenter" not in both.shown.columns


def test_the_tables_escape_a_conditions_name_and_values():
    """A condition such as leaf_density = "5% & up" made a table.tex that LaTeX cannot
    read (only % was escaped, and not in the condition's name); "<5 | x" broke the HTML
    and Markdown tables."""
    from mts_eval.report.tables import plain_latex, to_html, to_latex

    t = _trials([30.0, 20.0], [10.0, 5.0]).drop(columns="theta")
    t["leaf_density"] = ["5% & up", "5% & up", "low_#2", "low_#2"]
    text = to_latex(paper_table(t, "leaf_density"), "leaf_density")
    assert text.splitlines()[2].startswith(r"leaf\_density & ")
    assert r"5\% \& up & " in text and r"low\_\#2 & " in text
    plain = plain_latex(t[["trial", "leaf_density"]], {"trial": "trial_id"})
    assert r"trial\_id & leaf\_density \\" in plain and r"t0000-3dmts & 5\% \& up \\" in plain
    t["leaf_density"] = ["<5 | x"] * 2 + ["b"] * 2
    table = paper_table(t, "leaf_density")
    assert r"| <5 \| x | " in to_markdown(table, "leaf_density")
    assert "<td>&lt;5 | x</td>" in to_html(table, "leaf_density", "t")


def test_the_gradient_error_table_gives_the_trials_median_angle_with_its_interval():
    """The pooled median angle weighs each trial by its steps (a poorly aimed run that
    goes on to k_max counts most) and had no interval; now each group also gives the
    median of its trials' median angles with the distribution-free interval over trials
    (steps of one trial are not independent). Exact: from the steps as given."""
    from mts_eval.report.tables import error_display, gradient_error_table

    rng = np.random.default_rng(4)
    rows, trials = [], []
    for group, n_trials in ((0.06, 7), (0.12, 2)):
        for t in range(n_trials):
            tid = f"r{group}-t{t}"
            trials.append({"trial": tid, "r": group, "sigma": 0.0})
            for k in range(int(rng.integers(3, 40))):  # trials of different lengths
                angle = float(rng.uniform(0, 10) if t % 2 else rng.uniform(80, 95))
                rows.append({"trial": tid, "method": "3dmts", "step": k})
                rows[-1] |= {"angle_to_true_deg": angle, "length_ratio_true": 1.0}
                rows[-1] |= {"true_noise_floor_deg": 1.0}
                est = float(rng.uniform(0, 30)) if k % 3 else float("nan")  # some unknown
                est = float("nan") if (group, t) == (0.06, 0) else est  # none known
                rows[-1] |= {"est_angle_to_true_deg": est}
        naive = f"{tid}-naive"  # a naive trial's steps (angles it never aimed) are left out
        trials.append({"trial": naive, "r": group, "sigma": 0.0})
        rows += [{"trial": naive, "method": "naive", "step": 0, "angle_to_true_deg": 500.0}]
    steps, trials = pd.DataFrame(rows), pd.DataFrame(trials)
    twice = pd.concat([trials, trials.iloc[:1]], ignore_index=True)  # a trial listed twice
    errors = gradient_error_table(steps, twice, "r", {"segmenter": "ground-truth"})
    for _, row in errors.iterrows():
        mine = steps[steps["trial"].str.startswith(f"r{row['r']}-") & (steps["method"] == "3dmts")]
        assert row["angle_p90_deg"] == np.percentile(mine["angle_to_true_deg"], 90)
        per_trial = mine.groupby("trial")["angle_to_true_deg"].median().to_numpy()
        mid, lo, hi = median_ci(per_trial)
        assert row["n_trials"] == len(per_trial) and row["n_steps"] == len(mine)
        assert row["angle_trial_median_deg"] == mid
        assert row["angle_median_deg"] == mine["angle_to_true_deg"].median()
        assert (row["angle_trial_lo_deg"], row["angle_trial_hi_deg"]) == pytest.approx(
            (lo, hi), nan_ok=True
        )
        # the estimator's, each trial over its known angles only (a trial with none is
        # not one of its trials)
        per_trial = mine.groupby("trial")["est_angle_to_true_deg"].median().dropna().to_numpy()
        assert row["est_n_trials"] == len(per_trial) == (6 if row["r"] == 0.06 else 2)
        est = [row[f"est_angle_trial_{k}_deg"] for k in ("median", "lo", "hi")]
        assert est == pytest.approx(list(median_ci(per_trial)), nan_ok=True)
    shown = error_display(errors)["angle_trial_median"].tolist()
    first = errors.iloc[0]
    assert shown[0] == f"{first['angle_trial_median_deg']:.3g} [" + (
        f"{first['angle_trial_lo_deg']:.3g}, {first['angle_trial_hi_deg']:.3g}]"
    )
    assert shown[1].endswith("(no interval: 2)")  # too few trials for a 95 % interval
    assert error_display(errors)["est_angle_trial_median"].iloc[1].endswith("(no interval: 2)")
