"""The tune search itself: its space, the setting of each Optuna trial, its score and
the study it runs (on rows made here, so that each law is checked exactly)."""

import math

import numpy as np
import pytest

from mts_eval.replay import ReplayConfig
from mts_eval.tune import Space, Tuning, _setting, _suggest, optimise, parse_space

optuna = pytest.importorskip("optuna")


def test_a_tau_range_is_a_ladder_of_log_thresholds():
    space = parse_space(["tau=1e-13:1e-4"], tau_levels=4)
    expected = np.round(np.linspace(math.log(1e-13), math.log(1e-4), 4), 10)
    assert space.log_taus == tuple(expected) and space.log_taus[1] == round(math.log(1e-10), 10)
    assert parse_space(["log_tau=-30:-10"], tau_levels=3).log_taus == (-30.0, -20.0, -10.0)


def _sampled(space, n=40):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    seen = []

    def objective(trial):
        seen.append(_suggest(trial, space)[0])
        return 0.0

    study.optimize(objective, n_trials=n)
    return seen


def test_a_k_max_range_tries_the_whole_numbers_inside_it():
    seen = {s["k_max"] for s in _sampled(parse_space(["k_max=50.5:52.5"]))}
    assert seen == {51, 52}


def test_a_threshold_choice_is_its_rung_of_the_ladder():
    space = parse_space(["log_tau=-24,-20,-16", "w1=1,0.5"])
    assert _setting({"log_tau": -20.0, "w1": 0.5}, space) == ({"w1": 0.5}, 1)
    assert _setting({"log_tau_index": 2}, space) == ({}, 2)
    assert _setting({"w1": 1.0}, Space(space.dims, ())) == ({"w1": 1.0}, 0)


class Scored(Tuning):
    """A Tuning whose rows at a setting are made from its eps: one scored 3DMTS trial of
    ``by`` = eps (NaN at eps above 2.5) and one censored trial of 100."""

    def rows(self, swept, t_index):
        eps = swept["eps"]
        value = math.nan if eps > 2.5 else eps
        return [
            {"method": "3dmts", "censored": False, self.by: value},
            {"method": "3dmts", "censored": True, self.by: 100.0},
            {"method": "naive", "censored": False, self.by: 50.0},
        ]


def _tuning(by="delta_area_pct"):
    return Scored([], parse_space(["eps=0.5:3"]), ReplayConfig(), by)


def test_a_setting_scores_the_3dmts_trials_its_metric_counts():
    t = _tuning()
    assert t.score(t.rows({"eps": 1.0}, 0)) == (1.0, 1, 1)
    angle = _tuning("angle_to_true_deg")  # censoring moves no angle: every trial counts
    assert angle.score(angle.rows({"eps": 1.0}, 0)) == (50.5, 2, 1)


def test_the_study_minimises_an_angle_and_maximises_an_area(tmp_path):
    for by, direction in (("angle_to_true_deg", "MINIMIZE"), ("delta_area_pct", "MAXIMIZE")):
        study, _ = optimise(_tuning(by), tmp_path / f"{by}.db", "{}", 3, seed=0)
        assert study.direction.name == direction


def test_a_setting_that_scores_no_3dmts_trial_is_pruned_and_says_why(tmp_path):
    study, rows = optimise(_tuning(), tmp_path / "s.db", "{}", 25, seed=0)
    pruned = [t for t in study.trials if t.state.name == "PRUNED"]
    assert pruned and all(t.params["eps"] > 2.5 for t in pruned)
    assert {t.user_attrs["error"] for t in pruned} == {"no 3DMTS trial scored at this setting"}
    assert len(rows) == 3 * (25 - len(pruned))  # the rows of the finished settings only


def test_a_continued_study_samples_settings_it_has_not_tried(tmp_path):
    """Continued with the same seed, TPE's random start drew the first run's settings
    again: each continuation is seeded anew (seed + the trials done)."""
    path = tmp_path / "s.db"
    optimise(_tuning(), path, "{}", 4, seed=0)
    study, _ = optimise(_tuning(), path, "{}", 8, seed=0)
    eps = [t.params["eps"] for t in study.trials]
    assert len(eps) == 8 and not set(eps[:4]) & set(eps[4:])
