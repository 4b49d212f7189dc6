"""One replay setting (``ReplayConfig``) and the defaults a recording that does not say
falls back on."""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable
from dataclasses import asdict, dataclass, replace
from typing import Any

from mts_eval.errors import MtsError
from mts_eval.fileio import spec_files
from mts_eval.method import (
    StoppingRule,
)

DEFAULTS: dict[str, Any] = {
    "gradient": "relative",
    "w1": 1.0,
    "w2": 0.0,
    "eps": 1.5,
    "p_max": 0.4,
    "k_max": 125,
    "queue_init": 50.0,
    "final_move": False,
    "centring": "full",
}


# Stop reasons of a recorded run that mean the arm could not go on: such a trial is scored
# at its last step with that reason (not censored) when the rule has not stopped it before.
ARM_STOPS = ("unreachable",)


# Methods whose stop the array's rule does not decide: naive moves once; single-view stops
# by its own rule on p_ref. Replay scores them at their recorded end.
RECORDED_STOP = ("naive", "single-view")


@dataclass(frozen=True)
class ReplayConfig:
    """One setting of everything replay recomputes. Fields left None take the value the
    trial recorded (simulator metadata: its parameters and condition), else DEFAULTS (the
    paper's simulation values with the authors' gradient form and stopping queue).
    ``geometry=None`` takes the trial's recorded geometry, else the rig's.
    ``queue_init=0`` means the paper's plain window mean."""

    segmenter: str = "rotated-hsv-gaussian"
    geometry: str | None = None
    gradient: str | None = None
    w1: float | None = None
    w2: float | None = None
    eps: float | None = None
    p_max: float | None = None
    k_max: int | None = None
    queue_init: float | None = None
    final_move: bool | None = None
    centring: str | None = None
    window: int = 5
    stop_on_zero: bool = True
    moving_average: bool = False
    dead_band: float = 0.01
    estimator: str | None = None  # a single-view estimator scored at every step

    def __post_init__(self) -> None:
        """Refuse settings that would give numbers without meaning (NaN f_N, no steps)."""
        ranges = {
            "eps": (0.0, math.inf, "a finite number >= 0"),
            "p_max": (1e-12, 1.0, "in (0, 1]"),
            "w1": (0.0, math.inf, "a finite number >= 0"),
            "w2": (0.0, math.inf, "a finite number >= 0"),
            "k_max": (0, math.inf, "a whole number >= 0"),
            "queue_init": (0.0, math.inf, "a finite number >= 0"),
        }
        for name, (lo, hi, what) in ranges.items():
            v = getattr(self, name)
            if v is None:
                continue
            bad = not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi)
            if bad or (name == "k_max" and v != int(v)):
                raise MtsError(f"{name} must be {what}, got {v!r}")
        if self.w1 == 0 and self.w2 == 0:
            raise MtsError("w1 and w2 are both 0: the objective f = w1 p + w2 m is zero")
        complete_weights(self.w1, self.w2)  # a lone weight above 1 is refused here
        if self.centring not in (None, "full", "half"):
            raise MtsError(f"centring must be 'full' or 'half', got {self.centring!r}")

    def weighed(self) -> ReplayConfig:
        """This setting with a lone weight's partner set (``complete_weights``)."""
        w1, w2 = complete_weights(self.w1, self.w2)
        return replace(self, w1=w1, w2=w2)

    def resolve(self, recorded: dict[str, Any]) -> ReplayConfig:
        """Fill unset fields from what the trial recorded, then from DEFAULTS (a weight
        given alone first sets the other: ``complete_weights``)."""
        c = self.weighed()
        unset = {k: recorded.get(k, v) for k, v in DEFAULTS.items() if getattr(c, k) is None}
        return replace(c, **unset)

    def assumed(self, recorded: dict[str, Any]) -> dict[str, Any]:
        """The DEFAULTS ``resolve`` falls back on: set neither here nor in the trial."""
        c = self.weighed()
        return {k: v for k, v in DEFAULTS.items() if getattr(c, k) is None and k not in recorded}

    def rule(self) -> StoppingRule:
        return StoppingRule(
            float(self.eps),  # type: ignore[arg-type]
            float(self.p_max),  # type: ignore[arg-type]
            int(self.k_max),  # type: ignore[arg-type]
            self.window,
            self.queue_init or None,
            self.stop_on_zero,
        )


def complete_weights(w1: float | None, w2: float | None) -> tuple[float | None, float | None]:
    """The paper's f = w1 p + w2 m has w1 + w2 = 1: with one weight given, the other is 1
    less it (in a replay, a sweep and a tune alike), not the trial's recorded weight (which
    gave w1 0.8 with w2 0 on one trial and 0.2 on another); with both or neither, they are
    as given. A weight given alone above 1 would leave the other negative: refused.

    >>> complete_weights(0.8, None)
    (0.8, 0.2)
    """
    for name, given, other in (("w1", w1, w2), ("w2", w2, w1)):
        if given is not None and other is None and given > 1:
            partner = "w2" if name == "w1" else "w1"
            raise MtsError(
                f"{name} {given:g} given alone: {partner} = 1 - {name} (the paper's "
                f"w1 + w2 = 1) would be negative; give {partner} too for weights of "
                "another sum"
            )
    if w2 is None and w1 is not None:
        return w1, round(1.0 - w1, 12)
    if w1 is None and w2 is not None:
        return round(1.0 - w2, 12), w2
    return w1, w2


def with_weights(setting: dict[str, Any], base: ReplayConfig) -> dict[str, Any]:
    """A sweep's or a tune's ``setting`` over ``base`` (the weights as the user gave them)
    with both weights where they are known: a weight the setting leaves out is the
    base's, and one neither gives is 1 less the other (``complete_weights``). A setting
    of no weight is left as it is (its rows keep the trials' recorded weights beside
    the ``f_w1``, ``f_w2`` their f used)."""
    if "w1" not in setting and "w2" not in setting:
        return setting
    w1, w2 = complete_weights(setting.get("w1", base.w1), setting.get("w2", base.w2))
    return {**setting, **{k: v for k, v in (("w1", w1), ("w2", w2)) if v is not None}}


def derived_weight(swept: Collection[str]) -> str | None:
    """The weight that follows the other when only one of w1, w2 is swept."""
    if ("w1" in swept) != ("w2" in swept):
        return "w2" if "w1" in swept else "w1"
    return None


LOGGED = "logged"  # p source: the values the controller logged, not a segmenter


def config_dict(config: ReplayConfig) -> dict[str, Any]:
    """The setting as run.json keeps it: a weight given alone with its partner set."""
    return asdict(config.weighed())


def setting_files(
    config: ReplayConfig, rigs: Iterable[str | None] = (), more: Iterable[str | None] = ()
) -> dict[str, str]:
    """SHA-256 of each file a setting names (a segmenter's ``model=FILE``, a geometry or
    rig profile .toml, an estimator's model; ``more``: a sweep's other specs), taken when
    its numbers are computed: run.json keeps them beside the code's digest, so a result
    can be checked against the files it was made with."""
    return spec_files([config.segmenter, config.geometry, config.estimator, *rigs, *more])
